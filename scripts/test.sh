#!/usr/bin/env bash
# The one command that runs every test: installs the system packages if needed, then the
# whole workspace's tests (release mode: the conformance replays and learning tests are
# numeric), then checks the committed MuJoCo bindings equal a fresh bindgen run.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-system.sh
cargo test --workspace --release --locked "$@"
cargo test -p mujoco-sys --features bindgen --locked
