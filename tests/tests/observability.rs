//! The observability contract, against real processes: a `sentinel demo` (2 robots, fast) and
//! a real Prometheus server (the Debian package; scripts/test.sh installs it) loaded with
//! deploy/prometheus/prometheus.yml and its rules. Through the HTTP API this checks that every
//! PromQL expression of the dashboards and rules parses, that dashboard and recording-rule
//! expressions return series, that every metric an alert uses exists, and that every metric
//! name the dashboards use appears in the real /metrics output.
#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::collections::BTreeSet;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use sentinel_tests::{bin, parse_metrics_url, wait_for_line};
use std::time::{Duration, Instant};

const DEADLINE: Duration = Duration::from_secs(240);
const POLL: Duration = Duration::from_millis(500);

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_owned()
}

/// A port for the Prometheus server, the one process here that cannot report a port it
/// picked itself: bound and released just before Prometheus binds it (a small race, only
/// with another process grabbing the same port in between).
fn port_for_prometheus() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The demo's `/metrics` endpoints as it logged them after binding port 0, split into the
/// trainer's and the agents' by what each serves.
fn demo_endpoints(log: &Path, robots: usize) -> (SocketAddr, Vec<SocketAddr>) {
    let addrs = wait_for_line(log, DEADLINE, |_| {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        let addrs: Vec<SocketAddr> = text
            .lines()
            .filter(|l| l.contains("serving metrics"))
            .filter_map(parse_metrics_url)
            .collect();
        (addrs.len() == robots + 1).then_some(addrs)
    });
    let mut trainer = None;
    let mut agents = Vec::new();
    for addr in addrs {
        let mut text = String::new();
        wait_for("an endpoint answering", || {
            text = get(addr, "/metrics").unwrap_or_default();
            !text.is_empty()
        });
        if text.contains("sentinel_trainer_") {
            trainer = Some(addr);
        } else {
            agents.push(addr);
        }
    }
    (trainer.expect("the trainer's endpoint"), agents)
}

struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        self.0.kill().ok();
        self.0.wait().ok();
    }
}

/// GET over HTTP/1.1 with `Connection: close`, chunked bodies decoded.
fn get(addr: SocketAddr, path: &str) -> Option<String> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).ok()?;
    let text = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = text.split_once("\r\n\r\n")?;
    if !head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        return Some(body.to_owned());
    }
    let mut out = String::new();
    let mut rest = body;
    loop {
        let (size, after) = rest.split_once("\r\n")?;
        let n = usize::from_str_radix(size.trim(), 16).ok()?;
        if n == 0 {
            return Some(out);
        }
        out.push_str(after.get(..n)?);
        rest = after.get(n + 2..)?;
    }
}

fn encode(q: &str) -> String {
    q.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// Runs an instant query; Err(text) when Prometheus refuses it (e.g. a parse error).
fn query(prom: SocketAddr, expr: &str) -> Result<Vec<serde_json::Value>, String> {
    let body = get(prom, &format!("/api/v1/query?query={}", encode(expr)))
        .ok_or_else(|| "no answer".to_owned())?;
    let v: serde_json::Value = serde_json::from_str(&body).map_err(|e| format!("{e}: {body}"))?;
    if v["status"] != "success" {
        return Err(body);
    }
    Ok(v["data"]["result"].as_array().cloned().unwrap_or_default())
}

fn wait_for(what: &str, mut f: impl FnMut() -> bool) {
    let started = Instant::now();
    while !f() {
        assert!(started.elapsed() < DEADLINE, "timed out waiting for {what}");
        std::thread::sleep(POLL);
    }
}

/// Dashboard expressions with Grafana's variables replaced by what a user would see.
fn dashboard_exprs() -> Vec<(String, String)> {
    let mut out = Vec::new();
    for file in ["sentinel-fleet.json", "sentinel-robot.json"] {
        let text = std::fs::read_to_string(repo().join("dashboards").join(file)).unwrap();
        let d: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(d["schemaVersion"], 39, "{file}");
        for p in d["panels"].as_array().unwrap() {
            // Rows group panels and query nothing.
            for t in p["targets"].as_array().into_iter().flatten() {
                let expr = t["expr"]
                    .as_str()
                    .unwrap()
                    .replace("$robot", ".+")
                    .replace("$__rate_interval", "1m")
                    .replace("$__range", "5m");
                out.push((format!("{file}: {}", p["title"]), expr));
            }
        }
    }
    out
}

/// The robot dashboard's annotation queries, `$robot` replaced as above.
fn annotation_exprs() -> Vec<(String, String)> {
    let text = std::fs::read_to_string(repo().join("dashboards/sentinel-robot.json")).unwrap();
    let d: serde_json::Value = serde_json::from_str(&text).unwrap();
    let list = d["annotations"]["list"].as_array().unwrap();
    assert!(
        !list.is_empty(),
        "the robot dashboard annotates alarms with their clips"
    );
    list.iter()
        .map(|a| {
            let expr = a["expr"].as_str().unwrap().replace("$robot", ".+");
            (
                format!("sentinel-robot.json: annotation {}", a["name"]),
                expr,
            )
        })
        .collect()
}

/// (kind, name, expr) of every rule; expressions are one line each by convention.
/// The prefix of the series only a ROS 2 source exports.
const ROS2_ONLY: &str = "sentinel_agent_ros2_";

fn rules() -> Vec<(String, String, String)> {
    let text =
        std::fs::read_to_string(repo().join("deploy/prometheus/rules/sentinel.rules.yml")).unwrap();
    let mut out = Vec::new();
    let mut current: Option<(String, String)> = None;
    for line in text.lines().map(str::trim) {
        if let Some(n) = line.strip_prefix("- record:") {
            current = Some(("record".into(), n.trim().into()));
        } else if let Some(n) = line.strip_prefix("- alert:") {
            current = Some(("alert".into(), n.trim().into()));
        } else if let Some(e) = line.strip_prefix("expr:") {
            let (kind, name) = current.take().expect("expr after record/alert");
            out.push((kind, name, e.trim().to_owned()));
        }
    }
    assert!(out.len() >= 12, "rules parsed: {}", out.len());
    out
}

fn metric_names(expr: &str) -> BTreeSet<String> {
    let mut names = BTreeSet::new();
    let mut cur = String::new();
    for c in expr.chars().chain(std::iter::once(' ')) {
        if c.is_ascii_alphanumeric() || c == '_' || c == ':' {
            cur.push(c);
        } else {
            if cur.starts_with("sentinel_") || cur.starts_with("sentinel:") {
                names.insert(std::mem::take(&mut cur));
            }
            cur.clear();
        }
    }
    names
}

#[test]
fn dashboards_and_rules_work_against_a_real_prometheus_scraping_the_demo() {
    let prometheus = which("prometheus").expect(
        "the prometheus server is not installed (scripts/test.sh installs the Debian package)",
    );
    let tmp = tempfile::tempdir().unwrap();
    let _demo = Killed(
        Command::new(bin("sentinel"))
            .args([
                "demo",
                "--robots",
                "2",
                "--speed",
                "5",
                "--first-model-after-cycles",
                "3",
            ])
            .args(["--epochs", "2", "--settle-s", "1", "--no-view"])
            .args(["--metrics-port", "0", "--data-dir"])
            .arg(tmp.path().join("demo"))
            .stdout(Stdio::null())
            .stderr(Stdio::from(
                std::fs::File::create(tmp.path().join("demo.log")).unwrap(),
            ))
            .spawn()
            .unwrap(),
    );
    let (trainer, agents) = demo_endpoints(&tmp.path().join("demo.log"), 2);
    let (a1, a2) = (agents[0], agents[1]);

    // The shipped config and rules, with target files for this demo's ports.
    let prom_dir = tmp.path().join("prometheus");
    std::fs::create_dir_all(prom_dir.join("rules")).unwrap();
    std::fs::create_dir_all(prom_dir.join("targets")).unwrap();
    let deploy = repo().join("deploy/prometheus");
    std::fs::copy(
        deploy.join("prometheus.yml"),
        prom_dir.join("prometheus.yml"),
    )
    .unwrap();
    std::fs::copy(
        deploy.join("rules/sentinel.rules.yml"),
        prom_dir.join("rules/sentinel.rules.yml"),
    )
    .unwrap();
    std::fs::write(
        prom_dir.join("targets/trainers.json"),
        format!(r#"[{{"targets":["{trainer}"],"labels":{{"fleet":"demo"}}}}]"#),
    )
    .unwrap();
    std::fs::write(
        prom_dir.join("targets/agents.json"),
        format!(r#"[{{"targets":["{a1}","{a2}"],"labels":{{"fleet":"demo"}}}}]"#),
    )
    .unwrap();
    let prom_port = port_for_prometheus();
    let prom = SocketAddr::from(([127, 0, 0, 1], prom_port));
    let _prometheus = Killed(
        Command::new(prometheus)
            .arg(format!(
                "--config.file={}",
                prom_dir.join("prometheus.yml").display()
            ))
            .arg(format!(
                "--storage.tsdb.path={}",
                tmp.path().join("tsdb").display()
            ))
            .arg(format!("--web.listen-address=127.0.0.1:{prom_port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::from(
                std::fs::File::create(tmp.path().join("prometheus.log")).unwrap(),
            ))
            .spawn()
            .unwrap(),
    );

    // Both agents scoring, all three targets up (the config's static demo targets on
    // 9100-9104 are down here: this demo is in the file targets), and a minute's rate has data.
    wait_for("three targets up", || {
        query(prom, "sum(up)")
            .ok()
            .and_then(|r| r.first().cloned())
            .and_then(|s| s["value"][1].as_str().map(|v| v == "3"))
            .unwrap_or(false)
    });
    wait_for("both agents scoring (seen by Prometheus)", || {
        query(prom, "sum(sentinel_agent_scoring)")
            .ok()
            .and_then(|r| r.first().cloned())
            .and_then(|s| s["value"][1].as_str().map(|v| v == "2"))
            .unwrap_or(false)
    });
    wait_for("windows scored per second recorded", || {
        query(prom, "sentinel:windows_scored:rate1m > 0")
            .map(|r| !r.is_empty())
            .unwrap_or(false)
    });
    // Rates need two scrapes of the trainer inside their window.
    wait_for("two trainer scrapes", || {
        query(
            prom,
            "sum(rate(sentinel_trainer_chunks_stored_total[1m])) > 0",
        )
        .map(|r| !r.is_empty())
        .unwrap_or(false)
    });
    wait_for("a scoring p99 recorded", || {
        query(prom, "sentinel:scoring_latency_seconds:p99_by_robot >= 0")
            .map(|r| r.len() == 2)
            .unwrap_or(false)
    });

    let mut failures = Vec::new();
    for (where_, expr) in dashboard_exprs() {
        match query(prom, &expr) {
            Ok(r) if r.is_empty() => failures.push(format!("{where_}: no series: {expr}")),
            Ok(_) => {}
            Err(e) => failures.push(format!("{where_}: refused: {expr}: {e}")),
        }
    }
    for (kind, name, expr) in rules() {
        match query(prom, &expr) {
            Err(e) => failures.push(format!("rule {name}: refused: {e}")),
            Ok(r) if kind == "record" && r.is_empty() => {
                failures.push(format!("recording rule {name}: no series"))
            }
            Ok(_) => {}
        }
        // An alert is quiet in a healthy demo; what it reads must exist. The ROS 2 source's
        // series exist only on ROS 2 agents, which the demo has none of: tests/ros2.rs checks
        // those against a live ROS 2 agent's /metrics.
        for metric in metric_names(&expr)
            .into_iter()
            .filter(|m| !m.starts_with(ROS2_ONLY))
        {
            if query(prom, &metric).map(|r| r.is_empty()).unwrap_or(true) {
                failures.push(format!("rule {name}: {metric} has no series"));
            }
        }
    }

    // The robot dashboard's annotations (a clip per alarm): accepted always; once the demo has
    // raised an alarm, its clip's series appears (the clip waits for the frames after the
    // onset, so this waits too).
    let alarmed = query(prom, "sum(sentinel_agent_alarms_raised_total) > 0")
        .map(|r| !r.is_empty())
        .unwrap_or(false);
    for (where_, expr) in annotation_exprs() {
        match query(prom, &expr) {
            Err(e) => failures.push(format!("{where_}: refused: {expr}: {e}")),
            Ok(_) if alarmed => wait_for(&format!("{where_}: a series for {expr}"), || {
                query(prom, &expr).map(|r| !r.is_empty()).unwrap_or(false)
            }),
            Ok(_) => {}
        }
    }

    // Every sentinel_* name the dashboards use is in the real /metrics output.
    let mut exported = String::new();
    for addr in [trainer, a1, a2] {
        exported.push_str(&get(addr, "/metrics").unwrap_or_default());
    }
    for (where_, expr) in dashboard_exprs() {
        for name in metric_names(&expr).into_iter().filter(|n| !n.contains(':')) {
            if !exported
                .lines()
                .any(|l| !l.starts_with('#') && l.starts_with(name.as_str()))
            {
                failures.push(format!("{where_}: {name} is not in any /metrics output"));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} problems:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

fn which(name: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")?
        .to_str()?
        .split(':')
        .map(|d| Path::new(d).join(name))
        .find(|p| p.is_file())
}
