//! `sentinel pki init|issue|list`: the command-line shell around [`crate::pki`].

use std::io::Write;
use std::path::PathBuf;

use sentinel_protocol::{FleetId, RobotId};
use time::{Duration, OffsetDateTime};

use crate::pki::{self, Identity};

/// The fleet's PKI for Zenoh mutual TLS.
#[derive(clap::Subcommand, Debug)]
pub enum PkiCommand {
    /// Create the fleet CA (`ca.pem`, and `ca.key` with mode 0600) in the PKI directory.
    Init {
        /// The PKI directory (created when missing).
        #[arg(long, default_value = "pki")]
        dir: PathBuf,
        /// Fleet name, written into the CA's subject.
        #[arg(long, default_value = "demo")]
        fleet: FleetId,
        /// Days the CA is valid.
        #[arg(long, default_value_t = 3650)]
        days: u32,
        /// Replace an existing CA (every certificate it issued then stops verifying).
        #[arg(long)]
        force: bool,
    },
    /// Issue a key (0600) and a certificate signed by the fleet CA to one identity: a robot
    /// (its id as common name, which the router's access control matches), the trainer, the
    /// router (with the names agents connect to) or an operator.
    Issue {
        /// The PKI directory holding the CA.
        #[arg(long, default_value = "pki")]
        dir: PathBuf,
        /// A robot's agent: `--robot arm-07`.
        #[arg(long, group = "who")]
        robot: Option<RobotId>,
        /// The trainer.
        #[arg(long, group = "who")]
        trainer: bool,
        /// The router; `--name` gives the DNS names or IPs agents connect to.
        #[arg(long, group = "who")]
        router: bool,
        /// An operator who may send retrain and rollback requests: `--operator alice`.
        #[arg(long, group = "who")]
        operator: Option<String>,
        /// The router's DNS names or IP addresses (repeat; default localhost and 127.0.0.1).
        #[arg(long = "name", requires = "router")]
        names: Vec<String>,
        /// Days the certificate is valid.
        #[arg(long, default_value_t = 365)]
        days: u32,
        /// Minutes the certificate is valid instead of --days: a short-lived certificate for
        /// testing expiry (the router closes a link when its certificate expires).
        #[arg(long, conflicts_with = "days", value_parser = clap::value_parser!(u32).range(1..))]
        minutes: Option<u32>,
        /// Replace an existing key and certificate (a rotation).
        #[arg(long)]
        force: bool,
    },
    /// List every certificate in the PKI directory with its validity.
    List {
        /// The PKI directory.
        #[arg(long, default_value = "pki")]
        dir: PathBuf,
    },
}

pub fn run(command: PkiCommand) -> anyhow::Result<()> {
    let now = OffsetDateTime::now_utc();
    match command {
        PkiCommand::Init {
            dir,
            fleet,
            days,
            force,
        } => {
            let path = pki::init(&dir, &fleet, Duration::days(days.into()), now, force)?;
            println!("{}", path.display());
        }
        PkiCommand::Issue {
            dir,
            robot,
            trainer,
            router,
            operator,
            names,
            days,
            minutes,
            force,
        } => {
            let identity = match (robot, trainer, router, operator) {
                (Some(id), ..) => Identity::Robot(id),
                (_, true, ..) => Identity::Trainer,
                (_, _, true, _) => Identity::Router(names),
                (.., Some(name)) => Identity::Operator(name),
                _ => anyhow::bail!("say who: --robot ID, --trainer, --router or --operator NAME"),
            };
            let lifetime =
                minutes.map_or(Duration::days(days.into()), |m| Duration::minutes(m.into()));
            let path = pki::issue(&dir, &identity, lifetime, now, force)?;
            println!("{}", path.display());
        }
        PkiCommand::List { dir } => {
            let mut out = std::io::stdout().lock();
            writeln!(
                out,
                "{:<10} {:<28} {:<22} {:<10} file",
                "role", "common name", "valid until", "state"
            )?;
            for issued in pki::list(&dir)? {
                let until = OffsetDateTime::from_unix_timestamp(issued.not_after)
                    .map(|t| format!("{} {:02}:{:02} UTC", t.date(), t.hour(), t.minute()))
                    .unwrap_or_default();
                let state = if issued.expired(now) {
                    "EXPIRED"
                } else {
                    "valid"
                };
                writeln!(
                    out,
                    "{:<10} {:<28} {:<22} {:<10} {}",
                    issued.role,
                    issued.common_name,
                    until,
                    state,
                    issued.path.display()
                )?;
            }
        }
    }
    Ok(())
}
