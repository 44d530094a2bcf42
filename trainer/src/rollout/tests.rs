//! The rollout state machine driven through a fake fleet: every path without a network.

use std::collections::HashMap;

use super::*;

const S: u64 = 1_000_000_000;

#[derive(Default)]
struct Fleet {
    fates: HashMap<(RobotId, u64), Fate>,
    alarms: HashMap<RobotId, Vec<u64>>,
}

impl Observe for Fleet {
    fn fate(&self, robot: &RobotId, version: u64) -> Fate {
        self.fates
            .get(&(robot.clone(), version))
            .cloned()
            .unwrap_or(Fate::Unanswered)
    }

    fn alarms(&self, robot: &RobotId, from_ns: u64, to_ns: u64) -> u64 {
        self.alarms.get(robot).map_or(0, |a| {
            a.iter().filter(|t| (from_ns..to_ns).contains(t)).count() as u64
        })
    }
}

fn id(i: usize) -> RobotId {
    RobotId::new(format!("arm-{i:02}")).unwrap()
}

fn plan(percents: &[u8]) -> RolloutPlan {
    RolloutPlan {
        description: "epochs 4".into(),
        training_toml: String::new(),
        canary: Vec::new(),
        canary_count: 1,
        cohort_percents: percents.to_vec(),
    }
}

fn ten() -> Rollout {
    let robots = (1..=10).rev().map(|i| (id(i), 2)).collect();
    Rollout::plan(
        1,
        &plan(&[50, 100]),
        TrainingSettings::default(),
        robots,
        1000 * S,
    )
    .unwrap()
}

fn settings() -> RolloutSettings {
    RolloutSettings {
        ack_timeout_s: 30.0,
        soak_s: 10.0,
        ..RolloutSettings::default()
    }
}

fn trains(actions: &[Action]) -> Vec<RobotId> {
    actions
        .iter()
        .filter_map(|a| match a {
            Action::Train(r) => Some(r.clone()),
            _ => None,
        })
        .collect()
}

/// Every robot of the current cohort trained (version 3) and live at `now`.
fn go_live(r: &mut Rollout, fleet: &mut Fleet, robots: &[RobotId], now: u64) {
    for robot in robots {
        assert!(r.trained(robot, 3, now));
        fleet.fates.insert((robot.clone(), 3), Fate::Live);
    }
}

#[test]
fn ten_robots_split_into_a_canary_and_the_operator_s_shares() {
    let r = ten();
    let cohort = |c| {
        r.robots
            .iter()
            .filter(|s| s.cohort == c)
            .map(|s| s.robot.to_string())
            .collect::<Vec<_>>()
    };
    assert_eq!(r.cohorts, 3);
    assert_eq!(cohort(0), ["arm-01"], "the canary: the first robot by name");
    assert_eq!(
        cohort(1),
        ["arm-02", "arm-03", "arm-04", "arm-05"],
        "to 50 %"
    );
    assert_eq!(cohort(2).len(), 5, "the rest");
    let named = RolloutPlan {
        canary: vec![id(7)],
        ..plan(&[100])
    };
    let r = Rollout::plan(
        1,
        &named,
        TrainingSettings::default(),
        vec![(id(1), 1), (id(7), 1)],
        0,
    )
    .unwrap();
    assert_eq!(r.robots[0].robot, id(7));
    let unknown = RolloutPlan {
        canary: vec![id(9)],
        ..plan(&[100])
    };
    let refused = Rollout::plan(
        1,
        &unknown,
        TrainingSettings::default(),
        vec![(id(1), 1)],
        0,
    );
    assert!(refused.unwrap_err().contains("arm-09"));
}

#[test]
fn each_cohort_waits_for_the_previous_one_s_success_and_soak() {
    let (mut r, mut fleet, s) = (ten(), Fleet::default(), settings());
    let mut now = 1000 * S;
    let started = r.advance(&s, &fleet, now);
    assert_eq!(trains(&started), [id(1)], "the canary alone");
    assert!(
        r.advance(&s, &fleet, now + S).is_empty(),
        "nothing until it trained"
    );
    go_live(&mut r, &mut fleet, &[id(1)], now);
    now += S;
    assert!(r.advance(&s, &fleet, now).is_empty(), "live, soaking");
    assert_eq!(r.cohort, 0);
    now += 10 * S;
    let next = r.advance(&s, &fleet, now);
    assert_eq!(trains(&next), (2..=5).map(id).collect::<Vec<_>>());
    assert_eq!(r.cohort, 1);
    go_live(
        &mut r,
        &mut fleet,
        &(2..=5).map(id).collect::<Vec<_>>(),
        now,
    );
    r.advance(&s, &fleet, now);
    now += 11 * S;
    assert_eq!(trains(&r.advance(&s, &fleet, now)).len(), 5);
    go_live(
        &mut r,
        &mut fleet,
        &(6..=10).map(id).collect::<Vec<_>>(),
        now,
    );
    r.advance(&s, &fleet, now);
    r.advance(&s, &fleet, now + 11 * S);
    assert_eq!(r.phase, RolloutPhase::Completed);
    assert!(r
        .view()
        .robots
        .iter()
        .all(|v| v.state == "runs v3 (was v2)"));
}

#[test]
fn a_missing_ack_in_the_second_cohort_pauses_and_rolls_back_exactly_that_cohort() {
    let (mut r, mut fleet, s) = (ten(), Fleet::default(), settings());
    let mut now = 1000 * S;
    r.advance(&s, &fleet, now);
    go_live(&mut r, &mut fleet, &[id(1)], now);
    r.advance(&s, &fleet, now);
    now += 11 * S;
    r.advance(&s, &fleet, now);
    // arm-02..04 take their new version, arm-05's agent never answers.
    go_live(
        &mut r,
        &mut fleet,
        &(2..=4).map(id).collect::<Vec<_>>(),
        now,
    );
    assert!(r.trained(&id(5), 3, now));
    assert!(
        r.advance(&s, &fleet, now + 29 * S).is_empty(),
        "within the timeout"
    );
    let undo = r.advance(&s, &fleet, now + 31 * S);
    assert_eq!(r.phase, RolloutPhase::Paused);
    assert!(
        r.reason
            .contains("arm-05: no answer from its agent to v3 within 30 s"),
        "{}",
        r.reason
    );
    let rolled: Vec<_> = undo
        .iter()
        .map(|a| match a {
            Action::RollBack {
                robot, version, to, ..
            } => (robot.clone(), *version, *to),
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(
        rolled,
        (2..=5).map(|i| (id(i), Some(3), 2)).collect::<Vec<_>>()
    );
    assert!(
        matches!(r.step_of(&id(1)).unwrap().step, Step::Live { .. }),
        "the canary keeps v3"
    );
    assert!(
        r.robots
            .iter()
            .filter(|s| s.cohort == 2)
            .all(|s| s.step == Step::Pending),
        "the third cohort never started"
    );
    // Paused: nothing moves until an operator resumes; then the cohort starts over.
    assert!(r.advance(&s, &fleet, now + 40 * S).is_empty());
    r.resume().unwrap();
    assert_eq!(
        trains(&r.advance(&s, &fleet, now + 41 * S)),
        (2..=5).map(id).collect::<Vec<_>>()
    );
}

#[test]
fn a_rejected_version_or_an_alarm_jump_is_an_error() {
    let (mut r, mut fleet, s) = (ten(), Fleet::default(), settings());
    let now = 1000 * S;
    r.advance(&s, &fleet, now);
    assert!(r.trained(&id(1), 3, now));
    fleet.fates.insert(
        (id(1), 3),
        Fate::Rejected("it flagged 9 % of normal windows".into()),
    );
    let undo = r.advance(&s, &fleet, now + S);
    assert_eq!(r.phase, RolloutPhase::Paused);
    assert!(r.reason.contains("flagged 9 %"), "{}", r.reason);
    assert_eq!(undo.len(), 1);

    let (mut r, mut fleet) = (ten(), Fleet::default());
    r.advance(&s, &fleet, now);
    go_live(&mut r, &mut fleet, &[id(1)], now);
    r.advance(&s, &fleet, now);
    // Three alarms in five seconds against a quiet day before.
    fleet
        .alarms
        .insert(id(1), vec![now + S, now + 2 * S, now + 3 * S]);
    r.advance(&s, &fleet, now + 5 * S);
    assert_eq!(r.phase, RolloutPhase::Paused);
    assert!(
        r.reason.contains("3 alarms since going live"),
        "{}",
        r.reason
    );
}

#[test]
fn a_restart_starts_lost_trainings_again_and_abort_undoes_everything() {
    let (mut r, mut fleet, s) = (ten(), Fleet::default(), settings());
    let now = 1000 * S;
    r.advance(&s, &fleet, now);
    go_live(&mut r, &mut fleet, &[id(1)], now);
    r.advance(&s, &fleet, now);
    r.advance(&s, &fleet, now + 11 * S);
    assert!(r.trained(&id(2), 3, now + 12 * S));
    // The trainer dies here; the file holds this state.
    let back: Rollout = serde_json::from_slice(&serde_json::to_vec(&r).unwrap()).unwrap();
    let mut r = back;
    r.after_restart();
    assert_eq!(r.step_of(&id(3)).unwrap().step, Step::Pending);
    assert!(matches!(
        r.step_of(&id(2)).unwrap().step,
        Step::Delivered { .. }
    ));
    assert_eq!(
        trains(&r.advance(&s, &fleet, now + 13 * S)),
        [id(3), id(4), id(5)]
    );
    let undo = r.abort("operator").unwrap();
    assert_eq!(r.phase, RolloutPhase::Aborted);
    assert_eq!(undo.len(), 5, "the canary and the second cohort");
    assert!(
        !r.trained(&id(3), 4, now + 14 * S),
        "a training that ends after the abort is not published"
    );
    assert!(r.abort("again").is_err());
}

/// The canary goes live at `now` and raises 3 alarms in the next 5 s, on a fleet whose alarm
/// history starts empty (a restarted trainer's); the phase after.
fn three_alarms_after_a_restart(r: &mut Rollout, s: &RolloutSettings, now: u64) -> RolloutPhase {
    let mut fleet = Fleet::default();
    r.advance(s, &fleet, now);
    go_live(r, &mut fleet, &[id(1)], now);
    r.advance(s, &fleet, now);
    fleet
        .alarms
        .insert(id(1), vec![now + S, now + 2 * S, now + 3 * S]);
    r.advance(s, &fleet, now + 5 * S);
    r.phase
}

#[test]
fn the_alarm_baseline_noted_at_the_start_survives_a_restart_that_forgets_the_history() {
    let s = RolloutSettings {
        baseline_s: 60.0,
        ..settings()
    };
    let now = 1000 * S;
    // arm-01 alarmed 20 times in the minute before the rollout: a noisy robot, so 3 alarms in
    // the 5 s after going live are no jump.
    let mut fleet = Fleet::default();
    let before: Vec<u64> = (0..20).map(|k| now - 60 * S + k * S).collect();
    fleet.alarms.insert(id(1), before);
    let mut r = ten();
    r.note_baseline(&s, &fleet);
    assert_eq!(r.baseline_alarms.as_ref().unwrap()[&id(1)], 20);
    // Written and read back as a restarted trainer does.
    let mut r: Rollout = serde_json::from_slice(&serde_json::to_vec(&r).unwrap()).unwrap();
    let phase = three_alarms_after_a_restart(&mut r, &s, now);
    assert_ne!(
        phase,
        RolloutPhase::Paused,
        "no jump against 20 a minute before: {}",
        r.reason
    );
    // Without the noted baseline the same restart reads a quiet day and pauses.
    let mut forgetful = ten();
    assert_eq!(
        three_alarms_after_a_restart(&mut forgetful, &s, now),
        RolloutPhase::Paused
    );
}
