//! What a soak runs: its options and the configs of the processes it starts.

use std::path::{Path, PathBuf};
use std::time::Duration;

use super::judge::Bounds;

/// Robot minutes of frames each agent holds while the trainer is away: the schedule's longest
/// outage at 10x is 5 robot minutes.
pub(super) const BUFFER_MINUTES: &str = "60";

/// What to run.
#[derive(Debug, Clone)]
pub struct SoakOptions {
    /// Where the processes' data, logs and the report go.
    pub dir: PathBuf,
    /// Wall time.
    pub duration: Duration,
    /// Robots (at least 2: one behind the partition proxy, one that is restarted).
    pub robots: usize,
    /// Replay speed of every agent.
    pub speed: f64,
    /// Wall time between two samples.
    pub sample_every: Duration,
    /// What the run is judged by.
    pub bounds: Bounds,
    /// Environment set on every other agent (arm-02, arm-04, ...), so that a setting's effect
    /// (an allocator's, say) is measured side by side with the agents without it in one run.
    pub even_agents_env: Vec<(String, String)>,
}

impl SoakOptions {
    /// The test command's soak: 5 minutes, 3 robots at 10x, every fault once.
    pub fn short(dir: &Path) -> SoakOptions {
        SoakOptions {
            dir: dir.to_owned(),
            duration: Duration::from_secs(300),
            robots: 3,
            speed: 10.0,
            sample_every: Duration::from_secs(5),
            // A 150 s second half: descriptors and threads still judged on whole lives.
            bounds: Bounds {
                flat_min_span_s: 120.0,
                ..Bounds::SOAK
            },
            even_agents_env: Vec::new(),
        }
    }

    /// Retention bound of each robot's store, bytes.
    pub const STORE_BYTES: u64 = 16 << 20;

    /// Model bundles the registry keeps per robot beyond the protected ones: few, so that a
    /// soak's dozen retrains and rollbacks per robot reach the bound.
    pub const MODEL_VERSIONS_KEPT: usize = 3;

    pub(super) fn robot(i: usize) -> String {
        format!("arm-{:02}", i + 1)
    }

    /// The trainer's config: the fast preset, short triggers, a small store.
    pub(super) fn trainer_toml(&self) -> String {
        let robots: Vec<String> = (0..self.robots)
            .map(|i| format!("\"{}\"", Self::robot(i)))
            .collect();
        let speed = self.speed.max(1.0);
        // Periodic retrains every 6 robot-hours (at least three in any run) and drift checks
        // every robot-hour, in wall time.
        let periodic_s = (21_600.0 / speed)
            .min(self.duration.as_secs_f64() / 3.0)
            .max(60.0);
        format!(
            "rotate_chunks = 400\n\
             [triggers]\nperiodic_s = {periodic_s}\ndrift_check_s = {drift}\ncooldown_s = {cooldown}\n\
             [retention]\nmax_gib_per_robot = {gib}\nmodel_versions_kept = {kept}\n\
             [enrollment]\nrobots = [{robots}]\nmax_bytes_per_s = {rate}\nburst_s = 60.0\n\
             [shadow]\nmin_windows = 100\nmin_seconds = {shadow_s}\nmax_seconds = {shadow_max}\n\
             [rollout]\nack_timeout_s = 60.0\nsoak_s = {soak}\n",
            drift = (3600.0 / speed).max(30.0),
            cooldown = (3600.0 / speed).max(60.0),
            gib = Self::STORE_BYTES as f64 / (1u64 << 30) as f64,
            kept = Self::MODEL_VERSIONS_KEPT,
            robots = robots.join(", "),
            rate = (262_144.0 * speed) as u64,
            shadow_s = 600.0 / speed,
            shadow_max = (3600.0 / speed).max(120.0),
            soak = 600.0 / speed,
        )
    }
}
