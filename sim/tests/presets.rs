//! The named spreads: `home` is the spread the defaults were designed on, unchanged; each other
//! preset changes what it names and nothing else, reproduces from its seed, and still runs
//! plausible cycles of every category.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::RobotId;
use sentinel_sim::arm::ArmModel;
use sentinel_sim::trajectory::{Action, Program};
use sentinel_sim::{Anomaly, Category, Preset, RobotProfile, RobotSim, SimOptions};

fn robot(preset: Preset, seed: u64) -> RobotProfile {
    RobotProfile::draw(
        RobotId::new("arm-01").unwrap(),
        preset,
        &mut StdRng::seed_from_u64(seed),
    )
}

#[test]
fn home_is_the_spread_the_defaults_were_designed_on() {
    let id = RobotId::new("arm-01").unwrap();
    for seed in 0..5 {
        let home = robot(Preset::Home, seed);
        assert_eq!(
            home,
            RobotProfile::sample(id.clone(), &mut StdRng::seed_from_u64(seed))
        );
        assert_eq!(home.program, Program::HOME);
        assert_eq!(home.controller_arm, home.arm);
        assert!(home.fixture.is_none() && home.offset_memory == 0.0);
    }
    assert_eq!("home".parse::<Preset>(), Ok(Preset::Home));
    assert_eq!(Preset::default(), Preset::Home);
    let err = "office".parse::<Preset>().unwrap_err().to_string();
    assert!(err.contains("home, builds, sensing, wide"), "{err}");
}

#[test]
fn each_preset_changes_what_it_names_and_keeps_the_rest() {
    for seed in 0..5 {
        let home = robot(Preset::Home, seed);
        let builds = robot(Preset::Builds, seed);
        assert_ne!(builds.arm, ArmModel::cobot(), "the build's masses moved");
        assert_eq!(
            builds.controller_arm,
            ArmModel::cobot(),
            "the controller keeps the datasheet"
        );
        assert_ne!(builds.program, Program::HOME);
        assert_ne!(builds.drives, home.drives);
        assert_eq!(
            (builds.fixture, builds.offset_drift_nm),
            (None, home.offset_drift_nm),
            "builds leave sensing alone"
        );

        let sensing = robot(Preset::Sensing, seed);
        assert_eq!(
            (sensing.arm, sensing.drives, sensing.program),
            (home.arm, home.drives, home.program),
            "sensing leaves the build alone"
        );
        assert!(sensing.fixture.is_some() && sensing.offset_memory > 0.0);
        assert!(sensing.sensors.iter().all(|s| s.a.colour > 0.0));

        let wide = robot(Preset::Wide, seed);
        assert!(wide.fixture.is_some() && wide.arm != ArmModel::cobot());
    }
}

fn cycle(
    profile: &RobotProfile,
    seed: u64,
    category: Category,
    noise: bool,
) -> sentinel_sim::Sample {
    let mut sim = RobotSim::new(
        profile.clone(),
        seed,
        SimOptions {
            noise,
            ..SimOptions::default()
        },
    );
    let plan = sim.next_plan();
    let carry = plan.window_of(Action::Carry).unwrap();
    let anomaly = Anomaly::draw(category, 0.6, carry, &mut StdRng::seed_from_u64(seed));
    sim.run_plan(&plan, anomaly)
}

#[test]
fn a_seed_and_a_preset_reproduce_the_frames() {
    for preset in Preset::ALL {
        let profile = robot(preset, 9);
        let a = cycle(&profile, 9, Category::Normal, true);
        let b = cycle(&profile, 9, Category::Normal, true);
        assert_eq!(a, b, "{preset}");
    }
}

#[test]
fn every_preset_runs_plausible_cycles_of_every_category() {
    for preset in Preset::ALL {
        for seed in 0..3 {
            let profile = robot(preset, seed);
            for category in std::iter::once(Category::Normal).chain(Category::ANOMALIES) {
                let sample = cycle(&profile, seed, category, true);
                assert!(sample.frames.len() > 700, "{preset} {category:?}");
                for f in &sample.frames {
                    for tau in f.torques() {
                        assert!(
                            tau.is_finite() && tau.abs() < 150.0,
                            "{preset} seed {seed} {category:?}: {tau} N m"
                        );
                    }
                }
                // The rest pose's gravity torque on axis 2 stays the arm class's (~+29 N m).
                let rest = f64::from(sample.frames[0].torques()[2]);
                assert!(
                    (18.0..40.0).contains(&rest),
                    "{preset} seed {seed}: axis 2 at rest {rest}"
                );
            }
        }
    }
}

#[test]
fn a_resonant_mount_rings_in_the_torques_without_swamping_them() {
    let sensing = robot(Preset::Sensing, 4);
    let still = RobotProfile {
        fixture: None,
        ..sensing.clone()
    };
    let ringing = cycle(&sensing, 4, Category::Normal, false);
    let quiet = cycle(&still, 4, Category::Normal, false);
    let biggest = ringing
        .frames
        .iter()
        .zip(&quiet.frames)
        .flat_map(|(a, b)| a.torques().into_iter().zip(b.torques()))
        .map(|(a, b)| f64::from((a - b).abs()))
        .fold(0.0, f64::max);
    assert!(
        (0.01..3.0).contains(&biggest),
        "the mount moves the torques by at most {biggest} N m"
    );
}

#[test]
fn a_faults_onset_is_when_it_first_acts_on_the_arm() {
    use sentinel_sim::robot::anomaly_onset_s;
    let mut sim = RobotSim::new(robot(Preset::Home, 1), 1, SimOptions::default());
    let plan = sim.next_plan();
    let carry = plan.window_of(Action::Carry).unwrap();
    let grasp = plan.window_of(Action::Grasp).unwrap();
    let mut rng = StdRng::seed_from_u64(2);
    for category in Category::ANOMALIES {
        let anomaly = Anomaly::draw(category, 0.5, carry, &mut rng).unwrap();
        let onset = anomaly_onset_s(&plan, &anomaly);
        match anomaly {
            Anomaly::Collision { contact, .. } => assert_eq!(onset, contact.start_s),
            Anomaly::LosingCan { .. } => assert!(onset > carry.0 && onset < carry.1, "{onset}"),
            Anomaly::MissCan | Anomaly::CanWeight { .. } | Anomaly::InvalidGripPosition { .. } => {
                assert!(
                    onset > grasp.0 && onset < grasp.1,
                    "{category:?} at {onset}"
                )
            }
            _ => assert_eq!(onset, 0.0, "{category:?} acts all cycle"),
        }
    }
}
