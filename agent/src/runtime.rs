//! The running agent: a hot scoring thread plus Zenoh tasks.
//!
//! ```text
//! source ─► validate ─► window ─► score ─► hysteresis ─► alarm task ─► zenoh (express)
//!              │                    ▲
//!              └─► chunker ─► uplink task (offline buffer) ─► zenoh torque key
//!                                   │
//! zenoh bundle key ─► update task (verify, lay out, persist) ─┘ swap between two windows
//! ```
//! The hot thread never waits on the network: it starts before any network exists (with the
//! stored model, if there is one), hands chunks and alarms to tasks over channels and picks up
//! a new scorer with a non-blocking receive before each window, so a model swap happens
//! between two windows and no window is missed or scored twice. What the thread does per frame
//! is [`ScoringCore`]'s, what the network tasks do is `link`'s (the session is opened
//! there, in the background, for as long as it takes): this module only wires them together.

use sentinel_protocol::clock::unix_now_ns;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc as std_mpsc, Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;
use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::{AlarmEvent, TorqueChunk, TrustedKeys};
use sentinel_telemetry::{MetricsServer, SharedRegistry};
use tokio::sync::{mpsc, watch};
use zenoh::Session;

use crate::candidate::{self, CandidateChange, CandidateUpdates, ShadowNote};
use crate::config::{AgentConfig, SourceConfig};
use crate::link::{self, Updates};
use crate::live::LiveView;
use crate::metrics::AgentMetrics;
use crate::model_store::ModelStore;
use crate::scoring::ScoringCore;
use crate::source::{self, FrameSource, Next, Ros2Metrics, SimControl, SourceContext};
use crate::spill::Spill;
use crate::update::{self, Compatibility, LoadedModel};
use crate::uplink::{self, Holding, UplinkKeys};

/// Bound on closing the Zenoh session at shutdown.
const CLOSE_TIMEOUT: Duration = Duration::from_secs(10);
/// Where, inside the model directory, chunks wait on disk for the trainer's acknowledgement.
pub const SPILL_DIR: &str = "outbox";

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
    let compat = compatibility(&config);
    let joints = compat.joints.clone();
    let store = ModelStore::open(&config.model_dir)?;

    let mut registry = Registry::default();
    let metrics = AgentMetrics::register(&mut registry, &config.robot);
    let ros2_metrics = matches!(config.source, SourceConfig::Ros2(_))
        .then(|| Ros2Metrics::register(&mut registry, &config.robot));
    let _server = serve_metrics(&config, Arc::new(Mutex::new(registry)), &hooks.view).await?;

    // The last good model, if any: the agent resumes scoring before it reaches anyone.
    let current_version = Arc::new(AtomicU64::new(0));
    let (swap_tx, swap_rx) = std_mpsc::channel::<LoadedModel>();
    let version_floor = resume_stored_model(&store, &trusted, &compat, &current_version, &swap_tx)?;

    let zenoh_config = config.zenoh.to_config()?;
    let key = |topic| robot_key(&config.fleet, &config.robot, topic);
    let stop = Arc::new(AtomicBool::new(false));
    let (chunk_tx, chunk_rx) = mpsc::unbounded_channel::<TorqueChunk>();
    let (alarm_tx, alarm_rx) = mpsc::unbounded_channel::<AlarmEvent>();
    let (candidate_tx, candidate_rx) = std_mpsc::channel::<CandidateChange>();
    let (note_tx, note_rx) = mpsc::channel::<ShadowNote>(candidate::NOTE_QUEUE);

    // Scoring first: the hot thread runs from here on, whatever the network does.
    let opened = source::open(
        &config.source,
        &SourceContext {
            robot: &config.robot,
            rate: config.rate_hz,
            inputs: &config.inputs.channels(),
            start_ns: unix_now_ns(),
            control: hooks.sim.clone(),
            ros2: ros2_metrics.clone().map(|m| (m, hooks.view.clone())),
        },
    )?;
    let ros2_task = opened.feed;
    let hot = {
        let source = opened.frames;
        let ctx = HotLoop {
            joints,
            stamp_to_score: ros2_metrics.map(|m| m.stamp_to_score),
            config: config.clone(),
            metrics: metrics.clone(),
            view: hooks.view.clone(),
            stop: stop.clone(),
            chunks: chunk_tx,
            alarms: alarm_tx,
            swaps: swap_rx,
            candidates: candidate_rx,
            shadow_notes: note_tx,
        };
        std::thread::Builder::new()
            .name(format!("score-{}", config.robot))
            .spawn(move || ctx.run(source))?
    };

    let (session_tx, session_rx) = watch::channel::<Option<Session>>(None);
    let (reachable_tx, reachable_rx) = watch::channel(0u64);
    let network = spawn_links(
        &config,
        &hooks.view,
        &metrics,
        Links {
            zenoh_config,
            session_tx,
            session_rx: session_rx.clone(),
            reachable_rx,
            alarm_rx,
            trusted,
            compat,
            store,
            version_floor,
            current_version,
            swap_tx,
            candidate_tx,
            note_rx,
        },
    );
    let mut uplink = tokio::spawn(uplink::uplink(
        session_rx.clone(),
        UplinkKeys {
            torque: key(Topic::Torque),
            ack: key(Topic::TorqueAck),
        },
        config.robot.clone(),
        chunk_rx,
        Holding {
            max_frames: config.buffer_frames() as u64,
            max_age_ns: (config.buffer_max_age_s * 1e9) as u64,
            spill: open_spill(&config),
        },
        metrics.clone(),
        hooks.view.clone(),
        reachable_tx,
    ));

    // Until asked to stop, or the source ends (the hot thread closes the chunk channel, the
    // uplink drains it and returns).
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
    for task in network.into_iter().chain(ros2_task) {
        task.abort();
    }
    close_session(&session_rx).await;
    match hot_result {
        Ok(Ok(())) => Ok(()),
        Ok(Err(_)) => Err(anyhow!("the scoring thread panicked")),
        Err(e) => Err(anyhow!("joining the scoring thread: {e}")),
    }
}

/// What the network tasks are handed.
struct Links {
    zenoh_config: zenoh::Config,
    session_tx: watch::Sender<Option<Session>>,
    session_rx: watch::Receiver<Option<Session>>,
    reachable_rx: watch::Receiver<u64>,
    alarm_rx: mpsc::UnboundedReceiver<AlarmEvent>,
    trusted: TrustedKeys,
    compat: Compatibility,
    store: ModelStore,
    version_floor: u64,
    current_version: Arc<AtomicU64>,
    swap_tx: std_mpsc::Sender<LoadedModel>,
    candidate_tx: std_mpsc::Sender<CandidateChange>,
    note_rx: mpsc::Receiver<ShadowNote>,
}

/// Starts the network tasks besides the uplink: the session, alarms, model updates,
/// candidates, shadow reports and status.
fn spawn_links(
    config: &AgentConfig,
    view: &Arc<LiveView>,
    metrics: &AgentMetrics,
    l: Links,
) -> [tokio::task::JoinHandle<()>; 6] {
    let key = |topic| robot_key(&config.fleet, &config.robot, topic);
    [
        tokio::spawn(link::keep_session(
            l.zenoh_config,
            key(Topic::Alive),
            l.session_tx,
            metrics.clone(),
        )),
        tokio::spawn(link::publish_alarms(
            l.session_rx.clone(),
            key(Topic::Alarm),
            l.alarm_rx,
            metrics.clone(),
        )),
        tokio::spawn(link::model_updates(
            l.session_rx.clone(),
            Updates {
                bundle_key: key(Topic::ModelBundle),
                ack_key: key(Topic::ModelAck),
                current_key: key(Topic::ModelCurrent),
                trusted: l.trusted.clone(),
                compat: l.compat.clone(),
                store: l.store,
                version_floor: l.version_floor,
                current_version: l.current_version.clone(),
                swap_tx: l.swap_tx,
                metrics: metrics.clone(),
            },
            l.reachable_rx,
        )),
        tokio::spawn(candidate::candidate_updates(
            l.session_rx.clone(),
            CandidateUpdates {
                candidate_key: key(Topic::ModelCandidate),
                ack_key: key(Topic::ModelAck),
                trusted: l.trusted.clone(),
                compat: l.compat,
                current_version: l.current_version.clone(),
                tx: l.candidate_tx,
                metrics: metrics.clone(),
            },
        )),
        tokio::spawn(candidate::publish_shadow(
            l.session_rx.clone(),
            key(Topic::Shadow),
            config.robot.clone(),
            l.note_rx,
            metrics.clone(),
        )),
        tokio::spawn(link::publish_status(
            l.session_rx.clone(),
            key(Topic::Status),
            config.clone(),
            metrics.clone(),
            view.clone(),
        )),
    ]
}

/// The spill directory unacknowledged chunks wait in (none: they are held in memory only).
fn open_spill(config: &AgentConfig) -> Option<Spill> {
    let spill_dir = config.model_dir.join(SPILL_DIR);
    Spill::open(&spill_dir)
        .map_err(|e| tracing::error!(dir = %spill_dir.display(), error = %e, "no spill directory: unacknowledged chunks are held in memory only"))
        .ok()
}

/// Closes the fleet's session, if it was opened, within [`CLOSE_TIMEOUT`].
async fn close_session(session_rx: &watch::Receiver<Option<Session>>) {
    let session = session_rx.borrow().clone();
    if let Some(session) = session {
        if let Err(e) = tokio::time::timeout(CLOSE_TIMEOUT, session.close()).await {
            tracing::warn!(error = %e, "closing the zenoh session timed out");
        }
    }
}

/// What a model must match to run on this agent. A ROS 2 robot's joints: configured, or
/// learnt from its first message by the hot thread.
fn compatibility(config: &AgentConfig) -> Compatibility {
    let joints: Arc<OnceLock<Vec<String>>> = Arc::default();
    if let Some(configured) = config.configured_joints() {
        joints.set(configured.to_vec()).ok();
    }
    Compatibility {
        fleet: config.fleet.clone(),
        robot: config.robot.clone(),
        window: config.window(),
        rate: config.rate_hz,
        channels: config.layout().names(),
        joints,
    }
}

/// Serves `/metrics` where the config says (none: no endpoint), and tells the view its URL.
async fn serve_metrics(
    config: &AgentConfig,
    registry: SharedRegistry,
    view: &LiveView,
) -> anyhow::Result<Option<MetricsServer>> {
    let Some(addr) = config.metrics_addr else {
        return Ok(None);
    };
    let server = MetricsServer::start(addr, registry)
        .await
        .with_context(|| format!("binding the metrics endpoint {addr}"))?;
    *view.metrics_url.lock().unwrap_or_else(|p| p.into_inner()) = Some(server.url());
    Ok(Some(server))
}

/// Hands the stored model, if it still verifies, to the hot thread; returns the version floor:
/// no bundle older than one this agent already ran, stored or sent, is taken again.
fn resume_stored_model(
    store: &ModelStore,
    trusted: &TrustedKeys,
    compat: &Compatibility,
    current_version: &AtomicU64,
    swap_tx: &std_mpsc::Sender<LoadedModel>,
) -> anyhow::Result<u64> {
    let version_floor = store.floor().unwrap_or_else(|e| {
        tracing::error!(error = %e, "version floor unreadable: only the stored model's version holds");
        0
    });
    if let Some(bytes) = store.load()? {
        match update::load(&bytes, trusted, compat, Some(version_floor)) {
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
    Ok(version_floor)
}

/// Everything the scoring thread owns.
struct HotLoop {
    /// Where the robot's joint names go once the source knows them (the update task reads them).
    joints: Arc<OnceLock<Vec<String>>>,
    /// A live ROS 2 source's stamp-to-score delay.
    stamp_to_score: Option<Histogram>,
    config: AgentConfig,
    metrics: AgentMetrics,
    view: Arc<LiveView>,
    stop: Arc<AtomicBool>,
    chunks: mpsc::UnboundedSender<TorqueChunk>,
    alarms: mpsc::UnboundedSender<AlarmEvent>,
    swaps: std_mpsc::Receiver<LoadedModel>,
    candidates: std_mpsc::Receiver<CandidateChange>,
    shadow_notes: mpsc::Sender<ShadowNote>,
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
        let live = source.is_live();
        let mut joints_named = false;
        tracing::info!(robot = %self.config.robot, stream, live, "streaming");
        while !self.stop.load(Ordering::Relaxed) {
            let index = core.frames();
            if self.config.max_frames.is_some_and(|max| index >= max) {
                tracing::info!(frames = index, "frame limit reached");
                break;
            }
            let (timestamp, missing_before) = match source.next_frame(&mut values) {
                Next::Frame {
                    timestamp_ns,
                    missing_before,
                } => (timestamp_ns, missing_before),
                Next::Idle => continue,
                Next::Ended => {
                    tracing::info!("source ended");
                    break;
                }
            };
            if !joints_named {
                if let Some(joints) = source.joints() {
                    joints_named = true;
                    self.joints.set(joints.to_vec()).ok();
                    if let Some(chunk) = core.name_joints(joints) {
                        self.chunks.send(chunk).ok();
                    }
                }
            }
            core.skip(missing_before);
            if !live {
                // Pace to the frame's due time: replays produce as fast as they can.
                let due = started + period.mul_f64(core.frames() as f64);
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
            // Between two frames: a candidate put in shadow or dropped never splits a window.
            while let Ok(change) = self.candidates.try_recv() {
                match change {
                    // The same candidate sent again (after a reconnect) keeps its tally.
                    CandidateChange::Load(model)
                        if core
                            .candidate()
                            .is_some_and(|c| c.version() == model.version) => {}
                    CandidateChange::Load(model) => core.set_candidate(Some(*model)),
                    CandidateChange::Drop { version } => {
                        if core.candidate().is_some_and(|c| c.version() <= version) {
                            core.set_candidate(None);
                        }
                    }
                }
            }
            let outcome = core.push(&values, timestamp, || self.swaps.try_recv().ok());
            if let (Some(window), Some(candidate)) = (outcome.shadow, core.candidate()) {
                let note = ShadowNote {
                    window,
                    counts: candidate.tally(),
                };
                if self.shadow_notes.try_send(note).is_err() {
                    self.metrics.shadow_report("dropped").inc();
                }
            }
            if let (Some(delay), Some(window)) = (&self.stamp_to_score, &outcome.scored) {
                delay.observe(unix_now_ns().saturating_sub(window.end_ns) as f64 / 1e9);
            }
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
