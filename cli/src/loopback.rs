//! `sentinel loopback`: the wire, end to end, on this machine.
//!
//! An in-process Zenoh router on 127.0.0.1 (port picked by the OS), N publishing "robots" and one
//! monitoring client, all real Zenoh sessions with scouting off. Each robot declares its
//! liveliness token and streams stride-sized torque chunks in real time; the monitor decodes
//! every chunk strictly and reports what arrived. The frames are synthetic sine waves, not
//! physics: the simulator issue brings real arms, the fleet issue the real agents.

use sentinel_protocol::clock::unix_now_ns;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_net::config::{client_config, router_config, LOOPBACK_ANY_PORT};
use sentinel_net::session::{bound_loopback_endpoint, wait_for_subscriber};
use sentinel_protocol::keys::{fleet_wildcard, parse_key, robot_key, Topic};
use sentinel_protocol::{decode, encode, ChannelLayout, FleetId, InputSet, RobotId, TorqueChunk};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

/// Options of `sentinel loopback`.
#[derive(clap::Args, Debug)]
pub struct LoopbackArgs {
    /// Number of publishing robots, one Zenoh client session each.
    #[arg(long, default_value_t = 4)]
    robots: usize,
    /// How long the robots stream, in seconds.
    #[arg(long, default_value_t = 5.0)]
    duration_s: f64,
    /// Frame rate of each robot, in Hz.
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f32,
    /// Frames per chunk: agents send one window stride (50 frames at 100 Hz) per chunk.
    #[arg(long, default_value_t = 50)]
    chunk_frames: u32,
    /// Fleet name used in the key expressions.
    #[arg(long, default_value = "demo")]
    fleet: FleetId,
    /// Channels per frame: the torques alone, or with the kinematics context an agent sends
    /// by default.
    #[arg(long, value_enum, default_value_t = InputSet::default())]
    inputs: InputSet,
}

/// Timeout for each setup step (open, declare, first match).
const STEP: Duration = Duration::from_secs(10);

/// After the robots stop, how long the monitor waits for chunks still in flight.
const DRAIN: Duration = Duration::from_secs(2);

/// Awaits one zenoh step (open, declare, close) under the [`STEP`] timeout.
async fn step<T, F>(what: &str, fut: F) -> anyhow::Result<T>
where
    F: std::future::IntoFuture<Output = zenoh::Result<T>>,
{
    tokio::time::timeout(STEP, fut.into_future())
        .await
        .map_err(|_| anyhow!("{what} did not finish within {STEP:?}"))?
        .map_err(|e| anyhow!("{what}: {e}"))
}

pub fn run(args: LoopbackArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.robots > 0, "--robots must be at least 1");
    anyhow::ensure!(
        args.rate_hz.is_finite() && args.rate_hz > 0.0,
        "--rate-hz must be above 0"
    );
    anyhow::ensure!(args.chunk_frames > 0, "--chunk-frames must be at least 1");
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(run_async(args))
}

/// What one robot sent.
struct Sent {
    robot: RobotId,
    chunks: u64,
    payload_bytes: u64,
}

/// What the monitor saw of one robot.
#[derive(Default)]
struct Seen {
    chunks: u64,
    frames: u64,
    next_seq: u64,
    gaps: u64,
    latencies_ms: Vec<f64>,
}

async fn robot_task(
    endpoint: String,
    fleet: FleetId,
    index: usize,
    args: (f32, u32, Duration, InputSet),
) -> anyhow::Result<Sent> {
    let (rate_hz, chunk_frames, duration, inputs) = args;
    let layout = ChannelLayout::Set(inputs);
    let robot = sentinel_sim::fleet::robot_name(index);
    let session = step(
        "robot session open",
        zenoh::open(client_config(&[endpoint])?),
    )
    .await?;
    let token = step(
        "liveliness token",
        session
            .liveliness()
            .declare_token(robot_key(&fleet, &robot, Topic::Alive)),
    )
    .await?;
    let publisher = step(
        "publisher",
        session
            .declare_publisher(robot_key(&fleet, &robot, Topic::Torque))
            .congestion_control(CongestionControl::Block),
    )
    .await?;
    wait_for_subscriber(&publisher, STEP).await?;

    let mut rng = StdRng::seed_from_u64(index as u64);
    let phase: Vec<f32> = (0..layout.len())
        .map(|_| rng.gen_range(0.0..std::f32::consts::TAU))
        .collect();
    let chunk_period = Duration::from_secs_f64(chunk_frames as f64 / rate_hz as f64);
    let mut ticker = tokio::time::interval(chunk_period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let stream = rng.gen();
    let start_ns = unix_now_ns();
    let started = Instant::now();
    let mut sent = Sent {
        robot: robot.clone(),
        chunks: 0,
        payload_bytes: 0,
    };
    ticker.tick().await; // the first tick is immediate: a chunk needs its frames first
    while started.elapsed() < duration {
        ticker.tick().await;
        let first_frame = sent.chunks * chunk_frames as u64;
        let frames = (0..chunk_frames as u64)
            .flat_map(|f| {
                let t = (first_frame + f) as f32 / rate_hz;
                let noise: f32 = rng.gen_range(-0.05..0.05);
                phase
                    .iter()
                    .enumerate()
                    .map(move |(c, p)| 10.0 * (0.5 * t + p).sin() + c as f32 + noise)
                    .collect::<Vec<_>>()
            })
            .collect();
        let chunk = TorqueChunk {
            robot: robot.clone(),
            stream,
            seq: sent.chunks,
            oldest_unacked_seq: sent.chunks,
            first_frame,
            timestamp_ns: start_ns + (first_frame as f64 * 1e9 / rate_hz as f64) as u64,
            sample_rate_hz: rate_hz,
            channels: layout.clone(),
            frame_count: chunk_frames,
            frames,
        };
        let payload = encode(&chunk)?;
        sent.payload_bytes += payload.len() as u64;
        publisher.put(payload).await.map_err(|e| anyhow!("{e}"))?;
        sent.chunks += 1;
    }
    step("token undeclare", token.undeclare()).await?;
    step("session close", session.close()).await?;
    Ok(sent)
}

async fn run_async(args: LoopbackArgs) -> anyhow::Result<()> {
    let router = step(
        "router open",
        zenoh::open(router_config(&[LOOPBACK_ANY_PORT.to_owned()])?),
    )
    .await?;
    let endpoint = bound_loopback_endpoint(&router)
        .await
        .context("router reported no loopback locator")?;
    tracing::info!(%endpoint, "in-process zenoh router listening (scouting off)");

    let monitor = step(
        "monitor open",
        zenoh::open(client_config(std::slice::from_ref(&endpoint))?),
    )
    .await?;
    let torque = step(
        "torque subscriber",
        monitor.declare_subscriber(fleet_wildcard(&args.fleet, Topic::Torque)),
    )
    .await?;
    let alive = step(
        "liveliness subscriber",
        monitor
            .liveliness()
            .declare_subscriber(fleet_wildcard(&args.fleet, Topic::Alive))
            .history(true),
    )
    .await?;

    let duration = Duration::from_secs_f64(args.duration_s.max(0.0));
    let robots: Vec<_> = (0..args.robots)
        .map(|i| {
            tokio::spawn(robot_task(
                endpoint.clone(),
                args.fleet.clone(),
                i,
                (args.rate_hz, args.chunk_frames, duration, args.inputs),
            ))
        })
        .collect();
    eprintln!(
        "streaming {} robots x {} Hz for {:.1} s through {endpoint} ...",
        args.robots, args.rate_hz, args.duration_s
    );

    let mut seen: BTreeMap<RobotId, Seen> = BTreeMap::new();
    let mut rejected = 0u64;
    let (mut appeared, mut vanished) = (0usize, 0usize);
    let chunk_s = args.chunk_frames as f64 / args.rate_hz as f64;
    let mut robots_done = futures_join(robots);
    let mut sent: Option<Vec<Sent>> = None;
    let mut drain_deadline: Option<tokio::time::Instant> = None;
    loop {
        let expected: u64 = sent
            .as_ref()
            .map_or(u64::MAX, |s| s.iter().map(|s| s.chunks).sum());
        let received: u64 = seen.values().map(|s| s.chunks).sum::<u64>() + rejected;
        if received >= expected && vanished >= args.robots {
            break;
        }
        let deadline = drain_deadline
            .unwrap_or_else(|| tokio::time::Instant::now() + Duration::from_secs(3600));
        tokio::select! {
            done = &mut robots_done, if sent.is_none() => {
                sent = Some(done?);
                drain_deadline = Some(tokio::time::Instant::now() + DRAIN);
            }
            sample = torque.recv_async() => {
                let sample = sample.map_err(|e| anyhow!("{e}"))?;
                note_sample(&sample, &mut seen, &mut rejected, chunk_s);
            }
            token = alive.recv_async() => {
                match token.map_err(|e| anyhow!("{e}"))?.kind() {
                    SampleKind::Put => appeared += 1,
                    SampleKind::Delete => vanished += 1,
                }
            }
            _ = tokio::time::sleep_until(deadline) => break,
            _ = tokio::signal::ctrl_c() => {
                eprintln!("interrupted");
                break;
            }
        }
    }

    report(
        &args,
        sent.as_deref().unwrap_or(&[]),
        &seen,
        rejected,
        appeared,
        vanished,
    );
    step("monitor close", monitor.close()).await?;
    step("router close", router.close()).await?;
    let lost: u64 = sent
        .as_deref()
        .unwrap_or(&[])
        .iter()
        .map(|s| {
            s.chunks
                .saturating_sub(seen.get(&s.robot).map_or(0, |x| x.chunks))
        })
        .sum();
    anyhow::ensure!(
        lost == 0 && rejected == 0,
        "{lost} chunks lost, {rejected} rejected"
    );
    Ok(())
}

/// Counts one received sample: its robot's chunks, frames, sequence gaps and latency, or a
/// rejection (a payload that does not decode, or names another robot than its key).
fn note_sample(
    sample: &zenoh::sample::Sample,
    seen: &mut BTreeMap<RobotId, Seen>,
    rejected: &mut u64,
    chunk_s: f64,
) {
    let received_ns = unix_now_ns();
    match decode::<TorqueChunk>(&sample.payload().to_bytes()) {
        Ok(chunk) => {
            let key_robot = parse_key(sample.key_expr().as_str()).map(|k| k.robot).ok();
            if key_robot.as_ref() != Some(&chunk.robot) {
                *rejected += 1;
                tracing::warn!(key = %sample.key_expr(), "chunk robot does not match its key");
                return;
            }
            let s = seen.entry(chunk.robot.clone()).or_default();
            if chunk.seq != s.next_seq {
                s.gaps += 1;
            }
            s.next_seq = chunk.seq + 1;
            s.chunks += 1;
            s.frames += chunk.frame_count as u64;
            let complete_ns = chunk.timestamp_ns as f64 + chunk_s * 1e9;
            s.latencies_ms
                .push(((received_ns as f64 - complete_ns) / 1e6).max(0.0));
        }
        Err(err) => {
            *rejected += 1;
            tracing::warn!(reason = err.reason(), %err, "chunk rejected");
        }
    }
}

/// Joins all robot tasks into one future (a tiny stand-in for `futures::join_all`, which would
/// be a new dependency for one call).
fn futures_join(
    handles: Vec<tokio::task::JoinHandle<anyhow::Result<Sent>>>,
) -> std::pin::Pin<Box<dyn std::future::Future<Output = anyhow::Result<Vec<Sent>>> + Send>> {
    Box::pin(async move {
        let mut out = Vec::with_capacity(handles.len());
        for h in handles {
            out.push(h.await.context("robot task panicked")??);
        }
        Ok(out)
    })
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn report(
    args: &LoopbackArgs,
    sent: &[Sent],
    seen: &BTreeMap<RobotId, Seen>,
    rejected: u64,
    appeared: usize,
    vanished: usize,
) {
    let width = args.inputs.channels().width();
    let raw_frame_bytes = (width * 4) as f64;
    println!(
        "{:<8} {:>7} {:>9} {:>8} {:>5} {:>5} {:>9} {:>9} {:>11}",
        "robot", "sent", "received", "frames", "lost", "gaps", "p50 ms", "p99 ms", "B/frame"
    );
    for s in sent {
        let empty = Seen::default();
        let got = seen.get(&s.robot).unwrap_or(&empty);
        let mut lat = got.latencies_ms.clone();
        lat.sort_by(f64::total_cmp);
        let frames_sent = s.chunks * args.chunk_frames as u64;
        println!(
            "{:<8} {:>7} {:>9} {:>8} {:>5} {:>5} {:>9.2} {:>9.2} {:>6.1} ({:+.1}%)",
            s.robot.as_str(),
            s.chunks,
            got.chunks,
            got.frames,
            s.chunks.saturating_sub(got.chunks),
            got.gaps,
            percentile(&lat, 0.5),
            percentile(&lat, 0.99),
            s.payload_bytes as f64 / frames_sent.max(1) as f64,
            100.0 * (s.payload_bytes as f64 / frames_sent.max(1) as f64 / raw_frame_bytes - 1.0),
        );
    }
    println!(
        "liveliness: {appeared} tokens appeared, {vanished} vanished; {rejected} chunks rejected by the decoder"
    );
    let per_frame = sent.iter().map(|s| s.payload_bytes).sum::<u64>() as f64
        / sent
            .iter()
            .map(|s| s.chunks * args.chunk_frames as u64)
            .sum::<u64>()
            .max(1) as f64;
    println!(
        "B/frame is the encoded payload per frame against the raw {raw_frame_bytes} B ({width} x f32, {}); \
         {:.2} kB/s per robot at {} Hz; latency is from the chunk's last frame to its decoding at the monitor.",
        args.inputs,
        per_frame * f64::from(args.rate_hz) / 1e3,
        args.rate_hz
    );
}
