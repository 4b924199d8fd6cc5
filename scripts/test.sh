#!/usr/bin/env bash
# Runs the whole test suite (installs libtorch, and the Python client's packages, into the cache first if needed).
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release --bin rwm
cargo test --release --workspace --exclude rwm-learner --exclude rwm-eval "$@"
# The learner's and the evaluation suite's tests train small networks from seeds;
# libtorch's random generator is one per process, so they run one at a time to stay reproducible.
cargo test --release -p rwm-learner "$@" -- --test-threads=1
cargo test --release -p rwm-eval "$@" -- --test-threads=1
# The Python client (protocol/python), installed with pip into a virtual environment in the
# cache, and tested against the binary built above (real processes on loopback).
PY_ENV="$RWM_CACHE/python-client"
if [ ! -x "$PY_ENV/bin/python" ]; then
  rm -rf "$PY_ENV"
  # Debian's python3 makes virtual environments only with python3-venv.
  if ! python3 -m venv "$PY_ENV" 2>/dev/null; then
    rm -rf "$PY_ENV"
    apt-get update -qq && apt-get install -y -qq python3-venv
    python3 -m venv "$PY_ENV"
  fi
fi
"$PY_ENV/bin/pip" install --quiet --no-input --disable-pip-version-check "./protocol/python[test]"
RWM_BIN="$PWD/target/release/rwm" RWM_PYTHON="$PY_ENV/bin/python" "$PY_ENV/bin/python" -m pytest -q -p no:cacheprovider protocol/python/tests
