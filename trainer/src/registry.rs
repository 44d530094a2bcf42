//! The model registry: every version published per robot, its figures, its acks, which one
//! is current, on disk as `registry.json` (replaced atomically) plus one bundle file per version.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// One published version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VersionRecord {
    /// Version number (monotonic per robot).
    pub version: u64,
    /// When it was made, ns since the Unix epoch.
    pub created_at_ns: u64,
    /// What started the training (first, periodic, drift, request) or `rollback`.
    pub trigger: String,
    /// The version whose weights a rollback republished.
    pub rollback_of: Option<u64>,
    /// Alarm threshold.
    pub threshold: f32,
    /// Calibration windows.
    pub calibration_windows: u64,
    /// Training windows.
    pub train_windows: u64,
    /// Training wall time, s.
    pub duration_s: f32,
    /// The agent's verdict: "accepted" or "rejected: REASON" (none yet: absent).
    pub ack: Option<String>,
}

/// A robot's history.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RobotRecord {
    /// Every version, oldest first.
    pub versions: Vec<VersionRecord>,
    /// The version agents should run.
    pub current: Option<u64>,
}

/// The registry of a trainer.
#[derive(Debug)]
pub struct Registry {
    dir: PathBuf,
    robots: BTreeMap<String, RobotRecord>,
}

fn io(path: &Path, e: std::io::Error) -> anyhow::Error {
    anyhow::anyhow!("registry {}: {e}", path.display())
}

impl Registry {
    /// Opens the registry in `dir` (empty when new).
    pub fn open(dir: &Path) -> anyhow::Result<Registry> {
        std::fs::create_dir_all(dir.join("bundles")).map_err(|e| io(dir, e))?;
        let file = dir.join("registry.json");
        let robots = match std::fs::read(&file) {
            Ok(bytes) => serde_json::from_slice(&bytes)
                .map_err(|e| anyhow::anyhow!("registry {}: {e}", file.display()))?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => BTreeMap::new(),
            Err(e) => return Err(io(&file, e)),
        };
        Ok(Registry {
            dir: dir.to_owned(),
            robots,
        })
    }

    fn save(&self) -> anyhow::Result<()> {
        let file = self.dir.join("registry.json");
        write_atomic(&file, &serde_json::to_vec_pretty(&self.robots)?)
    }

    fn bundle_path(&self, robot: &str, version: u64) -> PathBuf {
        self.dir
            .join("bundles")
            .join(robot)
            .join(format!("v{version:06}.bundle"))
    }

    /// The next version number for `robot`.
    pub fn next_version(&self, robot: &str) -> u64 {
        self.robots
            .get(robot)
            .and_then(|r| r.versions.last())
            .map_or(1, |v| v.version + 1)
    }

    /// Adds a version with its signed bundle and makes it current.
    pub fn add(&mut self, robot: &str, record: VersionRecord, bundle: &[u8]) -> anyhow::Result<()> {
        let path = self.bundle_path(robot, record.version);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|e| io(parent, e))?;
        }
        write_atomic(&path, bundle)?;
        let entry = self.robots.entry(robot.to_owned()).or_default();
        entry.current = Some(record.version);
        entry.versions.push(record);
        self.save()
    }

    /// Records an agent's verdict on a version.
    pub fn record_ack(
        &mut self,
        robot: &str,
        version: u64,
        verdict: String,
    ) -> anyhow::Result<bool> {
        let Some(v) = self
            .robots
            .get_mut(robot)
            .and_then(|r| r.versions.iter_mut().find(|v| v.version == version))
        else {
            return Ok(false);
        };
        v.ack = Some(verdict);
        self.save()?;
        Ok(true)
    }

    /// A robot's history.
    pub fn robot(&self, robot: &str) -> Option<&RobotRecord> {
        self.robots.get(robot)
    }

    /// Every robot with a history.
    pub fn robots(&self) -> impl Iterator<Item = (&String, &RobotRecord)> {
        self.robots.iter()
    }

    /// The signed bundle of a version.
    pub fn bundle(&self, robot: &str, version: u64) -> anyhow::Result<Vec<u8>> {
        let path = self.bundle_path(robot, version);
        std::fs::read(&path).map_err(|e| io(&path, e))
    }

    /// The current bundle of a robot, if it has one.
    pub fn current_bundle(&self, robot: &str) -> Option<(u64, Vec<u8>)> {
        let version = self.robots.get(robot)?.current?;
        self.bundle(robot, version).ok().map(|b| (version, b))
    }
}

/// Writes `bytes` to `path` durably ([`sentinel_telemetry::durable::write_atomic`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    Ok(sentinel_telemetry::durable::write_atomic(path, bytes)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(version: u64) -> VersionRecord {
        VersionRecord {
            version,
            created_at_ns: version,
            trigger: "first".into(),
            rollback_of: None,
            threshold: 3.0,
            calibration_windows: 10,
            train_windows: 40,
            duration_s: 1.0,
            ack: None,
        }
    }

    #[test]
    fn versions_acks_and_bundles_survive_a_reopen() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut r = Registry::open(dir.path()).unwrap();
            assert_eq!(r.next_version("arm-01"), 1);
            r.add("arm-01", record(1), b"b1").unwrap();
            r.add("arm-01", record(2), b"b2").unwrap();
            assert!(r.record_ack("arm-01", 2, "accepted".into()).unwrap());
            assert!(!r.record_ack("arm-09", 1, "accepted".into()).unwrap());
        }
        let r = Registry::open(dir.path()).unwrap();
        assert_eq!(r.next_version("arm-01"), 3);
        assert_eq!(r.current_bundle("arm-01"), Some((2, b"b2".to_vec())));
        assert_eq!(r.bundle("arm-01", 1).unwrap(), b"b1");
        assert_eq!(
            r.robot("arm-01").unwrap().versions[1].ack.as_deref(),
            Some("accepted")
        );
    }
}
