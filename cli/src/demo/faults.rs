//! The demo's faults: what it injects and when, and whether each injected fault raised an
//! alarm, so the end summary shows detection as it is, per kind.

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use sentinel_sim::Category;

use super::{Robot, Scenario};

/// Drift of the first robot at each scenario step: its torque sensors' gain creeps up and its
/// arm wears (+1 % friction per hour), so its scores rise until the trainer's drift check
/// retrains it. (Friction alone moves this model's scores little, as its AUROC on the
/// friction category says.)
const GAIN_STEP: f64 = 0.03;
const WEAR_STEP_HOURS: f64 = 5.0;

/// Seconds between two injections, and how long an injected fault has to raise an alarm: its
/// cycle starts after the current one ends (at most ~12 s of robot time, less at speed > 1).
const EVERY: Duration = Duration::from_secs(15);

/// The faults injected in turn.
const FAULTS: [Category; 4] = [
    Category::CollisionFoam,
    Category::AxisWeight,
    Category::CanWeight,
    Category::LosingCan,
];

/// Injected faults and whether each raised an alarm, per kind.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct FaultTally {
    /// Per kind: (injected and judged, alarmed).
    pub per_kind: BTreeMap<&'static str, (u32, u32)>,
    /// Faults waiting for their judgement: (robot index, kind, its alarms when injected).
    pending: Vec<(usize, Category, u64)>,
}

impl FaultTally {
    /// A fault of `kind` injected on robot `robot`, which had raised `alarms` alarms so far.
    pub fn injected(&mut self, robot: usize, kind: Category, alarms: u64) {
        self.pending.push((robot, kind, alarms));
    }

    /// Judges every pending fault by the alarms its robot has raised now: alarmed when it
    /// raised any since the injection.
    pub fn judge(&mut self, alarms_now: impl Fn(usize) -> u64) {
        for (robot, kind, before) in self.pending.drain(..) {
            let entry = self.per_kind.entry(kind.name()).or_default();
            entry.0 += 1;
            if alarms_now(robot) > before {
                entry.1 += 1;
            }
        }
    }

    /// Share of the judged faults alarmed, over all kinds (NaN before any).
    pub fn alarmed_share(&self) -> f64 {
        let (n, alarmed) = self
            .per_kind
            .values()
            .fold((0, 0), |(n, a), (kn, ka)| (n + kn, a + ka));
        if n == 0 {
            return f64::NAN;
        }
        f64::from(alarmed) / f64::from(n)
    }

    /// One line per kind: "losing_can: 3 of 4 alarmed".
    pub fn lines(&self) -> Vec<String> {
        self.per_kind
            .iter()
            .map(|(kind, (n, alarmed))| {
                format!("{kind}: {alarmed} of {n} injected raised an alarm")
            })
            .collect()
    }
}

/// The scenario's faults once every robot scores: every 15 s an anomaly on every other robot
/// from the second on (in turn), and wear and sensor drift on the first.
pub struct Injections {
    next: usize,
    drift_steps: u32,
    last: Instant,
    /// What became of the injected faults.
    pub tally: FaultTally,
}

fn alarms(robot: &Robot) -> u64 {
    robot.hooks.view.alarms_raised.load(Ordering::Relaxed)
}

impl Injections {
    pub fn new() -> Self {
        Injections {
            next: 0,
            drift_steps: 0,
            last: Instant::now(),
            tally: FaultTally::default(),
        }
    }

    /// Judges the last faults and injects the next if 15 s have passed since the last ones.
    pub fn due(&mut self, robots: &[Robot], scenario: &mut Scenario, started: Instant) {
        if self.last.elapsed() < EVERY {
            return;
        }
        self.last = Instant::now();
        self.tally.judge(|i| alarms(&robots[i]));
        scenario.injected = true;
        let targets: Vec<usize> = (1..robots.len()).step_by(2).collect();
        if let Some(&i) = targets.get(self.next % targets.len().max(1)) {
            let r = &robots[i];
            let fault = FAULTS[self.next % FAULTS.len()];
            self.tally.injected(i, fault, alarms(r));
            r.hooks.sim.inject(fault, 1.0);
            scenario.events.push(format!(
                "{:>5.0} s  injected {} on {} (next cycle)",
                started.elapsed().as_secs_f64(),
                fault.name(),
                r.id
            ));
        }
        self.next += 1;
        robots[0].hooks.sim.add_wear(WEAR_STEP_HOURS);
        robots[0].hooks.sim.drift_sensor_gain(GAIN_STEP);
        self.drift_steps += 1;
        scenario.events.push(format!(
            "{:>5.0} s  {}: torque sensor gain now +{:.0} %, wear +{WEAR_STEP_HOURS} h (drift)",
            started.elapsed().as_secs_f64(),
            robots[0].id,
            100.0 * GAIN_STEP * self.drift_steps as f64,
        ));
    }

    /// At the end: judges the faults injected at least 15 s ago (younger ones may not have
    /// run yet) and drops the others.
    pub fn finish(&mut self, robots: &[Robot]) {
        if self.last.elapsed() >= EVERY {
            self.tally.judge(|i| alarms(&robots[i]));
        }
        self.tally.pending.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fault_is_alarmed_when_its_robot_raised_an_alarm_since() {
        let mut t = FaultTally::default();
        t.injected(1, Category::LosingCan, 4);
        t.injected(3, Category::CanWeight, 0);
        t.judge(|robot| if robot == 1 { 5 } else { 0 });
        t.injected(1, Category::LosingCan, 5);
        t.judge(|_| 5);
        assert_eq!(t.per_kind["losing_can"], (2, 1));
        assert_eq!(t.per_kind["can_weight"], (1, 0));
        assert!((t.alarmed_share() - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(t.lines()[1], "losing_can: 1 of 2 injected raised an alarm");
        assert!(FaultTally::default().alarmed_share().is_nan());
    }
}
