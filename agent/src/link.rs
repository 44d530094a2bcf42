//! The agent's side of the network: the fleet session, opened and kept in the background, and
//! the tasks that use it.
//!
//! Scoring never waits for any of this. The session is opened by [`keep_session`] for as long
//! as it takes (the router may come up long after the robot) and handed to the other tasks
//! over a watch channel; until then the uplink buffers chunks, alarms wait in a bounded queue,
//! and status is not sent. Chunks are held, in memory and on disk, until the trainer says it
//! stored them (the uplink, in `uplink`). Every time the trainer becomes reachable again (a first connection,
//! a router restart, a healed partition) the uplink says so, and the update task asks the
//! trainer for the current model, so a model published while the robot was away arrives.

use sentinel_protocol::clock::unix_now_ns;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc as std_mpsc, Arc};
use std::time::Duration;

use sentinel_protocol::{
    encode, AckVerdict, AgentState, AgentStatus, AlarmEvent, ModelAck, RejectReason, TrustedKeys,
};
use tokio::sync::{mpsc, watch};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Session;

use crate::config::AgentConfig;
use crate::live::LiveView;
use crate::metrics::AgentMetrics;
use crate::model_store::{minimum_update_version, ModelStore};
use crate::update::{self, Compatibility, LoadedModel, Rejection};

/// The fleet session once it is open.
pub(crate) type SessionSlot = watch::Receiver<Option<Session>>;

/// Bound on one attempt to open the session.
const OPEN_TIMEOUT: Duration = Duration::from_secs(10);
/// First and longest wait between two attempts to open the session.
const RETRY_FIRST: Duration = Duration::from_millis(250);
const RETRY_MAX: Duration = Duration::from_secs(5);
/// Alarm events held while the network is away (each is a few hundred bytes; hysteresis makes
/// them rare); beyond this the oldest are dropped and counted.
const ALARM_QUEUE: usize = 4096;
/// How long a current-model query waits for the trainer's answer.
const CURRENT_QUERY: Duration = Duration::from_secs(3);

pub(crate) async fn session_of(slot: &mut SessionSlot) -> Option<Session> {
    slot.wait_for(|s| s.is_some()).await.ok()?.clone()
}

/// Opens a session, retrying with backoff for as long as it takes (counting each failure in
/// `failures`); `what` names it in the log (`fleet`, `ros2`).
pub(crate) async fn open_with_retry(
    config: zenoh::Config,
    what: &'static str,
    failures: &prometheus_client::metrics::counter::Counter,
) -> Session {
    let mut wait = RETRY_FIRST;
    loop {
        match tokio::time::timeout(OPEN_TIMEOUT, zenoh::open(config.clone())).await {
            Ok(Ok(session)) => return session,
            Ok(Err(e)) => {
                tracing::warn!(session = what, error = %e, retry_in = ?wait, "opening the zenoh session failed; scoring goes on");
            }
            Err(_) => {
                tracing::warn!(session = what, retry_in = ?wait, "opening the zenoh session timed out; scoring goes on");
            }
        }
        failures.inc();
        tokio::time::sleep(wait).await;
        wait = (wait * 2).min(RETRY_MAX);
    }
}

/// Opens the fleet session, retrying with backoff until it opens, declares the robot's
/// liveliness token and publishes the session on `slot`; then holds the token until aborted.
pub(crate) async fn keep_session(
    config: zenoh::Config,
    alive_key: String,
    slot: watch::Sender<Option<Session>>,
    metrics: AgentMetrics,
) {
    let session = open_with_retry(config, "fleet", &metrics.session_open_failures).await;
    tracing::info!("zenoh session open");
    let _token = match session.liveliness().declare_token(alive_key).await {
        Ok(token) => Some(token),
        Err(e) => {
            tracing::error!(error = %e, "declaring the liveliness token");
            None
        }
    };
    metrics.session_open.set(1);
    slot.send_replace(Some(session));
    std::future::pending::<()>().await;
}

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

/// What the update task needs besides the session.
pub(crate) struct Updates {
    pub bundle_key: String,
    pub ack_key: String,
    pub current_key: String,
    pub trusted: TrustedKeys,
    pub compat: Compatibility,
    pub store: ModelStore,
    /// The highest version accepted before this run ([`ModelStore::floor`]).
    pub version_floor: u64,
    pub current_version: Arc<AtomicU64>,
    pub swap_tx: std_mpsc::Sender<LoadedModel>,
    pub metrics: AgentMetrics,
}

impl Updates {
    /// Verifies, stores and hands over one bundle; returns the ack to send (for a copy of the
    /// model in use: accepted again, without a swap).
    async fn handle(&self, bytes: Vec<u8>) -> Option<ModelAck> {
        let current = self.current_version.load(Ordering::SeqCst);
        let trusted = self.trusted.clone();
        let compat = self.compat.clone();
        let store = self.store.clone();
        let min = Some(minimum_update_version(current, self.version_floor));
        let outcome = tokio::task::spawn_blocking(move || {
            let model = update::load(&bytes, &trusted, &compat, min)?;
            store.save(&bytes, model.version).map_err(|e| Rejection {
                version: model.version,
                reason: RejectReason::Persist,
                detail: e.to_string(),
                needs_format: None,
            })?;
            Ok::<_, Rejection>(model)
        })
        .await;
        let (version, verdict, label) = match outcome {
            Ok(Ok(model)) => {
                let version = model.version;
                self.current_version.store(version, Ordering::SeqCst);
                self.swap_tx.send(model).ok();
                self.metrics.needs_format.set(0);
                tracing::info!(version, "model accepted");
                (version, AckVerdict::Accepted, "accepted")
            }
            Ok(Err(r)) if r.reason == RejectReason::StaleVersion && r.version == current => {
                // The model in use, seen again (a reply to the current-model query, or sent
                // again because the trainer missed the first ack): confirm it, nothing else.
                return Some(ModelAck {
                    robot: self.compat.robot.clone(),
                    version: current,
                    verdict: AckVerdict::Accepted,
                });
            }
            Ok(Err(r)) => {
                if let Some(needs) = r.needs_format {
                    // Only a newer model than any refused before raises the flag; an older
                    // one that needs an upgrade says nothing new.
                    self.metrics.needs_format.set(i64::from(needs));
                }
                tracing::warn!(error = %r, "model rejected; the previous model keeps scoring");
                let detail = sentinel_protocol::agent_to_trainer::clip_text(r.detail.clone());
                (
                    r.version,
                    AckVerdict::Rejected {
                        reason: r.reason,
                        detail,
                    },
                    r.reason.name(),
                )
            }
            Err(e) => {
                tracing::error!(error = %e, "model check task failed");
                return None;
            }
        };
        self.metrics.model_update(label).inc();
        Some(ModelAck {
            robot: self.compat.robot.clone(),
            version,
            verdict,
        })
    }

    async fn ack(&self, session: &Session, ack: ModelAck) {
        match encode(&ack) {
            Ok(bytes) => {
                if let Err(e) = session
                    .put(&self.ack_key, bytes)
                    .congestion_control(CongestionControl::Block)
                    .await
                {
                    tracing::warn!(error = %e, "sending an ack");
                }
            }
            Err(e) => tracing::error!(error = %e, "an ack failed validation"),
        }
    }

    /// Asks the trainer for this robot's current model and takes it if it is newer.
    async fn query_current(&self, session: &Session) {
        match session.get(&self.current_key).timeout(CURRENT_QUERY).await {
            Ok(replies) => {
                while let Ok(reply) = replies.recv_async().await {
                    if let Ok(sample) = reply.result() {
                        let bytes = sample.payload().to_bytes().into_owned();
                        if let Some(ack) = self.handle(bytes).await {
                            self.ack(session, ack).await;
                        }
                    }
                }
            }
            Err(e) => tracing::debug!(error = %e, "asking for the current model"),
        }
    }
}

/// Receives model bundles once the session is open, and asks for the current model every time
/// the trainer becomes reachable (`reachable` changes).
pub(crate) async fn model_updates(
    mut slot: SessionSlot,
    updates: Updates,
    mut reachable: watch::Receiver<u64>,
) {
    let Some(session) = session_of(&mut slot).await else {
        return;
    };
    // A ring of two: a burst of bundles (a hostile one among them) holds at most two in memory,
    // and the newest wins; a model the trainer means is also asked for at every reconnect.
    let subscriber = match session
        .declare_subscriber(&updates.bundle_key)
        .with(zenoh::handlers::RingChannel::new(2))
        .await
    {
        Ok(s) => s,
        Err(e) => {
            tracing::error!(error = %e, "subscribing to model bundles");
            return;
        }
    };
    // A trainer that published while this agent was away answers with its current model.
    updates.query_current(&session).await;
    reachable.mark_unchanged();
    loop {
        tokio::select! {
            sample = subscriber.recv_async() => match sample {
                Ok(sample) => {
                    if let Some(ack) = updates.handle(sample.payload().to_bytes().into_owned()).await {
                        updates.ack(&session, ack).await;
                    }
                }
                Err(_) => return,
            },
            changed = reachable.changed() => {
                if changed.is_err() {
                    return;
                }
                tracing::debug!("trainer reachable again: asking for the current model");
                updates.query_current(&session).await;
            }
        }
    }
}
