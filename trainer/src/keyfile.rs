//! The trainer's signing key on disk: 64 hex characters, file mode 0600.

use std::io::Write;
use std::path::Path;

use std::path::PathBuf;

use sentinel_protocol::signing::KeyError;
use sentinel_protocol::TrainerKey;

/// Why a key file cannot be written or read.
#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    /// A key is there already and replacing it was not asked for.
    #[error("{} exists; pass --force to replace it (agents trusting the old key will reject new bundles)", path.display())]
    Exists {
        /// The key file.
        path: PathBuf,
    },
    /// The system's random source failed.
    #[error("generating a key: {0}")]
    Generate(#[source] KeyError),
    /// Writing the file failed.
    #[error("writing {}: {source}", path.display())]
    Write {
        /// The key file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Reading the file failed.
    #[error("reading {}: {source}", path.display())]
    Read {
        /// The key file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file does not hold a key.
    #[error("{}: not a trainer key: {source}", path.display())]
    NotAKey {
        /// The key file.
        path: PathBuf,
        /// What is wrong with it.
        source: KeyError,
    },
}

/// Generates a key and writes it to `path` (refusing to replace one unless `force`).
pub fn generate(path: &Path, force: bool) -> Result<TrainerKey, KeyFileError> {
    if path.exists() && !force {
        return Err(KeyFileError::Exists {
            path: path.to_owned(),
        });
    }
    let key = TrainerKey::generate().map_err(KeyFileError::Generate)?;
    write_secret(path, &format!("{}\n", key.to_hex_seed())).map_err(|source| {
        KeyFileError::Write {
            path: path.to_owned(),
            source,
        }
    })?;
    Ok(key)
}

fn write_secret(path: &Path, text: &str) -> std::io::Result<()> {
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut file = options.open(path)?;
    file.write_all(text.as_bytes())?;
    file.sync_all()
}

/// Reads a key written by [`generate`].
pub fn read(path: &Path) -> Result<TrainerKey, KeyFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| KeyFileError::Read {
        path: path.to_owned(),
        source,
    })?;
    TrainerKey::from_hex_seed(text.trim()).map_err(|source| KeyFileError::NotAKey {
        path: path.to_owned(),
        source,
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_generated_key_reads_back_and_is_not_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.key");
        let key = super::generate(&path, false).unwrap();
        assert_eq!(super::read(&path).unwrap().public_key(), key.public_key());
        assert!(super::generate(&path, false).is_err());
        std::fs::write(&path, "nonsense").unwrap();
        assert!(super::read(&path).is_err());
    }
}
