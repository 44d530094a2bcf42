//! The `[zenoh]` table of every process's TOML config, and the same options as flags.

use std::path::PathBuf;

use serde::Deserialize;
use zenoh::Config;

use super::{build, check_transports, mode_endpoints, ConfigError, Mode, TlsFiles};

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
