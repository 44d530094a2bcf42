//! What a soak measured and concluded, and its panels for `sentinel plot`.

use std::collections::BTreeMap;

use super::judge::{Check, ProcessSample};

/// One fault as it happened.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FaultRecord {
    /// Seconds since the start.
    pub at_s: f64,
    /// [`super::schedule::Fault::name`].
    pub fault: &'static str,
    /// How long injecting and healing it took.
    pub took_s: f64,
    /// What happened (the robot, a training caught or not).
    pub note: String,
}

/// What a soak measured and concluded.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SoakReport {
    /// Wall time run.
    pub wall_s: f64,
    /// Robots.
    pub robots: usize,
    /// Replay speed.
    pub speed: f64,
    /// Robot time lived, all robots together, hours.
    pub robot_hours: f64,
    /// Every process sample.
    pub samples: Vec<ProcessSample>,
    /// (seconds, largest robot store MiB, registry MiB) per sample.
    pub storage: Vec<(f64, f64, f64)>,
    /// The faults.
    pub faults: Vec<FaultRecord>,
    /// The conclusions.
    pub checks: Vec<Check>,
}

impl SoakReport {
    /// The checks that failed.
    pub fn failures(&self) -> Vec<&Check> {
        self.checks.iter().filter(|c| c.ok == Some(false)).collect()
    }

    /// The time series a person looks at, in `sentinel plot`'s panel format.
    pub fn panels(&self) -> serde_json::Value {
        let mut by_process: BTreeMap<&str, Vec<&ProcessSample>> = BTreeMap::new();
        for s in &self.samples {
            by_process.entry(&s.process).or_default().push(s);
        }
        let panel = |title: &str, unit: &str, f: fn(&ProcessSample) -> f64| {
            let series: Vec<_> = by_process
                .iter()
                .map(|(name, samples)| {
                    let points: Vec<[f64; 2]> = samples
                        .iter()
                        .filter(|s| f(s).is_finite())
                        .map(|s| [s.t_s / 60.0, f(s)])
                        .collect();
                    serde_json::json!({ "name": name, "points": points })
                })
                .collect();
            serde_json::json!({ "title": title, "unit": unit, "series": series })
        };
        let storage = |i: usize, name: &str| {
            let points: Vec<[f64; 2]> = self
                .storage
                .iter()
                .map(|s| [s.0 / 60.0, if i == 1 { s.1 } else { s.2 }])
                .collect();
            serde_json::json!({ "name": name, "points": points })
        };
        serde_json::json!({
            "title": format!(
                "soak: {} robots at {}x for {:.0} min ({:.0} robot-hours)",
                self.robots, self.speed, self.wall_s / 60.0, self.robot_hours
            ),
            "x": "minutes of wall time",
            "panels": [
                panel("resident memory", "MiB", |s| s.rss_mib),
                panel("open file descriptors", "fds", |s| s.fds),
                panel("threads", "threads", |s| s.threads),
                panel("series on /metrics", "series", |s| s.series),
                {
                    "title": "storage",
                    "unit": "MiB",
                    "series": [storage(1, "largest robot store"), storage(2, "registry")],
                },
            ],
        })
    }
}
