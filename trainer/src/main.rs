//! `sentinel-trainer`: stores every robot's torque data, retrains and calibrates each robot's
//! model, signs it and pushes it to the robot's agent.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::{Parser, Subcommand};
use sentinel_net::{ZenohArgs, ZenohFlags};
use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::{
    decode, encode, ClipCommand, ClipReply, ClipRequest, ControlOutcome, ControlReply, FleetId,
    RetrainRequest, RobotId, RollbackRequest, RolloutCommand, RolloutPlan, RolloutReply,
    RolloutRequest,
};
use sentinel_telemetry::allocator;
use sentinel_trainer::{Backend, TrainerConfig};

/// The Sentinel trainer: subscribes to the fleet's torque chunks, keeps each robot's normal
/// data in rotated MCAP files, trains a Sparse MAF-AAE per robot when enough data is stored,
/// periodically, on drift or on request, signs it with its ed25519 key and publishes it; keeps a
/// registry of versions and acks and can roll back.
#[derive(Parser, Debug)]
#[command(name = "sentinel-trainer", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the service (settings from --config, overridden by flags).
    Run(RunArgs),
    /// Generate a signing key and print its public key (what agents trust).
    Keygen {
        /// Where to write the secret key.
        #[arg(long, default_value = "trainer.key")]
        out: PathBuf,
        /// Replace an existing key file.
        #[arg(long)]
        force: bool,
    },
    /// Ask a running trainer to retrain a robot now.
    Retrain(ControlArgs),
    /// Ask a running trainer to republish an earlier version of a robot's model (as a new
    /// version number, so agents accept it).
    Rollback {
        #[command(flatten)]
        control: ControlArgs,
        /// The version whose weights to republish.
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
        to: u64,
    },
    /// Roll a fleet-wide change (new training settings: a model configuration or a scoring
    /// rule) out cohort by cohort: a canary first, then the shares set with --cohorts. Each
    /// cohort's new models go through shadow; an error (a rejected model, an agent that does not
    /// answer, an alarm-rate jump) pauses the rollout and rolls that cohort back.
    Rollout {
        #[command(subcommand)]
        command: RolloutCli,
    },
    /// A robot's alarm clips (MCAP files a person opens in Foxglove with
    /// dashboards/foxglove-clip-layout.json), from a running trainer over Zenoh; needs an
    /// operator's certificate (robots may not ask).
    Clips {
        #[command(subcommand)]
        command: ClipsCli,
    },
}

#[derive(Subcommand, Debug)]
enum RolloutCli {
    /// Start a rollout (refused while another is running or paused).
    Start {
        /// TOML file of the `[training]` keys the rollout changes (a `[training]` table, or
        /// its keys at the top level), e.g. `error_score = "worst-channel"`; every other key
        /// stays the trainer's. Without it, the fleet is retrained and re-signed by this
        /// trainer as it is (after an upgrade: a new software version's bundle format).
        #[arg(long, value_name = "FILE")]
        training: Option<PathBuf>,
        /// What the change is, for the status and the logs.
        #[arg(long, default_value = "")]
        description: String,
        /// A canary robot (repeat for more); without it, the first --canary-count robots by name.
        #[arg(long = "canary", value_name = "ROBOT")]
        canary: Vec<RobotId>,
        /// How many robots the canary cohort has when no --canary is named.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
        canary_count: u32,
        /// After the canary, the share of the fleet each cohort brings the rollout to, in
        /// percent, increasing, the last 100.
        #[arg(long, value_delimiter = ',', default_value = "50,100")]
        cohorts: Vec<u8>,
        #[command(flatten)]
        connect: ConnectArgs,
    },
    /// Say where the rollout stands, robot by robot.
    Status(ConnectArgs),
    /// Stop starting robots and cohorts (nothing is rolled back).
    Pause(ConnectArgs),
    /// Go on with a paused rollout; its current cohort starts over.
    Resume(ConnectArgs),
    /// Stop the rollout for good and roll back every robot it changed.
    Abort(ConnectArgs),
}

#[derive(clap::Args, Debug)]
struct ConnectArgs {
    /// Fleet name.
    #[arg(long, default_value = "demo")]
    fleet: FleetId,
    #[command(flatten)]
    zenoh: ZenohFlags,
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    /// TOML config file (see deploy/trainer.toml); every key is optional.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Fleet served.
    #[arg(long)]
    fleet: Option<FleetId>,
    #[command(flatten)]
    zenoh: ZenohFlags,
    /// Data directory (stores, registry, bundles).
    #[arg(long, value_name = "DIR")]
    data_dir: Option<PathBuf>,
    /// Signing key file.
    #[arg(long, value_name = "FILE")]
    key: Option<PathBuf>,
    /// Address of /metrics.
    #[arg(long)]
    metrics_addr: Option<SocketAddr>,
    /// Training backend.
    #[arg(long, value_enum)]
    backend: Option<Backend>,
    /// Normal cycles stored before a robot's first model.
    #[arg(long)]
    first_model_after_cycles: Option<usize>,
    /// Epochs per training.
    #[arg(long)]
    epochs: Option<usize>,
    /// Use the fast training preset (the demo's: few epochs, recent cycles only).
    #[arg(long)]
    fast: bool,
    /// Publish retrains to production at once, with no shadow period (`[shadow] enabled =
    /// false`): for test benches; a deployment lets new models shadow first.
    #[arg(long)]
    no_shadow: bool,
}

#[derive(Subcommand, Debug)]
enum ClipsCli {
    /// The robot's clips, oldest first: name, alarm time, model version, size.
    List(ControlArgs),
    /// Fetch one clip (by the name `list` printed) into a file.
    Get {
        #[command(flatten)]
        control: ControlArgs,
        /// The clip's name (`<window_end_ns>-v<version>.mcap`).
        #[arg(long)]
        name: String,
        /// Where to write it [default: the clip's name, in the current directory].
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
}

#[derive(clap::Args, Debug)]
struct ControlArgs {
    /// Fleet name.
    #[arg(long, default_value = "demo")]
    fleet: FleetId,
    /// The robot.
    #[arg(long)]
    robot: RobotId,
    #[command(flatten)]
    zenoh: ZenohFlags,
}

fn run_config(args: RunArgs) -> anyhow::Result<TrainerConfig> {
    let mut c = match &args.config {
        Some(path) => TrainerConfig::from_file(path)?,
        None => TrainerConfig::default(),
    };
    if args.fast {
        // The preset sets the hyper-parameters; what each robot's models read stays the
        // config's.
        c.training = sentinel_trainer::TrainingSettings {
            inputs: c.training.inputs,
            robot_inputs: std::mem::take(&mut c.training.robot_inputs),
            ..sentinel_trainer::TrainingSettings::fast()
        };
    }
    if let Some(v) = args.fleet {
        c.fleet = v;
    }
    args.zenoh.apply(&mut c.zenoh);
    if let Some(v) = args.data_dir {
        c.data_dir = v;
    }
    if let Some(v) = args.key {
        c.key_file = v;
    }
    if let Some(v) = args.metrics_addr {
        c.metrics_addr = Some(v);
    }
    if let Some(v) = args.backend {
        c.backend = v;
    }
    if let Some(v) = args.first_model_after_cycles {
        c.triggers.first_model_after_cycles = v;
    }
    if let Some(v) = args.epochs {
        c.training.epochs = v;
    }
    if args.no_shadow {
        c.shadow.enabled = false;
        for exception in c.shadow.robots.values_mut() {
            exception.enabled = Some(false);
        }
    }
    c.validate()?;
    Ok(c)
}

/// Queries `key` with `payload` through the router the flags name (default
/// `tcp/127.0.0.1:7447`); every answer's bytes, at least one.
async fn query(flags: ZenohFlags, key: &str, payload: Vec<u8>) -> anyhow::Result<Vec<Vec<u8>>> {
    let mut zenoh = ZenohArgs {
        connect: vec!["tcp/127.0.0.1:7447".into()],
        ..ZenohArgs::default()
    };
    flags.apply(&mut zenoh);
    let session = sentinel_net::session::open(zenoh.to_config()?)
        .await
        .map_err(|e| anyhow::anyhow!("opening zenoh: {e}"))?;
    let answers =
        sentinel_net::session::query(&session, key, payload, Duration::from_secs(10)).await;
    sentinel_net::session::close(&session).await;
    Ok(answers?)
}

async fn control(args: ControlArgs, topic: Topic, payload: Vec<u8>) -> anyhow::Result<()> {
    let key = robot_key(&args.fleet, &args.robot, topic);
    let answers = query(args.zenoh, &key, payload).await?;
    let mut refused = false;
    for bytes in answers {
        let reply = decode::<ControlReply>(&bytes)
            .map_err(|e| anyhow::anyhow!("a malformed reply on {key}: {e}"))?;
        println!("{reply}");
        refused |= matches!(reply.outcome, ControlOutcome::Refused { .. });
    }
    anyhow::ensure!(!refused, "the trainer refused the request");
    Ok(())
}

/// The `[training]` settings of a rollout file, checked here so a typo fails before the
/// trainer is asked.
fn rollout_training(path: &std::path::Path) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
    let mut table: toml::Table =
        toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let table = match table.remove("training") {
        Some(toml::Value::Table(training)) if table.is_empty() => training,
        Some(_) => anyhow::bail!(
            "{}: [training] must be the file's only table",
            path.display()
        ),
        None => table,
    };
    // Every key must be a training setting: merged onto the defaults to check names and types.
    let mut check = toml::Table::try_from(sentinel_trainer::TrainingSettings::default())?;
    check.extend(table.clone());
    check
        .try_into::<sentinel_trainer::TrainingSettings>()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(toml::to_string(&table)?)
}

/// Sends one clip request; prints the listing or writes the clip to `out`.
async fn clips(command: ClipsCli) -> anyhow::Result<()> {
    let (args, command, out) = match command {
        ClipsCli::List(args) => (args, ClipCommand::List, None),
        ClipsCli::Get { control, name, out } => {
            let out = out.unwrap_or_else(|| PathBuf::from(&name));
            (control, ClipCommand::Get { name }, Some(out))
        }
    };
    let key = robot_key(&args.fleet, &args.robot, Topic::Clips);
    let payload = encode(&ClipRequest {
        robot: args.robot.clone(),
        command,
    })?;
    let answers = query(args.zenoh, &key, payload).await?;
    let bytes = answers.first().ok_or_else(|| {
        anyhow::anyhow!(
            "no trainer answered on {key} (is it running, and is this an operator's certificate?)"
        )
    })?;
    match decode::<ClipReply>(bytes)
        .map_err(|e| anyhow::anyhow!("a malformed reply on {key}: {e}"))?
    {
        ClipReply::List(clips) => {
            println!(
                "{:<34} {:>20} {:>8} {:>10}",
                "clip", "alarm window end (ns)", "model", "bytes"
            );
            for c in clips {
                println!(
                    "{:<34} {:>20} {:>8} {:>10}",
                    c.name,
                    c.window_end_ns,
                    format!("v{}", c.model_version),
                    c.bytes
                );
            }
            Ok(())
        }
        ClipReply::Clip { name, bytes } => {
            let out = out.unwrap_or_else(|| PathBuf::from(&name));
            std::fs::write(&out, &bytes)
                .map_err(|e| anyhow::anyhow!("writing {}: {e}", out.display()))?;
            println!("{} ({} bytes)", out.display(), bytes.len());
            Ok(())
        }
        ClipReply::Refused(why) => anyhow::bail!("the trainer refused: {why}"),
    }
}

/// Sends one rollout request and prints the rollout; an error when refused or unanswered.
async fn rollout(connect: ConnectArgs, command: RolloutCommand) -> anyhow::Result<()> {
    let payload = encode(&RolloutRequest { command })?;
    let key = sentinel_protocol::keys::rollout_key(&connect.fleet);
    let answers = query(connect.zenoh, &key, payload).await?;
    let mut refused = false;
    for bytes in answers {
        match decode::<RolloutReply>(&bytes)
            .map_err(|e| anyhow::anyhow!("a malformed reply on {key}: {e}"))?
        {
            RolloutReply::Status(Some(view)) => println!("{view}"),
            RolloutReply::Status(None) => println!("no rollout has been started on this trainer"),
            RolloutReply::Refused(why) => {
                println!("refused: {why}");
                refused = true;
            }
        }
    }
    anyhow::ensure!(!refused, "the trainer refused the request");
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let arenas = allocator::bound_arenas(allocator::DEFAULT_ARENAS);
    let cli = Cli::parse();
    sentinel_telemetry::init_tracing("sentinel_trainer=info,sentinel_telemetry=info,zenoh=warn");
    tracing::debug!(?arenas, "malloc arenas");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    match cli.command {
        Command::Keygen { out, force } => {
            let key = sentinel_trainer::keyfile::generate(&out, force)?;
            println!("{}", key.public_key());
            Ok(())
        }
        Command::Retrain(args) => {
            let request = encode(&RetrainRequest {
                robot: args.robot.clone(),
            })?;
            runtime.block_on(control(args, Topic::ModelRetrain, request))
        }
        Command::Rollback { control: args, to } => {
            let request = encode(&RollbackRequest {
                robot: args.robot.clone(),
                to_version: to,
            })?;
            runtime.block_on(control(args, Topic::ModelRollback, request))
        }
        Command::Rollout { command } => {
            let (connect, command) = match command {
                RolloutCli::Start {
                    training,
                    description,
                    canary,
                    canary_count,
                    cohorts,
                    connect,
                } => (
                    connect,
                    RolloutCommand::Start(RolloutPlan {
                        training_toml: match &training {
                            Some(file) => rollout_training(file)?,
                            None => String::new(),
                        },
                        description: match (description.is_empty(), &training) {
                            (false, _) => description,
                            (true, Some(file)) => {
                                format!("training settings of {}", file.display())
                            }
                            (true, None) => format!(
                                "retrained by sentinel-trainer {}",
                                env!("CARGO_PKG_VERSION")
                            ),
                        },
                        canary,
                        canary_count,
                        cohort_percents: cohorts,
                    }),
                ),
                RolloutCli::Status(c) => (c, RolloutCommand::Status),
                RolloutCli::Pause(c) => (c, RolloutCommand::Pause),
                RolloutCli::Resume(c) => (c, RolloutCommand::Resume),
                RolloutCli::Abort(c) => (c, RolloutCommand::Abort),
            };
            runtime.block_on(rollout(connect, command))
        }
        Command::Clips { command } => runtime.block_on(clips(command)),
        Command::Run(args) => {
            let config = run_config(args)?;
            runtime.block_on(async {
                let (tx, rx) = tokio::sync::watch::channel(false);
                sentinel_telemetry::stop_on_signal(tx);
                Ok(sentinel_trainer::run(config, rx).await?)
            })
        }
    }
}
