//! `sentinel bundle inspect|verify`.

use std::path::PathBuf;

use anyhow::Context;
use sentinel_protocol::{FleetId, ModelBundle, PublicKey, RobotId, TrustedKeys, VerifyPolicy};

/// Bundle subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum BundleCommand {
    /// Print a bundle's manifest (as JSON), signer and sizes WITHOUT verifying it.
    Inspect {
        /// The bundle file.
        file: PathBuf,
    },
    /// Verify a bundle's signature, manifest and tensors; exits non-zero if it is refused.
    Verify {
        /// The bundle file.
        file: PathBuf,
        /// A trusted trainer public key (64 hex characters); repeat for several.
        #[arg(long = "trust", required = true, value_name = "PUBLIC_KEY")]
        trusted: Vec<PublicKey>,
        /// Refuse bundles built for another fleet.
        #[arg(long)]
        fleet: Option<FleetId>,
        /// Refuse bundles built for another robot.
        #[arg(long)]
        robot: Option<RobotId>,
        /// Refuse bundles with a lower version.
        #[arg(long)]
        min_version: Option<u64>,
    },
}

pub(crate) fn read(file: &PathBuf) -> anyhow::Result<ModelBundle> {
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    ModelBundle::from_bytes(&bytes).with_context(|| format!("parsing {}", file.display()))
}

pub fn run(cmd: BundleCommand) -> anyhow::Result<()> {
    match cmd {
        BundleCommand::Inspect { file } => {
            let bundle = read(&file)?;
            let manifest = bundle.unverified_manifest()?;
            tracing::warn!(
                "showing an UNVERIFIED manifest; use `sentinel bundle verify` before trusting it"
            );
            println!("signer: {}", bundle.signer()?);
            println!("{}", serde_json::to_string_pretty(&manifest)?);
            Ok(())
        }
        BundleCommand::Verify {
            file,
            trusted,
            fleet,
            robot,
            min_version,
        } => {
            let bundle = read(&file)?;
            let verified = bundle
                .verify(
                    &TrustedKeys::new(trusted),
                    &VerifyPolicy {
                        fleet,
                        robot,
                        min_version,
                    },
                )
                .with_context(|| format!("{} refused", file.display()))?;
            let m = &verified.manifest;
            println!(
                "ok: fleet {} robot {} version {} window {}x{} @ {} Hz, {} tensors, signed by {}",
                m.fleet,
                m.robot,
                m.version,
                m.window.length,
                m.channels.len(),
                m.window.rate_hz,
                verified.weights.len(),
                verified.signer
            );
            Ok(())
        }
    }
}
