//! The fleet the deployed way (real router, trainer and agents over mutual TLS on loopback,
//! certificates from `sentinel pki`, the router's access control from `sentinel acl`): a
//! robot's certificate reaches only its own keys, and nothing without a valid certificate of
//! the fleet CA connects at all.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use sentinel_net::TlsFiles;
use sentinel_protocol::keys::{fleet_wildcard, Topic};
use sentinel_protocol::FleetId;
use sentinel_tests::forged::{self, chunk, key};
use sentinel_tests::{frames_stored, labelled, metric, run_ok, until, Fleet, Procs, DEADLINE};

/// An alarm clip of arm-01 is listed and fetched with the operator's certificate; arm-01's own
/// certificate lists no robot's clips, its own included (the router drops the query). With
/// `max_per_robot = 1`, a second clip deletes the first: one file, one annotation series.
async fn operators_alone_get_clips(fleet: &Fleet, dir: &Path, trainer: std::net::SocketAddr) {
    let text = until("two alarm clips of arm-01", trainer, dir, |t| {
        metric(t, "sentinel_trainer_clips_made_total") >= Some(2.0)
    })
    .await;
    assert!(
        metric(&text, "sentinel_trainer_clips_deleted_total") >= Some(1.0),
        "{text}"
    );
    let series = text
        .lines()
        .filter(|l| l.starts_with("sentinel_trainer_alarm_clip{"))
        .count();
    assert_eq!(series, 1, "one annotation series per kept clip");
    let kept = std::fs::read_dir(dir.join("trainer/clips/arm-01"))
        .unwrap()
        .flatten()
        .filter(|f| f.path().extension().is_some_and(|e| e == "mcap"))
        .count();
    assert_eq!(kept, 1, "the retention bound holds on disk");
    for robot in ["arm-01", "arm-02"] {
        let (ok, said) = fleet.control_as("robots", "arm-01", &["clips", "list", "--robot", robot]);
        assert!(!ok, "arm-01's certificate listed {robot}'s clips: {said}");
    }
    let listing = fleet
        .control_until_ok(&["clips", "list", "--robot", "arm-01"])
        .await;
    let name = listing
        .lines()
        .nth(1)
        .and_then(|l| l.split_whitespace().next())
        .unwrap_or_else(|| panic!("no clip listed: {listing}"))
        .to_owned();
    let out = dir.join("fetched.mcap");
    let (ok, said) = fleet.control(&[
        "clips",
        "get",
        "--robot",
        "arm-01",
        "--name",
        &name,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{said}");
    let stored = std::fs::read(dir.join("trainer/clips/arm-01").join(&name)).unwrap();
    assert_eq!(
        std::fs::read(&out).unwrap(),
        stored,
        "the operator got the stored clip"
    );
    assert!(stored.starts_with(b"\x89MCAP0\r\n"), "an MCAP file");
    let (ok, _) = fleet.control(&["clips", "get", "--robot", "arm-01", "--name", "1-v1.mcap"]);
    assert!(!ok, "a clip that does not exist is refused");
}

/// Every file under `dirs`, by path, with its bytes.
fn snapshot(dirs: &[PathBuf]) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(dir: &Path, into: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(&path, into);
            } else {
                into.insert(path.clone(), std::fs::read(&path).unwrap());
            }
        }
    }
    let mut files = BTreeMap::new();
    for dir in dirs {
        walk(dir, &mut files);
    }
    files
}

/// `robot`'s entry of the trainer's registry (the file holds every robot's).
fn registry_entry(
    trainer_dir: &Path,
    robot: &str,
) -> Option<sentinel_trainer::registry::RobotRecord> {
    let registry =
        sentinel_trainer::registry::read_file(&trainer_dir.join("registry.json")).unwrap();
    registry
        .get(&sentinel_protocol::RobotId::new(robot).unwrap())
        .cloned()
}

fn count(text: &str, series: &str) -> f64 {
    metric(text, series).unwrap_or(0.0)
}

const WRONG_KEY: &str = "sentinel_trainer_chunks_refused_total{result=\"wrong_key\"}";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arm_01s_certificate_reaches_none_of_arm_02s_keys() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start_tls(&dir, &mut procs, &["arm-01", "arm-02"]);
    // One clip kept per robot: the second alarm's clip replaces the first.
    let trainer = fleet.trainer_configured(
        &mut procs,
        "[enrollment]\nrobots = [\"arm-01\", \"arm-02\"]\n[clips]\nmax_per_robot = 1\n",
    );
    // arm-01 runs an anomaly every third cycle: its alarms get clips.
    let arm_01 = fleet.agent(&mut procs, "arm-01", &["--anomaly-every", "3"]);
    let arm_02 = fleet.agent(&mut procs, "arm-02", &[]);
    let on_v1 = |t: &str| labelled(t, "sentinel_agent_model_version", "") == 1.0;
    until("arm-01 on v1 over mTLS", arm_01, &dir, on_v1).await;
    until("arm-02 on v1 over mTLS", arm_02, &dir, on_v1).await;

    // arm-01's certificate, in a stock Zenoh session of the test's own.
    let intruder = zenoh::open(fleet.client_config("robots", "arm-01", None).unwrap())
        .await
        .unwrap();
    let overheard = Arc::new(AtomicUsize::new(0));
    let heard = overheard.clone();
    let _all_torque = intruder
        .declare_subscriber(fleet_wildcard(
            &FleetId::new("demo").unwrap(),
            Topic::Torque,
        ))
        .callback(move |_| {
            heard.fetch_add(1, Ordering::SeqCst);
        })
        .await
        .unwrap();
    let replies = |robot: &'static str| {
        let intruder = &intruder;
        async move {
            let replies = intruder
                .get(key(robot, Topic::ModelCurrent))
                .timeout(Duration::from_secs(5))
                .await
                .unwrap();
            let mut answered = 0;
            while let Ok(reply) = replies.recv_async().await {
                answered += usize::from(reply.result().is_ok());
            }
            answered
        }
    };
    assert_eq!(
        replies("arm-01").await,
        1,
        "its own current model: answered"
    );
    assert_eq!(
        replies("arm-02").await,
        0,
        "arm-02's: the router drops the query"
    );
    // Retraining is an operator's request: a robot's certificate cannot send it.
    let (ok, said) = fleet.control_as("robots", "arm-01", &["retrain", "--robot", "arm-02"]);
    assert!(!ok, "{said}");
    // So is the fleet's rollout: the router drops a robot's query on the rollout key.
    let (ok, said) = fleet.control_as("robots", "arm-01", &["rollout", "status"]);
    assert!(!ok, "{said}");
    operators_alone_get_clips(&fleet, &dir, trainer).await;
    // A bundle on arm-02's key while arm-02 listens.
    intruder
        .put(key("arm-02", Topic::ModelBundle), vec![0u8; 4096])
        .await
        .unwrap();
    // arm-02's torque keeps flowing to the trainer, and none of it reaches the intruder.
    let before = frames_stored(&sentinel_tests::scrape(trainer).await, "arm-02");
    until("more of arm-02's torque stored", trainer, &dir, |t| {
        frames_stored(t, "arm-02") >= before + 200.0
    })
    .await;
    assert_eq!(overheard.load(Ordering::SeqCst), 0, "no torque overheard");
    let agent_02 = sentinel_tests::scrape(arm_02).await;
    assert!(
        !agent_02
            .lines()
            .filter(|l| l.starts_with("sentinel_agent_model_updates_total{"))
            .any(|l| !l.contains("accepted") && !l.ends_with(" 0")),
        "arm-02 was handed no bundle but the trainer's: {agent_02}"
    );

    // arm-02 stops; a chunk under its key naming arm-01 (refused, stores nothing) flushes
    // whatever it had in flight, then its state is taken.
    procs.kill("arm-02");
    let arm_02_session = zenoh::open(fleet.client_config("robots", "arm-02", None).unwrap())
        .await
        .unwrap();
    arm_02_session
        .put(key("arm-02", Topic::Torque), chunk("arm-01", 7, 0))
        .await
        .unwrap();
    until("the flush marker refused", trainer, &dir, |t| {
        count(t, WRONG_KEY) == 1.0
    })
    .await;
    let trainer_dir = dir.join("trainer");
    let arm_02_dirs = [
        trainer_dir.join("robots/arm-02"),
        trainer_dir.join("bundles/arm-02"),
        dir.join("models-arm-02"),
    ];
    let (files, registry) = (
        snapshot(&arm_02_dirs),
        registry_entry(&trainer_dir, "arm-02"),
    );
    let stored = frames_stored(&sentinel_tests::scrape(trainer).await, "arm-02");

    // arm-01 writes arm-02's torque, alarm, ack and bundle keys, then (the marker, on the same
    // session, so it arrives after them) a chunk under its own key naming arm-02.
    intruder
        .put(key("arm-02", Topic::Torque), chunk("arm-02", 7, 1_000))
        .await
        .unwrap();
    intruder
        .put(key("arm-02", Topic::Alarm), forged::alarm("arm-02"))
        .await
        .unwrap();
    intruder
        .put(
            key("arm-02", Topic::ModelAck),
            forged::accepted_ack("arm-02", 1),
        )
        .await
        .unwrap();
    let bundle = std::fs::read(trainer_dir.join("bundles/arm-02/v000001.bundle")).unwrap();
    intruder
        .put(key("arm-02", Topic::ModelBundle), bundle)
        .await
        .unwrap();
    intruder
        .put(key("arm-01", Topic::Torque), chunk("arm-02", 7, 0))
        .await
        .unwrap();
    let after = until("the marker refused", trainer, &dir, |t| {
        count(t, WRONG_KEY) == 2.0
    })
    .await;
    for (kind, _) in [("alarm", 0), ("ack", 0)] {
        let refused = after
            .lines()
            .filter(|l| l.starts_with("sentinel_trainer_messages_refused_total{"))
            .filter(|l| l.contains(&format!("kind=\"{kind}\"")))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .sum::<f64>();
        assert_eq!(refused, 0.0, "the router never passed arm-01's {kind} on");
    }
    assert_eq!(frames_stored(&after, "arm-02"), stored);
    assert_eq!(registry_entry(&trainer_dir, "arm-02"), registry);
    assert!(
        snapshot(&arm_02_dirs) == files,
        "arm-02's store, alarms, bundles and model directory are byte-identical"
    );
    // The operator's certificate may.
    let (ok, said) = fleet.control(&["retrain", "--robot", "arm-01"]);
    assert!(ok, "{said}");
    let (ok, said) = fleet.control(&["rollout", "status"]);
    assert!(ok && said.contains("no rollout has been started"), "{said}");
}

/// A new PKI directory `dir/name` holding the fleet's CA (certificate and key), to issue
/// odd certificates of the same CA without touching the fleet's own.
fn same_ca(dir: &Path, name: &str) -> PathBuf {
    let copy = dir.join(name);
    std::fs::create_dir_all(&copy).unwrap();
    for file in ["ca.pem", "ca.key"] {
        std::fs::copy(dir.join("pki").join(file), copy.join(file)).unwrap();
    }
    copy
}

/// Tries to open a session with `config`; whether it connected.
async fn connects(config: zenoh::Config) -> bool {
    zenoh::open(config).await.is_ok()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_valid_certificates_of_the_fleet_ca_connect() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start_tls(&dir, &mut procs, &["arm-01"]);
    let started = std::time::Instant::now();
    while !connects(fleet.client_config("robots", "arm-01", None).unwrap()).await {
        assert!(
            started.elapsed() < DEADLINE,
            "arm-01's own certificate connects"
        );
    }

    // The same CA, a certificate that expired when it was issued (--days 0).
    let expired = same_ca(&dir, "pki-expired");
    let path = |p: &Path| p.to_str().unwrap().to_owned();
    run_ok(
        "sentinel",
        &[
            "pki",
            "issue",
            "--dir",
            &path(&expired),
            "--robot",
            "arm-01",
            "--days",
            "0",
        ],
    );
    // Another fleet's CA, and arm-01's name in a certificate it signed.
    let foreign = dir.join("pki-foreign");
    run_ok("sentinel", &["pki", "init", "--dir", &path(&foreign)]);
    run_ok(
        "sentinel",
        &[
            "pki",
            "issue",
            "--dir",
            &path(&foreign),
            "--robot",
            "arm-01",
        ],
    );
    let presenting = |pki: &Path| TlsFiles {
        root_ca: dir.join("pki/ca.pem"),
        ..TlsFiles::in_pki_dir(pki, "robots", "arm-01")
    };
    let expired_config = fleet
        .client_config("robots", "arm-01", Some(presenting(&expired)))
        .unwrap();
    assert!(!connects(expired_config).await, "an expired certificate");
    let foreign_config = fleet
        .client_config("robots", "arm-01", Some(presenting(&foreign)))
        .unwrap();
    assert!(
        !connects(foreign_config).await,
        "a foreign CA's certificate"
    );

    // No certificate: the router's CA to check the router, nothing to present.
    let mut bare = fleet.client_config("robots", "arm-01", None).unwrap();
    for field in ["connect_certificate", "connect_private_key"] {
        bare.insert_json5(&format!("transport/link/tls/{field}"), "null")
            .unwrap();
    }
    assert!(!connects(bare).await, "a session without a certificate");

    // A router whose certificate (of the right CA) names another address: agents check the
    // name they connect to, so arm-01's valid certificate does not get it a session.
    let renamed = same_ca(&dir, "pki-renamed");
    run_ok(
        "sentinel",
        &[
            "pki",
            "issue",
            "--dir",
            &path(&renamed),
            "--router",
            "--name",
            "router.elsewhere",
        ],
    );
    let impostor_log = dir.join("impostor.log");
    let router_files = TlsFiles::in_pki_dir(&renamed, "router", "router");
    procs.spawn(
        "impostor",
        std::process::Command::new(sentinel_tests::bin("sentinel"))
            .args(["router", "--listen", "tls/127.0.0.1:0", "--tls-ca"])
            .arg(&router_files.root_ca)
            .arg("--tls-cert")
            .arg(&router_files.certificate)
            .arg("--tls-key")
            .arg(&router_files.private_key),
        &impostor_log,
    );
    let impostor = sentinel_tests::wait_for_line(&impostor_log, DEADLINE, |l| {
        l.starts_with("tls/").then(|| l.trim().to_owned())
    });
    let mut to_impostor = fleet.client_config("robots", "arm-01", None).unwrap();
    to_impostor
        .insert_json5("connect/endpoints", &format!("[\"{impostor}\"]"))
        .unwrap();
    assert!(!connects(to_impostor).await, "a router named otherwise");

    // Plain TCP to the TLS port.
    let port = fleet.endpoint.rsplit(':').next().unwrap();
    let plain = sentinel_net::config::client_config(&[format!("tcp/127.0.0.1:{port}")]).unwrap();
    assert!(!connects(plain).await, "plain TCP");

    // And a binary asked for plain TCP without --allow-plain-tcp says why it will not.
    let out = std::process::Command::new(sentinel_tests::bin("sentinel-agent"))
        .args(["--robot", "arm-01", "--connect", "tcp/127.0.0.1:7447"])
        .args(["--trust", &fleet.public_key])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{said}");
    assert!(said.contains("--allow-plain-tcp"), "{said}");
}
