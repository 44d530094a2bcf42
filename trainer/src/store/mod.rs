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

mod dedup;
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
        };
        for (number, path) in &files {
            store.current_file = *number;
            store.read_back(path)?;
        }
        Ok(store)
    }

    /// Reads one file back into the index; quarantines it if it cannot be read or holds
    /// records that do not decode (after copying its good records into a new file).
    fn read_back(&mut self, path: &Path) -> Result<(), StoreError> {
        // Only regular files: a device or a directory under a store file's name is moved aside
        // unread (reading /dev/zero would never end).
        if !std::fs::metadata(path).is_ok_and(|m| m.is_file()) {
            tracing::error!(path = %path.display(), "store file is not a regular file");
            return self.quarantine(path);
        }
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) => {
                tracing::error!(path = %path.display(), error = %e, "store file unreadable");
                return self.quarantine(path);
            }
        };
        if !bytes.starts_with(mcap::MAGIC) {
            tracing::error!(path = %path.display(), "store file does not start with the MCAP magic");
            return self.quarantine(path);
        }
        let options = mcap::read::Options::IgnoreEndMagic.into();
        let stream = match mcap::MessageStream::new_with_options(&bytes, options) {
            Ok(s) => s,
            Err(e) => {
                tracing::error!(path = %path.display(), error = %e, "store file is not MCAP");
                return self.quarantine(path);
            }
        };
        let mut good: Vec<(bool, u64, Vec<u8>)> = Vec::new();
        let mut bad = 0;
        for message in stream {
            let message = match message {
                Ok(m) => m,
                Err(e) => {
                    // The tail a killed process or a failed write left: every whole record
                    // before it is kept.
                    self.recovery.partial_files += 1;
                    tracing::info!(path = %path.display(), error = %e, "store file ends in a partial record");
                    break;
                }
            };
            let ok = match message.channel.topic.as_str() {
                TORQUE => match decode::<TorqueChunk>(&message.data) {
                    Ok(chunk) => {
                        match self.columns(&chunk) {
                            Ok(columns) => {
                                self.index_chunk(&chunk, &columns);
                            }
                            Err(_) => self.unusable += 1,
                        }
                        true
                    }
                    Err(e) => {
                        tracing::warn!(path = %path.display(), error = %e, "stored chunk does not decode");
                        false
                    }
                },
                ALARM => match decode::<AlarmEvent>(&message.data) {
                    Ok(event) => {
                        self.index_alarm(&event);
                        true
                    }
                    Err(e) => {
                        tracing::warn!(path = %path.display(), error = %e, "stored alarm does not decode");
                        false
                    }
                },
                _ => true,
            };
            if ok {
                good.push((
                    message.channel.topic == ALARM,
                    message.log_time,
                    message.data.into_owned(),
                ));
            } else {
                bad += 1;
            }
        }
        if bad == 0 {
            return Ok(());
        }
        self.recovery.bad_records += bad;
        // Copy the good records out, then move the file aside: the bad ones are read only once.
        for (alarm, log_time, raw) in &good {
            self.append(*alarm, *log_time, raw)?;
        }
        self.finish()?;
        self.recovery.salvaged_records += good.len();
        tracing::warn!(path = %path.display(), bad, salvaged = good.len(), "store file held undecodable records");
        self.quarantine(path)
    }

    /// Moves `path` into the store's `quarantine/` directory, where nothing reads it again.
    fn quarantine(&mut self, path: &Path) -> Result<(), StoreError> {
        let dir = self.dir.join(QUARANTINE_DIR);
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        let name = path.file_name().unwrap_or_default();
        let target = dir.join(name);
        std::fs::rename(path, &target).map_err(io(path))?;
        self.recovery.quarantined_files += 1;
        tracing::warn!(from = %path.display(), to = %target.display(), "store file quarantined");
        Ok(())
    }

    fn is_seen(&self, stream: u64, seq: u64) -> bool {
        self.seen.contains(stream, seq)
    }

    /// Where the trainer's inputs sit in `chunk`'s frames.
    fn columns(&self, chunk: &TorqueChunk) -> Result<Vec<usize>, ChannelError> {
        self.inputs.indices_in(&chunk.channels.names())
    }

    fn index_chunk(&mut self, chunk: &TorqueChunk, columns: &[usize]) -> bool {
        if self.is_seen(chunk.stream, chunk.seq) {
            return false;
        }
        self.seen
            .insert(chunk.stream, chunk.seq, chunk.oldest_unacked_seq);
        if let Some(joints) = chunk.channels.joints() {
            if self.joints.as_deref() != Some(joints) {
                self.joints = Some(joints.to_vec());
            }
        }
        let mut frames = Frames::new(self.inputs.n_reconstructed(), self.inputs.n_context());
        let mut row = vec![0f32; columns.len()];
        for f in chunk.iter_frames() {
            for (v, c) in row.iter_mut().zip(columns) {
                *v = f[*c];
            }
            frames.push(&row);
        }
        self.chunks_total += 1;
        self.frames_total += frames.len();
        self.frames_in_memory += frames.len();
        self.chunks.push_back(StoredChunk {
            file: self.current_file,
            stream: chunk.stream,
            first_frame: chunk.first_frame,
            timestamp_ns: chunk.timestamp_ns,
            frames,
        });
        while self.frames_in_memory > self.memory_frames {
            let Some(old) = self.chunks.pop_front() else {
                break;
            };
            self.frames_in_memory -= old.frames.len();
        }
        // Alarms that ended before the oldest frame in memory no longer cut anything.
        if let Some(oldest) = self.chunks.front().map(|c| c.timestamp_ns) {
            self.alarms.retain(|(_, end)| *end >= oldest);
        }
        true
    }

    fn index_alarm(&mut self, event: &AlarmEvent) {
        match event.state {
            AlarmState::Raised => self.alarms.push((event.window_start_ns, u64::MAX)),
            AlarmState::Cleared => {
                if let Some(open) = self.alarms.iter_mut().rev().find(|a| a.1 == u64::MAX) {
                    open.1 = event.window_end_ns;
                }
            }
        }
    }

    fn writer(&mut self) -> Result<&mut OpenFile, StoreError> {
        if self
            .file
            .as_ref()
            .is_some_and(|f| f.records >= self.rotate_after)
        {
            self.finish()?;
        }
        if self.file.is_none() {
            let path = self.dir.join(format!("data-{:06}.mcap", self.next_file));
            self.current_file = self.next_file;
            self.next_file += 1;
            let file = File::create(&path).map_err(io(&path))?;
            let mut writer = mcap::WriteOptions::new()
                .use_chunks(false)
                .profile("sentinel")
                .create(BufWriter::new(file))
                .map_err(mcap_err(&path))?;
            let meta = BTreeMap::new();
            let torque = writer
                .add_channel(0, TORQUE, "sentinel/v1", &meta)
                .map_err(mcap_err(&path))?;
            let alarm = writer
                .add_channel(0, ALARM, "sentinel/v1", &meta)
                .map_err(mcap_err(&path))?;
            writer.flush().map_err(mcap_err(&path))?;
            self.file = Some(OpenFile {
                path,
                writer,
                torque,
                alarm,
                records: 0,
                sequence: 0,
            });
        }
        Ok(self.file.as_mut().expect("opened just above"))
    }

    fn append(&mut self, alarm: bool, log_time: u64, raw: &[u8]) -> Result<(), StoreError> {
        let written = self.try_append(alarm, log_time, raw);
        if written.is_err() {
            // The file may now end in a torn record: abandon it (never finish it, which would
            // write after the tear) so the next record starts a new file and stays readable.
            if let Some(f) = self.file.take() {
                tracing::warn!(path = %f.path.display(), "store file abandoned after a failed write");
                // Without its summary, and without flushing what is still buffered.
                drop(f.writer.into_inner().into_parts());
            }
            self.write_failures += 1;
        }
        written
    }

    fn try_append(&mut self, alarm: bool, log_time: u64, raw: &[u8]) -> Result<(), StoreError> {
        let f = self.writer()?;
        let header = MessageHeader {
            channel_id: if alarm { f.alarm } else { f.torque },
            sequence: f.sequence,
            log_time,
            publish_time: log_time,
        };
        f.writer
            .write_to_known_channel(&header, raw)
            .map_err(mcap_err(&f.path))?;
        // Unchunked: flush puts the record in the file now, not at the next rotation.
        f.writer.flush().map_err(mcap_err(&f.path))?;
        f.sequence += 1;
        f.records += 1;
        Ok(())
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

    fn alarmed(&self, t: u64) -> bool {
        self.alarms.iter().any(|(a, b)| t >= *a && t <= *b)
    }

    /// The trainable data as cycles of `cycle_frames` frames, oldest first: runs of consecutive
    /// frames (same stream, no index gap), cut where an alarm covered a frame, then split into
    /// cycles; a run's tail shorter than `min_frames` is left out.
    pub fn cycles(&self, cycle_frames: usize, min_frames: usize) -> Vec<Frames> {
        self.cut(cycle_frames, min_frames, true)
    }

    /// Like [`RobotStore::cycles`] but keeping alarmed frames: what the robot really did lately,
    /// for drift checks (a persistent shift alarms too; it must still count as drift).
    pub fn recent_cycles(&self, cycle_frames: usize, min_frames: usize) -> Vec<Frames> {
        self.cut(cycle_frames, min_frames, false)
    }

    fn cut(&self, cycle_frames: usize, min_frames: usize, skip_alarmed: bool) -> Vec<Frames> {
        let mut order: Vec<&StoredChunk> = self.chunks.iter().collect();
        order.sort_by_key(|c| (c.timestamp_ns, c.first_frame));
        let period_ns = 1e9 / self.rate.hz() as f64;
        let mut out = Vec::new();
        let empty = || Frames::new(self.inputs.n_reconstructed(), self.inputs.n_context());
        let mut run = empty();
        let mut expect: Option<(u64, u64)> = None;
        let close = |run: &mut Frames, out: &mut Vec<Frames>| {
            if run.len() >= min_frames {
                out.push(std::mem::replace(run, empty()));
            } else {
                *run = empty();
            }
        };
        for c in order {
            if expect != Some((c.stream, c.first_frame)) {
                close(&mut run, &mut out);
            }
            for (i, frame) in c.frames.iter().enumerate() {
                // Wire counters are bounded (MAX_COUNTER), but a store must not trust its disk.
                let t = c.timestamp_ns.saturating_add((i as f64 * period_ns) as u64);
                if skip_alarmed && self.alarmed(t) {
                    close(&mut run, &mut out);
                    continue;
                }
                run.push(frame);
                if run.len() == cycle_frames {
                    close(&mut run, &mut out);
                }
            }
            expect = c
                .first_frame
                .checked_add(c.frames.len() as u64)
                .map(|next| (c.stream, next));
        }
        close(&mut run, &mut out);
        out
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
