#!/usr/bin/env bash
# Runs the whole test suite (installs libtorch into the cache first if needed).
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release --bin rwm
cargo test --release --workspace "$@"
