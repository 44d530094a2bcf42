#!/usr/bin/env bash
# The agent's ROS 2 source under load: the stand-in robot (tests/python/ros2_robot.py,
# eclipse-zenoh) publishes JointState at RATE Hz (default 1000) on rmw_zenoh's key layout to a
# robot router on loopback; the agent resamples to 100 Hz and scores with a model trained on a
# rosbags recording. Prints the agent's CPU share of one core while idle and under load (from
# /proc, the same interval), and its stamp-to-score delay and scoring latency from /metrics.
# Not part of the test suite (it measures, it asserts nothing). Needs a release build.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
RATE=${1:-1000}
SECONDS_UNDER_LOAD=${2:-20}
BIN=target/release
[ -x "$BIN/sentinel-agent" ] || cargo build --release --locked --workspace --all-targets
python3 -c "import zenoh, rosbags" 2>/dev/null ||
  python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore rosbags eclipse-zenoh==1.10.2
WORK=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$WORK"' EXIT
ROBOT=tests/python/ros2_robot.py
JOINTS=shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint

python3 "$ROBOT" bag "$WORK/bag" --seconds 80 >/dev/null
PUBLIC=$("$BIN/sentinel" keygen --out "$WORK/trainer.key")
mkdir -p "$WORK/models"
RUST_LOG=warn "$BIN/sentinel" train --data "$WORK/bag/bag.mcap" --segment-s 5 --epochs 4 \
  --robot arm-01 --key "$WORK/trainer.key" --out "$WORK/models/current.bundle" >/dev/null

"$BIN/sentinel" router --listen tcp/127.0.0.1:0 --allow-plain-tcp >"$WORK/router.log" 2>&1 &
until grep -q '^tcp/' "$WORK/router.log"; do sleep 0.2; done
ENDPOINT=$(grep -m1 '^tcp/' "$WORK/router.log")
"$BIN/sentinel-agent" --source ros2 --ros2-connect "$ENDPOINT" --joints "$JOINTS" \
  --model-dir "$WORK/models" --trust "$PUBLIC" --allow-plain-tcp --connect tcp/127.0.0.1:9 \
  --metrics-addr 127.0.0.1:0 >"$WORK/agent.log" 2>&1 &
AGENT=$!
until grep -q "subscribed to the robot's JointState" "$WORK/agent.log"; do sleep 0.2; done
METRICS=$(grep -m1 -o 'http://[0-9.:]*/metrics' "$WORK/agent.log")

ticks() { awk '{print $14 + $15}' "/proc/$AGENT/stat"; }
share() { echo "scale=2; 100 * ($2 - $1) / $(getconf CLK_TCK) / $3" | bc; }
T0=$(ticks); sleep 10; T1=$(ticks)
echo "agent CPU idle (no messages):        $(share "$T0" "$T1" 10) % of one core"
python3 "$ROBOT" publish --connect "$ENDPOINT" --layout rmw --rate "$RATE" \
  --seconds $((SECONDS_UNDER_LOAD + 10)) >"$WORK/publish.json" &
PUBLISHER=$!
sleep 5
T0=$(ticks); sleep "$SECONDS_UNDER_LOAD"; T1=$(ticks)
echo "agent CPU at $RATE Hz JointState:    $(share "$T0" "$T1" "$SECONDS_UNDER_LOAD") % of one core"
wait "$PUBLISHER"
sleep 1
curl -s "$METRICS" | grep -E '^sentinel_agent_(ros2_stamp_to_score|ros2_transport_delay|scoring_latency)_seconds_(sum|count|bucket\{[^}]*le="0.001")|^sentinel_agent_ros2_messages_total\{[^}]*result="(ok|queue_full)"|^sentinel_agent_ros2_gap_frames_total'
echo "publisher: $(cat "$WORK/publish.json")"
echo "cpu: $(lscpu | sed -n 's/^Model name: *//p') ($(nproc) cores)"
