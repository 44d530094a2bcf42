//! `sentinel`: the command line for operators and developers.
//!
//! The fleet demo (`demo`), a router, the simulator (`sim`), training and evaluation, offline
//! scoring, benchmarks, trainer keys, the fleet PKI, bundle inspection and the key space.

mod bench;
mod bundle_cmd;
mod demo;
mod keys_cmd;
mod loopback;
mod model_cmd;
mod pki;
mod pki_cmd;
mod plots;
mod router_cmd;
mod sim_cmd;

use clap::{Parser, Subcommand};

/// Sentinel watches fleets of robot arms for faults: each robot's agent scores its joint
/// torques with a per-robot Sparse MAF-AAE model, a central trainer retrains and signs models,
/// Zenoh carries data, Prometheus and Grafana watch.
#[derive(Parser, Debug)]
#[command(name = "sentinel", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The main job: an in-process Zenoh router, a trainer and N simulated robots with their
    /// agents; first models are trained and pushed, then anomalies and drift are injected. A
    /// live table shows every robot; --duration or Ctrl-C ends it cleanly.
    Demo(demo::DemoArgs),
    /// Run a Zenoh router (scouting off) on the given endpoints until Ctrl-C.
    Router(router_cmd::RouterArgs),
    /// Stream synthetic torque chunks from N robots through an in-process Zenoh router on
    /// 127.0.0.1 and report delivery, loss, latency and wire overhead.
    Loopback(loopback::LoopbackArgs),
    /// Simulate a fleet of robot arms doing pick-and-place (with the 12 voraus-AD anomaly types)
    /// and write a voraus-AD parquet dataset per robot, optional MCAP recordings and a summary.
    Sim(sim_cmd::SimArgs),
    /// Benchmarks (release build): `sentinel bench scorer`.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Draw time series in stacked panels as a PNG (e.g. a soak's panels.json).
    Plot(plots::PlotArgs),
    /// Print the Zenoh key expressions of a robot (and the fleet-wide wildcards).
    Keys(keys_cmd::KeysArgs),
    /// Print the router's access control for a fleet (default deny; each robot's certificate
    /// may use only its own keys, the trainer's all of the fleet's, operators' the control
    /// queries), to paste into zenohd's config.
    Acl(keys_cmd::AclArgs),
    /// Generate a trainer signing key (ed25519) and print its public key.
    Keygen(keys_cmd::KeygenArgs),
    /// The fleet's PKI for Zenoh mutual TLS: `init` a fleet CA, `issue` a key and certificate
    /// to a robot, the trainer, the router or an operator, `list` what was issued.
    #[command(subcommand)]
    Pki(pki_cmd::PkiCommand),
    /// Inspect or verify a signed model bundle.
    #[command(subcommand)]
    Bundle(bundle_cmd::BundleCommand),
    /// Train and calibrate one Sparse MAF-AAE on the normal training samples (setting 72) of a
    /// voraus-AD-format parquet file, or on a ROS 2 robot's rosbag2 recording (--topic), and
    /// write it as a signed bundle.
    Train(model_cmd::TrainCmd),
    /// Run the paper's evaluation on a voraus-AD-format parquet file or a labelled set of rosbag2
    /// recordings (a TOML file naming each one's split and label): train (or load --model),
    /// calibrate on held-out training normals, print per-category AUROC, AUPRC and false alarms
    /// per hour, and write a JSON report; --ablations adds no-MAF, no-L1 and no-adversarial runs.
    Eval(model_cmd::EvalCmd),
    /// Build a signed bundle from a generator trained by the original PyTorch code (its
    /// state_dict saved with safetensors): masks applied, normalization and calibration fitted on
    /// the given normal data.
    ImportTorch(model_cmd::ImportTorchCmd),
    /// Score a bundle offline on parquet or normalized safetensors windows: per-window L1 error,
    /// score, per-joint contributions and reconstructions, with the burn forward or the agent's
    /// scorer.
    Score(model_cmd::ScoreCmd),
    /// The operating point as a plant lives it: stream many hours of a simulated robot's normal
    /// operation (recording runs not in training) and faults of every category through the
    /// agent's own scoring core and alarm hysteresis; report false alarms per robot-day and,
    /// per category, the share of faults alarmed and the time from onset to alarm.
    LongRun(model_cmd::LongRunCmd),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    sentinel_telemetry::init_tracing("sentinel=info,zenoh=warn");
    match cli.command {
        Command::Demo(args) => demo::run(args),
        Command::Router(args) => router_cmd::run(args),
        Command::Loopback(args) => loopback::run(args),
        Command::Sim(args) => sim_cmd::run(args),
        Command::Bench(cmd) => bench::run(cmd),
        Command::Plot(args) => plots::run(args),
        Command::Keys(args) => keys_cmd::keys(args),
        Command::Keygen(args) => keys_cmd::keygen(args),
        Command::Acl(args) => keys_cmd::acl(args),
        Command::Bundle(cmd) => bundle_cmd::run(cmd),
        Command::Pki(cmd) => pki_cmd::run(cmd),
        Command::Train(cmd) => model_cmd::train(cmd),
        Command::Eval(cmd) => model_cmd::eval(cmd),
        Command::ImportTorch(cmd) => model_cmd::import_torch(cmd),
        Command::Score(cmd) => model_cmd::score(cmd),
        Command::LongRun(cmd) => model_cmd::long_run(cmd),
    }
}
