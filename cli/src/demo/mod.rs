//! `sentinel demo`: the whole system on this machine, one command.
//!
//! An in-process Zenoh router on 127.0.0.1, a trainer and N simulated robots, each with its own
//! agent (every one a real Zenoh client session, scouting off). Robots run normal cycles; the
//! trainer trains their first models with the fast preset; agents verify, swap and score; then
//! the demo injects anomalies on some robots and drift on one, which triggers a retrain. A
//! retrain goes to shadow first and is promoted by the trainer's policy; later the demo rolls a
//! deliberately bad change out, whose canary candidate is rejected in shadow
//! ([`shadow`]).

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use sentinel_agent::{AgentConfig, AgentHooks, LiveView, SourceConfig};
use sentinel_net::acl::{router_access_control, FleetIdentities};
use sentinel_net::config::{Mode, LOOPBACK_ANY_PORT};
use sentinel_net::session::bound_loopback_endpoint;
use sentinel_net::ZenohArgs;
use sentinel_protocol::{FleetId, RobotId};
use sentinel_sim::{fleet_robot, FleetRobot};
use sentinel_trainer::{Enrollment, TrainerConfig, TrainingSettings, Triggers};
use tokio::sync::watch;

use crate::pki::{self, Identity};

mod faults;
mod report;
mod shadow;
mod view;

use faults::Injections;
use view::{draw, print_intro, summary};

/// Options of `sentinel demo`.
#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Simulated robots, each with its own agent.
    #[arg(long, default_value_t = 4)]
    robots: usize,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    duration: Option<f64>,
    /// Normal 10 s cycles each robot streams before its first model is trained.
    #[arg(long, default_value_t = 12)]
    first_model_after_cycles: usize,
    /// Epochs of each training (fast preset).
    #[arg(long, default_value_t = 8)]
    epochs: usize,
    /// Seconds of scoring after the last first model before anomalies are injected.
    #[arg(long, default_value_t = 20.0)]
    settle_s: f64,
    /// Port of the trainer's /metrics; agent i serves on this port + i (0: ports picked by the OS).
    #[arg(long, default_value_t = 9100)]
    metrics_port: u16,
    /// Directory for the trainer's stores and registry and the agents' model stores
    /// (default: a fresh directory under the system temp dir).
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Simulated time per wall-clock second (1 = real time; tests use more to get to first
    /// models sooner).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Print log lines instead of the live table.
    #[arg(long)]
    no_view: bool,
    /// Fleet name.
    #[arg(long, default_value = "demo")]
    fleet: FleetId,
    /// Seed of the simulated fleet: robot i is the robot `sentinel sim --seed <SEED>` writes
    /// as its i-th data set.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Run the fleet over plain TCP instead of mutual TLS (by default the demo makes a fleet
    /// CA and a certificate per process in its data directory, and the router admits each
    /// robot to its own keys only, as a deployment does).
    #[arg(long)]
    plain_tcp: bool,
    /// Seconds after every robot scores at which the demo rolls a deliberately bad change out
    /// (a calibration on 3 cycles), canary first: its candidate is rejected in shadow and the
    /// rollout pauses, with no production alarm from it (0: never).
    #[arg(long, default_value_t = 90.0)]
    bad_rollout_after_s: f64,
    /// At the end, measure a fleet-wide model push (every robot's model republished at once)
    /// and write the run's figures (frame loss, push time, CPU per robot) as JSON to this file.
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
}

struct Robot {
    id: RobotId,
    hooks: AgentHooks,
}

/// What the scenario has done so far, for the view.
#[derive(Default)]
struct Scenario {
    events: Vec<String>,
    injected: bool,
}

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.robots >= 1, "--robots must be at least 1");
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(run_async(args))
}

fn metrics_addr(port: u16, offset: usize) -> Option<std::net::SocketAddr> {
    let port = if port == 0 {
        0
    } else {
        port.checked_add(offset as u16)?
    };
    Some(std::net::SocketAddr::from(([127, 0, 0, 1], port)))
}

/// With `--metrics-port 0` agents take OS-picked ports, but the trainer needs a known one (the
/// The demo's data directory (`--data-dir`, or a new one in the temporary directory) and its
/// trainer key file and key (made once, reused by a later run on the same directory).
fn prepare_data_dir(
    args: &DemoArgs,
) -> anyhow::Result<(PathBuf, PathBuf, sentinel_protocol::TrainerKey)> {
    let data_dir = match &args.data_dir {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("sentinel-demo-{}", std::process::id())),
    };
    std::fs::create_dir_all(&data_dir)
        .with_context(|| format!("creating {}", data_dir.display()))?;
    let key_file = data_dir.join("trainer.key");
    let key = if key_file.exists() {
        sentinel_trainer::keyfile::read(&key_file)?
    } else {
        sentinel_trainer::keyfile::generate(&key_file, false)?
    };
    Ok((data_dir, key_file, key))
}

/// Waits up to 15 s for the trainer to stop (told already), logging how it ended.
async fn stop_trainer(
    trainer: tokio::task::JoinHandle<Result<(), sentinel_trainer::ServiceError>>,
) {
    match tokio::time::timeout(Duration::from_secs(15), trainer).await {
        Ok(Ok(Err(e))) => tracing::warn!(error = %e, "the trainer ended with an error"),
        Err(_) => tracing::warn!("the trainer did not stop within 15 s"),
        _ => {}
    }
}

/// How the demo's processes reach its router: its endpoint, and the fleet PKI whose
/// certificates they present (none over plain TCP).
struct Links {
    endpoint: String,
    pki: Option<PathBuf>,
}

impl Links {
    /// The `[zenoh]` options of a process of `identity`.
    fn args_for(&self, identity: Identity) -> ZenohArgs {
        match &self.pki {
            Some(dir) => ZenohArgs {
                connect: vec![self.endpoint.clone()],
                tls: Some(identity.tls_files(dir)),
                ..ZenohArgs::default()
            },
            None => {
                ZenohArgs::plain_loopback(Mode::Client, &[], std::slice::from_ref(&self.endpoint))
            }
        }
    }
}

/// Starts the demo's in-process router: mutual TLS with the fleet's access control (a PKI
/// issued in `data_dir/pki`), or plain TCP with `--plain-tcp`.
async fn start_router(
    args: &DemoArgs,
    data_dir: &std::path::Path,
    fleet_robots: &[RobotId],
) -> anyhow::Result<(zenoh::Session, Links)> {
    let pki_dir = data_dir.join("pki");
    let (router_args, pki_in_use) = if args.plain_tcp {
        let listen = [LOOPBACK_ANY_PORT.to_owned()];
        (ZenohArgs::plain_loopback(Mode::Router, &listen, &[]), None)
    } else {
        pki::issue_fleet(
            &pki_dir,
            &args.fleet,
            fleet_robots,
            time::Duration::days(30),
            time::OffsetDateTime::now_utc(),
        )?;
        let router = ZenohArgs {
            mode: Mode::Router,
            listen: vec!["tls/127.0.0.1:0".into()],
            tls: Some(Identity::Router(Vec::new()).tls_files(&pki_dir)),
            ..ZenohArgs::default()
        };
        (router, Some(&pki_dir))
    };
    let mut router_config = router_args.to_config()?;
    if pki_in_use.is_some() {
        let acl = router_access_control(&FleetIdentities {
            fleet: args.fleet.clone(),
            robots: fleet_robots.to_vec(),
            trainer: Identity::Trainer.common_name(),
            operators: Vec::new(),
        });
        router_config
            .insert_json5("access_control", &acl.to_string())
            .map_err(|e| anyhow!("the generated access control: {e}"))?;
    }
    let router = zenoh::open(router_config)
        .await
        .map_err(|e| anyhow!("starting the router: {e}"))?;
    let endpoint = bound_loopback_endpoint(&router)
        .await
        .ok_or_else(|| anyhow!("the router bound no loopback endpoint"))?;
    let pki = pki_in_use.map(|dir| dir.to_owned());
    Ok((router, Links { endpoint, pki }))
}

/// The demo trainer's settings: the fast preset, the demo's robots enrolled, shadow periods
/// and rollout soaks a demo can wait for.
fn trainer_config(
    args: &DemoArgs,
    zenoh: ZenohArgs,
    data_dir: &std::path::Path,
    key_file: &std::path::Path,
    fleet_robots: &[RobotId],
) -> TrainerConfig {
    TrainerConfig {
        fleet: args.fleet.clone(),
        zenoh,
        data_dir: data_dir.join("trainer"),
        key_file: key_file.to_owned(),
        metrics_addr: metrics_addr(trainer_port(args.metrics_port), 0),
        triggers: Triggers {
            first_model_after_cycles: args.first_model_after_cycles,
            drift_check_s: 15.0,
            drift_bound: 1.0,
            cooldown_s: 60.0,
            ..Triggers::default()
        },
        training: TrainingSettings {
            epochs: args.epochs,
            ..TrainingSettings::fast()
        },
        // Shadow periods a demo can wait for: 100 windows (50 s of a robot at real time) and
        // 30 s of wall time over the speed-up. The fast preset's small calibration sets get a
        // 2 % budget. The catch rule is the product's: a retrain of a robot whose faults
        // production flags must flag half of them too, so the fault-injected robot's drift
        // retrain is rejected while the healthy robots' retrains are promoted.
        shadow: sentinel_trainer::promotion::ShadowPolicy {
            min_windows: 100,
            min_seconds: 30.0 / args.speed.max(1.0),
            max_flagged_on_normal: 0.02,
            ..Default::default()
        },
        rollout: sentinel_trainer::rollout::RolloutSettings {
            soak_s: 30.0 / args.speed.max(1.0),
            ..Default::default()
        },
        // The demo's robots and no other, as a deployed trainer lists its fleet; robots that
        // run faster than real time send that much more.
        enrollment: Enrollment {
            robots: Some(fleet_robots.to_vec()),
            max_bytes_per_s: (Enrollment::default().max_bytes_per_s as f64 * args.speed.max(1.0))
                as u64,
            ..Enrollment::default()
        },
        ..TrainerConfig::default()
    }
}

/// The demo's `i`-th agent (from 1): the simulated robot `sentinel sim --seed <seed>` writes
/// data sets of, connected with its own identity.
fn agent_config(
    args: &DemoArgs,
    i: usize,
    links: &Links,
    data_dir: &std::path::Path,
    key: &sentinel_protocol::TrainerKey,
) -> AgentConfig {
    let FleetRobot { id, seed } = fleet_robot(args.seed, i - 1);
    AgentConfig {
        fleet: args.fleet.clone(),
        robot: id.clone(),
        zenoh: links.args_for(Identity::Robot(id.clone())),
        source: SourceConfig::Sim {
            seed,
            wear_hours: 0.0,
            anomaly_every_cycles: None,
        },
        metrics_addr: metrics_addr(args.metrics_port, i),
        model_dir: data_dir.join("agents").join(id.as_str()),
        trusted_keys: vec![key.public_key().to_string()],
        speed: args.speed,
        ..AgentConfig::default()
    }
}

/// report and the intro print it): take a free port now.
fn trainer_port(port: u16) -> u16 {
    if port != 0 {
        return port;
    }
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_or(0, |a| a.port())
}

async fn run_async(args: DemoArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let (data_dir, key_file, key) = prepare_data_dir(&args)?;
    let fleet_robots: Vec<RobotId> = (1..=args.robots)
        .map(|i| fleet_robot(args.seed, i - 1).id)
        .collect();
    let (router, links) = start_router(&args, &data_dir, &fleet_robots).await?;
    let endpoint = links.endpoint.clone();
    // Agents stop first (they flush their buffers), the trainer after the final count.
    let (stop_tx, stop_rx) = watch::channel(false);
    let (trainer_stop_tx, trainer_stop_rx) = watch::channel(false);

    let trainer_metrics_port = trainer_port(args.metrics_port);
    let trainer_config = trainer_config(
        &args,
        links.args_for(Identity::Trainer),
        &data_dir,
        &key_file,
        &fleet_robots,
    );
    let trainer = tokio::spawn(sentinel_trainer::run(trainer_config, trainer_stop_rx));

    let mut robots = Vec::new();
    let mut agents = tokio::task::JoinSet::new();
    for i in 1..=args.robots {
        let config = agent_config(&args, i, &links, &data_dir, &key);
        let id = config.robot.clone();
        let hooks = AgentHooks::default();
        agents.spawn(sentinel_agent::run(config, hooks.clone(), stop_rx.clone()));
        robots.push(Robot { id, hooks });
    }

    let trainer_url = metrics_addr(trainer_metrics_port, 0)
        .map(|a| format!("http://{a}/metrics"))
        .unwrap_or_default();
    print_intro(&args, &endpoint, &trainer_url, &data_dir);

    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    let mut scenario = Scenario::default();
    let mut all_scoring_at: Option<Instant> = None;
    let mut injections = Injections::new();
    let mut shadow = shadow::ShadowScenario::new(robots.len());
    let deadline = args.duration.map(|d| started + Duration::from_secs_f64(d));
    loop {
        tokio::select! {
            _ = &mut ctrl_c => break,
            _ = tick.tick() => {}
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            break;
        }
        if trainer.is_finished() {
            return Err(anyhow!("the trainer stopped: {:?}", trainer.await));
        }
        let scoring = robots
            .iter()
            .all(|r| r.hooks.view.model_version.load(Ordering::Relaxed) > 0);
        if scoring && all_scoring_at.is_none() {
            all_scoring_at = Some(Instant::now());
            scenario.events.push(format!(
                "{:>5.0} s  every robot scores with its first model",
                started.elapsed().as_secs_f64()
            ));
        }
        if all_scoring_at.is_some_and(|t0| t0.elapsed().as_secs_f64() >= args.settle_s) {
            injections.due(&robots, &mut scenario, started);
        }
        let elapsed = started.elapsed().as_secs_f64();
        let views: Vec<_> = robots.iter().map(|r| (&r.id, &*r.hooks.view)).collect();
        let bad_rollout_due = all_scoring_at.is_some_and(|t0| {
            args.bad_rollout_after_s > 0.0
                && t0.elapsed().as_secs_f64() >= args.settle_s + args.bad_rollout_after_s
        });
        for e in shadow
            .tick(&views, bad_rollout_due, &router, &args.fleet)
            .await
        {
            scenario.events.push(format!("{elapsed:>5.0} s  {e}"));
        }
        if args.no_view {
            for e in scenario.events.drain(..) {
                tracing::info!("{e}");
            }
        } else {
            draw(
                &robots,
                &scenario,
                started,
                &trainer_url,
                args.first_model_after_cycles,
            )?;
        }
    }

    injections.finish(&robots);
    let push = match &args.report {
        Some(_) => measure_push(&router, &args.fleet, &robots).await,
        None => None,
    };
    let cpu = report::thread_cpu_seconds();
    let wall = started.elapsed().as_secs_f64();
    stop_tx.send(true).ok();
    while let Some(r) = agents.join_next().await {
        if let Ok(Err(e)) = r {
            tracing::warn!(error = %e, "an agent ended with an error");
        }
    }
    if let Some(path) = &args.report {
        let views = robots_view(&robots);
        let addr = metrics_addr(trainer_metrics_port, 0);
        let report = report::build(args.plain_tcp, &views, addr, push, cpu, wall).await;
        std::fs::write(path, serde_json::to_vec_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("{}", report::describe(&report));
    }
    let clip_delay_s = report::clip_delay_s(metrics_addr(trainer_metrics_port, 0)).await;
    trainer_stop_tx.send(true).ok();
    stop_trainer(trainer).await;
    router.close().await.ok();
    summary(&robots, started, &injections.tally);
    view::clips_summary(&robots, &data_dir.join("trainer/clips"), clip_delay_s);
    println!("data kept in {}", data_dir.display());
    Ok(())
}

fn robots_view(robots: &[Robot]) -> Vec<(RobotId, Arc<LiveView>)> {
    robots
        .iter()
        .map(|r| (r.id.clone(), r.hooks.view.clone()))
        .collect()
}

/// Republishes the model of every robot that has one at once (a rollback to version 1, which
/// the trainer re-signs as a new version) and times until each of those agents scores with
/// its new version. Returns (robots pushed to, seconds).
async fn measure_push(
    session: &zenoh::Session,
    fleet: &FleetId,
    robots: &[Robot],
) -> Option<(usize, f64)> {
    let targets: Vec<(&Robot, u64)> = robots
        .iter()
        .map(|r| (r, r.hooks.view.model_version.load(Ordering::Relaxed)))
        .filter(|(_, v)| *v > 0)
        .collect();
    if targets.is_empty() {
        tracing::warn!("no robot has a model yet: no push measured");
        return None;
    }
    let started = Instant::now();
    for (r, _) in &targets {
        let key = sentinel_protocol::keys::robot_key(
            fleet,
            &r.id,
            sentinel_protocol::keys::Topic::ModelRollback,
        );
        let request = sentinel_protocol::RollbackRequest {
            robot: r.id.clone(),
            to_version: 1,
        };
        let Ok(payload) = sentinel_protocol::encode(&request) else {
            continue;
        };
        if let Err(e) = session
            .get(&key)
            .payload(payload)
            .timeout(Duration::from_secs(10))
            .await
        {
            tracing::warn!(error = %e, "rollback query");
        }
    }
    let deadline = started + Duration::from_secs(60);
    while Instant::now() < deadline {
        let done = targets
            .iter()
            .all(|(r, b)| r.hooks.view.model_version.load(Ordering::Relaxed) > *b);
        if done {
            return Some((targets.len(), started.elapsed().as_secs_f64()));
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    None
}
