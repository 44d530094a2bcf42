//! `sentinel-agent`: runs on a robot, scores every window of its joint torques, raises alarms,
//! streams the data to the trainer and hot-swaps signed models.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Parser;
use sentinel_agent::config::Ros2Source;
use sentinel_agent::{AgentConfig, AgentHooks, SourceConfig};
use sentinel_net::ZenohFlags;
use sentinel_protocol::{FleetId, InputSet, Rate, RobotId};
use sentinel_ros2::KeyLayout;
use sentinel_telemetry::allocator;

/// The Sentinel agent: reads the robot's joint torques (12 sensors, or a ROS 2 robot's JointState
/// efforts with its joint positions and velocities), cuts sliding windows, scores each
/// with the robot's signed Sparse MAF-AAE model, raises alarms with hysteresis, publishes the
/// data over Zenoh for retraining and serves Prometheus metrics. Settings come from a TOML
/// file (--config) and the flags below, which override it.
#[derive(Parser, Debug)]
#[command(name = "sentinel-agent", version)]
struct Args {
    /// TOML config file (see deploy/agent.toml); every key is optional.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Fleet name.
    #[arg(long)]
    fleet: Option<FleetId>,
    /// This robot's id.
    #[arg(long)]
    robot: Option<RobotId>,
    #[command(flatten)]
    zenoh: ZenohFlags,
    /// Data source (replays need --source-path).
    #[arg(long, value_enum)]
    source: Option<SourceKind>,
    /// File replayed by the parquet or mcap source.
    #[arg(long, value_name = "FILE")]
    source_path: Option<PathBuf>,
    /// ROS 2 (live, or a rosbag2 MCAP replay): the JointState topic, e.g. /joint_states.
    #[arg(long, value_name = "TOPIC")]
    topic: Option<String>,
    /// ROS 2: the robot's joint names in axis order, comma-separated (default: the first
    /// message's order, written to the log).
    #[arg(long, value_name = "NAMES", value_delimiter = ',')]
    joints: Option<Vec<String>>,
    /// ROS 2 live: the robot's Zenoh router (rmw_zenoh's, or a zenoh-bridge-ros2dds),
    /// e.g. tcp/127.0.0.1:7447 (repeat for several).
    #[arg(long, value_name = "ENDPOINT")]
    ros2_connect: Vec<String>,
    /// ROS 2 live: how the robot's topics are keyed on Zenoh.
    #[arg(long, value_enum)]
    ros2_layout: Option<Ros2Layout>,
    /// ROS 2 live: ROS_DOMAIN_ID (rmw_zenoh).
    #[arg(long, value_name = "ID")]
    ros2_domain: Option<u32>,
    /// ROS 2 live: the robot's ROS namespace, e.g. /arm7.
    #[arg(long, value_name = "NS")]
    ros2_namespace: Option<String>,
    /// ROS 2 live: the zenoh-bridge-ros2dds's own namespace, if it runs with one.
    #[arg(long, value_name = "NS")]
    ros2_bridge_namespace: Option<String>,
    /// Seed of the simulated robot.
    #[arg(long)]
    seed: Option<u64>,
    /// Frame rate to score at, Hz.
    #[arg(long, value_enum)]
    rate: Option<Rate>,
    /// The channels the source delivers and the agent publishes.
    #[arg(long, value_name = "SET")]
    inputs: Option<InputSet>,
    /// Replay speed relative to real time.
    #[arg(long)]
    speed: Option<f64>,
    /// Windows above the threshold that raise an alarm.
    #[arg(long)]
    raise_after: Option<u32>,
    /// Windows below the threshold that clear it.
    #[arg(long)]
    clear_after: Option<u32>,
    /// Address of the /metrics endpoint, e.g. 127.0.0.1:9101.
    #[arg(long)]
    metrics_addr: Option<SocketAddr>,
    /// Serve no /metrics endpoint.
    #[arg(long, conflicts_with = "metrics_addr")]
    no_metrics: bool,
    /// Directory of the model store.
    #[arg(long, value_name = "DIR")]
    model_dir: Option<PathBuf>,
    /// Hex public key of a trusted trainer (repeat for several; adds to the file's list).
    #[arg(long = "trust", value_name = "HEX")]
    trust: Vec<String>,
    /// Minutes of frames kept while no trainer is reachable.
    #[arg(long)]
    buffer_minutes: Option<f64>,
    /// Simulator: run an anomaly every N cycles (collisions and weight faults in turn).
    #[arg(long, value_name = "N")]
    anomaly_every: Option<u64>,
    /// Stop after this many frames.
    #[arg(long)]
    max_frames: Option<u64>,
    /// Run this agent's clock this many seconds off the host's (negative: behind), as a robot
    /// without time sync would: for tests and the soak's clock fault. The host's clock is not
    /// touched.
    #[arg(
        long,
        value_name = "SECONDS",
        allow_hyphen_values = true,
        default_value_t = 0.0
    )]
    clock_offset_s: f64,
}

/// The `--source` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum SourceKind {
    /// The embedded simulator (an endless stream of pick-and-place cycles).
    Sim,
    /// Replay a voraus-AD-format parquet file.
    Parquet,
    /// Replay an MCAP recording: Sentinel's (`sentinel sim --record-s`) or a rosbag2 one
    /// with a sensor_msgs/msg/JointState topic (--topic).
    Mcap,
    /// A live ROS 2 robot's sensor_msgs/msg/JointState over Zenoh (--ros2-* flags).
    Ros2,
}

/// The `--ros2-layout` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Ros2Layout {
    /// rmw_zenoh: <domain>/<namespace>/<topic>/sensor_msgs::msg::dds_::JointState_/<hash>.
    RmwZenoh,
    /// zenoh-bridge-ros2dds: the topic without its leading slash.
    Bridge,
}

fn config(args: Args) -> anyhow::Result<AgentConfig> {
    let mut c = match &args.config {
        Some(path) => AgentConfig::from_file(path)?,
        None => AgentConfig::default(),
    };
    if let Some(v) = args.fleet {
        c.fleet = v;
    }
    if let Some(v) = args.robot {
        c.robot = v;
    }
    args.zenoh.apply(&mut c.zenoh);
    match args.source {
        Some(SourceKind::Sim) => {
            c.source = SourceConfig::Sim {
                seed: args.seed.unwrap_or(1),
                wear_hours: 0.0,
                anomaly_every_cycles: args.anomaly_every,
            }
        }
        Some(SourceKind::Ros2) => {
            let mut ros2 = match &c.source {
                SourceConfig::Ros2(r) => (**r).clone(),
                _ => Ros2Source::default(),
            };
            if !args.ros2_connect.is_empty() {
                ros2.zenoh.connect = args.ros2_connect.clone();
            }
            if let Some(layout) = args.ros2_layout {
                ros2.layout = match layout {
                    Ros2Layout::RmwZenoh => KeyLayout::RmwZenoh,
                    Ros2Layout::Bridge => KeyLayout::Bridge,
                };
            }
            ros2.domain_id = args.ros2_domain.unwrap_or(ros2.domain_id);
            if let Some(v) = args.ros2_namespace.clone() {
                ros2.namespace = v;
            }
            if let Some(v) = args.ros2_bridge_namespace.clone() {
                ros2.bridge_namespace = v;
            }
            if let Some(v) = args.topic.clone() {
                ros2.topic = v;
            }
            if args.joints.is_some() {
                ros2.joints = args.joints.clone();
            }
            c.source = SourceConfig::Ros2(Box::new(ros2));
            // A JointState carries efforts, positions and velocities: nothing else to read.
            c.inputs = args.inputs.unwrap_or(InputSet::JointState);
        }
        Some(kind) => {
            let path = args
                .source_path
                .clone()
                .ok_or_else(|| anyhow::anyhow!("--source {kind:?} needs --source-path"))?;
            c.source = if kind == SourceKind::Parquet {
                SourceConfig::Parquet { path }
            } else {
                SourceConfig::Mcap {
                    path,
                    topic: args.topic.clone(),
                    joints: args.joints.clone(),
                }
            };
            c.source.resolve_recording();
            if c.reads_joint_states() && args.inputs.is_none() {
                c.inputs = InputSet::JointState;
            }
        }
        None => {
            if let SourceConfig::Sim {
                seed,
                anomaly_every_cycles,
                ..
            } = &mut c.source
            {
                *seed = args.seed.unwrap_or(*seed);
                *anomaly_every_cycles = args.anomaly_every.or(*anomaly_every_cycles);
            }
        }
    }
    if let Some(v) = args.rate {
        c.rate_hz = v;
    }
    if let Some(v) = args.inputs {
        c.inputs = v;
    }
    if let Some(v) = args.speed {
        c.speed = v;
    }
    if let Some(v) = args.raise_after {
        c.alarm.raise_after = v;
    }
    if let Some(v) = args.clear_after {
        c.alarm.clear_after = v;
    }
    if args.no_metrics {
        c.metrics_addr = None;
    } else if let Some(v) = args.metrics_addr {
        c.metrics_addr = Some(v);
    }
    if let Some(v) = args.model_dir {
        c.model_dir = v;
    }
    c.trusted_keys.extend(args.trust);
    if let Some(v) = args.buffer_minutes {
        c.buffer_minutes = v;
    }
    if args.max_frames.is_some() {
        c.max_frames = args.max_frames;
    }
    c.validate()?;
    Ok(c)
}

fn main() -> anyhow::Result<()> {
    let arenas = allocator::bound_arenas(allocator::DEFAULT_ARENAS);
    let args = Args::parse();
    sentinel_telemetry::init_tracing("sentinel_agent=info,sentinel_telemetry=info,zenoh=warn");
    tracing::debug!(?arenas, "malloc arenas");
    let clock_offset_ns = sentinel_agent::config::clock_offset_ns(args.clock_offset_s)?;
    if clock_offset_ns != 0 {
        tracing::warn!(
            offset_s = args.clock_offset_s,
            "this agent's clock runs off the host's (--clock-offset-s)"
        );
        sentinel_protocol::clock::set_process_offset_ns(clock_offset_ns);
    }
    let config = config(args)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let (tx, rx) = tokio::sync::watch::channel(false);
        sentinel_telemetry::stop_on_signal(tx);
        sentinel_agent::run(config, AgentHooks::default(), rx).await
    })
}
