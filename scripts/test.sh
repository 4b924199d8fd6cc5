#!/usr/bin/env bash
# Runs the whole test suite (installs libtorch into the cache first if needed).
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release --bin rwm
cargo test --release --workspace --exclude rwm-learner --exclude rwm-eval "$@"
# The learner's and the evaluation suite's tests train small networks from seeds;
# libtorch's random generator is one per process, so they run one at a time to stay reproducible.
cargo test --release -p rwm-learner "$@" -- --test-threads=1
cargo test --release -p rwm-eval "$@" -- --test-threads=1
