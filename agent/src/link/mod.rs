//! The agent's side of the network: the fleet session, opened and kept in the background, and
//! the tasks that use it.
//!
//! Scoring never waits for any of this. The session is opened by [`session`] for as long as it
//! takes (the router may come up long after the robot) and handed to the other tasks over a
//! watch channel; until then the [`uplink`] buffers chunks (in memory and on disk, until the
//! trainer says it stored them), [`alarms`] wait in a bounded queue, and [`status`] is not
//! sent. Every time the trainer becomes reachable again (a first connection, a router restart,
//! a healed partition) the uplink says so, and [`models`] asks the trainer for the current
//! model, so a model published while the robot was away arrives. [`shadow`] reports what the
//! candidate made of each window.

pub(crate) mod alarms;
pub(crate) mod models;
pub(crate) mod session;
pub(crate) mod shadow;
pub(crate) mod status;
pub(crate) mod uplink;

use std::sync::atomic::AtomicU64;
use std::sync::{mpsc as std_mpsc, Arc};

use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::{AlarmEvent, TorqueChunk, TrustedKeys};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use zenoh::Session;

use crate::config::AgentConfig;
use crate::live::LiveView;
use crate::metrics::AgentMetrics;
use crate::model_store::ModelStore;
use crate::scoring::CandidateChange;
use crate::shadow::ShadowNote;
use crate::update::{Compatibility, LoadedModel};
use models::{ModelKeys, ModelUpdates};
use uplink::{Holding, UplinkKeys};

/// The fleet session once it is open.
pub(crate) type SessionSlot = watch::Receiver<Option<Session>>;

/// The session, once [`session::keep_session`] has opened it.
pub(crate) async fn session_of(slot: &mut SessionSlot) -> Option<Session> {
    slot.wait_for(|s| s.is_some()).await.ok()?.clone()
}

/// What the scoring thread and the agent's start hand the network tasks.
pub(crate) struct Links {
    pub zenoh_config: zenoh::Config,
    pub chunks: mpsc::UnboundedReceiver<TorqueChunk>,
    pub holding: Holding,
    pub alarms: mpsc::UnboundedReceiver<AlarmEvent>,
    pub shadow_notes: mpsc::Receiver<ShadowNote>,
    pub trusted: TrustedKeys,
    pub compat: Compatibility,
    pub store: ModelStore,
    pub version_floor: u64,
    pub current_version: Arc<AtomicU64>,
    pub swaps: std_mpsc::Sender<LoadedModel>,
    pub candidates: std_mpsc::Sender<CandidateChange>,
}

/// The running network tasks.
pub(crate) struct Tasks {
    /// Returns once the source ended and what it sent was acknowledged (or given up on).
    pub uplink: JoinHandle<()>,
    /// The session, alarms, model updates, shadow reports and status: run until aborted.
    pub others: [JoinHandle<()>; 5],
    /// The session, for closing it at the end.
    pub session: SessionSlot,
}

/// Starts every network task.
pub(crate) fn spawn(
    config: &AgentConfig,
    view: &Arc<LiveView>,
    metrics: &AgentMetrics,
    l: Links,
) -> Tasks {
    let key = |topic| robot_key(&config.fleet, &config.robot, topic);
    let (session_tx, slot) = watch::channel::<Option<Session>>(None);
    let (reachable_tx, reachable_rx) = watch::channel(0u64);
    let uplink = tokio::spawn(uplink::uplink(
        slot.clone(),
        UplinkKeys {
            torque: key(Topic::Torque),
            ack: key(Topic::TorqueAck),
        },
        config.robot.clone(),
        l.chunks,
        l.holding,
        metrics.clone(),
        view.clone(),
        reachable_tx,
    ));
    let updates = ModelUpdates {
        keys: ModelKeys {
            bundle: key(Topic::ModelBundle),
            candidate: key(Topic::ModelCandidate),
            ack: key(Topic::ModelAck),
            current: key(Topic::ModelCurrent),
        },
        trusted: l.trusted,
        compat: l.compat,
        store: l.store,
        version_floor: l.version_floor,
        current_version: l.current_version,
        swaps: l.swaps,
        candidates: l.candidates,
        metrics: metrics.clone(),
    };
    let others = [
        tokio::spawn(session::keep_session(
            l.zenoh_config,
            key(Topic::Alive),
            session_tx,
            metrics.clone(),
        )),
        tokio::spawn(alarms::publish_alarms(
            slot.clone(),
            key(Topic::Alarm),
            l.alarms,
            metrics.clone(),
        )),
        tokio::spawn(models::model_updates(slot.clone(), updates, reachable_rx)),
        tokio::spawn(shadow::publish_shadow(
            slot.clone(),
            key(Topic::Shadow),
            config.robot.clone(),
            l.shadow_notes,
            metrics.clone(),
        )),
        tokio::spawn(status::publish_status(
            slot.clone(),
            key(Topic::Status),
            config.clone(),
            metrics.clone(),
            view.clone(),
        )),
    ];
    Tasks {
        uplink,
        others,
        session: slot,
    }
}
