//! MCAP recordings: round trip through our reader, and readable by an independent one (the
//! official `mcap` Python package, installed by scripts/test.sh).

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::path::Path;
use std::process::Command;

use sentinel_dataset::recording::{read, read_recording, topic, Recorder, RecordingError};
use sentinel_protocol::RobotId;
use sentinel_sim::{FrameStream, Pacing, RobotProfile, RobotSim, SimOptions, StreamFrame};

fn record(path: &Path, n: usize) -> (RobotId, Vec<StreamFrame>) {
    let robot = RobotId::new("arm-04").unwrap();
    let sim = RobotSim::new(
        RobotProfile::nominal(robot.clone()),
        4,
        SimOptions::default(),
    );
    let frames: Vec<_> = FrameStream::normal(
        sim,
        100.0,
        1_765_000_000_000_000_000,
        Pacing::AsFastAsPossible,
    )
    .take(n)
    .collect();
    let mut rec = Recorder::create(path, &robot).unwrap();
    for f in &frames {
        rec.record(f).unwrap();
    }
    rec.finish().unwrap();
    (robot, frames)
}

fn temp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("sentinel-mcap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn a_recording_round_trips_exactly() {
    let path = temp("round.mcap");
    let (robot, frames) = record(&path, 1500);
    let back = read(&path).unwrap();
    assert_eq!(back.len(), frames.len());
    for ((r, got), want) in back.iter().zip(&frames) {
        assert_eq!(r, &robot);
        assert_eq!(got, want);
    }
    // Compressed: well under the ~560 bytes of JSON per frame (12 torques and 18 kinematics
    // values; 169 B measured).
    assert!(frames.iter().all(|f| f.kinematics.is_some()));
    let size = std::fs::metadata(&path).unwrap().len() as f64 / frames.len() as f64;
    assert!(size < 250.0, "{size} bytes per frame");
}

#[test]
fn the_python_mcap_package_reads_our_recording() {
    let path = temp("python.mcap");
    let (robot, frames) = record(&path, 600);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_mcap.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&path)
        .output()
        .expect("python3 runs (scripts/test.sh installs the mcap package)");
    assert!(
        out.status.success(),
        "independent reader failed (is `pip install mcap` done?): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let found: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(found["count"], 600);
    assert_eq!(found["summary_messages"], 600);
    assert_eq!(found["topics"], serde_json::json!([topic(&robot)]));
    let schema = &found["schemas"][0];
    assert_eq!(schema["name"], "sentinel.TorqueFrame");
    assert_eq!(schema["encoding"], "jsonschema");
    assert_eq!(schema["message_encoding"], "json");
    assert!(schema["channel_order"]
        .as_str()
        .unwrap()
        .starts_with("torque_sensor_a_1,torque_sensor_b_1"));
    assert_eq!(found["compression"], serde_json::json!(["zstd"]));
    let first = &found["first"];
    assert_eq!(first["index"], 0);
    assert_eq!(
        first["timestamp_ns"].as_u64().unwrap(),
        frames[0].timestamp_ns
    );
    let torques: Vec<f32> = first["torques"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(torques, frames[0].torques.to_vec());
    let velocity: Vec<f32> = first["joint_velocity"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(
        velocity,
        frames[0].kinematics.unwrap().joint_velocity.to_vec()
    );
    assert_eq!(found["last"]["index"], 599);
}

#[test]
fn damaged_recordings_are_typed_errors() {
    assert!(matches!(
        read(Path::new("/nonexistent.mcap")),
        Err(RecordingError::Io { .. })
    ));
    let path = temp("broken.mcap");
    record(&path, 200);
    let mut bytes = std::fs::read(&path).unwrap();
    bytes.truncate(bytes.len() / 2);
    std::fs::write(&path, &bytes).unwrap();
    // Cut short (a recorder killed before it finished): the whole records, and a reason.
    let cut = read_recording(&path).unwrap();
    assert!(cut.truncated.is_some());
    assert!(cut.frames.len() < 200);
    // Not MCAP at all: a typed error.
    std::fs::write(&path, b"not a recording").unwrap();
    assert!(matches!(read(&path), Err(RecordingError::Mcap { .. })));
}

#[test]
fn a_message_that_is_not_a_valid_frame_is_a_typed_error() {
    use std::collections::BTreeMap;
    let path = temp("bad-message.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut w = mcap::Writer::new(file).unwrap();
    let schema = w
        .add_schema(
            sentinel_dataset::recording::SCHEMA_NAME,
            "jsonschema",
            b"{}",
        )
        .unwrap();
    let channel = w
        .add_channel(schema, "/sentinel/arm-01/torques", "json", &BTreeMap::new())
        .unwrap();
    let header = mcap::records::MessageHeader {
        channel_id: channel,
        sequence: 7,
        log_time: 0,
        publish_time: 0,
    };
    // A robot id with a '/' (and the action code is unknown too).
    let bad = br#"{"robot":"arm/01","index":0,"timestamp_ns":0,"action":99,"category":12,"torques":[0,0,0,0,0,0,0,0,0,0,0,0]}"#;
    w.write_to_known_channel(&header, bad).unwrap();
    w.finish().unwrap();
    drop(w);
    match read(&path) {
        Err(RecordingError::Message {
            sequence: 7,
            detail,
            ..
        }) => assert!(detail.contains('/'), "{detail}"),
        other => panic!("expected a Message error, got {other:?}"),
    }
}
