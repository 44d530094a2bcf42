//! Bundle verification: each kind of damage is rejected with its own error.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::bundle::{MadeMask, WindowSpec};
use sentinel_protocol::test_util;
use sentinel_protocol::{
    expected_tensors, Architecture, BundleError, FleetId, Manifest, ModelBundle, RejectReason,
    RobotId, TrainerKey, TrustedKeys, UnsignedBundle, VerifyPolicy, Weights,
};
use sentinel_protocol::{ChannelStats, ErrorScore, Rate};

fn key() -> TrainerKey {
    TrainerKey::from_seed([1; 32])
}

fn trusted() -> TrustedKeys {
    TrustedKeys::new([key().public_key()])
}

fn parts(window_len: u32) -> (Manifest, Weights) {
    let mut rng = StdRng::seed_from_u64(42);
    let manifest = test_util::manifest(RobotId::new("arm-01").unwrap(), 5, window_len);
    let weights = test_util::random_weights(&manifest, &mut rng);
    (manifest, weights)
}

fn signed(manifest: Manifest, weights: Weights) -> Vec<u8> {
    UnsignedBundle::new_unchecked(manifest, weights)
        .sign(&key())
        .to_bytes()
}

fn verify(bytes: &[u8], policy: &VerifyPolicy) -> Result<(), BundleError> {
    ModelBundle::from_bytes(bytes)?
        .verify(&trusted(), policy)
        .map(|_| ())
}

#[test]
fn the_published_window_lengths_are_the_papers_windows_per_rate() {
    let window = |hz| {
        Rate::from_hz(hz)
            .ok()
            .map(|r| r.paper_window())
            .map(|w| (w.length, w.stride, w.rate_hz))
    };
    assert_eq!(window(100), Some((150, 50, 100.0)));
    assert_eq!(window(50), Some((150, 50, 50.0)));
    assert_eq!(window(25), Some((75, 25, 25.0)));
    assert_eq!(window(10), Some((30, 10, 10.0)));
    assert_eq!(window(60), None);
}

#[test]
fn a_good_bundle_verifies_at_every_published_window_length() {
    for t in [30, 75, 150] {
        let (m, w) = parts(t);
        let bytes = UnsignedBundle::new(m.clone(), w.clone())
            .unwrap()
            .sign(&key())
            .to_bytes();
        let v = ModelBundle::from_bytes(&bytes)
            .unwrap()
            .verify(
                &trusted(),
                &VerifyPolicy {
                    fleet: Some(m.fleet.clone()),
                    robot: Some(m.robot.clone()),
                    min_version: Some(5),
                },
            )
            .unwrap();
        assert_eq!(v.manifest, m);
        assert_eq!(v.weights, w);
        assert_eq!(v.signer, key().public_key());
        // 16 LSTM, 4 head, 8 MAF and 2 reconstruction tensors.
        assert_eq!(v.weights.len(), 30);
    }
}

#[test]
fn the_generator_has_the_published_parameter_count() {
    let (m, _) = parts(150);
    let specs = expected_tensors(&m.architecture, 12, 0, 150);
    let dense: usize = specs
        .iter()
        .filter(|s| s.mask.is_none())
        .map(|s| s.shape.iter().product::<usize>())
        .sum();
    assert_eq!(dense, 19_548, "LSTM and linear parameters of the spec");
    let maf_nonzero: usize = specs
        .iter()
        .filter_map(|s| {
            s.mask.map(|mask| {
                (0..150 * 150)
                    .filter(|k| mask.allows(k / 150, k % 150))
                    .count()
            })
        })
        .sum();
    assert_eq!(
        maf_nonzero,
        4 * (150 * 149 / 2 + 150 * 151 / 2),
        "= 90,000 as the spec says"
    );
    assert_eq!(maf_nonzero, 90_000);
}

/// A one-channel, width-2 generator over 3 steps: the bundle is small enough (about 1 kB) to
/// flip every one of its bits' neighbours.
fn tiny_parts() -> (Manifest, Weights) {
    let mut m = test_util::manifest(RobotId::new("arm-01").unwrap(), 5, 3);
    m.architecture = Architecture {
        hidden_size: 2,
        latent_size: 2,
        flows: 1,
        lstm_layers: 1,
    };
    m.channels.truncate(1);
    m.normalization.mean.truncate(1);
    m.normalization.std.truncate(1);
    let w = test_util::random_weights(&m, &mut StdRng::seed_from_u64(3));
    (m, w)
}

#[test]
fn a_flipped_byte_anywhere_is_rejected() {
    let (m, w) = tiny_parts();
    let bytes = signed(m, w);
    assert!(bytes.len() < 4096, "{} bytes", bytes.len());
    let mut seen = std::collections::BTreeSet::new();
    for i in 0..bytes.len() {
        if i == 2 {
            continue; // the format byte: framing, not signed content (below)
        }
        for bit in [0x01u8, 0x80] {
            let mut damaged = bytes.clone();
            damaged[i] ^= bit;
            match verify(&damaged, &VerifyPolicy::default()) {
                Ok(()) => panic!("byte {i} flipped with {bit:#x} still verifies"),
                Err(e) => {
                    seen.insert(e.reason().name());
                }
            }
        }
    }
    // The format byte says how the envelope is framed, and the envelope of a bundle is alike
    // in every readable format (the signature covers the manifest and weights, never the
    // framing): an older (6) or newer (135) format byte frames the same signed model.
    for (format, verifies) in [(6u8, true), (135, true), (5, false)] {
        let mut reframed = bytes.clone();
        reframed[2] = format;
        assert_eq!(
            verify(&reframed, &VerifyPolicy::default()).is_ok(),
            verifies,
            "format byte {format}"
        );
    }
    // Damage inside the signed contents is a bad signature, in the signer an untrusted key,
    // in the framing a decode error.
    for reason in ["bad_signature", "untrusted_key", "malformed"] {
        assert!(seen.contains(reason), "{seen:?}");
    }
}

#[test]
fn a_flip_inside_the_weights_is_a_bad_signature() {
    let (m, w) = parts(30);
    let bytes = signed(m, w);
    let mid = bytes.len() / 2; // deep inside the safetensors data
    let mut damaged = bytes.clone();
    damaged[mid] ^= 0x10;
    assert_eq!(
        verify(&damaged, &VerifyPolicy::default()),
        Err(BundleError::BadSignature)
    );
}

#[test]
fn a_wrong_key_is_untrusted() {
    let (m, w) = parts(30);
    let other = TrainerKey::from_seed([2; 32]);
    let bytes = UnsignedBundle::new(m, w).unwrap().sign(&other).to_bytes();
    let err = verify(&bytes, &VerifyPolicy::default()).unwrap_err();
    assert_eq!(
        err,
        BundleError::UntrustedKey {
            signer: other.public_key().to_string()
        }
    );
    assert_eq!(err.reason(), RejectReason::UntrustedKey);
    // With no trusted key at all, nothing verifies.
    let b = ModelBundle::from_bytes(&bytes).unwrap();
    assert!(b
        .verify(&TrustedKeys::default(), &VerifyPolicy::default())
        .is_err());
}

#[test]
fn a_missing_tensor_is_named() {
    let (m, mut w) = parts(30);
    w.remove("decoder.lstm.bias_hh_l1").unwrap();
    assert_eq!(
        verify(&signed(m.clone(), w.clone()), &VerifyPolicy::default()),
        Err(BundleError::MissingTensor {
            name: "decoder.lstm.bias_hh_l1".into()
        })
    );
    // The builder refuses it too, so a trainer cannot ship it.
    assert!(matches!(
        UnsignedBundle::new(m, w),
        Err(BundleError::MissingTensor { .. })
    ));
}

#[test]
fn a_wrong_shape_is_named_with_both_shapes() {
    let (m, mut w) = parts(30);
    let t = w.remove("encoder.lstm.weight_ih_l0").unwrap();
    w.insert("encoder.lstm.weight_ih_l0", vec![12, 96], t.data)
        .unwrap();
    assert_eq!(
        verify(&signed(m, w), &VerifyPolicy::default()),
        Err(BundleError::WrongShape {
            name: "encoder.lstm.weight_ih_l0".into(),
            expected: vec![96, 12],
            found: vec![12, 96],
        })
    );
}

#[test]
fn maf_weights_of_another_window_length_are_a_wrong_shape() {
    let (m, _) = parts(30);
    let (_, w75) = parts(75);
    assert!(matches!(
        verify(&signed(m, w75), &VerifyPolicy::default()),
        Err(BundleError::WrongShape { .. })
    ));
}

#[test]
fn an_older_version_is_stale() {
    let (m, w) = parts(30);
    let bytes = signed(m, w);
    let policy = |min| VerifyPolicy {
        min_version: Some(min),
        ..Default::default()
    };
    assert!(verify(&bytes, &policy(5)).is_ok());
    assert_eq!(
        verify(&bytes, &policy(6)),
        Err(BundleError::StaleVersion {
            found: 5,
            minimum: 6
        })
    );
}

#[test]
fn another_robots_bundle_is_refused() {
    let (m, w) = parts(30);
    let policy = VerifyPolicy {
        robot: Some(RobotId::new("arm-02").unwrap()),
        ..Default::default()
    };
    assert!(matches!(
        verify(&signed(m, w), &policy),
        Err(BundleError::WrongRobot { .. })
    ));
}

#[test]
fn another_fleets_bundle_is_refused_by_name() {
    let (m, w) = parts(30);
    let mine = VerifyPolicy {
        fleet: Some(m.fleet.clone()),
        ..Default::default()
    };
    assert!(verify(&signed(m.clone(), w.clone()), &mine).is_ok());
    let policy = VerifyPolicy {
        fleet: Some(FleetId::new("plant-b").unwrap()),
        ..Default::default()
    };
    let refused = verify(&signed(m, w), &policy).unwrap_err();
    assert!(
        matches!(&refused, BundleError::WrongFleet { expected, found }
            if expected.as_str() == "plant-b" && found.as_str() == "demo"),
        "{refused}"
    );
    assert_eq!(
        refused.reason(),
        sentinel_protocol::RejectReason::WrongFleet
    );
}

#[test]
fn unmasked_maf_weights_are_refused() {
    let (m, mut w) = parts(30);
    let name = "encoder.maf.made_layers.2.encoder.weight";
    // (4, 4) is on the diagonal: forbidden by the strict mask, allowed by the decoder's.
    w.get_mut(name).unwrap().data[4 * 30 + 4] = 0.5;
    assert!(!MadeMask::StrictlyUpper.allows(4, 4) && MadeMask::Upper.allows(4, 4));
    assert_eq!(
        verify(&signed(m, w), &VerifyPolicy::default()),
        Err(BundleError::MaskViolation {
            name: name.into(),
            row: 4,
            col: 4
        })
    );
}

fn stats(n: usize, mu: f32, sigma: f32) -> ChannelStats {
    ChannelStats {
        mu: vec![mu; n],
        sigma: vec![sigma; n],
    }
}

#[test]
fn nan_weights_extra_tensors_and_bad_manifests_are_refused() {
    let (m, mut w) = parts(30);
    w.get_mut("decoder.reconstruction.bias").unwrap().data[3] = f32::NAN;
    assert_eq!(
        verify(&signed(m.clone(), w), &VerifyPolicy::default()),
        Err(BundleError::NonFinite {
            name: "decoder.reconstruction.bias".into(),
            index: 3
        })
    );

    let (_, mut w) = parts(30);
    w.insert("discriminator.0.weight", vec![1], vec![0.0])
        .unwrap();
    assert!(matches!(
        verify(&signed(m.clone(), w), &VerifyPolicy::default()),
        Err(BundleError::UnexpectedTensor { .. })
    ));

    let (_, w) = parts(30);
    let mut bad = m.clone();
    bad.calibration.sigma = 0.0;
    let err = verify(&signed(bad, w), &VerifyPolicy::default()).unwrap_err();
    assert!(matches!(err, BundleError::BadManifest(_)), "{err:?}");
    assert_eq!(err.reason(), RejectReason::BadManifest);

    // Scoring rules an agent could not apply: per-channel statistics of the wrong length, a
    // zero channel sigma, smoothing outside 1..=16.
    let n = m.channels.len();
    let bad_rules = [
        (ErrorScore::WorstChannel(stats(n - 1, 1.0, 1.0)), 1),
        (ErrorScore::WorstChannel(stats(n, 1.0, 0.0)), 1),
        (ErrorScore::WorstChannel(stats(n, f32::NAN, 1.0)), 1),
        (
            ErrorScore::WorstChannelOrRipple {
                l1: stats(n, 1.0, 1.0),
                ripple: stats(n, 1.0, -1.0),
            },
            1,
        ),
        (ErrorScore::Total, 0),
        (ErrorScore::Total, 17),
    ];
    for (rule, smoothing) in bad_rules {
        let (_, w) = parts(30);
        let mut bad = m.clone();
        bad.calibration.error_score = rule.clone();
        bad.calibration.smoothing_windows = smoothing;
        let err = verify(&signed(bad, w), &VerifyPolicy::default()).unwrap_err();
        assert!(
            matches!(err, BundleError::BadManifest(_)),
            "{rule:?} smoothing {smoothing}: {err:?}"
        );
    }
    let (_, w) = parts(30);
    let mut good = m;
    good.calibration.error_score = ErrorScore::WorstChannelOrRipple {
        l1: stats(n, 1.0, 0.5),
        ripple: stats(n, 0.1, 0.05),
    };
    good.calibration.smoothing_windows = 16;
    let verified = ModelBundle::from_bytes(&signed(good.clone(), w))
        .unwrap()
        .verify(&trusted(), &VerifyPolicy::default())
        .unwrap();
    assert_eq!(verified.manifest.calibration, good.calibration);
}

/// A conditioned manifest with its weights.
fn conditioned_parts() -> (Manifest, Weights) {
    let inputs = sentinel_protocol::InputSet::TorquesKinematics.channels();
    let manifest = test_util::with_inputs(
        test_util::manifest(RobotId::new("arm-01").unwrap(), 5, 30),
        &inputs,
    );
    let weights = test_util::random_weights(&manifest, &mut StdRng::seed_from_u64(4));
    (manifest, weights)
}

#[test]
fn a_conditioned_bundle_verifies_and_its_context_widens_both_lstms() {
    let (m, w) = conditioned_parts();
    let bytes = UnsignedBundle::new(m.clone(), w)
        .unwrap()
        .sign(&key())
        .to_bytes();
    let v = ModelBundle::from_bytes(&bytes)
        .unwrap()
        .verify(&trusted(), &VerifyPolicy::default())
        .unwrap();
    assert_eq!(v.manifest.inputs().width(), 24);
    let read = |name: &str| v.weights.get(name).unwrap().shape.clone();
    assert_eq!(
        read("encoder.lstm.weight_ih_l0"),
        vec![96, 24],
        "[x_t, c_t]"
    );
    assert_eq!(
        read("decoder.lstm.weight_ih_l0"),
        vec![96, 36],
        "[z_t, c_t]"
    );
    assert_eq!(
        read("decoder.reconstruction.weight"),
        vec![12, 24],
        "only x is rebuilt"
    );
    // The same weights under a torque-only manifest do not fit.
    let (torques, _) = parts(30);
    assert!(matches!(
        UnsignedBundle::new(torques, v.weights.clone()),
        Err(BundleError::WrongShape { .. })
    ));
}

#[test]
fn unknown_missing_and_duplicate_channel_names_are_refused_by_name() {
    use sentinel_protocol::codec::InvalidMessage;
    use sentinel_protocol::ChannelError;
    let refused = |edit: &dyn Fn(&mut Manifest)| {
        let (mut m, w) = conditioned_parts();
        edit(&mut m);
        let bytes = signed(m, w);
        match verify(&bytes, &VerifyPolicy::default()) {
            Err(BundleError::BadManifest(InvalidMessage::Channels(e))) => e,
            other => panic!("expected a channel error, got {other:?}"),
        }
    };
    assert_eq!(
        refused(&|m| m.context_channels[0] = "elbow_angle_1".into()),
        ChannelError::Unknown {
            name: "elbow_angle_1".into()
        }
    );
    assert_eq!(
        refused(&|m| m.context_channels[1] = "torque_sensor_a_1".into()),
        ChannelError::Duplicate {
            name: "torque_sensor_a_1".into()
        }
    );
    assert!(matches!(
        refused(&|m| m.channels.clear()),
        ChannelError::Count {
            role: "reconstructed",
            ..
        }
    ));
    // A context channel missing from the names: the normalization no longer matches them.
    let (mut m, w) = conditioned_parts();
    m.context_channels.pop();
    assert!(matches!(
        verify(&signed(m, w), &VerifyPolicy::default()),
        Err(BundleError::BadManifest(InvalidMessage::LengthMismatch {
            field: "normalization.mean",
            ..
        }))
    ));
}

#[test]
fn weights_are_plain_safetensors() {
    // The weights part is a standard safetensors file: 8-byte little-endian header length,
    // then a JSON header naming every tensor with dtype F32 and its PyTorch shape.
    let (_, w) = parts(30);
    let bytes = w.to_safetensors();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let t = &header["encoder.maf.made_layers.0.decoder.weight"];
    assert_eq!(t["dtype"], "F32");
    assert_eq!(t["shape"], serde_json::json!([30, 30]));
    assert_eq!(Weights::from_safetensors(&bytes).unwrap(), w);
}

#[test]
fn the_claimed_identity_reads_two_fields_and_nothing_of_the_lists_after_them() {
    let (m, w) = tiny_parts();
    let (robot, version) = (m.robot.clone(), m.version);
    let good = ModelBundle::from_bytes(&signed(m, w)).unwrap();
    assert_eq!(good.claimed_identity(), Some((robot.clone(), version)));

    // A forged manifest: a robot and a version, then bytes that are no manifest (where a full
    // decode reads on, a hostile list length would make it allocate). The claimed identity
    // stops after the version.
    let mut manifest = postcard::to_stdvec(&(robot.clone(), 9u64)).unwrap();
    manifest.extend([0xFF, 0xFF, 0xFF, 0xFF, 0x01]);
    let signer = TrainerKey::from_seed([3; 32]).public_key();
    let bytes = test_util::forged_bundle(manifest, &signer);
    let forged = ModelBundle::from_bytes(&bytes).unwrap();
    assert_eq!(forged.claimed_identity(), Some((robot.clone(), 9)));
    assert!(forged.unverified_manifest().is_err());
    assert!(forged.verify(&trusted(), &VerifyPolicy::default()).is_err());

    // The empty-names manifest (64 M one-byte names in 64 MiB): its claimed identity reads,
    // and a trusted signer's name with a bad signature is refused before anything else.
    let hostile = test_util::empty_names_manifest(&robot, 11, 1 << 20);
    assert!((1 << 20) - 64 <= hostile.len() && hostile.len() <= 1 << 20);
    type UpToNames = (
        RobotId,
        u64,
        FleetId,
        u64,
        Architecture,
        WindowSpec,
        Vec<String>,
    );
    let (fields, rest) = postcard::take_from_bytes::<UpToNames>(&hostile).unwrap();
    assert!(
        rest.is_empty() && fields.6.len() > (1 << 20) - 128,
        "nearly 1 M empty names"
    );
    let key = TrainerKey::from_seed([4; 32]);
    let forged =
        ModelBundle::from_bytes(&test_util::forged_bundle(hostile, &key.public_key())).unwrap();
    assert_eq!(forged.claimed_identity(), Some((robot, 11)));
    let decoded = forged.unverified_manifest();
    assert!(
        matches!(&decoded, Err(BundleError::Malformed { .. })),
        "a full decode reads the names (and then finds no more fields): {decoded:?}"
    );
    assert!(matches!(
        forged.verify(
            &TrustedKeys::new([key.public_key()]),
            &VerifyPolicy::default()
        ),
        Err(BundleError::BadSignature)
    ));
}

#[test]
fn a_model_needing_a_newer_format_is_refused_as_needs_upgrade_after_its_signature() {
    let (mut m, w) = tiny_parts();
    m.min_format = sentinel_protocol::FORMAT_VERSION;
    let runnable = signed(m.clone(), w.clone());
    assert!(verify(&runnable, &VerifyPolicy::default()).is_ok());
    let bundle = ModelBundle::from_bytes(&runnable).unwrap();
    assert_eq!(
        bundle.min_format().unwrap(),
        sentinel_protocol::FORMAT_VERSION
    );

    m.min_format = sentinel_protocol::FORMAT_VERSION + 1;
    let newer = signed(m, w);
    let err = verify(&newer, &VerifyPolicy::default()).unwrap_err();
    assert_eq!(
        err,
        BundleError::NeedsUpgrade {
            version: 5,
            needs: sentinel_protocol::FORMAT_VERSION + 1,
            speaks: sentinel_protocol::FORMAT_VERSION
        }
    );
    assert_eq!(err.reason(), RejectReason::NeedsUpgrade);
    assert!(err.to_string().contains("upgrade the agent"), "{err}");
    // Untrusted first: nobody learns what format a forger's model claims to need.
    let foreign = ModelBundle::from_bytes(&newer)
        .unwrap()
        .verify(
            &TrustedKeys::new([TrainerKey::from_seed([9; 32]).public_key()]),
            &VerifyPolicy::default(),
        )
        .unwrap_err();
    assert_eq!(foreign.reason(), RejectReason::UntrustedKey);
}
