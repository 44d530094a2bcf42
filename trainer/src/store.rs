//! Per-robot data store: every accepted torque chunk and alarm event, in rotated MCAP files.
//!
//! Each record is the message's protocol encoding on its own MCAP channel (`torque`, `alarm`),
//! written unchunked and flushed at once, so a killed trainer loses nothing it accepted: at
//! start-up every file is read back (an unfinished last file up to its last whole record) and
//! the in-memory index, including the de-duplication set, is rebuilt from it.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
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
    rotate_after: usize,
    file: Option<OpenFile>,
    next_file: u32,
    /// Per stream, the sequence numbers of its last [`DEDUP_WINDOW`] chunks.
    seen: HashMap<u64, BTreeSet<u64>>,
    /// The most recent chunks, at most `memory_frames` frames (older ones stay on disk only).
    chunks: VecDeque<StoredChunk>,
    memory_frames: usize,
    frames_in_memory: usize,
    chunks_total: usize,
    frames_total: usize,
    /// Alarm intervals (start, end) in robot-clock ns; an open alarm ends at `u64::MAX`.
    alarms: Vec<(u64, u64)>,
    recovered_partial: usize,
}

/// Chunks per stream remembered for de-duplication: resends only repeat the last seconds or the
/// agent's offline buffer (minutes), so 100,000 chunks (about 14 h at 100 Hz) is ample, and
/// memory stays bounded however long a trainer runs.
pub const DEDUP_WINDOW: usize = 100_000;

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
            let number = path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_prefix("data-"))
                .and_then(|n| n.strip_suffix(".mcap"))
                .and_then(|n| n.parse::<u32>().ok());
            if let Some(n) = number {
                files.insert(n, path);
            }
        }
        let mut store = RobotStore {
            dir: dir.to_owned(),
            rate,
            inputs: inputs.clone(),
            unusable: 0,
            rotate_after: rotate_after.max(1),
            file: None,
            next_file: files.keys().next_back().map_or(0, |n| n + 1),
            seen: HashMap::new(),
            chunks: VecDeque::new(),
            memory_frames,
            frames_in_memory: 0,
            chunks_total: 0,
            frames_total: 0,
            alarms: Vec::new(),
            recovered_partial: 0,
        };
        for path in files.values() {
            store.read_back(path)?;
        }
        Ok(store)
    }

    fn read_back(&mut self, path: &Path) -> Result<(), StoreError> {
        let bytes = std::fs::read(path).map_err(io(path))?;
        let options = mcap::read::Options::IgnoreEndMagic.into();
        let stream = match mcap::MessageStream::new_with_options(&bytes, options) {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!(path = %path.display(), error = %e, "unreadable store file skipped");
                return Ok(());
            }
        };
        for message in stream {
            let message = match message {
                Ok(m) => m,
                Err(e) => {
                    // The tail a killed process left: every whole record before it is kept.
                    self.recovered_partial += 1;
                    tracing::info!(path = %path.display(), error = %e, "store file ends in a partial record");
                    break;
                }
            };
            match message.channel.topic.as_str() {
                TORQUE => match decode::<TorqueChunk>(&message.data) {
                    Ok(chunk) => match self.columns(&chunk) {
                        Ok(columns) => {
                            self.index_chunk(&chunk, &columns);
                        }
                        Err(_) => self.unusable += 1,
                    },
                    Err(e) => tracing::warn!(error = %e, "stored chunk unreadable; skipped"),
                },
                ALARM => match decode::<AlarmEvent>(&message.data) {
                    Ok(event) => self.index_alarm(&event),
                    Err(e) => tracing::warn!(error = %e, "stored alarm unreadable; skipped"),
                },
                _ => {}
            }
        }
        Ok(())
    }

    /// Whether `(stream, seq)` was stored. A seq older than everything remembered of a full
    /// window counts as seen: it can only be a very late resend.
    fn is_seen(&self, stream: u64, seq: u64) -> bool {
        self.seen.get(&stream).is_some_and(|set| {
            set.contains(&seq)
                || (set.len() >= DEDUP_WINDOW && set.first().is_some_and(|first| seq < *first))
        })
    }

    /// Where the trainer's inputs sit in `chunk`'s frames.
    fn columns(&self, chunk: &TorqueChunk) -> Result<Vec<usize>, ChannelError> {
        self.inputs.indices_in(&chunk.channels.names())
    }

    fn index_chunk(&mut self, chunk: &TorqueChunk, columns: &[usize]) -> bool {
        if self.is_seen(chunk.stream, chunk.seq) {
            return false;
        }
        let set = self.seen.entry(chunk.stream).or_default();
        set.insert(chunk.seq);
        if set.len() > DEDUP_WINDOW {
            set.pop_first();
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

    /// Stored chunks read back that lack the trainer's inputs (kept on disk, not trained on).
    pub fn unusable(&self) -> usize {
        self.unusable
    }

    /// Files that ended in a partial record when read back.
    pub fn recovered_partial(&self) -> usize {
        self.recovered_partial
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
                let t = c.timestamp_ns + (i as f64 * period_ns) as u64;
                if skip_alarmed && self.alarmed(t) {
                    close(&mut run, &mut out);
                    continue;
                }
                run.push(frame);
                if run.len() == cycle_frames {
                    close(&mut run, &mut out);
                }
            }
            expect = Some((c.stream, c.first_frame + c.frames.len() as u64));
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
mod tests {
    use super::*;
    use sentinel_protocol::{encode, ChannelLayout, InputSet, RobotId, N_CHANNELS};

    fn torques() -> InputChannels {
        InputSet::Torques.channels()
    }

    fn chunk(stream: u64, seq: u64, first: u64, n: u32) -> TorqueChunk {
        TorqueChunk {
            robot: RobotId::new("arm-01").unwrap(),
            stream,
            seq,
            first_frame: first,
            timestamp_ns: first * 10_000_000,
            sample_rate_hz: 100.0,
            channels: ChannelLayout::STANDARD,
            frame_count: n,
            frames: (0..n as usize * N_CHANNELS)
                .map(|i| (first as usize * N_CHANNELS + i) as f32)
                .collect(),
        }
    }

    fn put(store: &mut RobotStore, c: &TorqueChunk) -> Result<(), Refused> {
        store.insert(c, &encode(c).unwrap()).unwrap()
    }

    #[test]
    fn survives_a_kill_and_deduplicates_across_restarts() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut store =
                RobotStore::open(dir.path(), Rate::Hz100, &torques(), 3, usize::MAX).unwrap();
            for seq in 0..5 {
                assert_eq!(put(&mut store, &chunk(1, seq, seq * 50, 50)), Ok(()));
            }
            assert!(matches!(
                put(&mut store, &chunk(1, 2, 100, 50)),
                Err(Refused::Duplicate { .. })
            ));
            // A kill: no finish(), no Drop.
            std::mem::forget(store);
        }
        let mut store =
            RobotStore::open(dir.path(), Rate::Hz100, &torques(), 3, usize::MAX).unwrap();
        assert_eq!(store.chunks(), 5, "every accepted chunk is back");
        assert!(matches!(
            put(&mut store, &chunk(1, 4, 200, 50)),
            Err(Refused::Duplicate { .. })
        ));
        assert_eq!(put(&mut store, &chunk(1, 5, 250, 50)), Ok(()));
        drop(store);
        let store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 3, usize::MAX).unwrap();
        assert_eq!(store.frames(), 300);
    }

    #[test]
    fn a_truncated_file_keeps_its_whole_records() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut store =
                RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, usize::MAX).unwrap();
            for seq in 0..4 {
                put(&mut store, &chunk(1, seq, seq * 50, 50)).unwrap();
            }
            std::mem::forget(store);
        }
        let file = dir.path().join("data-000000.mcap");
        let len = std::fs::metadata(&file).unwrap().len();
        let f = std::fs::OpenOptions::new().write(true).open(&file).unwrap();
        f.set_len(len - 100).unwrap(); // cut into the last record
        let store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, usize::MAX).unwrap();
        assert_eq!(store.chunks(), 3);
        assert_eq!(store.recovered_partial(), 1);
    }

    #[test]
    fn foreign_channels_and_rates_are_refused_and_not_stored() {
        let dir = tempfile::tempdir().unwrap();
        let mut store =
            RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, usize::MAX).unwrap();
        let named = TorqueChunk {
            channels: ChannelLayout::Named(vec!["joint_position_1".into()]),
            frames: vec![0.0; 50],
            ..chunk(1, 0, 0, 50)
        };
        assert!(matches!(
            put(&mut store, &named),
            Err(Refused::Channels(ChannelError::Missing { .. }))
        ));
        let slow = TorqueChunk {
            sample_rate_hz: 50.0,
            ..chunk(1, 1, 50, 50)
        };
        assert!(matches!(
            put(&mut store, &slow),
            Err(Refused::Rate {
                expected: Rate::Hz100,
                ..
            })
        ));
        assert_eq!(store.chunks(), 0);
        assert!(
            !dir.path().join("data-000000.mcap").exists(),
            "nothing was written"
        );
    }

    #[test]
    fn the_trainer_keeps_the_inputs_it_trains_on_out_of_wider_chunks() {
        let with_kinematics = |seq: u64| TorqueChunk {
            channels: ChannelLayout::Set(InputSet::TorquesKinematics),
            frames: (0..50 * 24).map(|i| (i % 24) as f32).collect(),
            ..chunk(1, seq, seq * 50, 50)
        };
        let dir = tempfile::tempdir().unwrap();
        let conditioned = InputSet::TorquesKinematics.channels();
        {
            let mut store =
                RobotStore::open(dir.path(), Rate::Hz100, &conditioned, 100, usize::MAX).unwrap();
            assert!(
                matches!(
                    put(&mut store, &chunk(1, 0, 0, 50)),
                    Err(Refused::Channels(ChannelError::Missing { .. }))
                ),
                "torque-only frames cannot train a conditioned model"
            );
            assert_eq!(put(&mut store, &with_kinematics(1)), Ok(()));
            let cycles = store.cycles(50, 50);
            assert_eq!(
                (cycles[0].n_reconstructed(), cycles[0].n_context()),
                (12, 12)
            );
            assert_eq!(cycles[0].context(3)[0], 12.0);
        }
        // A torque-only trainer reads the same file: the torques of each frame, in order.
        let store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, usize::MAX).unwrap();
        let cycles = store.cycles(50, 50);
        assert_eq!(cycles[0].width(), 12);
        assert_eq!(cycles[0].frame(0)[11], 11.0);
    }

    #[test]
    fn memory_keeps_the_newest_frames_while_the_disk_keeps_all() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut store =
                RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, 200).unwrap();
            for seq in 0..10 {
                put(&mut store, &chunk(1, seq, seq * 50, 50)).unwrap();
            }
            assert_eq!((store.frames(), store.frames_in_memory()), (500, 200));
            // The newest 200 frames: 300..500.
            assert_eq!(
                store.cycles(200, 200)[0].frame(0)[0],
                (300 * N_CHANNELS) as f32
            );
        }
        let store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, 200).unwrap();
        assert_eq!((store.frames(), store.frames_in_memory()), (500, 200));
    }

    #[test]
    fn cycles_split_at_gaps_and_skip_alarmed_frames() {
        let dir = tempfile::tempdir().unwrap();
        let mut store =
            RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, usize::MAX).unwrap();
        for seq in 0..8 {
            put(&mut store, &chunk(1, seq, seq * 50, 50)).unwrap();
        }
        // A gap (frames 400..450 rejected at the agent), then 4 more chunks.
        for seq in 8..12 {
            put(&mut store, &chunk(1, seq, seq * 50 + 50, 50)).unwrap();
        }
        assert_eq!(
            store
                .cycles(150, 150)
                .iter()
                .map(Frames::len)
                .collect::<Vec<_>>(),
            vec![150, 150, 150]
        );
        let alarm = AlarmEvent {
            robot: RobotId::new("arm-01").unwrap(),
            state: AlarmState::Raised,
            window_start_ns: 0,
            window_end_ns: 1_490_000_000,
            score: 9.0,
            threshold: 3.0,
            channel_contributions: vec![1.0 / 12.0; 12],
            model_version: 1,
        };
        store
            .record_alarm(&alarm, &encode(&alarm).unwrap())
            .unwrap();
        let cleared = AlarmEvent {
            state: AlarmState::Cleared,
            ..alarm
        };
        store
            .record_alarm(&cleared, &encode(&cleared).unwrap())
            .unwrap();
        // Frames 0..=149 were under the alarm: the first run restarts at frame 150.
        let lens: Vec<usize> = store.cycles(150, 150).iter().map(Frames::len).collect();
        assert_eq!(lens, vec![150, 150]);
        // Drift checks see them all.
        assert_eq!(store.recent_cycles(150, 150).len(), 3);
    }
}
