//! Model updates in one task: production bundles on `<robot>/model/bundle` and candidates (and
//! their withdrawals) on `<robot>/model/candidate`, both verified by [`update::load`] and both
//! acknowledged on the model ack key (the trainer knows which of its versions are candidates).
//!
//! A production bundle is stored and handed to the scoring thread, which swaps it in between
//! two windows. A candidate is not stored: a restarted agent starts with its production model
//! alone and the trainer sends the candidate again when the robot's liveliness token
//! reappears. Every time the trainer becomes reachable again the task asks it for the current
//! model, so one published while the robot was away still arrives.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc as std_mpsc, Arc};
use std::time::Duration;

use sentinel_protocol::agent_to_trainer::clip_text;
use sentinel_protocol::bundle::check_signature_in_pieces;
use sentinel_protocol::codec::{kind_byte, MessageKind};
use sentinel_protocol::{encode, AckVerdict, CandidateOrder, ModelAck, RejectReason, TrustedKeys};
use tokio::sync::watch;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::Session;

use super::{session_of, SessionSlot};
use crate::metrics::AgentMetrics;
use crate::model_store::{minimum_update_version, ModelStore};
use crate::scoring::CandidateChange;
use crate::update::{self, Compatibility, LoadedModel, Rejection};

/// How long a current-model query waits for the trainer's answer.
const CURRENT_QUERY: Duration = Duration::from_secs(3);

/// The keys of the model-update task.
pub(crate) struct ModelKeys {
    /// Production bundles.
    pub bundle: String,
    /// Candidates and withdrawals.
    pub candidate: String,
    /// Where both are acknowledged.
    pub ack: String,
    /// The trainer's current-model queryable.
    pub current: String,
}

/// What the model-update task needs besides the session.
pub(crate) struct ModelUpdates {
    pub keys: ModelKeys,
    pub trusted: TrustedKeys,
    pub compat: Compatibility,
    pub store: ModelStore,
    /// The highest version accepted before this run ([`ModelStore::floor`]).
    pub version_floor: u64,
    /// The production model's version (0: none yet).
    pub current_version: Arc<AtomicU64>,
    pub swaps: std_mpsc::Sender<LoadedModel>,
    pub candidates: std_mpsc::Sender<CandidateChange>,
    pub metrics: AgentMetrics,
}

impl ModelUpdates {
    /// Verifies, stores and hands over one production bundle; returns the ack to send (for a
    /// copy of the model in use: accepted again, without a swap).
    async fn production(&self, sample: Sample) -> Option<ModelAck> {
        let current = self.current_version.load(Ordering::SeqCst);
        let (trusted, compat, store) = (
            self.trusted.clone(),
            self.compat.clone(),
            self.store.clone(),
        );
        let min = Some(minimum_update_version(current, self.version_floor));
        let outcome = tokio::task::spawn_blocking(move || {
            let payload = Payload::of(sample, &trusted)?;
            let bytes = payload.bytes();
            let model = update::load(bytes, &trusted, &compat, min)?;
            store.save(bytes, model.version).map_err(|e| Rejection {
                version: model.version,
                reason: RejectReason::Persist,
                detail: e.to_string(),
                needs_format: None,
            })?;
            Ok::<_, Rejection>(model)
        })
        .await;
        let (version, verdict) = match outcome {
            Ok(Ok(model)) => {
                let version = model.version;
                self.current_version.store(version, Ordering::SeqCst);
                self.swaps.send(model).ok();
                self.metrics.needs_format.set(0);
                self.metrics.model_update("accepted").inc();
                tracing::info!(version, "model accepted");
                (version, AckVerdict::Accepted)
            }
            Ok(Err(r)) if r.reason == RejectReason::StaleVersion && r.version == current => {
                // The model in use, seen again (a reply to the current-model query, or sent
                // again because the trainer missed the first ack): confirm it, nothing else.
                (current, AckVerdict::Accepted)
            }
            Ok(Err(r)) => {
                if let Some(needs) = r.needs_format {
                    // Only a newer model than any refused before raises the flag; an older
                    // one that needs an upgrade says nothing new.
                    self.metrics.needs_format.set(i64::from(needs));
                }
                self.metrics.model_update(r.reason.name()).inc();
                tracing::warn!(error = %r, "model rejected; the previous model keeps scoring");
                rejected(r)
            }
            Err(e) => {
                tracing::error!(error = %e, "model check task failed");
                return None;
            }
        };
        Some(self.ack_for(version, verdict))
    }

    /// Verifies a candidate or reads a withdrawal; the ack to send for a bundle.
    async fn candidate(&self, sample: Sample) -> Option<ModelAck> {
        let trusted = self.trusted.clone();
        let payload = tokio::task::spawn_blocking(move || Payload::of(sample, &trusted))
            .await
            .ok()?;
        let payload = match payload {
            Ok(payload) => payload,
            Err(r) => return Some(self.candidate_rejected(r)),
        };
        let order = match CandidateOrder::read(payload.bytes()) {
            Ok(order) => order,
            Err(e) => {
                tracing::warn!(error = %e, "a malformed candidate withdrawal; ignored");
                self.metrics.candidate_order(e.reason()).inc();
                return None;
            }
        };
        match order {
            CandidateOrder::Withdraw(w) if w.robot == self.compat.robot => {
                tracing::info!(version = w.version, reason = %w.reason, "candidate withdrawn");
                self.metrics.candidate_order("withdrawn").inc();
                let drop = CandidateChange::Drop { version: w.version };
                self.candidates.send(drop).ok();
                None
            }
            CandidateOrder::Withdraw(w) => {
                tracing::warn!(robot = %w.robot, "a withdrawal naming another robot; ignored");
                self.metrics.candidate_order("wrong_robot").inc();
                None
            }
            CandidateOrder::Shadow(_) => {
                // A candidate must be newer than the production model.
                let min = self.current_version.load(Ordering::SeqCst) + 1;
                let (trusted, compat) = (self.trusted.clone(), self.compat.clone());
                let loaded = tokio::task::spawn_blocking(move || {
                    update::load(payload.bytes(), &trusted, &compat, Some(min))
                })
                .await
                .ok()?;
                let (version, verdict) = match loaded {
                    Ok(model) => {
                        let version = model.version;
                        tracing::info!(version, "candidate verified; shadowing it");
                        self.metrics.candidate_order("accepted").inc();
                        self.candidates
                            .send(CandidateChange::Load(Box::new(model)))
                            .ok();
                        (version, AckVerdict::Accepted)
                    }
                    Err(r) => return Some(self.candidate_rejected(r)),
                };
                Some(self.ack_for(version, verdict))
            }
        }
    }

    fn candidate_rejected(&self, r: Rejection) -> ModelAck {
        tracing::warn!(error = %r, "candidate rejected; production goes on alone");
        self.metrics.candidate_order(r.reason.name()).inc();
        let (version, verdict) = rejected(r);
        self.ack_for(version, verdict)
    }

    fn ack_for(&self, version: u64, verdict: AckVerdict) -> ModelAck {
        ModelAck {
            robot: self.compat.robot.clone(),
            version,
            verdict,
        }
    }

    async fn ack(&self, session: &Session, ack: Option<ModelAck>) {
        let Some(ack) = ack else { return };
        match encode(&ack) {
            Ok(bytes) => {
                let put = session
                    .put(&self.keys.ack, bytes)
                    .congestion_control(CongestionControl::Block);
                if let Err(e) = put.await {
                    tracing::warn!(error = %e, "sending a model ack");
                }
            }
            Err(e) => tracing::error!(error = %e, "a model ack failed validation"),
        }
    }

    /// Asks the trainer for this robot's current model and takes it if it is newer.
    async fn query_current(&self, session: &Session) {
        match session.get(&self.keys.current).timeout(CURRENT_QUERY).await {
            Ok(replies) => {
                while let Ok(reply) = replies.recv_async().await {
                    if let Ok(sample) = reply.into_result() {
                        let ack = self.production(sample).await;
                        self.ack(session, ack).await;
                    }
                }
            }
            Err(e) => tracing::debug!(error = %e, "asking for the current model"),
        }
    }
}

/// A received payload's bytes, held as Zenoh delivered them: one in a single piece is read
/// where it lies (the sample kept, nothing copied). One in fragments (a bundle of more than
/// about 50 kB) is joined only once its signature holds over the fragments, so a forged 64 MiB
/// bundle costs one payload, not two, before it is refused.
enum Payload {
    /// One contiguous piece, borrowed from the sample.
    InPlace(Box<Sample>),
    /// The fragments joined.
    Joined(Vec<u8>),
}

impl Payload {
    /// The payload of `sample`; a bundle in fragments is refused here unless it is signed by
    /// one of `trusted` (any other kind of message is joined as it is).
    fn of(sample: Sample, trusted: &TrustedKeys) -> Result<Payload, Rejection> {
        let payload = sample.payload();
        if payload.slices().nth(1).is_none() {
            return Ok(Payload::InPlace(Box::new(sample)));
        }
        let pieces: Vec<&[u8]> = payload.slices().collect();
        let bundle = Some(MessageKind::ModelBundle as u8);
        if pieces.first().and_then(|first| kind_byte(first)) == bundle {
            check_signature_in_pieces(&pieces, trusted)
                .map_err(|r| Rejection::of_bundle(r.claimed_version, &r.error))?;
        }
        Ok(Payload::Joined(payload.to_bytes().into_owned()))
    }

    fn bytes(&self) -> &[u8] {
        match self {
            Payload::InPlace(sample) => sample.payload().slices().next().unwrap_or_default(),
            Payload::Joined(bytes) => bytes,
        }
    }
}

/// The ack's verdict for a refused bundle.
fn rejected(r: Rejection) -> (u64, AckVerdict) {
    let verdict = AckVerdict::Rejected {
        reason: r.reason,
        detail: clip_text(r.detail),
    };
    (r.version, verdict)
}

type BundleSubscriber = Subscriber<RingChannelHandler<Sample>>;

/// A ring of two: a burst of bundles (a hostile one among them) holds at most two in memory,
/// and the newest wins; a model the trainer means is also asked for at every reconnect.
async fn subscribe(session: &Session, key: &str) -> Option<BundleSubscriber> {
    match session
        .declare_subscriber(key.to_owned())
        .with(RingChannel::new(2))
        .await
    {
        Ok(s) => Some(s),
        Err(e) => {
            tracing::error!(error = %e, key, "subscribing to model bundles");
            None
        }
    }
}

/// Serves production bundles and candidates once the session is open, and asks for the
/// current model every time the trainer becomes reachable (`reachable` changes).
pub(crate) async fn model_updates(
    mut slot: SessionSlot,
    updates: ModelUpdates,
    mut reachable: watch::Receiver<u64>,
) {
    let Some(session) = session_of(&mut slot).await else {
        return;
    };
    let (Some(bundles), Some(candidates)) = (
        subscribe(&session, &updates.keys.bundle).await,
        subscribe(&session, &updates.keys.candidate).await,
    ) else {
        return;
    };
    // A trainer that published while this agent was away answers with its current model.
    updates.query_current(&session).await;
    reachable.mark_unchanged();
    loop {
        tokio::select! {
            sample = bundles.recv_async() => {
                let Ok(sample) = sample else { return };
                let ack = updates.production(sample).await;
                updates.ack(&session, ack).await;
            }
            sample = candidates.recv_async() => {
                let Ok(sample) = sample else { return };
                let ack = updates.candidate(sample).await;
                updates.ack(&session, ack).await;
            }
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
