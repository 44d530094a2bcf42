//! The fleet loop as separate OS processes on loopback: a router (`sentinel router`), a trainer
//! (`sentinel-trainer run`) and agents (`sentinel-agent`), plus this test's own Zenoh client.
//!
//! One fleet is started and taken through every scenario in order, because first models cost
//! a training each: first models trained, pushed, verified and acked; an injected anomaly
//! raises an alarm (on the alarm key and in /metrics); a tampered bundle is rejected and acked
//! as such while the old model keeps scoring; a restarted agent resumes with its last good
//! model; a killed and restarted trainer has lost no stored frame; a router outage loses no frame.
//!
//! The binaries come from the same `cargo build --release --workspace --bins` as this test
//! (scripts/test.sh builds them first). Every wait polls a real signal with a deadline.
#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::zenoh_config::client_config;
use sentinel_protocol::{
    decode, AckVerdict, AlarmEvent, AlarmState, FleetId, ModelAck, RejectReason, RobotId,
};

const DEADLINE: Duration = Duration::from_secs(180);
const POLL: Duration = Duration::from_millis(250);

fn bin(name: &str) -> PathBuf {
    // target/release/deps/fleet-xxxx -> target/release/<name>
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(Path::parent).unwrap();
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: build the binaries first (cargo build --release --workspace --bins)",
        path.display()
    );
    path
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Child processes, killed when the test ends however it ends.
#[derive(Default)]
struct Procs(Vec<(String, Child)>);

impl Procs {
    fn spawn(&mut self, name: &str, cmd: &mut Command, log: &Path) {
        let file = std::fs::File::create(log).unwrap();
        let child = cmd
            .stdout(Stdio::from(file.try_clone().unwrap()))
            .stderr(Stdio::from(file))
            .spawn()
            .unwrap();
        self.0.push((name.to_owned(), child));
    }

    fn kill(&mut self, name: &str) {
        if let Some(i) = self.0.iter().position(|(n, _)| n == name) {
            let (_, mut child) = self.0.remove(i);
            child.kill().ok();
            child.wait().ok();
        }
    }

    /// Waits for a process to exit on its own.
    fn wait_exit(&mut self, name: &str, timeout: Duration) -> std::process::ExitStatus {
        let i = self.0.iter().position(|(n, _)| n == name).unwrap();
        let started = Instant::now();
        loop {
            if let Some(status) = self.0[i].1.try_wait().unwrap() {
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

/// The value of a series in OpenMetrics text (`name{labels}` as printed), if present.
fn metric(text: &str, series: &str) -> Option<f64> {
    text.lines().filter(|l| !l.starts_with('#')).find_map(|l| {
        l.strip_prefix(series)?
            .strip_prefix(' ')?
            .trim()
            .parse()
            .ok()
    })
}

async fn scrape(addr: SocketAddr) -> String {
    sentinel_telemetry::fetch(addr, "/metrics", Duration::from_secs(2))
        .await
        .unwrap_or_default()
}

/// Polls `addr`'s metrics until `f` holds; returns the text that satisfied it.
async fn until(what: &str, addr: SocketAddr, logs: &Path, f: impl Fn(&str) -> bool) -> String {
    let started = Instant::now();
    loop {
        let text = scrape(addr).await;
        if f(&text) {
            return text;
        }
        if started.elapsed() > DEADLINE {
            let mut dump = String::new();
            for entry in std::fs::read_dir(logs).unwrap().flatten() {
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
            panic!("timed out waiting for {what}\nlast metrics:\n{text}\nlogs:\n{dump}");
        }
        tokio::time::sleep(POLL).await;
    }
}

struct Fleet {
    dir: PathBuf,
    router_port: u16,
    trainer_metrics: SocketAddr,
    public_key: String,
}

impl Fleet {
    fn endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{}", self.router_port)
    }

    fn router(&self, procs: &mut Procs) {
        procs.spawn(
            "router",
            Command::new(bin("sentinel")).args(["router", "--listen", &self.endpoint()]),
            &self.dir.join("router.log"),
        );
    }

    fn trainer(&self, procs: &mut Procs) {
        let data = self.dir.join("trainer");
        procs.spawn(
            "trainer",
            Command::new(bin("sentinel-trainer")).args([
                "run",
                "--connect",
                &self.endpoint(),
                "--data-dir",
                data.to_str().unwrap(),
                "--key",
                self.dir.join("trainer.key").to_str().unwrap(),
                "--metrics-addr",
                &self.trainer_metrics.to_string(),
                "--fast",
                "--first-model-after-cycles",
                "3",
                "--epochs",
                "2",
            ]),
            &self.dir.join("trainer.log"),
        );
    }

    fn agent(&self, procs: &mut Procs, robot: &str, metrics: SocketAddr, extra: &[&str]) {
        let mut cmd = Command::new(bin("sentinel-agent"));
        cmd.args([
            "--robot",
            robot,
            "--connect",
            &self.endpoint(),
            "--metrics-addr",
            &metrics.to_string(),
            "--model-dir",
            self.dir.join(format!("models-{robot}")).to_str().unwrap(),
            "--trust",
            &self.public_key,
            "--speed",
            "5",
        ])
        .args(extra);
        procs.spawn(robot, &mut cmd, &self.dir.join(format!("{robot}.log")));
    }
}

fn addr(port: u16) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], port))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_fleet_loop_survives_tampering_restarts_and_outages() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let keygen = Command::new(bin("sentinel-trainer"))
        .args(["keygen", "--out", dir.join("trainer.key").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(keygen.status.success());
    let fleet = Fleet {
        dir: dir.clone(),
        router_port: free_port(),
        trainer_metrics: addr(free_port()),
        public_key: String::from_utf8(keygen.stdout).unwrap().trim().to_owned(),
    };
    let (a_metrics, b_metrics, c_metrics) =
        (addr(free_port()), addr(free_port()), addr(free_port()));
    let mut procs = Procs::default();
    fleet.router(&mut procs);
    fleet.trainer(&mut procs);
    // arm-01 runs an anomaly every 6th cycle; arm-02 only normal cycles.
    fleet.agent(&mut procs, "arm-01", a_metrics, &["--anomaly-every", "6"]);
    fleet.agent(&mut procs, "arm-02", b_metrics, &[]);

    // This test's own client: it watches alarms and acks, and plays the attacker.
    let session = {
        let started = Instant::now();
        loop {
            match zenoh::open(client_config(&[fleet.endpoint()]).unwrap()).await {
                Ok(s) => break s,
                Err(e) if started.elapsed() < DEADLINE => {
                    eprintln!("router not up yet: {e}");
                    tokio::time::sleep(POLL).await;
                }
                Err(e) => panic!("no router: {e}"),
            }
        }
    };
    let demo = FleetId::new("demo").unwrap();
    let (arm1, arm2) = (
        RobotId::new("arm-01").unwrap(),
        RobotId::new("arm-02").unwrap(),
    );
    let alarms = session
        .declare_subscriber(robot_key(&demo, &arm1, Topic::Alarm))
        .await
        .unwrap();
    let acks = session
        .declare_subscriber(robot_key(&demo, &arm2, Topic::ModelAck))
        .await
        .unwrap();

    // 1. First models: trained, pushed, verified, acked; scoring starts.
    until("two accepted acks", fleet.trainer_metrics, &dir, |t| {
        metric(t, "sentinel_trainer_acks_total{result=\"accepted\"}") >= Some(2.0)
    })
    .await;
    for m in [a_metrics, b_metrics] {
        until("an agent scoring with model v1", m, &dir, |t| {
            metric(t, &series(t, "sentinel_agent_model_version")) == Some(1.0)
                && metric(t, &series(t, "sentinel_agent_windows_scored_total")) > Some(0.0)
        })
        .await;
    }

    // 2. An injected anomaly raises an alarm, on the alarm key and in /metrics.
    let raised = tokio::time::timeout(DEADLINE, async {
        loop {
            let sample = alarms.recv_async().await.unwrap();
            let event: AlarmEvent = decode(&sample.payload().to_bytes()).unwrap();
            if event.state == AlarmState::Raised {
                break event;
            }
        }
    })
    .await
    .expect("an alarm on arm-01's alarm key");
    assert!(raised.score > raised.threshold);
    assert_eq!(raised.model_version, 1);
    assert_eq!(raised.channel_contributions.len(), 12);
    until("the alarm in arm-01's metrics", a_metrics, &dir, |t| {
        metric(t, "sentinel_agent_alarms_raised_total{robot=\"arm-01\"}") >= Some(1.0)
    })
    .await;

    // 3. A tampered bundle is rejected and acked as such; the old model keeps scoring.
    let mut bundle = std::fs::read(dir.join("trainer/bundles/arm-02/v000001.bundle")).unwrap();
    let n = bundle.len();
    bundle[n - 10] ^= 0x01; // inside the signature
    session
        .put(robot_key(&demo, &arm2, Topic::ModelBundle), bundle)
        .await
        .unwrap();
    let ack = tokio::time::timeout(DEADLINE, async {
        loop {
            let sample = acks.recv_async().await.unwrap();
            let ack: ModelAck = decode(&sample.payload().to_bytes()).unwrap();
            if ack.verdict != AckVerdict::Accepted {
                break ack;
            }
        }
    })
    .await
    .expect("a rejection ack from arm-02");
    assert!(
        matches!(
            ack.verdict,
            AckVerdict::Rejected {
                reason: RejectReason::BadSignature,
                ..
            }
        ),
        "{ack:?}"
    );
    let before = scrape(b_metrics).await;
    let scored = metric(
        &before,
        "sentinel_agent_windows_scored_total{robot=\"arm-02\"}",
    )
    .unwrap();
    until(
        "arm-02 still scoring with v1 after the rejection",
        b_metrics,
        &dir,
        |t| {
            metric(t, "sentinel_agent_model_version{robot=\"arm-02\"}") == Some(1.0)
                && metric(
                    t,
                    "sentinel_agent_model_updates_total{robot=\"arm-02\",result=\"bad_signature\"}",
                ) == Some(1.0)
                && metric(t, "sentinel_agent_windows_scored_total{robot=\"arm-02\"}") > Some(scored)
        },
    )
    .await;

    // 4. A restarted agent resumes with its last good model.
    procs.kill("arm-02");
    fleet.agent(&mut procs, "arm-02", b_metrics, &[]);
    until("restarted arm-02 scoring with v1", b_metrics, &dir, |t| {
        metric(t, "sentinel_agent_model_version{robot=\"arm-02\"}") == Some(1.0)
            && metric(t, "sentinel_agent_windows_scored_total{robot=\"arm-02\"}") > Some(0.0)
    })
    .await;

    // 5. Killing the trainer loses no stored frame.
    let stored = |t: &str, robot: &str| {
        metric(
            t,
            &format!("sentinel_trainer_frames_stored{{robot=\"{robot}\"}}"),
        )
        .unwrap_or(0.0)
    };
    let before = scrape(fleet.trainer_metrics).await;
    let (s1, s2) = (stored(&before, "arm-01"), stored(&before, "arm-02"));
    assert!(s1 > 0.0 && s2 > 0.0, "{before}");
    procs.kill("trainer"); // SIGKILL: no clean shutdown
    fleet.trainer(&mut procs);
    until(
        "the restarted trainer holding every frame stored before",
        fleet.trainer_metrics,
        &dir,
        |t| stored(t, "arm-01") >= s1 && stored(t, "arm-02") >= s2,
    )
    .await;

    // 6. A router outage loses no frame: arm-03 streams exactly 6000 frames, the router goes
    // away in the middle and comes back; every frame reaches the trainer's store once.
    fleet.agent(&mut procs, "arm-03", c_metrics, &["--max-frames", "6000"]);
    until(
        "arm-03's first frames stored",
        fleet.trainer_metrics,
        &dir,
        |t| stored(t, "arm-03") > 0.0,
    )
    .await;
    procs.kill("router");
    until(
        "arm-03 buffering while the router is down",
        c_metrics,
        &dir,
        |t| metric(t, "sentinel_agent_frames_buffered{robot=\"arm-03\"}") > Some(0.0),
    )
    .await;
    fleet.router(&mut procs);
    let status = procs.wait_exit("arm-03", DEADLINE);
    assert!(status.success(), "arm-03 exited with {status}");
    until(
        "all 6000 of arm-03's frames stored",
        fleet.trainer_metrics,
        &dir,
        |t| stored(t, "arm-03") == 6000.0,
    )
    .await;
    session.close().await.unwrap();
}

/// The full series name of a single-robot metric as printed (its one label set).
fn series(text: &str, name: &str) -> String {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| {
            let (series, _) = l.split_once(' ')?;
            (series == name || series.starts_with(&format!("{name}{{"))).then(|| series.to_owned())
        })
        .unwrap_or_else(|| name.to_owned())
}
