#!/usr/bin/env bash
# The long soak (issue 31), outside the CI run: router, trainer and agents as processes over
# mutual TLS under the fault schedule of tests/src/soak/schedule.rs, sampled and judged
# (tests/src/soak). Figures go in tests/EXPERIMENTS.md.
#
#   scripts/soak.sh [--minutes 120] [--robots 10] [--speed 10] [--sample-s 10] [--out target/soak]
#
# Writes report.json, panels.json and soak.png into --out; exits non-zero if a check failed.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --workspace --release --locked --all-targets
exec target/release/soak "$@"
