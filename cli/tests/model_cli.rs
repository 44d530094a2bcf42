//! `sentinel train`, `eval`, `score` and `import-torch` as a user runs them, on a small
//! simulated set at 10 Hz.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::path::Path;
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sentinel"))
        .env("RUST_LOG", "sentinel=warn")
        .args(args)
        .output()
        .unwrap()
}

fn sentinel(args: &[&str]) -> Output {
    let out = run(args);
    assert!(
        out.status.success(),
        "sentinel {args:?}\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn train_score_eval_and_import_a_torch_state_dict() {
    let dir = std::env::temp_dir().join(format!("sentinel-model-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let data = dir.join("data");
    sentinel(&[
        "sim",
        "--robots",
        "1",
        "--train",
        "10",
        "--test-normal",
        "4",
        "--test-per-category",
        "1",
        "--no-baseline",
        "--out",
        s(&data),
    ]);
    let parquet = data.join("arm-01.parquet");
    let key = dir.join("trainer.key");
    let public = String::from_utf8(sentinel(&["keygen", "--out", s(&key)]).stdout).unwrap();
    let public = public.trim();

    // `sentinel train` at 10 Hz on the simulated file, signed with `key`, written to `out`.
    let train = |out: &Path, flags: &[&str]| {
        let mut args = vec!["train", "--data", s(&parquet), "--rate", "10"];
        args.extend_from_slice(flags);
        args.extend(["--out", s(out), "--key", s(&key), "--robot", "arm-01"]);
        sentinel(&args);
    };
    let bundle = dir.join("model.bundle");
    train(&bundle, &["--epochs", "2", "--batch-samples", "2"]);
    sentinel(&["bundle", "verify", "--trust", public, s(&bundle)]);

    // Both engines give the same scores (within float tolerance) on the same windows.
    let mut scores = Vec::new();
    for engine in ["burn", "scorer"] {
        let out = dir.join(format!("{engine}.json"));
        sentinel(&[
            "score",
            "--model",
            s(&bundle),
            "--trust",
            public,
            "--data",
            s(&parquet),
            "--engine",
            engine,
            "--out",
            s(&out),
        ]);
        let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
        let windows = doc["windows"].as_array().unwrap().clone();
        assert!(!windows.is_empty());
        assert_eq!(
            windows[0]["joint_contributions"].as_array().unwrap().len(),
            6
        );
        scores.push(
            windows
                .iter()
                .map(|w| w["score"].as_f64().unwrap())
                .collect::<Vec<_>>(),
        );
    }
    assert_eq!(scores[0].len(), scores[1].len());
    for (a, b) in scores[0].iter().zip(&scores[1]) {
        assert!(
            (a - b).abs() <= 1e-3 * a.abs().max(1.0),
            "burn {a} vs scorer {b}"
        );
    }

    // Evaluating the bundle prints the per-category table and writes the report.
    let report = dir.join("report.json");
    let out = sentinel(&[
        "eval",
        "--data",
        s(&parquet),
        "--rate",
        "10",
        "--model",
        s(&bundle),
        "--trust",
        public,
        "--report",
        s(&report),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("collision_foam") && stdout.contains("mean"),
        "{stdout}"
    );
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(
        doc["variants"][0]["report"]["per_category"]
            .as_array()
            .unwrap()
            .len(),
        12
    );
    // The three PNG plots sit next to the report.
    for suffix in ["roc", "scores", "reconstruction"] {
        let png = dir.join(format!("report-{suffix}.png"));
        let bytes = std::fs::read(&png).unwrap_or_else(|e| panic!("{}: {e}", png.display()));
        assert_eq!(
            &bytes[..8],
            b"\x89PNG\r\n\x1a\n",
            "{} is a PNG",
            png.display()
        );
        assert!(bytes.len() > 10_000, "{} has content", png.display());
    }

    // The same bundle through the agent's scoring core over a stream: two recording runs of
    // 36 s (360 frames at 10 Hz, 34 windows of 30:10 each), then one fault of every category.
    let long_run = dir.join("long-run.json");
    let out = sentinel(&[
        "long-run",
        "--model",
        s(&bundle),
        "--trust",
        public,
        "--hours",
        "0.02",
        "--run-hours",
        "0.01",
        "--per-category",
        "1",
        "--report",
        s(&long_run),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("false alarms") && stdout.contains("wobbling_station"),
        "{stdout}"
    );
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&long_run).unwrap()).unwrap();
    assert_eq!(doc["normal"]["windows"], 68, "{doc}");
    assert!((doc["normal"]["hours"].as_f64().unwrap() - 0.02).abs() < 1e-9);
    let faults = doc["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 12);
    assert!(faults.iter().all(|f| f["samples"] == 1));
    let alarms = doc["normal"]["alarms"].as_u64().unwrap();
    assert!(alarms <= doc["normal"]["window_onsets"].as_u64().unwrap());

    // The bundle above is conditioned on the default context: its encoder reads 30 values per
    // step. The PyTorch module is torque-only, so the import round trip starts from a
    // torque-only bundle.
    let torque_only = dir.join("torques.bundle");
    train(&torque_only, &["--epochs", "1", "--inputs", "torques"]);
    let conditioned = sentinel_protocol::ModelBundle::from_bytes(&std::fs::read(&bundle).unwrap())
        .unwrap()
        .unverified_manifest()
        .unwrap();
    assert_eq!(
        conditioned.context_channels.len(),
        sentinel_model::pipeline::FitOptions::RECOMMENDED_INPUTS
            .channels()
            .n_context()
    );

    // A "PyTorch" state_dict: the bundle's weights, unmasked, plus a buffer that is not a
    // parameter. import-torch masks, calibrates, signs; the result verifies and scores alike.
    let verified =
        sentinel_protocol::ModelBundle::from_bytes(&std::fs::read(&torque_only).unwrap())
            .unwrap()
            .verify(
                &sentinel_protocol::TrustedKeys::new([public.parse().unwrap()]),
                &Default::default(),
            )
            .unwrap();
    let mut weights = verified.weights.clone();
    let e = weights
        .get_mut("encoder.maf.made_layers.0.encoder.weight")
        .unwrap();
    for v in e.data.iter_mut().filter(|v| **v == 0.0) {
        *v = 0.5;
    }
    weights
        .insert(
            "encoder.maf.made_layers.0.encoder.mask",
            vec![2],
            vec![1.0, 0.0],
        )
        .unwrap();
    let torch = dir.join("state_dict.safetensors");
    std::fs::write(&torch, weights.to_safetensors()).unwrap();
    let imported = dir.join("imported.bundle");
    sentinel(&[
        "import-torch",
        "--weights",
        s(&torch),
        "--calibrate",
        s(&parquet),
        "--rate",
        "10",
        "--out",
        s(&imported),
        "--key",
        s(&key),
        "--robot",
        "arm-01",
    ]);
    let again = sentinel_protocol::ModelBundle::from_bytes(&std::fs::read(&imported).unwrap())
        .unwrap()
        .verify(
            &sentinel_protocol::TrustedKeys::new([public.parse().unwrap()]),
            &Default::default(),
        )
        .unwrap();
    assert_eq!(
        again.weights, verified.weights,
        "masks re-applied, buffer dropped"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `sentinel` with `args`, expected to fail: its stderr.
fn refused(args: &[&str]) -> String {
    let out = run(args);
    assert!(!out.status.success(), "sentinel {args:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn long_run_refuses_bad_arguments_before_it_trains() {
    for (args, says) in [
        (
            &["long-run", "--hours", "0"][..],
            "--hours and --run-hours must be positive",
        ),
        (
            &["long-run", "--run-hours=-1"],
            "--hours and --run-hours must be positive",
        ),
        (
            &["long-run", "--start-hours=-2"],
            "--start-hours cannot be negative",
        ),
        (
            &["long-run", "--train-cycles", "3"],
            "--train-cycles must be at least 10",
        ),
        (&["long-run", "--robot", "0"], "--robot"),
    ] {
        let stderr = refused(args);
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
}
