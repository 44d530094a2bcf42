//! What a trainer's store holds on disk and what an agent's outbox still holds, read from their
//! files as an auditor would: the exact-once checks compare chunk keys, not only frame counts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sentinel_protocol::{decode, TorqueChunk};

/// One stored chunk's key and size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct ChunkKey {
    /// The agent run that sent it.
    pub stream: u64,
    /// Its place in that run.
    pub seq: u64,
}

/// The torque chunks in `robot`'s store under `dir/trainer/robots/` (quarantine left out), each
/// key with its frame count and how many times it is stored. A file being written is read up
/// to its last whole record, as the trainer's own recovery reads it.
pub fn stored_chunks(dir: &Path, robot: &str) -> BTreeMap<ChunkKey, (u32, usize)> {
    let mut chunks = BTreeMap::new();
    for path in store_files(&dir.join("trainer/robots").join(robot)) {
        for (key, frames) in chunks_in(&path) {
            chunks.entry(key).or_insert((frames, 0)).1 += 1;
        }
    }
    chunks
}

/// The number of a store file's name (`data-000042.mcap`: 42).
pub fn store_file_number(path: &Path) -> Option<u32> {
    path.file_name()?
        .to_str()?
        .strip_prefix("data-")?
        .strip_suffix(".mcap")?
        .parse()
        .ok()
}

/// A robot store's MCAP files, in order.
fn store_files(store: &Path) -> Vec<PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(store)
        .unwrap_or_else(|e| panic!("{}: {e}", store.display()))
        .map(|entry| entry.expect("a store directory entry").path())
        .filter(|path| path.extension().is_some_and(|ext| ext == "mcap"))
        .collect();
    files.sort();
    files
}

/// The torque chunks of one store file (key, frames), up to its last whole record; none if
/// it is not a regular file (a full-disk stand-in) or not MCAP.
pub fn chunks_in(path: &Path) -> Vec<(ChunkKey, u32)> {
    if !std::fs::metadata(path).is_ok_and(|m| m.is_file()) {
        return Vec::new();
    }
    let Ok(bytes) = std::fs::read(path) else {
        return Vec::new();
    };
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let Ok(messages) = mcap::MessageStream::new_with_options(&bytes, options) else {
        return Vec::new();
    };
    messages
        .map_while(Result::ok)
        .filter(|message| message.channel.topic == "torque")
        .map(|message| {
            let chunk: TorqueChunk = decode(&message.data)
                .unwrap_or_else(|e| panic!("a stored chunk in {}: {e}", path.display()));
            let key = ChunkKey {
                stream: chunk.stream,
                seq: chunk.seq,
            };
            (key, chunk.frame_count)
        })
        .collect()
}

/// Every chunk key a trainer's stores ever held, read file by file as they grow, so keys
/// outlive the retention policy's deletions. A file moved to `quarantine/` is forgotten: the
/// trainer copied its good records into a new file, which is read instead.
#[derive(Debug, Default)]
pub struct StoreAudit {
    /// Per file: its size when read, and its keys.
    files: BTreeMap<PathBuf, (u64, Vec<ChunkKey>)>,
    /// Frames per key (any copy).
    frames: BTreeMap<ChunkKey, u32>,
    /// Per file ever read (deleted ones too): its size when last read.
    read_sizes: BTreeMap<PathBuf, u64>,
}

impl StoreAudit {
    /// Reads what changed in the stores under `robots_dir` (`<data dir>/robots`).
    pub fn update(&mut self, robots_dir: &Path) {
        let Ok(robots) = std::fs::read_dir(robots_dir) else {
            return;
        };
        for robot in robots.flatten() {
            let store = robot.path();
            if !store.is_dir() {
                continue;
            }
            for path in store_files(&store) {
                let Ok(meta) = std::fs::metadata(&path) else {
                    continue;
                };
                if self
                    .files
                    .get(&path)
                    .is_some_and(|(len, _)| *len == meta.len())
                {
                    continue;
                }
                let chunks = chunks_in(&path);
                for (key, frames) in &chunks {
                    self.frames.insert(*key, *frames);
                }
                let keys = chunks.into_iter().map(|(key, _)| key).collect();
                self.read_sizes.insert(path.clone(), meta.len());
                self.files.insert(path, (meta.len(), keys));
            }
            let quarantine = store.join("quarantine");
            self.files.retain(|path, _| {
                let moved = path.parent() == Some(store.as_path())
                    && path
                        .file_name()
                        .is_some_and(|name| quarantine.join(name).exists());
                !moved
            });
        }
    }

    /// Each key with the number of copies stored (across files and within one).
    pub fn copies(&self) -> BTreeMap<ChunkKey, usize> {
        let mut copies = BTreeMap::new();
        for (_, keys) in self.files.values() {
            for key in keys {
                *copies.entry(*key).or_insert(0) += 1;
            }
        }
        copies
    }

    /// The size `path` had when it was last read (`None`: never read).
    pub fn read_size(&self, path: &Path) -> Option<u64> {
        self.read_sizes.get(path).copied()
    }

    /// Frames in every key seen.
    pub fn frames(&self) -> u64 {
        self.frames.values().map(|f| u64::from(*f)).sum()
    }
}

/// The chunks an agent's outbox (`<model dir>/outbox`) holds: what it had not seen
/// acknowledged, as the spill file names say (`<arrived>-<stream:x>-<seq>.chunk`).
pub fn outbox_chunks(outbox: &Path) -> Vec<ChunkKey> {
    let mut keys: Vec<ChunkKey> = std::fs::read_dir(outbox)
        .unwrap_or_else(|e| panic!("{}: {e}", outbox.display()))
        .filter_map(|entry| {
            let name = entry
                .expect("an outbox entry")
                .file_name()
                .into_string()
                .ok()?;
            let mut parts = name.strip_suffix(".chunk")?.split('-');
            let (_arrived, stream, seq) = (parts.next()?, parts.next()?, parts.next()?);
            Some(ChunkKey {
                stream: u64::from_str_radix(stream, 16).ok()?,
                seq: seq.parse().ok()?,
            })
        })
        .collect();
    keys.sort();
    keys
}
