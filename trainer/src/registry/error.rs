//! What can go wrong with the registry, each cause its own variant.

use std::path::PathBuf;

use sentinel_protocol::RobotId;

/// Why a registry operation failed.
#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    /// Reading or writing a registry file failed.
    #[error("registry {}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// `registry.json` does not parse (the registry is then rebuilt from its bundles).
    #[error("registry {}: does not parse: {detail}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's words.
        detail: String,
    },
    /// `registry.json` was written by a newer trainer: it is left as it is, never rebuilt over.
    #[error("registry {} has schema {found}; this trainer reads schemas up to {newest}: run the newer trainer", path.display())]
    NewerSchema {
        /// The file.
        path: PathBuf,
        /// Its schema.
        found: u32,
        /// [`super::SCHEMA`].
        newest: u32,
    },
    /// The version is known but retention deleted its bundle ([`super::prune`]).
    #[error("{robot} v{version}: its bundle was deleted by the registry's retention (at {at_ns} ns since the epoch); only the newest versions keep theirs")]
    Pruned {
        /// The robot.
        robot: RobotId,
        /// The version.
        version: u64,
        /// When it was deleted.
        at_ns: u64,
    },
    /// A version number is registered already.
    #[error("{robot} already has a version {version}")]
    DuplicateVersion {
        /// The robot.
        robot: RobotId,
        /// The version.
        version: u64,
    },
}
