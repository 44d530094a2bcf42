//! Alarm events, published express and at high priority, held in a bounded queue while the
//! session is not open.

use std::collections::VecDeque;

use sentinel_protocol::{encode, AlarmEvent};
use tokio::sync::mpsc;
use zenoh::qos::{CongestionControl, Priority};

use super::{session_of, SessionSlot};
use crate::metrics::AgentMetrics;

/// Alarm events held while the network is away (each is a few hundred bytes; hysteresis makes
/// them rare); beyond this the oldest are dropped and counted.
const ALARM_QUEUE: usize = 4096;

/// Publishes alarm events, express and at high priority; holds up to [`ALARM_QUEUE`] of them
/// while the session is not open.
pub(crate) async fn publish_alarms(
    mut slot: SessionSlot,
    key: String,
    mut rx: mpsc::UnboundedReceiver<AlarmEvent>,
    metrics: AgentMetrics,
) {
    let mut waiting: VecDeque<AlarmEvent> = VecDeque::new();
    let mut publisher = None;
    loop {
        tokio::select! {
            event = rx.recv() => match event {
                Some(event) => {
                    if waiting.len() == ALARM_QUEUE {
                        waiting.pop_front();
                        metrics.alarms_dropped.inc();
                    }
                    waiting.push_back(event);
                }
                None => return,
            },
            Some(session) = session_of(&mut slot), if publisher.is_none() => {
                publisher = match session
                    .declare_publisher(key.clone())
                    .congestion_control(CongestionControl::Block)
                    .reliability(zenoh::qos::Reliability::Reliable)
                    .express(true)
                    .priority(Priority::InteractiveHigh)
                    .await
                {
                    Ok(p) => Some(p),
                    Err(e) => {
                        tracing::error!(error = %e, "declaring the alarm publisher");
                        return;
                    }
                };
            }
        }
        let Some(p) = &publisher else { continue };
        while let Some(event) = waiting.pop_front() {
            match encode(&event) {
                Ok(bytes) => {
                    if let Err(e) = p.put(bytes).await {
                        tracing::warn!(error = %e, "publishing an alarm");
                    }
                }
                Err(e) => tracing::error!(error = %e, "an alarm failed validation"),
            }
        }
    }
}
