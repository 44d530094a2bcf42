//! The agent's status, published every `status_interval_s` once the session is open: its
//! state, model, counters and the format a refused model needs.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use sentinel_protocol::clock::unix_now_ns;
use sentinel_protocol::{encode, AgentState, AgentStatus};

use super::{session_of, SessionSlot};
use crate::config::AgentConfig;
use crate::live::LiveView;
use crate::metrics::AgentMetrics;

/// Publishes the agent's status every `status_interval_s` once the session is open.
pub(crate) async fn publish_status(
    mut slot: SessionSlot,
    key: String,
    config: AgentConfig,
    metrics: AgentMetrics,
    view: Arc<LiveView>,
) {
    let Some(session) = session_of(&mut slot).await else {
        return;
    };
    let mut tick = tokio::time::interval(Duration::from_secs_f64(config.status_interval_s));
    loop {
        tick.tick().await;
        let version = view.model_version.load(Ordering::Relaxed);
        let status = AgentStatus {
            robot: config.robot.clone(),
            timestamp_ns: unix_now_ns(),
            state: if view.unmonitorable.load(Ordering::Relaxed) {
                AgentState::Unmonitorable
            } else if version == 0 {
                AgentState::Learning
            } else {
                AgentState::Scoring
            },
            model_version: (version > 0).then_some(version),
            windows_scored: metrics.windows_scored.get(),
            alarm_active: view.alarm_active.load(Ordering::Relaxed),
            last_score: view.score().filter(|s| s.is_finite()),
            frames_published: metrics.frames_published.get(),
            frames_invalid: metrics.frames_invalid_total(),
            frames_buffered: view.frames_buffered.load(Ordering::Relaxed),
            frames_dropped: metrics.frames_dropped.get(),
            agent_version: env!("CARGO_PKG_VERSION").into(),
            needs_format: u8::try_from(metrics.needs_format.get())
                .ok()
                .filter(|needs| *needs > 0),
        };
        if let Ok(bytes) = encode(&status) {
            if let Err(e) = session.put(&key, bytes).await {
                tracing::debug!(error = %e, "publishing status");
            }
        }
    }
}
