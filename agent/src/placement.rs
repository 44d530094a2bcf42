//! Where and how urgently the scoring thread runs (`[scoring]` in the agent config): pinned to
//! one core, at a nice level, or under `SCHED_FIFO`, so a busy robot computer (the controller
//! stack on every core) does not push window latency past its bound. Only the scoring thread
//! is placed; the network tasks keep the process's default scheduling.
//!
//! Applied by the thread to itself at start ([`ScoringPlacement::apply_to_current_thread`]).
//! A host that refuses a part (no such core, no `CAP_SYS_NICE`, a systemd unit with
//! `RestrictRealtime=yes`) is told apart by [`PlacementError`]: the agent keeps scoring without
//! that part, logs it once and counts it (`sentinel_agent_scoring_placement_refused_total`).
//! deploy/README.md says how to grant each part.

use serde::{Deserialize, Serialize};

/// How the scoring thread is placed. Every part is optional; the default changes nothing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScoringPlacement {
    /// The core (0-based, as `/proc/cpuinfo` numbers them) the scoring thread runs on.
    pub cpu: Option<usize>,
    /// The scoring thread's nice level, -20 (most favoured) to 19; below 0 needs
    /// `CAP_SYS_NICE`.
    pub nice: Option<i32>,
    /// `SCHED_FIFO` priority, 1 to 99: the thread preempts every normal thread of its core.
    /// Needs `CAP_SYS_NICE` (or an `RLIMIT_RTPRIO`) and a kernel that allows real-time
    /// threads; when set, `nice` is not used (it has no meaning under `SCHED_FIFO`).
    pub realtime_priority: Option<u8>,
}

sentinel_protocol::vocabulary! {
    /// The parts of a placement, as metrics and logs name them.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub enum PlacementPart("placement part") {
        /// `[scoring] cpu`.
        Cpu => "cpu",
        /// `[scoring] nice`.
        Nice => "nice",
        /// `[scoring] realtime_priority`.
        Realtime => "realtime",
    }
}

/// Why a part of the placement was not applied.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlacementError {
    /// The configured value is outside what the setting takes.
    #[error("[scoring] {part}: {value} is outside {range}")]
    OutOfRange {
        /// The setting.
        part: PlacementPart,
        /// The configured value.
        value: i64,
        /// What it takes.
        range: &'static str,
    },
    /// The core is not one this process may run on (offline, absent, or outside the
    /// process's affinity, e.g. a systemd `CPUAffinity=`).
    #[error(
        "[scoring] cpu: core {cpu} is not available to this process (available: {available:?})"
    )]
    NoSuchCpu {
        /// The configured core.
        cpu: usize,
        /// The cores the process may run on.
        available: Vec<usize>,
    },
    /// The kernel refused the call (usually a missing `CAP_SYS_NICE`, or a systemd unit's
    /// `RestrictRealtime=yes` or `SystemCallFilter=~@resources`).
    #[error(
        "[scoring] {part}: the host refused it ({reason}); deploy/README.md says how to grant it"
    )]
    Refused {
        /// The setting.
        part: PlacementPart,
        /// The OS error.
        reason: String,
    },
    /// This platform has no such control.
    #[error("[scoring] {part}: not supported on this platform")]
    Unsupported {
        /// The setting.
        part: PlacementPart,
    },
}

impl PlacementError {
    /// The part that was not applied.
    pub fn part(&self) -> PlacementPart {
        match self {
            PlacementError::OutOfRange { part, .. }
            | PlacementError::Refused { part, .. }
            | PlacementError::Unsupported { part } => *part,
            PlacementError::NoSuchCpu { .. } => PlacementPart::Cpu,
        }
    }
}

/// What applying a placement did: each part applied, or why not.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Applied {
    /// The core the thread is pinned to.
    pub cpu: Option<usize>,
    /// The parts that could not be applied.
    pub refused: Vec<PlacementError>,
}

impl ScoringPlacement {
    /// Whether any part is configured.
    pub fn is_set(&self) -> bool {
        *self != ScoringPlacement::default()
    }

    /// Checks the values' ranges (the config check; whether the host grants them is only
    /// known when applied).
    pub fn validate(&self) -> Result<(), PlacementError> {
        if let Some(nice) = self.nice {
            if !(-20..=19).contains(&nice) {
                return Err(PlacementError::OutOfRange {
                    part: PlacementPart::Nice,
                    value: nice.into(),
                    range: "-20..=19",
                });
            }
        }
        if let Some(priority) = self.realtime_priority {
            if !(1..=99).contains(&priority) {
                return Err(PlacementError::OutOfRange {
                    part: PlacementPart::Realtime,
                    value: priority.into(),
                    range: "1..=99",
                });
            }
        }
        Ok(())
    }

    /// Places the calling thread: each configured part is tried on its own, so a refused
    /// priority still leaves the thread pinned.
    pub fn apply_to_current_thread(&self) -> Applied {
        let mut applied = Applied::default();
        if let Err(e) = self.validate() {
            applied.refused.push(e);
            return applied;
        }
        if let Some(cpu) = self.cpu {
            match os::pin_current_thread(cpu) {
                Ok(()) => applied.cpu = Some(cpu),
                Err(e) => applied.refused.push(e),
            }
        }
        let priority = match (self.realtime_priority, self.nice) {
            (Some(priority), _) => os::set_current_fifo(priority),
            (None, Some(nice)) => os::set_current_nice(nice),
            (None, None) => Ok(()),
        };
        if let Err(e) = priority {
            applied.refused.push(e);
        }
        applied
    }
}

#[cfg(target_os = "linux")]
mod os {
    //! Linux: affinity through rustix (safe), nice through sentinel-telemetry (shared with the
    //! trainer's training threads), `SCHED_FIFO` through one libc call (rustix has no
    //! `sched_setscheduler`).
    use super::{PlacementError, PlacementPart};
    use rustix::thread::CpuSet;

    /// The cores the calling thread may run on.
    pub fn available_cpus() -> Vec<usize> {
        rustix::thread::sched_getaffinity(None)
            .map(|set| (0..CpuSet::MAX_CPU).filter(|&c| set.is_set(c)).collect())
            .unwrap_or_default()
    }

    pub fn pin_current_thread(cpu: usize) -> Result<(), PlacementError> {
        let available = available_cpus();
        if !available.contains(&cpu) {
            return Err(PlacementError::NoSuchCpu { cpu, available });
        }
        let mut set = CpuSet::new();
        set.set(cpu);
        rustix::thread::sched_setaffinity(None, &set).map_err(|e| PlacementError::Refused {
            part: PlacementPart::Cpu,
            reason: e.to_string(),
        })
    }

    pub fn set_current_nice(nice: i32) -> Result<(), PlacementError> {
        sentinel_telemetry::priority::set_current_thread_nice(nice).map_err(|e| {
            PlacementError::Refused {
                part: PlacementPart::Nice,
                reason: e.to_string(),
            }
        })
    }

    #[allow(unsafe_code)]
    pub fn set_current_fifo(priority: u8) -> Result<(), PlacementError> {
        let param = libc::sched_param {
            sched_priority: i32::from(priority),
        };
        // SAFETY: `param` is an initialized sched_param that outlives the call, which only
        // reads it; pid 0 names the calling thread.
        let result = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if result == 0 {
            Ok(())
        } else {
            Err(PlacementError::Refused {
                part: PlacementPart::Realtime,
                reason: std::io::Error::last_os_error().to_string(),
            })
        }
    }
}

#[cfg(not(target_os = "linux"))]
mod os {
    use super::{PlacementError, PlacementPart};

    pub fn available_cpus() -> Vec<usize> {
        Vec::new()
    }
    pub fn pin_current_thread(_cpu: usize) -> Result<(), PlacementError> {
        Err(PlacementError::Unsupported {
            part: PlacementPart::Cpu,
        })
    }
    pub fn set_current_nice(_nice: i32) -> Result<(), PlacementError> {
        Err(PlacementError::Unsupported {
            part: PlacementPart::Nice,
        })
    }
    pub fn set_current_fifo(_priority: u8) -> Result<(), PlacementError> {
        Err(PlacementError::Unsupported {
            part: PlacementPart::Realtime,
        })
    }
}

/// The cores this process may run on (empty where the platform cannot say).
pub fn available_cpus() -> Vec<usize> {
    os::available_cpus()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_places_nothing_and_out_of_range_values_are_refused_by_name() {
        let none = ScoringPlacement::default();
        assert!(!none.is_set());
        assert_eq!(none.apply_to_current_thread(), Applied::default());
        let loud = ScoringPlacement {
            nice: Some(-21),
            ..ScoringPlacement::default()
        };
        let e = loud.validate().unwrap_err();
        assert_eq!(e.part(), PlacementPart::Nice);
        assert_eq!(e.to_string(), "[scoring] nice: -21 is outside -20..=19");
        let zero = ScoringPlacement {
            realtime_priority: Some(0),
            ..ScoringPlacement::default()
        };
        assert_eq!(zero.validate().unwrap_err().part(), PlacementPart::Realtime);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_thread_is_pinned_to_an_available_core_and_an_absent_core_is_refused() {
        let cpus = available_cpus();
        let last = *cpus.last().expect("at least one core");
        let placed = std::thread::spawn(move || {
            let applied = ScoringPlacement {
                cpu: Some(last),
                // Raising the nice level needs no privilege.
                nice: Some(5),
                realtime_priority: None,
            }
            .apply_to_current_thread();
            let now = rustix::thread::sched_getaffinity(None).unwrap();
            let nice = sentinel_telemetry::priority::current_thread_nice();
            (applied, now.count(), now.is_set(last), nice.unwrap())
        })
        .join()
        .unwrap();
        assert_eq!(placed.0.refused, Vec::new());
        assert_eq!(placed.0.cpu, Some(last));
        assert_eq!(
            (placed.1, placed.2),
            (1, true),
            "pinned to core {last} alone"
        );
        assert_eq!(placed.3, 5, "the thread's own nice level");
        let absent = CpuSet::MAX_CPU - 1;
        let refused = std::thread::spawn(move || {
            ScoringPlacement {
                cpu: Some(absent),
                ..ScoringPlacement::default()
            }
            .apply_to_current_thread()
        })
        .join()
        .unwrap();
        assert_eq!(refused.cpu, None);
        assert!(
            matches!(&refused.refused[..], [PlacementError::NoSuchCpu { cpu, .. }] if *cpu == absent),
            "{refused:?}"
        );
        // The process's other threads were not touched.
        assert!(rustix::thread::sched_getaffinity(None).unwrap().count() as usize >= cpus.len());
    }

    #[cfg(target_os = "linux")]
    use rustix::thread::CpuSet;
}
