//! How many of a run of like events reach the log: the first few of each kind, then one in a
//! thousand. A broken sensor or a hostile publisher cannot flood a journal this way; the
//! metrics, not the log, count every event.

use std::collections::HashMap;

/// Events of one kind logged in full before thinning starts.
const FIRST: u64 = 5;
/// After the first few, one event in this many is logged.
const EVERY: u64 = 1000;
/// Kinds tracked one by one; beyond, the rest share one count (a sender inventing keys cannot
/// grow this without bound).
const MAX_KINDS: usize = 4096;

/// Whether the `nth` event of a kind (counting from 1) is logged: the first five, then every
/// thousandth.
pub fn worth_logging(nth: u64) -> bool {
    nth <= FIRST || nth.is_multiple_of(EVERY)
}

/// Per-kind counts for [`worth_logging`], for events of many kinds (per sender and reason).
#[derive(Debug, Default)]
pub struct LogBudget {
    seen: HashMap<String, u64>,
    others: u64,
}

impl LogBudget {
    /// Counts one event of `kind`; its number within the kind when it is to be logged.
    pub fn note(&mut self, kind: &str) -> Option<u64> {
        let nth = if let Some(n) = self.seen.get_mut(kind) {
            *n += 1;
            *n
        } else if self.seen.len() < MAX_KINDS {
            self.seen.insert(kind.to_owned(), 1);
            1
        } else {
            self.others += 1;
            self.others
        };
        worth_logging(nth).then_some(nth)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_logs_its_first_five_then_one_in_a_thousand() {
        let mut budget = LogBudget::default();
        let logged: Vec<u64> = (0..3000)
            .filter_map(|_| budget.note("arm-01 torque too_fast"))
            .collect();
        assert_eq!(logged, [1, 2, 3, 4, 5, 1000, 2000, 3000]);
        assert_eq!(
            budget.note("arm-02 torque too_fast"),
            Some(1),
            "another kind starts over"
        );
    }

    #[test]
    fn invented_kinds_share_one_count_beyond_the_bound() {
        let mut budget = LogBudget::default();
        let logged = (0..MAX_KINDS + 100)
            .filter(|k| budget.note(&format!("robot-{k}")).is_some())
            .count();
        assert_eq!(
            logged,
            MAX_KINDS + 5,
            "one line for each tracked kind, five for the rest"
        );
        assert!(budget.seen.len() <= MAX_KINDS);
    }
}
