//! voraus-AD parquet: the real excerpt loads unchanged, and our files have its schema and
//! round-trip.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::path::{Path, PathBuf};

use parquet::file::reader::{FileReader, SerializedFileReader};
use sentinel_dataset::voraus::{
    columns, read, read_inputs, write, ColumnType, SampleToWrite, SignalSource, VorausError,
    ANOMALY_SETTING, TRAIN_SETTING,
};
use sentinel_dataset::{Category, Rate};
use sentinel_protocol::InputChannels;

fn excerpt() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/voraus-ad-sample.parquet")
}

#[test]
fn the_real_excerpt_loads_with_labels_and_channel_order() {
    let samples = read(&excerpt(), Rate::Hz100).unwrap();
    let ids: Vec<i64> = samples.iter().map(|s| s.id).collect();
    assert_eq!(ids, [12, 755, 1702, 1703]);
    let lens: Vec<usize> = samples.iter().map(|s| s.frames.len()).collect();
    assert_eq!(lens, [100, 100, 99, 99]);
    assert_eq!(
        (samples[0].category, samples[0].anomaly, samples[0].setting),
        (0, true, 1)
    );
    assert_eq!((samples[1].category, samples[1].anomaly), (12, false));
    assert!(samples[1].is_train() && samples[2].is_train() && !samples[3].is_train());
    // Channel order A1, B1, A2, ...: sample 755's means as computed independently with pyarrow.
    let mean = |c: usize| samples[1].frames.iter().map(|f| f[c] as f64).sum::<f64>() / 100.0;
    assert!((mean(2) - 29.170).abs() < 0.01, "A2 {}", mean(2));
    assert!((mean(3) - 29.294).abs() < 0.01, "B2 {}", mean(3));
    assert!((mean(4) + 32.636).abs() < 0.01, "A3 {}", mean(4));
    // Lower rates keep every n-th frame.
    for (rate, n) in [(Rate::Hz50, 50), (Rate::Hz25, 25), (Rate::Hz10, 10)] {
        assert_eq!(read(&excerpt(), rate).unwrap()[0].frames.len(), n);
    }
}

#[test]
fn the_real_excerpt_gives_its_kinematics_as_context_in_the_sets_order() {
    let inputs = sentinel_protocol::InputSet::TorquesKinematics.channels();
    let samples = read_inputs(&excerpt(), Rate::Hz100, &inputs).unwrap();
    let s = &samples[1];
    assert_eq!((s.frames.n_reconstructed(), s.frames.n_context()), (12, 12));
    assert_eq!(
        s.frames.without_context(),
        read(&excerpt(), Rate::Hz100).unwrap()[1].frames
    );
    // Each joint's velocity column is the derivative of its position column (100 Hz): what
    // proves the context is read by name, positions first, in joint order.
    for j in 0..6 {
        let pos: Vec<f64> = s.frames.iter().map(|f| f64::from(f[12 + j])).collect();
        let vel: Vec<f64> = s.frames.iter().map(|f| f64::from(f[18 + j])).collect();
        let slope: Vec<f64> = pos.windows(2).map(|p| (p[1] - p[0]) * 100.0).collect();
        let err = slope
            .iter()
            .zip(&vel)
            .map(|(a, b)| (a - b).abs())
            .sum::<f64>()
            / slope.len() as f64;
        let size = vel.iter().map(|v| v.abs()).sum::<f64>() / vel.len() as f64;
        assert!(
            err <= 0.1 * size + 1e-3,
            "joint {}: |d pos/dt - vel| {err} vs |vel| {size}",
            j + 1
        );
    }
    let missing = InputChannels {
        reconstructed: vec!["torque_sensor_a_1".into()],
        context: vec!["joint_position_7".into()],
    };
    assert!(matches!(
        read_inputs(&excerpt(), Rate::Hz100, &missing),
        Err(VorausError::MissingColumn { column, .. }) if column == "joint_position_7"
    ));
}

#[test]
fn our_files_have_the_real_schema_and_any_source_round_trips() {
    let columns_of = |path: &Path| -> Vec<(String, Option<ColumnType>)> {
        let reader = SerializedFileReader::new(std::fs::File::open(path).unwrap()).unwrap();
        let schema = reader.metadata().file_metadata().schema_descr_ptr();
        schema
            .columns()
            .iter()
            .map(|c| (c.name().to_owned(), ColumnType::of(c)))
            .filter(|(name, _)| name != "index")
            .collect()
    };
    // Same names and dtypes in the same order; the real file adds pandas' "index" first.
    let real_fields = columns_of(&excerpt());
    let our_fields: Vec<(String, Option<ColumnType>)> =
        columns().into_iter().map(|(n, t)| (n, Some(t))).collect();
    assert_eq!(our_fields, real_fields);
    assert_eq!(our_fields.len(), 137);

    // Any source round-trips: a synthetic one whose every value names its column.
    struct Synthetic(f64);
    impl SignalSource for Synthetic {
        fn time_s(&self) -> f64 {
            self.0
        }
        fn action(&self) -> u8 {
            self.0 as u8 % 9
        }
        fn robot_signal(&self, _: &str) -> f64 {
            -self.0
        }
        fn axis_signal(&self, signal: &str, joint: usize) -> f64 {
            let sensor = match signal {
                "torque_sensor_a" => 0.25,
                "torque_sensor_b" => 0.5,
                _ => 0.0,
            };
            self.0 * 10.0 + joint as f64 + sensor
        }
    }
    let frames: Vec<Synthetic> = (0..25).map(|t| Synthetic(t as f64)).collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("synthetic.parquet");
    let samples = [
        SampleToWrite {
            id: 3,
            category: Category::Normal,
            setting: TRAIN_SETTING,
            frames: &frames,
        },
        SampleToWrite {
            id: 4,
            category: Category::CanWeight,
            setting: ANOMALY_SETTING,
            frames: &frames[..10],
        },
    ];
    write(&path, samples).unwrap();
    let back = read(&path, Rate::Hz100).unwrap();
    assert_eq!(back.len(), 2);
    assert_eq!(
        (back[0].id, back[0].category, back[0].anomaly),
        (3, 12, false)
    );
    assert_eq!(
        (back[1].id, back[1].category, back[1].anomaly),
        (4, 7, true)
    );
    assert!(back[0].is_train() && !back[1].is_train());
    assert_eq!(back[1].frames.len(), 10);
    // Channel order A1, B1, A2, …: channel 2c is sensor A of joint c, 2c+1 sensor B.
    assert_eq!(back[0].frames.frame(2)[0..4], [20.25, 20.5, 21.25, 21.5]);
    assert_eq!(
        read(&path, Rate::Hz25).unwrap()[0].time,
        [0.0, 4.0, 8.0, 12.0, 16.0, 20.0, 24.0]
    );
}

#[test]
fn missing_files_columns_and_wrong_types_are_typed_errors() {
    let err = read(Path::new("/nonexistent.parquet"), Rate::Hz100).unwrap_err();
    assert!(matches!(err, VorausError::Io { .. }));

    use parquet::data_type::{DoubleType, Int64Type};
    use parquet::file::writer::SerializedFileWriter;
    use std::sync::Arc;
    let dir = tempfile::tempdir().unwrap();
    let dir = dir.path();
    // A one-row file whose only column is `time`, of type `time_type`.
    let write_time = |name: &str, time_type: &str| {
        let path = dir.join(name);
        let schema = parquet::schema::parser::parse_message_type(&format!(
            "message schema {{ required {time_type} time; }}"
        ))
        .unwrap();
        let file = std::fs::File::create(&path).unwrap();
        let mut w = SerializedFileWriter::new(file, Arc::new(schema), Default::default()).unwrap();
        let mut group = w.next_row_group().unwrap();
        let mut column = group.next_column().unwrap().unwrap();
        if time_type == "double" {
            column
                .typed::<DoubleType>()
                .write_batch(&[0.0], None, None)
                .unwrap();
        } else {
            column
                .typed::<Int64Type>()
                .write_batch(&[0], None, None)
                .unwrap();
        }
        column.close().unwrap();
        group.close().unwrap();
        w.close().unwrap();
        path
    };
    let err = read(&write_time("a.parquet", "double"), Rate::Hz100).unwrap_err();
    assert!(
        matches!(err, VorausError::MissingColumn { ref column, .. } if column == "sample"),
        "{err}"
    );
    let err = read(&write_time("b.parquet", "int64"), Rate::Hz100).unwrap_err();
    assert!(
        matches!(err, VorausError::WrongType { ref column, .. } if column == "time"),
        "{err}"
    );
    std::fs::write(dir.join("c.parquet"), b"not parquet").unwrap();
    assert!(matches!(
        read(&dir.join("c.parquet"), Rate::Hz100),
        Err(VorausError::Parquet { .. })
    ));
}
