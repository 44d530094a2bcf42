//! The model registry: every version published per robot, its figures, its acks, which one
//! is current, on disk as `registry.json` (replaced atomically; its format is [`file`](mod@file)'s alone)
//! plus one bundle file per version.
//!
//! Every change is written before memory takes it, so what a caller was told is on disk. A
//! version number is reserved (and that written) before the work that fills it starts, so a
//! rollback racing a training can never hand out the same number twice. A `registry.json` that
//! does not parse is moved aside and the registry rebuilt from the bundle files: every version
//! stays known and the numbers unique; only figures and acks are lost.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sentinel_protocol::clock::unix_now_ns;
use sentinel_protocol::RobotId;
use serde::{Deserialize, Serialize};

use crate::trigger::Trigger;

mod error;
pub mod file;
pub mod prune;

pub use error::RegistryError;
pub use file::{read_file, SCHEMA};

/// One published version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VersionRecord {
    /// Version number (monotonic per robot).
    pub version: u64,
    /// When it was made, ns since the Unix epoch.
    pub created_at_ns: u64,
    /// Why the version exists (what started its training, a rollback, a recovery).
    pub trigger: Trigger,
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
    /// Its time in shadow, if it went through it (none: published straight to production).
    #[serde(default)]
    pub shadow: Option<ShadowOutcome>,
    /// When retention deleted its bundle file ([`prune`]); the record stays as history.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pruned_at_ns: Option<u64>,
}

/// What became of a version put in shadow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ShadowOutcome {
    /// In shadow since then (ns since the Unix epoch).
    Shadowing {
        /// When it was put in shadow.
        since_ns: u64,
    },
    /// Promoted to production.
    Promoted {
        /// When it was put in shadow.
        since_ns: u64,
        /// When.
        at_ns: u64,
    },
    /// Rejected, and why (the promotion policy's or the agent's words).
    Rejected {
        /// When it was put in shadow.
        since_ns: u64,
        /// When.
        at_ns: u64,
        /// Why, for people.
        reason: String,
    },
}

/// A robot's history.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RobotRecord {
    /// Every version, oldest first.
    pub versions: Vec<VersionRecord>,
    /// The version agents should run.
    pub current: Option<u64>,
    /// The highest version number handed out, published or not (0: none).
    #[serde(default)]
    pub reserved: u64,
    /// The version in shadow, if one is.
    #[serde(default)]
    pub candidate: Option<u64>,
}

/// What opening the registry found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RegistryRecovery {
    /// Where an unparsable `registry.json` was moved, if it was.
    pub quarantined: Option<PathBuf>,
    /// Versions found again from their bundle files.
    pub versions_recovered: usize,
}

/// The registry of a trainer.
#[derive(Debug)]
pub struct Registry {
    dir: PathBuf,
    robots: BTreeMap<RobotId, RobotRecord>,
    recovery: RegistryRecovery,
}

/// Every robot's history, by robot.
pub type Robots = BTreeMap<RobotId, RobotRecord>;

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RegistryError + '_ {
    move |source| RegistryError::Io {
        path: path.to_owned(),
        source,
    }
}

impl Registry {
    /// Opens the registry in `dir` (empty when new). A `registry.json` that does not parse is
    /// quarantined and the registry rebuilt from the bundle files ([`Registry::recovery`]).
    pub fn open(dir: &Path) -> Result<Registry, RegistryError> {
        std::fs::create_dir_all(dir.join("bundles")).map_err(io(dir))?;
        let path = dir.join(file::FILE_NAME);
        let mut recovery = RegistryRecovery::default();
        let robots = match file::read_file(&path) {
            Ok(robots) => robots,
            Err(RegistryError::Parse { detail, .. }) => {
                let aside = dir.join(format!("{}.corrupt-{}", file::FILE_NAME, unix_now_ns()));
                std::fs::rename(&path, &aside).map_err(io(&path))?;
                tracing::error!(error = %detail, moved_to = %aside.display(), "registry.json does not parse; rebuilding it from the bundle files");
                recovery.quarantined = Some(aside);
                let robots = file::rebuild(&dir.join("bundles"));
                recovery.versions_recovered = robots.values().map(|r| r.versions.len()).sum();
                robots
            }
            Err(other) => return Err(other),
        };
        let registry = Registry {
            dir: dir.to_owned(),
            robots,
            recovery,
        };
        if registry.recovery.quarantined.is_some() {
            registry.save(&registry.robots)?;
        }
        Ok(registry)
    }

    /// What opening found.
    pub fn recovery(&self) -> &RegistryRecovery {
        &self.recovery
    }

    fn save(&self, robots: &Robots) -> Result<(), RegistryError> {
        file::write_file(&self.dir.join(file::FILE_NAME), robots)
    }

    /// Applies `change` to `robot`'s record on disk first, then in memory.
    fn commit<R>(
        &mut self,
        robot: &RobotId,
        change: impl FnOnce(&mut RobotRecord) -> R,
    ) -> Result<R, RegistryError> {
        let mut robots = self.robots.clone();
        let result = change(robots.entry(robot.clone()).or_default());
        self.save(&robots)?;
        self.robots = robots;
        Ok(result)
    }

    fn bundle_path(&self, robot: &RobotId, version: u64) -> PathBuf {
        self.dir
            .join("bundles")
            .join(robot.as_str())
            .join(format!("v{version:06}.bundle"))
    }

    /// Writes the bundle of a new version (refused when the version is known already).
    fn store_bundle(
        &self,
        robot: &RobotId,
        version: u64,
        bundle: &[u8],
    ) -> Result<(), RegistryError> {
        if let Some(r) = self.robots.get(robot) {
            if r.versions.iter().any(|v| v.version == version) {
                return Err(RegistryError::DuplicateVersion {
                    robot: robot.clone(),
                    version,
                });
            }
        }
        let path = self.bundle_path(robot, version);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(io(parent))?;
        }
        file::write_atomic(&path, bundle)
    }

    /// Reserves the next version number for `robot`, on disk before it is returned: no later
    /// reservation, here or after a restart, gets it again.
    pub fn reserve(&mut self, robot: &RobotId) -> Result<u64, RegistryError> {
        self.commit(robot, |r| {
            let last = r.versions.last().map_or(0, |v| v.version);
            r.reserved = r.reserved.max(last) + 1;
            r.reserved
        })
    }

    /// Adds a version (its number from [`Registry::reserve`]) with its signed bundle; it becomes
    /// current unless a higher version already is (a rollback published while this version
    /// trained: agents only ever move up). Returns whether it became current.
    pub fn add(
        &mut self,
        robot: &RobotId,
        record: VersionRecord,
        bundle: &[u8],
    ) -> Result<bool, RegistryError> {
        let version = record.version;
        self.store_bundle(robot, version, bundle)?;
        let current = self.commit(robot, |r| {
            let current = r.current.is_none_or(|c| c < record.version);
            if current {
                r.current = Some(record.version);
            }
            r.reserved = r.reserved.max(record.version);
            r.versions.push(record);
            r.versions.sort_by_key(|v| v.version);
            current
        })?;
        if current {
            self.mark_promoted(robot, version)?;
        }
        Ok(current)
    }

    /// Notes beside its bundle that `version` went to production, so that a registry rebuilt
    /// from the bundle files ([`file::rebuild`]) makes the highest of those current, never a
    /// candidate that was rejected or never promoted. Written after the registry commit: a
    /// crash between the two costs only a rebuild's choice of an older production version.
    fn mark_promoted(&self, robot: &RobotId, version: u64) -> Result<(), RegistryError> {
        file::write_atomic(
            &file::promoted_marker(&self.bundle_path(robot, version)),
            b"",
        )
    }

    /// Adds a version in shadow: stored and registered, not current. A candidate it replaces
    /// is rejected as superseded.
    pub fn add_candidate(
        &mut self,
        robot: &RobotId,
        mut record: VersionRecord,
        bundle: &[u8],
        now_ns: u64,
    ) -> Result<(), RegistryError> {
        self.store_bundle(robot, record.version, bundle)?;
        let version = record.version;
        record.shadow = Some(ShadowOutcome::Shadowing { since_ns: now_ns });
        self.commit(robot, |r| {
            if let Some(old) = r.candidate.take() {
                settle(r, old, now_ns, Some(format!("superseded by v{version}")));
            }
            r.candidate = Some(version);
            r.reserved = r.reserved.max(version);
            r.versions.push(record);
            r.versions.sort_by_key(|v| v.version);
        })
    }

    /// The version in shadow and since when (ns), if one is.
    pub fn candidate(&self, robot: &RobotId) -> Option<(u64, u64)> {
        let r = self.robots.get(robot)?;
        let version = r.candidate?;
        let since = r
            .versions
            .iter()
            .find(|v| v.version == version)?
            .shadow
            .as_ref();
        match since {
            Some(ShadowOutcome::Shadowing { since_ns }) => Some((version, *since_ns)),
            _ => Some((version, 0)),
        }
    }

    /// Every robot's candidate: (robot, version, since ns).
    pub fn candidates(&self) -> Vec<(RobotId, u64, u64)> {
        self.robots
            .keys()
            .filter_map(|robot| {
                self.candidate(robot)
                    .map(|(version, since)| (robot.clone(), version, since))
            })
            .collect()
    }

    /// Makes the candidate `version` current (unless a higher version already is). False when
    /// it is not the robot's candidate (any more).
    pub fn promote(
        &mut self,
        robot: &RobotId,
        version: u64,
        now_ns: u64,
    ) -> Result<bool, RegistryError> {
        self.settle_candidate(robot, version, now_ns, None)
    }

    /// Rejects the candidate `version` with `reason`. False when it is not the robot's
    /// candidate (any more).
    pub fn reject_candidate(
        &mut self,
        robot: &RobotId,
        version: u64,
        reason: String,
        now_ns: u64,
    ) -> Result<bool, RegistryError> {
        self.settle_candidate(robot, version, now_ns, Some(reason))
    }

    /// Ends the shadow of candidate `version`: promoted (no `rejection`: it becomes current
    /// unless a higher version already is) or rejected. False when it is not the robot's
    /// candidate (any more).
    fn settle_candidate(
        &mut self,
        robot: &RobotId,
        version: u64,
        now_ns: u64,
        rejection: Option<String>,
    ) -> Result<bool, RegistryError> {
        if self.robots.get(robot).and_then(|r| r.candidate) != Some(version) {
            return Ok(false);
        }
        let promoted = rejection.is_none();
        self.commit(robot, |r| {
            r.candidate = None;
            settle(r, version, now_ns, rejection);
            if promoted && r.current.is_none_or(|c| c < version) {
                r.current = Some(version);
            }
        })?;
        if promoted {
            self.mark_promoted(robot, version)?;
        }
        Ok(true)
    }

    /// Records an agent's verdict on a version.
    pub fn record_ack(
        &mut self,
        robot: &RobotId,
        version: u64,
        verdict: String,
    ) -> Result<bool, RegistryError> {
        let known = self
            .robots
            .get(robot)
            .is_some_and(|r| r.versions.iter().any(|v| v.version == version));
        if !known {
            return Ok(false);
        }
        self.commit(robot, |r| {
            if let Some(v) = r.versions.iter_mut().find(|v| v.version == version) {
                v.ack = Some(verdict);
            }
        })?;
        Ok(true)
    }

    /// A robot's history.
    pub fn robot(&self, robot: &RobotId) -> Option<&RobotRecord> {
        self.robots.get(robot)
    }

    /// Every robot with a history.
    pub fn robots(&self) -> impl Iterator<Item = (&RobotId, &RobotRecord)> {
        self.robots.iter()
    }

    /// The signed bundle of a version.
    pub fn bundle(&self, robot: &RobotId, version: u64) -> Result<Vec<u8>, RegistryError> {
        let pruned = self
            .robots
            .get(robot)
            .and_then(|r| r.versions.iter().find(|v| v.version == version))
            .and_then(|v| v.pruned_at_ns);
        if let Some(at_ns) = pruned {
            return Err(RegistryError::Pruned {
                robot: robot.clone(),
                version,
                at_ns,
            });
        }
        let path = self.bundle_path(robot, version);
        std::fs::read(&path).map_err(io(&path))
    }

    /// Deletes the bundle files of every robot's old versions ([`prune::versions_to_prune`]:
    /// beyond the `newest` highest, never current, candidate, the newest production versions
    /// or what `pinned` names), each record kept and marked. Files go before the record says
    /// so: a crash between leaves a record whose next prune finds the file gone and marks it.
    pub fn prune_bundles(
        &mut self,
        newest: usize,
        pinned: impl Fn(&RobotId, u64) -> bool,
    ) -> Result<Pruned, RegistryError> {
        let mut pruned = Pruned::default();
        let robots: Vec<(RobotId, Vec<u64>)> = self
            .robots
            .iter()
            .map(|(robot, r)| {
                let versions = prune::versions_to_prune(r, newest, |v| pinned(robot, v));
                (robot.clone(), versions)
            })
            .filter(|(_, versions)| !versions.is_empty())
            .collect();
        for (robot, versions) in robots {
            for &version in &versions {
                let bundle = self.bundle_path(&robot, version);
                pruned.bytes += remove_if_present(&bundle)?;
                remove_if_present(&file::promoted_marker(&bundle))?;
                pruned.files += 1;
            }
            let now_ns = unix_now_ns();
            self.commit(&robot, |r| {
                for v in r
                    .versions
                    .iter_mut()
                    .filter(|v| versions.contains(&v.version))
                {
                    v.pruned_at_ns = Some(now_ns);
                }
            })?;
            tracing::info!(%robot, ?versions, "old model bundles deleted by the registry's retention");
        }
        Ok(pruned)
    }

    /// The current bundle of a robot, if it has one.
    pub fn current_bundle(&self, robot: &RobotId) -> Option<(u64, Vec<u8>)> {
        let version = self.robots.get(robot)?.current?;
        self.bundle(robot, version).ok().map(|b| (version, b))
    }
}

/// What [`Registry::prune_bundles`] deleted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Pruned {
    /// Bundle files.
    pub files: u64,
    /// Their bytes.
    pub bytes: u64,
}

/// Deletes `path`; its size, or 0 when it was gone already.
fn remove_if_present(path: &Path) -> Result<u64, RegistryError> {
    let bytes = match std::fs::metadata(path) {
        Ok(m) => m.len(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(io(path)(e)),
    };
    match std::fs::remove_file(path) {
        Ok(()) => Ok(bytes),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(0),
        Err(e) => Err(io(path)(e)),
    }
}

/// Ends a version's time in shadow: promoted (`rejected` none) or rejected.
fn settle(r: &mut RobotRecord, version: u64, at_ns: u64, rejected: Option<String>) {
    let Some(v) = r.versions.iter_mut().find(|v| v.version == version) else {
        return;
    };
    let since_ns = match v.shadow {
        Some(ShadowOutcome::Shadowing { since_ns }) => since_ns,
        _ => 0,
    };
    v.shadow = Some(match rejected {
        None => ShadowOutcome::Promoted { since_ns, at_ns },
        Some(reason) => ShadowOutcome::Rejected {
            since_ns,
            at_ns,
            reason,
        },
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trigger::Trigger;

    fn id(robot: &str) -> RobotId {
        RobotId::new(robot).unwrap()
    }

    fn record(version: u64) -> VersionRecord {
        VersionRecord {
            version,
            created_at_ns: version,
            trigger: Trigger::First,
            rollback_of: None,
            threshold: 3.0,
            calibration_windows: 10,
            train_windows: 40,
            duration_s: 1.0,
            ack: None,
            shadow: None,
            pruned_at_ns: None,
        }
    }

    #[test]
    fn a_candidate_is_current_only_once_promoted_and_its_fate_survives_a_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = Registry::open(dir.path()).unwrap();
        let v1 = r.reserve(&id("arm-01")).unwrap();
        r.add(&id("arm-01"), record(v1), b"v1").unwrap();
        let v2 = r.reserve(&id("arm-01")).unwrap();
        r.add_candidate(&id("arm-01"), record(v2), b"v2", 100)
            .unwrap();
        assert_eq!(
            r.current_bundle(&id("arm-01")).unwrap().0,
            v1,
            "a candidate is not current"
        );
        assert_eq!(r.candidate(&id("arm-01")), Some((v2, 100)));
        let v3 = r.reserve(&id("arm-01")).unwrap();
        r.add_candidate(&id("arm-01"), record(v3), b"v3", 200)
            .unwrap();
        assert!(
            !r.promote(&id("arm-01"), v2, 300).unwrap(),
            "superseded: no longer the candidate"
        );
        let r = {
            drop(r);
            let mut r = Registry::open(dir.path()).unwrap();
            assert_eq!(r.candidates(), [(id("arm-01"), v3, 200)]);
            assert!(r.promote(&id("arm-01"), v3, 300).unwrap());
            r
        };
        let record = r.robot(&id("arm-01")).unwrap();
        assert_eq!(record.current, Some(v3));
        assert_eq!(record.candidate, None);
        assert!(matches!(
            &record.versions[1].shadow,
            Some(ShadowOutcome::Rejected { reason, .. }) if reason == "superseded by v3"
        ));
        assert_eq!(
            record.versions[2].shadow,
            Some(ShadowOutcome::Promoted {
                since_ns: 200,
                at_ns: 300
            })
        );
        let mut r = r;
        let v4 = r.reserve(&id("arm-01")).unwrap();
        r.add_candidate(&id("arm-01"), record_of(v4), b"v4", 400)
            .unwrap();
        assert!(r
            .reject_candidate(&id("arm-01"), v4, "too many flags".into(), 500)
            .unwrap());
        assert_eq!(r.current_bundle(&id("arm-01")).unwrap().0, v3);
    }

    fn record_of(version: u64) -> VersionRecord {
        record(version)
    }

    #[test]
    fn retention_deletes_old_bundles_keeps_their_records_and_never_reuses_a_number() {
        let dir = tempfile::tempdir().unwrap();
        let robot = id("arm-01");
        let mut r = Registry::open(dir.path()).unwrap();
        for _ in 0..6 {
            let v = r.reserve(&robot).unwrap();
            r.add(&robot, record(v), b"signed bytes").unwrap();
        }
        // Newest two (v6, v5) and the production pair (the same) stay; v2 is pinned.
        let pruned = r.prune_bundles(2, |_, v| v == 2).unwrap();
        assert_eq!(
            pruned,
            Pruned {
                files: 3,
                bytes: 3 * 12
            }
        );
        for (v, kept) in [
            (1, false),
            (2, true),
            (3, false),
            (4, false),
            (5, true),
            (6, true),
        ] {
            let path = dir.path().join(format!("bundles/arm-01/v{v:06}.bundle"));
            assert_eq!(path.exists(), kept, "v{v}");
            assert_eq!(r.bundle(&robot, v).is_ok(), kept, "v{v}");
        }
        assert!(matches!(
            r.bundle(&robot, 1),
            Err(RegistryError::Pruned { version: 1, .. })
        ));
        assert_eq!(
            r.prune_bundles(2, |_, v| v == 2).unwrap(),
            Pruned::default()
        );
        drop(r);

        let mut r = Registry::open(dir.path()).unwrap();
        let history = r.robot(&robot).unwrap();
        assert_eq!(history.versions.len(), 6, "every record stays");
        assert_eq!(
            history
                .versions
                .iter()
                .filter(|v| v.pruned_at_ns.is_some())
                .count(),
            3
        );
        assert_eq!(r.current_bundle(&robot).map(|(v, _)| v), Some(6));
        assert_eq!(r.reserve(&robot).unwrap(), 7);
        drop(r);

        // Rebuilt from the bundles left, the numbers still climb past every one handed out.
        std::fs::write(dir.path().join("registry.json"), b"{ torn").unwrap();
        let mut r = Registry::open(dir.path()).unwrap();
        assert_eq!(r.robot(&robot).unwrap().current, Some(6));
        assert!(r.reserve(&robot).unwrap() > 6);
    }

    #[test]
    fn a_corrupt_registry_is_set_aside_and_rebuilt_from_the_bundles() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut r = Registry::open(dir.path()).unwrap();
            for robot in [id("arm-01"), id("arm-02")] {
                for _ in 0..2 {
                    let v = r.reserve(&robot).unwrap();
                    r.add(&robot, record(v), b"not a bundle").unwrap();
                }
            }
        }
        std::fs::write(dir.path().join("registry.json"), b"{\"arm-01\": [trunc").unwrap();
        let mut r = Registry::open(dir.path()).unwrap();
        let recovery = r.recovery().clone();
        assert_eq!(recovery.versions_recovered, 4);
        assert!(
            recovery.quarantined.unwrap().exists(),
            "the bad file is kept aside"
        );
        assert_eq!(
            r.current_bundle(&id("arm-02")),
            Some((2, b"not a bundle".to_vec()))
        );
        assert_eq!(r.reserve(&id("arm-01")).unwrap(), 3, "numbers stay unique");
        drop(r);
        let r = Registry::open(dir.path()).unwrap();
        assert_eq!(
            r.recovery(),
            &RegistryRecovery::default(),
            "rewritten whole"
        );
        assert_eq!(r.robot(&id("arm-01")).unwrap().reserved, 3);
    }

    #[test]
    fn a_reserved_number_is_never_handed_out_twice_even_if_unused() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = Registry::open(dir.path()).unwrap();
        let training = r.reserve(&id("arm-01")).unwrap();
        let rollback = r.reserve(&id("arm-01")).unwrap();
        assert_eq!((training, rollback), (1, 2));
        assert!(r.add(&id("arm-01"), record(rollback), b"b2").unwrap());
        // The training that started first ends last: kept, but not current.
        assert!(!r.add(&id("arm-01"), record(training), b"b1").unwrap());
        assert_eq!(r.current_bundle(&id("arm-01")), Some((2, b"b2".to_vec())));
        assert!(r.add(&id("arm-01"), record(training), b"again").is_err());
        drop(r);
        let mut r = Registry::open(dir.path()).unwrap();
        assert_eq!(r.reserve(&id("arm-01")).unwrap(), 3);
    }

    #[test]
    fn a_failed_write_changes_nothing_in_memory() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = Registry::open(dir.path()).unwrap();
        r.add(&id("arm-01"), record(1), b"b1").unwrap();
        // registry.json can no longer be replaced: its temporary file's place is a directory.
        let blocker = dir.path().join("registry.json.tmp");
        std::fs::create_dir_all(blocker.join("x")).unwrap();
        assert!(r.add(&id("arm-01"), record(2), b"b2").is_err());
        assert_eq!(r.robot(&id("arm-01")).unwrap().current, Some(1));
        assert!(r.reserve(&id("arm-01")).is_err());
        assert_eq!(r.robot(&id("arm-01")).unwrap().reserved, 1);
    }

    #[test]
    fn versions_acks_and_bundles_survive_a_reopen() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut r = Registry::open(dir.path()).unwrap();
            assert_eq!(r.reserve(&id("arm-01")).unwrap(), 1);
            r.add(&id("arm-01"), record(1), b"b1").unwrap();
            r.add(&id("arm-01"), record(2), b"b2").unwrap();
            assert!(r.record_ack(&id("arm-01"), 2, "accepted".into()).unwrap());
            assert!(!r.record_ack(&id("arm-09"), 1, "accepted".into()).unwrap());
        }
        let mut r = Registry::open(dir.path()).unwrap();
        assert_eq!(r.reserve(&id("arm-01")).unwrap(), 3);
        assert_eq!(r.current_bundle(&id("arm-01")), Some((2, b"b2".to_vec())));
        assert_eq!(r.bundle(&id("arm-01"), 1).unwrap(), b"b1");
        assert_eq!(
            r.robot(&id("arm-01")).unwrap().versions[1].ack.as_deref(),
            Some("accepted")
        );
    }

    #[test]
    fn a_registry_of_schema_1_still_loads_and_is_written_back_as_schema_2() {
        let dir = tempfile::tempdir().unwrap();
        let fixture = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/registry-schema-1.json"
        );
        std::fs::copy(fixture, dir.path().join(file::FILE_NAME)).unwrap();
        let mut r = Registry::open(dir.path()).unwrap();
        assert_eq!(
            r.recovery(),
            &RegistryRecovery::default(),
            "read, not rebuilt"
        );
        let arm = r.robot(&id("arm-01")).unwrap();
        assert_eq!(arm.current, Some(3));
        assert_eq!(arm.candidate, Some(4));
        let triggers: Vec<Trigger> = arm.versions.iter().map(|v| v.trigger).collect();
        assert_eq!(
            triggers,
            [
                Trigger::First,
                Trigger::Drift,
                Trigger::Rollback,
                Trigger::Rollout
            ]
        );
        assert_eq!(arm.versions[2].rollback_of, Some(1));
        assert!(matches!(
            arm.versions[1].shadow,
            Some(ShadowOutcome::Rejected { ref reason, .. }) if reason == "too many flags"
        ));
        assert_eq!(arm.versions[0].ack.as_deref(), Some("accepted"));
        assert_eq!(
            r.robot(&id("arm-02")).unwrap().versions[0].trigger,
            Trigger::Recovered
        );
        // The next change writes the current schema, which reads back the same.
        assert_eq!(r.reserve(&id("arm-02")).unwrap(), 2);
        let text = std::fs::read_to_string(dir.path().join(file::FILE_NAME)).unwrap();
        assert!(text.contains("\"schema\": 2"), "{text}");
        let again = file::read_file(&dir.path().join(file::FILE_NAME)).unwrap();
        assert_eq!(&again, &r.robots);
    }

    #[test]
    fn a_newer_schema_is_refused_and_left_untouched() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(file::FILE_NAME);
        std::fs::write(&path, br#"{"schema": 99, "robots": {}}"#).unwrap();
        let err = Registry::open(dir.path()).unwrap_err();
        assert!(
            matches!(
                err,
                RegistryError::NewerSchema {
                    found: 99,
                    newest: SCHEMA,
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(
            std::fs::read(&path).unwrap(),
            br#"{"schema": 99, "robots": {}}"#
        );
    }

    #[test]
    fn a_rebuilt_registry_makes_the_highest_promoted_version_current_never_a_rejected_candidate() {
        let dir = tempfile::tempdir().unwrap();
        let arm = id("arm-01");
        {
            let mut r = Registry::open(dir.path()).unwrap();
            let v1 = r.reserve(&arm).unwrap();
            r.add(&arm, record(v1), b"v1").unwrap();
            // v2 promoted from shadow, v3 rejected, v4 still in shadow.
            for (v, promote) in [(2, Some(true)), (3, Some(false)), (4, None)] {
                assert_eq!(r.reserve(&arm).unwrap(), v);
                r.add_candidate(&arm, record(v), b"candidate", 10).unwrap();
                match promote {
                    Some(true) => assert!(r.promote(&arm, v, 20).unwrap()),
                    Some(false) => {
                        assert!(r.reject_candidate(&arm, v, "flags".into(), 20).unwrap())
                    }
                    None => {}
                }
            }
            assert_eq!(r.robot(&arm).unwrap().current, Some(2));
        }
        std::fs::write(dir.path().join(file::FILE_NAME), b"torn").unwrap();
        let mut r = Registry::open(dir.path()).unwrap();
        assert!(r.recovery().quarantined.is_some());
        let record = r.robot(&arm).unwrap();
        assert_eq!(
            record.current,
            Some(2),
            "the highest promoted, not v3 or v4"
        );
        assert_eq!(record.versions.len(), 4, "every bundle kept");
        assert_eq!(r.reserve(&arm).unwrap(), 5, "numbers stay unique");
    }

    #[test]
    fn an_invalid_robot_id_is_a_parse_error_and_the_registry_is_rebuilt() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(file::FILE_NAME),
            br#"{"schema": 2, "robots": {"arm/01": {"versions": [], "current": null}}}"#,
        )
        .unwrap();
        let r = Registry::open(dir.path()).unwrap();
        assert!(r.recovery().quarantined.is_some());
        assert_eq!(r.robots().count(), 0);
    }
}
