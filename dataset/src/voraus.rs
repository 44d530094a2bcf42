//! voraus-AD parquet: the file format, a reader that loads the real files unchanged and a writer
//! for anything that can name the signals of its frames ([`SignalSource`]; the simulator is one).
//!
//! Layout (one row per frame): the meta columns `time` (f64, s since the sample started),
//! `sample` (i64), `anomaly` (bool), `category` (i64), `setting` (i64), `action` (u8),
//! `active` (i64), then 130 f64 signals: `robot_voltage`, `robot_current`, `io_current`,
//! `system_current`, and per axis 1..6 the 21 columns of [`AXIS_SIGNALS`]. The real file also
//! carries pandas' `index` column; we do not write it (pandas then makes the same RangeIndex).
//!
//! Where a writer's values come from is its source's business (the simulator derives the
//! signals it does not model physically, see `sentinel_sim::voraus`).

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, BooleanArray, Float64Array, Int64Array, RecordBatch, UInt8Array,
};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use sentinel_protocol::{InputChannels, InputSet, Rate, N_JOINTS};

use crate::frames::Frames;

use crate::labels::Category;

/// voraus-AD's `setting` of the training split (PRE_A).
pub const TRAIN_SETTING: i64 = 72;
/// `setting` Sentinel gives test normals (any value but 72 is test in voraus-AD).
pub const TEST_NORMAL_SETTING: i64 = 73;
/// `setting` Sentinel gives anomalies (the real excerpt's anomaly has setting 1).
pub const ANOMALY_SETTING: i64 = 1;

/// Per-axis signal columns, in file order (suffixed `_1` … `_6`).
pub use sentinel_protocol::inputs::AXIS_SIGNALS;

/// Robot-level signal columns, before the axes.
pub const ROBOT_SIGNALS: [&str; 4] = [
    "robot_voltage",
    "robot_current",
    "io_current",
    "system_current",
];

/// Why a voraus-AD file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum VorausError {
    /// The file could not be opened or created.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The parquet/arrow layer failed.
    #[error("{path}: parquet: {detail}")]
    Parquet {
        /// The file.
        path: String,
        /// What failed.
        detail: String,
    },
    /// A required column is absent.
    #[error("{path}: column {column:?} is missing")]
    MissingColumn {
        /// The file.
        path: String,
        /// The column.
        column: String,
    },
    /// A column has another type than voraus-AD's.
    #[error("{path}: column {column:?} has type {found}, expected {expected}")]
    WrongType {
        /// The file.
        path: String,
        /// The column.
        column: String,
        /// Type in the file.
        found: String,
        /// voraus-AD's type.
        expected: &'static str,
    },
}

/// The values of one frame, as the writer asks for them. Column names are voraus-AD's
/// ([`ROBOT_SIGNALS`], [`AXIS_SIGNALS`]).
pub trait SignalSource {
    /// The `time` column: seconds since the sample started.
    fn time_s(&self) -> f64;
    /// The `action` column: the task phase code.
    fn action(&self) -> u8;
    /// Robot-level signal `signal` (one of [`ROBOT_SIGNALS`]).
    fn robot_signal(&self, signal: &str) -> f64;
    /// Per-axis signal `signal` (one of [`AXIS_SIGNALS`]) of joint `joint` (0-based).
    fn axis_signal(&self, signal: &str, joint: usize) -> f64;
}

/// The values of `inputs` (reconstructed, then context) for each of `frames`: how any
/// [`SignalSource`] (the simulator's frames) becomes a model's input frames.
///
/// # Panics
/// If a name in `inputs` is not `<axis signal>_<axis>` (validated [`InputChannels`] never are).
pub fn select<F: SignalSource>(frames: &[F], inputs: &InputChannels) -> Frames {
    let columns: Vec<(&str, usize)> = inputs
        .all()
        .map(|name| {
            let (signal, axis) = name.rsplit_once('_').expect("a validated channel name");
            let axis: usize = axis.parse().expect("a validated channel name");
            (signal, axis - 1)
        })
        .collect();
    let mut out = Frames::new(inputs.n_reconstructed(), inputs.n_context());
    let mut row = vec![0f32; columns.len()];
    for f in frames {
        for (v, (signal, joint)) in row.iter_mut().zip(&columns) {
            *v = f.axis_signal(signal, *joint) as f32;
        }
        out.push(&row);
    }
    out
}

/// One sample for [`write()`]: its meta columns and its frames.
#[derive(Debug, Clone, Copy)]
pub struct SampleToWrite<'a, F> {
    /// `sample` id (unique within a file).
    pub id: i64,
    /// `category` (and `anomaly`: any category but normal).
    pub category: Category,
    /// `setting` ([`TRAIN_SETTING`] for the training split).
    pub setting: i64,
    /// The frames, in time order.
    pub frames: &'a [F],
}

/// The file's schema: meta columns then the 130 signals, dtypes as voraus-AD.
pub fn schema() -> Schema {
    let mut fields = vec![
        Field::new("time", DataType::Float64, false),
        Field::new("sample", DataType::Int64, false),
        Field::new("anomaly", DataType::Boolean, false),
        Field::new("category", DataType::Int64, false),
        Field::new("setting", DataType::Int64, false),
        Field::new("action", DataType::UInt8, false),
        Field::new("active", DataType::Int64, false),
    ];
    fields.extend(
        ROBOT_SIGNALS
            .iter()
            .map(|n| Field::new(*n, DataType::Float64, false)),
    );
    for axis in 1..=N_JOINTS {
        for s in AXIS_SIGNALS {
            fields.push(Field::new(format!("{s}_{axis}"), DataType::Float64, false));
        }
    }
    Schema::new(fields)
}

fn parquet_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> VorausError + '_ {
    move |e| VorausError::Parquet {
        path: path.display().to_string(),
        detail: e.to_string(),
    }
}

/// Writes samples as one voraus-AD parquet file (snappy, one row group per sample).
pub fn write<'a, F: SignalSource + 'a>(
    path: &Path,
    samples: impl IntoIterator<Item = SampleToWrite<'a, F>>,
) -> Result<(), VorausError> {
    let schema = Arc::new(schema());
    let file = File::create(path).map_err(|source| VorausError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut writer =
        ArrowWriter::try_new(file, schema.clone(), Some(props)).map_err(parquet_err(path))?;
    for s in samples {
        let frames = s.frames;
        let f64s = |v: Vec<f64>| Arc::new(Float64Array::from(v)) as ArrayRef;
        let n = frames.len();
        let mut columns: Vec<ArrayRef> = vec![
            f64s(frames.iter().map(|f| f.time_s()).collect()),
            Arc::new(Int64Array::from(vec![s.id; n])),
            Arc::new(BooleanArray::from(vec![s.category != Category::Normal; n])),
            Arc::new(Int64Array::from(vec![s.category as i64; n])),
            Arc::new(Int64Array::from(vec![s.setting; n])),
            Arc::new(UInt8Array::from(
                frames.iter().map(|f| f.action()).collect::<Vec<_>>(),
            )),
            Arc::new(Int64Array::from(vec![1i64; n])),
        ];
        for signal in ROBOT_SIGNALS {
            columns.push(f64s(
                frames.iter().map(|f| f.robot_signal(signal)).collect(),
            ));
        }
        for j in 0..N_JOINTS {
            for signal in AXIS_SIGNALS {
                columns.push(f64s(
                    frames.iter().map(|f| f.axis_signal(signal, j)).collect(),
                ));
            }
        }
        let batch =
            RecordBatch::try_new(schema.clone(), columns).map_err(|e| VorausError::Parquet {
                path: path.display().to_string(),
                detail: e.to_string(),
            })?;
        writer.write(&batch).map_err(parquet_err(path))?;
        writer.flush().map_err(parquet_err(path))?;
    }
    writer.close().map_err(parquet_err(path))?;
    Ok(())
}

/// A sample read from a voraus-AD file.
#[derive(Debug, Clone, PartialEq)]
pub struct VorausSample {
    /// `sample` id.
    pub id: i64,
    /// `category` (12 = normal).
    pub category: i64,
    /// `anomaly`.
    pub anomaly: bool,
    /// `setting` (72 = training split).
    pub setting: i64,
    /// `time` of each kept frame, s.
    pub time: Vec<f64>,
    /// `action` (the task phase code) of each kept frame.
    pub action: Vec<u8>,
    /// The inputs read ([`read_inputs`]) of each kept frame, reconstructed channels first.
    pub frames: Frames,
}

impl VorausSample {
    /// Whether it belongs to voraus-AD's training split (setting 72).
    pub fn is_train(&self) -> bool {
        self.setting == TRAIN_SETTING
    }
}

fn column<'a, T: Array + 'static>(
    batch: &'a RecordBatch,
    path: &Path,
    name: &str,
    expected: &'static str,
) -> Result<&'a T, VorausError> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| VorausError::MissingColumn {
            path: path.display().to_string(),
            column: name.into(),
        })?;
    col.as_any()
        .downcast_ref::<T>()
        .ok_or_else(|| VorausError::WrongType {
            path: path.display().to_string(),
            column: name.into(),
            found: col.data_type().to_string(),
            expected,
        })
}

/// Reads the 12 torques of a voraus-AD file ([`read_inputs`] with [`InputSet::Torques`]).
pub fn read(path: &Path, rate: Rate) -> Result<Vec<VorausSample>, VorausError> {
    read_inputs(path, rate, &InputSet::Torques.channels())
}

/// Reads a voraus-AD file (the real one or ours), the columns named by `inputs` (reconstructed,
/// then context), keeping every [`Rate::divider`]-th frame of each sample, counted from the
/// sample's first row.
pub fn read_inputs(
    path: &Path,
    rate: Rate,
    inputs: &InputChannels,
) -> Result<Vec<VorausSample>, VorausError> {
    let divider = rate.divider() as usize;
    let file = File::open(path).map_err(|source| VorausError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(parquet_err(path))?
        .build()
        .map_err(parquet_err(path))?;
    let mut samples: Vec<VorausSample> = Vec::new();
    let mut row_in_sample = 0usize;
    let mut frame = vec![0f32; inputs.width()];
    for batch in reader {
        let batch = batch.map_err(|e| VorausError::Parquet {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        let time = column::<Float64Array>(&batch, path, "time", "double")?;
        let sample = column::<Int64Array>(&batch, path, "sample", "int64")?;
        let anomaly = column::<BooleanArray>(&batch, path, "anomaly", "bool")?;
        let category = column::<Int64Array>(&batch, path, "category", "int64")?;
        let setting = column::<Int64Array>(&batch, path, "setting", "int64")?;
        let action = column::<UInt8Array>(&batch, path, "action", "uint8")?;
        let channels = inputs
            .all()
            .map(|n| column::<Float64Array>(&batch, path, n, "double"))
            .collect::<Result<Vec<_>, _>>()?;
        for r in 0..batch.num_rows() {
            let id = sample.value(r);
            if samples.last().is_none_or(|s| s.id != id) {
                samples.push(VorausSample {
                    id,
                    category: category.value(r),
                    anomaly: anomaly.value(r),
                    setting: setting.value(r),
                    time: Vec::new(),
                    action: Vec::new(),
                    frames: Frames::new(inputs.n_reconstructed(), inputs.n_context()),
                });
                row_in_sample = 0;
            }
            if row_in_sample.is_multiple_of(divider) {
                let s = samples.last_mut().expect("pushed above");
                s.time.push(time.value(r));
                s.action.push(action.value(r));
                for (v, column) in frame.iter_mut().zip(&channels) {
                    *v = column.value(r) as f32;
                }
                s.frames.push(&frame);
            }
            row_in_sample += 1;
        }
    }
    Ok(samples)
}
