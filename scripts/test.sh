#!/usr/bin/env bash
# The one command that runs every test: installs the system packages if needed, then the
# whole workspace's tests (release mode: the conformance replays and learning tests are
# numeric), then checks the committed MuJoCo bindings equal a fresh bindgen run. Formatting (rustfmt) and
# lints (clippy and rustdoc, warnings as errors) are part of it: the habits that keep the code as it is.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-system.sh
cargo fmt --all -- --check
cargo test --workspace --release --locked "$@"
cargo clippy --workspace --all-targets --release --locked -- -D warnings
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked
cargo test -p mujoco-sys --features bindgen --locked
