//! Zenoh configurations for routers, peers and clients.
//!
//! Zenoh's default configuration scouts for peers by UDP multicast and gossip. Sentinel never
//! discovers anything: every process names its endpoints, and every [`zenoh::Config`] built here,
//! including ones loaded from a user's file, has multicast and gossip scouting switched off
//! ([`harden`]). Nothing in the workspace opens a session with a config from elsewhere.

use std::path::PathBuf;

use serde::Deserialize;
use zenoh::Config;

use sentinel_protocol::DecodeLimits;

mod args;
#[cfg(test)]
mod tests;
mod tls;

pub use args::{ZenohArgs, ZenohFlags};
use tls::check_transports;
pub use tls::TlsFiles;

/// Listen endpoint for an in-process router in tests and the demo: loopback, port chosen by
/// the OS. Read the bound port back with `session.info().locators()`; pre-picking a "free"
/// port races with other processes.
pub const LOOPBACK_ANY_PORT: &str = "tcp/127.0.0.1:0";

/// How long a client or peer waits for its first connection before `zenoh::open` fails, in
/// milliseconds. Bounded so that a wrong endpoint fails fast instead of hanging.
pub const CONNECT_TIMEOUT_MS: u64 = 5_000;

/// A Zenoh process role.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Routes for others; listens on its endpoints.
    Router,
    /// Connects to the endpoints it is given and may listen itself.
    Peer,
    /// Connects to a router; the usual role of agents and trainers.
    #[default]
    Client,
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Mode::Router => "router",
            Mode::Peer => "peer",
            Mode::Client => "client",
        }
    }
}

/// Why a configuration could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A mode that needs endpoints got none; zenoh would fall back to its defaults (listening
    /// on every interface, or scouting for a router), which Sentinel never wants.
    #[error("a zenoh {mode} needs at least one {what} endpoint, none was given")]
    NoEndpoints {
        /// The mode.
        mode: &'static str,
        /// "listen" or "connect".
        what: &'static str,
    },
    /// zenoh refused a value (e.g. an endpoint it cannot parse).
    #[error("zenoh config {key}: {detail}")]
    Value {
        /// The config key.
        key: &'static str,
        /// zenoh's message.
        detail: String,
    },
    /// A plain-TCP endpoint in a configuration that did not allow it: deployed Sentinel
    /// processes talk mutual TLS, so a leftover `tcp/` would silently bypass the router's
    /// identity checks (no certificate, no access).
    #[error(
        "endpoint {endpoint} is plain TCP; deployments use tls/ endpoints with [zenoh.tls] \
             certificates (deploy/README.md). Set allow_plain_tcp = true in [zenoh] (or pass \
             --allow-plain-tcp) only for a loopback test bench"
    )]
    PlainTcp {
        /// The endpoint.
        endpoint: String,
    },
    /// A `tls/` endpoint without the certificates mutual TLS needs.
    #[error(
        "endpoint {endpoint} is TLS but no certificates are configured: set [zenoh.tls] \
             root_ca, certificate and private_key (or --tls-ca, --tls-cert, --tls-key)"
    )]
    TlsWithoutCertificates {
        /// The endpoint.
        endpoint: String,
    },
    /// A transport this build does not have.
    #[error("endpoint {endpoint}: Sentinel speaks tcp/ (loopback test benches) and tls/ only")]
    UnsupportedTransport {
        /// The endpoint.
        endpoint: String,
    },
    /// A certificate or key file that cannot be read (checked here: zenoh would only say so
    /// when the first link opens, in terms of its own).
    #[error("TLS {what} {path}: {source}")]
    TlsFile {
        /// "CA certificate", "certificate" or "private key".
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A config file could not be loaded.
    #[error("zenoh config file {path}: {detail}")]
    File {
        /// The file.
        path: PathBuf,
        /// zenoh's message.
        detail: String,
    },
}

pub(super) fn set(config: &mut Config, key: &'static str, json5: &str) -> Result<(), ConfigError> {
    config
        .insert_json5(key, json5)
        .map_err(|e| ConfigError::Value {
            key,
            detail: e.to_string(),
        })
}

/// The endpoints a loaded config lists under `key` for `mode`: a plain list, or zenoh's
/// per-mode form (`{ router: [...], peer: [...] }`).
pub(super) fn mode_endpoints(config: &Config, key: &str, mode: Mode) -> Vec<String> {
    let Ok(json) = config.get_json(key) else {
        return Vec::new();
    };
    match serde_json::from_str::<serde_json::Value>(&json) {
        Ok(serde_json::Value::Object(by_mode)) => by_mode.get(mode.as_str()).cloned(),
        Ok(list) => Some(list),
        Err(_) => None,
    }
    .and_then(|list| serde_json::from_value(list).ok())
    .unwrap_or_default()
}

fn set_endpoints(
    config: &mut Config,
    key: &'static str,
    endpoints: &[String],
) -> Result<(), ConfigError> {
    let json = serde_json::to_string(endpoints).expect("a list of strings always serializes");
    set(config, key, &json)
}

/// The largest Zenoh message a Sentinel process takes, in bytes: the largest payload the
/// protocol decodes (a bundle, [`DecodeLimits::BUNDLE`]) and 1 MiB for Zenoh's own framing.
/// Zenoh's default is 1 GiB, which a peer could make the receiver reassemble before any of our
/// checks runs.
pub const MAX_MESSAGE_BYTES: usize = DecodeLimits::BUNDLE.max_payload_bytes + (1 << 20);

/// Switches multicast and gossip scouting off and bounds the message size
/// ([`MAX_MESSAGE_BYTES`]). Every constructor here calls it last, so no file or flag can turn
/// discovery back on or let a larger message in.
pub fn harden(config: &mut Config) -> Result<(), ConfigError> {
    set(config, "scouting/multicast/enabled", "false")?;
    set(config, "scouting/gossip/enabled", "false")?;
    set(
        config,
        "transport/link/rx/max_message_size",
        &MAX_MESSAGE_BYTES.to_string(),
    )
}

/// Whether a config has both multicast and gossip scouting off.
pub fn is_scouting_disabled(config: &Config) -> bool {
    let off = |key| config.get_json(key).map(|v| v == "false").unwrap_or(false);
    off("scouting/multicast/enabled") && off("scouting/gossip/enabled")
}

pub(super) fn build(
    base: Config,
    mode: Mode,
    listen: &[String],
    connect: &[String],
) -> Result<Config, ConfigError> {
    let mut config = base;
    set(&mut config, "mode", &format!("\"{}\"", mode.as_str()))?;
    match mode {
        Mode::Router if listen.is_empty() => {
            return Err(ConfigError::NoEndpoints {
                mode: "router",
                what: "listen",
            })
        }
        Mode::Client | Mode::Peer if connect.is_empty() && listen.is_empty() => {
            return Err(ConfigError::NoEndpoints {
                mode: mode.as_str(),
                what: "connect",
            })
        }
        _ => {}
    }
    // Always write both lists: an empty list overrides zenoh's default listen endpoint
    // (tcp/[::]:0 for peers), so a process only opens the sockets it was told to.
    set_endpoints(&mut config, "listen/endpoints", listen)?;
    set_endpoints(&mut config, "connect/endpoints", connect)?;
    if mode != Mode::Router {
        set(
            &mut config,
            "connect/timeout_ms",
            &CONNECT_TIMEOUT_MS.to_string(),
        )?;
    }
    harden(&mut config)?;
    Ok(config)
}

/// A router listening on `listen` (e.g. `["tcp/127.0.0.1:7447"]`).
pub fn router_config(listen: &[String]) -> Result<Config, ConfigError> {
    build(Config::default(), Mode::Router, listen, &[])
}

/// A peer connecting to `connect` and listening on `listen` (either may be empty, not both).
pub fn peer_config(listen: &[String], connect: &[String]) -> Result<Config, ConfigError> {
    build(Config::default(), Mode::Peer, listen, connect)
}

/// A client connecting to a router at `connect`.
pub fn client_config(connect: &[String]) -> Result<Config, ConfigError> {
    if connect.is_empty() {
        return Err(ConfigError::NoEndpoints {
            mode: "client",
            what: "connect",
        });
    }
    build(Config::default(), Mode::Client, &[], connect)
}
