//! The agent's model store: the last good bundle on disk, replaced atomically.
//!
//! A bundle is written to a temporary file, fsynced, renamed over `current.bundle` and the
//! directory fsynced, so a crash leaves either the old or the new bundle, never half of one.
//! The previous bundle is kept as `previous.bundle` for inspection.
//!
//! `version.floor` holds the highest version this agent ever accepted, written the same way
//! after each bundle. It outlives the bundle: with `current.bundle` deleted, an older signed
//! bundle (one a trainer has since replaced) is still refused.

use std::fs;
use std::path::{Path, PathBuf};

/// File name of the bundle in use.
pub const CURRENT: &str = "current.bundle";
/// File name of the bundle it replaced.
pub const PREVIOUS: &str = "previous.bundle";
/// File name of the version floor: the highest version ever accepted, in decimal.
pub const FLOOR: &str = "version.floor";

/// A directory holding the agent's last good bundle.
#[derive(Debug, Clone)]
pub struct ModelStore {
    dir: PathBuf,
}

/// A store operation failed.
#[derive(Debug, thiserror::Error)]
#[error("model store {path}: {source}")]
pub struct StoreError {
    /// The file or directory.
    pub path: PathBuf,
    /// The OS error (e.g. a full disk).
    pub source: std::io::Error,
}

fn at(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError {
        path: path.to_owned(),
        source,
    }
}

impl ModelStore {
    /// A store in `dir` (created when missing).
    pub fn open(dir: &Path) -> Result<ModelStore, StoreError> {
        fs::create_dir_all(dir).map_err(at(dir))?;
        Ok(ModelStore {
            dir: dir.to_owned(),
        })
    }

    /// The stored bundle bytes, if any.
    pub fn load(&self) -> Result<Option<Vec<u8>>, StoreError> {
        let path = self.dir.join(CURRENT);
        match fs::read(&path) {
            Ok(bytes) => Ok(Some(bytes)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(at(&path)(e)),
        }
    }

    /// Replaces the stored bundle with `bytes` (of `version`), atomically and durably, then
    /// raises the version floor to `version`.
    pub fn save(&self, bytes: &[u8], version: u64) -> Result<(), StoreError> {
        let current = self.dir.join(CURRENT);
        if current.exists() {
            let previous = self.dir.join(PREVIOUS);
            fs::copy(&current, &previous).map_err(at(&previous))?;
        }
        write_atomic(&current, bytes)?;
        let floor = self.floor().unwrap_or(0).max(version);
        write_atomic(&self.dir.join(FLOOR), floor.to_string().as_bytes())
    }

    /// The highest version ever accepted (0 when none was). A file that does not hold a
    /// number is an error, which the caller reports; the bundle's own version still holds.
    pub fn floor(&self) -> Result<u64, StoreError> {
        let path = self.dir.join(FLOOR);
        match fs::read_to_string(&path) {
            Ok(text) => text.trim().parse().map_err(|e| StoreError {
                path: path.clone(),
                source: std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("not a version number: {e}"),
                ),
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(0),
            Err(e) => Err(at(&path)(e)),
        }
    }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    sentinel_telemetry::durable::write_atomic(path, bytes).map_err(|e| StoreError {
        path: e.path,
        source: e.source,
    })
}

/// The lowest version a live update may have: above the model in use, and never under the
/// floor (with no model in use, the floor's own version may come back, e.g. after its file
/// was deleted).
pub fn minimum_update_version(current: u64, floor: u64) -> u64 {
    (current + 1).max(floor)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn save_replaces_and_keeps_the_previous_bundle() {
        let dir = tempfile::tempdir().unwrap();
        let store = ModelStore::open(&dir.path().join("models")).unwrap();
        assert_eq!(store.load().unwrap(), None);
        store.save(b"one", 1).unwrap();
        store.save(b"two", 2).unwrap();
        assert_eq!(store.load().unwrap().as_deref(), Some(&b"two"[..]));
        let previous = fs::read(dir.path().join("models").join(PREVIOUS)).unwrap();
        assert_eq!(previous, b"one");
        assert!(!dir
            .path()
            .join("models")
            .join("current.bundle.tmp")
            .exists());
    }

    #[test]
    fn the_floor_outlives_the_bundle_and_only_rises() {
        let dir = tempfile::tempdir().unwrap();
        let models = dir.path().join("models");
        let store = ModelStore::open(&models).unwrap();
        assert_eq!(store.floor().unwrap(), 0);
        store.save(b"v7", 7).unwrap();
        store.save(b"v5", 5).unwrap();
        assert_eq!(store.floor().unwrap(), 7, "a lower version never lowers it");
        fs::remove_file(models.join(CURRENT)).unwrap();
        let reopened = ModelStore::open(&models).unwrap();
        assert_eq!(reopened.load().unwrap(), None);
        assert_eq!(reopened.floor().unwrap(), 7);
        // With no model in use, v7 may come back, v6 may not; with v7 in use, only v8 on.
        assert_eq!(minimum_update_version(0, 7), 7);
        assert_eq!(minimum_update_version(7, 7), 8);
        assert_eq!(minimum_update_version(3, 0), 4);
        fs::write(models.join(FLOOR), b"seven").unwrap();
        let err = reopened.floor().unwrap_err();
        assert!(err.to_string().contains("version.floor"), "{err}");
    }

    #[test]
    fn an_unwritable_store_is_a_typed_error() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("not-a-dir");
        fs::write(&file, b"x").unwrap();
        let err = ModelStore::open(&file.join("models")).unwrap_err();
        assert!(err.to_string().contains("not-a-dir"), "{err}");
    }
}
