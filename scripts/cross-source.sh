#!/usr/bin/env bash
# Leave-one-source-out selection and the cross-source table (issue 30, part 3), outside the
# CI run: our simulator's home set and two randomized presets, two configurations of the
# MuJoCo generator (tools/physics-arm), three training seeds. Resumable: every generated file,
# bundle and report is cached in --work (default cross-source/, ignored by git).
#
#   scripts/cross-source.sh [--work DIR] [--jobs 2]
#
# Writes DIR/table.md and DIR/table.json.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --workspace --release --locked --bins
python3 -c 'import mujoco, pyarrow, importlib.metadata as m; m.version("example-robot-data")' 2>/dev/null ||
  python3 -m pip install --quiet --disable-pip-version-check mujoco example-robot-data pyarrow
exec python3 scripts/cross_source.py "$@"
