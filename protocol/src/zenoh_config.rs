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

fn set(config: &mut Config, key: &'static str, json5: &str) -> Result<(), ConfigError> {
    config
        .insert_json5(key, json5)
        .map_err(|e| ConfigError::Value {
            key,
            detail: e.to_string(),
        })
}

/// The endpoints a loaded config lists under `key` for `mode`: a plain list, or zenoh's
/// per-mode form (`{ router: [...], peer: [...] }`).
fn mode_endpoints(config: &Config, key: &str, mode: Mode) -> Vec<String> {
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

/// The files of one identity's mutual TLS: the fleet CA that every peer's certificate must be
/// signed by, and this process's own certificate and key (`sentinel pki issue`). The same
/// certificate is presented when listening and when connecting, and the peer's is always
/// required: a session without a certificate of this CA cannot connect.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct TlsFiles {
    /// The fleet CA's certificate (PEM), e.g. `/etc/sentinel/pki/ca.pem`.
    pub root_ca: PathBuf,
    /// This identity's certificate (PEM).
    pub certificate: PathBuf,
    /// This identity's private key (PEM, mode 0600).
    pub private_key: PathBuf,
}

impl TlsFiles {
    /// The files `sentinel pki issue` writes for `role`/`name` under `pki_dir`
    /// (`robots/arm-07.pem` and `.key`, beside `ca.pem`).
    pub fn in_pki_dir(pki_dir: &std::path::Path, role: &str, name: &str) -> TlsFiles {
        let base = pki_dir.join(role).join(name);
        TlsFiles {
            root_ca: pki_dir.join("ca.pem"),
            certificate: base.with_extension("pem"),
            private_key: base.with_extension("key"),
        }
    }

    fn apply(&self, config: &mut Config) -> Result<(), ConfigError> {
        let path = |what, path: &PathBuf| -> Result<String, ConfigError> {
            std::fs::File::open(path).map_err(|source| ConfigError::TlsFile {
                what,
                path: path.clone(),
                source,
            })?;
            Ok(serde_json::to_string(&path.to_string_lossy()).expect("a string serializes"))
        };
        let ca = path("CA certificate", &self.root_ca)?;
        let cert = path("certificate", &self.certificate)?;
        let key = path("private key", &self.private_key)?;
        set(config, "transport/link/tls/root_ca_certificate", &ca)?;
        for (cert_key, key_key) in [
            (
                "transport/link/tls/listen_certificate",
                "transport/link/tls/listen_private_key",
            ),
            (
                "transport/link/tls/connect_certificate",
                "transport/link/tls/connect_private_key",
            ),
        ] {
            set(config, cert_key, &cert)?;
            set(config, key_key, &key)?;
        }
        set(config, "transport/link/tls/enable_mtls", "true")?;
        // A client checks that the router's certificate names the address it dialled.
        set(config, "transport/link/tls/verify_name_on_connect", "true")?;
        // An expired peer certificate ends its link rather than living on until reconnect.
        set(
            config,
            "transport/link/tls/close_link_on_expiration",
            "true",
        )
    }
}

/// Checks every endpoint's transport against what the process is allowed: `tls/` needs
/// certificates (from `tls` or a zenoh config file), `tcp/` needs `allow_plain_tcp`.
fn check_transports(
    endpoints: &[String],
    has_certificates: bool,
    allow_plain_tcp: bool,
) -> Result<(), ConfigError> {
    for endpoint in endpoints {
        let owned = || endpoint.clone();
        match endpoint.split_once('/').map(|(scheme, _)| scheme) {
            Some("tls") if !has_certificates => {
                return Err(ConfigError::TlsWithoutCertificates { endpoint: owned() })
            }
            Some("tls") => {}
            Some("tcp") if !allow_plain_tcp => {
                return Err(ConfigError::PlainTcp { endpoint: owned() })
            }
            Some("tcp") => {}
            _ => return Err(ConfigError::UnsupportedTransport { endpoint: owned() }),
        }
    }
    Ok(())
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
    /// Mutual TLS: the `[zenoh.tls]` table. Required by `tls/` endpoints.
    pub tls: Option<TlsFiles>,
    /// Whether `tcp/` endpoints (no TLS, no identity) are allowed: only for a loopback test
    /// bench. A deployed config that names one without this is refused
    /// ([`ConfigError::PlainTcp`]).
    pub allow_plain_tcp: bool,
}

impl ZenohArgs {
    /// Builds the hardened configuration these options describe, refusing endpoints whose
    /// transport they do not allow (only `tls/` with certificates, `tcp/` only where allowed).
    pub fn to_config(&self) -> Result<Config, ConfigError> {
        let mut base = match &self.config_file {
            Some(path) => Config::from_file(path).map_err(|e| ConfigError::File {
                path: path.clone(),
                detail: e.to_string(),
            })?,
            None => Config::default(),
        };
        if let Some(tls) = &self.tls {
            tls.apply(&mut base)?;
        }
        let has_certificates = base
            .get_json("transport/link/tls/root_ca_certificate")
            .is_ok_and(|v| v != "null");
        // A router started from zenohd's file (`sentinel router --zenoh-config router.json5`)
        // listens where the file says unless a flag or the table names endpoints.
        let listen = match (&self.config_file, self.mode) {
            (Some(_), Mode::Router) if self.listen.is_empty() => {
                mode_endpoints(&base, "listen/endpoints", Mode::Router)
            }
            _ => self.listen.clone(),
        };
        let endpoints: Vec<String> = listen.iter().chain(&self.connect).cloned().collect();
        check_transports(&endpoints, has_certificates, self.allow_plain_tcp)?;
        build(base, self.mode, &listen, &self.connect)
    }

    /// Whether these are a deployed configuration's options: certificates given, plain TCP
    /// not allowed, and every endpoint `tls/` (the shipped example configs are checked with it).
    pub fn is_mutual_tls_only(&self) -> bool {
        self.tls.is_some()
            && !self.allow_plain_tcp
            && self
                .listen
                .iter()
                .chain(&self.connect)
                .all(|e| e.starts_with("tls/"))
    }

    /// Options for a loopback test bench or the in-process demo: plain TCP allowed.
    pub fn plain_loopback(mode: Mode, listen: &[String], connect: &[String]) -> ZenohArgs {
        ZenohArgs {
            mode,
            listen: listen.to_vec(),
            connect: connect.to_vec(),
            allow_plain_tcp: true,
            ..ZenohArgs::default()
        }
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
    /// The fleet CA certificate for mutual TLS (with --tls-cert and --tls-key; replaces the
    /// file's [zenoh.tls]).
    #[arg(long = "tls-ca", value_name = "PEM", requires_all = ["tls_cert", "tls_key"])]
    pub tls_ca: Option<PathBuf>,
    /// This identity's certificate (`sentinel pki issue`).
    #[arg(long = "tls-cert", value_name = "PEM", requires = "tls_ca")]
    pub tls_cert: Option<PathBuf>,
    /// This identity's private key.
    #[arg(long = "tls-key", value_name = "PEM", requires = "tls_ca")]
    pub tls_key: Option<PathBuf>,
    /// Allow tcp/ endpoints without TLS: no identity, so a router with access control admits
    /// nothing. Only for loopback test benches.
    #[arg(long)]
    pub allow_plain_tcp: bool,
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
        if let (Some(root_ca), Some(certificate), Some(private_key)) =
            (self.tls_ca, self.tls_cert, self.tls_key)
        {
            args.tls = Some(TlsFiles {
                root_ca,
                certificate,
                private_key,
            });
        }
        args.allow_plain_tcp |= self.allow_plain_tcp;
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
            ZenohArgs::plain_loopback(Mode::Client, &[], &lo)
                .to_config()
                .unwrap(),
            ZenohArgs::plain_loopback(Mode::Router, &lo, &[])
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
            ..ZenohArgs::plain_loopback(Mode::Client, &[], &ep("tcp/127.0.0.1:7447"))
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
                ..ZenohArgs::plain_loopback(Mode::Client, &[], &ep("tcp/127.0.0.1:7447"))
            }
            .to_config(),
            Err(ConfigError::File { .. })
        ));
    }

    #[test]
    fn a_deployed_config_refuses_plain_tcp_and_tls_without_certificates() {
        let remote = ZenohArgs {
            connect: ep("tcp/10.0.0.2:7447"),
            ..Default::default()
        };
        let refused = remote.to_config().unwrap_err();
        assert!(matches!(refused, ConfigError::PlainTcp { .. }), "{refused}");
        assert!(refused.to_string().contains("allow_plain_tcp"), "{refused}");
        assert!(ZenohArgs {
            allow_plain_tcp: true,
            ..remote
        }
        .to_config()
        .is_ok());
        let tls = ZenohArgs {
            connect: ep("tls/10.0.0.2:7447"),
            ..Default::default()
        };
        assert!(matches!(
            tls.to_config(),
            Err(ConfigError::TlsWithoutCertificates { .. })
        ));
        assert!(matches!(
            ZenohArgs {
                connect: ep("udp/10.0.0.2:7447"),
                allow_plain_tcp: true,
                ..Default::default()
            }
            .to_config(),
            Err(ConfigError::UnsupportedTransport { .. })
        ));
        let files = TlsFiles::in_pki_dir(std::path::Path::new("/etc/sentinel/pki"), "robots", "a");
        let deployed = ZenohArgs {
            tls: Some(files),
            ..tls.clone()
        };
        assert!(deployed.is_mutual_tls_only());
        assert!(!ZenohArgs {
            allow_plain_tcp: true,
            ..deployed.clone()
        }
        .is_mutual_tls_only());
        assert!(!ZenohArgs {
            listen: ep("tcp/127.0.0.1:0"),
            ..deployed
        }
        .is_mutual_tls_only());
        let missing = ZenohArgs {
            tls: Some(TlsFiles::in_pki_dir(
                std::path::Path::new("/nonexistent/pki"),
                "robots",
                "arm-07",
            )),
            ..tls
        };
        assert!(matches!(
            missing.to_config(),
            Err(ConfigError::TlsFile {
                what: "CA certificate",
                ..
            })
        ));
    }

    #[test]
    fn tls_files_turn_on_mutual_tls_for_both_directions() {
        let dir = std::env::temp_dir().join(format!("sentinel-zcfg-tls-{}", std::process::id()));
        let files = TlsFiles::in_pki_dir(&dir, "robots", "arm-07");
        std::fs::create_dir_all(dir.join("robots")).unwrap();
        for path in [&files.root_ca, &files.certificate, &files.private_key] {
            std::fs::write(path, "pem").unwrap();
        }
        let config = ZenohArgs {
            connect: ep("tls/127.0.0.1:7447"),
            tls: Some(files.clone()),
            ..Default::default()
        }
        .to_config()
        .unwrap();
        let get = |key: &str| {
            config
                .get_json(&format!("transport/link/tls/{key}"))
                .unwrap()
        };
        assert_eq!(get("enable_mtls"), "true");
        assert_eq!(get("verify_name_on_connect"), "true");
        let cert = serde_json::to_string(&files.certificate).unwrap();
        assert_eq!(get("connect_certificate"), cert);
        assert_eq!(get("listen_certificate"), cert);
        assert!(is_scouting_disabled(&config));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn zenoh_args_parse_from_toml_and_reject_unknown_fields() {
        let args: ZenohArgs =
            toml_like(r#"{"mode": "router", "listen": ["tcp/127.0.0.1:7447"]}"#).unwrap();
        assert_eq!(args.mode, Mode::Router);
        assert!(toml_like(r#"{"mode": "router", "multicast": true}"#).is_err());
        let args = toml_like(
            r#"{"connect": ["tls/10.0.0.2:7447"], "tls": {"root_ca": "ca.pem",
                "certificate": "arm-07.pem", "private_key": "arm-07.key"}}"#,
        )
        .unwrap();
        assert_eq!(args.tls.unwrap().private_key, PathBuf::from("arm-07.key"));
        assert!(!args.allow_plain_tcp);
    }

    // The binaries read TOML; serde's behaviour (deny_unknown_fields, defaults) is the same
    // through JSON, which keeps toml out of this crate's dependencies.
    fn toml_like(json: &str) -> Result<ZenohArgs, serde_json::Error> {
        serde_json::from_str(json)
    }
}
