//! Injecting the schedule's faults into the running fleet.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::judge::Check;
use super::schedule::Fault;
use super::{Soak, SoakOptions};
use crate::{metric, scrape, series};

impl Soak<'_> {
    /// Injects `fault` and heals it; says what happened.
    pub(super) async fn inject(&mut self, fault: Fault) -> String {
        match fault {
            Fault::RouterRestart { down } => {
                self.procs.kill("router");
                tokio::time::sleep(down).await;
                self.keep_log("router");
                if let Some(w) = self.watched.get_mut("router") {
                    w.life += 1;
                }
                self.fleet.restart_router(&mut self.procs);
                format!("down {down:?}")
            }
            Fault::AgentRestart { robot } => {
                self.procs.kill(&SoakOptions::robot(robot));
                self.start_agent(robot);
                SoakOptions::robot(robot)
            }
            Fault::Partition { length } => {
                self.proxy.black_hole(true);
                tokio::time::sleep(length).await;
                self.proxy.black_hole(false);
                format!("{} for {length:?}", SoakOptions::robot(0))
            }
            Fault::TrainerKillDuringTraining => {
                let caught = self.until_training(Duration::from_secs(120)).await;
                self.procs.kill("trainer");
                self.start_trainer();
                if caught {
                    "killed while training".into()
                } else {
                    "no training ran within 120 s: killed anyway".into()
                }
            }
            Fault::TrainerKillDuringWrites => {
                self.procs.kill("trainer");
                self.start_trainer();
                "killed mid-stream".into()
            }
            Fault::DiskFull { robot, length } => {
                let store = self
                    .opts
                    .dir
                    .join("trainer/robots")
                    .join(SoakOptions::robot(robot));
                let until = Instant::now() + length;
                while Instant::now() < until {
                    fill_ahead(&store);
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                let removed = remove_full_disk(&store);
                format!(
                    "{} for {length:?} ({removed} files failed)",
                    SoakOptions::robot(robot)
                )
            }
            Fault::RolloutAborted { after } => {
                // The trainer may still be starting after the previous fault: ask until it
                // answers (a refusal is an answer, and fails the check below).
                let until = Instant::now() + Duration::from_secs(60);
                let (started, said) = loop {
                    let (started, said) = self.fleet.control(&[
                        "rollout",
                        "start",
                        "--description",
                        "soak: started to be aborted",
                    ]);
                    if started || !said.trim().is_empty() || Instant::now() >= until {
                        break (started, said);
                    }
                    tokio::time::sleep(Duration::from_secs(2)).await;
                };
                tokio::time::sleep(after).await;
                let (aborted, said_abort) = self.fleet.control(&["rollout", "abort"]);
                let note = format!("start: {}; abort: {}", said.trim(), said_abort.trim());
                if !(started && aborted) {
                    self.checks.push(Check {
                        name: "a rollout starts and aborts".into(),
                        ok: Some(false),
                        detail: note.clone(),
                    });
                }
                note
            }
            Fault::ClockOffset { robot, offset_s } => {
                self.clock_offsets.insert(robot, offset_s);
                self.procs.kill(&SoakOptions::robot(robot));
                self.start_agent(robot);
                format!(
                    "{} restarted {offset_s} s off the host's clock",
                    SoakOptions::robot(robot)
                )
            }
            Fault::CertificateExpiry { robot, down } => self.expire_certificate(robot, down).await,
        }
    }

    /// [`Fault::CertificateExpiry`]: a one-minute certificate, the link closed at its expiry,
    /// back after re-issue without a restart. A failed expectation is a failed check.
    async fn expire_certificate(&mut self, robot: usize, down: Duration) -> String {
        let name = SoakOptions::robot(robot);
        self.fleet.issue_certificate(&name, &["--minutes", "1"]);
        let expires = Instant::now() + Duration::from_secs(60);
        self.procs.kill(&name);
        self.start_agent(robot);
        let addr = self.watched[&name].metrics;
        let connected = "sentinel_agent_zenoh_connected";
        let up = until_metric(addr, connected, 1.0, Duration::from_secs(50)).await;
        // The router closes the link at expiry; allow the agent's matching status to follow.
        let closed = until_metric(
            addr,
            connected,
            0.0,
            expires.saturating_duration_since(Instant::now()) + Duration::from_secs(20),
        )
        .await;
        let closed_after_expiry = closed && Instant::now() + Duration::from_secs(1) >= expires;
        tokio::time::sleep(down).await;
        self.fleet.issue_certificate(&name, &[]);
        let back = until_metric(addr, connected, 1.0, Duration::from_secs(60)).await;
        let note = format!(
            "{name}: linked on the short certificate {up}, closed at expiry {closed_after_expiry}, \
             back after re-issue {back}"
        );
        if !(up && closed_after_expiry && back) {
            self.checks.push(Check {
                name: "an expired certificate closes its link, a re-issued one reconnects".into(),
                ok: Some(false),
                detail: note.clone(),
            });
        }
        note
    }

    async fn until_training(&self, within: Duration) -> bool {
        let until = Instant::now() + within;
        while Instant::now() < until {
            if let Some(addr) = self.watched["trainer"].metrics {
                let text = scrape(addr).await;
                if metric(&text, "sentinel_trainer_trainings_running") >= Some(1.0) {
                    return true;
                }
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        false
    }
}

/// Waits until the agent at `addr` shows `value` for the gauge `name`; false after `within`.
async fn until_metric(addr: Option<SocketAddr>, name: &str, value: f64, within: Duration) -> bool {
    let Some(addr) = addr else {
        return false;
    };
    let until = Instant::now() + within;
    loop {
        let text = scrape(addr).await;
        if metric(&text, &series(&text, name)) == Some(value) {
            return true;
        }
        if Instant::now() >= until {
            return false;
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

/// Makes the next few store files of `store` a full disk (links to /dev/full).
fn fill_ahead(store: &Path) {
    let highest = std::fs::read_dir(store)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| crate::stored::store_file_number(&e.path()))
        .max()
        .unwrap_or(0);
    for n in highest + 1..=highest + 3 {
        let path = store.join(format!("data-{n:06}.mcap"));
        if std::fs::symlink_metadata(&path).is_err() {
            std::os::unix::fs::symlink("/dev/full", &path).ok();
        }
    }
}

/// Removes the full-disk links from `store`; how many the trainer had tried to write.
fn remove_full_disk(store: &Path) -> usize {
    let mut links: Vec<(u32, PathBuf)> = std::fs::read_dir(store)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_symlink())
        .filter_map(|p| Some((crate::stored::store_file_number(&p)?, p)))
        .collect();
    links.sort();
    let total = links.len();
    for (_, path) in &links {
        std::fs::remove_file(path).ok();
    }
    // The three ahead of the last write were never opened.
    total.saturating_sub(3)
}
