//! `registry.json`, the one owner of its format: versioned by [`SCHEMA`], read back from every
//! schema a trainer ever wrote, rebuilt from the bundle files when it does not parse.
//!
//! | schema | layout |
//! |---|---|
//! | 2 | `{ "schema": 2, "robots": { "<robot>": RobotRecord } }`: robots keyed by validated id, `trigger` a [`Trigger`] name |
//! | 1 | `{ "<robot>": RobotRecord }` (no schema field; trainers before schema 2) |
//!
//! A file of a newer schema is refused ([`RegistryError::NewerSchema`]) and left untouched: an
//! older trainer must not rebuild over what a newer one wrote.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sentinel_protocol::{ModelBundle, RobotId};
use serde::{Deserialize, Serialize};

use super::{RegistryError, RobotRecord, Robots, VersionRecord};
use crate::trigger::Trigger;

/// The registry file's name in the trainer's data directory.
pub const FILE_NAME: &str = "registry.json";

/// The schema this trainer writes.
pub const SCHEMA: u32 = 2;

/// The file as read from schema 2 on.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Versioned {
    #[allow(dead_code)] // read to tell the schema, checked before
    schema: u32,
    robots: Robots,
}

/// The file as written.
#[derive(Serialize)]
struct VersionedRef<'a> {
    schema: u32,
    robots: &'a Robots,
}

/// Reads a registry file (no file: an empty registry).
pub fn read_file(path: &Path) -> Result<Robots, RegistryError> {
    let bytes = match std::fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeMap::new()),
        Err(source) => {
            return Err(RegistryError::Io {
                path: path.to_owned(),
                source,
            })
        }
    };
    parse(&bytes).map_err(|detail| match detail {
        Unreadable::Newer(found) => RegistryError::NewerSchema {
            path: path.to_owned(),
            found,
            newest: SCHEMA,
        },
        Unreadable::Parse(detail) => RegistryError::Parse {
            path: path.to_owned(),
            detail,
        },
    })
}

enum Unreadable {
    Newer(u32),
    Parse(String),
}

fn parse(bytes: &[u8]) -> Result<Robots, Unreadable> {
    let value: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| Unreadable::Parse(e.to_string()))?;
    let schema = match value.get("schema") {
        None => 1,
        Some(schema) => schema
            .as_u64()
            .and_then(|s| u32::try_from(s).ok())
            .ok_or_else(|| Unreadable::Parse(format!("schema {schema} is not a number")))?,
    };
    match schema {
        1 => serde_json::from_value(value).map_err(|e| Unreadable::Parse(e.to_string())),
        SCHEMA => serde_json::from_value::<Versioned>(value)
            .map(|file| file.robots)
            .map_err(|e| Unreadable::Parse(e.to_string())),
        newer if newer > SCHEMA => Err(Unreadable::Newer(newer)),
        other => Err(Unreadable::Parse(format!("unknown schema {other}"))),
    }
}

/// Writes `robots` as a registry file of [`SCHEMA`], durably.
pub fn write_file(path: &Path, robots: &Robots) -> Result<(), RegistryError> {
    let file = VersionedRef {
        schema: SCHEMA,
        robots,
    };
    let bytes = serde_json::to_vec_pretty(&file).map_err(|e| RegistryError::Parse {
        path: path.to_owned(),
        detail: e.to_string(),
    })?;
    write_atomic(path, &bytes)
}

/// The file beside a bundle saying its version went to production (`vNNNNNN.promoted`).
pub(super) fn promoted_marker(bundle: &Path) -> PathBuf {
    bundle.with_extension("promoted")
}

/// Every robot's versions as the bundle files under `bundles/` name them
/// (`<robot>/vNNNNNN.bundle`); the highest that went to production ([`promoted_marker`]) is
/// current, so a rejected or never-promoted candidate never is. A robot directory with no marker
/// at all was written before markers existed: its highest bundle is current, as it was then.
pub(super) fn rebuild(bundles: &Path) -> Robots {
    let mut robots = BTreeMap::new();
    let Ok(entries) = std::fs::read_dir(bundles) else {
        return robots;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let robot = match RobotId::new(&name) {
            Ok(robot) => robot,
            Err(e) => {
                tracing::warn!(dir = %entry.path().display(), error = %e, "not a robot's bundle directory; left out of the rebuilt registry");
                continue;
            }
        };
        let Ok(files) = std::fs::read_dir(entry.path()) else {
            continue;
        };
        let mut versions: Vec<u64> = files
            .flatten()
            .filter_map(|f| {
                let name = f.file_name().to_string_lossy().into_owned();
                name.strip_prefix('v')?
                    .strip_suffix(".bundle")?
                    .parse()
                    .ok()
            })
            .collect();
        versions.sort_unstable();
        let Some(&last) = versions.last() else {
            continue;
        };
        let dir = entry.path();
        let bundle = |version: u64| dir.join(format!("v{version:06}.bundle"));
        let promoted = versions
            .iter()
            .copied()
            .filter(|v| promoted_marker(&bundle(*v)).exists())
            .max();
        if promoted.is_none() {
            tracing::warn!(%robot, version = last, "no version marked as promoted (bundles written before markers): the highest is current");
        }
        let record = RobotRecord {
            versions: versions
                .into_iter()
                .map(|version| recovered(&bundle(version), version))
                .collect(),
            current: Some(promoted.unwrap_or(last)),
            reserved: last,
            candidate: None,
        };
        robots.insert(robot, record);
    }
    robots
}

/// A version's record, its figures read back from its bundle's manifest (our own file; an
/// unreadable one keeps the version number with zero figures).
fn recovered(path: &Path, version: u64) -> VersionRecord {
    let manifest = std::fs::read(path)
        .ok()
        .and_then(|bytes| ModelBundle::from_bytes(&bytes).ok())
        .and_then(|b| b.unverified_manifest().ok());
    VersionRecord {
        version,
        created_at_ns: manifest.as_ref().map_or(0, |m| m.created_at_ns),
        trigger: Trigger::Recovered,
        rollback_of: manifest
            .as_ref()
            .and_then(|m| m.metrics.get("rollback_of_version"))
            .map(|v| *v as u64),
        threshold: manifest.as_ref().map_or(0.0, |m| m.calibration.threshold),
        calibration_windows: manifest.as_ref().map_or(0, |m| m.calibration.windows),
        train_windows: manifest.as_ref().map_or(0, |m| m.training.windows),
        duration_s: manifest.as_ref().map_or(0.0, |m| m.training.duration_s),
        ack: None,
        shadow: None,
        pruned_at_ns: None,
    }
}

/// Writes `bytes` to `path` durably ([`sentinel_telemetry::durable::write_atomic`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RegistryError> {
    sentinel_telemetry::durable::write_atomic(path, bytes).map_err(|e| RegistryError::Io {
        path: e.path,
        source: e.source,
    })
}
