//! ROS 2 robots out of the box, against clients no one here wrote: the Python `rosbags`
//! package writes the rosbag2 recording and serializes every JointState, and Zenoh's own Python
//! API (`eclipse-zenoh`) publishes them live on the robot's router, as rmw_zenoh lays its keys
//! and attachments out and as zenoh-bridge-ros2dds does (tests/python/ros2_robot.py; the test
//! command installs both packages). Real processes: the robot's router, the fleet's router,
//! agents, the trainer.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use sentinel_tests::{bin, labelled, metric, run_ok, until, wait_for_line, Fleet, Procs};

/// The configured joint order; the stand-in robot publishes them reversed.
const JOINTS: &str =
    "shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint";

fn robot_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python/ros2_robot.py")
}

/// Runs the stand-in robot to completion; its JSON summary.
fn python(args: &[&str]) -> serde_json::Value {
    let out = Command::new("python3")
        .arg(robot_script())
        .args(args)
        .stderr(Stdio::inherit())
        .output()
        .expect("python3 runs (scripts/test.sh installs rosbags and eclipse-zenoh)");
    assert!(out.status.success(), "ros2_robot.py {args:?} failed");
    serde_json::from_slice(&out.stdout).unwrap()
}

/// A rosbag2 recording of `seconds` at 250 Hz, written by rosbags (`extra`: `--seed N`,
/// `--collision`); the path of its MCAP file.
fn record_with(dir: &Path, name: &str, seconds: u32, extra: &[&str]) -> PathBuf {
    let bag = dir.join(name);
    let seconds = seconds.to_string();
    let mut args = vec!["bag", bag.to_str().unwrap(), "--seconds", &seconds];
    args.extend_from_slice(extra);
    python(&args);
    bag.join(format!("{name}.mcap"))
}

fn record(dir: &Path, name: &str, seconds: u32) -> PathBuf {
    record_with(dir, name, seconds, &[])
}

/// `sentinel train` on the recording: a signed joint-state bundle for `robot`, placed where
/// [`Fleet::agent`] looks for its stored model.
fn train(fleet: &Fleet, recording: &Path, robot: &str) {
    let models = fleet.dir.join(format!("models-{robot}"));
    std::fs::create_dir_all(&models).unwrap();
    let bundle = models.join("current.bundle");
    let key = fleet.dir.join("trainer.key");
    run_ok(
        "sentinel",
        &[
            "train",
            "--data",
            recording.to_str().unwrap(),
            "--topic",
            "/joint_states",
            "--segment-s",
            "5",
            "--epochs",
            "2",
            "--out",
            bundle.to_str().unwrap(),
            "--key",
            key.to_str().unwrap(),
            "--robot",
            robot,
        ],
    );
}

/// The robot's own router (rmw_zenoh's, on the robot): plain TCP on loopback.
fn robot_router(dir: &Path, procs: &mut Procs) -> String {
    let log = dir.join("robot-router.log");
    procs.spawn(
        "robot-router",
        Command::new(bin("sentinel")).args([
            "router",
            "--listen",
            "tcp/127.0.0.1:0",
            "--allow-plain-tcp",
        ]),
        &log,
    );
    wait_for_line(&log, Duration::from_secs(30), |l| {
        l.starts_with("tcp/").then(|| l.trim().to_owned())
    })
}

fn count(text: &str, result: &str) -> f64 {
    labelled(
        text,
        "sentinel_agent_ros2_messages_total",
        &format!("result=\"{result}\""),
    )
}

fn scored(text: &str) -> f64 {
    labelled(text, "sentinel_agent_windows_scored_total", "robot=")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rosbags_recording_trains_a_model_that_scores_the_replay_and_the_live_robot_both_ways() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);

    // A recording rosbags wrote trains a model with `sentinel train`: 6 efforts, the joints named.
    let recording = record(&dir, "normal", 80);
    for robot in ["arm-01", "arm-02", "arm-03"] {
        train(&fleet, &recording, robot);
    }
    let bundle = fleet.dir.join("models-arm-01/current.bundle");
    let manifest = run_ok("sentinel", &["bundle", "inspect", bundle.to_str().unwrap()]);
    assert!(manifest.contains("\"joint_effort_6\""), "{manifest}");
    assert!(!manifest.contains("\"torque_sensor_a_1\""), "{manifest}");
    let joints: Vec<&str> = JOINTS.split(',').collect();
    let listed = manifest.split("\"joints\"").nth(1).unwrap();
    for pair in joints.windows(2) {
        let (a, b) = (listed.find(pair[0]).unwrap(), listed.find(pair[1]).unwrap());
        assert!(a < b, "the bundle names the joints in axis order: {listed}");
    }

    // The same recording replays through the agent's MCAP source and is scored.
    let replay = fleet.agent(
        &mut procs,
        "arm-01",
        &[
            "--source",
            "mcap",
            "--source-path",
            recording.to_str().unwrap(),
        ],
    );
    until("the replay scored", replay, &dir, |t| scored(t) >= 20.0).await;

    // Live: the robot's router, an agent on each key layout, joints configured in the order
    // the robot does not publish them.
    let robot = robot_router(&dir, &mut procs);
    let mut live = Vec::new();
    for (robot_id, layout) in [("arm-02", "rmw-zenoh"), ("arm-03", "bridge")] {
        let metrics = fleet.agent(
            &mut procs,
            robot_id,
            &[
                "--source",
                "ros2",
                "--ros2-connect",
                &robot,
                "--ros2-layout",
                layout,
                "--joints",
                JOINTS,
            ],
        );
        wait_for_line(
            &dir.join(format!("{robot_id}.log")),
            Duration::from_secs(30),
            |l| {
                l.contains("subscribed to the robot's JointState")
                    .then_some(())
            },
        );
        live.push(metrics);
    }
    // Both publishers at once, 250 Hz for 10 s; the rmw_zenoh one leaves out sequence numbers
    // 300..310 and sends one message of each fault after 4 s.
    let rmw = {
        let robot = robot.clone();
        std::thread::spawn(move || {
            python(&[
                "publish",
                "--connect",
                &robot,
                "--layout",
                "rmw",
                "--skip",
                "300:10",
                "--faults",
            ])
        })
    };
    let bridge = python(&["publish", "--connect", &robot, "--layout", "bridge"]);
    let rmw = rmw.join().unwrap();

    let text = until(
        "the rmw_zenoh robot scored after its faults",
        live[0],
        &dir,
        |t| count(t, "ok") >= rmw["sent"].as_f64().unwrap() * 0.98 && scored(t) >= 8.0,
    )
    .await;
    assert_eq!(
        metric(
            &text,
            "sentinel_agent_ros2_messages_lost_total{robot=\"arm-02\"}"
        ),
        Some(10.0),
        "the attachments' sequence numbers count exactly what was left out"
    );
    for fault in ["malformed", "no_effort", "missing_joint", "stamp_backwards"] {
        assert_eq!(count(&text, fault), 1.0, "{fault}:\n{text}");
    }
    assert_eq!(
        metric(&text, "sentinel_agent_ros2_monitorable{robot=\"arm-02\"}"),
        Some(1.0),
        "effort came back after the message without it"
    );
    assert!(
        metric(
            &text,
            "sentinel_agent_ros2_stamp_to_score_seconds_count{robot=\"arm-02\"}"
        ) >= Some(8.0)
    );
    assert_eq!(
        metric(&text, "sentinel_agent_model_version{robot=\"arm-02\"}"),
        Some(1.0)
    );
    // rmw_zenoh's attachments carry the publication time: every accepted message was timed.
    assert!(
        metric(
            &text,
            "sentinel_agent_ros2_transport_delay_seconds_count{robot=\"arm-02\"}"
        ) >= Some(rmw["sent"].as_f64().unwrap())
    );
    // Every ROS 2 series the alert rules read is in a ROS 2 agent's /metrics (the
    // observability test's demo has no ROS 2 robot).
    let rules = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/prometheus/rules/sentinel.rules.yml"),
    )
    .unwrap();
    let named: Vec<&str> = rules
        .match_indices("sentinel_agent_ros2_")
        .map(|(at, _)| {
            let rest = &rules[at..];
            &rest[..rest
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .unwrap_or(rest.len())]
        })
        .collect();
    assert!(named.len() >= 3, "{named:?}");
    for name in named {
        assert!(
            text.lines().any(|l| l.starts_with(&format!("{name}{{"))),
            "the rules read {name}, which the ROS 2 agent does not export"
        );
    }

    let text = until("the bridged robot scored", live[1], &dir, |t| {
        count(t, "ok") >= bridge["sent"].as_f64().unwrap() * 0.98 && scored(t) >= 8.0
    })
    .await;
    assert_eq!(
        metric(
            &text,
            "sentinel_agent_ros2_messages_lost_total{robot=\"arm-03\"}"
        ),
        Some(0.0),
        "a bridge sends no attachment: nothing to count"
    );
    assert_eq!(
        metric(
            &text,
            "sentinel_agent_ros2_transport_delay_seconds_count{robot=\"arm-03\"}"
        ),
        Some(0.0)
    );
    assert_eq!(count(&text, "malformed"), 0.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_trainer_learns_a_ros2_robot_from_its_chunks_and_the_bundle_names_its_joints() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let trainer = fleet.trainer_configured(
        &mut procs,
        "[training]\nrobot_inputs = { arm-04 = \"joint-state\" }\n",
    );
    // A 120 s rosbag2 recording streamed by the agent (at 5x) is the robot's normal data.
    let recording = record(&dir, "shift", 120);
    let agent = fleet.agent(
        &mut procs,
        "arm-04",
        &[
            "--source",
            "mcap",
            "--source-path",
            recording.to_str().unwrap(),
            "--joints",
            JOINTS,
        ],
    );
    let text = until("the first model arrived and scores", agent, &dir, |t| {
        metric(t, "sentinel_agent_model_version{robot=\"arm-04\"}") == Some(1.0) && scored(t) >= 1.0
    })
    .await;
    assert_eq!(
        metric(
            &text,
            "sentinel_agent_model_updates_total{robot=\"arm-04\",result=\"accepted\"}"
        ),
        Some(1.0)
    );
    until(
        "the trainer stored the robot's frames",
        trainer,
        &dir,
        |t| sentinel_tests::frames_stored(t, "arm-04") > 0.0,
    )
    .await;
    let stored = dir.join("models-arm-04/current.bundle");
    let manifest = run_ok("sentinel", &["bundle", "inspect", stored.to_str().unwrap()]);
    assert!(manifest.contains("\"joint_effort_1\""), "{manifest}");
    assert!(
        manifest.contains("\"wrist_3_joint\""),
        "the bundle names the joints: {manifest}"
    );
    // Six reconstructed channels and twelve of context.
    let channels = manifest.split("\"channels\"").nth(1).unwrap();
    let reconstructed = channels.split(']').next().unwrap();
    assert_eq!(
        reconstructed.matches("joint_effort_").count(),
        6,
        "{reconstructed}"
    );
}

#[test]
fn a_labelled_set_of_recordings_is_evaluated_per_category() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    record_with(dir, "train", 80, &[]);
    record_with(dir, "normal", 24, &["--seed", "8"]);
    // The elbow hits something in every cycle, which its motion does not explain.
    record_with(dir, "hit", 24, &["--seed", "9", "--collision"]);
    let set = dir.join("set.toml");
    std::fs::write(
        &set,
        "segment_s = 4.0\n\
         [[recordings]]\npath = \"train/train.mcap\"\nsplit = \"train\"\nlabel = \"normal\"\n\
         [[recordings]]\npath = \"normal/normal.mcap\"\nsplit = \"test\"\nlabel = \"normal\"\n\
         [[recordings]]\npath = \"hit/hit.mcap\"\nsplit = \"test\"\nlabel = \"collision_foam\"\n",
    )
    .unwrap();
    let report = dir.join("report.json");
    run_ok(
        "sentinel",
        &[
            "eval",
            "--data",
            set.to_str().unwrap(),
            "--epochs",
            "4",
            "--no-plots",
            "--report",
            report.to_str().unwrap(),
        ],
    );
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let per_category = doc["variants"][0]["report"]["per_category"]
        .as_array()
        .unwrap();
    let hit = per_category
        .iter()
        .find(|c| c["name"] == "collision_foam")
        .unwrap();
    // 24 s in samples of 4 s: six of each test recording.
    assert_eq!(hit["samples"], 6);
    assert!(hit["auroc"].as_f64().unwrap() >= 0.9, "{hit}");
    assert_eq!(doc["variants"][0]["report"]["normal_samples"], 6);
}
