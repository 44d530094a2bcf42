//! An alarm's clip: made from frames and the bundle that raised it, read back by the official
//! `mcap` Python package (installed by scripts/test.sh), its reconstruction the scorer's.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::path::Path;
use std::process::Command;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_protocol::{
    test_util, AlarmEvent, AlarmState, InputSet, RobotId, TrainerKey, TrustedKeys, UnsignedBundle,
    VerifiedBundle,
};
use sentinel_scorer::Scorer;
use sentinel_trainer::clips::{build, ClipError, ClipFrames};

const PERIOD_NS: f64 = 10_000_000.0;
const FIRST_NS: u64 = 1_766_000_000_000_000_000;

fn bundle() -> VerifiedBundle {
    let robot = RobotId::new("arm-03").unwrap();
    let mut manifest = test_util::with_inputs(
        test_util::manifest(robot, 4, 30),
        &InputSet::default().channels(),
    );
    manifest.joints = (1..=6).map(|j| format!("joint_{j}")).collect();
    let weights = test_util::random_weights(&manifest, &mut StdRng::seed_from_u64(3));
    let key = TrainerKey::from_seed([2; 32]);
    UnsignedBundle::new(manifest, weights)
        .unwrap()
        .sign(&key)
        .verify(&TrustedKeys::new([key.public_key()]), &Default::default())
        .unwrap()
}

fn frames(bundle: &VerifiedBundle, n: usize) -> ClipFrames {
    let width = bundle.manifest.inputs().width();
    let mut rng = StdRng::seed_from_u64(9);
    ClipFrames {
        values: (0..n * width).map(|_| rng.gen_range(-3.0..3.0)).collect(),
        first_ns: FIRST_NS,
        period_ns: PERIOD_NS,
    }
}

/// The alarm of the window ending at frame `end`.
fn alarm(bundle: &VerifiedBundle, end: usize) -> AlarmEvent {
    let length = bundle.manifest.window.length as usize;
    AlarmEvent {
        robot: bundle.manifest.robot.clone(),
        state: AlarmState::Raised,
        window_start_ns: FIRST_NS + ((end + 1 - length) as f64 * PERIOD_NS) as u64,
        window_end_ns: FIRST_NS + (end as f64 * PERIOD_NS) as u64,
        score: 7.5,
        threshold: 3.0,
        channel_contributions: vec![1.0 / 12.0; 12],
        model_version: 4,
    }
}

#[test]
fn the_python_mcap_reader_opens_a_clip_whose_reconstruction_is_the_scorers() {
    let bundle = bundle();
    let (length, stride) = (30usize, 10usize);
    assert_eq!(bundle.manifest.window.stride as usize, stride);
    let frames = frames(&bundle, 1500);
    let alarm_end = 1004;
    let clip = build(&alarm(&bundle, alarm_end), &bundle, &frames).unwrap();
    assert_eq!(clip.frames, 1500);
    // Windows end on 1004 - 10k from the first full one (frame 34) to the last (1494).
    assert_eq!(clip.windows, (1494 - 34) / stride + 1);

    // The scorer, fed the same windows in the same order, gives what the clip holds.
    let width = bundle.manifest.inputs().width();
    let n = bundle.manifest.channels.len();
    let m = &bundle.manifest;
    let mut scorer = Scorer::from_bundle(&bundle).unwrap();
    let mut expected = Vec::new();
    let mut expected_score = 0.0;
    for end in (34..1500).step_by(stride) {
        let score = scorer
            .score(&frames.values[(end + 1 - length) * width..(end + 1) * width])
            .unwrap();
        if end == alarm_end {
            expected_score = score.score;
            expected = scorer
                .reconstruction()
                .iter()
                .enumerate()
                .map(|(i, x)| x * m.normalization.std[i % n] + m.normalization.mean[i % n])
                .collect::<Vec<f32>>();
        }
    }
    assert_eq!(clip.alarm_window_score, expected_score);

    // 15 s of 30 inputs (random, so hardly compressible): 851 kB here; the default bound of
    // 256 MiB per robot holds the default 100 clips with room to spare.
    assert!(clip.bytes.len() < 1 << 20, "{} bytes", clip.bytes.len());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("clip.mcap");
    std::fs::write(&path, &clip.bytes).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_clip.py");
    let alarm_end_ns = FIRST_NS + (alarm_end as f64 * PERIOD_NS) as u64;
    let out = Command::new("python3")
        .arg(&script)
        .arg(&path)
        .arg(alarm_end_ns.to_string())
        .output()
        .expect("python3 runs (scripts/test.sh installs the mcap package)");
    assert!(
        out.status.success(),
        "the mcap reader failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let found: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(found["counts"]["/torque"], 1500);
    // Every frame from the first window's first (5) to the last window's last (1494) has its
    // reconstruction.
    assert_eq!(found["counts"]["/reconstruction"], 1494 - 5 + 1);
    assert_eq!(found["counts"]["/window"], clip.windows);
    assert_eq!(found["metadata"]["robot"], "arm-03");
    assert_eq!(found["metadata"]["model_version"], "4");
    assert_eq!(found["metadata"]["window_end_ns"], alarm_end_ns.to_string());
    assert_eq!(found["message_encodings"], serde_json::json!(["json"]));
    assert_eq!(found["schema_encodings"], serde_json::json!(["jsonschema"]));
    // The onset is inside the clip, with time before and after it.
    let (start, end) = (
        found["log_time_range"][0].as_u64().unwrap(),
        found["log_time_range"][1].as_u64().unwrap(),
    );
    assert!(start < alarm_end_ns && alarm_end_ns < end);
    let window = &found["alarm_window"];
    assert_eq!(window["score"].as_f64().unwrap() as f32, expected_score);
    let got: Vec<f32> = window["reconstruction"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|step| {
            step.as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
        })
        .collect();
    assert_eq!(got.len(), length * n);
    for (g, e) in got.iter().zip(&expected) {
        assert!((g - e).abs() <= 1e-5 * e.abs().max(1.0), "{g} vs {e}");
    }
    // The per-frame plot series of the alarm's last frame is that window's last step.
    let at_end = &found["reconstructed_at_alarm_end"];
    let last_step: Vec<f32> = m
        .channels
        .iter()
        .map(|c| at_end[c].as_f64().unwrap() as f32)
        .collect();
    for (g, e) in last_step.iter().zip(&expected[(length - 1) * n..]) {
        assert!((g - e).abs() <= 1e-5 * e.abs().max(1.0), "{g} vs {e}");
    }
    assert_eq!(window["joint_contributions"].as_object().unwrap().len(), 6);
}

#[test]
fn an_alarm_whose_window_is_not_stored_gets_a_typed_error() {
    let bundle = bundle();
    let frames = frames(&bundle, 200);
    let mut before_the_frames = alarm(&bundle, 100);
    before_the_frames.window_end_ns = FIRST_NS - 1_000_000_000;
    // Too early for a whole window, after the last frame, before the first.
    for alarm in [alarm(&bundle, 29), alarm(&bundle, 5000), before_the_frames] {
        let mut early = alarm.clone();
        early.window_end_ns -= PERIOD_NS as u64;
        match build(&early, &bundle, &frames) {
            Err(e @ ClipError::OnsetOutside { .. }) => assert_eq!(e.label(), "frames_missing"),
            other => panic!("{alarm:?}: {other:?}"),
        }
    }
    let mut torn = frames.clone();
    torn.values.pop();
    assert!(matches!(
        build(&alarm(&bundle, 100), &bundle, &torn),
        Err(ClipError::Shape { .. })
    ));
}

/// The field at `path` (`a.b.c`) of a JSON message.
fn field<'a>(message: &'a serde_json::Value, path: &str) -> Option<&'a serde_json::Value> {
    path.split('.').try_fold(message, |v, key| v.get(key))
}

#[test]
fn the_foxglove_layout_plots_only_fields_a_clip_has() {
    let mut bundle = bundle();
    // The standard layout names no joints: the clip names them joint_1..joint_6.
    bundle.manifest.joints.clear();
    let frames = frames(&bundle, 400);
    let clip = build(&alarm(&bundle, 300), &bundle, &frames).unwrap();
    let mut first: std::collections::BTreeMap<String, serde_json::Value> = Default::default();
    let mut schemas: std::collections::BTreeMap<String, serde_json::Value> = Default::default();
    for message in mcap::MessageStream::new(&clip.bytes).unwrap() {
        let message = message.unwrap();
        let schema = message.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        schemas
            .entry(message.channel.topic.clone())
            .or_insert_with(|| serde_json::from_slice(&schema.data).unwrap());
        first
            .entry(message.channel.topic.clone())
            .or_insert_with(|| serde_json::from_slice(&message.data).unwrap());
    }
    let layout_file =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../dashboards/foxglove-clip-layout.json");
    let layout: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(layout_file).unwrap()).unwrap();
    let mut checked = 0;
    for (panel, config) in layout["configById"].as_object().unwrap() {
        let paths = config["paths"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|p| p["value"].as_str().unwrap());
        let topics = config["topicPath"].as_str().into_iter();
        for path in paths.chain(topics) {
            let (topic, rest) = match path[1..].split_once('.') {
                Some((topic, rest)) => (format!("/{topic}"), Some(rest)),
                None => (path.to_owned(), None),
            };
            let message = first
                .get(&topic)
                .unwrap_or_else(|| panic!("{panel}: no topic {topic}"));
            if let Some(rest) = rest {
                assert!(
                    field(message, rest).is_some_and(|v| v.is_number()),
                    "{panel}: {path}"
                );
                // The schema names it too, as a number: Foxglove offers it without setup.
                let declared = rest
                    .split('.')
                    .try_fold(&schemas[&topic], |s, key| s.get("properties")?.get(key));
                assert_eq!(
                    declared.map(|d| &d["type"]),
                    Some(&serde_json::json!("number")),
                    "{panel}: {path}"
                );
            }
            checked += 1;
        }
    }
    assert!(checked >= 6 * 4 + 2 + 6, "{checked} paths checked");
}
