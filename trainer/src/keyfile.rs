//! The trainer's signing key on disk: 64 hex characters, file mode 0600.

use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context};
use sentinel_protocol::TrainerKey;

/// Generates a key and writes it to `path` (refusing to replace one unless `force`).
pub fn generate(path: &Path, force: bool) -> anyhow::Result<TrainerKey> {
    if path.exists() && !force {
        bail!(
            "{} exists; pass --force to replace it (agents trusting the old key will reject new bundles)",
            path.display()
        );
    }
    let key = TrainerKey::generate()?;
    write_secret(path, &format!("{}\n", key.to_hex_seed()))
        .with_context(|| format!("writing {}", path.display()))?;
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
pub fn read(path: &Path) -> anyhow::Result<TrainerKey> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    TrainerKey::from_hex_seed(text.trim())
        .map_err(|e| anyhow::anyhow!("{}: not a trainer key: {e}", path.display()))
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
