//! The one place a frame's outcome reaches the agent's metrics and its live view.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use prometheus_client::metrics::histogram::Histogram;
use sentinel_protocol::clock::unix_now_ns;
use sentinel_protocol::AlarmState;

use super::FrameOutcome;
use crate::live::LiveView;
use crate::metrics::{AgentMetrics, SkipReason};

/// Counts what [`super::ScoringCore::push`] reports into the metrics and the live view.
#[derive(Debug, Clone)]
pub struct Observer {
    metrics: AgentMetrics,
    view: Arc<LiveView>,
    stamp_to_score: Option<Histogram>,
}

impl Observer {
    /// An observer counting into `metrics` and `view`.
    pub fn new(metrics: AgentMetrics, view: Arc<LiveView>) -> Observer {
        Observer {
            metrics,
            view,
            stamp_to_score: None,
        }
    }

    /// Also records, for every scored window, the delay from its last frame's stamp to its
    /// score (a live ROS 2 source, whose stamps are the robot's clock).
    pub fn with_stamp_to_score(mut self, delay: Option<Histogram>) -> Observer {
        self.stamp_to_score = delay;
        self
    }

    /// Updates every metric and the view from one frame's outcome.
    pub fn observe(&self, out: &FrameOutcome) {
        let (m, view) = (&self.metrics, &*self.view);
        m.frames_read.inc();
        if let Some(version) = out.candidate {
            m.candidate_version.set(version as i64);
            view.candidate_version.store(version, Ordering::Relaxed);
        }
        if let Some(e) = &out.rejected {
            m.frame_invalid(e.label()).inc();
            return;
        }
        view.frames_valid.fetch_add(1, Ordering::Relaxed);
        if let Some(model) = &out.swapped {
            m.model_in_use(model.version, model.created_at_ns, model.threshold);
            view.model_version.store(model.version, Ordering::Relaxed);
            view.threshold
                .store(model.threshold.to_bits(), Ordering::Relaxed);
        }
        if out.learning {
            m.window_skipped(SkipReason::Learning).inc();
        }
        if let Some(s) = &out.scored {
            m.scoring_latency.observe(s.latency_s);
            m.windows_scored.inc();
            m.last_score.set(s.score as f64);
            for (gauge, share) in m.joint_contribution_gauges.iter().zip(s.joint_shares) {
                gauge.set(share as f64);
            }
            view.record_latency(s.latency_s as f32);
            view.last_score.store(s.score.to_bits(), Ordering::Relaxed);
            view.windows_scored.fetch_add(1, Ordering::Relaxed);
            if let Some(delay) = &self.stamp_to_score {
                delay.observe(unix_now_ns().saturating_sub(s.end_ns) as f64 / 1e9);
            }
        }
        if let Some(alarm) = &out.alarm {
            let raised = alarm.state == AlarmState::Raised;
            if raised {
                m.alarms_raised.inc();
                view.alarms_raised.fetch_add(1, Ordering::Relaxed);
            }
            m.alarm_active.set(i64::from(raised));
            view.alarm_active.store(raised, Ordering::Relaxed);
        }
        if let Some(shadow) = &out.shadow {
            m.candidate_window(&shadow.note.window, shadow.latency_s, &shadow.note.counts);
        }
    }
}
