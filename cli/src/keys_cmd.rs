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
            topic.suffix(),
            robot_key(&args.fleet, &args.robot, topic),
            fleet_wildcard(&args.fleet, topic)
        )?;
    }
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
    sentinel_trainer::keyfile::read(path)
}
