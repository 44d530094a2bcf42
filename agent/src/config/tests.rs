//! The configuration's checks and the deploy example.

mod checks {
    use super::super::*;

    #[test]
    fn a_clock_offset_is_finite_and_within_ten_years() {
        assert_eq!(clock_offset_ns(-7200.0).unwrap(), -7_200_000_000_000);
        assert_eq!(clock_offset_ns(0.25).unwrap(), 250_000_000);
        for bad in [
            f64::NAN,
            f64::INFINITY,
            -f64::INFINITY,
            3.2e8,
            -3.2e8,
            f64::MAX,
        ] {
            let refused = clock_offset_ns(bad).unwrap_err();
            assert!(
                refused.to_string().contains("clock_offset_s"),
                "{bad}: {refused}"
            );
        }
    }

    #[test]
    fn a_partial_file_takes_defaults_and_unknown_keys_are_refused() {
        let config: AgentConfig = toml::from_str(
            "robot = \"arm-07\"\n[source]\nkind = \"parquet\"\npath = \"x.parquet\"\n",
        )
        .unwrap();
        assert_eq!(config.robot.as_str(), "arm-07");
        assert_eq!(config.rate_hz, Rate::Hz100);
        assert!(matches!(config.source, SourceConfig::Parquet { .. }));
        assert!(toml::from_str::<AgentConfig>("robt = \"x\"").is_err());
    }

    #[test]
    fn a_ros2_source_reads_joint_states_and_says_what_it_needs() {
        let config: AgentConfig = toml::from_str(
            "inputs = \"joint-state\"\n[source]\nkind = \"ros2\"\nlayout = \"bridge\"\ntopic = \"/arm/joint_states\"\n",
        )
        .unwrap();
        config.validate().unwrap();
        assert_eq!(config.layout(), ChannelLayout::Set(InputSet::JointState));
        // The default inputs (torques with target torques) are not in a JointState.
        let torques: AgentConfig = toml::from_str("[source]\nkind = \"ros2\"\n").unwrap();
        let err = torques.validate().unwrap_err().to_string();
        assert!(err.contains("joint-state"), "{err}");
        let wildcard: AgentConfig = toml::from_str(
            "inputs = \"joint-state\"\n[source]\nkind = \"ros2\"\ntopic = \"joint*\"\n",
        )
        .unwrap();
        assert!(wildcard.validate().is_err());
        let five: AgentConfig = toml::from_str(
            "inputs = \"joint-state\"\n[source]\nkind = \"ros2\"\njoints = [\"a\", \"b\", \"c\", \"d\", \"e\"]\n",
        )
        .unwrap();
        assert!(five
            .validate()
            .unwrap_err()
            .to_string()
            .contains("5 joints"));
    }

    #[test]
    fn bad_values_are_typed_errors() {
        let err = toml::from_str::<AgentConfig>("rate_hz = 33").unwrap_err();
        assert!(
            err.to_string().contains("expected one of 100, 50, 25, 10"),
            "{err}"
        );
        let config = AgentConfig {
            speed: 0.0,
            ..AgentConfig::default()
        };
        assert!(matches!(
            config.validate(),
            Err(ConfigError::Invalid { field: "speed", .. })
        ));
        let config = AgentConfig {
            trusted_keys: vec!["zz".into()],
            ..AgentConfig::default()
        };
        assert!(config.validate().is_err());
    }
}

mod deploy_files {
    /// The example in deploy/ is what the docs point to: it must keep loading.
    #[test]
    fn the_deploy_example_loads() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/agent.toml");
        let config = super::super::AgentConfig::from_file(&path).unwrap();
        assert_eq!(config.robot.as_str(), "arm-07");
        assert_eq!(config.trusted_keys.len(), 1);
        let metrics = config.metrics_addr.expect("the example serves /metrics");
        assert!(metrics.ip().is_loopback(), "shipped on loopback: {metrics}");
        let zenoh = &config.zenoh;
        assert!(zenoh.is_mutual_tls_only(), "mutual TLS: {zenoh:?}");
    }

    /// The ROS 2 example: the robot graph's session apart from the fleet's, joints named.
    #[test]
    fn the_ros2_deploy_example_loads() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/agent-ros2.toml");
        let config = super::super::AgentConfig::from_file(&path).unwrap();
        assert!(
            config.zenoh.is_mutual_tls_only(),
            "the fleet's link stays mutual TLS"
        );
        let super::super::SourceConfig::Ros2(ros2) = &config.source else {
            panic!("a ros2 source: {:?}", config.source);
        };
        assert_eq!(
            ros2.address().key_expr().unwrap(),
            "0/joint_states/sensor_msgs::msg::dds_::JointState_/*"
        );
        assert_eq!(config.configured_joints().unwrap().len(), 6);
        assert_eq!(ros2.zenoh.connect, ["tcp/127.0.0.1:7447"]);
        ros2.zenoh.to_config().unwrap();
    }
}
