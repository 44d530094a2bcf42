//! Helpers the workspace's multi-process tests share (`tests/tests/*.rs`): the binaries of the
//! same build, child processes killed however a test ends, bound addresses read back from what
//! a process printed (no pre-picked ports), and bounded waits on observable state.
//!
//! | helper | what |
//! |---|---|
//! | [`bin`] | path of `target/release/<name>`, with a clear message when it is missing |
//! | [`Procs`] | spawn with logs, kill, wait for exit; everything killed on drop |
//! | [`wait_for_line`] | the first line of a log that a parser accepts, within a deadline |
//! | [`metrics_addr`] | the `/metrics` address a process logged after binding port 0 |
//! | [`scrape`], [`metric`], [`series`], [`until`] | read `/metrics`, poll it until a predicate holds |

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// How long any single wait may take before the test fails.
pub const DEADLINE: Duration = Duration::from_secs(180);
/// How often waits look again.
pub const POLL: Duration = Duration::from_millis(250);

/// `target/release/<name>` of the build running this test.
pub fn bin(name: &str) -> PathBuf {
    // target/release/deps/<test>-xxxx -> target/release/<name>
    let exe = std::env::current_exe().expect("the test binary has a path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("test binaries live in target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: build the binaries first (cargo build --release --workspace --all-targets)",
        path.display()
    );
    path
}

/// Child processes by name, killed when dropped (however the test ends).
#[derive(Default)]
pub struct Procs(Vec<(String, Child)>);

impl Procs {
    /// Starts `cmd` as `name`, stdout and stderr into `log`.
    pub fn spawn(&mut self, name: &str, cmd: &mut Command, log: &Path) {
        let file = std::fs::File::create(log).expect("the log file can be created");
        let child = cmd
            .stdout(Stdio::from(file.try_clone().expect("a log file handle")))
            .stderr(Stdio::from(file))
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        self.0.push((name.to_owned(), child));
    }

    /// Kills `name` (SIGKILL: no clean shutdown) and reaps it.
    pub fn kill(&mut self, name: &str) {
        if let Some(i) = self.0.iter().position(|(n, _)| n == name) {
            let (_, mut child) = self.0.remove(i);
            child.kill().ok();
            child.wait().ok();
        }
    }

    /// Waits for `name` to exit on its own.
    pub fn wait_exit(&mut self, name: &str, timeout: Duration) -> std::process::ExitStatus {
        let i = self
            .0
            .iter()
            .position(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("no process {name}"));
        let started = Instant::now();
        loop {
            if let Some(status) = self.0[i].1.try_wait().expect("try_wait on a child") {
                self.0.remove(i);
                return status;
            }
            assert!(
                started.elapsed() < timeout,
                "{name} did not exit within {timeout:?}"
            );
            std::thread::sleep(POLL);
        }
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        for (_, child) in &mut self.0 {
            child.kill().ok();
            child.wait().ok();
        }
    }
}

/// The first line of `log` (re-read until `timeout`) that `parse` turns into a value.
pub fn wait_for_line<T>(log: &Path, timeout: Duration, parse: impl Fn(&str) -> Option<T>) -> T {
    let started = Instant::now();
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(v) = text.lines().find_map(&parse) {
            return v;
        }
        assert!(
            started.elapsed() < timeout,
            "nothing expected in {} within {timeout:?}:\n{text}",
            log.display()
        );
        std::thread::sleep(POLL);
    }
}

/// The address in a `url=http://ADDR/metrics` log field (what `MetricsServer` logs once bound).
pub fn parse_metrics_url(line: &str) -> Option<SocketAddr> {
    let (_, rest) = line.split_once("http://")?;
    rest.split_once("/metrics")?.0.parse().ok()
}

/// The `/metrics` address the process logging to `log` bound (it was given port 0).
pub fn metrics_addr(log: &Path) -> SocketAddr {
    wait_for_line(log, DEADLINE, |l| {
        l.contains("serving metrics")
            .then(|| parse_metrics_url(l))
            .flatten()
    })
}

/// The value of a series in OpenMetrics text (`name{labels}` as printed), if present.
pub fn metric(text: &str, series: &str) -> Option<f64> {
    text.lines().filter(|l| !l.starts_with('#')).find_map(|l| {
        l.strip_prefix(series)?
            .strip_prefix(' ')?
            .trim()
            .parse()
            .ok()
    })
}

/// The full series name of a single-robot metric as printed (its one label set).
pub fn series(text: &str, name: &str) -> String {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| {
            let (series, _) = l.split_once(' ')?;
            (series == name || series.starts_with(&format!("{name}{{"))).then(|| series.to_owned())
        })
        .unwrap_or_else(|| name.to_owned())
}

/// `/metrics` of `addr` (empty when it does not answer within 2 s).
pub async fn scrape(addr: SocketAddr) -> String {
    sentinel_telemetry::fetch(addr, "/metrics", Duration::from_secs(2))
        .await
        .unwrap_or_default()
}

/// Polls `addr`'s metrics until `f` holds; returns the text that satisfied it. On timeout the
/// test fails with the last metrics and the tail of every `*.log` in `logs`.
pub async fn until(what: &str, addr: SocketAddr, logs: &Path, f: impl Fn(&str) -> bool) -> String {
    let started = Instant::now();
    loop {
        let text = scrape(addr).await;
        if f(&text) {
            return text;
        }
        if started.elapsed() > DEADLINE {
            panic!(
                "timed out waiting for {what}\nlast metrics:\n{text}\nlogs:\n{}",
                log_tails(logs)
            );
        }
        tokio::time::sleep(POLL).await;
    }
}

/// The last 15 lines of every `*.log` in `dir`.
pub fn log_tails(dir: &Path) -> String {
    let mut dump = String::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        if entry.path().extension().is_some_and(|e| e == "log") {
            let log = std::fs::read_to_string(entry.path()).unwrap_or_default();
            let tail: Vec<&str> = log.lines().rev().take(15).collect();
            dump.push_str(&format!("--- {}\n", entry.path().display()));
            for l in tail.iter().rev() {
                dump.push_str(l);
                dump.push('\n');
            }
        }
    }
    dump
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_logged_metrics_url_is_read_back() {
        let line = "2026-12-17T02:00:00Z INFO sentinel_telemetry: serving metrics url=http://127.0.0.1:43127/metrics";
        assert_eq!(
            parse_metrics_url(line),
            Some(SocketAddr::from(([127, 0, 0, 1], 43127)))
        );
        assert_eq!(parse_metrics_url("serving metrics"), None);
        let text = "# HELP x\nsentinel_agent_windows_scored_total{robot=\"arm-01\"} 12\n";
        let s = series(text, "sentinel_agent_windows_scored_total");
        assert_eq!(metric(text, &s), Some(12.0));
    }
}
