//! Model updates: a received bundle becomes a ready [`Scorer`] or a typed rejection.
//!
//! Runs off the hot path (the caller uses a blocking task): verify signature and tensors, check
//! that this agent can run it (window, rate, channels), lay out the scorer. Only a model that
//! passed every step is stored and swapped in.

use sentinel_protocol::bundle::VerifyPolicy;
use sentinel_protocol::{ModelBundle, Rate, RejectReason, RobotId, TrustedKeys, CHANNEL_NAMES};
use sentinel_scorer::Scorer;

/// A verified model, ready to score.
#[derive(Debug)]
pub struct LoadedModel {
    /// The scorer, laid out.
    pub scorer: Scorer,
    /// Manifest version.
    pub version: u64,
    /// When the trainer made it, ns since the Unix epoch.
    pub created_at_ns: u64,
    /// The alarm threshold.
    pub threshold: f32,
}

/// A refused bundle.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("model v{version} rejected ({}): {detail}", reason.as_str())]
pub struct Rejection {
    /// The version it claimed (0 when unreadable).
    pub version: u64,
    /// Stable reason code.
    pub reason: RejectReason,
    /// The error message.
    pub detail: String,
}

/// What a model must match to run on this agent.
#[derive(Debug, Clone)]
pub struct Compatibility {
    /// This robot.
    pub robot: RobotId,
    /// Window length and stride, frames.
    pub window: (usize, usize),
    /// Frame rate.
    pub rate: Rate,
}

/// Verifies and lays out `bytes`. `min_version` is the current version + 1 for live updates,
/// `None` for the stored model at start-up.
pub fn load(
    bytes: &[u8],
    trusted: &TrustedKeys,
    compat: &Compatibility,
    min_version: Option<u64>,
) -> Result<LoadedModel, Rejection> {
    let bundle = ModelBundle::from_bytes(bytes).map_err(|e| Rejection {
        version: 0,
        reason: e.reason(),
        detail: e.to_string(),
    })?;
    let claimed = bundle.unverified_manifest().map(|m| m.version).unwrap_or(0);
    let verified = bundle
        .verify(
            trusted,
            &VerifyPolicy {
                robot: Some(compat.robot.clone()),
                min_version,
            },
        )
        .map_err(|e| Rejection {
            version: claimed,
            reason: e.reason(),
            detail: e.to_string(),
        })?;
    let m = &verified.manifest;
    let incompatible = |detail: String| Rejection {
        version: m.version,
        reason: RejectReason::Incompatible,
        detail,
    };
    let window = (m.window.length as usize, m.window.stride as usize);
    if window != compat.window || m.window.rate_hz.round() as u32 != compat.rate.hz() {
        return Err(incompatible(format!(
            "model windows {}x{} at {} Hz, this agent cuts {}x{} at {} Hz",
            window.0, window.1, m.window.rate_hz, compat.window.0, compat.window.1, compat.rate
        )));
    }
    if m.channels
        .iter()
        .map(String::as_str)
        .ne(CHANNEL_NAMES.iter().copied())
    {
        return Err(incompatible(format!(
            "model channels {:?} are not the standard torque channels",
            m.channels
        )));
    }
    let scorer = Scorer::from_bundle(&verified).map_err(|e| incompatible(e.to_string()))?;
    Ok(LoadedModel {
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
            robot: RobotId::new("arm-01").unwrap(),
            window: (30, 10),
            // test_util's manifests say 100 Hz whatever their window.
            rate: Rate::Hz100,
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
        let wrong_window = load(&bundle(75, &key), &trusted, &compat(), None).unwrap_err();
        assert_eq!(wrong_window.reason, RejectReason::Incompatible);
        assert_eq!(wrong_window.version, 3, "the claimed version is named");
        let model = load(&bundle(30, &key), &trusted, &compat(), Some(3)).unwrap();
        assert_eq!(model.version, 3);
    }
}
