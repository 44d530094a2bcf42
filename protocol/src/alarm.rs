//! Alarm hysteresis: one window over the threshold is not an alarm, one below does not end it.
//! Stated once here: agents raise alarms with it and the evaluation counts false alarms with it.

use serde::{Deserialize, Serialize};

/// Alarm hysteresis: raise after `raise_after` consecutive windows above the threshold, clear
/// after `clear_after` consecutive windows at or below it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlarmPolicy {
    /// Windows above the threshold that raise an alarm (>= 1).
    pub raise_after: u32,
    /// Windows below the threshold that clear it (>= 1).
    pub clear_after: u32,
}

impl Default for AlarmPolicy {
    fn default() -> Self {
        AlarmPolicy {
            raise_after: 2,
            clear_after: 4,
        }
    }
}

/// What a window did to the alarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    /// The alarm was raised at this window.
    Raised,
    /// The alarm was cleared at this window.
    Cleared,
}

/// The alarm state machine.
#[derive(Debug, Clone)]
pub struct Hysteresis {
    policy: AlarmPolicy,
    active: bool,
    run: u32,
}

impl Hysteresis {
    /// Starts inactive.
    pub fn new(policy: AlarmPolicy) -> Hysteresis {
        Hysteresis {
            policy,
            active: false,
            run: 0,
        }
    }

    /// Whether an alarm is active.
    pub fn active(&self) -> bool {
        self.active
    }

    /// Feeds one window's decision.
    pub fn update(&mut self, above_threshold: bool) -> Option<Transition> {
        // `run` counts consecutive windows that argue for a change of state.
        if above_threshold != self.active {
            self.run += 1;
        } else {
            self.run = 0;
        }
        let needed = if self.active {
            self.policy.clear_after
        } else {
            self.policy.raise_after
        };
        if self.run < needed {
            return None;
        }
        self.run = 0;
        self.active = !self.active;
        Some(if self.active {
            Transition::Raised
        } else {
            Transition::Cleared
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raises_after_k_and_clears_after_m_consecutive_windows() {
        let mut h = Hysteresis::new(AlarmPolicy {
            raise_after: 2,
            clear_after: 3,
        });
        let seq = [
            true, false, true, true, false, false, true, false, false, false,
        ];
        let got: Vec<Option<Transition>> = seq.iter().map(|a| h.update(*a)).collect();
        use Transition::*;
        assert_eq!(
            got,
            vec![
                None,
                None,
                None,
                Some(Raised),
                None,
                None,
                None,
                None,
                None,
                Some(Cleared)
            ]
        );
        assert!(!h.active());
    }
}
