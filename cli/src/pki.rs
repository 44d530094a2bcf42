//! `sentinel pki`: the fleet's small PKI for Zenoh mutual TLS. A fleet CA, and one key and
//! certificate per identity: each robot (its id as common name, which the router's access
//! control matches), the trainer, the router (with the names agents verify) and operators.
//!
//! Layout of the PKI directory: `ca.pem`, `ca.key`, and `<role>/<name>.pem` + `.key` for
//! role `robots`, `trainer`, `router` or `operators`. Keys are ECDSA P-256, written owner-only
//! (0600) and atomically; nothing is ever overwritten without `--force`.

use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use sentinel_net::TlsFiles;
use sentinel_protocol::{FleetId, RobotId};
use sentinel_telemetry::durable::{write_atomic, write_atomic_private};
use time::{Duration, OffsetDateTime};

/// Why a PKI operation failed.
#[derive(Debug, thiserror::Error)]
pub enum PkiError {
    /// The CA (or an identity) exists already and `--force` was not given.
    #[error("{path} exists; pass --force to replace it (its old certificate stays valid until it expires: see deploy/README.md on revocation)")]
    Exists {
        /// The existing file.
        path: PathBuf,
    },
    /// No CA in the directory.
    #[error("no fleet CA in {dir}: run `sentinel pki init --dir {dir}` first")]
    NoCa {
        /// The PKI directory.
        dir: PathBuf,
    },
    /// A name that cannot be a common name or a DNS name.
    #[error("bad name {name:?}: {reason}")]
    BadName {
        /// The name.
        name: String,
        /// Why.
        reason: String,
    },
    /// Certificate generation or parsing failed.
    #[error("{what}: {source}")]
    Certificate {
        /// What was being done.
        what: String,
        /// rcgen's error.
        source: rcgen::Error,
    },
    /// A file in the PKI directory is not a PEM certificate.
    #[error("{path}: not a certificate: {detail}")]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        detail: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// Who a certificate is for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Identity {
    /// A robot's agent: common name = the robot id.
    Robot(RobotId),
    /// The trainer: common name `trainer`.
    Trainer,
    /// The router: common name `router`, and the DNS names or IPs agents connect to.
    Router(Vec<String>),
    /// An operator sending retrain and rollback requests: common name = the name.
    Operator(String),
}

impl Identity {
    /// Its common name (what the router's ACL matches).
    pub fn common_name(&self) -> String {
        match self {
            Identity::Robot(id) => id.to_string(),
            Identity::Trainer => "trainer".into(),
            Identity::Router(_) => "router".into(),
            Identity::Operator(name) => name.clone(),
        }
    }

    /// Its sub-directory.
    pub fn role(&self) -> &'static str {
        match self {
            Identity::Robot(_) => "robots",
            Identity::Trainer => "trainer",
            Identity::Router(_) => "router",
            Identity::Operator(_) => "operators",
        }
    }

    /// The files a Zenoh session of this identity presents, in the PKI directory `dir`.
    pub fn tls_files(&self, dir: &Path) -> TlsFiles {
        TlsFiles::in_pki_dir(dir, self.role(), &self.common_name())
    }
}

/// A whole fleet's PKI in `dir` at once: the CA, the router (for localhost and 127.0.0.1),
/// the trainer and every robot, valid for `lifetime`. What the demo makes in its temporary
/// directory, so that its default path is the deployed one: mutual TLS and access control.
pub fn issue_fleet(
    dir: &Path,
    fleet: &FleetId,
    robots: &[RobotId],
    lifetime: Duration,
    now: OffsetDateTime,
) -> Result<(), PkiError> {
    init(dir, fleet, lifetime, now, true)?;
    let identities = [Identity::Router(Vec::new()), Identity::Trainer]
        .into_iter()
        .chain(robots.iter().cloned().map(Identity::Robot));
    for identity in identities {
        issue(dir, &identity, lifetime, now, true)?;
    }
    Ok(())
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PkiError + '_ {
    move |source| PkiError::Io {
        path: path.to_owned(),
        source,
    }
}

fn cert_error(what: impl Into<String>) -> impl FnOnce(rcgen::Error) -> PkiError {
    let what = what.into();
    move |source| PkiError::Certificate { what, source }
}

fn write(path: &Path, bytes: &[u8], private: bool) -> Result<(), PkiError> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let written = if private {
        write_atomic_private(path, bytes)
    } else {
        write_atomic(path, bytes)
    };
    written.map_err(|e| PkiError::Io {
        path: e.path,
        source: e.source,
    })
}

fn refuse_existing(path: &Path, force: bool) -> Result<(), PkiError> {
    if path.exists() && !force {
        return Err(PkiError::Exists {
            path: path.to_owned(),
        });
    }
    Ok(())
}

fn validity(params: &mut CertificateParams, now: OffsetDateTime, lifetime: Duration) {
    params.not_before = now - Duration::minutes(5);
    params.not_after = now + lifetime;
}

/// Creates the fleet CA (`ca.pem`, `ca.key`) in `dir`, valid for `lifetime`.
pub fn init(
    dir: &Path,
    fleet: &FleetId,
    lifetime: Duration,
    now: OffsetDateTime,
    force: bool,
) -> Result<PathBuf, PkiError> {
    let (cert_path, key_path) = (dir.join("ca.pem"), dir.join("ca.key"));
    refuse_existing(&key_path, force)?;
    let key = KeyPair::generate().map_err(cert_error("generating the CA key"))?;
    let mut params = CertificateParams::default();
    let mut name = DistinguishedName::new();
    name.push(DnType::CommonName, format!("sentinel fleet {fleet} CA"));
    name.push(DnType::OrganizationName, format!("sentinel/{fleet}"));
    params.distinguished_name = name;
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    validity(&mut params, now, lifetime);
    let cert = params
        .self_signed(&key)
        .map_err(cert_error("signing the CA"))?;
    write(&key_path, key.serialize_pem().as_bytes(), true)?;
    write(&cert_path, cert.pem().as_bytes(), false)?;
    Ok(cert_path)
}

/// Issues `identity` a key and a certificate signed by the CA in `dir`, valid for `lifetime`
/// (minutes for a test of expiry, a year for a robot); returns the certificate's path.
pub fn issue(
    dir: &Path,
    identity: &Identity,
    lifetime: Duration,
    now: OffsetDateTime,
    force: bool,
) -> Result<PathBuf, PkiError> {
    let (ca_cert, ca_key) = (dir.join("ca.pem"), dir.join("ca.key"));
    if !ca_key.exists() {
        return Err(PkiError::NoCa {
            dir: dir.to_owned(),
        });
    }
    let cn = identity.common_name();
    if cn.is_empty() || cn.len() > 64 || cn.contains(['/', '\\']) || cn.starts_with('.') {
        return Err(PkiError::BadName {
            name: cn,
            reason: "1-64 characters, no slashes, not starting with a dot".into(),
        });
    }
    let base = dir.join(identity.role()).join(&cn);
    let (cert_path, key_path) = (base.with_extension("pem"), base.with_extension("key"));
    refuse_existing(&key_path, force)?;

    let issuer_key = KeyPair::from_pem(&std::fs::read_to_string(&ca_key).map_err(io(&ca_key))?)
        .map_err(cert_error("reading the CA key"))?;
    let issuer = Issuer::from_ca_cert_pem(
        &std::fs::read_to_string(&ca_cert).map_err(io(&ca_cert))?,
        issuer_key,
    )
    .map_err(cert_error("reading the CA certificate"))?;

    let names = match identity {
        Identity::Router(names) if names.is_empty() => {
            vec!["localhost".to_owned(), "127.0.0.1".to_owned()]
        }
        Identity::Router(names) => names.clone(),
        _ => Vec::new(),
    };
    let mut params = CertificateParams::new(names.clone()).map_err(|e| PkiError::BadName {
        name: names.join(","),
        reason: e.to_string(),
    })?;
    let mut name = DistinguishedName::new();
    name.push(DnType::CommonName, cn.clone());
    params.distinguished_name = name;
    params.is_ca = IsCa::ExplicitNoCa;
    params.key_usages = vec![
        KeyUsagePurpose::DigitalSignature,
        KeyUsagePurpose::KeyEncipherment,
    ];
    params.extended_key_usages = match identity {
        // The router accepts connections and connects to other routers.
        Identity::Router(_) => vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ],
        _ => vec![ExtendedKeyUsagePurpose::ClientAuth],
    };
    params.use_authority_key_identifier_extension = true;
    validity(&mut params, now, lifetime);
    let key = KeyPair::generate().map_err(cert_error("generating the key"))?;
    let cert = params
        .signed_by(&key, &issuer)
        .map_err(cert_error(format!("signing {cn}'s certificate")))?;
    write(&key_path, key.serialize_pem().as_bytes(), true)?;
    write(&cert_path, cert.pem().as_bytes(), false)?;
    Ok(cert_path)
}

/// One certificate found in the PKI directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Issued {
    /// Its file.
    pub path: PathBuf,
    /// `ca`, `robots`, `trainer`, `router` or `operators`.
    pub role: String,
    /// Its subject's common name.
    pub common_name: String,
    /// Valid from, Unix seconds.
    pub not_before: i64,
    /// Valid until, Unix seconds.
    pub not_after: i64,
}

impl Issued {
    /// Whether it has expired at `now`.
    pub fn expired(&self, now: OffsetDateTime) -> bool {
        now.unix_timestamp() > self.not_after
    }
}

/// Every certificate in `dir`, the CA first, then by role and name.
pub fn list(dir: &Path) -> Result<Vec<Issued>, PkiError> {
    let mut paths = vec![(String::from("ca"), dir.join("ca.pem"))];
    for role in ["robots", "trainer", "router", "operators"] {
        let sub = dir.join(role);
        let Ok(entries) = std::fs::read_dir(&sub) else {
            continue;
        };
        let mut found: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "pem"))
            .collect();
        found.sort();
        paths.extend(found.into_iter().map(|p| (role.to_owned(), p)));
    }
    let mut issued = Vec::new();
    for (role, path) in paths {
        if !path.exists() {
            continue;
        }
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let unreadable = |detail: String| PkiError::Unreadable {
            path: path.clone(),
            detail,
        };
        let (_, pem) = x509_parser::pem::parse_x509_pem(text.as_bytes())
            .map_err(|e| unreadable(e.to_string()))?;
        let cert = pem.parse_x509().map_err(|e| unreadable(e.to_string()))?;
        let common_name = cert
            .subject()
            .iter_common_name()
            .next()
            .and_then(|cn| cn.as_str().ok())
            .unwrap_or_default()
            .to_owned();
        let (not_before, not_after) = (
            cert.validity().not_before.timestamp(),
            cert.validity().not_after.timestamp(),
        );
        issued.push(Issued {
            path,
            role,
            common_name,
            not_before,
            not_after,
        });
    }
    Ok(issued)
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt;

    use super::*;

    fn mode(path: &Path) -> u32 {
        std::fs::metadata(path).unwrap().permissions().mode() & 0o777
    }

    #[test]
    fn a_fleet_ca_issues_robots_a_trainer_a_router_and_operators_owner_only_keys() {
        let dir = tempfile::tempdir().unwrap();
        let pki = dir.path();
        let now = OffsetDateTime::now_utc();
        let fleet = FleetId::new("plant-a").unwrap();
        init(pki, &fleet, Duration::days(3650), now, false).unwrap();
        assert!(matches!(
            init(pki, &fleet, Duration::days(3650), now, false),
            Err(PkiError::Exists { .. })
        ));
        assert!(matches!(
            issue(
                &pki.join("nowhere"),
                &Identity::Trainer,
                Duration::days(1),
                now,
                false
            ),
            Err(PkiError::NoCa { .. })
        ));
        let arm = Identity::Robot(RobotId::new("arm-07").unwrap());
        issue(pki, &arm, Duration::days(365), now, false).unwrap();
        issue(pki, &Identity::Trainer, Duration::days(365), now, false).unwrap();
        issue(
            pki,
            &Identity::Router(vec!["router.plant-a".into()]),
            Duration::days(365),
            now,
            false,
        )
        .unwrap();
        issue(
            pki,
            &Identity::Operator("alice".into()),
            Duration::days(30),
            now,
            false,
        )
        .unwrap();
        assert!(matches!(
            issue(pki, &arm, Duration::days(365), now, false),
            Err(PkiError::Exists { .. })
        ));
        issue(pki, &arm, Duration::days(365), now, true).unwrap();
        for key in [
            "ca.key",
            "robots/arm-07.key",
            "trainer/trainer.key",
            "router/router.key",
            "operators/alice.key",
        ] {
            assert_eq!(mode(&pki.join(key)), 0o600, "{key}");
        }
        let listed = list(pki).unwrap();
        let names: Vec<(&str, &str)> = listed
            .iter()
            .map(|i| (i.role.as_str(), i.common_name.as_str()))
            .collect();
        assert_eq!(
            names,
            [
                ("ca", "sentinel fleet plant-a CA"),
                ("robots", "arm-07"),
                ("trainer", "trainer"),
                ("router", "router"),
                ("operators", "alice"),
            ]
        );
        let alice = &listed[4];
        assert_eq!(alice.not_after - now.unix_timestamp(), 30 * 86400);
        assert!(!alice.expired(now));
        assert!(alice.expired(now + Duration::days(31)));
        let bad = issue(
            pki,
            &Identity::Operator("../evil".into()),
            Duration::days(1),
            now,
            false,
        )
        .unwrap_err();
        assert!(matches!(bad, PkiError::BadName { .. }), "{bad}");
    }

    #[test]
    fn a_certificate_can_live_for_minutes_for_a_test_of_expiry() {
        let dir = tempfile::tempdir().unwrap();
        let pki = dir.path();
        let now = OffsetDateTime::now_utc();
        init(
            pki,
            &FleetId::new("plant-a").unwrap(),
            Duration::days(1),
            now,
            false,
        )
        .unwrap();
        let arm = Identity::Robot(RobotId::new("arm-07").unwrap());
        issue(pki, &arm, Duration::minutes(3), now, false).unwrap();
        let issued = &list(pki).unwrap()[1];
        assert_eq!(issued.not_after - now.unix_timestamp(), 180);
        assert!(!issued.expired(now + Duration::minutes(2)));
        assert!(issued.expired(now + Duration::minutes(4)));
    }
}
