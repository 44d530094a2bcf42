//! The retention policy on a robot's store files: by age and by size, never what training reads.

use std::path::PathBuf;
use std::time::{Duration, SystemTime};

use super::{file_number, io, RobotStore, StoreError};

/// What [`RobotStore::apply_retention`] did.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Retained {
    /// Files deleted.
    pub files_deleted: usize,
    /// Their bytes.
    pub bytes_deleted: u64,
    /// Bytes of store files left.
    pub bytes_kept: u64,
}

/// A store's retention bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Policy {
    max_age: Duration,
    max_bytes: u64,
}

impl RobotStore {
    /// Applies the retention policy each time a file is finished, besides the periodic
    /// [`RobotStore::apply_retention`]: the store then never holds more than `max_bytes` plus
    /// the open file (and what training reads), however fast frames arrive.
    pub fn with_retention(mut self, max_age: Duration, max_bytes: u64) -> RobotStore {
        self.retention = Some(Policy { max_age, max_bytes });
        self
    }

    /// After a rotation: the policy, if set. A failure is left to the periodic pass, which
    /// reports it; what it deleted is reported by the next [`RobotStore::apply_retention`].
    pub(super) fn retain_after_rotation(&mut self) {
        let Some(policy) = self.retention else {
            return;
        };
        match self.delete_beyond(policy.max_age, policy.max_bytes, SystemTime::now()) {
            Ok(r) => {
                self.retained_at_rotation.files_deleted += r.files_deleted;
                self.retained_at_rotation.bytes_deleted += r.bytes_deleted;
            }
            Err(e) => {
                tracing::warn!(error = %e, "retention at rotation failed; left to the periodic pass")
            }
        }
    }

    /// Deletes finished store files beyond `max_age` (since their last write, at `now`) and
    /// beyond `max_bytes` (oldest first), never the open file nor one holding frames in memory
    /// (what training and drift checks read). Returns what it deleted.
    /// What rotations deleted since the last call is included.
    pub fn apply_retention(
        &mut self,
        max_age: Duration,
        max_bytes: u64,
        now: SystemTime,
    ) -> Result<Retained, StoreError> {
        let mut retained = self.delete_beyond(max_age, max_bytes, now)?;
        let earlier = std::mem::take(&mut self.retained_at_rotation);
        retained.files_deleted += earlier.files_deleted;
        retained.bytes_deleted += earlier.bytes_deleted;
        Ok(retained)
    }

    fn delete_beyond(
        &mut self,
        max_age: Duration,
        max_bytes: u64,
        now: SystemTime,
    ) -> Result<Retained, StoreError> {
        let keep_from = self
            .chunks
            .front()
            .map_or(self.current_file, |c| c.file)
            .min(self.current_file);
        let mut files = self.files()?;
        let mut total: u64 = files.iter().map(|f| f.2).sum();
        let mut retained = Retained::default();
        files.sort_by_key(|f| f.0);
        for (number, path, bytes, modified) in files {
            let open = self.file.as_ref().is_some_and(|f| f.path == path);
            if number >= keep_from || open {
                break;
            }
            let old = now.duration_since(modified).is_ok_and(|age| age > max_age);
            if !(old || total > max_bytes) {
                continue;
            }
            std::fs::remove_file(&path).map_err(io(&path))?;
            tracing::info!(path = %path.display(), bytes, old, "store file deleted by the retention policy");
            total -= bytes;
            retained.files_deleted += 1;
            retained.bytes_deleted += bytes;
        }
        retained.bytes_kept = total;
        Ok(retained)
    }

    /// Bytes of this robot's store files on disk.
    pub fn bytes_on_disk(&self) -> Result<u64, StoreError> {
        Ok(self.files()?.iter().map(|f| f.2).sum())
    }

    /// Every store file: number, path, size, last write.
    fn files(&self) -> Result<Vec<(u32, PathBuf, u64, SystemTime)>, StoreError> {
        let mut out = Vec::new();
        for entry in std::fs::read_dir(&self.dir).map_err(io(&self.dir))? {
            let path = entry.map_err(io(&self.dir))?.path();
            let Some(number) = file_number(&path) else {
                continue;
            };
            let meta = std::fs::metadata(&path).map_err(io(&path))?;
            let modified = meta.modified().map_err(io(&path))?;
            out.push((number, path, meta.len(), modified));
        }
        Ok(out)
    }
}
