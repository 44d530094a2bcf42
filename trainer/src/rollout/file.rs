//! `rollout.json`: the rollout, written atomically after every change and read back at
//! start-up, so a restarted trainer resumes it.

use std::path::{Path, PathBuf};

use super::Rollout;

/// The file a trainer keeps its rollout in.
pub fn file(data_dir: &Path) -> PathBuf {
    data_dir.join("rollout.json")
}

/// Why the rollout file cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum RolloutFileError {
    /// Reading it failed.
    #[error("{}: {source}", path.display())]
    Read {
        /// The rollout file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Writing it failed.
    #[error(transparent)]
    Write(#[from] sentinel_telemetry::durable::WriteError),
    /// The rollout does not serialize (cannot happen for the plain data it holds).
    #[error("encoding the rollout: {0}")]
    Encode(#[source] serde_json::Error),
    /// It does not hold a rollout.
    #[error("{}: not a rollout: {source}", path.display())]
    Malformed {
        /// The rollout file.
        path: PathBuf,
        /// What the JSON reader said.
        source: serde_json::Error,
    },
}

/// Reads the rollout file (none: no rollout yet).
pub fn load(path: &Path) -> Result<Option<Rollout>, RolloutFileError> {
    match std::fs::read(path) {
        Ok(bytes) => {
            serde_json::from_slice(&bytes)
                .map(Some)
                .map_err(|source| RolloutFileError::Malformed {
                    path: path.to_owned(),
                    source,
                })
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(RolloutFileError::Read {
            path: path.to_owned(),
            source,
        }),
    }
}

/// Writes the rollout file atomically.
pub fn save(path: &Path, rollout: &Rollout) -> Result<(), RolloutFileError> {
    let bytes = serde_json::to_vec_pretty(rollout).map_err(RolloutFileError::Encode)?;
    Ok(sentinel_telemetry::durable::write_atomic(path, &bytes)?)
}
