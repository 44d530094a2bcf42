//! The agent's model store: the last good bundle on disk, replaced atomically.
//!
//! A bundle is written to a temporary file, fsynced, renamed over `current.bundle` and the
//! directory fsynced, so a crash leaves either the old or the new bundle, never half of one.
//! The previous bundle is kept as `previous.bundle` for inspection.

use std::fs;
use std::path::{Path, PathBuf};

/// File name of the bundle in use.
pub const CURRENT: &str = "current.bundle";
/// File name of the bundle it replaced.
pub const PREVIOUS: &str = "previous.bundle";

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

    /// Replaces the stored bundle with `bytes`, atomically and durably.
    pub fn save(&self, bytes: &[u8]) -> Result<(), StoreError> {
        let current = self.dir.join(CURRENT);
        if current.exists() {
            let previous = self.dir.join(PREVIOUS);
            fs::copy(&current, &previous).map_err(at(&previous))?;
        }
        sentinel_telemetry::durable::write_atomic(&current, bytes).map_err(|e| StoreError {
            path: e.path,
            source: e.source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn save_replaces_and_keeps_the_previous_bundle() {
        let dir = tempfile::tempdir().unwrap();
        let store = ModelStore::open(&dir.path().join("models")).unwrap();
        assert_eq!(store.load().unwrap(), None);
        store.save(b"one").unwrap();
        store.save(b"two").unwrap();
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
    fn an_unwritable_store_is_a_typed_error() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("not-a-dir");
        fs::write(&file, b"x").unwrap();
        let err = ModelStore::open(&file.join("models")).unwrap_err();
        assert!(err.to_string().contains("not-a-dir"), "{err}");
    }
}
