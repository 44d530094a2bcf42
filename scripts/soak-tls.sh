#!/usr/bin/env bash
# Mutual TLS at fleet load, outside the CI run (issue 28; figures in tests/EXPERIMENTS.md).
#
#   scripts/soak-tls.sh bench [ROBOTS...]  the README's fleet benchmark (demo, 240 s) over mutual TLS
#                                          and over plain TCP, one after the other, per fleet size
#                                          (default 50 100); reports in target/soak-tls/
#   scripts/soak-tls.sh soak [MINUTES] [--plain-tcp]
#                                          one demo of 50 robots over mutual TLS (or plain TCP,
#                                          its twin) for MINUTES (default 30), the trainer
#                                          retraining (drift, shadow candidates, rollout)
#   scripts/soak-tls.sh load [ROBOTS] [SECONDS] [SPEED]
#                                          tests/tests/tls_load.rs larger and longer: separate
#                                          router, trainer and agent processes (default 24 300 20)
#
# Each demo run fails the script unless it ran its full duration, wrote its report, stored every
# frame it sent and no agent lost the trainer ("no trainer subscribed").
set -euo pipefail
cd "$(dirname "$0")/.."
out=target/soak-tls
mkdir -p "$out"
cargo build --release --locked --bin sentinel --bin sentinel-agent --bin sentinel-trainer

demo() { # demo NAME ROBOTS SECONDS [FLAGS...]: one run, its report checked
  local name=$1 robots=$2 seconds=$3; shift 3
  local report="$out/$name.json" log="$out/$name.log"
  rm -f "$report"
  echo "==> $name: $robots robots, $seconds s $*"
  local started=$SECONDS
  ./target/release/sentinel demo --robots "$robots" --duration "$seconds" \
    --no-view --metrics-port 0 --report "$report" "$@" >"$log" 2>&1 || {
    echo "FAIL: $name exited with $? after $((SECONDS - started)) s"; tail -20 "$log"; return 1; }
  [ -s "$report" ] || { echo "FAIL: $name wrote no report"; return 1; }
  python3 - "$report" "$log" <<'EOF'
import json, re, sys
r = json.load(open(sys.argv[1]))
log = open(sys.argv[2], errors="replace").read()
flaps = log.count("no trainer subscribed")
print(f"  {r['robots']} robots over {r['transport']}, {r['wall_s']:.0f} s: sent {r['frames_sent']}, "
      f"stored {r['frames_stored']}, loss {r['frame_loss_percent']:.4f} %, trainer lost "
      f"{r['trainer_link_losses']} times ({flaps} log lines), process CPU "
      f"{r['process_cpu_percent_per_robot']:.2f} %/robot, scoring "
      f"{r['scoring_cpu_percent_per_robot']:.2f} %/robot, peak RSS "
      f"{r['peak_rss_mib'] or float('nan'):.0f} MiB, push to all "
      f"{r['push_all_s'] if r['push_all_s'] is not None else float('nan'):.2f} s, worst scoring p99 "
      f"{max((p['scoring_p99_ms'] or 0) for p in r['per_robot']):.2f} ms")
bad = []
if r["frames_stored"] != r["frames_sent"]:
    bad.append(f"{r['frames_sent'] - r['frames_stored']} frames not stored")
if r["trainer_link_losses"] or flaps:
    bad.append("agents lost the trainer")
if bad:
    sys.exit("FAIL: " + "; ".join(bad))
EOF
}

case "${1:-bench}" in
  bench)
    shift || true
    sizes=("$@"); [ ${#sizes[@]} -gt 0 ] || sizes=(50 100)
    for robots in "${sizes[@]}"; do
      demo "tls-$robots" "$robots" 240
      demo "tcp-$robots" "$robots" 240 --plain-tcp
    done
    ;;
  soak)
    minutes=${2:-30}
    if [ "${3:-}" = --plain-tcp ]; then
      demo "soak-tcp-50-${minutes}m" 50 $((minutes * 60)) --plain-tcp
    else
      demo "soak-tls-50-${minutes}m" 50 $((minutes * 60))
    fi
    ;;
  load)
    SENTINEL_TLS_LOAD_ROBOTS=${2:-24} SENTINEL_TLS_LOAD_SECONDS=${3:-300} SENTINEL_TLS_LOAD_SPEED=${4:-20} \
      cargo test --release --locked --workspace --test tls_load -- --nocapture
    ;;
  *)
    echo "usage: $0 bench [ROBOTS...] | soak [MINUTES] [--plain-tcp] | load [ROBOTS] [SECONDS] [SPEED]" >&2
    exit 2
    ;;
esac
