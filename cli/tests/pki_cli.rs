//! `sentinel pki` end to end, its certificates checked by OpenSSL (a verifier we did not write).

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::path::Path;
use std::process::Command;

fn sentinel(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_sentinel"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "sentinel {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn openssl(args: &[&str]) -> String {
    let out = Command::new("openssl")
        .args(args)
        .output()
        .expect("openssl runs (scripts/test.sh installs it)");
    assert!(
        out.status.success(),
        "openssl {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn openssl_verifies_every_issued_certificate_against_the_fleet_ca_and_reads_its_identity() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("pki");
    let d = dir.to_str().unwrap();
    sentinel(&["pki", "init", "--dir", d, "--fleet", "plant-a"]);
    sentinel(&["pki", "issue", "--dir", d, "--robot", "arm-07"]);
    sentinel(&["pki", "issue", "--dir", d, "--trainer"]);
    sentinel(&[
        "pki",
        "issue",
        "--dir",
        d,
        "--router",
        "--name",
        "router.plant-a",
    ]);
    sentinel(&[
        "pki",
        "issue",
        "--dir",
        d,
        "--operator",
        "alice",
        "--days",
        "7",
    ]);
    let ca = dir.join("ca.pem");
    let check = |cert: &Path, cn: &str, purpose: &str| {
        let verified = openssl(&[
            "verify",
            "-CAfile",
            ca.to_str().unwrap(),
            "-purpose",
            purpose,
            cert.to_str().unwrap(),
        ]);
        assert!(verified.trim_end().ends_with("OK"), "{verified}");
        let subject = openssl(&["x509", "-in", cert.to_str().unwrap(), "-noout", "-subject"]);
        assert!(
            subject.contains(&format!("CN = {cn}")) || subject.contains(&format!("CN={cn}")),
            "{subject}"
        );
    };
    check(&dir.join("robots/arm-07.pem"), "arm-07", "sslclient");
    check(&dir.join("trainer/trainer.pem"), "trainer", "sslclient");
    check(&dir.join("router/router.pem"), "router", "sslserver");
    check(&dir.join("operators/alice.pem"), "alice", "sslclient");
    // A robot's certificate is no server certificate: the router's name cannot be faked with it.
    let out = Command::new("openssl")
        .args([
            "verify",
            "-CAfile",
            ca.to_str().unwrap(),
            "-purpose",
            "sslserver",
        ])
        .arg(dir.join("robots/arm-07.pem"))
        .output()
        .unwrap();
    assert!(
        !out.status.success(),
        "a robot certificate verified as a server"
    );
    // The key matches its certificate.
    let key_pub = openssl(&[
        "pkey",
        "-in",
        dir.join("robots/arm-07.key").to_str().unwrap(),
        "-pubout",
    ]);
    let cert_pub = openssl(&[
        "x509",
        "-in",
        dir.join("robots/arm-07.pem").to_str().unwrap(),
        "-noout",
        "-pubkey",
    ]);
    assert_eq!(key_pub, cert_pub);
    let listed = sentinel(&["pki", "list", "--dir", d]);
    for name in ["arm-07", "trainer", "router", "alice"] {
        assert!(listed.contains(name), "{listed}");
    }
}
