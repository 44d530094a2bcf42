//! Which bundle files a robot's history keeps: a registry that keeps every version's bundle
//! grows by one bundle (about 0.8 MB) per training, rollback and rollout for as long as the
//! trainer runs (a 2-hour soak: 8 to 38 MiB). The records stay (they are the history: figures,
//! acks, shadow verdicts); the bundle files of old versions go.
//!
//! Never deleted, whatever the count: the current version, the candidate in shadow, the two
//! newest versions that went to production (what `sentinel-trainer rollback` and an operator
//! reach for first), and whatever the caller pins (an open rollout's rollback targets).

use super::{RobotRecord, ShadowOutcome, VersionRecord};

/// Production versions kept beyond the newest, for a rollback.
pub const PRODUCTION_KEPT: usize = 2;

/// The versions of `record` whose bundle files go: every version with its bundle still on disk
/// that is neither among the `newest` highest numbers nor protected (see the module), oldest
/// first.
pub fn versions_to_prune(
    record: &RobotRecord,
    newest: usize,
    pinned: impl Fn(u64) -> bool,
) -> Vec<u64> {
    let mut by_number: Vec<&VersionRecord> = record.versions.iter().collect();
    by_number.sort_by_key(|v| std::cmp::Reverse(v.version));
    let production: Vec<u64> = by_number
        .iter()
        .filter(|v| went_to_production(v))
        .take(PRODUCTION_KEPT)
        .map(|v| v.version)
        .collect();
    let mut prune: Vec<u64> = by_number
        .iter()
        .skip(newest)
        .filter(|v| v.pruned_at_ns.is_none())
        .map(|v| v.version)
        .filter(|&v| {
            record.current != Some(v)
                && record.candidate != Some(v)
                && !production.contains(&v)
                && !pinned(v)
        })
        .collect();
    prune.sort_unstable();
    prune
}

/// Published straight to production, or promoted out of shadow.
fn went_to_production(v: &VersionRecord) -> bool {
    matches!(v.shadow, None | Some(ShadowOutcome::Promoted { .. }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trigger::Trigger;

    fn version(version: u64, shadow: Option<ShadowOutcome>) -> VersionRecord {
        VersionRecord {
            version,
            created_at_ns: version,
            trigger: Trigger::Periodic,
            rollback_of: None,
            threshold: 1.0,
            calibration_windows: 10,
            train_windows: 40,
            duration_s: 1.0,
            ack: None,
            shadow,
            pruned_at_ns: None,
        }
    }

    fn rejected() -> Option<ShadowOutcome> {
        Some(ShadowOutcome::Rejected {
            since_ns: 0,
            at_ns: 1,
            reason: "worse".into(),
        })
    }

    #[test]
    fn the_oldest_bundles_go_and_production_current_candidate_and_pins_stay() {
        // v1..v4 production, v5..v9 rejected candidates, v10 in shadow; v3 current (rolled
        // back to), v1 pinned by a rollout.
        let mut versions: Vec<VersionRecord> = (1..=4).map(|v| version(v, None)).collect();
        versions.extend((5..=9).map(|v| version(v, rejected())));
        versions.push(version(10, Some(ShadowOutcome::Shadowing { since_ns: 0 })));
        let record = RobotRecord {
            versions,
            current: Some(3),
            reserved: 10,
            candidate: Some(10),
        };
        // Newest three: 10, 9, 8. Production kept: 4 and 3. Current 3, candidate 10, pin 1.
        assert_eq!(versions_to_prune(&record, 3, |v| v == 1), vec![2, 5, 6, 7]);
        assert_eq!(
            versions_to_prune(&record, 20, |_| false),
            Vec::<u64>::new(),
            "under the count nothing goes"
        );
    }

    #[test]
    fn a_bundle_already_deleted_is_not_deleted_again() {
        let mut versions: Vec<VersionRecord> = (1..=6).map(|v| version(v, None)).collect();
        versions[0].pruned_at_ns = Some(5);
        let record = RobotRecord {
            versions,
            current: Some(6),
            reserved: 6,
            candidate: None,
        };
        // Newest: v6; production kept: v6, v5; v1 gone already.
        assert_eq!(versions_to_prune(&record, 1, |_| false), vec![2, 3, 4]);
    }
}
