#!/usr/bin/env bash
# Training throughput, burn (flex; the batch whole and in the default two shards) and a
# straightforward PyTorch CPU implementation of the same architecture and batched step, side by
# side on the same shapes, alternating, at the default batch (40 windows) and the paper's (160).
# Installs torch when missing. Usage: scripts/bench-training.sh [ROUNDS]
set -euo pipefail
cd "$(dirname "$0")/.."
rounds="${1:-2}"
python3 -c "import torch" 2>/dev/null || pip install --root-user-action=ignore -q torch
cargo build --release --locked --workspace
for batch in 40 160; do
  steps=$((batch == 40 ? 12 : 4))
  for _ in $(seq "$rounds"); do
    for shards in 1 2; do
      ./target/release/sentinel bench training --batch "$batch" --steps "$steps" --shards "$shards"
    done
    python3 scripts/torch_train_bench.py --threads "$(nproc)" --batch "$batch" --steps "$steps"
  done
done
