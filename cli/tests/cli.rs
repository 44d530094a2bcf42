//! The `sentinel` binary, run as a separate process the way the README runs it.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::process::Command;

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::test_util;
use sentinel_protocol::{RobotId, TrainerKey, UnsignedBundle};

fn sentinel() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_sentinel"));
    cmd.env("RUST_LOG", "sentinel=warn,zenoh=error");
    cmd
}

/// Runs `sentinel` with `args` and then `path`, capturing its output.
fn run_on(args: &[&str], path: &std::path::Path) -> std::process::Output {
    sentinel().args(args).arg(path).output().unwrap()
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("sentinel-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn loopback_delivers_every_chunk_and_sees_every_token() {
    let out = sentinel()
        .args(["loopback", "--robots", "3", "--duration-s", "1.2"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("3 tokens appeared, 3 vanished; 0 chunks rejected"),
        "{stdout}"
    );
    // One row per robot, nothing lost.
    let rows: Vec<&str> = stdout.lines().filter(|l| l.starts_with("arm-")).collect();
    assert_eq!(rows.len(), 3, "{stdout}");
    for row in rows {
        let cols: Vec<&str> = row.split_whitespace().collect();
        assert_eq!(cols[1], cols[2], "sent != received: {row}");
        assert_eq!(cols[4], "0", "lost: {row}");
    }
}

#[test]
fn the_router_refuses_a_zenoh_mode_it_would_not_run_in() {
    let out = sentinel()
        .args(["router", "--zenoh-mode", "client", "--allow-plain-tcp"])
        .args(["--listen", "tcp/127.0.0.1:0"])
        .output()
        .unwrap();
    assert!(!out.status.success(), "a router in client mode started");
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains("always runs as a Zenoh router"), "{said}");
}

#[test]
fn keygen_then_verify_a_bundle_and_refuse_a_tampered_one() {
    let dir = temp_dir("verify");
    let key_file = dir.join("trainer.key");
    let out = run_on(&["keygen", "--out"], &key_file);
    assert!(out.status.success());
    let public = String::from_utf8(out.stdout).unwrap().trim().to_owned();
    let key = TrainerKey::from_hex_seed(&std::fs::read_to_string(&key_file).unwrap()).unwrap();
    assert_eq!(key.public_key().to_string(), public);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&key_file).unwrap().permissions().mode();
        assert_eq!(mode & 0o077, 0, "secret key readable by others: {mode:o}");
    }
    // A second keygen must not silently replace the key.
    let again = run_on(&["keygen", "--out"], &key_file);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("pass --force"));

    let manifest = test_util::manifest(RobotId::new("arm-01").unwrap(), 2, 30);
    let weights = test_util::random_weights(&manifest, &mut StdRng::seed_from_u64(1));
    let bytes = UnsignedBundle::new(manifest, weights)
        .unwrap()
        .sign(&key)
        .to_bytes();
    let good = dir.join("good.bundle");
    std::fs::write(&good, &bytes).unwrap();
    let out = run_on(
        &[
            "bundle", "verify", "--trust", &public, "--fleet", "demo", "--robot", "arm-01",
        ],
        &good,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).starts_with("ok: fleet demo robot arm-01 version 2")
    );
    let out = run_on(
        &["bundle", "verify", "--trust", &public, "--fleet", "plant-b"],
        &good,
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("fleet demo"));

    let mut tampered = bytes.clone();
    let mid = tampered.len() / 2;
    tampered[mid] ^= 1;
    let bad = dir.join("bad.bundle");
    std::fs::write(&bad, &tampered).unwrap();
    let out = run_on(&["bundle", "verify", "--trust", &public], &bad);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("signature does not verify"));

    let out = run_on(&["bundle", "inspect"], &good);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("\"robot\": \"arm-01\""));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_ids_are_refused_with_a_clear_message() {
    let out = sentinel()
        .args(["keys", "--robot", "arm/1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("'/' at byte 3"));
}

#[test]
fn a_shard_count_out_of_range_is_refused_before_any_work() {
    for bad in ["0", "65", "two"] {
        let out = sentinel()
            .args(["train", "--data", "none.parquet", "--out", "none.bundle"])
            .args(["--key", "none.key", "--shards", bad])
            .output()
            .unwrap();
        assert!(!out.status.success(), "--shards {bad} was accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains(&format!("invalid value '{bad}' for '--shards <SHARDS>'")),
            "--shards {bad}: {stderr}"
        );
    }
}

#[test]
fn sim_writes_a_dataset_per_robot_and_the_same_seed_writes_the_same_bytes() {
    let run = |name: &str| {
        let dir = temp_dir(name);
        let out = run_on(
            &[
                "sim",
                "--robots",
                "2",
                "--train",
                "6",
                "--test-normal",
                "3",
                "--test-per-category",
                "1",
                "--seed",
                "5",
                "--record-s",
                "3",
                "--out",
            ],
            &dir,
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir
    };
    let (a, b) = (run("sim-a"), run("sim-b"));
    for file in [
        "arm-01.parquet",
        "arm-02.parquet",
        "arm-01.mcap",
        "summary.json",
    ] {
        let (x, y) = (
            std::fs::read(a.join(file)).unwrap(),
            std::fs::read(b.join(file)).unwrap(),
        );
        assert!(x == y, "{file} differs between two runs with one seed");
    }
    let samples =
        sentinel_dataset::voraus::read(&a.join("arm-02.parquet"), sentinel_dataset::Rate::Hz100)
            .unwrap();
    assert_eq!(samples.len(), 6 + 3 + 12);
    assert_eq!(samples.iter().filter(|s| s.is_train()).count(), 6);
    let frames = sentinel_dataset::recording::read(&a.join("arm-01.mcap")).unwrap();
    assert_eq!(frames.len(), 300);
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["config"]["robots"], 2);
    assert_eq!(summary["robots"][1]["samples"], 21);
    for d in [a, b] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
