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
