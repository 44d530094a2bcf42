//! Mutual TLS: the certificate files of one identity, and which transports a process may use.

use std::path::PathBuf;

use serde::Deserialize;
use zenoh::Config;

use super::{set, ConfigError};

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

    pub(super) fn apply(&self, config: &mut Config) -> Result<(), ConfigError> {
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
pub(crate) fn check_transports(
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
