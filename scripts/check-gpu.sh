#!/usr/bin/env bash
# Builds the model crate with burn's wgpu backend and runs a short training smoke test on the
# first adapter wgpu finds: a real GPU, or Mesa's software Vulkan (installed when missing).
# Not part of the CI run: the wgpu build alone takes about 45 minutes on a 2-core machine.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! ls /usr/share/vulkan/icd.d/*.json >/dev/null 2>&1; then
    echo "no Vulkan driver found: installing Mesa's (software rendering if there is no GPU)"
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq && $SUDO apt-get install -y -qq mesa-vulkan-drivers libvulkan1
fi

echo "== CPU (flex) reference"
cargo run --release --locked -p sentinel-model --example train
echo "== wgpu"
cargo run --release --locked -p sentinel-model --features wgpu --example train
