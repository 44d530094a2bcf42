//! Reading a store back at start-up: every record of every file re-indexed, a file that cannot
//! be read moved to quarantine (never deleted), so no accepted data is lost to a bad byte.

use super::*;

impl RobotStore {
    /// Reads one file back into the index; quarantines it if it cannot be read or holds
    /// records that do not decode (after copying its good records into a new file).
    pub(super) fn read_back(&mut self, path: &Path) -> Result<(), StoreError> {
        // Only regular files: a device or a directory under a store file's name is moved aside
        // unread (reading /dev/zero would never end).
        if !std::fs::metadata(path).is_ok_and(|m| m.is_file()) {
            tracing::error!(path = %path.display(), "store file is not a regular file");
            return self.quarantine(path);
        }
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) => {
                tracing::error!(path = %path.display(), error = %e, "store file unreadable");
                return self.quarantine(path);
            }
        };
        if !bytes.starts_with(mcap::MAGIC) {
            tracing::error!(path = %path.display(), "store file does not start with the MCAP magic");
            return self.quarantine(path);
        }
        let options = mcap::read::Options::IgnoreEndMagic.into();
        let stream = match mcap::MessageStream::new_with_options(&bytes, options) {
            Ok(s) => s,
            Err(e) => {
                tracing::error!(path = %path.display(), error = %e, "store file is not MCAP");
                return self.quarantine(path);
            }
        };
        let mut good: Vec<(bool, u64, Vec<u8>)> = Vec::new();
        let mut bad = 0;
        for message in stream {
            let message = match message {
                Ok(m) => m,
                Err(e) => {
                    // The tail a killed process or a failed write left: every whole record
                    // before it is kept.
                    self.recovery.partial_files += 1;
                    tracing::info!(path = %path.display(), error = %e, "store file ends in a partial record");
                    break;
                }
            };
            let ok = match message.channel.topic.as_str() {
                TORQUE => match decode::<TorqueChunk>(&message.data) {
                    Ok(chunk) => {
                        match self.columns(&chunk) {
                            Ok(columns) => {
                                self.index_chunk(&chunk, &columns);
                            }
                            Err(_) => self.unusable += 1,
                        }
                        true
                    }
                    Err(e) => {
                        tracing::warn!(path = %path.display(), error = %e, "stored chunk does not decode");
                        false
                    }
                },
                ALARM => match decode::<AlarmEvent>(&message.data) {
                    Ok(event) => {
                        self.index_alarm(&event);
                        true
                    }
                    Err(e) => {
                        tracing::warn!(path = %path.display(), error = %e, "stored alarm does not decode");
                        false
                    }
                },
                _ => true,
            };
            if ok {
                good.push((
                    message.channel.topic == ALARM,
                    message.log_time,
                    message.data.into_owned(),
                ));
            } else {
                bad += 1;
            }
        }
        if bad == 0 {
            return Ok(());
        }
        self.recovery.bad_records += bad;
        // Copy the good records out, then move the file aside: the bad ones are read only once.
        for (alarm, log_time, raw) in &good {
            self.append(*alarm, *log_time, raw)?;
        }
        self.finish()?;
        self.recovery.salvaged_records += good.len();
        tracing::warn!(path = %path.display(), bad, salvaged = good.len(), "store file held undecodable records");
        self.quarantine(path)
    }

    /// Moves `path` into the store's `quarantine/` directory, where nothing reads it again.
    pub(super) fn quarantine(&mut self, path: &Path) -> Result<(), StoreError> {
        let dir = self.dir.join(QUARANTINE_DIR);
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        let name = path.file_name().unwrap_or_default();
        let target = dir.join(name);
        std::fs::rename(path, &target).map_err(io(path))?;
        self.recovery.quarantined_files += 1;
        tracing::warn!(from = %path.display(), to = %target.display(), "store file quarantined");
        Ok(())
    }
}
