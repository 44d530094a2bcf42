//! Candidates in shadow: publishing one, taking in the agents' shadow reports, and the
//! promotion policy ([`crate::promotion::decide`]) asked every second for every candidate.

use sentinel_protocol::clock::unix_now_ns;
use sentinel_protocol::{CandidateWithdrawal, ShadowCounts, ShadowReport};

use super::*;
use crate::promotion::{self, Decision, RejectionReason};

/// How often every candidate is judged.
pub(super) const PROMOTION_TICK: Duration = Duration::from_secs(1);

impl Shared {
    /// Sends `robot`'s candidate `version` to its agent (again after its liveliness token
    /// reappears: agents do not keep candidates across restarts).
    pub(super) async fn publish_candidate(
        &self,
        robot: &RobotId,
        version: u64,
        bundle: Vec<u8>,
    ) -> Result<(), ServiceError> {
        let Some(bundle) = self.frame_bundle(robot, version, bundle) else {
            return Ok(());
        };
        let key = robot_key(&self.config.fleet, robot, Topic::ModelCandidate);
        self.session
            .put(&key, bundle)
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| ServiceError::network(format!("publishing on {key}"), e))
    }

    /// Promotes `robot`'s candidate `version`: current in the registry, published as
    /// production (the agent swaps it in and drops it from shadow), loaded for drift checks.
    pub(super) async fn promote(&self, robot: &RobotId, version: u64) -> Result<(), ServiceError> {
        if !lock(&self.registry).promote(robot, version, unix_now_ns())? {
            return Ok(());
        }
        self.metrics.rollout.decided(&Robot::of(robot), None);
        let (bundle, created_at_ns) = {
            let registry = lock(&self.registry);
            let created = registry
                .robot(robot)
                .and_then(|r| r.versions.iter().find(|v| v.version == version))
                .map_or(0, |v| v.created_at_ns);
            (registry.bundle(robot, version)?, created)
        };
        self.note_current(robot, version, created_at_ns);
        match self.load_model(&bundle) {
            Ok(model) => self.set_model(robot, Arc::new(model)),
            Err(e) => {
                tracing::warn!(%robot, version, error = %e, "promoted model not loadable for drift checks")
            }
        }
        tracing::info!(%robot, version, "candidate promoted");
        self.publish(robot, version, bundle).await
    }

    /// Rejects `robot`'s candidate `version` for `reason` and tells its agent to drop it.
    pub(super) async fn reject(&self, robot: &RobotId, version: u64, reason: RejectionReason) {
        if !self.settle_rejection(robot, version, &reason) {
            return;
        }
        let withdrawal = CandidateWithdrawal {
            robot: robot.clone(),
            version,
            reason: sentinel_protocol::agent_to_trainer::clip_text(reason.to_string()),
        };
        let key = robot_key(&self.config.fleet, robot, Topic::ModelCandidate);
        match self.encode_for(robot, &withdrawal) {
            Ok(bytes) => {
                if let Err(e) = self.session.put(&key, bytes).await {
                    tracing::warn!(%robot, error = %e, "sending a candidate withdrawal");
                }
            }
            Err(e) => tracing::error!(error = %e, "a candidate withdrawal failed validation"),
        }
    }

    /// Records a rejection (no message: the agent refused the bundle itself, or is told by
    /// [`Shared::reject`]); false when `version` is not the robot's candidate any more.
    pub(super) fn settle_rejection(
        &self,
        robot: &RobotId,
        version: u64,
        reason: &RejectionReason,
    ) -> bool {
        let settled = lock(&self.registry).reject_candidate(
            robot,
            version,
            reason.to_string(),
            unix_now_ns(),
        );
        match settled {
            Ok(true) => {
                tracing::warn!(%robot, version, reason = %reason, "candidate rejected");
                self.metrics
                    .rollout
                    .decided(&Robot::of(robot), Some(reason));
                lock(&self.shadows).remove(robot);
                true
            }
            Ok(false) => false,
            Err(e) => {
                tracing::error!(%robot, error = %e, "recording a candidate rejection");
                false
            }
        }
    }
}

/// Takes in a shadow report: believed only from the robot it names, and kept only when it is
/// about that robot's candidate.
pub(super) fn on_shadow(shared: &Shared, key: &str, payload: &[u8]) {
    let count = |result| {
        shared
            .metrics
            .rollout
            .shadow_reports
            .get_or_create(&Outcome { result })
            .inc()
    };
    // A forged report could promote a model its robot never ran.
    let admitted = ingest::admit(shared, key, payload, |admission, report: &ShadowReport| {
        admission.take_report(&report.robot, std::time::Instant::now())
    });
    let report: ShadowReport = match admitted {
        Ok(report) => report,
        Err(why) => {
            shared.metrics.message_refused("shadow", why.label());
            count(match why {
                ingest::Inadmissible::Malformed(_) => "malformed",
                ingest::Inadmissible::Refused(_) => "refused",
            });
            return;
        }
    };
    let candidate = lock(&shared.registry).candidate(&report.robot);
    if candidate.map(|(v, _)| v) != Some(report.candidate_version) {
        count("stale");
        return;
    }
    count("taken");
    shared.metrics.rollout.candidate(
        &Robot::of(&report.robot),
        report.candidate_version,
        &report.counts,
    );
    lock(&shared.shadows).insert(report.robot, (report.candidate_version, report.counts));
}

/// Every second: the promotion policy on every candidate.
pub(super) async fn promoter(shared: Arc<Shared>) {
    let mut tick = tokio::time::interval(PROMOTION_TICK);
    loop {
        tick.tick().await;
        let candidates = lock(&shared.registry).candidates();
        for (robot, version, since_ns) in candidates {
            let counts = match lock(&shared.shadows).get(&robot) {
                Some((v, counts)) if *v == version => *counts,
                _ => ShadowCounts::default(),
            };
            let seconds = unix_now_ns().saturating_sub(since_ns) as f64 / 1e9;
            match promotion::decide(&shared.config.shadow.for_robot(&robot), &counts, seconds) {
                Decision::Wait => {}
                Decision::Promote => {
                    if let Err(e) = shared.promote(&robot, version).await {
                        tracing::error!(%robot, version, error = %format!("{e:#}"), "promoting a candidate");
                    }
                }
                Decision::Reject(reason) => shared.reject(&robot, version, reason).await,
            }
        }
    }
}
