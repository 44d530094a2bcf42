//! The JointState decoder against a CDR implementation no one here wrote: the Python package
//! `rosbags` (installed by scripts/test.sh) serializes real ROS 2 message definitions, and
//! deserializes what we encode.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::io::Write;
use std::process::{Command, Stdio};

use sentinel_ros2::{decode_joint_state, encode_joint_state, JointState};

/// Runs `script` with python3, `stdin` on its standard input; its stdout.
fn python(script: &str, stdin: &str) -> String {
    let mut child = Command::new("python3")
        .args(["-c", script])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 runs (scripts/test.sh installs rosbags)");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

const TYPES: &str = r#"
import json, sys
import numpy as np
from rosbags.typesys import Stores, get_typestore
ts = get_typestore(Stores.ROS2_HUMBLE)
JointState = ts.types['sensor_msgs/msg/JointState']
Header = ts.types['std_msgs/msg/Header']
Time = ts.types['builtin_interfaces/msg/Time']
"#;

/// Messages like a 6-axis arm's, in both byte orders and with optional arrays left empty.
const SERIALIZE: &str = r#"
joints = [f'joint_{i}' for i in range(1, 7)]
for n, little in enumerate([True, False, True, False]):
    with_kinematics = n < 2
    msg = JointState(
        header=Header(stamp=Time(sec=1_700_000_000 + n, nanosec=123_456_789 * n % 1_000_000_000), frame_id='base_link'),
        name=joints,
        position=np.array([0.1 * i + n for i in range(6)] if with_kinematics else [], dtype=np.float64),
        velocity=np.array([-0.5 * i for i in range(6)] if with_kinematics else [], dtype=np.float64),
        effort=np.array([12.5 * i - 30 + n for i in range(6)], dtype=np.float64),
    )
    raw = bytes(ts.serialize_cdr(msg, JointState.__msgtype__, little_endian=little))
    print(json.dumps({
        'cdr': raw.hex(),
        'stamp_ns': msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
        'frame_id': msg.header.frame_id,
        'names': list(msg.name),
        'position': msg.position.tolist(),
        'velocity': msg.velocity.tolist(),
        'effort': msg.effort.tolist(),
    }))
"#;

#[test]
fn what_rosbags_serializes_decodes_to_the_same_message() {
    let out = python(&format!("{TYPES}{SERIALIZE}"), "");
    let mut seen = 0;
    for line in out.lines() {
        let expected: serde_json::Value = serde_json::from_str(line).unwrap();
        let cdr = hex::decode(expected["cdr"].as_str().unwrap()).unwrap();
        let state = decode_joint_state(&cdr).unwrap();
        let floats = |key: &str| -> Vec<f64> {
            expected[key]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        };
        assert_eq!(state.stamp_ns, expected["stamp_ns"].as_i64().unwrap());
        assert_eq!(state.frame_id, "base_link");
        assert_eq!(state.names.len(), 6);
        assert_eq!(state.names[0], "joint_1");
        assert_eq!(state.position, floats("position"));
        assert_eq!(state.velocity, floats("velocity"));
        assert_eq!(state.effort, floats("effort"));
        seen += 1;
    }
    assert_eq!(seen, 4, "two little-endian and two big-endian messages");
}

#[test]
fn rosbags_deserializes_what_we_encode() {
    let state = JointState {
        stamp_ns: 1_700_000_000_250_000_000,
        frame_id: "base_link".into(),
        names: (1..=6).map(|i| format!("joint_{i}")).collect(),
        position: (0..6).map(|i| f64::from(i) * 0.25).collect(),
        velocity: vec![],
        effort: (0..6).map(|i| f64::from(i) * -3.5).collect(),
    };
    let script = format!(
        "{TYPES}
raw = bytes.fromhex(sys.stdin.read().strip())
msg = ts.deserialize_cdr(raw, JointState.__msgtype__)
print(json.dumps([msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
                  list(msg.name), msg.position.tolist(), msg.velocity.tolist(), msg.effort.tolist()]))
"
    );
    let encoded = hex::encode(encode_joint_state(&state));
    let out: serde_json::Value = serde_json::from_str(&python(&script, &encoded)).unwrap();
    assert_eq!(
        out,
        serde_json::json!([
            1_700_000_000,
            250_000_000,
            "base_link",
            state.names,
            state.position,
            [],
            state.effort
        ])
    );
}
