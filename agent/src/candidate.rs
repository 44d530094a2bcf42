//! The candidate's network half: bundles to shadow (and their withdrawal) from the trainer's
//! candidate key, and the shadow reports back.
//!
//! A candidate is verified exactly as a production bundle ([`update::load`]: signature, fleet,
//! robot, version above the model in use, windows, channels, joints) and handed to the scoring
//! thread, which puts it in shadow between two frames. It is not stored: a restarted agent
//! starts with its production model alone and the trainer sends the candidate again when the
//! robot's liveliness token reappears. What the scoring thread made of each window goes to
//! [`ShadowBatch`], which the publisher empties into one [`ShadowReport`] a second.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc as std_mpsc, Arc};
use std::time::Duration;

use sentinel_protocol::shadow::MAX_SHADOW_WINDOWS;
use sentinel_protocol::{
    encode, AckVerdict, CandidateOrder, ModelAck, RobotId, ShadowCounts, ShadowReport,
    ShadowSummary, TrustedKeys,
};
use tokio::sync::mpsc;
use zenoh::qos::CongestionControl;

use crate::link::{session_of, SessionSlot};
use crate::metrics::AgentMetrics;
use crate::shadow::ShadowWindow;
use crate::update::{self, Compatibility, LoadedModel};

/// At most one shadow report this often.
pub const REPORT_INTERVAL: Duration = Duration::from_secs(1);
/// Window notes waiting for the publisher; beyond this the scoring thread drops them (counted).
pub const NOTE_QUEUE: usize = 1024;

/// What the scoring thread is to do with the candidate, between two frames.
#[derive(Debug)]
pub enum CandidateChange {
    /// Shadow this verified model (replacing any other); boxed, as it is large and rare.
    Load(Box<LoadedModel>),
    /// Drop the candidate if it is this version or older.
    Drop {
        /// The withdrawn version.
        version: u64,
    },
}

/// One shadowed window and the tally after it, from the scoring thread to the publisher.
#[derive(Debug, Clone, Copy)]
pub struct ShadowNote {
    /// The window.
    pub window: ShadowWindow,
    /// Everything since the candidate was loaded.
    pub counts: ShadowCounts,
}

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

/// What the candidate task needs.
pub(crate) struct CandidateUpdates {
    pub candidate_key: String,
    pub ack_key: String,
    pub trusted: TrustedKeys,
    pub compat: Compatibility,
    /// The production model's version (a candidate must be newer).
    pub current_version: Arc<AtomicU64>,
    pub tx: std_mpsc::Sender<CandidateChange>,
    pub metrics: AgentMetrics,
}

impl CandidateUpdates {
    /// Verifies a candidate or reads a withdrawal; the ack to send for a bundle.
    async fn handle(&self, bytes: Vec<u8>) -> Option<ModelAck> {
        let robot = self.compat.robot.clone();
        let order = match CandidateOrder::read(&bytes) {
            Ok(order) => order,
            Err(e) => {
                tracing::warn!(error = %e, "a malformed candidate withdrawal; ignored");
                self.metrics.candidate_order(e.reason()).inc();
                return None;
            }
        };
        match order {
            CandidateOrder::Withdraw(w) if w.robot == robot => {
                tracing::info!(version = w.version, reason = %w.reason, "candidate withdrawn");
                self.metrics.candidate_order("withdrawn").inc();
                self.tx
                    .send(CandidateChange::Drop { version: w.version })
                    .ok();
                None
            }
            CandidateOrder::Withdraw(w) => {
                tracing::warn!(robot = %w.robot, "a withdrawal naming another robot; ignored");
                self.metrics.candidate_order("wrong_robot").inc();
                None
            }
            CandidateOrder::Shadow(_) => {
                let current = self.current_version.load(Ordering::SeqCst);
                let (trusted, compat) = (self.trusted.clone(), self.compat.clone());
                let loaded = tokio::task::spawn_blocking(move || {
                    update::load(&bytes, &trusted, &compat, Some(current + 1))
                })
                .await
                .ok()?;
                let (version, verdict) = match loaded {
                    Ok(model) => {
                        let version = model.version;
                        tracing::info!(version, "candidate verified; shadowing it");
                        self.metrics.candidate_order("accepted").inc();
                        self.tx.send(CandidateChange::Load(Box::new(model))).ok();
                        (version, AckVerdict::Accepted)
                    }
                    Err(r) => {
                        tracing::warn!(error = %r, "candidate rejected; production goes on alone");
                        self.metrics.candidate_order(r.reason.name()).inc();
                        let detail = sentinel_protocol::agent_to_trainer::clip_text(r.detail);
                        let reason = r.reason;
                        (r.version, AckVerdict::Rejected { reason, detail })
                    }
                };
                Some(ModelAck {
                    robot,
                    version,
                    verdict,
                })
            }
        }
    }
}

/// Receives candidates and withdrawals once the session is open, and acknowledges bundles on
/// the model ack key (the trainer knows which of its versions are candidates).
pub(crate) async fn candidate_updates(mut slot: SessionSlot, updates: CandidateUpdates) {
    let Some(session) = session_of(&mut slot).await else {
        return;
    };
    // As for production bundles, a ring of two: a burst holds at most two in memory.
    let subscriber = match session
        .declare_subscriber(&updates.candidate_key)
        .with(zenoh::handlers::RingChannel::new(2))
        .await
    {
        Ok(s) => s,
        Err(e) => {
            tracing::error!(error = %e, "subscribing to candidates");
            return;
        }
    };
    while let Ok(sample) = subscriber.recv_async().await {
        let Some(ack) = updates
            .handle(sample.payload().to_bytes().into_owned())
            .await
        else {
            continue;
        };
        match encode(&ack) {
            Ok(bytes) => {
                let put = session
                    .put(&updates.ack_key, bytes)
                    .congestion_control(CongestionControl::Block);
                if let Err(e) = put.await {
                    tracing::warn!(error = %e, "sending a candidate ack");
                }
            }
            Err(e) => tracing::error!(error = %e, "a candidate ack failed validation"),
        }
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
