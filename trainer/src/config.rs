//! The trainer's configuration: a TOML file, overridden by command-line flags.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use sentinel_model::calibration::{ErrorRule, FamilyScale, HoldOut, ScoringOptions, ThresholdRule};
use sentinel_net::ZenohArgs;
use sentinel_protocol::scoring::MAX_SMOOTHING_WINDOWS;
use sentinel_protocol::{FleetId, InputSet, Rate, RobotId};
use serde::{Deserialize, Serialize};

use crate::invalid_setting::{check, InvalidSetting};

pub use crate::admission::Enrollment;

/// Why a trainer config file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("reading {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a trainer config (TOML syntax, an unknown key, a wrong type).
    #[error("{}: {source}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// What the TOML reader said.
        source: toml::de::Error,
    },
    /// A setting is outside its range.
    #[error(transparent)]
    Invalid(#[from] InvalidSetting),
}

/// Which burn backend trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// burn's `flex` CPU backend.
    #[default]
    Cpu,
    /// burn's `wgpu` backend (built with the `wgpu` feature).
    Wgpu,
}

/// How long a robot's stored data is kept. Whatever the limits, the files holding the
/// newest frames that retraining reads (`training.max_cycles` cycles, or the first model's)
/// are never deleted, so the defaults can only cost data that no training would read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Retention {
    /// Store files older than this (by their last write) are deleted, days.
    pub max_age_days: f64,
    /// A robot's store files beyond this size are deleted, oldest first, GiB.
    pub max_gib_per_robot: f64,
    /// Model bundles kept per robot in the registry: the newest this many, plus whatever is
    /// current, in shadow, among the two newest production versions or an open rollout's
    /// rollback target (`registry::prune`). Older versions keep their record, not their bundle.
    pub model_versions_kept: usize,
}

impl Default for Retention {
    fn default() -> Self {
        Retention {
            max_age_days: 30.0,
            max_gib_per_robot: 20.0,
            model_versions_kept: 8,
        }
    }
}

impl Retention {
    /// `max_age_days` as a duration (past what a duration holds: forever).
    pub fn max_age(&self) -> std::time::Duration {
        std::time::Duration::try_from_secs_f64(self.max_age_days * 86_400.0)
            .unwrap_or(std::time::Duration::MAX)
    }

    /// `max_gib_per_robot` in bytes.
    pub fn max_bytes(&self) -> u64 {
        (self.max_gib_per_robot * (1u64 << 30) as f64) as u64
    }
}

/// When a robot's model is (re)trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Triggers {
    /// Seconds of frames that make one training sample ("cycle"): the continuous stream is cut
    /// into pieces of this length, like voraus-AD's one-cycle samples.
    pub cycle_s: f64,
    /// The first model is trained once this many normal cycles are stored.
    pub first_model_after_cycles: usize,
    /// Retrain every this many seconds (`None`: never periodically).
    pub periodic_s: Option<f64>,
    /// Drift: retrain when the mean anomaly score of the robot's recent normal windows, scored
    /// by its current model, exceeds this (calibration normals average 0 by construction).
    pub drift_bound: f32,
    /// Recent windows the drift check scores.
    pub drift_windows: usize,
    /// Seconds between drift checks of one robot.
    pub drift_check_s: f64,
    /// Seconds after a training before the next drift or periodic one may start.
    pub cooldown_s: f64,
}

impl Default for Triggers {
    fn default() -> Self {
        Triggers {
            cycle_s: 10.0,
            first_model_after_cycles: 60,
            periodic_s: None,
            drift_bound: 1.5,
            drift_windows: 120,
            drift_check_s: 30.0,
            cooldown_s: 120.0,
        }
    }
}

/// Training hyper-parameters on top of the paper's preset for the rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainingSettings {
    /// What the models read: `torques` (the paper), `torques+kinematics` (the default:
    /// conditioned on joint positions and velocities) or `torques+kinematics+target`. Chunks
    /// lacking these channels are refused.
    pub inputs: InputSet,
    /// Robots whose models read another input set than `inputs`, e.g.
    /// `robot_inputs = { arm-09 = "joint-state" }` for a ROS 2 arm (its agent streams a
    /// JointState: efforts, positions, velocities).
    pub robot_inputs: std::collections::BTreeMap<RobotId, InputSet>,
    /// Share of training windows whose torques the encoder does not see (1 = the model scores
    /// from the context alone, the default; 0 = the paper). Ignored for `inputs = "torques"`.
    pub torque_masking: f64,
    /// Epochs (the paper: 15).
    pub epochs: usize,
    /// Samples (cycles) per optimizer step (the paper: 8).
    pub batch_samples: usize,
    /// Train on at most this many of the most recent normal cycles.
    pub max_cycles: usize,
    /// Share of the cycles held out for calibration.
    pub calibration_fraction: f64,
    /// Which cycles: `random` (seeded) or `newest` (the latest state of the robot).
    pub calibration_holdout: HoldOut,
    /// Threshold rule: `tail:RATE` (the default, `tail:0.0001`), `far:RATE` or `fixed:AS`.
    pub threshold: ThresholdRule,
    /// Scoring option: `total` (the paper), `worst-channel`, `worst-channel+ripple`,
    /// `worst-channel+ripple+bias`, `worst-channel+ripple+band` or
    /// `worst-channel+ripple+band+shape` (the default).
    pub error_score: ErrorRule,
    /// Scoring option: windows averaged per score (1 = off, the paper).
    pub smoothing_windows: u32,
    /// Scoring option: `tail` (the rule's statistics matched at the tail of the calibration
    /// windows; the default) or `spread` (by standard deviation alone).
    pub family_scale: FamilyScale,
    /// Seed of the training.
    pub seed: u64,
    /// Shards each batch is split into, trained on parallel threads (the same step up to the
    /// order of float sums).
    pub shards: usize,
    /// Nice level of the training threads, 0 to 19 (10 by default): training is background
    /// work and yields the CPU to ingest, publishing and anything else on the machine (a
    /// demo's agents). The trainer's own config sets it; a rollout's training keeps it.
    pub nice: i32,
}

impl Default for TrainingSettings {
    fn default() -> Self {
        TrainingSettings {
            inputs: sentinel_model::pipeline::FitOptions::RECOMMENDED_INPUTS,
            robot_inputs: Default::default(),
            torque_masking: sentinel_model::pipeline::FitOptions::RECOMMENDED_TORQUE_MASKING,
            epochs: 15,
            batch_samples: sentinel_model::training::TrainingConfig::RECOMMENDED_BATCH_SAMPLES,
            max_cycles: 300,
            calibration_fraction: 0.2,
            calibration_holdout: HoldOut::default(),
            threshold: ThresholdRule::default(),
            error_score: ScoringOptions::RECOMMENDED.error,
            smoothing_windows: ScoringOptions::RECOMMENDED.smoothing_windows,
            family_scale: ScoringOptions::RECOMMENDED.family_scale,
            seed: 42,
            shards: sentinel_model::training::TrainingConfig::DEFAULT_SHARDS,
            nice: 10,
        }
    }
}

impl TrainingSettings {
    /// The demo's fast preset: a first model from a minute and a half of data in seconds.
    /// Its calibration sets are small (a few cycles), too small to standardize 24 per-channel
    /// statistics reliably, so it keeps the paper's single total-error score.
    pub fn fast() -> TrainingSettings {
        TrainingSettings {
            epochs: 8,
            batch_samples: 1,
            max_cycles: 40,
            error_score: ErrorRule::Total,
            ..TrainingSettings::default()
        }
    }
}

/// Everything a trainer needs to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainerConfig {
    /// Fleet served.
    pub fleet: FleetId,
    /// Zenoh role and endpoints.
    pub zenoh: ZenohArgs,
    /// Where stores, registry and bundles live.
    pub data_dir: PathBuf,
    /// The ed25519 signing key file (`sentinel-trainer keygen` writes one).
    pub key_file: PathBuf,
    /// Public keys (hex) of this trainer's earlier signing keys: bundles they signed are still
    /// read back, served and rolled back to (re-signed with the current key) after a key
    /// rotation, so no robot loses its model or has to retrain (deploy/README.md).
    pub previous_keys: Vec<String>,
    /// Address of `/metrics` (`None`: no endpoint).
    pub metrics_addr: Option<SocketAddr>,
    /// Training backend.
    pub backend: Backend,
    /// Frame rate of the fleet's data, Hz: 100, 50, 25 or 10.
    pub rate_hz: Rate,
    /// At most this many trainings at once.
    pub max_concurrent: usize,
    /// At most this many robots waiting for a training.
    pub queue_capacity: usize,
    /// Chunks per MCAP file before it is finished and a new one started.
    pub rotate_chunks: usize,
    /// Retrain triggers.
    pub triggers: Triggers,
    /// Hyper-parameters.
    pub training: TrainingSettings,
    /// How long stored data is kept.
    pub retention: Retention,
    /// Which robots' data is accepted, and how fast.
    pub enrollment: Enrollment,
    /// Whether retrains go to shadow first, and when a candidate is promoted
    /// ([`crate::promotion`]).
    pub shadow: crate::promotion::ShadowPolicy,
    /// The success and error conditions of a staged rollout ([`crate::rollout`]).
    pub rollout: RolloutSettings,
    /// Alarm clips ([`crate::clips`]).
    pub clips: crate::clips::ClipSettings,
}

impl Default for TrainerConfig {
    fn default() -> Self {
        TrainerConfig {
            fleet: FleetId::new("demo").expect("a valid literal id"),
            zenoh: ZenohArgs {
                connect: vec!["tcp/127.0.0.1:7447".into()],
                ..ZenohArgs::default()
            },
            data_dir: PathBuf::from("sentinel-trainer-data"),
            key_file: PathBuf::from("trainer.key"),
            previous_keys: Vec::new(),
            metrics_addr: Some(SocketAddr::from(([127, 0, 0, 1], 9100))),
            backend: Backend::Cpu,
            rate_hz: Rate::Hz100,
            max_concurrent: 1,
            queue_capacity: 1024,
            rotate_chunks: 1200,
            triggers: Triggers::default(),
            training: TrainingSettings::default(),
            retention: Retention::default(),
            enrollment: Enrollment::default(),
            shadow: Default::default(),
            rollout: Default::default(),
            clips: Default::default(),
        }
    }
}

impl TrainerConfig {
    /// Reads a TOML file (missing fields take their defaults).
    pub fn from_file(path: &Path) -> Result<TrainerConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        let config: TrainerConfig = toml::from_str(&text).map_err(|source| ConfigError::Parse {
            path: path.to_owned(),
            source,
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Checks ranges the type system cannot.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        check(self.max_concurrent >= 1, "max_concurrent", || {
            "must be >= 1".into()
        })?;
        check(self.queue_capacity >= 1, "queue_capacity", || {
            "must be >= 1".into()
        })?;
        check(self.rotate_chunks >= 1, "rotate_chunks", || {
            "must be >= 1".into()
        })?;
        self.enrollment.validate()?;
        self.shadow.validate()?;
        self.clips.validate()?;
        let ro = &self.rollout;
        for (name, v) in [
            ("ack_timeout_s", ro.ack_timeout_s),
            ("soak_s", ro.soak_s),
            ("max_alarm_rate_jump", ro.max_alarm_rate_jump),
            ("baseline_s", ro.baseline_s),
        ] {
            check(
                v.is_finite() && v > 0.0,
                &format!("[rollout] {name}"),
                || format!("must be above 0, got {v}"),
            )?;
        }
        if let Err(e) = sentinel_protocol::TrustedKeys::from_hex(&self.previous_keys) {
            check(false, "previous_keys", || {
                format!("must be trainer public keys: {e}")
            })?;
        }
        let t = &self.triggers;
        check(t.cycle_s > 1.0, "triggers.cycle_s", || {
            "must be above 1 s".into()
        })?;
        check(
            t.first_model_after_cycles >= 2,
            "triggers.first_model_after_cycles",
            || "must be >= 2 (train and calibrate)".into(),
        )?;
        check(self.training.epochs >= 1, "training.epochs", || {
            "must be >= 1".into()
        })?;
        check(
            (0..=19).contains(&self.training.nice),
            "training.nice",
            || format!("must be 0..=19, got {}", self.training.nice),
        )?;
        let r = &self.retention;
        check(
            r.max_age_days.is_finite() && r.max_age_days > 0.0,
            "retention.max_age_days",
            || format!("must be above 0, got {}", r.max_age_days),
        )?;
        check(
            r.max_gib_per_robot.is_finite() && r.max_gib_per_robot > 0.0,
            "retention.max_gib_per_robot",
            || format!("must be above 0, got {}", r.max_gib_per_robot),
        )?;
        check(
            r.model_versions_kept >= 1,
            "retention.model_versions_kept",
            || "must be >= 1 (the current version's bundle is always kept)".into(),
        )?;
        let masking = self.training.torque_masking;
        check(
            (0.0..=1.0).contains(&masking),
            "training.torque_masking",
            || format!("must be a share in 0..=1, got {masking}"),
        )?;
        check(
            (1..=MAX_SMOOTHING_WINDOWS).contains(&self.training.smoothing_windows),
            "training.smoothing_windows",
            || format!("must be 1..={MAX_SMOOTHING_WINDOWS}"),
        )
    }

    /// The input set `robot`'s models read (`[training] robot_inputs`, else `inputs`).
    pub fn inputs_of(&self, robot: &RobotId) -> InputSet {
        self.training
            .robot_inputs
            .get(robot)
            .copied()
            .unwrap_or(self.training.inputs)
    }

    /// This config with `training` in place of its own (what a rollout's trainings read),
    /// checked as a whole; the input sets stay this config's.
    pub fn with_training(
        &self,
        training: &TrainingSettings,
    ) -> Result<TrainerConfig, InvalidSetting> {
        let config = TrainerConfig {
            training: TrainingSettings {
                inputs: self.training.inputs,
                robot_inputs: self.training.robot_inputs.clone(),
                nice: self.training.nice,
                ..training.clone()
            },
            ..self.clone()
        };
        config.validate()?;
        Ok(config)
    }

    /// Frames per training cycle.
    pub fn cycle_frames(&self) -> usize {
        (self.triggers.cycle_s * self.rate_hz.hz() as f64).round() as usize
    }
}

/// The `[rollout]` settings: the success and error conditions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RolloutSettings {
    /// Seconds a robot's agent has to answer its new version (accept it as a candidate or as
    /// production) before that is an error.
    pub ack_timeout_s: f64,
    /// Seconds a cohort must run its new versions, error-free, before the next one starts.
    pub soak_s: f64,
    /// Alarms per robot-hour since going live, over the same robots' rate before the rollout,
    /// above which the cohort fails.
    pub max_alarm_rate_jump: f64,
    /// Fewer alarms than this never trip the alarm-rate condition.
    pub min_alarms_for_jump: u64,
    /// The window before the rollout whose alarms are its baseline, seconds.
    pub baseline_s: f64,
}

impl Default for RolloutSettings {
    fn default() -> Self {
        RolloutSettings {
            ack_timeout_s: 120.0,
            soak_s: 600.0,
            max_alarm_rate_jump: 3.0,
            min_alarms_for_jump: 3,
            baseline_s: 86_400.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ros2_robot_can_read_the_joint_state_set_while_the_fleet_reads_torques() {
        let c: TrainerConfig = toml::from_str(
            "[training]\ninputs = \"torques\"\nrobot_inputs = { arm-09 = \"joint-state\" }\n",
        )
        .unwrap();
        let robot = |id| RobotId::new(id).unwrap();
        assert_eq!(c.inputs_of(&robot("arm-09")), InputSet::JointState);
        assert_eq!(c.inputs_of(&robot("arm-01")), InputSet::Torques);
        let bad =
            toml::from_str::<TrainerConfig>("[training]\nrobot_inputs = { arm-09 = \"pose\" }\n");
        assert!(bad.unwrap_err().to_string().contains("joint-state"));
    }

    #[test]
    fn a_partial_file_takes_defaults_and_bad_values_are_refused() {
        let c: TrainerConfig =
            toml::from_str("[triggers]\nfirst_model_after_cycles = 9\n[training]\nepochs = 3\n")
                .unwrap();
        assert_eq!(c.triggers.first_model_after_cycles, 9);
        assert_eq!(c.training.epochs, 3);
        assert!(c.validate().is_ok());
        assert!(toml::from_str::<TrainerConfig>("bogus = 1").is_err());
        // Values the types cannot hold are refused when the file is parsed, with the field
        // and the valid values named; ranges the types cannot express by validate().
        let bad_values = [
            ("rate_hz = 7", "expected one of 100, 50, 25, 10"),
            (
                "[training]\nerror_score = \"loudest-channel\"",
                "worst-channel+ripple",
            ),
            ("[training]\ncalibration_holdout = \"oldest\"", "newest"),
            ("[training]\nthreshold = \"far:2\"", "far:RATE"),
        ];
        for (text, expected) in bad_values {
            let err = toml::from_str::<TrainerConfig>(text)
                .unwrap_err()
                .to_string();
            assert!(err.contains(expected), "{text}: {err}");
        }
        for value in ["0", "17"] {
            let c: TrainerConfig =
                toml::from_str(&format!("[training]\nsmoothing_windows = {value}\n")).unwrap();
            let err = c.validate().unwrap_err().to_string();
            assert!(err.contains("smoothing_windows"), "{value}: {err}");
        }
        for value in ["-0.1", "1.5", "nan"] {
            let c: TrainerConfig =
                toml::from_str(&format!("[training]\ntorque_masking = {value}\n")).unwrap();
            let err = c.validate().unwrap_err().to_string();
            assert!(err.contains("torque_masking"), "{value}: {err}");
        }
        let err = toml::from_str::<TrainerConfig>("[training]\ninputs = \"torques+pose\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("torques+kinematics+target"), "{err}");
        assert_eq!(
            TrainerConfig::default().training.error_score,
            ErrorRule::WorstChannelRippleBandOrShape
        );
        assert_eq!(TrainingSettings::fast().error_score, ErrorRule::Total);
    }
}

#[cfg(test)]
mod deploy_files {
    /// The example in deploy/ is what the docs point to: it must keep loading.
    #[test]
    fn the_deploy_example_loads() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/trainer.toml");
        let config = super::TrainerConfig::from_file(&path).unwrap();
        assert_eq!(config.triggers.first_model_after_cycles, 60);
        let metrics = config.metrics_addr.expect("the example serves /metrics");
        assert!(metrics.ip().is_loopback(), "shipped on loopback: {metrics}");
        let zenoh = &config.zenoh;
        assert!(zenoh.is_mutual_tls_only(), "mutual TLS: {zenoh:?}");
        let robots = config
            .enrollment
            .robots
            .expect("the deployed trainer lists its robots");
        assert!(
            robots.iter().any(|r| r.as_str() == "arm-07"),
            "deploy/agent.toml's robot"
        );
    }
}

#[cfg(test)]
mod router_config {
    /// deploy/zenoh/router.json5 is zenohd's format: it must load with the zenoh we build
    /// against (through the one place configs are built), and say scouting off itself.
    #[test]
    fn the_deploy_router_config_loads_with_scouting_off() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh/router.json5");
        let args = sentinel_net::ZenohArgs {
            mode: sentinel_net::config::Mode::Router,
            listen: vec!["tls/127.0.0.1:7447".into()],
            config_file: Some(path.clone()),
            ..Default::default()
        };
        let config = args.to_config().unwrap();
        assert_eq!(config.get_json("access_control/enabled").unwrap(), "true");
        let json = |key: &str| -> serde_json::Value {
            serde_json::from_str(&config.get_json(key).unwrap()).unwrap()
        };
        assert_eq!(
            json("listen/endpoints"),
            serde_json::json!(["tls/127.0.0.1:7447"])
        );
        // Without --listen, `sentinel router --zenoh-config` listens where the file says.
        let from_file = sentinel_net::ZenohArgs {
            listen: Vec::new(),
            ..args.clone()
        };
        let endpoints = from_file.to_config().unwrap();
        assert_eq!(
            endpoints.get_json("listen/endpoints").unwrap(),
            r#"["tls/0.0.0.0:7447"]"#
        );
        assert_eq!(json("transport/link/tls/enable_mtls"), true);
        assert_eq!(json("transport/link/tls/close_link_on_expiration"), true);
        for field in [
            "root_ca_certificate",
            "listen_certificate",
            "listen_private_key",
        ] {
            let path = json(&format!("transport/link/tls/{field}"));
            assert!(
                path.as_str()
                    .is_some_and(|p| p.starts_with("/etc/sentinel/pki/")),
                "{field}"
            );
        }
        let text: String = std::fs::read_to_string(&path)
            .unwrap()
            .split_whitespace()
            .collect();
        assert!(text.contains("multicast:{enabled:false}"), "{text}");
        assert!(text.contains("gossip:{enabled:false}"), "{text}");
        let bound = sentinel_net::config::MAX_MESSAGE_BYTES.to_string();
        assert!(
            text.contains(&format!("max_message_size:{bound}")),
            "the file states the protocol's bound itself (zenohd reads it): {bound}"
        );
    }

    /// The file's access control is what `sentinel acl` generates for the robots that
    /// deploy/trainer.toml enrolls (and operator `operator`): the two cannot drift apart.
    #[test]
    fn the_deploy_router_admits_exactly_the_enrolled_robots() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy");
        let trainer = super::TrainerConfig::from_file(&dir.join("trainer.toml")).unwrap();
        let who = sentinel_net::acl::FleetIdentities {
            fleet: trainer.fleet.clone(),
            robots: trainer.enrollment.robots.clone().unwrap(),
            trainer: "trainer".into(),
            operators: vec!["operator".into()],
        };
        let generated = sentinel_net::acl::router_access_control(&who);
        let access_control = |args: sentinel_net::ZenohArgs, acl: Option<&str>| {
            let mut config = args.to_config().unwrap();
            if let Some(acl) = acl {
                config.insert_json5("access_control", acl).unwrap();
            }
            let text = config.get_json("access_control").unwrap();
            serde_json::from_str::<serde_json::Value>(&text).unwrap()
        };
        let loopback = || {
            sentinel_net::ZenohArgs::plain_loopback(
                sentinel_net::config::Mode::Router,
                &["tcp/127.0.0.1:7447".into()],
                &[],
            )
        };
        let from_file = access_control(
            sentinel_net::ZenohArgs {
                config_file: Some(dir.join("zenoh/router.json5")),
                ..loopback()
            },
            None,
        );
        let expected = access_control(loopback(), Some(&generated.to_string()));
        assert_eq!(
            from_file, expected,
            "regenerate deploy/zenoh/router.json5's access_control with `sentinel acl`"
        );
    }
}
