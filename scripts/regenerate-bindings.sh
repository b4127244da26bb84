#!/usr/bin/env bash
# Regenerate mujoco-sys/src/bindings.rs from the installed MuJoCo headers (needs libclang-dev),
# then check the committed file is what bindgen makes.
set -euo pipefail
cd "$(dirname "$0")/.."
MUJOCO_SYS_WRITE_BINDINGS=1 cargo build -p mujoco-sys --features bindgen
cargo test -p mujoco-sys --features bindgen
echo "mujoco-sys/src/bindings.rs regenerated; review and commit it."
