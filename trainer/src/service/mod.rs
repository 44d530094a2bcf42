//! The running trainer: Zenoh subscribers feeding the stores, the retrain scheduler, the
//! training workers, publishing, acks and the queryables. When to train is
//! [`crate::scheduler`]'s decision; this module is the shell that asks it on every tick, runs
//! the jobs and answers the typed control requests.
//!
//! | submodule | what |
//! |---|---|
//! | (this one) | start-up (registry, restore, subscriptions), the shared state, supervision |
//! | `network` | the subscriptions and queryables, and one task serving each |
//! | `ingest` | torque chunks (stored, acknowledged), alarm events, model acks |
//! | `formats` | answering each agent in the wire format it speaks |
//! | `tasks` | retention, model redelivery, the scheduler, the dispatcher and one training |
//! | `requests` | retrain and rollback requests and their typed replies |
//! | `shadow` | candidates: publishing, shadow reports, the promotion policy every second |
//! | `rollout` | the staged rollout: operators' requests, the driver, its actions |
//! | `clips` | alarm clips: made once the frames after the onset are in, kept, their series |

use sentinel_protocol::clock::unix_now_ns;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use prometheus_client::registry::Registry as MetricsRegistry;
use sentinel_model::data::Windowing;
use sentinel_model::pipeline::TrainedModel;
use sentinel_model::Device;
use sentinel_protocol::keys::{fleet_wildcard, parse_key, robot_key, Topic};
use sentinel_protocol::{
    decode, AckVerdict, AlarmEvent, ControlOutcome, ControlRefusal, ControlReply, ModelAck,
    ModelBundle, RetrainRequest, RobotId, RollbackRequest, RolloutPhase, StoredAck, TorqueChunk,
    TrainerKey, TrustedKeys,
};
use sentinel_telemetry::{allocator, MetricsServer, SharedRegistry};
use tokio::sync::{watch, Notify, Semaphore};
use tokio::time::Instant;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::Session;

use crate::admission::Admission;
use crate::config::{TrainerConfig, TrainingSettings};
use crate::control::{self, ControlRequest};
use crate::delivery::Deliveries;
use crate::jobs;
use crate::metrics::{Outcome, Quarantined, Robot, TrainerMetrics, TriggerLabel};
use crate::registry::Registry;
use crate::scheduler::{next_trigger, restored_instant, Next, TrainingQueue};
use crate::store::{Refused, RobotStore};
use crate::trigger::Trigger;

mod clips;
mod error;
mod formats;
mod ingest;
mod network;
mod requests;
mod rollout;
mod shadow;
mod tasks;

pub use error::ServiceError;
use ingest::{on_ack, on_alarm, on_chunk};
use requests::{control_request, rollback_reply};
use tasks::{dispatcher, housekeeping, redeliver, scheduler};

const STEP: Duration = Duration::from_secs(10);
const SCHEDULER_TICK: Duration = Duration::from_millis(500);
const REDELIVERY_TICK: Duration = Duration::from_secs(1);
const HOUSEKEEPING_TICK: Duration = Duration::from_secs(60);

struct Shared {
    config: TrainerConfig,
    session: Session,
    key: TrainerKey,
    /// Its own key and its earlier ones (`previous_keys`): what its stored bundles may be
    /// signed by.
    trusted: TrustedKeys,
    device: Device,
    metrics: TrainerMetrics,
    stores: Mutex<HashMap<RobotId, RobotStore>>,
    registry: Mutex<Registry>,
    /// Who waits for a training and every robot's schedule ([`crate::scheduler`]).
    queue: Mutex<TrainingQueue>,
    /// Each robot's current model, loaded for drift checks.
    models: Mutex<HashMap<RobotId, Arc<TrainedModel>>>,
    /// Models sent and not acknowledged yet ([`crate::delivery`]).
    deliveries: Mutex<Deliveries>,
    /// Whom it believes ([`crate::admission`]).
    admission: Mutex<Admission>,
    work: Notify,
    /// The newest shadow report on each robot's candidate: (version, counts).
    shadows: Mutex<HashMap<RobotId, (u64, sentinel_protocol::ShadowCounts)>>,
    /// When each robot raised its recent alarms, ns (the rollout's alarm-rate condition).
    alarm_times: Mutex<HashMap<RobotId, std::collections::VecDeque<u64>>>,
    /// The newest rollout ([`crate::rollout`]), as in `rollout.json`.
    rollout: Mutex<Option<crate::rollout::Rollout>>,
    /// The wire format each robot's agent speaks ([`crate::peers`]).
    peers: Mutex<crate::peers::PeerFormats>,
    /// Which refusals reach the log: the first of each sender and reason, then one in a
    /// thousand (the metrics count every one).
    refusal_log: Mutex<sentinel_telemetry::log_budget::LogBudget>,
    /// Where alarm clips are kept (`[clips] enabled = false`: none made).
    clips: Option<crate::clips::ClipStore>,
    /// Raised alarms waiting for the frames after their onset ([`clips`]).
    pending_clips: Mutex<Vec<clips::PendingClip>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic inside a short critical section leaves plain data; keep serving.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    fn store_dir(&self, robot: &RobotId) -> std::path::PathBuf {
        self.config.data_dir.join("robots").join(robot.as_str())
    }

    fn with_store<R>(
        &self,
        robot: &RobotId,
        f: impl FnOnce(&mut RobotStore) -> R,
    ) -> Result<R, ServiceError> {
        let mut stores = lock(&self.stores);
        if !stores.contains_key(robot) {
            // Memory holds what training and drift checks read: the newest cycles.
            let cycles = self
                .config
                .training
                .max_cycles
                .max(self.config.triggers.first_model_after_cycles);
            let memory_frames = (cycles + 2) * self.config.cycle_frames();
            let store = RobotStore::open(
                &self.store_dir(robot),
                self.config.rate_hz,
                &self.config.inputs_of(robot).channels(),
                self.config.rotate_chunks,
                memory_frames,
            )?
            .with_retention(
                self.config.retention.max_age(),
                self.config.retention.max_bytes(),
            );
            let recovery = store.recovery();
            self.metrics
                .quarantined(Quarantined::StoreFile)
                .inc_by(recovery.quarantined_files as u64);
            self.metrics
                .store_bad_records
                .inc_by(recovery.bad_records as u64);
            stores.insert(robot.clone(), store);
        }
        Ok(f(stores.get_mut(robot).expect("inserted above")))
    }

    /// Queues a training of `robot`, or says why not.
    fn enqueue(&self, robot: &RobotId, trigger: Trigger) -> Result<(), ControlRefusal> {
        match lock(&self.queue).enqueue(robot, trigger) {
            Ok(queued) => {
                self.metrics.queue_length.set(queued as i64);
                tracing::info!(%robot, trigger = trigger.name(), queued, "training queued");
                self.work.notify_one();
                Ok(())
            }
            Err(refusal) => {
                if refusal == ControlRefusal::QueueFull {
                    self.metrics.queue_rejected.inc();
                }
                Err(refusal)
            }
        }
    }

    /// Verifies and loads a bundle of ours (for drift checks).
    fn load_model(&self, bundle: &[u8]) -> Result<TrainedModel, ServiceError> {
        let verified =
            ModelBundle::from_bytes(bundle)?.verify(&self.trusted, &Default::default())?;
        Ok(TrainedModel::from_bundle(&verified, &self.device)?)
    }

    /// Makes `model` the robot's current model for drift checks.
    fn set_model(&self, robot: &RobotId, model: Arc<TrainedModel>) {
        lock(&self.models).insert(robot.clone(), model);
        lock(&self.queue).schedule_mut(robot).has_model = true;
    }

    /// Sends version `version` of `robot`'s model; it is sent again until the agent answers
    /// ([`Deliveries`]), even when this send fails.
    async fn publish(
        &self,
        robot: &RobotId,
        version: u64,
        bundle: Vec<u8>,
    ) -> Result<(), ServiceError> {
        lock(&self.deliveries).published(robot, version, Instant::now());
        let Some(bundle) = self.frame_bundle(robot, version, bundle) else {
            return Ok(());
        };
        let key = robot_key(&self.config.fleet, robot, Topic::ModelBundle);
        self.session
            .put(&key, bundle)
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| ServiceError::network(format!("publishing on {key}"), e))?;
        self.metrics.models_published.inc();
        Ok(())
    }

    /// Tells the agent what is stored of its stream (best effort: a lost acknowledgement is
    /// repeated on the next chunk, or on the resend it causes).
    async fn acknowledge(&self, ack: StoredAck) {
        let key = robot_key(&self.config.fleet, &ack.robot, Topic::TorqueAck);
        match self.encode_for(&ack.robot, &ack) {
            Ok(bytes) => {
                if let Err(e) = self.session.put(&key, bytes).await {
                    tracing::debug!(error = %e, "sending a stored acknowledgement");
                }
            }
            Err(e) => tracing::error!(error = %e, "a stored acknowledgement failed validation"),
        }
    }

    fn note_current(&self, robot: &RobotId, version: u64, created_at_ns: u64) {
        let label = Robot::of(robot);
        self.metrics
            .model_version
            .get_or_create(&label)
            .set(version as i64);
        self.metrics
            .model_published_timestamp
            .get_or_create(&label)
            .set(created_at_ns as f64 / 1e9);
    }
}

/// Runs a trainer until `shutdown` turns true.
pub async fn run(
    config: TrainerConfig,
    mut shutdown: watch::Receiver<bool>,
) -> Result<(), ServiceError> {
    config.validate()?;
    jobs::yield_training_pool(config.training.nice);
    let key = crate::keyfile::read(&config.key_file)?;
    tracing::info!(public_key = %key.public_key(), "signing with this trainer key (agents must trust it)");
    let device = jobs::device(config.backend)?;
    let registry = Registry::open(&config.data_dir)?;

    let mut metrics_registry = MetricsRegistry::default();
    let metrics = TrainerMetrics::register(&mut metrics_registry);
    if registry.recovery().quarantined.is_some() {
        metrics.quarantined(Quarantined::Registry).inc();
    }
    let shared_registry: SharedRegistry = Arc::new(Mutex::new(metrics_registry));
    let clip_store = match config.clips.enabled {
        true => Some(crate::clips::ClipStore::open(
            &config.data_dir.join("clips"),
            config.clips.limits(),
        )?),
        false => None,
    };
    let _server = match config.metrics_addr {
        Some(addr) => Some(
            MetricsServer::start_with(
                addr,
                shared_registry,
                clips::http_routes(clip_store.clone()),
            )
            .await
            .map_err(|source| ServiceError::Metrics { addr, source })?,
        ),
        None => None,
    };

    let session = tokio::time::timeout(STEP, zenoh::open(config.zenoh.to_config()?))
        .await
        .map_err(|_| ServiceError::SessionTimeout(STEP))?
        .map_err(|e| ServiceError::network("opening the zenoh session", e))?;

    let admission = Admission::new(config.fleet.clone(), &config.enrollment);
    if admission.is_open() {
        tracing::warn!(
            "no [enrollment] robots list: data from any robot id of the fleet is accepted"
        );
    }
    let trusted = TrustedKeys::from_hex(&config.previous_keys)
        .map_err(ServiceError::PreviousKeys)?
        .with(key.public_key());
    let shared = Arc::new(Shared {
        config: config.clone(),
        session: session.clone(),
        key,
        trusted,
        device,
        metrics,
        stores: Mutex::new(HashMap::new()),
        registry: Mutex::new(registry),
        queue: Mutex::new(TrainingQueue::new(config.queue_capacity)),
        models: Mutex::new(HashMap::new()),
        deliveries: Mutex::new(Deliveries::default()),
        admission: Mutex::new(admission),
        work: Notify::new(),
        shadows: Mutex::new(HashMap::new()),
        alarm_times: Mutex::new(HashMap::new()),
        rollout: Mutex::new(None),
        peers: Mutex::new(crate::peers::PeerFormats::default()),
        refusal_log: Mutex::default(),
        clips: clip_store,
        pending_clips: Mutex::new(Vec::new()),
    });
    clips::restore_clip_series(&shared);
    restore(&shared)?;
    rollout::restore_rollout(&shared)?;

    let endpoints = network::Endpoints::declare(&session, &config.fleet).await?;
    let mut tasks = network::start(&shared, endpoints);
    tasks.spawn(redeliver(shared.clone()));
    tasks.spawn(housekeeping(shared.clone()));
    tasks.spawn(scheduler(shared.clone()));
    tasks.spawn(shadow::promoter(shared.clone()));
    tasks.spawn(rollout::rollout_driver(shared.clone()));
    tasks.spawn(clips::clip_maker(shared.clone()));
    let workers = Arc::new(Semaphore::new(config.max_concurrent));
    tasks.spawn(dispatcher(shared.clone(), workers));
    let released = shared.metrics.memory_released.clone();
    tasks.spawn(allocator::trim_periodically(move |bytes| {
        released.inc_by(bytes);
    }));

    // Every task runs for the trainer's whole life: one that ends (a panic, a closed
    // subscriber) leaves a trainer that looks alive and does part of its job, so the trainer
    // stops with an error instead and its supervisor (systemd, the demo) restarts it.
    let failed = tokio::select! {
        _ = shutdown.wait_for(|s| *s) => None,
        Some(ended) = tasks.join_next() => Some(match ended {
            Ok(()) => ServiceError::TaskEnded("ended unexpectedly".into()),
            Err(e) if e.is_panic() => ServiceError::TaskEnded(format!("panicked: {}", panic_message(e))),
            Err(e) => ServiceError::TaskEnded(format!("failed: {e}")),
        }),
    };
    match &failed {
        None => tracing::info!("stopping"),
        Some(e) => {
            shared.metrics.task_failures.inc();
            tracing::error!(error = %e, "stopping: the trainer cannot go on half-working");
        }
    }
    tasks.abort_all();
    clips::make_pending_clips_now(&shared);
    for (_, store) in lock(&shared.stores).iter_mut() {
        if let Err(e) = store.finish() {
            tracing::warn!(error = %e, "finishing a store file");
        }
    }
    if tokio::time::timeout(STEP, session.close()).await.is_err() {
        tracing::warn!("closing the zenoh session timed out");
    }
    failed.map_or(Ok(()), Err)
}

/// The text a task panicked with.
fn panic_message(e: tokio::task::JoinError) -> String {
    let payload = e.into_panic();
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(no message)".into())
}

/// Reopens every robot's store and loads current models (a restarted trainer resumes).
fn restore(shared: &Shared) -> Result<(), ServiceError> {
    let robots_dir = shared.config.data_dir.join("robots");
    if let Ok(entries) = std::fs::read_dir(&robots_dir) {
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let robot = match RobotId::new(&name) {
                Ok(robot) => robot,
                Err(e) => {
                    tracing::warn!(dir = %entry.path().display(), error = %e, "not a robot's store directory; skipped");
                    continue;
                }
            };
            let frames = shared.with_store(&robot, |s| s.frames())?;
            tracing::info!(%robot, frames, "store reopened");
            shared
                .metrics
                .frames_stored
                .get_or_create(&Robot::of(&robot))
                .set(frames as i64);
        }
    }
    let trusted = &shared.trusted;
    let registry = lock(&shared.registry);
    for (robot, record) in registry.robots() {
        let id = robot;
        let Some((version, bytes)) = registry.current_bundle(robot) else {
            continue;
        };
        let loaded = ModelBundle::from_bytes(&bytes)
            .and_then(|b| b.verify(trusted, &Default::default()))
            .map_err(ServiceError::from)
            .and_then(|v| Ok(TrainedModel::from_bundle(&v, &shared.device)?));
        match loaded {
            Ok(model) => {
                let created = record.versions.last().map_or(0, |v| v.created_at_ns);
                shared.note_current(id, version, created);
                shared.set_model(id, Arc::new(model));
                // The schedule survives restarts: the last training is in the registry.
                let trained = record
                    .versions
                    .iter()
                    .rev()
                    .find(|v| v.trigger != Trigger::Rollback && v.created_at_ns > 0)
                    .and_then(|v| restored_instant(v.created_at_ns, unix_now_ns(), Instant::now()));
                lock(&shared.queue).schedule_mut(id).last_trained = trained;
            }
            Err(e) => tracing::warn!(%robot, error = %e, "current model not loadable"),
        }
    }
    Ok(())
}
