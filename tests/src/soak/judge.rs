//! What the soak concludes from its samples: growth judged by the fitted slope over the
//! second half of each process's life, bounds checked at every sample, and exactly-once
//! delivery from the chunk keys. Pure functions over recorded numbers.

use std::collections::{BTreeMap, BTreeSet};

use crate::ChunkKey;

/// One process's resources at one moment.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProcessSample {
    /// Seconds since the soak started.
    pub t_s: f64,
    /// `router`, `trainer`, `arm-01`, ...
    pub process: String,
    /// Which start of the process (0 = the first; a restart is a new life).
    pub life: u32,
    /// Resident memory, MiB.
    pub rss_mib: f64,
    /// Open file descriptors.
    pub fds: f64,
    /// Threads.
    pub threads: f64,
    /// Series on its `/metrics` (NaN: it serves none).
    pub series: f64,
}

/// The bounds a soak is judged by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// RSS growth at most this many MiB per hour of wall time.
    pub rss_mib_per_hour: f64,
    /// RSS slopes are judged over at least this much of a life's second half (shorter fits
    /// measure the allocator warming up, not a leak); shorter ones are reported only.
    pub rss_min_span_s: f64,
    /// File descriptors and threads: the fitted change over the judged span within ±this.
    pub flat_within: f64,
    /// Descriptors and threads are judged over at least this much of a life's second half:
    /// a restarted router's agents reconnect one by one over minutes, and tokio's blocking
    /// pool starts and retires threads, steps that a short fit reads as the whole bound.
    /// Shorter ones are reported only.
    pub flat_min_span_s: f64,
    /// A life is judged only when its second-half span is at least this long.
    pub min_span_s: f64,
    /// Most series one agent's `/metrics` may carry.
    pub agent_series: f64,
    /// Most series the trainer's `/metrics` may carry.
    pub trainer_series: f64,
}

impl Bounds {
    /// The bounds: 1 MiB/h, ±2 descriptors and threads.
    pub const SOAK: Bounds = Bounds {
        rss_mib_per_hour: 1.0,
        rss_min_span_s: 1800.0,
        flat_within: 2.0,
        flat_min_span_s: 600.0,
        min_span_s: 60.0,
        agent_series: 400.0,
        trainer_series: 2000.0,
    };
}

/// One conclusion.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Check {
    /// What was checked.
    pub name: String,
    /// Whether it held (`None`: measured, not judged).
    pub ok: Option<bool>,
    /// The figures.
    pub detail: String,
}

/// Least-squares slope of `points` (x, y), per unit of x (0 for fewer than two x values).
pub fn slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    if points.len() < 2 {
        return 0.0;
    }
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    if sxx == 0.0 {
        return 0.0;
    }
    points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>() / sxx
}

/// Growth checks: each life's samples from the run's half-way mark (`half_s`) on, fitted.
pub fn growth(samples: &[ProcessSample], half_s: f64, bounds: &Bounds) -> Vec<Check> {
    let mut lives: BTreeMap<(&str, u32), Vec<&ProcessSample>> = BTreeMap::new();
    for s in samples.iter().filter(|s| s.t_s >= half_s) {
        lives.entry((&s.process, s.life)).or_default().push(s);
    }
    let mut checks = Vec::new();
    for ((process, life), points) in lives {
        let span = points.last().map_or(0.0, |p| p.t_s) - points.first().map_or(0.0, |p| p.t_s);
        if span < bounds.min_span_s {
            continue;
        }
        let fit = |f: fn(&ProcessSample) -> f64| {
            slope(&points.iter().map(|p| (p.t_s, f(p))).collect::<Vec<_>>())
        };
        let too_short = |min_s: f64| {
            if span >= min_s {
                ""
            } else {
                "; span too short to judge"
            }
        };
        let rss_per_hour = fit(|p| p.rss_mib) * 3600.0;
        checks.push(Check {
            name: format!("{process} (life {life}) RSS slope"),
            ok: (span >= bounds.rss_min_span_s).then_some(rss_per_hour <= bounds.rss_mib_per_hour),
            detail: format!(
                "{rss_per_hour:+.2} MiB/h over {span:.0} s (bound {} MiB/h{})",
                bounds.rss_mib_per_hour,
                too_short(bounds.rss_min_span_s)
            ),
        });
        for (what, f) in [
            (
                "file descriptors",
                (|p: &ProcessSample| p.fds) as fn(&ProcessSample) -> f64,
            ),
            ("threads", |p: &ProcessSample| p.threads),
        ] {
            let change = fit(f) * span;
            checks.push(Check {
                name: format!("{process} (life {life}) {what} flat"),
                ok: (span >= bounds.flat_min_span_s).then_some(change.abs() <= bounds.flat_within),
                detail: format!(
                    "fitted change {change:+.2} over {span:.0} s (bound ±{}{})",
                    bounds.flat_within,
                    too_short(bounds.flat_min_span_s)
                ),
            });
        }
    }
    checks
}

/// Series bounds: the most any sample of a process showed.
pub fn series(samples: &[ProcessSample], bounds: &Bounds) -> Vec<Check> {
    let mut most: BTreeMap<&str, f64> = BTreeMap::new();
    for s in samples.iter().filter(|s| s.series.is_finite()) {
        let m = most.entry(&s.process).or_insert(0.0);
        *m = m.max(s.series);
    }
    most.into_iter()
        .map(|(process, n)| {
            let bound = if process == "trainer" {
                bounds.trainer_series
            } else {
                bounds.agent_series
            };
            Check {
                name: format!("{process} series bounded"),
                ok: Some(n <= bound),
                detail: format!("at most {n} series (bound {bound})"),
            }
        })
        .collect()
}

/// What the chunk keys say about delivery.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Delivery {
    /// Chunks stored.
    pub stored: usize,
    /// Chunks stored more than once.
    pub twice: Vec<ChunkKey>,
    /// Chunks neither stored nor held by an agent, inside a stream's stored range.
    pub missing: Vec<ChunkKey>,
    /// Chunks still held in an agent's outbox at the end (sent by its next start).
    pub held: usize,
}

/// Exactly once: every stream's keys from its lowest stored seq to its highest stored or
/// held one are stored once or still held (lower ones may have been deleted by the retention
/// policy, which deletes the oldest files first).
pub fn delivery(stored: &BTreeMap<ChunkKey, usize>, held: &BTreeSet<ChunkKey>) -> Delivery {
    let mut out = Delivery {
        stored: stored.len(),
        held: held.len(),
        ..Delivery::default()
    };
    out.twice = stored
        .iter()
        .filter(|(_, n)| **n > 1)
        .map(|(k, _)| *k)
        .collect();
    let mut range: BTreeMap<u64, (u64, u64)> = BTreeMap::new();
    for key in stored.keys().chain(held.iter()) {
        let r = range.entry(key.stream).or_insert((key.seq, key.seq));
        r.0 = r.0.min(key.seq);
        r.1 = r.1.max(key.seq);
    }
    for (stream, (low, high)) in range {
        for seq in low..=high {
            let key = ChunkKey { stream, seq };
            if !stored.contains_key(&key) && !held.contains(&key) {
                out.missing.push(key);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_s: f64, process: &str, life: u32, rss: f64, fds: f64) -> ProcessSample {
        ProcessSample {
            t_s,
            process: process.into(),
            life,
            rss_mib: rss,
            fds,
            threads: 10.0,
            series: 100.0,
        }
    }

    fn named<'a>(checks: &'a [Check], part: &str) -> &'a Check {
        checks.iter().find(|c| c.name.contains(part)).unwrap()
    }

    #[test]
    fn the_slope_of_a_line_is_its_gradient() {
        let points: Vec<_> = (0..10).map(|x| (x as f64, 3.0 * x as f64 + 1.0)).collect();
        assert!((slope(&points) - 3.0).abs() < 1e-12);
        assert_eq!(slope(&[(1.0, 5.0)]), 0.0);
    }

    #[test]
    fn a_leak_in_the_second_half_fails_and_a_restart_is_a_new_life() {
        let bounds = Bounds {
            rss_min_span_s: 100.0,
            ..Bounds::SOAK
        };
        // 2 MiB/h over an hour: a leak. A life restarted at 3000 s starts lower: not growth.
        let mut samples: Vec<_> = (0..=36)
            .map(|i| {
                sample(
                    i as f64 * 100.0,
                    "trainer",
                    0,
                    100.0 + i as f64 * 0.0556,
                    40.0,
                )
            })
            .collect();
        samples.extend((0..=6).map(|i| sample(3000.0 + i as f64 * 100.0, "arm-01", 1, 20.0, 30.0)));
        samples.extend((0..=36).map(|i| sample(i as f64 * 100.0, "arm-01", 0, 60.0, 30.0)));
        let checks = growth(&samples, 1800.0, &bounds);
        let failed: Vec<_> = checks.iter().filter(|c| c.ok == Some(false)).collect();
        assert_eq!(failed.len(), 1, "{checks:#?}");
        assert!(failed[0].name.starts_with("trainer (life 0) RSS"));
    }

    #[test]
    fn descriptors_that_step_up_for_good_are_not_flat() {
        let samples: Vec<_> = (0..=100)
            .map(|i| {
                sample(
                    i as f64 * 10.0,
                    "router",
                    0,
                    50.0,
                    if i > 50 { 40.0 } else { 30.0 },
                )
            })
            .collect();
        let checks = growth(&samples, 0.0, &Bounds::SOAK);
        let fds = named(&checks, "descriptors");
        assert_eq!(fds.ok, Some(false), "{fds:?}");
        let rss = named(&checks, "RSS");
        assert_eq!(rss.ok, None, "1000 s is too short to judge RSS");
    }

    #[test]
    fn a_short_life_is_reported_not_judged() {
        // A router restarted 300 s before the end: its agents reconnect one by one.
        let samples: Vec<_> = (0..=30)
            .map(|i| sample(i as f64 * 10.0, "router", 4, 50.0, 30.0 + (i / 3) as f64))
            .collect();
        let checks = growth(&samples, 0.0, &Bounds::SOAK);
        let fds = named(&checks, "descriptors");
        assert_eq!(fds.ok, None, "{fds:?}");
        assert!(fds.detail.contains("too short"), "{fds:?}");
    }

    #[test]
    fn delivery_finds_a_hole_a_duplicate_and_accepts_what_an_agent_still_holds() {
        let key = |stream, seq| ChunkKey { stream, seq };
        let mut stored = BTreeMap::new();
        for seq in [3, 4, 6, 7] {
            stored.insert(key(1, seq), 1);
        }
        stored.insert(key(2, 0), 2);
        let held: BTreeSet<_> = [key(1, 8), key(1, 9)].into();
        let d = delivery(&stored, &held);
        assert_eq!(d.twice, vec![key(2, 0)]);
        assert_eq!(
            d.missing,
            vec![key(1, 5)],
            "0..=2 were deleted by retention"
        );
        assert_eq!((d.stored, d.held), (5, 2));
    }
}
