//! Zenoh configurations for routers, peers and clients.
//!
//! Zenoh's default configuration scouts for peers by UDP multicast and gossip. Sentinel never
//! discovers anything: every process names its endpoints, and every [`zenoh::Config`] built here,
//! including ones loaded from a user's file, has multicast and gossip scouting switched off
//! ([`harden`]). Nothing in the workspace opens a session with a config from elsewhere.

use std::path::PathBuf;

use serde::Deserialize;
use zenoh::Config;

use crate::codec::DecodeLimits;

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
    /// A config file could not be loaded.
    #[error("zenoh config file {path}: {detail}")]
    File {
        /// The file.
        path: PathBuf,
        /// zenoh's message.
        detail: String,
    },
}

fn set(config: &mut Config, key: &'static str, json5: &str) -> Result<(), ConfigError> {
    config
        .insert_json5(key, json5)
        .map_err(|e| ConfigError::Value {
            key,
            detail: e.to_string(),
        })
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

fn build(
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

/// The Zenoh options of a Sentinel process: the `[zenoh]` table of its TOML config. On the
/// command line the same options are [`ZenohFlags`], applied on top.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohArgs {
    /// Zenoh role of this process.
    pub mode: Mode,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// A zenoh configuration file (JSON5, zenohd's format) to start from; mode and endpoints
    /// above override it, and scouting is switched off whatever it says.
    pub config_file: Option<PathBuf>,
}

impl ZenohArgs {
    /// Builds the hardened configuration these options describe.
    pub fn to_config(&self) -> Result<Config, ConfigError> {
        let base = match &self.config_file {
            Some(path) => Config::from_file(path).map_err(|e| ConfigError::File {
                path: path.clone(),
                detail: e.to_string(),
            })?,
            None => Config::default(),
        };
        build(base, self.mode, &self.listen, &self.connect)
    }
}

/// The Zenoh flags of every binary: each is optional and, where given, overrides the config
/// file's `[zenoh]` table or the built-in default ([`ZenohFlags::apply`]). Flattened into
/// `sentinel-agent`, `sentinel-trainer run` and its control commands, so all spell them alike.
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct ZenohFlags {
    /// Zenoh role of this process (default: the file's, else client).
    #[arg(long = "zenoh-mode", value_enum)]
    pub mode: Option<Mode>,
    /// Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeat for several; replaces the
    /// file's list).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/127.0.0.1:0 (repeat for several; replaces the file's
    /// list).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// A zenoh configuration file (JSON5, zenohd's format) to start from; scouting is switched
    /// off whatever it says.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub config_file: Option<PathBuf>,
}

impl ZenohFlags {
    /// Applies the flags that were given on top of `args` (from a config file or defaults).
    pub fn apply(self, args: &mut ZenohArgs) {
        if let Some(mode) = self.mode {
            args.mode = mode;
        }
        if !self.connect.is_empty() {
            args.connect = self.connect;
        }
        if !self.listen.is_empty() {
            args.listen = self.listen;
        }
        if let Some(file) = self.config_file {
            args.config_file = Some(file);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(s: &str) -> Vec<String> {
        vec![s.to_owned()]
    }

    #[test]
    fn every_constructor_disables_scouting() {
        let lo = ep("tcp/127.0.0.1:7447");
        let configs = [
            router_config(&lo).unwrap(),
            router_config(&ep(LOOPBACK_ANY_PORT)).unwrap(),
            peer_config(&lo, &[]).unwrap(),
            peer_config(&[], &lo).unwrap(),
            client_config(&lo).unwrap(),
            ZenohArgs {
                connect: lo.clone(),
                ..Default::default()
            }
            .to_config()
            .unwrap(),
            ZenohArgs {
                mode: Mode::Router,
                listen: lo.clone(),
                ..Default::default()
            }
            .to_config()
            .unwrap(),
        ];
        for config in &configs {
            assert!(is_scouting_disabled(config), "{config:?}");
            assert_eq!(
                config.get_json("scouting/multicast/enabled").unwrap(),
                "false"
            );
            assert_eq!(
                config
                    .get_json("transport/link/rx/max_message_size")
                    .unwrap(),
                MAX_MESSAGE_BYTES.to_string()
            );
        }
    }

    #[test]
    fn flags_override_only_what_they_name() {
        let mut args = ZenohArgs {
            connect: ep("tcp/127.0.0.1:7447"),
            listen: ep("tcp/127.0.0.1:7448"),
            ..Default::default()
        };
        ZenohFlags {
            mode: Some(Mode::Peer),
            connect: ep("tcp/[::1]:7447"),
            ..Default::default()
        }
        .apply(&mut args);
        assert_eq!(args.mode, Mode::Peer);
        assert_eq!(args.connect, ep("tcp/[::1]:7447"));
        assert_eq!(args.listen, ep("tcp/127.0.0.1:7448"));
        assert_eq!(args.config_file, None);
    }

    #[test]
    fn zenoh_default_config_scouts_so_we_must_override_it() {
        // Guards the premise of this module: if zenoh ever changed its default, the check
        // above would still pass, but we would like to know.
        assert!(!is_scouting_disabled(&Config::default()));
    }

    #[test]
    fn a_config_file_cannot_turn_multicast_back_on() {
        let dir = std::env::temp_dir().join(format!("sentinel-zcfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("zenoh.json5");
        std::fs::write(
            &file,
            r#"{ mode: "peer", scouting: { multicast: { enabled: true }, gossip: { enabled: true } } }"#,
        )
        .unwrap();
        let args = ZenohArgs {
            config_file: Some(file),
            connect: ep("tcp/127.0.0.1:7447"),
            ..Default::default()
        };
        let config = args.to_config().unwrap();
        assert!(is_scouting_disabled(&config));
        assert_eq!(config.get_json("mode").unwrap(), "\"client\"");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn missing_endpoints_and_bad_endpoints_are_errors() {
        assert!(matches!(
            router_config(&[]),
            Err(ConfigError::NoEndpoints { what: "listen", .. })
        ));
        assert!(matches!(
            client_config(&[]),
            Err(ConfigError::NoEndpoints { .. })
        ));
        assert!(matches!(
            client_config(&ep("not an endpoint")),
            Err(ConfigError::Value { .. })
        ));
        assert!(matches!(
            ZenohArgs {
                config_file: Some("/nonexistent/zenoh.json5".into()),
                connect: ep("tcp/127.0.0.1:7447"),
                ..Default::default()
            }
            .to_config(),
            Err(ConfigError::File { .. })
        ));
    }

    #[test]
    fn zenoh_args_parse_from_toml_and_reject_unknown_fields() {
        let args: ZenohArgs =
            toml_like(r#"{"mode": "router", "listen": ["tcp/127.0.0.1:7447"]}"#).unwrap();
        assert_eq!(args.mode, Mode::Router);
        assert!(toml_like(r#"{"mode": "router", "multicast": true}"#).is_err());
    }

    // The binaries read TOML; serde's behaviour (deny_unknown_fields, defaults) is the same
    // through JSON, which keeps toml out of this crate's dependencies.
    fn toml_like(json: &str) -> Result<ZenohArgs, serde_json::Error> {
        serde_json::from_str(json)
    }
}
