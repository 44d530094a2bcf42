//! The store audit on its own thread, every few seconds whatever the fault schedule does: the
//! trainer's retention deletes a robot's oldest file every ~20 s at 10x, so an audit paced by
//! the sampling loop (which a two-minute fault holds up) could miss a file's last chunks and
//! count them lost. At the end, every file the retention policy deleted (the trainer logs its
//! final size) is checked to have been read whole: a chunk missing from a file read whole is
//! lost, not unaudited.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

use super::judge::Check;
use crate::StoreAudit;

/// How often the stores are read.
const EVERY: Duration = Duration::from_secs(2);

/// A running audit of the stores under one `robots` directory.
pub struct Auditor {
    audit: Arc<Mutex<StoreAudit>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    robots: PathBuf,
}

impl Auditor {
    /// Starts reading `robots` (`<trainer data>/robots`) every [`EVERY`].
    pub fn start(robots: PathBuf) -> Auditor {
        let audit = Arc::new(Mutex::new(StoreAudit::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (audit, stop, robots) = (audit.clone(), stop.clone(), robots.clone());
            std::thread::Builder::new()
                .name("store-audit".into())
                .spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        audit
                            .lock()
                            .unwrap_or_else(PoisonError::into_inner)
                            .update(&robots);
                        std::thread::park_timeout(EVERY);
                    }
                })
                .expect("the audit thread starts")
        };
        Auditor {
            audit,
            stop,
            thread: Some(thread),
            robots,
        }
    }

    /// Stops the thread and reads the stores a last time.
    pub fn finish(mut self) -> StoreAudit {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            t.join().ok();
        }
        let mut audit =
            std::mem::take(&mut *self.audit.lock().unwrap_or_else(PoisonError::into_inner));
        audit.update(&self.robots);
        audit
    }
}

/// Files the trainer's retention policy deleted, with their size then, from its logs in `dir`
/// (`store file deleted by the retention policy path=... bytes=...`).
pub fn retention_deletions(dir: &Path) -> Vec<(PathBuf, u64)> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !(name.starts_with("trainer") && name.ends_with(".log")) {
            continue;
        }
        let text = std::fs::read_to_string(entry.path()).unwrap_or_default();
        out.extend(text.lines().filter_map(deleted_file));
    }
    out
}

/// The path and size of one retention deletion log line (colours or not).
fn deleted_file(line: &str) -> Option<(PathBuf, u64)> {
    if !line.contains("deleted by the retention policy") {
        return None;
    }
    let plain = without_colours(line);
    let field = |name: &str| {
        let start = plain.find(&format!(" {name}="))? + name.len() + 2;
        plain[start..].split_whitespace().next().map(str::to_owned)
    };
    Some((PathBuf::from(field("path")?), field("bytes")?.parse().ok()?))
}

/// `line` without ANSI colour sequences (`ESC [ ... m`).
fn without_colours(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// Whether every deleted file was read at its final size.
pub fn read_whole(audit: &StoreAudit, deleted: &[(PathBuf, u64)]) -> Check {
    let short: Vec<String> = deleted
        .iter()
        .filter(|(path, bytes)| audit.read_size(path).is_none_or(|read| read < *bytes))
        .map(|(path, bytes)| {
            format!(
                "{} ({} of {bytes} bytes read)",
                path.display(),
                audit.read_size(path).unwrap_or(0)
            )
        })
        .collect();
    Check {
        name: "every file retention deleted was audited whole".into(),
        ok: Some(short.is_empty()),
        detail: if short.is_empty() {
            format!(
                "{} deleted files, each read at its final size",
                deleted.len()
            )
        } else {
            format!(
                "{} of {} deleted before read whole: {}",
                short.len(),
                deleted.len(),
                short.iter().take(3).cloned().collect::<Vec<_>>().join(", ")
            )
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_retention_line_gives_its_path_and_size_with_or_without_colours() {
        let coloured = "\u{1b}[2m2026-12-22T15:00:35Z\u{1b}[0m \u{1b}[32m INFO\u{1b}[0m store file deleted by the retention policy \u{1b}[3mpath\u{1b}[0m\u{1b}[2m=\u{1b}[0m/tmp/s/robots/arm-03/data-000000.mcap \u{1b}[3mbytes\u{1b}[0m\u{1b}[2m=\u{1b}[0m2430195 \u{1b}[3mold\u{1b}[0m\u{1b}[2m=\u{1b}[0mfalse";
        let expected = (
            PathBuf::from("/tmp/s/robots/arm-03/data-000000.mcap"),
            2430195,
        );
        assert_eq!(deleted_file(coloured), Some(expected.clone()));
        let plain = "2026 INFO store file deleted by the retention policy path=/tmp/s/robots/arm-03/data-000000.mcap bytes=2430195 old=false";
        assert_eq!(deleted_file(plain), Some(expected));
        assert_eq!(
            deleted_file("INFO store file written path=/x bytes=3"),
            None
        );
    }
}
