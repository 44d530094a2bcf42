//! Every anomaly changes the torques where and when its mechanism says, and nowhere else.
//! Each case runs the same robot, seed and cycle twice with noise off, once normal, once with
//! the anomaly, and compares frame by frame.

#![allow(clippy::unwrap_used)] // tests fail loudly by design
#![allow(clippy::needless_range_loop)] // joint-indexed loops read like the mechanism

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::RobotId;
use sentinel_sim::anomaly::{Anomaly, Category};
use sentinel_sim::trajectory::{Action, CyclePlan};
use sentinel_sim::{RobotProfile, RobotSim, Sample, SimOptions};

const EXACT: f64 = 1e-9;

fn pair(category: Category, seed: u64) -> (CyclePlan, Anomaly, Sample, Sample) {
    let profile = RobotProfile::nominal(RobotId::new("arm-01").unwrap());
    let options = SimOptions {
        rate_hz: 100.0,
        noise: false,
    };
    let mut normal = RobotSim::new(profile.clone(), 7, options);
    let mut faulty = RobotSim::new(profile, 7, options);
    let plan = normal.next_plan();
    assert_eq!(plan, faulty.next_plan());
    let carry = plan.window_of(Action::Carry).unwrap();
    let anomaly = Anomaly::draw(category, 1.0, carry, &mut StdRng::seed_from_u64(seed)).unwrap();
    assert_eq!(anomaly.category(), category);
    (
        plan.clone(),
        anomaly,
        normal.run_plan(&plan, None),
        faulty.run_plan(&plan, Some(anomaly)),
    )
}

/// Per joint: the frames where sensor A differs, and where sensor B differs.
fn changed(a: &Sample, b: &Sample, tol: f64) -> Vec<(Vec<usize>, Vec<usize>)> {
    (0..6)
        .map(|j| {
            let mut da = Vec::new();
            let mut db = Vec::new();
            for (k, (x, y)) in a.frames.iter().zip(&b.frames).enumerate() {
                if (x.sensor_a[j] - y.sensor_a[j]).abs() > tol {
                    da.push(k);
                }
                if (x.sensor_b[j] - y.sensor_b[j]).abs() > tol {
                    db.push(k);
                }
            }
            (da, db)
        })
        .collect()
}

fn frame_of(t: f64) -> usize {
    (t * 100.0).ceil() as usize
}

#[test]
fn extra_friction_changes_only_its_axis_and_only_in_motion() {
    let (_, anomaly, n, f) = pair(Category::AxisFriction, 1);
    let Anomaly::AxisFriction { axis, .. } = anomaly else {
        unreachable!()
    };
    let c = changed(&n, &f, EXACT);
    for j in 0..6 {
        assert_eq!(!c[j].0.is_empty(), j == axis, "joint {j}");
    }
    // Friction needs motion: during the grasp dwell nothing changes.
    for k in &c[axis].0 {
        assert!(f.frames[*k].action != Action::Grasp && f.frames[*k].action != Action::Release);
    }
}

#[test]
fn an_axis_weight_loads_only_the_joints_that_carry_its_link() {
    let (_, anomaly, n, f) = pair(Category::AxisWeight, 2);
    let Anomaly::AxisWeight { link, .. } = anomaly else {
        unreachable!()
    };
    let c = changed(&n, &f, EXACT);
    for j in (link + 1)..6 {
        assert!(
            c[j].0.is_empty() && c[j].1.is_empty(),
            "joint {j} beyond link {link} changed"
        );
    }
    assert!((1..=link.min(2)).any(|j| !c[j].0.is_empty()));
}

#[test]
fn collisions_act_only_during_contact_and_only_on_joints_before_the_contact() {
    for (category, seed) in [
        (Category::CollisionFoam, 3),
        (Category::CollisionCables, 4),
        (Category::CollisionCardboard, 5),
    ] {
        let (_, anomaly, n, f) = pair(category, seed);
        let Anomaly::Collision { contact, .. } = anomaly else {
            unreachable!()
        };
        let c = changed(&n, &f, EXACT);
        let (start, end) = (
            frame_of(contact.start_s),
            frame_of(contact.start_s + contact.duration_s),
        );
        let mut any = false;
        for j in 0..6 {
            for k in &c[j].0 {
                assert!(
                    (start..end).contains(k),
                    "{category:?}: joint {j} frame {k} outside contact {start}..{end}"
                );
                any = true;
            }
            if j > contact.link {
                assert!(
                    c[j].0.is_empty(),
                    "{category:?}: joint {j} beyond the contact link"
                );
            }
        }
        assert!(any, "{category:?} changed nothing");
        // Sensor B lags: its effect decays right after contact instead of stopping.
        let late = changed(&n, &f, 1e-3);
        for (j, (_, db)) in late.iter().enumerate() {
            assert!(
                db.iter().all(|k| *k < end + 20),
                "{category:?}: joint {j} B still differs"
            );
        }
    }
}

#[test]
fn can_anomalies_act_only_while_the_can_should_be_held() {
    for (category, seed) in [
        (Category::MissCan, 6),
        (Category::LosingCan, 7),
        (Category::CanWeight, 8),
        (Category::InvalidGripPosition, 9),
    ] {
        let (plan, anomaly, n, f) = pair(category, seed);
        let (g0, g1) = plan.window_of(Action::Grasp).unwrap();
        let (r0, r1) = plan.window_of(Action::Release).unwrap();
        let from = match anomaly {
            Anomaly::LosingCan { at_fraction } => {
                let (c0, c1) = plan.window_of(Action::Carry).unwrap();
                c0 + at_fraction * (c1 - c0)
            }
            _ => g0 + 0.6 * (g1 - g0),
        };
        let until = r0 + 0.4 * (r1 - r0);
        let c = changed(&n, &f, EXACT);
        let mut any = false;
        for (j, (da, _)) in c.iter().enumerate() {
            for k in da {
                assert!(
                    (frame_of(from)..frame_of(until)).contains(k),
                    "{category:?}: joint {j} frame {k} outside {from:.2}..{until:.2} s"
                );
                any = true;
            }
        }
        assert!(any, "{category:?} changed nothing");
    }
}

#[test]
fn miscommutation_shows_only_on_the_motor_side_sensor_of_its_axis() {
    let (_, anomaly, n, f) = pair(Category::Miscommutation, 10);
    let Anomaly::Miscommutation { axis, .. } = anomaly else {
        unreachable!()
    };
    let c = changed(&n, &f, EXACT);
    for j in 0..6 {
        assert!(c[j].0.is_empty(), "sensor A of joint {j} changed");
        assert_eq!(!c[j].1.is_empty(), j == axis, "sensor B of joint {j}");
    }
}

#[test]
fn a_dragging_cable_pulls_only_on_the_joints_up_to_the_forearm() {
    let (_, _, n, f) = pair(Category::Entangled, 11);
    let c = changed(&n, &f, EXACT);
    assert!(!c[1].0.is_empty() || !c[2].0.is_empty());
    for j in 3..6 {
        assert!(c[j].0.is_empty(), "joint {j}");
    }
}

#[test]
fn a_wobbling_platform_shakes_every_frame_but_subtly() {
    let (_, _, n, f) = pair(Category::WobblingStation, 12);
    let c = changed(&n, &f, EXACT);
    assert!(c[1].0.len() > n.frames.len() / 2);
    let worst = n
        .frames
        .iter()
        .zip(&f.frames)
        .flat_map(|(x, y)| (0..6).map(move |j| (x.sensor_a[j] - y.sensor_a[j]).abs()))
        .fold(0.0, f64::max);
    assert!(worst > 0.05 && worst < 10.0, "{worst} N m");
}

#[test]
fn the_same_seed_gives_the_same_frames() {
    let run = || {
        let profile = RobotProfile::sample(
            RobotId::new("arm-02").unwrap(),
            &mut StdRng::seed_from_u64(5),
        );
        let mut sim = RobotSim::new(profile, 99, SimOptions::default());
        (0..3).map(|_| sim.run_cycle(None)).collect::<Vec<_>>()
    };
    assert_eq!(run(), run());
}

#[test]
fn wear_raises_friction_with_operating_hours_and_only_in_motion() {
    let profile = RobotProfile::nominal(RobotId::new("arm-01").unwrap());
    let options = SimOptions {
        rate_hz: 100.0,
        noise: false,
    };
    let mut fresh = RobotSim::new(profile.clone(), 7, options);
    let mut worn = RobotSim::new(profile, 7, options);
    worn.set_operating_hours(100.0);
    let plan = fresh.next_plan();
    assert_eq!(plan, worn.next_plan());
    let (a, b) = (fresh.run_plan(&plan, None), worn.run_plan(&plan, None));
    let mut moving_diff = 0.0f64;
    for (x, y) in a.frames.iter().zip(&b.frames) {
        for j in 0..6 {
            let d = (x.sensor_a[j] - y.sensor_a[j]).abs();
            if x.qd[j].abs() < 1e-9 {
                assert!(d < EXACT, "friction without motion at joint {j}");
            }
            moving_diff = moving_diff.max(d);
            // The motor, which also fights the gear friction, feels it more.
            assert!((x.motor_torque[j] - y.motor_torque[j]).abs() + EXACT >= d);
        }
    }
    assert!(moving_diff > 0.05, "{moving_diff}");
    assert!(worn.operating_hours() > 100.0);
}
