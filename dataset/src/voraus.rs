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

use parquet::basic::{Compression, ConvertedType, LogicalType, Repetition, Type as PhysicalType};
use parquet::column::reader::get_typed_column_reader;
use parquet::data_type::{BoolType, DataType, DoubleType, Int32Type, Int64Type};
use parquet::file::properties::WriterProperties;
use parquet::file::reader::{FileReader, RowGroupReader, SerializedFileReader};
use parquet::file::writer::{SerializedColumnWriter, SerializedFileWriter};
use parquet::schema::types::{ColumnDescriptor, Type};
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
    /// The parquet layer failed.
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

/// A column's type, as pandas names it in voraus-AD.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColumnType {
    /// `float64`: parquet DOUBLE.
    Double,
    /// `int64`: parquet INT64.
    Int64,
    /// `bool`: parquet BOOLEAN.
    Bool,
    /// `uint8`: parquet INT32 annotated as an unsigned 8-bit integer.
    UInt8,
}

impl ColumnType {
    /// pandas' name of the type.
    pub fn name(self) -> &'static str {
        match self {
            ColumnType::Double => "double",
            ColumnType::Int64 => "int64",
            ColumnType::Bool => "bool",
            ColumnType::UInt8 => "uint8",
        }
    }

    fn physical(self) -> PhysicalType {
        match self {
            ColumnType::Double => PhysicalType::DOUBLE,
            ColumnType::Int64 => PhysicalType::INT64,
            ColumnType::Bool => PhysicalType::BOOLEAN,
            ColumnType::UInt8 => PhysicalType::INT32,
        }
    }

    /// The type of a file's column, if it is one of voraus-AD's.
    pub fn of(column: &ColumnDescriptor) -> Option<ColumnType> {
        let uint8 = matches!(
            column.logical_type_ref(),
            Some(LogicalType::Integer {
                bit_width: 8,
                is_signed: false
            })
        ) || column.converted_type() == ConvertedType::UINT_8;
        match column.physical_type() {
            PhysicalType::DOUBLE => Some(ColumnType::Double),
            PhysicalType::INT64 => Some(ColumnType::Int64),
            PhysicalType::BOOLEAN => Some(ColumnType::Bool),
            PhysicalType::INT32 if uint8 => Some(ColumnType::UInt8),
            _ => None,
        }
    }
}

/// The file's columns in order: meta columns then the 130 signals, dtypes as voraus-AD.
pub fn columns() -> Vec<(String, ColumnType)> {
    let mut columns: Vec<(String, ColumnType)> = [
        ("time", ColumnType::Double),
        ("sample", ColumnType::Int64),
        ("anomaly", ColumnType::Bool),
        ("category", ColumnType::Int64),
        ("setting", ColumnType::Int64),
        ("action", ColumnType::UInt8),
        ("active", ColumnType::Int64),
    ]
    .into_iter()
    .map(|(name, ty)| (name.to_owned(), ty))
    .collect();
    columns.extend(
        ROBOT_SIGNALS
            .iter()
            .map(|n| ((*n).to_owned(), ColumnType::Double)),
    );
    for axis in 1..=N_JOINTS {
        for s in AXIS_SIGNALS {
            columns.push((format!("{s}_{axis}"), ColumnType::Double));
        }
    }
    columns
}

fn message_type(columns: &[(String, ColumnType)]) -> parquet::errors::Result<Type> {
    let fields = columns
        .iter()
        .map(|(name, ty)| {
            let logical = (*ty == ColumnType::UInt8).then_some(LogicalType::Integer {
                bit_width: 8,
                is_signed: false,
            });
            Type::primitive_type_builder(name, ty.physical())
                .with_repetition(Repetition::REQUIRED)
                .with_logical_type(logical)
                .build()
                .map(Arc::new)
        })
        .collect::<parquet::errors::Result<Vec<_>>>()?;
    Type::group_type_builder("schema")
        .with_fields(fields)
        .build()
}

fn parquet_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> VorausError + '_ {
    move |e| VorausError::Parquet {
        path: path.display().to_string(),
        detail: e.to_string(),
    }
}

/// Writes one column of `values` into the row group's next column.
fn write_column<T: DataType>(
    mut column: SerializedColumnWriter<'_>,
    values: &[T::T],
) -> parquet::errors::Result<()> {
    column.typed::<T>().write_batch(values, None, None)?;
    column.close()
}

/// Writes samples as one voraus-AD parquet file (snappy, one row group per sample).
pub fn write<'a, F: SignalSource + 'a>(
    path: &Path,
    samples: impl IntoIterator<Item = SampleToWrite<'a, F>>,
) -> Result<(), VorausError> {
    let columns = columns();
    let schema = Arc::new(message_type(&columns).map_err(parquet_err(path))?);
    let file = File::create(path).map_err(|source| VorausError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut writer =
        SerializedFileWriter::new(file, schema, Arc::new(props)).map_err(parquet_err(path))?;
    for s in samples {
        write_sample(&mut writer, &s).map_err(parquet_err(path))?;
    }
    writer.close().map_err(parquet_err(path))?;
    Ok(())
}

/// One sample as one row group, its columns in [`columns`] order.
fn write_sample<F: SignalSource>(
    writer: &mut SerializedFileWriter<File>,
    s: &SampleToWrite<'_, F>,
) -> parquet::errors::Result<()> {
    let frames = s.frames;
    let n = frames.len();
    let signals = ROBOT_SIGNALS.len();
    let mut row_group = writer.next_row_group()?;
    let mut index = 0;
    while let Some(column) = row_group.next_column()? {
        match index {
            0 => write_column::<DoubleType>(
                column,
                &frames.iter().map(|f| f.time_s()).collect::<Vec<_>>(),
            )?,
            1 => write_column::<Int64Type>(column, &vec![s.id; n])?,
            2 => write_column::<BoolType>(column, &vec![s.category != Category::Normal; n])?,
            3 => write_column::<Int64Type>(column, &vec![s.category as i64; n])?,
            4 => write_column::<Int64Type>(column, &vec![s.setting; n])?,
            5 => write_column::<Int32Type>(
                column,
                &frames
                    .iter()
                    .map(|f| i32::from(f.action()))
                    .collect::<Vec<_>>(),
            )?,
            6 => write_column::<Int64Type>(column, &vec![1i64; n])?,
            i if i < 7 + signals => {
                let signal = ROBOT_SIGNALS[i - 7];
                write_column::<DoubleType>(
                    column,
                    &frames
                        .iter()
                        .map(|f| f.robot_signal(signal))
                        .collect::<Vec<_>>(),
                )?;
            }
            i => {
                let k = i - 7 - signals;
                let (joint, signal) =
                    (k / AXIS_SIGNALS.len(), AXIS_SIGNALS[k % AXIS_SIGNALS.len()]);
                write_column::<DoubleType>(
                    column,
                    &frames
                        .iter()
                        .map(|f| f.axis_signal(signal, joint))
                        .collect::<Vec<_>>(),
                )?;
            }
        }
        index += 1;
    }
    row_group.close()?;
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

/// The index of column `name` in the file, checked to be of type `expected`.
fn column_index(
    reader: &SerializedFileReader<File>,
    path: &Path,
    name: &str,
    expected: ColumnType,
) -> Result<usize, VorausError> {
    let schema = reader.metadata().file_metadata().schema_descr();
    let (index, column) = schema
        .columns()
        .iter()
        .enumerate()
        .find(|(_, c)| c.path().parts() == [name])
        .ok_or_else(|| VorausError::MissingColumn {
            path: path.display().to_string(),
            column: name.into(),
        })?;
    if ColumnType::of(column) != Some(expected) {
        return Err(VorausError::WrongType {
            path: path.display().to_string(),
            column: name.into(),
            found: ColumnType::of(column).map_or_else(
                || {
                    format!(
                        "{} ({:?})",
                        column.physical_type(),
                        column.logical_type_ref()
                    )
                },
                |t| t.name().to_owned(),
            ),
            expected: expected.name(),
        });
    }
    Ok(index)
}

/// Every value of column `index` in a row group of `rows` rows (which must hold no nulls).
fn read_column<T: DataType>(
    row_group: &dyn RowGroupReader,
    index: usize,
    rows: usize,
) -> parquet::errors::Result<Vec<T::T>> {
    let mut reader = get_typed_column_reader::<T>(row_group.get_column_reader(index)?);
    let (mut values, mut levels) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
    let mut records = 0;
    while records < rows {
        let (read, _, _) =
            reader.read_records(rows - records, Some(&mut levels), None, &mut values)?;
        if read == 0 {
            break;
        }
        records += read;
    }
    if values.len() != rows {
        return Err(parquet::errors::ParquetError::General(format!(
            "column {index}: {} values in a row group of {rows} rows (voraus-AD has no nulls)",
            values.len()
        )));
    }
    Ok(values)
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
    let reader = SerializedFileReader::new(file).map_err(parquet_err(path))?;
    let meta = ["time", "sample", "anomaly", "category", "setting", "action"];
    let types = [
        ColumnType::Double,
        ColumnType::Int64,
        ColumnType::Bool,
        ColumnType::Int64,
        ColumnType::Int64,
        ColumnType::UInt8,
    ];
    let meta_index = meta
        .iter()
        .zip(types)
        .map(|(name, ty)| column_index(&reader, path, name, ty))
        .collect::<Result<Vec<_>, _>>()?;
    let channel_index = inputs
        .all()
        .map(|name| column_index(&reader, path, name, ColumnType::Double))
        .collect::<Result<Vec<_>, _>>()?;
    let mut samples: Vec<VorausSample> = Vec::new();
    let mut row_in_sample = 0usize;
    let mut frame = vec![0f32; inputs.width()];
    for g in 0..reader.num_row_groups() {
        let row_group = reader.get_row_group(g).map_err(parquet_err(path))?;
        let rows = usize::try_from(row_group.metadata().num_rows()).unwrap_or(0);
        let group = &*row_group;
        let read = |i: usize| -> Result<Vec<f64>, VorausError> {
            read_column::<DoubleType>(group, i, rows).map_err(parquet_err(path))
        };
        let ints = |i: usize| read_column::<Int64Type>(group, i, rows).map_err(parquet_err(path));
        let time = read(meta_index[0])?;
        let sample = ints(meta_index[1])?;
        let anomaly =
            read_column::<BoolType>(group, meta_index[2], rows).map_err(parquet_err(path))?;
        let category = ints(meta_index[3])?;
        let setting = ints(meta_index[4])?;
        let action =
            read_column::<Int32Type>(group, meta_index[5], rows).map_err(parquet_err(path))?;
        let channels = channel_index
            .iter()
            .map(|i| read(*i))
            .collect::<Result<Vec<_>, _>>()?;
        for r in 0..rows {
            let id = sample[r];
            if samples.last().is_none_or(|s| s.id != id) {
                samples.push(VorausSample {
                    id,
                    category: category[r],
                    anomaly: anomaly[r],
                    setting: setting[r],
                    time: Vec::new(),
                    action: Vec::new(),
                    frames: Frames::new(inputs.n_reconstructed(), inputs.n_context()),
                });
                row_in_sample = 0;
            }
            if row_in_sample.is_multiple_of(divider) {
                let s = samples.last_mut().expect("pushed above");
                s.time.push(time[r]);
                s.action.push(u8::try_from(action[r]).unwrap_or(u8::MAX));
                for (v, column) in frame.iter_mut().zip(&channels) {
                    *v = column[r] as f32;
                }
                s.frames.push(&frame);
            }
            row_in_sample += 1;
        }
    }
    Ok(samples)
}
