//! The offline buffer's copy on disk: one file per unacknowledged chunk, so an agent restarted
//! during an outage sends what the previous run could not.
//!
//! A chunk is written (atomically: temporary file, fsync, rename) when the buffer takes it and
//! deleted when a trainer acknowledges it or the buffer drops it, so the directory holds
//! exactly what the buffer holds. Names order the chunks by arrival:
//! `<arrived_ns:020>-<stream:016x>-<seq:020>.chunk`.

use std::path::{Path, PathBuf};

use crate::offline_buffer::Held;

/// A directory of spilled chunks.
#[derive(Debug, Clone)]
pub struct Spill {
    dir: PathBuf,
}

/// What reading the directory back found.
#[derive(Debug, Default)]
pub struct Loaded {
    /// The chunks' keys and encoded bytes, oldest first.
    pub chunks: Vec<(Held, Vec<u8>)>,
    /// Files that were not spilled chunks or could not be read (removed).
    pub unreadable: usize,
}

impl Spill {
    /// Opens (creating) the directory.
    pub fn open(dir: &Path) -> std::io::Result<Spill> {
        std::fs::create_dir_all(dir)?;
        Ok(Spill {
            dir: dir.to_owned(),
        })
    }

    fn path(&self, held: &Held) -> PathBuf {
        self.dir.join(format!(
            "{:020}-{:016x}-{:020}.chunk",
            held.arrived_ns, held.stream, held.seq
        ))
    }

    /// Writes one chunk's encoded bytes.
    pub fn write(
        &self,
        held: &Held,
        bytes: &[u8],
    ) -> Result<(), sentinel_telemetry::durable::WriteError> {
        sentinel_telemetry::durable::write_atomic(&self.path(held), bytes)
    }

    /// Deletes one chunk's file (already gone is fine).
    pub fn remove(&self, held: &Held) {
        let path = self.path(held);
        if let Err(e) = std::fs::remove_file(&path) {
            if e.kind() != std::io::ErrorKind::NotFound {
                tracing::warn!(path = %path.display(), error = %e, "removing a spilled chunk");
            }
        }
    }

    /// Every spilled chunk, oldest first. Files that are not spilled chunks (a temporary file
    /// of an interrupted write, anything unreadable) are removed and counted.
    pub fn load(&self) -> std::io::Result<Loaded> {
        let mut loaded = Loaded::default();
        for entry in std::fs::read_dir(&self.dir)? {
            let path = entry?.path();
            let key = path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(parse_name);
            match key.map(|k| (k, std::fs::read(&path))) {
                Some((key, Ok(bytes))) => loaded.chunks.push((key, bytes)),
                _ => {
                    loaded.unreadable += 1;
                    if let Err(e) = std::fs::remove_file(&path) {
                        tracing::warn!(path = %path.display(), error = %e, "removing an unreadable spill file");
                    }
                }
            }
        }
        loaded.chunks.sort_by_key(|(k, _)| *k);
        Ok(loaded)
    }
}

fn parse_name(name: &str) -> Option<Held> {
    let stem = name.strip_suffix(".chunk")?;
    let mut parts = stem.split('-');
    let arrived_ns = parts.next()?.parse().ok()?;
    let stream = u64::from_str_radix(parts.next()?, 16).ok()?;
    let seq = parts.next()?.parse().ok()?;
    parts.next().is_none().then_some(Held {
        arrived_ns,
        stream,
        seq,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_come_back_in_arrival_order_and_strays_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let spill = Spill::open(dir.path()).unwrap();
        let key = |arrived_ns, seq| Held {
            arrived_ns,
            stream: 0xabc,
            seq,
        };
        spill.write(&key(20, 1), b"second").unwrap();
        spill.write(&key(10, 0), b"first").unwrap();
        spill.write(&key(30, 2), b"third").unwrap();
        spill.remove(&key(30, 2));
        spill.remove(&key(30, 2));
        std::fs::write(dir.path().join("x.chunk.tmp"), b"interrupted").unwrap();
        let loaded = Spill::open(dir.path()).unwrap().load().unwrap();
        assert_eq!(
            loaded.chunks,
            vec![
                (key(10, 0), b"first".to_vec()),
                (key(20, 1), b"second".to_vec())
            ]
        );
        assert_eq!(loaded.unreadable, 1);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    }
}
