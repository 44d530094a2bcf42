//! `sentinel keys` and `sentinel keygen`.

use std::io::Write;
use std::path::PathBuf;

use sentinel_protocol::keys::{fleet_wildcard, robot_key, Topic};
use sentinel_protocol::{FleetId, RobotId, TrainerKey};

/// Options of `sentinel keys`.
#[derive(clap::Args, Debug)]
pub struct KeysArgs {
    /// Fleet name (letters, digits, '-' and '_').
    #[arg(long, default_value = "demo")]
    fleet: FleetId,
    /// Robot id (letters, digits, '-' and '_').
    #[arg(long, default_value = "arm-01")]
    robot: RobotId,
}

pub fn keys(args: KeysArgs) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{:<14} {:<48} fleet-wide", "topic", "robot key")?;
    for topic in Topic::ALL {
        writeln!(
            out,
            "{:<14} {:<48} {}",
            topic.name(),
            robot_key(&args.fleet, &args.robot, topic),
            fleet_wildcard(&args.fleet, topic)
        )?;
    }
    Ok(())
}

/// Options of `sentinel acl`.
#[derive(clap::Args, Debug)]
pub struct AclArgs {
    /// Fleet name.
    #[arg(long, default_value = "demo")]
    fleet: FleetId,
    /// A robot of the fleet (repeat), its certificate's common name.
    #[arg(long = "robot", value_name = "ID")]
    robots: Vec<RobotId>,
    /// A file listing the fleet's robots, one id per line (`#` starts a comment).
    #[arg(long, value_name = "FILE")]
    robots_file: Option<PathBuf>,
    /// The trainer certificate's common name.
    #[arg(long, default_value = "trainer")]
    trainer_cn: String,
    /// An operator's common name (repeat): may send retrain, rollback, rollout and clip requests.
    #[arg(long = "operator", value_name = "CN")]
    operators: Vec<String>,
}

/// Prints the router's `access_control` section for the fleet on stdout, as JSON: the file
/// `sentinel router --acl` reads, and the value of `access_control:` in zenohd's config.
pub fn acl(args: AclArgs) -> anyhow::Result<()> {
    let mut robots = args.robots;
    if let Some(path) = &args.robots_file {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        for line in text.lines() {
            let id = line.split('#').next().unwrap_or_default().trim();
            if !id.is_empty() {
                robots.push(
                    RobotId::new(id).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?,
                );
            }
        }
    }
    anyhow::ensure!(
        !robots.is_empty(),
        "name the fleet's robots: --robot ID or --robots-file FILE"
    );
    robots.sort();
    robots.dedup();
    let acl = sentinel_net::acl::router_access_control(&sentinel_net::acl::FleetIdentities {
        fleet: args.fleet,
        robots,
        trainer: args.trainer_cn,
        operators: args.operators,
    });
    println!("{}", serde_json::to_string_pretty(&acl)?);
    Ok(())
}

/// Options of `sentinel keygen`.
#[derive(clap::Args, Debug)]
pub struct KeygenArgs {
    /// Where to write the secret key (64 hex characters, file mode 0600).
    #[arg(long, default_value = "trainer.key")]
    out: PathBuf,
    /// Overwrite an existing key file.
    #[arg(long)]
    force: bool,
}

pub fn keygen(args: KeygenArgs) -> anyhow::Result<()> {
    let key = sentinel_trainer::keyfile::generate(&args.out, args.force)?;
    tracing::info!(path = %args.out.display(), "wrote trainer secret key");
    // The public key is the one line agents need: print it alone on stdout for scripts.
    println!("{}", key.public_key());
    Ok(())
}

/// Reads a secret key written by `sentinel keygen`.
pub(crate) fn read_key(path: &std::path::Path) -> anyhow::Result<TrainerKey> {
    Ok(sentinel_trainer::keyfile::read(path)?)
}
