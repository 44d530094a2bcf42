//! Shadow reports: what the candidate made of each window, gathered by [`ShadowBatch`] from
//! the scoring thread's notes and published as one [`ShadowReport`] a second on
//! `<robot>/shadow`, at most [`MAX_SHADOW_WINDOWS`] windows each.

use std::collections::VecDeque;
use std::time::Duration;

use sentinel_protocol::shadow::MAX_SHADOW_WINDOWS;
use sentinel_protocol::{encode, RobotId, ShadowCounts, ShadowReport, ShadowSummary};
use tokio::sync::mpsc;

use super::SessionSlot;
use crate::metrics::AgentMetrics;
use crate::shadow::ShadowNote;

/// At most one shadow report this often.
pub const REPORT_INTERVAL: Duration = Duration::from_secs(1);
/// Window notes waiting for the publisher; beyond this the scoring thread drops them (counted).
pub const NOTE_QUEUE: usize = 1024;

/// The windows waiting for the next report, and the newest tally. A plain struct: tests fill
/// and empty it without a network.
#[derive(Debug, Default)]
pub struct ShadowBatch {
    candidate: Option<u64>,
    production: u64,
    counts: ShadowCounts,
    pending: VecDeque<ShadowSummary>,
    left_out: u64,
    changed: bool,
}

impl ShadowBatch {
    /// Adds one window; a new candidate version starts the batch over.
    pub fn push(&mut self, note: &ShadowNote) {
        let w = &note.window;
        if self.candidate != Some(w.version) {
            *self = ShadowBatch {
                candidate: Some(w.version),
                ..ShadowBatch::default()
            };
        }
        if self.pending.len() == MAX_SHADOW_WINDOWS {
            self.pending.pop_front();
            self.left_out += 1;
        }
        self.pending.push_back(ShadowSummary {
            index: w.index,
            production_score: w.production.1,
            production_threshold: w.production.2,
            score: w.score,
            threshold: w.threshold,
            would_alarm: w.would_alarm,
            agrees: w.agrees,
        });
        self.production = w.production.0;
        self.counts = note.counts;
        self.changed = true;
    }

    /// The report of everything since the last one; `None` when no window came since.
    pub fn take_report(&mut self, robot: &RobotId) -> Option<ShadowReport> {
        let candidate = self.candidate?;
        if !std::mem::take(&mut self.changed) {
            return None;
        }
        Some(ShadowReport {
            robot: robot.clone(),
            candidate_version: candidate,
            production_version: self.production,
            counts: self.counts,
            windows: self.pending.drain(..).collect(),
            windows_left_out: self.left_out,
        })
    }
}

/// Publishes at most one [`ShadowReport`] per [`REPORT_INTERVAL`] on the shadow key.
pub(crate) async fn publish_shadow(
    slot: SessionSlot,
    key: String,
    robot: RobotId,
    mut notes: mpsc::Receiver<ShadowNote>,
    metrics: AgentMetrics,
) {
    let mut batch = ShadowBatch::default();
    let mut tick = tokio::time::interval(REPORT_INTERVAL);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            note = notes.recv() => match note {
                Some(note) => batch.push(&note),
                None => return,
            },
            _ = tick.tick() => {
                let Some(session) = slot.borrow().clone() else { continue };
                let Some(report) = batch.take_report(&robot) else { continue };
                match encode(&report) {
                    Ok(bytes) => match session.put(&key, bytes).await {
                        Ok(()) => {
                            metrics.shadow_report("sent").inc();
                        }
                        Err(e) => {
                            tracing::debug!(error = %e, "publishing a shadow report");
                            metrics.shadow_report("failed").inc();
                        }
                    },
                    Err(e) => {
                        tracing::error!(error = %e, "a shadow report failed validation");
                        metrics.shadow_report("invalid").inc();
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shadow::ShadowWindow;

    fn note(version: u64, index: u64, windows: u64) -> ShadowNote {
        ShadowNote {
            window: ShadowWindow {
                index,
                version,
                score: 1.0,
                threshold: 2.0,
                anomalous: false,
                would_alarm: false,
                would_raise: false,
                agrees: true,
                production: (1, 0.5, 2.0),
            },
            counts: ShadowCounts {
                windows,
                agreed: windows,
                production_normal: windows,
                ..ShadowCounts::default()
            },
        }
    }

    #[test]
    fn a_report_holds_the_windows_since_the_last_and_the_newest_tally() {
        let robot = RobotId::new("arm-01").unwrap();
        let mut batch = ShadowBatch::default();
        assert!(batch.take_report(&robot).is_none(), "nothing shadowed yet");
        batch.push(&note(2, 0, 1));
        batch.push(&note(2, 1, 2));
        let r = batch.take_report(&robot).unwrap();
        assert_eq!((r.candidate_version, r.production_version), (2, 1));
        assert_eq!(
            r.windows.iter().map(|w| w.index).collect::<Vec<_>>(),
            [0, 1]
        );
        assert_eq!(r.counts.windows, 2);
        assert!(encode(&r).is_ok(), "the report is valid on the wire");
        assert!(
            batch.take_report(&robot).is_none(),
            "no window since: no report"
        );
        // A new candidate starts over.
        batch.push(&note(3, 7, 1));
        let r = batch.take_report(&robot).unwrap();
        assert_eq!(
            (r.candidate_version, r.windows.len(), r.counts.windows),
            (3, 1, 1)
        );
    }

    #[test]
    fn a_report_is_bounded_and_says_what_it_left_out() {
        let robot = RobotId::new("arm-01").unwrap();
        let mut batch = ShadowBatch::default();
        let n = MAX_SHADOW_WINDOWS as u64 + 5;
        for i in 0..n {
            batch.push(&note(2, i, i + 1));
        }
        let r = batch.take_report(&robot).unwrap();
        assert_eq!(r.windows.len(), MAX_SHADOW_WINDOWS);
        assert_eq!(r.windows_left_out, 5);
        assert_eq!(r.windows[0].index, 5, "the newest windows are kept");
        assert!(encode(&r).is_ok());
    }
}
