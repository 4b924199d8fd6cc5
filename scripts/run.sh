#!/usr/bin/env bash
# The main job: builds rwm and runs `rwm launch` on its default configuration.
# Extra arguments go to `rwm launch` (see `rwm launch --help`).
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release --bin rwm
exec target/release/rwm launch "$@"
