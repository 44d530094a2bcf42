#!/usr/bin/env bash
# Training throughput, burn (flex) and a straightforward PyTorch CPU implementation of the same
# architecture and batched step, side by side on the same shapes. Installs torch when missing.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -c "import torch" 2>/dev/null || pip install --root-user-action=ignore -q torch
cargo build --release --locked -p sentinel
./target/release/sentinel bench training "$@"
python3 scripts/torch_train_bench.py --threads "$(nproc)"
