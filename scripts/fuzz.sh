#!/usr/bin/env bash
# Runs every cargo-fuzz target of protocol/fuzz for a bounded time (default 60 s each) from the
# committed seed corpus, and fails on the first crash. Not part of CI: libFuzzer needs the
# nightly-only sanitizer flags (RUSTC_BOOTSTRAP=1 unlocks them on the stable toolchain) and
# cargo-fuzz, which this script installs when missing.
#   ./scripts/fuzz.sh            # 60 s per target
#   SECONDS_PER_TARGET=600 ./scripts/fuzz.sh decode_torque_chunk
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
SECONDS_PER_TARGET=${SECONDS_PER_TARGET:-60}
export RUSTC_BOOTSTRAP=1

command -v cargo-fuzz >/dev/null 2>&1 || cargo install --locked cargo-fuzz
corpus=protocol/fuzz/corpus
[ -d "$corpus" ] || cargo run --release --locked -p sentinel-protocol --example fuzz_seeds -- "$corpus"

targets=("$@")
if ((${#targets[@]} == 0)); then
  mapfile -t targets < <(cd protocol/fuzz && cargo fuzz list)
fi
for target in "${targets[@]}"; do
  echo "==> fuzzing $target for ${SECONDS_PER_TARGET} s"
  # A scratch copy of the seeds: what the fuzzer adds is not committed.
  work=$(mktemp -d)
  cp -r "$corpus/$target/." "$work/"
  (cd protocol/fuzz && cargo fuzz run "$target" "$work" -- -max_total_time="$SECONDS_PER_TARGET" -rss_limit_mb=2048)
  rm -rf "$work"
done
echo "no crash in ${#targets[@]} targets"
