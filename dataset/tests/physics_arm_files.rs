//! The second data source (tools/physics-arm: a UR5 in MuJoCo) writes files our voraus-AD
//! reader accepts, with voraus-AD's columns and dtypes in its order, its splits and every
//! category. Runs the generator as a user would (`python3 -m physics_arm`); scripts/test.sh
//! installs mujoco, example-robot-data and pyarrow.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use parquet::file::reader::{FileReader, SerializedFileReader};
use sentinel_dataset::voraus::{
    columns, read, read_inputs, ColumnType, ANOMALY_SETTING, TEST_NORMAL_SETTING, TRAIN_SETTING,
};
use sentinel_dataset::{Category, Rate};
use sentinel_protocol::InputSet;

fn generate(out: &Path, extra: &[&str]) {
    let tool = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/physics-arm");
    let status = Command::new("python3")
        .args(["-m", "physics_arm", "--out"])
        .arg(out)
        .args([
            "--train",
            "3",
            "--test-normals",
            "2",
            "--per-category",
            "1",
            "--jobs",
            "2",
        ])
        .args(extra)
        .env("PYTHONPATH", &tool)
        .status()
        .expect("python3 runs");
    assert!(status.success(), "the generator failed: {status}");
}

#[test]
fn the_physics_arm_writes_voraus_ad_files_our_reader_accepts() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ur5.parquet");
    generate(&path, &["--seed", "3"]);

    // voraus-AD's 137 columns, names and dtypes in its order (the real excerpt's, as
    // dataset/tests/voraus_parquet.rs checks `columns()` against).
    let reader = SerializedFileReader::new(std::fs::File::open(&path).unwrap()).unwrap();
    let schema = reader.metadata().file_metadata().schema_descr_ptr();
    let found: Vec<(String, Option<ColumnType>)> = schema
        .columns()
        .iter()
        .map(|c| (c.name().to_owned(), ColumnType::of(c)))
        .collect();
    let expected: Vec<(String, Option<ColumnType>)> =
        columns().into_iter().map(|(n, t)| (n, Some(t))).collect();
    assert_eq!(found, expected);

    // The splits and every category, one sample each, in recording order.
    let samples = read(&path, Rate::Hz100).unwrap();
    assert_eq!(samples.len(), 3 + 2 + 12);
    let mut by_setting: BTreeMap<i64, Vec<i64>> = BTreeMap::new();
    for s in &samples {
        by_setting.entry(s.setting).or_default().push(s.category);
        assert_eq!(s.anomaly, s.category != Category::Normal as i64);
        // A pick-and-place cycle of about 10 s at 100 Hz, every phase present.
        assert!(
            (900..1300).contains(&s.frames.len()),
            "{} frames",
            s.frames.len()
        );
        let mut phases = s.action.clone();
        phases.dedup();
        assert_eq!(phases, (0..9).collect::<Vec<u8>>(), "sample {}", s.id);
        assert!(s.frames.iter().all(|f| f.iter().all(|v| v.is_finite())));
    }
    assert_eq!(by_setting[&TRAIN_SETTING], vec![12; 3]);
    assert_eq!(by_setting[&TEST_NORMAL_SETTING], vec![12; 2]);
    let mut anomalies = by_setting[&ANOMALY_SETTING].clone();
    anomalies.sort_unstable();
    assert_eq!(anomalies, (0..12).collect::<Vec<i64>>());

    // The default inputs read by name, and the torques are an arm's: the shoulder (axis 2)
    // holds the arm against gravity, the wrists far less.
    let inputs = InputSet::default().channels();
    let with_context = read_inputs(&path, Rate::Hz100, &inputs).unwrap();
    assert_eq!(with_context[0].frames.n_context(), inputs.n_context());
    let mean_abs = |channel: usize| {
        let f = &samples[0].frames;
        f.iter()
            .map(|row| f64::from(row[channel]).abs())
            .sum::<f64>()
            / f.len() as f64
    };
    let (shoulder_a, wrist_a) = (mean_abs(2), mean_abs(8));
    assert!(
        shoulder_a > 10.0 && shoulder_a > 10.0 * wrist_a,
        "shoulder {shoulder_a} N m against wrist {wrist_a} N m"
    );

    // Reproducible: the same seed writes the same torques.
    let again = dir.path().join("again.parquet");
    generate(&again, &["--seed", "3"]);
    assert_eq!(read(&again, Rate::Hz100).unwrap(), samples);
}
