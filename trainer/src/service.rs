//! The running trainer: Zenoh subscribers feeding the stores, the retrain scheduler, the
//! training workers, publishing, acks and the queryables. When to train is
//! [`crate::scheduler`]'s decision; this module is the shell that asks it on every tick, runs
//! the jobs and answers the typed control requests.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, Context};
use prometheus_client::registry::Registry as MetricsRegistry;
use sentinel_model::data::Windowing;
use sentinel_model::pipeline::TrainedModel;
use sentinel_model::Device;
use sentinel_protocol::keys::{fleet_wildcard, parse_key, robot_key, Topic};
use sentinel_protocol::{
    decode, encode, AckVerdict, AlarmEvent, ControlOutcome, ControlRefusal, ControlReply, ModelAck,
    ModelBundle, RetrainRequest, RobotId, RollbackRequest, TorqueChunk, TrainerKey, TrustedKeys,
};
use sentinel_telemetry::{MetricsServer, SharedRegistry};
use tokio::sync::{watch, Notify, Semaphore};
use tokio::time::Instant;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::Session;

use crate::config::TrainerConfig;
use crate::control::{self, ControlRequest};
use crate::jobs::{self, Trigger};
use crate::metrics::{Outcome, Robot, TrainerMetrics, TriggerLabel};
use crate::registry::Registry;
use crate::scheduler::{next_trigger, Next, TrainingQueue};
use crate::store::RobotStore;

const STEP: Duration = Duration::from_secs(10);
const SCHEDULER_TICK: Duration = Duration::from_millis(500);

struct Shared {
    config: TrainerConfig,
    session: Session,
    key: TrainerKey,
    device: Device,
    metrics: TrainerMetrics,
    stores: Mutex<HashMap<RobotId, RobotStore>>,
    registry: Mutex<Registry>,
    /// Who waits for a training and every robot's schedule ([`crate::scheduler`]).
    queue: Mutex<TrainingQueue>,
    /// Each robot's current model, loaded for drift checks.
    models: Mutex<HashMap<RobotId, Arc<TrainedModel>>>,
    work: Notify,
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
    ) -> anyhow::Result<R> {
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
                &self.config.training.inputs.channels(),
                self.config.rotate_chunks,
                memory_frames,
            )?;
            stores.insert(robot.clone(), store);
        }
        Ok(f(stores.get_mut(robot).expect("inserted above")))
    }

    /// Queues a training of `robot`, or says why not.
    fn enqueue(&self, robot: &RobotId, trigger: Trigger) -> Result<(), ControlRefusal> {
        match lock(&self.queue).enqueue(robot, trigger) {
            Ok(queued) => {
                self.metrics.queue_length.set(queued as i64);
                tracing::info!(%robot, trigger = trigger.as_str(), queued, "training queued");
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

    /// Makes `model` the robot's current model for drift checks.
    fn set_model(&self, robot: &RobotId, model: Arc<TrainedModel>) {
        lock(&self.models).insert(robot.clone(), model);
        lock(&self.queue).schedule_mut(robot).has_model = true;
    }

    async fn publish(&self, robot: &RobotId, bundle: Vec<u8>) -> anyhow::Result<()> {
        let key = robot_key(&self.config.fleet, robot, Topic::ModelBundle);
        self.session
            .put(&key, bundle)
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| anyhow!("publishing on {key}: {e}"))?;
        self.metrics.models_published.inc();
        Ok(())
    }

    fn note_current(&self, robot: &RobotId, version: u64, created_at_ns: u64) {
        let label = Robot::of(robot);
        self.metrics
            .model_version
            .get_or_create(&label)
            .set(version as i64);
        self.metrics
            .model_published
            .get_or_create(&label)
            .set(created_at_ns as f64 / 1e9);
    }
}

/// Runs a trainer until `shutdown` turns true.
pub async fn run(config: TrainerConfig, mut shutdown: watch::Receiver<bool>) -> anyhow::Result<()> {
    config.validate()?;
    let key = crate::keyfile::read(&config.key_file)?;
    tracing::info!(public_key = %key.public_key(), "signing with this trainer key (agents must trust it)");
    let device = jobs::device(config.backend)?;
    let registry = Registry::open(&config.data_dir)?;

    let mut metrics_registry = MetricsRegistry::default();
    let metrics = TrainerMetrics::register(&mut metrics_registry);
    let shared_registry: SharedRegistry = Arc::new(Mutex::new(metrics_registry));
    let _server = match config.metrics_addr {
        Some(addr) => Some(
            MetricsServer::start(addr, shared_registry)
                .await
                .with_context(|| format!("binding the metrics endpoint {addr}"))?,
        ),
        None => None,
    };

    let session = tokio::time::timeout(STEP, zenoh::open(config.zenoh.to_config()?))
        .await
        .map_err(|_| anyhow!("opening the zenoh session took over {STEP:?}"))?
        .map_err(|e| anyhow!("opening the zenoh session: {e}"))?;

    let shared = Arc::new(Shared {
        config: config.clone(),
        session: session.clone(),
        key,
        device,
        metrics,
        stores: Mutex::new(HashMap::new()),
        registry: Mutex::new(registry),
        queue: Mutex::new(TrainingQueue::new(config.queue_capacity)),
        models: Mutex::new(HashMap::new()),
        work: Notify::new(),
    });
    restore(&shared)?;

    let fleet = &config.fleet;
    let torque = subscribe(&session, fleet, Topic::Torque).await?;
    let alarms = subscribe(&session, fleet, Topic::Alarm).await?;
    let acks = subscribe(&session, fleet, Topic::ModelAck).await?;
    let current = serve(&session, fleet, Topic::ModelCurrent).await?;
    let retrain = serve(&session, fleet, Topic::ModelRetrain).await?;
    let rollback = serve(&session, fleet, Topic::ModelRollback).await?;

    let mut tasks = tokio::task::JoinSet::new();
    {
        let s = shared.clone();
        tasks.spawn(async move {
            while let Ok(sample) = torque.recv_async().await {
                on_chunk(&s, sample.key_expr().as_str(), &sample.payload().to_bytes());
            }
        });
    }
    {
        let s = shared.clone();
        tasks.spawn(async move {
            while let Ok(sample) = alarms.recv_async().await {
                on_alarm(&s, sample.key_expr().as_str(), &sample.payload().to_bytes());
            }
        });
    }
    {
        let s = shared.clone();
        tasks.spawn(async move {
            while let Ok(sample) = acks.recv_async().await {
                on_ack(&s, &sample.payload().to_bytes());
            }
        });
    }
    {
        let s = shared.clone();
        tasks.spawn(async move {
            while let Ok(query) = current.recv_async().await {
                let Ok(parsed) = parse_key(query.key_expr().as_str()) else {
                    continue;
                };
                let bundle = lock(&s.registry).current_bundle(parsed.robot.as_str());
                if let Some((_, bytes)) = bundle {
                    if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
                        tracing::warn!(error = %e, "answering a current-model query");
                    }
                }
            }
        });
    }
    {
        let s = shared.clone();
        tasks.spawn(async move {
            while let Ok(query) = retrain.recv_async().await {
                let reply = match control_request::<RetrainRequest>(&s, &query) {
                    Ok(request) => {
                        let queued = s.enqueue(&request.robot, Trigger::Request);
                        control::retrain_reply(request.robot, queued)
                    }
                    Err(reply) => reply,
                };
                answer(&query, reply).await;
            }
        });
    }
    {
        let s = shared.clone();
        tasks.spawn(async move {
            while let Ok(query) = rollback.recv_async().await {
                let reply = match control_request::<RollbackRequest>(&s, &query) {
                    Ok(request) => rollback_reply(&s, request).await,
                    Err(reply) => reply,
                };
                answer(&query, reply).await;
            }
        });
    }
    tasks.spawn(scheduler(shared.clone()));
    let workers = Arc::new(Semaphore::new(config.max_concurrent));
    tasks.spawn(dispatcher(shared.clone(), workers));

    shutdown.wait_for(|s| *s).await.ok();
    tracing::info!("stopping");
    tasks.abort_all();
    for (_, store) in lock(&shared.stores).iter_mut() {
        if let Err(e) = store.finish() {
            tracing::warn!(error = %e, "finishing a store file");
        }
    }
    if tokio::time::timeout(STEP, session.close()).await.is_err() {
        tracing::warn!("closing the zenoh session timed out");
    }
    Ok(())
}

type Samples =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;
type Queries = zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<Query>>;

/// Subscribes to `topic` of every robot of the fleet.
async fn subscribe(
    session: &Session,
    fleet: &sentinel_protocol::FleetId,
    topic: Topic,
) -> anyhow::Result<Samples> {
    let key = fleet_wildcard(fleet, topic);
    session
        .declare_subscriber(&key)
        .await
        .map_err(|e| anyhow!("subscribing to {key}: {e}"))
}

/// Declares the queryable of `topic` for every robot of the fleet.
async fn serve(
    session: &Session,
    fleet: &sentinel_protocol::FleetId,
    topic: Topic,
) -> anyhow::Result<Queries> {
    let key = fleet_wildcard(fleet, topic);
    session
        .declare_queryable(&key)
        .await
        .map_err(|e| anyhow!("declaring the queryable {key}: {e}"))
}

/// Reopens every robot's store and loads current models (a restarted trainer resumes).
fn restore(shared: &Shared) -> anyhow::Result<()> {
    let robots_dir = shared.config.data_dir.join("robots");
    if let Ok(entries) = std::fs::read_dir(&robots_dir) {
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let Ok(robot) = RobotId::new(name) else {
                continue;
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
    let trusted = TrustedKeys::new([shared.key.public_key()]);
    let registry = lock(&shared.registry);
    for (robot, record) in registry.robots() {
        let Ok(id) = RobotId::new(robot.clone()) else {
            continue;
        };
        let Some((version, bytes)) = registry.current_bundle(robot) else {
            continue;
        };
        let loaded = ModelBundle::from_bytes(&bytes)
            .map_err(anyhow::Error::from)
            .and_then(|b| Ok(b.verify(&trusted, &Default::default())?))
            .and_then(|v| Ok(TrainedModel::from_bundle(&v, &shared.device)?));
        match loaded {
            Ok(model) => {
                let created = record.versions.last().map_or(0, |v| v.created_at_ns);
                shared.note_current(&id, version, created);
                shared.set_model(&id, Arc::new(model));
            }
            Err(e) => tracing::warn!(robot, error = %e, "current model not loadable"),
        }
    }
    Ok(())
}

fn on_chunk(shared: &Shared, key: &str, payload: &[u8]) {
    let chunk: TorqueChunk = match decode(payload) {
        Ok(c) => c,
        Err(e) => {
            tracing::warn!(key, error = %e, "malformed torque chunk");
            shared.metrics.refused(e.reason());
            return;
        }
    };
    match parse_key(key) {
        Ok(p) if p.robot == chunk.robot => {}
        _ => {
            tracing::warn!(key, robot = %chunk.robot, "chunk published under another robot's key");
            shared.metrics.refused("wrong_key");
            return;
        }
    }
    let robot = chunk.robot.clone();
    let outcome = shared.with_store(&robot, |s| (s.insert(&chunk, payload), s.frames()));
    match outcome {
        Ok((Ok(Ok(())), frames)) => {
            shared.metrics.chunks_stored.inc();
            shared
                .metrics
                .frames_stored
                .get_or_create(&Robot::of(&robot))
                .set(frames as i64);
        }
        Ok((Ok(Err(refused)), _)) => {
            tracing::debug!(%robot, reason = %refused, "chunk not stored");
            shared.metrics.refused(refused.label());
        }
        Ok((Err(e), _)) => {
            tracing::error!(%robot, error = %e, "storing a chunk failed");
            shared.metrics.refused("store");
        }
        Err(e) => {
            tracing::error!(%robot, error = %e, "opening the store failed");
            shared.metrics.refused("store");
        }
    }
}

fn on_alarm(shared: &Shared, key: &str, payload: &[u8]) {
    let event: AlarmEvent = match decode(payload) {
        Ok(e) => e,
        Err(e) => {
            tracing::warn!(key, error = %e, "malformed alarm event");
            return;
        }
    };
    let robot = event.robot.clone();
    match shared.with_store(&robot, |s| s.record_alarm(&event, payload)) {
        Ok(Ok(())) => {}
        Ok(Err(e)) => tracing::error!(%robot, error = %e, "storing an alarm failed"),
        Err(e) => tracing::error!(%robot, error = %e, "opening the store failed"),
    }
}

fn on_ack(shared: &Shared, payload: &[u8]) {
    let ack: ModelAck = match decode(payload) {
        Ok(a) => a,
        Err(e) => {
            tracing::warn!(error = %e, "malformed ack");
            return;
        }
    };
    let (label, verdict) = match &ack.verdict {
        AckVerdict::Accepted => ("accepted", "accepted".to_owned()),
        AckVerdict::Rejected { reason, detail } => (
            reason.as_str(),
            format!("rejected: {}: {detail}", reason.as_str()),
        ),
    };
    tracing::info!(robot = %ack.robot, version = ack.version, verdict, "ack");
    shared
        .metrics
        .acks
        .get_or_create(&Outcome { result: label })
        .inc();
    if let Err(e) = lock(&shared.registry).record_ack(ack.robot.as_str(), ack.version, verdict) {
        tracing::error!(error = %e, "recording an ack");
    }
}

/// Checks every robot's triggers ([`next_trigger`]) on every tick.
async fn scheduler(shared: Arc<Shared>) {
    let mut tick = tokio::time::interval(SCHEDULER_TICK);
    let t = shared.config.triggers.clone();
    let cycle_frames = shared.config.cycle_frames();
    let window = Windowing::for_rate(shared.config.rate_hz).length;
    loop {
        tick.tick().await;
        let robots: Vec<RobotId> = lock(&shared.stores).keys().cloned().collect();
        for robot in robots {
            let schedule = lock(&shared.queue).schedule(&robot);
            // Counting cycles reads the store: only for a robot that waits for a first model.
            let cycles = if schedule.has_model || schedule.is_busy() {
                0
            } else {
                shared
                    .with_store(&robot, |s| s.cycles(cycle_frames, cycle_frames).len())
                    .unwrap_or(0)
            };
            match next_trigger(&schedule, cycles, None, Instant::now(), &t) {
                Next::Wait => continue,
                Next::Train(trigger) => {
                    shared.enqueue(&robot, trigger).ok();
                    continue;
                }
                Next::MeasureDrift => {}
            }
            let Some(model) = lock(&shared.models).get(&robot).cloned() else {
                continue;
            };
            lock(&shared.queue).schedule_mut(&robot).last_drift_check = Some(Instant::now());
            let recent = shared
                .with_store(&robot, |s| {
                    let mut c = s.recent_cycles(cycle_frames, window);
                    let keep = c.len().saturating_sub(t.drift_windows.div_ceil(8).max(1));
                    c.split_off(keep)
                })
                .unwrap_or_default();
            let s2 = shared.clone();
            let windows = t.drift_windows;
            let score = tokio::task::spawn_blocking(move || {
                jobs::drift_score(&model, &recent, windows, &s2.device)
            })
            .await
            .ok()
            .flatten();
            let Some(score) = score else { continue };
            shared
                .metrics
                .drift_score
                .get_or_create(&Robot::of(&robot))
                .set(score as f64);
            let schedule = lock(&shared.queue).schedule(&robot);
            if let Next::Train(trigger) =
                next_trigger(&schedule, 0, Some(score), Instant::now(), &t)
            {
                tracing::info!(%robot, score, bound = t.drift_bound, "drift: recent normal windows score high");
                shared.enqueue(&robot, trigger).ok();
            }
        }
    }
}

/// Takes jobs off the queue, at most `max_concurrent` at a time.
async fn dispatcher(shared: Arc<Shared>, workers: Arc<Semaphore>) {
    loop {
        // A permit first, then the job: a job waiting for a worker stays queued (and counted).
        let Ok(permit) = workers.clone().acquire_owned().await else {
            return;
        };
        let job = {
            let mut queue = lock(&shared.queue);
            let job = queue.start_next();
            shared.metrics.queue_length.set(queue.len() as i64);
            job
        };
        let Some((robot, trigger)) = job else {
            drop(permit);
            shared.work.notified().await;
            continue;
        };
        let s = shared.clone();
        tokio::spawn(async move {
            let result = train_and_publish(&s, &robot, trigger).await;
            let trained = result.is_ok();
            match result {
                Ok(model) => s.set_model(&robot, model),
                Err(e) => {
                    s.metrics.training_failures.inc();
                    tracing::error!(%robot, error = %format!("{e:#}"), "training failed");
                }
            }
            lock(&s.queue).finished(&robot, Instant::now(), trained);
            drop(permit);
        });
    }
}

async fn train_and_publish(
    shared: &Arc<Shared>,
    robot: &RobotId,
    trigger: Trigger,
) -> anyhow::Result<Arc<TrainedModel>> {
    let config = &shared.config;
    let cycle_frames = config.cycle_frames();
    let mut cycles = shared.with_store(robot, |s| s.cycles(cycle_frames, cycle_frames))?;
    let keep = cycles.len().saturating_sub(config.training.max_cycles);
    let cycles = cycles.split_off(keep);
    let version = lock(&shared.registry).next_version(robot.as_str());
    shared
        .metrics
        .trainings_started
        .get_or_create(&TriggerLabel {
            trigger: trigger.as_str(),
        })
        .inc();
    shared.metrics.trainings_running.inc();
    tracing::info!(%robot, version, cycles = cycles.len(), trigger = trigger.as_str(), "training");
    let started = Instant::now();
    let s = shared.clone();
    let r = robot.clone();
    let published = tokio::task::spawn_blocking(move || {
        jobs::train_version(&r, version, trigger, &cycles, &s.config, &s.key, &s.device)
    })
    .await;
    shared.metrics.trainings_running.dec();
    let published = published.map_err(|e| anyhow!("training task: {e}"))??;
    shared
        .metrics
        .training_duration
        .observe(started.elapsed().as_secs_f64());
    lock(&shared.registry).add(robot.as_str(), published.record.clone(), &published.bundle)?;
    shared.note_current(robot, version, published.record.created_at_ns);
    shared.publish(robot, published.bundle).await?;
    tracing::info!(
        %robot,
        version,
        seconds = started.elapsed().as_secs_f32(),
        threshold = published.record.threshold,
        "model published"
    );
    Ok(Arc::new(published.model))
}

/// Decodes a control request ([`control::decode_request`]); a refusal is logged, counted and
/// returned as the reply to send.
fn control_request<M: ControlRequest>(shared: &Shared, query: &Query) -> Result<M, ControlReply> {
    let payload = query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    control::decode_request(query.key_expr().as_str(), &payload).map_err(|refused| {
        tracing::warn!(reply = %refused.reply, reason = refused.reason, "control request refused");
        shared.metrics.refused(refused.reason);
        refused.reply
    })
}

async fn answer(query: &Query, reply: ControlReply) {
    match encode(&reply) {
        Ok(bytes) => {
            if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
                tracing::warn!(error = %e, "answering a control query");
            }
        }
        Err(e) => tracing::error!(error = %e, "a control reply failed validation"),
    }
}

async fn rollback_reply(shared: &Arc<Shared>, request: RollbackRequest) -> ControlReply {
    let robot = request.robot.clone();
    match do_rollback(shared, &robot, request.to_version).await {
        Ok(version) => ControlReply {
            robot,
            outcome: ControlOutcome::RolledBack {
                version,
                weights_of: request.to_version,
            },
        },
        Err(RollbackError::Unknown(e)) => {
            ControlReply::refused(robot, ControlRefusal::UnknownVersion, format!("{e:#}"))
        }
        Err(RollbackError::Failed(e)) => {
            ControlReply::refused(robot, ControlRefusal::Failed, format!("{e:#}"))
        }
    }
}

enum RollbackError {
    /// The version is not in the registry.
    Unknown(anyhow::Error),
    /// Re-signing, storing or publishing failed.
    Failed(anyhow::Error),
}

async fn do_rollback(shared: &Arc<Shared>, robot: &RobotId, to: u64) -> Result<u64, RollbackError> {
    let (version, record, bundle) = {
        let mut registry = lock(&shared.registry);
        let old = registry
            .bundle(robot.as_str(), to)
            .map_err(RollbackError::Unknown)?;
        let version = registry.next_version(robot.as_str());
        let (record, bundle) =
            jobs::rollback_version(&old, version, &shared.key).map_err(RollbackError::Failed)?;
        registry
            .add(robot.as_str(), record.clone(), &bundle)
            .map_err(RollbackError::Failed)?;
        (version, record, bundle)
    };
    let loaded = (|| -> anyhow::Result<TrainedModel> {
        let trusted = TrustedKeys::new([shared.key.public_key()]);
        let verified = ModelBundle::from_bytes(&bundle)?.verify(&trusted, &Default::default())?;
        Ok(TrainedModel::from_bundle(&verified, &shared.device)?)
    })()
    .map_err(RollbackError::Failed)?;
    shared.set_model(robot, Arc::new(loaded));
    shared.note_current(robot, version, record.created_at_ns);
    shared
        .publish(robot, bundle)
        .await
        .map_err(RollbackError::Failed)?;
    tracing::info!(%robot, version, rollback_of = to, "rollback published");
    Ok(version)
}
