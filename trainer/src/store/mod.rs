//! Per-robot data store: every accepted torque chunk and alarm event, in rotated MCAP files.
//!
//! Each record is the message's protocol encoding on its own MCAP channel (`torque`, `alarm`),
//! written unchunked and flushed at once, so a killed trainer loses nothing it accepted: at
//! start-up every file is read back (an unfinished last file up to its last whole record) and
//! the in-memory index, including the de-duplication set, is rebuilt from it.
//!
//! Nothing on disk can stop a robot from being served: a file that cannot be read is moved to
//! `quarantine/`, and a file holding records that no longer decode has its good records copied
//! into a new file before it is moved there, so a bad record is read once, never at every
//! start. After a failed write (a full disk) the file is abandoned and the next record starts a
//! new one: a torn record can only ever be the last of its file.

mod clip_frames;
mod dedup;
mod files;
mod memory;
mod recovery;
mod retention;

use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::MessageHeader;
use sentinel_dataset::Frames;
use sentinel_protocol::{
    decode, AlarmEvent, AlarmState, ChannelError, InputChannels, Rate, TorqueChunk,
};

/// A store operation failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The file system refused (e.g. a full disk).
    #[error("store {path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("store {path}: {detail}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// mcap's message.
        detail: String,
    },
}

/// Why a chunk was not stored.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum Refused {
    /// Seen before (a resend after a reconnect).
    #[error("duplicate chunk (stream {stream:x}, seq {seq})")]
    Duplicate {
        /// Stream id.
        stream: u64,
        /// Sequence number.
        seq: u64,
    },
    /// The chunk lacks a channel the trainer's models read.
    #[error("chunk channels: {0}")]
    Channels(ChannelError),
    /// Another rate than the fleet's.
    #[error("chunk at {found} Hz, the fleet runs at {expected} Hz")]
    Rate {
        /// The chunk's rate.
        found: f32,
        /// The configured rate.
        expected: Rate,
    },
}

impl Refused {
    /// A fixed word for metric labels.
    pub fn label(&self) -> &'static str {
        match self {
            Refused::Duplicate { .. } => "duplicate",
            Refused::Channels(_) => "channels",
            Refused::Rate { .. } => "rate",
        }
    }
}

/// A stored chunk, decoded: the trainer's inputs picked out of its frames.
#[derive(Debug, Clone)]
struct StoredChunk {
    /// The number of the file it is in.
    file: u32,
    stream: u64,
    first_frame: u64,
    timestamp_ns: u64,
    frames: Frames,
}

const TORQUE: &str = "torque";
const ALARM: &str = "alarm";

struct OpenFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    torque: u16,
    alarm: u16,
    records: usize,
    sequence: u32,
}

pub use dedup::{DEDUP_WINDOW, MAX_STREAMS};
pub use retention::Retained;

/// Where unreadable files are moved, inside a robot's store directory.
pub const QUARANTINE_DIR: &str = "quarantine";

/// What reading the files back at start-up found.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Recovery {
    /// Files that ended in a partial record (a killed process or a failed write): every whole
    /// record before it was kept.
    pub partial_files: usize,
    /// Files moved to `quarantine/` (unreadable, or holding undecodable records).
    pub quarantined_files: usize,
    /// Records that did not decode (left behind in a quarantined file).
    pub bad_records: usize,
    /// Good records copied out of quarantined files into a new file.
    pub salvaged_records: usize,
}

/// `data-NNNNNN.mcap` -> NNNNNN.
fn file_number(path: &Path) -> Option<u32> {
    path.file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_prefix("data-"))
        .and_then(|n| n.strip_suffix(".mcap"))
        .and_then(|n| n.parse::<u32>().ok())
}

/// One robot's store.
pub struct RobotStore {
    dir: PathBuf,
    rate: Rate,
    /// What training reads: each chunk's frames are reduced to these channels in memory (the
    /// disk keeps the chunk as it arrived).
    inputs: InputChannels,
    /// Stored chunks that lack `inputs` (recorded before a change of input set): on disk,
    /// not trainable.
    unusable: usize,
    /// The robot's joint names in axis order, as its newest chunk named them (ROS 2 robots).
    joints: Option<Vec<String>>,
    rotate_after: usize,
    file: Option<OpenFile>,
    next_file: u32,
    /// The file being read back, or written: where an indexed chunk lives.
    current_file: u32,
    seen: dedup::Seen,
    /// The most recent chunks, at most `memory_frames` frames (older ones stay on disk only).
    chunks: VecDeque<StoredChunk>,
    memory_frames: usize,
    frames_in_memory: usize,
    chunks_total: usize,
    frames_total: usize,
    /// Alarm intervals (start, end) in robot-clock ns; an open alarm ends at `u64::MAX`.
    alarms: Vec<(u64, u64)>,
    recovery: Recovery,
    /// Writes that failed (each abandoned its file).
    write_failures: usize,
    /// The retention policy applied at each rotation, if set ([`RobotStore::with_retention`]).
    retention: Option<retention::Policy>,
    /// What rotations deleted since [`RobotStore::apply_retention`] last reported.
    retained_at_rotation: Retained,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_owned(),
        source,
    }
}

fn mcap_err(path: &Path) -> impl FnOnce(mcap::McapError) -> StoreError + '_ {
    move |e| StoreError::Mcap {
        path: path.to_owned(),
        detail: e.to_string(),
    }
}

impl RobotStore {
    /// Opens (or creates) the store in `dir` for models reading `inputs`, reading back every
    /// file already there. At most `memory_frames` of the newest frames are kept in memory for
    /// training and drift checks.
    pub fn open(
        dir: &Path,
        rate: Rate,
        inputs: &InputChannels,
        rotate_after: usize,
        memory_frames: usize,
    ) -> Result<RobotStore, StoreError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let mut files: BTreeMap<u32, PathBuf> = BTreeMap::new();
        for entry in std::fs::read_dir(dir).map_err(io(dir))? {
            let path = entry.map_err(io(dir))?.path();
            if let Some(n) = file_number(&path) {
                files.insert(n, path);
            }
        }
        let mut store = RobotStore {
            dir: dir.to_owned(),
            rate,
            inputs: inputs.clone(),
            unusable: 0,
            joints: None,
            rotate_after: rotate_after.max(1),
            file: None,
            next_file: files.keys().next_back().map_or(0, |n| n + 1),
            current_file: 0,
            seen: dedup::Seen::default(),
            chunks: VecDeque::new(),
            memory_frames,
            frames_in_memory: 0,
            chunks_total: 0,
            frames_total: 0,
            alarms: Vec::new(),
            recovery: Recovery::default(),
            write_failures: 0,
            retention: None,
            retained_at_rotation: Retained::default(),
        };
        for (number, path) in &files {
            store.current_file = *number;
            store.read_back(path)?;
        }
        Ok(store)
    }

    fn is_seen(&self, stream: u64, seq: u64) -> bool {
        self.seen.contains(stream, seq)
    }

    /// Where the trainer's inputs sit in `chunk`'s frames.
    fn columns(&self, chunk: &TorqueChunk) -> Result<Vec<usize>, ChannelError> {
        self.inputs.indices_in(&chunk.channels.names())
    }

    /// Stores a chunk (its encoded bytes `raw`); refuses duplicates and foreign shapes.
    pub fn insert(
        &mut self,
        chunk: &TorqueChunk,
        raw: &[u8],
    ) -> Result<Result<(), Refused>, StoreError> {
        let columns = match self.columns(chunk) {
            Ok(c) => c,
            Err(e) => return Ok(Err(Refused::Channels(e))),
        };
        if chunk.sample_rate_hz.round() as u32 != self.rate.hz() {
            return Ok(Err(Refused::Rate {
                found: chunk.sample_rate_hz,
                expected: self.rate,
            }));
        }
        if self.is_seen(chunk.stream, chunk.seq) {
            return Ok(Err(Refused::Duplicate {
                stream: chunk.stream,
                seq: chunk.seq,
            }));
        }
        // Disk first: a chunk is accepted only once it is in the file.
        self.append(false, chunk.timestamp_ns, raw)?;
        self.index_chunk(chunk, &columns);
        Ok(Ok(()))
    }

    /// Stores an alarm event: the windows it covers never train.
    pub fn record_alarm(&mut self, event: &AlarmEvent, raw: &[u8]) -> Result<(), StoreError> {
        self.append(true, event.window_start_ns, raw)?;
        self.index_alarm(event);
        Ok(())
    }

    /// Finishes the open file (writes its summary), e.g. at rotation or shutdown.
    pub fn finish(&mut self) -> Result<(), StoreError> {
        if let Some(mut f) = self.file.take() {
            f.writer.finish().map_err(mcap_err(&f.path))?;
        }
        Ok(())
    }

    /// Chunks stored (on disk; read back at start-up).
    pub fn chunks(&self) -> usize {
        self.chunks_total
    }

    /// Frames stored (on disk; read back at start-up).
    pub fn frames(&self) -> usize {
        self.frames_total
    }

    /// Frames held in memory for training and drift checks (the newest).
    pub fn frames_in_memory(&self) -> usize {
        self.frames_in_memory
    }

    /// The robot's joint names in axis order, as its newest chunk named them (ROS 2 robots).
    pub fn joints(&self) -> Option<&[String]> {
        self.joints.as_deref()
    }

    /// Stored chunks read back that lack the trainer's inputs (kept on disk, not trained on).
    pub fn unusable(&self) -> usize {
        self.unusable
    }

    /// What reading the files back at start-up found.
    pub fn recovery(&self) -> Recovery {
        self.recovery
    }

    /// Writes that failed since the store was opened (each abandoned its file).
    pub fn write_failures(&self) -> usize {
        self.write_failures
    }

    /// Every chunk of `stream` below this seq is stored or was given up by its agent: what
    /// the trainer acknowledges ([`sentinel_protocol::StoredAck`]).
    pub fn stored_through(&self, stream: u64) -> Option<u64> {
        self.seen.next_seq(stream)
    }

    /// Streams remembered for de-duplication (at most [`MAX_STREAMS`]).
    pub fn streams(&self) -> usize {
        self.seen.streams()
    }

    /// Whether `(stream, seq)` is stored (within the de-duplication window).
    pub fn contains(&self, stream: u64, seq: u64) -> bool {
        self.is_seen(stream, seq)
    }
}

impl Drop for RobotStore {
    fn drop(&mut self) {
        if let Err(e) = self.finish() {
            tracing::warn!(error = %e, "finishing a store file");
        }
    }
}

#[cfg(test)]
mod tests;
