//! The running agent: a hot scoring thread plus Zenoh tasks.
//!
//! ```text
//! source ─► validate ─► window ─► score ─► hysteresis ─► alarm task ─► zenoh (express)
//!              │                    ▲
//!              └─► chunker ─► uplink task (offline buffer) ─► zenoh torque key
//!                                   │
//! zenoh bundle key ─► update task (verify, lay out, persist) ─┘ swap between two windows
//! ```
//! The hot thread never waits on the network: it hands chunks and alarms to tasks over
//! channels and picks up a new scorer with a non-blocking receive before each window, so a
//! model swap happens between two windows and no window is missed or scored twice. What the
//! thread does per frame is [`ScoringCore`]'s, what the uplink holds is [`OfflineBuffer`]'s:
//! this module only wires them to the source, the channels and Zenoh.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{mpsc as std_mpsc, Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{anyhow, Context};
use prometheus_client::registry::Registry;
use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::{
    encode, AckVerdict, AgentState, AgentStatus, AlarmEvent, ModelAck, RejectReason, TorqueChunk,
    TrustedKeys,
};
use sentinel_telemetry::{MetricsServer, SharedRegistry};
use tokio::sync::{mpsc, watch};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Session;

use crate::config::AgentConfig;
use crate::metrics::AgentMetrics;
use crate::model_store::ModelStore;
use crate::offline_buffer::OfflineBuffer;
use crate::scoring::ScoringCore;
use crate::source::{self, FrameSource, SimControl};
use crate::update::{self, Compatibility, LoadedModel, Rejection};

/// Bound on each Zenoh setup step.
const STEP: Duration = Duration::from_secs(10);
/// How often the uplink re-checks whether a trainer is listening.
const LINK_CHECK: Duration = Duration::from_millis(100);
/// Chunks sent this long before the link was seen lost are sent again after it returns (the
/// trainer drops duplicates), so frames in flight when the router died are not lost.
const RESEND_GRACE: Duration = Duration::from_secs(3);
/// After the source ends, how long buffered frames wait for a trainer before the agent exits.
const FINAL_DRAIN: Duration = Duration::from_secs(30);
/// Latencies kept for the live p99.
const LATENCY_RING: usize = 1024;

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// What the agent is doing right now, for in-process viewers (the demo's terminal view).
#[derive(Debug, Default)]
pub struct LiveView {
    /// Version of the model in use (0: learning).
    pub model_version: AtomicU64,
    /// Last score, f32 bits (NaN before the first).
    pub last_score: AtomicU32,
    /// Threshold, f32 bits.
    pub threshold: AtomicU32,
    /// Whether an alarm is active.
    pub alarm_active: AtomicBool,
    /// Alarms raised.
    pub alarms_raised: AtomicU64,
    /// Windows scored.
    pub windows_scored: AtomicU64,
    /// Frames waiting in the offline buffer.
    pub frames_buffered: AtomicU64,
    /// Valid frames handed to the uplink (each is sent once; what a trainer should store).
    pub frames_valid: AtomicU64,
    /// Whether a trainer listens.
    pub connected: AtomicBool,
    /// The metrics URL, once bound.
    pub metrics_url: Mutex<Option<String>>,
    latencies: Mutex<VecDeque<f32>>,
}

impl LiveView {
    /// The 99th percentile of the last scoring latencies, seconds.
    pub fn latency_p99(&self) -> Option<f32> {
        let ring = self.latencies.lock().unwrap_or_else(|p| p.into_inner());
        if ring.is_empty() {
            return None;
        }
        let mut v: Vec<f32> = ring.iter().copied().collect();
        v.sort_by(f32::total_cmp);
        Some(v[((v.len() as f64 * 0.99).ceil() as usize).clamp(1, v.len()) - 1])
    }

    pub(crate) fn record_latency(&self, seconds: f32) {
        let mut ring = self.latencies.lock().unwrap_or_else(|p| p.into_inner());
        if ring.len() == LATENCY_RING {
            ring.pop_front();
        }
        ring.push_back(seconds);
    }

    /// The last score, if a window was scored.
    pub fn score(&self) -> Option<f32> {
        let s = f32::from_bits(self.last_score.load(Ordering::Relaxed));
        (self.windows_scored.load(Ordering::Relaxed) > 0).then_some(s)
    }
}

/// Handles for whoever runs the agent in-process.
#[derive(Debug, Clone, Default)]
pub struct AgentHooks {
    /// Steers the simulated robot (faults, wear).
    pub sim: SimControl,
    /// Live figures.
    pub view: Arc<LiveView>,
}

/// Runs an agent until `shutdown` turns true or its source ends.
pub async fn run(
    config: AgentConfig,
    hooks: AgentHooks,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<()> {
    config.validate()?;
    let trusted = TrustedKeys::from_hex(&config.trusted_keys)?;
    if trusted.is_empty() {
        tracing::warn!("no trusted trainer keys: every model bundle will be rejected");
    }
    let compat = Compatibility {
        robot: config.robot.clone(),
        window: config.window(),
        rate: config.rate_hz,
        channels: config.layout().names(),
    };
    let store = ModelStore::open(&config.model_dir)?;

    let mut registry = Registry::default();
    let metrics = AgentMetrics::register(&mut registry, &config.robot);
    let registry: SharedRegistry = Arc::new(Mutex::new(registry));
    let _server = match config.metrics_addr {
        Some(addr) => {
            let server = MetricsServer::start(addr, registry.clone())
                .await
                .with_context(|| format!("binding the metrics endpoint {addr}"))?;
            *hooks
                .view
                .metrics_url
                .lock()
                .unwrap_or_else(|p| p.into_inner()) = Some(server.url());
            Some(server)
        }
        None => None,
    };

    // The last good model, if any: the agent resumes scoring before it reaches anyone.
    let current_version = Arc::new(AtomicU64::new(0));
    let (swap_tx, swap_rx) = std_mpsc::channel::<LoadedModel>();
    if let Some(bytes) = store.load()? {
        match update::load(&bytes, &trusted, &compat, None) {
            Ok(model) => {
                tracing::info!(version = model.version, "resuming with the stored model");
                current_version.store(model.version, Ordering::SeqCst);
                swap_tx.send(model).ok();
            }
            Err(r) => {
                tracing::warn!(error = %r, "stored model refused; learning until a new one arrives")
            }
        }
    }

    let session = tokio::time::timeout(STEP, zenoh::open(config.zenoh.to_config()?))
        .await
        .map_err(|_| anyhow!("opening the zenoh session took over {STEP:?}"))?
        .map_err(|e| anyhow!("opening the zenoh session: {e}"))?;
    let key = |topic| robot_key(&config.fleet, &config.robot, topic);
    let zerr = |what: &'static str| move |e: zenoh::Error| anyhow!("{what}: {e}");
    let _token = session
        .liveliness()
        .declare_token(key(Topic::Alive))
        .await
        .map_err(zerr("declaring the liveliness token"))?;

    let stop = Arc::new(AtomicBool::new(false));
    let (chunk_tx, chunk_rx) = mpsc::unbounded_channel::<TorqueChunk>();
    let (alarm_tx, alarm_rx) = mpsc::unbounded_channel::<AlarmEvent>();

    let uplink = tokio::spawn(uplink(
        session.clone(),
        key(Topic::Torque),
        chunk_rx,
        config.buffer_frames(),
        metrics.clone(),
        hooks.view.clone(),
    ));
    let alarms = tokio::spawn(publish_alarms(session.clone(), key(Topic::Alarm), alarm_rx));
    let updates = tokio::spawn(model_updates(UpdateContext {
        session: session.clone(),
        bundle_key: key(Topic::ModelBundle),
        ack_key: key(Topic::ModelAck),
        current_key: key(Topic::ModelCurrent),
        trusted,
        compat,
        store,
        current_version: current_version.clone(),
        swap_tx,
        metrics: metrics.clone(),
    }));

    let hot = {
        let source = source::open(
            &config.source,
            &config.robot,
            config.rate_hz,
            &config.inputs.channels(),
            now_ns(),
            hooks.sim.clone(),
        )?;
        let ctx = HotLoop {
            config: config.clone(),
            metrics: metrics.clone(),
            view: hooks.view.clone(),
            stop: stop.clone(),
            chunks: chunk_tx,
            alarms: alarm_tx,
            swaps: swap_rx,
        };
        std::thread::Builder::new()
            .name(format!("score-{}", config.robot))
            .spawn(move || ctx.run(source))?
    };

    let status = tokio::spawn(publish_status(
        session.clone(),
        key(Topic::Status),
        config.clone(),
        metrics.clone(),
        hooks.view.clone(),
    ));

    // Until asked to stop, or the source ends (the hot thread closes the chunk channel, the
    // uplink drains it and returns).
    let mut uplink = uplink;
    let drained = tokio::select! {
        _ = shutdown.wait_for(|s| *s) => None,
        r = &mut uplink => Some(r),
    };
    stop.store(true, Ordering::SeqCst);
    let hot_result = tokio::task::spawn_blocking(move || hot.join()).await;
    if drained.is_none() {
        // The hot thread has flushed its last chunk; give the uplink a moment to send it.
        if tokio::time::timeout(Duration::from_secs(2), &mut uplink)
            .await
            .is_err()
        {
            uplink.abort();
        }
    }
    status.abort();
    updates.abort();
    alarms.abort();
    if let Err(e) = tokio::time::timeout(STEP, session.close()).await {
        tracing::warn!(error = %e, "closing the zenoh session timed out");
    }
    match hot_result {
        Ok(Ok(())) => Ok(()),
        Ok(Err(_)) => Err(anyhow!("the scoring thread panicked")),
        Err(e) => Err(anyhow!("joining the scoring thread: {e}")),
    }
}

/// Everything the scoring thread owns.
struct HotLoop {
    config: AgentConfig,
    metrics: AgentMetrics,
    view: Arc<LiveView>,
    stop: Arc<AtomicBool>,
    chunks: mpsc::UnboundedSender<TorqueChunk>,
    alarms: mpsc::UnboundedSender<AlarmEvent>,
    swaps: std_mpsc::Receiver<LoadedModel>,
}

impl HotLoop {
    fn run(self, mut source: Box<dyn FrameSource>) {
        let stream: u64 = rand::random();
        let mut core = ScoringCore::new(
            self.config.robot.clone(),
            stream,
            self.config.rate_hz.hz_f32(),
            self.config.layout(),
            self.config.window(),
            self.config.alarm,
            self.metrics.clone(),
            self.view.clone(),
        );
        let mut values = Vec::with_capacity(self.config.layout().len());
        let period =
            Duration::from_secs_f64(1.0 / (self.config.rate_hz.hz() as f64 * self.config.speed));
        let started = Instant::now();
        tracing::info!(robot = %self.config.robot, stream, "streaming");
        while !self.stop.load(Ordering::Relaxed) {
            let index = core.frames();
            if self.config.max_frames.is_some_and(|max| index >= max) {
                tracing::info!(frames = index, "frame limit reached");
                break;
            }
            let Some(timestamp) = source.next_frame(&mut values) else {
                tracing::info!("source ended");
                break;
            };
            // Pace to the frame's due time: sources produce as fast as they can.
            let due = started + period.mul_f64(index as f64);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            let outcome = core.push(&values, timestamp, || self.swaps.try_recv().ok());
            if let Some(chunk) = outcome.chunk {
                self.chunks.send(chunk).ok();
            }
            if let Some(alarm) = outcome.alarm {
                self.alarms.send(alarm).ok();
            }
        }
        if let Some(chunk) = core.flush() {
            self.chunks.send(chunk).ok();
        }
    }
}

/// Sends chunks while a trainer listens; holds up to `max_frames` frames otherwise (the rules
/// are [`OfflineBuffer`]'s).
async fn uplink(
    session: Session,
    key: String,
    mut rx: mpsc::UnboundedReceiver<TorqueChunk>,
    max_frames: usize,
    metrics: AgentMetrics,
    view: Arc<LiveView>,
) {
    let publisher = match session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Block)
        .reliability(zenoh::qos::Reliability::Reliable)
        .await
    {
        Ok(p) => p,
        Err(e) => {
            tracing::error!(error = %e, "declaring the torque publisher");
            return;
        }
    };
    let mut buffer = OfflineBuffer::new(max_frames as u64, RESEND_GRACE);
    let mut check = tokio::time::interval(LINK_CHECK);
    let mut source_done = false;
    let mut done_at: Option<Instant> = None;
    loop {
        tokio::select! {
            chunk = rx.recv(), if !source_done => match chunk {
                Some(chunk) => match encode(&chunk) {
                    Ok(bytes) => {
                        let dropped = buffer.push(bytes, chunk.frame_count as u64);
                        metrics.frames_dropped.inc_by(dropped);
                    }
                    Err(e) => tracing::error!(error = %e, "a chunk failed validation; not sent"),
                },
                None => source_done = true,
            },
            _ = check.tick() => {
                let now = publisher.matching_status().await.map(|s| s.matching()).unwrap_or(false);
                let change = buffer.set_link(now);
                if change.changed {
                    metrics.zenoh_connected.set(now as i64);
                    metrics.frames_dropped.inc_by(change.dropped_frames);
                    view.connected.store(now, Ordering::Relaxed);
                    if now {
                        tracing::info!(buffered = buffer.pending_frames(), resent = change.requeued_chunks, "trainer reachable");
                    } else {
                        tracing::warn!("no trainer subscribed (router down?): buffering frames");
                    }
                }
            }
        }
        while let Some(bytes) = buffer.next_to_send() {
            if let Err(e) = publisher.put(bytes.to_vec()).await {
                tracing::warn!(error = %e, "put failed; keeping the chunk");
                break;
            }
            if let Some(sent) = buffer.sent(Instant::now()) {
                if sent.resend {
                    metrics.frames_resent.inc_by(sent.frames);
                } else {
                    metrics.frames_published.inc_by(sent.frames);
                }
            }
        }
        metrics.frames_buffered.set(buffer.pending_frames() as i64);
        view.frames_buffered
            .store(buffer.pending_frames(), Ordering::Relaxed);
        if source_done {
            let waited = *done_at.get_or_insert_with(Instant::now);
            if buffer.is_empty() {
                return;
            }
            if waited.elapsed() > FINAL_DRAIN {
                tracing::warn!(
                    frames = buffer.pending_frames(),
                    "source ended; no trainer reachable, frames still buffered"
                );
                return;
            }
        }
    }
}

async fn publish_alarms(
    session: Session,
    key: String,
    mut rx: mpsc::UnboundedReceiver<AlarmEvent>,
) {
    let publisher = match session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .reliability(zenoh::qos::Reliability::Reliable)
        .express(true)
        .priority(Priority::InteractiveHigh)
        .await
    {
        Ok(p) => p,
        Err(e) => {
            tracing::error!(error = %e, "declaring the alarm publisher");
            return;
        }
    };
    while let Some(event) = rx.recv().await {
        match encode(&event) {
            Ok(bytes) => {
                if let Err(e) = publisher.put(bytes).await {
                    tracing::warn!(error = %e, "publishing an alarm");
                }
            }
            Err(e) => tracing::error!(error = %e, "an alarm failed validation"),
        }
    }
}

async fn publish_status(
    session: Session,
    key: String,
    config: AgentConfig,
    metrics: AgentMetrics,
    view: Arc<LiveView>,
) {
    let mut tick = tokio::time::interval(Duration::from_secs_f64(config.status_interval_s));
    loop {
        tick.tick().await;
        let version = view.model_version.load(Ordering::Relaxed);
        let invalid = metrics.frames_invalid_total();
        let status = AgentStatus {
            robot: config.robot.clone(),
            timestamp_ns: now_ns(),
            state: if version == 0 {
                AgentState::Learning
            } else {
                AgentState::Scoring
            },
            model_version: (version > 0).then_some(version),
            windows_scored: metrics.windows_scored.get(),
            alarm_active: view.alarm_active.load(Ordering::Relaxed),
            last_score: view.score().filter(|s| s.is_finite()),
            frames_published: metrics.frames_published.get(),
            frames_invalid: invalid,
            frames_buffered: view.frames_buffered.load(Ordering::Relaxed),
            frames_dropped: metrics.frames_dropped.get(),
            agent_version: env!("CARGO_PKG_VERSION").into(),
        };
        if let Ok(bytes) = encode(&status) {
            if let Err(e) = session.put(&key, bytes).await {
                tracing::debug!(error = %e, "publishing status");
            }
        }
    }
}

struct UpdateContext {
    session: Session,
    bundle_key: String,
    ack_key: String,
    current_key: String,
    trusted: TrustedKeys,
    compat: Compatibility,
    store: ModelStore,
    current_version: Arc<AtomicU64>,
    swap_tx: std_mpsc::Sender<LoadedModel>,
    metrics: AgentMetrics,
}

impl UpdateContext {
    /// Verifies, stores and hands over one bundle; returns the ack to send (none for a copy of
    /// the model already in use, e.g. the current-model reply at start-up).
    async fn handle(&self, bytes: Vec<u8>) -> Option<ModelAck> {
        let current = self.current_version.load(Ordering::SeqCst);
        let trusted = self.trusted.clone();
        let compat = self.compat.clone();
        let store = self.store.clone();
        let min = Some(current + 1);
        let outcome = tokio::task::spawn_blocking(move || {
            let model = update::load(&bytes, &trusted, &compat, min)?;
            store.save(&bytes).map_err(|e| Rejection {
                version: model.version,
                reason: RejectReason::Persist,
                detail: e.to_string(),
            })?;
            Ok::<_, Rejection>(model)
        })
        .await;
        let (version, verdict, label) = match outcome {
            Ok(Ok(model)) => {
                let version = model.version;
                self.current_version.store(version, Ordering::SeqCst);
                self.swap_tx.send(model).ok();
                tracing::info!(version, "model accepted");
                (version, AckVerdict::Accepted, "accepted")
            }
            Ok(Err(r)) if r.reason == RejectReason::StaleVersion && r.version == current => {
                return None; // the model in use, seen again
            }
            Ok(Err(r)) => {
                tracing::warn!(error = %r, "model rejected; the previous model keeps scoring");
                let mut detail = r.detail.clone();
                detail.truncate(sentinel_protocol::agent_to_trainer::MAX_TEXT_LEN);
                (
                    r.version,
                    AckVerdict::Rejected {
                        reason: r.reason,
                        detail,
                    },
                    r.reason.as_str(),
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

    async fn ack(&self, ack: ModelAck) {
        match encode(&ack) {
            Ok(bytes) => {
                if let Err(e) = self
                    .session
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
}

async fn model_updates(ctx: UpdateContext) {
    let subscriber = match ctx.session.declare_subscriber(&ctx.bundle_key).await {
        Ok(s) => s,
        Err(e) => {
            tracing::error!(error = %e, "subscribing to model bundles");
            return;
        }
    };
    // A trainer that published while this agent was away answers with its current model.
    match ctx
        .session
        .get(&ctx.current_key)
        .timeout(Duration::from_secs(3))
        .await
    {
        Ok(replies) => {
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    if let Some(ack) = ctx.handle(sample.payload().to_bytes().into_owned()).await {
                        ctx.ack(ack).await;
                    }
                }
            }
        }
        Err(e) => tracing::debug!(error = %e, "asking for the current model"),
    }
    while let Ok(sample) = subscriber.recv_async().await {
        if let Some(ack) = ctx.handle(sample.payload().to_bytes().into_owned()).await {
            ctx.ack(ack).await;
        }
    }
}
