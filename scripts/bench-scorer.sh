#!/usr/bin/env bash
# The agent scorer's latency next to burn's CPU forward (batch 1) and a PyTorch CPU forward of
# the same weights (one thread, inference mode), for the four rate configurations.
# Installs torch and safetensors from PyPI when missing. Extra arguments go to the bench.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
python3 -c "import torch, safetensors" 2>/dev/null ||
  python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore torch safetensors
cargo run --release --locked -p sentinel -- bench scorer --burn --torch "$@"
