//! The end of a soak: versions acknowledged, agents stopped, delivery audited, logs read.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use super::judge::{self, Check};
use super::{Soak, SoakOptions};
use crate::{metric, outbox_chunks, scrape, series};

impl Soak<'_> {
    pub(super) fn largest_file_mib(&self) -> f64 {
        let robots = self.opts.dir.join("trainer/robots");
        (0..self.opts.robots)
            .flat_map(|i| {
                std::fs::read_dir(robots.join(SoakOptions::robot(i)))
                    .into_iter()
                    .flatten()
                    .flatten()
            })
            .filter_map(|e| e.metadata().ok())
            .map(|m| m.len() as f64 / 1048576.0)
            .fold(0.0, f64::max)
    }

    /// Every robot's agent runs the version the registry says is current (waiting up to a
    /// minute for one in flight), and no version number is used twice.
    pub(super) async fn versions_acknowledged(&mut self) {
        let registry = self.opts.dir.join("trainer/registry.json");
        let until = Instant::now() + Duration::from_secs(60);
        let mut behind = Vec::new();
        loop {
            behind.clear();
            let Ok(file) = sentinel_trainer::registry::read_file(&registry) else {
                behind.push("registry.json unreadable".to_owned());
                break;
            };
            for i in 0..self.opts.robots {
                let robot = SoakOptions::robot(i);
                let id = sentinel_protocol::RobotId::new(&robot).expect("a valid id");
                let Some(entry) = file.get(&id) else {
                    continue;
                };
                let mut versions: Vec<u64> = entry.versions.iter().map(|v| v.version).collect();
                let n = versions.len();
                versions.sort_unstable();
                versions.dedup();
                if versions.len() != n {
                    self.checks.push(Check {
                        name: format!("{robot} versions unique"),
                        ok: Some(false),
                        detail: format!("{n} records, {} distinct", versions.len()),
                    });
                }
                let running = match self.watched[&robot].metrics {
                    Some(addr) => {
                        let text = scrape(addr).await;
                        metric(&text, &series(&text, "sentinel_agent_model_version"))
                    }
                    None => None,
                };
                if running != entry.current.map(|v| v as f64) {
                    behind.push(format!(
                        "{robot} runs {running:?}, current {:?}",
                        entry.current
                    ));
                }
            }
            if behind.is_empty() || Instant::now() > until {
                break;
            }
            tokio::time::sleep(Duration::from_secs(1)).await;
        }
        self.checks.push(Check {
            name: "every robot runs its current version".into(),
            ok: Some(behind.is_empty()),
            detail: if behind.is_empty() {
                "all acknowledged".into()
            } else {
                behind.join("; ")
            },
        });
    }

    /// Stops the agents (SIGTERM: they flush and spill what is unacknowledged), then compares
    /// every chunk key stored with what the agents still hold.
    pub(super) async fn stop_and_audit(&mut self) -> Vec<Check> {
        for i in 0..self.opts.robots {
            let robot = SoakOptions::robot(i);
            if let Some(pid) = self.procs.try_pid(&robot) {
                Command::new("kill")
                    .args(["-TERM", &pid.to_string()])
                    .status()
                    .ok();
                self.procs.wait_exit(&robot, Duration::from_secs(60));
            }
        }
        let mut held = BTreeSet::new();
        for i in 0..self.opts.robots {
            let outbox = self
                .opts
                .dir
                .join(format!("models-{}", SoakOptions::robot(i)))
                .join("outbox");
            held.extend(outbox_chunks(&outbox));
        }
        let audit = self
            .auditor
            .take()
            .map(super::auditor::Auditor::finish)
            .unwrap_or_default();
        let copies = audit.copies();
        let d = judge::delivery(&copies, &held);
        let deleted = super::auditor::retention_deletions(&self.opts.dir);
        vec![
            super::auditor::read_whole(&audit, &deleted),
            Check {
                name: "no chunk stored twice".into(),
                ok: Some(d.twice.is_empty()),
                detail: format!(
                    "{} chunks ({} frames) stored, {} twice{}",
                    d.stored,
                    audit.frames(),
                    d.twice.len(),
                    first_few(&d.twice)
                ),
            },
            Check {
                name: "no chunk lost".into(),
                ok: Some(d.missing.is_empty()),
                detail: format!(
                    "{} missing{}; {} still held by agents (sent at their next start)",
                    d.missing.len(),
                    first_few(&d.missing),
                    d.held
                ),
            },
        ]
    }
}

fn first_few(keys: &[crate::ChunkKey]) -> String {
    if keys.is_empty() {
        return String::new();
    }
    let shown: Vec<String> = keys
        .iter()
        .take(5)
        .map(|k| format!("{:x}/{}", k.stream, k.seq))
        .collect();
    format!(" (e.g. {})", shown.join(", "))
}

/// A check per log: no panic anywhere.
pub(super) fn panics(dir: &Path) -> Vec<Check> {
    let mut checks = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.extension().is_none_or(|e| e != "log") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let panicked = text.lines().filter(|l| l.contains("panicked at")).count();
        let errors = text.lines().filter(|l| l.contains(" ERROR ")).count();
        checks.push(Check {
            name: format!(
                "{} never panicked",
                path.file_name().unwrap_or_default().to_string_lossy()
            ),
            ok: Some(panicked == 0),
            detail: format!("{panicked} panics, {errors} ERROR lines (faults cause some)"),
        });
    }
    checks
}
