#!/usr/bin/env bash
# Runs the whole test suite (installs libtorch, and the Python client's packages, into the cache first if needed).
# Every part runs even when an earlier one fails; a table of the parts' results closes the run,
# and the exit status is non-zero when any part failed.
cd "$(dirname "$0")/.."
source scripts/env.sh
set +e

parts=()
results=()
failed=0
# part NAME COMMAND...: runs one part of the suite and records its result.
part() {
  local name=$1
  shift
  echo "=== $name: $*" >&2
  local start=$SECONDS
  "$@"
  local rc=$?
  parts+=("$name")
  if [ "$rc" -eq 0 ]; then
    results+=("ok      $((SECONDS - start)) s")
  else
    results+=("FAILED  $((SECONDS - start)) s (exit $rc)")
    failed=$((failed + 1))
  fi
  return 0
}

python_client() {
  # The Python client (protocol/python), installed with pip into a virtual environment in the
  # cache, and tested against the binary built above (real processes on loopback).
  local env="$RWM_CACHE/python-client"
  if [ ! -x "$env/bin/python" ]; then
    rm -rf "$env"
    # Debian's python3 makes virtual environments only with python3-venv.
    if ! python3 -m venv "$env" 2>/dev/null; then
      rm -rf "$env"
      { apt-get update -qq && apt-get install -y -qq python3-venv && python3 -m venv "$env"; } || return 1
    fi
  fi
  "$env/bin/pip" install --quiet --no-input --disable-pip-version-check "./protocol/python[test]" || return 1
  [ -x target/release/rwm ] || { echo "rwm: target/release/rwm was not built; the Python tests need it" >&2; return 1; }
  RWM_BIN="$PWD/target/release/rwm" RWM_PYTHON="$env/bin/python" "$env/bin/python" -m pytest -q -p no:cacheprovider protocol/python/tests
}

part "build rwm" cargo build --release --bin rwm
part "rust tests" cargo test --release --workspace --exclude rwm-learner --exclude rwm-eval "$@"
# The learner's and the evaluation suite's tests train small networks from seeds;
# libtorch's random generator is one per process, so they run one at a time to stay reproducible.
part "learner tests" cargo test --release -p rwm-learner "$@" -- --test-threads=1
part "evaluation tests" cargo test --release -p rwm-eval "$@" -- --test-threads=1
part "python client tests" python_client

echo >&2
echo "rwm test suite:" >&2
for i in "${!parts[@]}"; do
  printf '  %-22s %s\n' "${parts[$i]}" "${results[$i]}" >&2
done
echo "rwm test suite: $(( ${#parts[@]} - failed )) of ${#parts[@]} parts passed" >&2
[ "$failed" -eq 0 ]
