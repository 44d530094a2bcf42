//! The soak's fault schedule, planned before the run: which fault, when, to whom. Pure, so
//! its tests read the plan without running anything.

use std::time::Duration;

/// One fault the soak injects, with what the fleet is expected to do about it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// The router is killed (SIGKILL) and started again after `down`: every link drops,
    /// agents buffer and resend, nothing is lost.
    RouterRestart {
        /// How long it stays away.
        down: Duration,
    },
    /// The trainer is killed while a training runs and started again: the reserved version
    /// is never reused, the store reads back, nothing acknowledged is lost.
    TrainerKillDuringTraining,
    /// The trainer is killed at an arbitrary moment (it writes every chunk it takes) and
    /// started again: the torn tail of its open file is dropped unacknowledged and resent.
    TrainerKillDuringWrites,
    /// One agent is killed and started again: what its outbox held is sent by the next run.
    AgentRestart {
        /// The robot's index.
        robot: usize,
    },
    /// The partitioned robot's link drops silently (no FIN) for `length`; it resends after.
    Partition {
        /// How long.
        length: Duration,
    },
    /// A robot's next store files sit on a full disk for `length`: those writes fail, are
    /// not acknowledged, and are stored once the disk has room.
    DiskFull {
        /// The robot's index.
        robot: usize,
        /// How long.
        length: Duration,
    },
    /// A rollout is started and aborted `after` later: no robot is left on a half-done step.
    RolloutAborted {
        /// Time between the start and the abort.
        after: Duration,
    },
    /// One agent is restarted with its clock `offset_s` seconds off the host's (a robot
    /// without time sync; behind, so the outbox's older frames are not aged out): it scores
    /// and delivers as before, its frames stored under its own timestamps. The offset stays
    /// for the rest of the run.
    ClockOffset {
        /// The robot's index.
        robot: usize,
        /// Seconds, negative: behind.
        offset_s: i32,
    },
    /// A robot's certificate is re-issued for one minute and its agent restarted on it. At
    /// expiry the router closes the link (`close_link_on_expiration`) and refuses the agent's
    /// reconnects; `down` later the certificate is re-issued for a year and the agent's next
    /// reconnect, which reads the files again, succeeds without a restart. It buffered
    /// meanwhile: nothing is lost.
    CertificateExpiry {
        /// The robot's index.
        robot: usize,
        /// Time between expiry and re-issue.
        down: Duration,
    },
}

impl Fault {
    /// A short name for logs and the report.
    pub fn name(&self) -> &'static str {
        match self {
            Fault::RouterRestart { .. } => "router_restart",
            Fault::TrainerKillDuringTraining => "trainer_kill_training",
            Fault::TrainerKillDuringWrites => "trainer_kill_writes",
            Fault::AgentRestart { .. } => "agent_restart",
            Fault::Partition { .. } => "partition",
            Fault::DiskFull { .. } => "disk_full",
            Fault::RolloutAborted { .. } => "rollout_aborted",
            Fault::ClockOffset { .. } => "clock_offset",
            Fault::CertificateExpiry { .. } => "certificate_expiry",
        }
    }

    /// The longest a robot's frames wait for the trainer because of this fault, wall time
    /// (the offline buffer must hold that much).
    pub fn outage(&self) -> Duration {
        match *self {
            Fault::RouterRestart { down } => down + Duration::from_secs(10),
            Fault::Partition { length } | Fault::DiskFull { length, .. } => length,
            Fault::TrainerKillDuringTraining | Fault::TrainerKillDuringWrites => {
                Duration::from_secs(20)
            }
            // Until the link closes, `down`, then the agent's reconnect backoff.
            Fault::CertificateExpiry { down, .. } => down + Duration::from_secs(20),
            Fault::AgentRestart { .. }
            | Fault::RolloutAborted { .. }
            | Fault::ClockOffset { .. } => Duration::ZERO,
        }
    }
}

/// The kinds one round injects, each once.
pub const ROUND: usize = 9;

/// A round of faults takes at least this long, so each settles before the next (the
/// certificate's minute of life included).
pub const MIN_ROUND: Duration = Duration::from_secs(ROUND as u64 * 45 + 60);

/// The fault-free tail a long run ends with: every process (the trainer too, killed twice a
/// round) then lives long enough for its slopes to be judged (`Bounds::rss_min_span_s`).
pub const QUIET_TAIL: Duration = Duration::from_secs(35 * 60);

/// The faults of a run of `run` with `robots` robots: whole rounds of every kind, spread
/// evenly over the run but its last fifth (an hour or more: [`QUIET_TAIL`], at most 30 % of
/// it), which lets the last fault settle; robots taken in turn. At least one round, however
/// short the run.
pub fn plan(run: Duration, robots: usize) -> Vec<(Duration, Fault)> {
    let quiet = match run >= Duration::from_secs(3600) {
        true => QUIET_TAIL.min(run.mul_f64(0.3)).max(run.mul_f64(0.2)),
        false => run.mul_f64(0.2),
    };
    let active = run.saturating_sub(quiet);
    let rounds = ((active.as_secs_f64() / MIN_ROUND.as_secs_f64()) as usize).max(1);
    let gap = active / (rounds * ROUND) as u32;
    let robots = robots.max(1);
    let mut faults = Vec::with_capacity(rounds * ROUND);
    for round in 0..rounds {
        // Robot 0 is the partitioned one (behind the proxy); the others take turns.
        let other = 1 + round % robots.saturating_sub(1).max(1);
        let other = other.min(robots - 1);
        let kinds = [
            Fault::RouterRestart {
                down: Duration::from_secs(5),
            },
            Fault::AgentRestart { robot: other },
            Fault::Partition {
                length: Duration::from_secs(20),
            },
            Fault::TrainerKillDuringTraining,
            Fault::DiskFull {
                robot: other,
                length: Duration::from_secs(30),
            },
            Fault::TrainerKillDuringWrites,
            Fault::RolloutAborted {
                after: Duration::from_secs(10),
            },
            Fault::ClockOffset {
                robot: other,
                offset_s: -7200,
            },
            Fault::CertificateExpiry {
                robot: other,
                down: Duration::from_secs(15),
            },
        ];
        for (i, fault) in kinds.into_iter().enumerate() {
            let at = gap * (round * ROUND + i) as u32 + gap / 2;
            faults.push((at, fault));
        }
    }
    faults
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_run_gets_one_round_of_every_fault_inside_its_first_80_percent() {
        let run = Duration::from_secs(300);
        let faults = plan(run, 3);
        assert_eq!(faults.len(), ROUND);
        let mut names: Vec<_> = faults.iter().map(|(_, f)| f.name()).collect();
        names.dedup();
        assert_eq!(names.len(), ROUND, "every kind once: {names:?}");
        assert!(faults.windows(2).all(|w| w[0].0 < w[1].0), "in time order");
        assert!(faults.iter().all(|(at, _)| *at < run.mul_f64(0.8)));
    }

    #[test]
    fn a_long_run_repeats_rounds_and_rotates_the_robots_restarted() {
        let run = Duration::from_secs(2 * 3600);
        let faults = plan(run, 10);
        let rounds = faults.len() / ROUND;
        assert!(rounds >= 10, "{rounds} rounds in 2 h");
        assert!(
            faults.iter().all(|(at, _)| *at + QUIET_TAIL <= run),
            "the last {QUIET_TAIL:?} are fault-free"
        );
        let restarted: std::collections::BTreeSet<usize> = faults
            .iter()
            .filter_map(|(_, f)| match f {
                Fault::AgentRestart { robot } => Some(*robot),
                _ => None,
            })
            .collect();
        assert_eq!(restarted.len(), 9, "robots 1..=9 restarted in turn");
        assert!(!restarted.contains(&0), "robot 0 is the partitioned one");
    }

    #[test]
    fn one_robot_is_both_partitioned_and_restarted() {
        let faults = plan(Duration::from_secs(600), 1);
        assert!(faults
            .iter()
            .all(|(_, f)| !matches!(f, Fault::AgentRestart { robot } if *robot != 0)));
    }
}
