//! Helpers the workspace's multi-process tests share (`tests/tests/*.rs`): the binaries of the
//! same build, child processes killed however a test ends, bound addresses read back from what
//! a process printed (no pre-picked ports), and bounded waits on observable state.
//!
//! | helper | what |
//! |---|---|
//! | [`bin`] | path of `target/release/<name>`, with a clear message when it is missing |
//! | [`Procs`] | spawn with logs, kill, see or wait for an exit; everything killed on drop |
//! | [`wait_for_line`] | the first line of a log that a parser accepts, within a deadline |
//! | [`metrics_addr`] | the `/metrics` address a process logged after binding port 0 |
//! | [`scrape`], [`metric`], [`labelled`], [`series`], [`until`] | read `/metrics`, poll it until a predicate holds |
//! | [`BlackHoleProxy`] | a TCP proxy that can silently drop everything (a partition without FIN) |
//! | [`stored_chunks`], [`outbox_chunks`] | the chunk keys a trainer's store and an agent's outbox hold, read from their files |
//! | [`StoreAudit`] | every chunk key a trainer's stores ever held, read as the files grow (the soak's exactly-once audit) |
//! | [`soak`] | the long run: real processes, a fault schedule, sampled resources, judged growth and delivery |
//! | [`Fleet`] | a trainer key, a router on a port the OS picked (plain TCP, or mutual TLS with a `sentinel pki` CA and `sentinel acl` access control), and the trainer, agents, control commands and test clients on it |

pub mod soak;
mod stored;
pub use stored::{chunks_in, outbox_chunks, stored_chunks, ChunkKey, StoreAudit};

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// How long any single wait may take before the test fails.
pub const DEADLINE: Duration = Duration::from_secs(180);
/// How often waits look again.
pub const POLL: Duration = Duration::from_millis(250);

/// `target/release/<name>` of the build running this test (or the `soak` binary).
pub fn bin(name: &str) -> PathBuf {
    // target/release/deps/<test>-xxxx (a test) or target/release/soak -> target/release/<name>
    let exe = std::env::current_exe().expect("the test binary has a path");
    let parent = exe.parent().expect("a binary lives in a directory");
    let dir = if parent.file_name().is_some_and(|n| n == "deps") {
        parent.parent().expect("deps lives in target/<profile>")
    } else {
        parent
    };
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

    /// The OS process id of `name`.
    pub fn pid(&self, name: &str) -> u32 {
        self.try_pid(name)
            .unwrap_or_else(|| panic!("no process {name}"))
    }

    /// The OS process id of `name`, if it is listed.
    pub fn try_pid(&self, name: &str) -> Option<u32> {
        self.0
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, child)| child.id())
    }

    /// Kills `name` (SIGKILL: no clean shutdown) and reaps it.
    pub fn kill(&mut self, name: &str) {
        if let Some(i) = self.0.iter().position(|(n, _)| n == name) {
            let (_, mut child) = self.0.remove(i);
            child.kill().ok();
            child.wait().ok();
        }
    }

    /// How `name` ended, if it has (without waiting); a process that ended stays listed.
    pub fn exited(&mut self, name: &str) -> Option<std::process::ExitStatus> {
        let (_, child) = self
            .0
            .iter_mut()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("no process {name}"));
        child.try_wait().expect("try_wait on a child")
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

/// The value of the first series of `name` whose labels contain `label` (0 when none).
pub fn labelled(text: &str, name: &str, label: &str) -> f64 {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| l.split_once(' '))
        .find(|(series, _)| {
            (*series == name || series.starts_with(&format!("{name}{{"))) && series.contains(label)
        })
        .and_then(|(_, value)| value.trim().parse().ok())
        .unwrap_or(0.0)
}

/// A fleet on loopback: its directory, the router's endpoint (as the router printed it after
/// binding port 0) and the trainer's public key.
pub struct Fleet {
    /// Where logs, keys, stores and model directories go.
    pub dir: PathBuf,
    /// The router's endpoint; restarted routers listen on it again.
    pub endpoint: String,
    /// The trainer's public key, hex (what agents trust).
    pub public_key: String,
    /// The fleet's PKI directory when its links run mutual TLS ([`Fleet::start_tls`]).
    pub pki: Option<PathBuf>,
}

/// Runs one of the build's binaries to completion and returns its stdout; fails the test,
/// with its stderr, if it fails.
pub fn run_ok(name: &str, args: &[&str]) -> String {
    let out = Command::new(bin(name))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{name} runs: {e}"));
    assert!(
        out.status.success(),
        "{name} {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

impl Fleet {
    /// Makes a trainer key in `dir` and starts a router on a port the OS picks.
    pub fn start(dir: &Path, procs: &mut Procs) -> Fleet {
        let mut fleet = Fleet::keyed(dir, None);
        fleet.endpoint = fleet.router(procs, "tcp/127.0.0.1:0");
        fleet
    }

    /// [`Fleet::start`] the deployed way: a fleet CA (`sentinel pki`) in `dir/pki` with
    /// certificates for the router, the trainer, an operator `operator` and `robots`, and a
    /// router on `tls/127.0.0.1:0` with the access control `sentinel acl` generates for them.
    pub fn start_tls(dir: &Path, procs: &mut Procs, robots: &[&str]) -> Fleet {
        let pki = dir.join("pki");
        let pki_arg = pki.to_str().unwrap_or_default();
        run_ok(
            "sentinel",
            &["pki", "init", "--dir", pki_arg, "--fleet", "demo"],
        );
        let mut identities = vec![
            vec!["--router"],
            vec!["--trainer"],
            vec!["--operator", "operator"],
        ];
        identities.extend(robots.iter().map(|robot| vec!["--robot", robot]));
        for who in identities {
            run_ok(
                "sentinel",
                &[&["pki", "issue", "--dir", pki_arg][..], &who].concat(),
            );
        }
        let mut acl = vec!["acl", "--fleet", "demo", "--operator", "operator"];
        for robot in robots {
            acl.extend(["--robot", robot]);
        }
        std::fs::write(dir.join("acl.json"), run_ok("sentinel", &acl)).expect("acl.json written");
        let mut fleet = Fleet::keyed(dir, Some(pki));
        fleet.endpoint = fleet.router(procs, "tls/127.0.0.1:0");
        fleet
    }

    /// Re-issues `robot`'s certificate in the fleet's PKI (`sentinel pki issue --force`, plus
    /// `extra` such as `--minutes 1`): a rotation, or a short-lived one to test expiry.
    pub fn issue_certificate(&self, robot: &str, extra: &[&str]) {
        let pki = self.pki.as_ref().expect("a fleet started with start_tls");
        let pki_arg = pki.to_str().unwrap_or_default();
        let args = [
            &[
                "pki", "issue", "--dir", pki_arg, "--robot", robot, "--force",
            ][..],
            extra,
        ]
        .concat();
        run_ok("sentinel", &args);
    }

    /// A trainer key in `dir`; no router yet.
    fn keyed(dir: &Path, pki: Option<PathBuf>) -> Fleet {
        let key = dir.join("trainer.key");
        let public_key = run_ok(
            "sentinel-trainer",
            &["keygen", "--out", key.to_str().unwrap_or_default()],
        );
        Fleet {
            dir: dir.to_owned(),
            endpoint: String::new(),
            public_key: public_key.trim().to_owned(),
            pki,
        }
    }

    /// The flags that connect a process of `role` (`robots`, `trainer`, `router`,
    /// `operators`) and common name `name`: its certificate when the fleet runs TLS, else
    /// the permission to use plain TCP on loopback.
    pub fn transport_flags(&self, role: &str, name: &str) -> Vec<String> {
        let Some(pki) = &self.pki else {
            return vec!["--allow-plain-tcp".into()];
        };
        let base = pki.join(role).join(name);
        let path = |p: PathBuf| p.to_string_lossy().into_owned();
        vec![
            "--tls-ca".into(),
            path(pki.join("ca.pem")),
            "--tls-cert".into(),
            path(base.with_extension("pem")),
            "--tls-key".into(),
            path(base.with_extension("key")),
        ]
    }

    /// Starts a router on `listen` and returns the endpoint it printed once bound.
    fn router(&self, procs: &mut Procs, listen: &str) -> String {
        let log = self.dir.join("router.log");
        let mut cmd = Command::new(bin("sentinel"));
        cmd.args(["router", "--listen", listen])
            .args(self.transport_flags("router", "router"));
        if self.pki.is_some() {
            cmd.arg("--acl").arg(self.dir.join("acl.json"));
        }
        procs.spawn("router", &mut cmd, &log);
        wait_for_line(&log, DEADLINE, |l| {
            (l.starts_with("tcp/") || l.starts_with("tls/")).then(|| l.trim().to_owned())
        })
    }

    /// Starts the router again on the fleet's endpoint (the others are configured with it).
    pub fn restart_router(&self, procs: &mut Procs) {
        assert_eq!(self.router(procs, &self.endpoint), self.endpoint);
    }

    /// Starts the trainer (fast preset, first model after 3 cycles, metrics on a port the OS
    /// picks) and returns its metrics address.
    pub fn trainer(&self, procs: &mut Procs) -> SocketAddr {
        self.trainer_with(procs, &[])
    }

    /// [`Fleet::trainer`] with `extra` flags (e.g. `--config FILE`); a flag of the defaults
    /// given in `extra` replaces the default (e.g. `--epochs 60`, `--key OTHER`).
    pub fn trainer_with(&self, procs: &mut Procs, extra: &[&str]) -> SocketAddr {
        let data = self.dir.join("trainer");
        let log = self.dir.join("trainer.log");
        let key = self.dir.join("trainer.key");
        // Two epochs keep trainings short; a test that must catch one running asks for more.
        let defaults = [
            ("--key", key.to_str().unwrap_or_default()),
            ("--first-model-after-cycles", "3"),
            ("--epochs", "2"),
        ];
        let defaults = defaults
            .iter()
            .filter(|(flag, _)| !extra.contains(flag))
            .flat_map(|(flag, value)| [*flag, *value]);
        procs.spawn(
            "trainer",
            Command::new(bin("sentinel-trainer"))
                .args(["run"])
                .args(self.transport_flags("trainer", "trainer"))
                .args([
                    "--connect",
                    &self.endpoint,
                    "--data-dir",
                    data.to_str().unwrap_or_default(),
                    "--metrics-addr",
                    "127.0.0.1:0",
                    "--fast",
                ])
                .args(defaults)
                .args(extra),
            &log,
        );
        metrics_addr(&log)
    }

    /// [`Fleet::trainer`] with the config file `toml` (written to `dir/trainer.toml`).
    pub fn trainer_configured(&self, procs: &mut Procs, toml: &str) -> SocketAddr {
        let config = self.dir.join("trainer.toml");
        std::fs::write(&config, toml).unwrap_or_else(|e| panic!("{}: {e}", config.display()));
        self.trainer_with(procs, &["--config", config.to_str().unwrap_or_default()])
    }

    /// Starts an agent for `robot` (speed 5 unless `extra` names `--speed`, metrics on a port
    /// the OS picks) with `extra` flags and returns its metrics address.
    pub fn agent(&self, procs: &mut Procs, robot: &str, extra: &[&str]) -> SocketAddr {
        self.agent_via(&self.endpoint, procs, robot, extra)
    }

    /// [`Fleet::agent`], connecting to `endpoint` (e.g. a [`BlackHoleProxy`]) instead of the
    /// router.
    pub fn agent_via(
        &self,
        endpoint: &str,
        procs: &mut Procs,
        robot: &str,
        extra: &[&str],
    ) -> SocketAddr {
        self.agent_via_with_env(endpoint, procs, robot, extra, &[])
    }

    /// [`Fleet::agent_via`] with `env` set in the agent's environment (the soak's side-by-side
    /// runs, e.g. an allocator setting on every other agent).
    pub fn agent_via_with_env(
        &self,
        endpoint: &str,
        procs: &mut Procs,
        robot: &str,
        extra: &[&str],
        env: &[(String, String)],
    ) -> SocketAddr {
        let mut cmd = Command::new(bin("sentinel-agent"));
        cmd.envs(env.iter().map(|(k, v)| (k, v)));
        cmd.args(["--robot", robot])
            .args(self.transport_flags("robots", robot))
            .args([
                "--connect",
                endpoint,
                "--metrics-addr",
                "127.0.0.1:0",
                "--model-dir",
                self.dir
                    .join(format!("models-{robot}"))
                    .to_str()
                    .unwrap_or_default(),
                "--trust",
                &self.public_key,
            ])
            .args(if extra.contains(&"--speed") {
                &[][..]
            } else {
                &["--speed", "5"][..]
            })
            .args(extra);
        let log = self.dir.join(format!("{robot}.log"));
        procs.spawn(robot, &mut cmd, &log);
        metrics_addr(&log)
    }

    /// Runs a `sentinel-trainer` control command through the router; its success and stdout.
    pub fn control(&self, args: &[&str]) -> (bool, String) {
        self.control_as("operators", "operator", args)
    }

    /// [`Fleet::control`] presenting `role`/`name`'s certificate (on a TLS fleet).
    pub fn control_as(&self, role: &str, name: &str, args: &[&str]) -> (bool, String) {
        let out = Command::new(bin("sentinel-trainer"))
            .args(args)
            .args(self.transport_flags(role, name))
            .args(["--connect", &self.endpoint])
            .output()
            .expect("sentinel-trainer runs");
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
        )
    }

    /// [`Fleet::control`] again until the trainer accepts (a restarted trainer declares its
    /// queryables just after its metrics show the restored models); its stdout.
    pub async fn control_until_ok(&self, args: &[&str]) -> String {
        let started = Instant::now();
        loop {
            let (ok, said) = self.control(args);
            if ok {
                return said;
            }
            assert!(started.elapsed() < DEADLINE, "{args:?} refused: {said}");
            tokio::time::sleep(POLL).await;
        }
    }

    /// This test's own Zenoh client on the router (scouting off), retried until the router
    /// answers.
    pub async fn client(&self) -> zenoh::Session {
        let config = match &self.pki {
            Some(_) => self
                .client_config("operators", "operator", None)
                .expect("the operator's TLS config"),
            None => sentinel_net::config::client_config(std::slice::from_ref(&self.endpoint))
                .expect("a loopback client config"),
        };
        let started = Instant::now();
        loop {
            match zenoh::open(config.clone()).await {
                Ok(s) => return s,
                Err(e) if started.elapsed() < DEADLINE => {
                    eprintln!("router not up yet: {e}");
                    tokio::time::sleep(POLL).await;
                }
                Err(e) => panic!("no router: {e}"),
            }
        }
    }
}

impl Fleet {
    /// A client config on the fleet's TLS router presenting `role`/`name`'s certificate from
    /// the fleet's PKI, or `files` instead (a foreign or expired certificate).
    pub fn client_config(
        &self,
        role: &str,
        name: &str,
        files: Option<sentinel_net::TlsFiles>,
    ) -> Result<zenoh::Config, sentinel_net::config::ConfigError> {
        let pki = self.pki.as_ref().expect("a fleet started with start_tls");
        sentinel_net::ZenohArgs {
            connect: vec![self.endpoint.clone()],
            tls: Some(files.unwrap_or_else(|| sentinel_net::TlsFiles::in_pki_dir(pki, role, name))),
            ..Default::default()
        }
        .to_config()
    }
}

/// A TCP proxy of the test's own between an agent and its router, which can black-hole the
/// traffic: while it does, bytes are read and thrown away in both directions and connections
/// stay open (no FIN, no RST), as on a link that dies silently. Runs on the test's runtime.
pub struct BlackHoleProxy {
    /// The endpoint to give the agent (`tcp/127.0.0.1:PORT`).
    pub endpoint: String,
    dropping: std::sync::Arc<std::sync::atomic::AtomicBool>,
    task: tokio::task::JoinHandle<()>,
}

impl BlackHoleProxy {
    /// Listens on a loopback port the OS picks and forwards to `upstream` (`tcp/HOST:PORT`,
    /// or `tls/HOST:PORT`: TLS passes through it untouched).
    pub async fn start(upstream: &str) -> BlackHoleProxy {
        use std::sync::atomic::{AtomicBool, Ordering};
        let (scheme, address) = upstream
            .split_once('/')
            .filter(|(scheme, _)| matches!(*scheme, "tcp" | "tls"))
            .expect("a tcp/ or tls/HOST:PORT endpoint");
        let target: SocketAddr = address.parse().expect("a HOST:PORT endpoint");
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("a loopback port");
        let endpoint = format!("{scheme}/{}", listener.local_addr().expect("bound"));
        let dropping = std::sync::Arc::new(AtomicBool::new(false));
        let flag = dropping.clone();
        let task = tokio::spawn(async move {
            while let Ok((client, _)) = listener.accept().await {
                let Ok(server) = tokio::net::TcpStream::connect(target).await else {
                    continue;
                };
                let (cr, cw) = client.into_split();
                let (sr, sw) = server.into_split();
                for (mut from, mut to) in [
                    (
                        Box::new(cr) as Box<dyn tokio::io::AsyncRead + Unpin + Send>,
                        Box::new(sw) as Box<dyn tokio::io::AsyncWrite + Unpin + Send>,
                    ),
                    (Box::new(sr), Box::new(cw)),
                ] {
                    let flag = flag.clone();
                    tokio::spawn(async move {
                        use tokio::io::{AsyncReadExt, AsyncWriteExt};
                        let mut buf = vec![0u8; 64 * 1024];
                        loop {
                            let n = match from.read(&mut buf).await {
                                Ok(0) | Err(_) => return,
                                Ok(n) => n,
                            };
                            if flag.load(Ordering::SeqCst) {
                                continue;
                            }
                            if to.write_all(&buf[..n]).await.is_err() {
                                return;
                            }
                        }
                    });
                }
            }
        });
        BlackHoleProxy {
            endpoint,
            dropping,
            task,
        }
    }

    /// Starts or stops throwing the traffic away.
    pub fn black_hole(&self, on: bool) {
        self.dropping.store(on, std::sync::atomic::Ordering::SeqCst);
    }
}

impl Drop for BlackHoleProxy {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Frames the trainer's `/metrics` text says it stored for `robot` (0 when absent).
pub fn frames_stored(text: &str, robot: &str) -> f64 {
    metric(
        text,
        &format!("sentinel_trainer_frames_stored{{robot=\"{robot}\"}}"),
    )
    .unwrap_or(0.0)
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

/// Well-formed messages naming a robot of fleet `demo`, as an attacker's stock Zenoh client
/// sends them (the tests of what the router and the trainer believe).
pub mod forged {
    use rand::rngs::StdRng;
    use rand::SeedableRng;
    use sentinel_protocol::keys::{robot_key, Topic};
    use sentinel_protocol::{
        encode, test_util, AckVerdict, ChannelLayout, FleetId, InputSet, ModelAck, RobotId,
        TorqueChunk,
    };

    /// `text` as a robot id.
    pub fn id(text: &str) -> RobotId {
        RobotId::new(text).expect("a valid robot id")
    }

    /// `robot`'s key for `topic` in fleet `demo`.
    pub fn key(robot: &str, topic: Topic) -> String {
        robot_key(
            &FleetId::new("demo").expect("a valid fleet id"),
            &id(robot),
            topic,
        )
    }

    /// A valid 50-frame chunk naming `robot` with the default inputs, number `seq` of
    /// `stream` (about 6 kB), encoded.
    pub fn chunk(robot: &str, stream: u64, seq: u64) -> Vec<u8> {
        encode(&torque_chunk(robot, stream, seq))
            .expect("a valid chunk")
            .to_vec()
    }

    /// The chunk [`chunk`] encodes.
    pub fn torque_chunk(robot: &str, stream: u64, seq: u64) -> TorqueChunk {
        let width = InputSet::default().channels().width();
        TorqueChunk {
            robot: id(robot),
            channels: ChannelLayout::Set(InputSet::default()),
            sample_rate_hz: 100.0,
            stream,
            seq,
            oldest_unacked_seq: 0,
            first_frame: seq * 50,
            timestamp_ns: 1 + seq * 500_000_000,
            frame_count: 50,
            frames: vec![1.0; 50 * width],
        }
    }

    /// An alarm event naming `robot`.
    pub fn alarm(robot: &str) -> Vec<u8> {
        let alarm = sentinel_protocol::AlarmEvent {
            robot: id(robot),
            ..test_util::alarm_event(&mut StdRng::seed_from_u64(1))
        };
        encode(&alarm).expect("a valid alarm").to_vec()
    }

    /// An ack saying `robot` accepted `version`.
    pub fn accepted_ack(robot: &str, version: u64) -> Vec<u8> {
        let ack = ModelAck {
            robot: id(robot),
            version,
            verdict: AckVerdict::Accepted,
        };
        encode(&ack).expect("a valid ack").to_vec()
    }
}
