//! Where clips live: `<data_dir>/clips/<robot>/<window_end_ns>-v<version>.mcap`, bounded per
//! robot by count and bytes (oldest deleted first), listed and read back by name. A name is
//! parsed, never joined as given, so a request cannot reach outside the clip directory.

use std::path::{Path, PathBuf};

use sentinel_protocol::{AlarmEvent, RobotId};

/// One stored clip.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ClipInfo {
    /// The robot.
    pub robot: RobotId,
    /// Its file name (`<window_end_ns>-v<version>.mcap`), what `get` asks for.
    pub name: String,
    /// Robot clock of the alarm window's last frame, ns since the Unix epoch.
    pub window_end_ns: u64,
    /// The model version that raised the alarm.
    pub model_version: u64,
    /// Size, bytes.
    pub bytes: u64,
}

/// How many clips a robot keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClipLimits {
    /// At most this many per robot.
    pub max_clips: usize,
    /// At most this many bytes per robot.
    pub max_bytes: u64,
}

/// Why a clip could not be stored or read.
#[derive(Debug, thiserror::Error)]
pub enum ClipStoreError {
    /// A file operation failed.
    #[error("clip store {}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not a clip name (`<window_end_ns>-v<version>.mcap`).
    #[error("{0:?} is not a clip name (<window_end_ns>-v<version>.mcap)")]
    BadName(String),
    /// No such clip (never made, or deleted by retention).
    #[error("{robot} has no clip {name}")]
    NotFound {
        /// The robot.
        robot: RobotId,
        /// The name asked for.
        name: String,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ClipStoreError + '_ {
    move |source| ClipStoreError::Io {
        path: path.to_owned(),
        source,
    }
}

/// The clip name of an alarm.
pub fn clip_name(alarm: &AlarmEvent) -> String {
    format!("{}-v{}.mcap", alarm.window_end_ns, alarm.model_version)
}

/// `(window_end_ns, model_version)` of a clip name.
pub fn parse_name(name: &str) -> Option<(u64, u64)> {
    let (end, version) = name.strip_suffix(".mcap")?.split_once("-v")?;
    let digits = |s: &str| !s.is_empty() && s.len() <= 20 && s.bytes().all(|b| b.is_ascii_digit());
    if !(digits(end) && digits(version)) {
        return None;
    }
    Some((end.parse().ok()?, version.parse().ok()?))
}

/// The clips of a trainer.
#[derive(Debug, Clone)]
pub struct ClipStore {
    dir: PathBuf,
    limits: ClipLimits,
}

impl ClipStore {
    /// Clips under `dir` (created when missing).
    pub fn open(dir: &Path, limits: ClipLimits) -> Result<ClipStore, ClipStoreError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        Ok(ClipStore {
            dir: dir.to_owned(),
            limits,
        })
    }

    fn robot_dir(&self, robot: &RobotId) -> PathBuf {
        self.dir.join(robot.as_str())
    }

    /// Stores `bytes` as `alarm`'s clip (durably), then deletes the robot's oldest clips past
    /// the limits; returns the clip and those deleted.
    pub fn write(
        &self,
        alarm: &AlarmEvent,
        bytes: &[u8],
    ) -> Result<(ClipInfo, Vec<ClipInfo>), ClipStoreError> {
        let dir = self.robot_dir(&alarm.robot);
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        let name = clip_name(alarm);
        let path = dir.join(&name);
        sentinel_telemetry::durable::write_atomic(&path, bytes).map_err(|e| {
            ClipStoreError::Io {
                path: e.path,
                source: e.source,
            }
        })?;
        let info = ClipInfo {
            robot: alarm.robot.clone(),
            name,
            window_end_ns: alarm.window_end_ns,
            model_version: alarm.model_version,
            bytes: bytes.len() as u64,
        };
        let deleted = self.apply_limits(&alarm.robot)?;
        Ok((info, deleted))
    }

    /// Deletes `robot`'s oldest clips until it is within the limits.
    fn apply_limits(&self, robot: &RobotId) -> Result<Vec<ClipInfo>, ClipStoreError> {
        let mut clips = self.list(robot)?;
        let mut total: u64 = clips.iter().map(|c| c.bytes).sum();
        let mut deleted = Vec::new();
        while clips.len() > self.limits.max_clips.max(1)
            || (total > self.limits.max_bytes && clips.len() > 1)
        {
            let oldest = clips.remove(0);
            let path = self.robot_dir(robot).join(&oldest.name);
            match std::fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(io(&path)(e)),
            }
            total -= oldest.bytes;
            deleted.push(oldest);
        }
        Ok(deleted)
    }

    /// `robot`'s clips, oldest first (none: an empty list).
    pub fn list(&self, robot: &RobotId) -> Result<Vec<ClipInfo>, ClipStoreError> {
        let dir = self.robot_dir(robot);
        let entries = match std::fs::read_dir(&dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(io(&dir)(e)),
        };
        let mut clips: Vec<ClipInfo> = entries
            .flatten()
            .filter_map(|entry| {
                let name = entry.file_name().to_str()?.to_owned();
                let (window_end_ns, model_version) = parse_name(&name)?;
                Some(ClipInfo {
                    robot: robot.clone(),
                    window_end_ns,
                    model_version,
                    bytes: entry.metadata().ok()?.len(),
                    name,
                })
            })
            .collect();
        clips.sort_by_key(|c| (c.window_end_ns, c.model_version));
        Ok(clips)
    }

    /// Every robot's clips, by robot then oldest first.
    pub fn list_all(&self) -> Result<Vec<ClipInfo>, ClipStoreError> {
        let entries = std::fs::read_dir(&self.dir).map_err(io(&self.dir))?;
        let mut robots: Vec<RobotId> = entries
            .flatten()
            .filter_map(|e| RobotId::new(e.file_name().to_str()?).ok())
            .collect();
        robots.sort();
        let mut all = Vec::new();
        for robot in robots {
            all.extend(self.list(&robot)?);
        }
        Ok(all)
    }

    /// The bytes of `robot`'s clip `name`.
    pub fn read(&self, robot: &RobotId, name: &str) -> Result<Vec<u8>, ClipStoreError> {
        if parse_name(name).is_none() {
            return Err(ClipStoreError::BadName(name.to_owned()));
        }
        let path = self.robot_dir(robot).join(name);
        std::fs::read(&path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => ClipStoreError::NotFound {
                robot: robot.clone(),
                name: name.to_owned(),
            },
            _ => io(&path)(e),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sentinel_protocol::AlarmState;

    fn alarm(end: u64) -> AlarmEvent {
        AlarmEvent {
            robot: RobotId::new("arm-02").unwrap(),
            state: AlarmState::Raised,
            window_start_ns: end - 10,
            window_end_ns: end,
            score: 5.0,
            threshold: 3.0,
            channel_contributions: vec![],
            model_version: 3,
        }
    }

    #[test]
    fn names_parse_strictly() {
        assert_eq!(parse_name("1766-v3.mcap"), Some((1766, 3)));
        for bad in [
            "../x-v1.mcap",
            "1-v.mcap",
            "-v1.mcap",
            "1-v1.mcap.tmp",
            "1-v1",
            "a-v1.mcap",
            "1-v-1.mcap",
        ] {
            assert_eq!(parse_name(bad), None, "{bad}");
        }
        assert_eq!(clip_name(&alarm(42)), "42-v3.mcap");
    }

    #[test]
    fn the_oldest_clips_go_past_the_count_and_the_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let store = ClipStore::open(
            dir.path(),
            ClipLimits {
                max_clips: 3,
                max_bytes: 250,
            },
        )
        .unwrap();
        let robot = RobotId::new("arm-02").unwrap();
        for end in [100, 200, 300] {
            let (_, deleted) = store.write(&alarm(end), &[0u8; 50]).unwrap();
            assert!(deleted.is_empty());
        }
        let (_, deleted) = store.write(&alarm(400), &[0u8; 50]).unwrap();
        assert_eq!(
            deleted.iter().map(|c| c.window_end_ns).collect::<Vec<_>>(),
            vec![100]
        );
        // 3 x 50 + 200 bytes is over 250: the two oldest go.
        let (info, deleted) = store.write(&alarm(500), &[1u8; 200]).unwrap();
        assert_eq!(
            deleted.iter().map(|c| c.window_end_ns).collect::<Vec<_>>(),
            vec![200, 300]
        );
        let names: Vec<String> = store
            .list(&robot)
            .unwrap()
            .into_iter()
            .map(|c| c.name)
            .collect();
        assert_eq!(names, vec!["400-v3.mcap", "500-v3.mcap"]);
        assert_eq!(store.read(&robot, &info.name).unwrap(), vec![1u8; 200]);
        assert!(matches!(
            store.read(&robot, "100-v3.mcap"),
            Err(ClipStoreError::NotFound { .. })
        ));
        assert!(matches!(
            store.read(&robot, "../../etc/passwd"),
            Err(ClipStoreError::BadName(_))
        ));
        assert_eq!(store.list_all().unwrap().len(), 2);
    }
}
