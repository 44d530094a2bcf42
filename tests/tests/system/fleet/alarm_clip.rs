//! The fleet loop's alarm clip: the trainer makes it from its store once the frames after the
//! onset are in, lists and serves it over HTTP beside /metrics, and the official `mcap` Python
//! reader finds the onset inside and the agent's own score for the alarm's window.

use std::net::SocketAddr;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use sentinel_protocol::AlarmEvent;
use sentinel_tests::{metric, until};

pub async fn the_alarm_has_its_clip(dir: &Path, trainer: SocketAddr, raised: &AlarmEvent) {
    let name = format!("{}-v{}.mcap", raised.window_end_ns, raised.model_version);
    let text = until("the alarm's clip", trainer, dir, |t| {
        metric(
            t,
            &format!("sentinel_trainer_alarm_clip{{robot=\"arm-01\",clip=\"{name}\"}}"),
        )
        .is_some()
    })
    .await;
    assert_eq!(
        metric(
            &text,
            &format!("sentinel_trainer_alarm_clip{{robot=\"arm-01\",clip=\"{name}\"}}")
        ),
        Some((raised.window_end_ns / 1_000_000_000) as f64),
        "the annotation series is valued at the onset"
    );
    assert!(metric(&text, "sentinel_trainer_clips_made_total") >= Some(1.0));

    let timeout = Duration::from_secs(5);
    let (status, listing) = sentinel_telemetry::fetch_bytes(trainer, "/clips/arm-01", timeout)
        .await
        .unwrap();
    assert_eq!(status, 200);
    let listing: serde_json::Value = serde_json::from_slice(&listing).unwrap();
    let entry = listing
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name.as_str())
        .unwrap_or_else(|| panic!("{name} not in {listing}"));
    assert_eq!(entry["model_version"], raised.model_version);
    let (status, clip) =
        sentinel_telemetry::fetch_bytes(trainer, entry["url"].as_str().unwrap(), timeout)
            .await
            .unwrap();
    assert_eq!(status, 200);
    let on_disk = std::fs::read(dir.join("trainer/clips/arm-01").join(&name)).unwrap();
    assert_eq!(clip, on_disk, "HTTP serves the stored clip");
    for (path, code) in [
        ("/clips/arm-01/..%2F..%2Ftrainer.key", 400),
        ("/clips/arm-01/1-v1.mcap", 404),
        ("/clips/NOT%20A%20ROBOT", 400),
    ] {
        let (status, _) = sentinel_telemetry::fetch_bytes(trainer, path, timeout)
            .await
            .unwrap();
        assert_eq!(status, code, "{path}");
    }

    let saved = dir.join("fetched-clip.mcap");
    std::fs::write(&saved, &clip).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../trainer/tests/read_clip.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&saved)
        .arg(raised.window_end_ns.to_string())
        .output()
        .expect("python3 runs (scripts/test.sh installs the mcap package)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let found: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let (first, last) = (
        found["log_time_range"][0].as_u64().unwrap(),
        found["log_time_range"][1].as_u64().unwrap(),
    );
    assert!(
        first + 5_000_000_000 <= raised.window_start_ns
            && raised.window_end_ns + 2_000_000_000 <= last,
        "the onset sits inside the clip with time either side: {first}..{last}"
    );
    assert_eq!(found["metadata"]["robot"], "arm-01");
    assert_eq!(
        found["metadata"]["model_version"],
        raised.model_version.to_string()
    );
    // Recomputed from the stored frames with the agent's scorer: the agent's own score.
    let score = found["alarm_window"]["score"].as_f64().unwrap() as f32;
    assert!(
        (score - raised.score).abs() <= 1e-3 * raised.score.abs().max(1.0),
        "clip {score} vs the agent's {}",
        raised.score
    );
    assert!(found["counts"]["/reconstruction"].as_u64() > Some(0));
}
