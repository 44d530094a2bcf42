//! Model updates: a received bundle becomes a ready [`Scorer`] or a typed rejection.
//!
//! Runs off the hot path (the caller uses a blocking task): verify signature and tensors, check
//! that this agent can run it (window, rate, channels), lay out the scorer. Only a model that
//! passed every step is stored and swapped in.

use std::sync::{Arc, OnceLock};

use sentinel_protocol::bundle::{BundleView, VerifyPolicy};
use sentinel_protocol::channels::JointMap;
use sentinel_protocol::{BundleError, FleetId, Rate, RejectReason, RobotId, TrustedKeys};
use sentinel_scorer::{Scorer, ScorerError, WindowScore};

/// Which values of the agent's frames a model reads, in the model's order (its reconstructed
/// channels, then its context), gathered into a buffer sized at load time.
#[derive(Debug, Clone)]
pub struct ColumnPick {
    columns: Vec<usize>,
    source_width: usize,
    /// The agent's frames are the model's inputs as they are: no copy.
    identity: bool,
    window: Vec<f32>,
}

impl ColumnPick {
    /// Picks `columns` (indices into frames of `source_width` values) for windows of `steps`.
    pub fn new(columns: Vec<usize>, source_width: usize, steps: usize) -> ColumnPick {
        let identity =
            columns.len() == source_width && columns.iter().enumerate().all(|(i, c)| i == *c);
        ColumnPick {
            window: if identity {
                Vec::new()
            } else {
                vec![0.0; steps * columns.len()]
            },
            columns,
            source_width,
            identity,
        }
    }

    /// The model's window out of a window of the agent's frames (frame-major).
    pub fn gather<'a>(&'a mut self, source: &'a [f32]) -> &'a [f32] {
        if self.identity {
            return source;
        }
        let width = self.columns.len();
        for (out, frame) in self
            .window
            .chunks_exact_mut(width)
            .zip(source.chunks_exact(self.source_width))
        {
            for (o, c) in out.iter_mut().zip(&self.columns) {
                *o = frame[*c];
            }
        }
        &self.window
    }
}

/// A verified model, ready to score.
#[derive(Debug)]
pub struct LoadedModel {
    /// The scorer, laid out.
    pub scorer: Scorer,
    /// What it reads of the agent's frames.
    pub pick: ColumnPick,
    /// The joint of each reconstructed channel (for the per-joint contribution gauges).
    pub joints: JointMap,
    /// Manifest version.
    pub version: u64,
    /// When the trainer made it, ns since the Unix epoch.
    pub created_at_ns: u64,
    /// The alarm threshold.
    pub threshold: f32,
}

impl LoadedModel {
    /// Scores a window of the agent's frames (`steps x` the agent's width, frame-major).
    pub fn score(&mut self, window: &[f32]) -> Result<WindowScore, ScorerError> {
        let picked = self.pick.gather(window);
        self.scorer.score(picked)
    }
}

/// A refused bundle.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("model v{version} rejected ({}): {detail}", reason.name())]
pub struct Rejection {
    /// The version it claimed (0 when unreadable).
    pub version: u64,
    /// Stable reason code.
    pub reason: RejectReason,
    /// The error message.
    pub detail: String,
    /// For [`RejectReason::NeedsUpgrade`]: the format the model needs.
    pub needs_format: Option<u8>,
}

impl Rejection {
    pub(crate) fn of_bundle(version: u64, error: &BundleError) -> Self {
        Rejection {
            version,
            reason: error.reason(),
            detail: error.to_string(),
            needs_format: match error {
                BundleError::NeedsUpgrade { needs, .. } => Some(*needs),
                _ => None,
            },
        }
    }
}

/// What a model must match to run on this agent.
#[derive(Debug, Clone)]
pub struct Compatibility {
    /// This robot's fleet.
    pub fleet: FleetId,
    /// This robot.
    pub robot: RobotId,
    /// Window length and stride, frames.
    pub window: (usize, usize),
    /// Frame rate.
    pub rate: Rate,
    /// The channels of this agent's frames, in order (its configured input set).
    pub channels: Vec<String>,
    /// The robot's joint names in axis order, once known (a ROS 2 source: configured, or
    /// learnt from the first message). A model trained on other joints is refused.
    pub joints: Arc<OnceLock<Vec<String>>>,
}

/// Verifies and lays out `bytes`. `min_version` is the current version + 1 for live updates,
/// `None` for the stored model at start-up.
pub fn load(
    bytes: &[u8],
    trusted: &TrustedKeys,
    compat: &Compatibility,
    min_version: Option<u64>,
) -> Result<LoadedModel, Rejection> {
    // Borrowed from the payload: a forged bundle costs no copy before its signature fails.
    let bundle = BundleView::from_bytes(bytes).map_err(|e| Rejection::of_bundle(0, &e))?;
    // Only the claimed version, for the rejection ack: nothing else of an unverified
    // manifest is decoded.
    let claimed = bundle.claimed_identity().map_or(0, |(_, version)| version);
    let verified = bundle
        .verify(
            trusted,
            &VerifyPolicy {
                fleet: Some(compat.fleet.clone()),
                robot: Some(compat.robot.clone()),
                min_version,
            },
        )
        .map_err(|e| Rejection::of_bundle(claimed, &e))?;
    let m = &verified.manifest;
    let incompatible = |detail: String| Rejection {
        version: m.version,
        reason: RejectReason::Incompatible,
        needs_format: None,
        detail,
    };
    let window = (m.window.length as usize, m.window.stride as usize);
    if window != compat.window || m.window.rate_hz.round() as u32 != compat.rate.hz() {
        return Err(incompatible(format!(
            "model windows {}x{} at {} Hz, this agent cuts {}x{} at {} Hz",
            window.0, window.1, m.window.rate_hz, compat.window.0, compat.window.1, compat.rate
        )));
    }
    if let Some(joints) = compat.joints.get() {
        if !m.joints.is_empty() && m.joints != *joints {
            return Err(incompatible(format!(
                "the model was trained on joints {:?}, this robot's are {:?} (axis 1 first)",
                m.joints, joints
            )));
        }
    }
    let columns = m.inputs().indices_in(&compat.channels).map_err(|e| {
        incompatible(format!(
            "the model reads channels this agent's frames lack: {e} (it has {})",
            compat.channels.join(", ")
        ))
    })?;
    let scorer = Scorer::from_bundle(&verified).map_err(|e| incompatible(e.to_string()))?;
    Ok(LoadedModel {
        pick: ColumnPick::new(columns, compat.channels.len(), window.0),
        joints: JointMap::of(&m.channels),
        version: m.version,
        created_at_ns: m.created_at_ns,
        threshold: m.calibration.threshold,
        scorer,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;
    use sentinel_protocol::bundle::UnsignedBundle;
    use sentinel_protocol::{test_util, TrainerKey};

    fn bundle(window: u32, key: &TrainerKey) -> Vec<u8> {
        let robot = RobotId::new("arm-01").unwrap();
        let manifest = test_util::manifest(robot, 3, window);
        let weights = test_util::random_weights(&manifest, &mut StdRng::seed_from_u64(1));
        UnsignedBundle::new(manifest, weights)
            .unwrap()
            .sign(key)
            .to_bytes()
    }

    fn compat() -> Compatibility {
        Compatibility {
            joints: Default::default(),
            fleet: FleetId::new("demo").unwrap(),
            robot: RobotId::new("arm-01").unwrap(),
            window: (30, 10),
            // test_util's manifests say 100 Hz whatever their window.
            rate: Rate::Hz100,
            channels: sentinel_protocol::InputSet::TorquesKinematics
                .channels()
                .all()
                .map(str::to_owned)
                .collect(),
        }
    }

    #[test]
    fn every_bad_bundle_is_a_typed_rejection_and_a_good_one_loads() {
        let key = TrainerKey::from_seed([7; 32]);
        let trusted = TrustedKeys::new([key.public_key()]);
        let reason = |bytes: &[u8], min| load(bytes, &trusted, &compat(), min).unwrap_err().reason;
        assert_eq!(reason(b"not a bundle", None), RejectReason::Malformed);
        let stranger = TrainerKey::from_seed([8; 32]);
        assert_eq!(
            reason(&bundle(30, &stranger), None),
            RejectReason::UntrustedKey
        );
        let mut tampered = bundle(30, &key);
        let n = tampered.len();
        tampered[n - 10] ^= 1;
        assert_eq!(reason(&tampered, None), RejectReason::BadSignature);
        assert_eq!(
            reason(&bundle(30, &key), Some(4)),
            RejectReason::StaleVersion
        );
        let other_fleet = Compatibility {
            fleet: FleetId::new("plant-b").unwrap(),
            ..compat()
        };
        let refused = load(&bundle(30, &key), &trusted, &other_fleet, None).unwrap_err();
        assert_eq!(refused.reason, RejectReason::WrongFleet);
        assert!(refused.detail.contains("plant-b"), "{}", refused.detail);
        let wrong_window = load(&bundle(75, &key), &trusted, &compat(), None).unwrap_err();
        assert_eq!(wrong_window.reason, RejectReason::Incompatible);
        assert_eq!(wrong_window.version, 3, "the claimed version is named");
        let model = load(&bundle(30, &key), &trusted, &compat(), Some(3)).unwrap();
        assert_eq!(model.version, 3);
        let torques_only = Compatibility {
            channels: sentinel_protocol::channels::standard_channel_names(),
            ..compat()
        };
        let robot = RobotId::new("arm-01").unwrap();
        let inputs = sentinel_protocol::InputSet::TorquesKinematics.channels();
        let manifest = test_util::with_inputs(test_util::manifest(robot, 3, 30), &inputs);
        let weights = test_util::random_weights(&manifest, &mut StdRng::seed_from_u64(1));
        let conditioned = UnsignedBundle::new(manifest, weights)
            .unwrap()
            .sign(&key)
            .to_bytes();
        let lacking = load(&conditioned, &trusted, &torques_only, None).unwrap_err();
        assert_eq!(lacking.reason, RejectReason::Incompatible);
        assert!(
            lacking.detail.contains("joint_position_1"),
            "{}",
            lacking.detail
        );
        assert!(load(&conditioned, &trusted, &compat(), None).is_ok());
    }

    #[test]
    fn a_model_needing_a_newer_format_is_refused_as_needs_upgrade_naming_the_format() {
        let key = TrainerKey::from_seed([6; 32]);
        let trusted = TrustedKeys::new([key.public_key()]);
        let robot = RobotId::new("arm-01").unwrap();
        let inputs = sentinel_protocol::InputSet::TorquesKinematics.channels();
        let mut manifest = test_util::with_inputs(test_util::manifest(robot, 3, 30), &inputs);
        manifest.min_format = sentinel_protocol::FORMAT_VERSION + 1;
        let weights = test_util::random_weights(&manifest, &mut StdRng::seed_from_u64(1));
        let bytes = UnsignedBundle::new(manifest.clone(), weights.clone())
            .unwrap()
            .sign(&key)
            .to_bytes();
        let refused = load(&bytes, &trusted, &compat(), None).unwrap_err();
        assert_eq!(refused.reason, RejectReason::NeedsUpgrade);
        assert_eq!(
            refused.needs_format,
            Some(sentinel_protocol::FORMAT_VERSION + 1)
        );
        assert_eq!(refused.version, 3);
        // The same model at this build's format runs.
        manifest.min_format = sentinel_protocol::FORMAT_VERSION;
        let runnable = UnsignedBundle::new(manifest, weights)
            .unwrap()
            .sign(&key)
            .to_bytes();
        assert!(load(&runnable, &trusted, &compat(), None).is_ok());
    }

    #[test]
    fn a_model_trained_on_other_joints_is_refused_once_the_robot_s_are_known() {
        let key = TrainerKey::from_seed([5; 32]);
        let trusted = TrustedKeys::new([key.public_key()]);
        let robot = RobotId::new("arm-01").unwrap();
        let joints = |names: &[&str]| names.iter().map(|n| (*n).to_owned()).collect::<Vec<_>>();
        let mut manifest = test_util::manifest(robot, 3, 30);
        manifest.joints = joints(&["shoulder", "elbow"]);
        let weights = test_util::random_weights(&manifest, &mut StdRng::seed_from_u64(1));
        let bytes = UnsignedBundle::new(manifest, weights)
            .unwrap()
            .sign(&key)
            .to_bytes();
        // Joints not known yet (no message so far): nothing to compare.
        let c = compat();
        assert!(load(&bytes, &trusted, &c, None).is_ok());
        c.joints.set(joints(&["elbow", "shoulder"])).unwrap();
        let refused = load(&bytes, &trusted, &c, None).unwrap_err();
        assert_eq!(refused.reason, RejectReason::Incompatible);
        assert!(
            refused.detail.contains("\"elbow\", \"shoulder\""),
            "{}",
            refused.detail
        );
        let same = compat();
        same.joints.set(joints(&["shoulder", "elbow"])).unwrap();
        assert!(load(&bytes, &trusted, &same, None).is_ok());
    }

    #[test]
    fn a_torque_only_model_reads_the_torques_out_of_wider_frames() {
        // Frames of 3 values, the model reads columns 2 and 0.
        let mut pick = ColumnPick::new(vec![2, 0], 3, 2);
        assert_eq!(
            pick.gather(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
            &[3.0, 1.0, 6.0, 4.0]
        );
        let mut same = ColumnPick::new(vec![0, 1, 2], 3, 2);
        let frames = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(same.gather(&frames).as_ptr(), frames.as_ptr(), "no copy");
    }
}
