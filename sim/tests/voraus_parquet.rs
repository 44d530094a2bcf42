//! voraus-AD parquet: the real excerpt loads unchanged, and our files have its schema and
//! round-trip.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::path::{Path, PathBuf};

use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::RobotId;
use sentinel_sim::dataset::{generate, DatasetSpec};
use sentinel_sim::voraus::{read, schema, write, VorausError};
use sentinel_sim::{RobotProfile, RobotSim, SimOptions};

fn excerpt() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/voraus-ad-sample.parquet")
}

#[test]
fn the_real_excerpt_loads_with_labels_and_channel_order() {
    let samples = read(&excerpt(), 100).unwrap();
    let ids: Vec<i64> = samples.iter().map(|s| s.id).collect();
    assert_eq!(ids, [12, 755, 1702, 1703]);
    let lens: Vec<usize> = samples.iter().map(|s| s.torques.len()).collect();
    assert_eq!(lens, [100, 100, 99, 99]);
    assert_eq!(
        (samples[0].category, samples[0].anomaly, samples[0].setting),
        (0, true, 1)
    );
    assert_eq!((samples[1].category, samples[1].anomaly), (12, false));
    assert!(samples[1].is_train() && samples[2].is_train() && !samples[3].is_train());
    // Channel order A1, B1, A2, ...: sample 755's means as computed independently with pyarrow.
    let mean = |c: usize| samples[1].torques.iter().map(|f| f[c] as f64).sum::<f64>() / 100.0;
    assert!((mean(2) - 29.170).abs() < 0.01, "A2 {}", mean(2));
    assert!((mean(3) - 29.294).abs() < 0.01, "B2 {}", mean(3));
    assert!((mean(4) + 32.636).abs() < 0.01, "A3 {}", mean(4));
    // Lower rates keep every n-th frame.
    for (rate, n) in [(50, 50), (25, 25), (10, 10)] {
        assert_eq!(read(&excerpt(), rate).unwrap()[0].torques.len(), n);
    }
    assert!(matches!(
        read(&excerpt(), 33),
        Err(VorausError::Rate { .. })
    ));
}

#[test]
fn our_files_have_the_real_schema_and_round_trip() {
    let real = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(excerpt()).unwrap())
        .unwrap()
        .schema()
        .clone();
    let ours = schema();
    // Same names and dtypes in the same order; the real file adds pandas' "index" first.
    let real_fields: Vec<(String, String)> = real
        .fields()
        .iter()
        .filter(|f| f.name() != "index")
        .map(|f| (f.name().clone(), f.data_type().to_string()))
        .collect();
    let our_fields: Vec<(String, String)> = ours
        .fields()
        .iter()
        .map(|f| (f.name().clone(), f.data_type().to_string()))
        .collect();
    assert_eq!(our_fields, real_fields);
    assert_eq!(our_fields.len(), 137);

    let profile = RobotProfile::sample(
        RobotId::new("arm-01").unwrap(),
        &mut StdRng::seed_from_u64(1),
    );
    let data = generate(
        &mut RobotSim::new(profile, 1, SimOptions::default()),
        &DatasetSpec {
            train: 3,
            test_normal: 2,
            test_per_category: 1,
            seed: 1,
        },
    );
    let dir = std::env::temp_dir().join(format!("sentinel-voraus-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("sim.parquet");
    write(&path, &data).unwrap();
    let back = read(&path, 100).unwrap();
    assert_eq!(back.len(), data.len());
    for (b, d) in back.iter().zip(&data) {
        assert_eq!(b.id, d.id);
        assert_eq!(b.category, d.sample.category as i64);
        assert_eq!(b.setting, d.setting);
        let torques: Vec<[f32; 12]> = d.sample.frames.iter().map(|f| f.torques()).collect();
        assert_eq!(b.torques, torques);
    }
    // Same seed, same bytes.
    let again = dir.join("again.parquet");
    write(&again, &data).unwrap();
    assert_eq!(
        std::fs::read(&path).unwrap(),
        std::fs::read(&again).unwrap()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn missing_files_columns_and_wrong_types_are_typed_errors() {
    let err = read(Path::new("/nonexistent.parquet"), 100).unwrap_err();
    assert!(matches!(err, VorausError::Io { .. }));

    use arrow_array::{Float64Array, Int64Array, RecordBatch};
    use std::sync::Arc;
    let dir = std::env::temp_dir().join(format!("sentinel-voraus-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let write_batch = |name: &str, batch: RecordBatch| {
        let path = dir.join(name);
        let mut w = parquet::arrow::ArrowWriter::try_new(
            std::fs::File::create(&path).unwrap(),
            batch.schema(),
            None,
        )
        .unwrap();
        w.write(&batch).unwrap();
        w.close().unwrap();
        path
    };
    let only_time =
        RecordBatch::try_from_iter([("time", Arc::new(Float64Array::from(vec![0.0])) as _)])
            .unwrap();
    let err = read(&write_batch("a.parquet", only_time), 100).unwrap_err();
    assert!(
        matches!(err, VorausError::MissingColumn { ref column, .. } if column == "sample"),
        "{err}"
    );
    let int_time =
        RecordBatch::try_from_iter([("time", Arc::new(Int64Array::from(vec![0])) as _)]).unwrap();
    let err = read(&write_batch("b.parquet", int_time), 100).unwrap_err();
    assert!(
        matches!(err, VorausError::WrongType { ref column, .. } if column == "time"),
        "{err}"
    );
    std::fs::write(dir.join("c.parquet"), b"not parquet").unwrap();
    assert!(matches!(
        read(&dir.join("c.parquet"), 100),
        Err(VorausError::Parquet { .. })
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}
