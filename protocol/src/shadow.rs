//! Shadow scoring on the wire: the trainer puts a candidate bundle in shadow on the robot's
//! [`Topic::ModelCandidate`](crate::keys::Topic::ModelCandidate) key (a [`ModelBundle`](crate::ModelBundle),
//! or a [`CandidateWithdrawal`] to drop it), and the agent reports how the candidate compares
//! with production on [`Topic::Shadow`](crate::keys::Topic::Shadow) ([`ShadowReport`]).
//!
//! A report carries the running tally since the candidate was loaded, so a lost report costs
//! nothing but freshness: the trainer's promotion policy reads the newest one. The per-window
//! summaries are what a person plots; the tally is what a decision reads.

use serde::{Deserialize, Serialize};

use crate::agent_to_trainer::MAX_TEXT_LEN;
use crate::codec::{check_counter, check_finite, check_text, InvalidMessage, Message, MessageKind};
use crate::ids::RobotId;

/// At most this many window summaries in one report (the agent sends at most one report a
/// second; at 100 Hz a window comes every half second, so nothing is cut in normal use).
pub const MAX_SHADOW_WINDOWS: usize = 256;

/// How the candidate compared with production over every window it shadowed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShadowCounts {
    /// Windows scored by both.
    pub windows: u64,
    /// Windows both called the same way.
    pub agreed: u64,
    /// Windows production called normal.
    pub production_normal: u64,
    /// Of those, the ones the candidate flagged.
    pub flagged_on_normal: u64,
    /// Windows production flagged.
    pub production_flagged: u64,
    /// Of those, the ones the candidate flagged too.
    pub flagged_with_production: u64,
    /// Alarms the candidate's own hysteresis would have raised.
    pub would_raise: u64,
}

impl ShadowCounts {
    /// Share of production-normal windows the candidate flagged (0 before any).
    pub fn flagged_on_normal_rate(&self) -> f64 {
        ratio(self.flagged_on_normal, self.production_normal, 0.0)
    }

    /// Share of production's flags the candidate flagged too (1 before any: it missed none).
    pub fn production_flags_caught(&self) -> f64 {
        ratio(self.flagged_with_production, self.production_flagged, 1.0)
    }

    /// Share of windows both called the same way (1 before any).
    pub fn agreement(&self) -> f64 {
        ratio(self.agreed, self.windows, 1.0)
    }

    fn check(&self) -> Result<(), InvalidMessage> {
        check_counter("windows", self.windows)?;
        let parts = [
            ("agreed", self.agreed, self.windows),
            ("production_normal", self.production_normal, self.windows),
            ("production_flagged", self.production_flagged, self.windows),
            (
                "flagged_on_normal",
                self.flagged_on_normal,
                self.production_normal,
            ),
            (
                "flagged_with_production",
                self.flagged_with_production,
                self.production_flagged,
            ),
            ("would_raise", self.would_raise, self.windows),
        ];
        for (field, part, whole) in parts {
            if part > whole {
                return Err(InvalidMessage::OutOfRange {
                    field,
                    detail: format!("{part}, more than the {whole} windows it is a share of"),
                });
            }
        }
        if self.production_normal + self.production_flagged != self.windows {
            return Err(InvalidMessage::OutOfRange {
                field: "production_normal",
                detail: format!(
                    "{} normal + {} flagged windows, but {} windows",
                    self.production_normal, self.production_flagged, self.windows
                ),
            });
        }
        Ok(())
    }
}

fn ratio(part: u64, whole: u64, empty: f64) -> f64 {
    if whole == 0 {
        empty
    } else {
        part as f64 / whole as f64
    }
}

/// One window as both models saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShadowSummary {
    /// The window's index in the agent's stream.
    pub index: u64,
    /// Production's score and threshold.
    pub production_score: f32,
    /// Production's threshold.
    pub production_threshold: f32,
    /// The candidate's score.
    pub score: f32,
    /// The candidate's threshold.
    pub threshold: f32,
    /// Whether the candidate's hysteresis would have an alarm active after this window.
    pub would_alarm: bool,
    /// Whether the candidate called the window as production did.
    pub agrees: bool,
}

/// An agent's report on the candidate it shadows, at most once a second.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShadowReport {
    /// The robot.
    pub robot: RobotId,
    /// The candidate's version.
    pub candidate_version: u64,
    /// The production model's version it was compared with (the newest, if it changed).
    pub production_version: u64,
    /// Everything since the candidate was loaded.
    pub counts: ShadowCounts,
    /// The windows since the last report, oldest first, at most [`MAX_SHADOW_WINDOWS`].
    pub windows: Vec<ShadowSummary>,
    /// Summaries left out since the candidate was loaded (more windows than a report holds).
    pub windows_left_out: u64,
}

impl Message for ShadowReport {
    const KIND: MessageKind = MessageKind::ShadowReport;

    fn validate(&self) -> Result<(), InvalidMessage> {
        check_counter("candidate_version", self.candidate_version)?;
        check_counter("production_version", self.production_version)?;
        check_counter("windows_left_out", self.windows_left_out)?;
        self.counts.check()?;
        if self.windows.len() > MAX_SHADOW_WINDOWS {
            return Err(InvalidMessage::OutOfRange {
                field: "windows",
                detail: format!(
                    "{} summaries, at most {MAX_SHADOW_WINDOWS}",
                    self.windows.len()
                ),
            });
        }
        for w in &self.windows {
            check_counter("windows.index", w.index)?;
            check_finite(
                "windows.score",
                &[
                    w.production_score,
                    w.production_threshold,
                    w.score,
                    w.threshold,
                ],
            )?;
        }
        Ok(())
    }
}

/// The trainer takes back the candidate `version` of `robot`: the agent drops it (a promotion
/// instead arrives as that version on the production bundle key).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CandidateWithdrawal {
    /// The robot.
    pub robot: RobotId,
    /// The candidate version to drop (a newer one than the agent shadows is ignored).
    pub version: u64,
    /// Why, for the agent's log, at most [`MAX_TEXT_LEN`] bytes.
    pub reason: String,
}

impl Message for CandidateWithdrawal {
    const KIND: MessageKind = MessageKind::CandidateWithdrawal;

    fn validate(&self) -> Result<(), InvalidMessage> {
        check_counter("version", self.version)?;
        check_text("reason", &self.reason, MAX_TEXT_LEN)
    }
}

/// What the candidate key carries.
#[derive(Debug)]
pub enum CandidateOrder<'a> {
    /// Shadow this bundle: its bytes, verified by the agent exactly as a production bundle.
    Shadow(&'a [u8]),
    /// Drop the candidate.
    Withdraw(CandidateWithdrawal),
}

impl CandidateOrder<'_> {
    /// Reads a candidate key's payload by its kind byte: a withdrawal is decoded here, any
    /// other payload is a bundle to verify.
    pub fn read(bytes: &[u8]) -> Result<CandidateOrder<'_>, crate::DecodeError> {
        if crate::codec::kind_byte(bytes) == Some(MessageKind::CandidateWithdrawal as u8) {
            crate::decode(bytes).map(CandidateOrder::Withdraw)
        } else {
            Ok(CandidateOrder::Shadow(bytes))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report() -> ShadowReport {
        ShadowReport {
            robot: RobotId::new("arm-01").unwrap(),
            candidate_version: 3,
            production_version: 2,
            counts: ShadowCounts {
                windows: 10,
                agreed: 9,
                production_normal: 8,
                flagged_on_normal: 1,
                production_flagged: 2,
                flagged_with_production: 2,
                would_raise: 1,
            },
            windows: vec![ShadowSummary {
                index: 4,
                production_score: 1.0,
                production_threshold: 2.0,
                score: 2.5,
                threshold: 2.0,
                would_alarm: false,
                agrees: false,
            }],
            windows_left_out: 0,
        }
    }

    #[test]
    fn a_report_round_trips_and_its_rates_read_the_counts() {
        let r = report();
        assert_eq!(
            crate::decode::<ShadowReport>(&crate::encode(&r).unwrap()).unwrap(),
            r
        );
        assert_eq!(r.counts.flagged_on_normal_rate(), 0.125);
        assert_eq!(r.counts.production_flags_caught(), 1.0);
        assert_eq!(r.counts.agreement(), 0.9);
        let empty = ShadowCounts::default();
        assert_eq!(
            (
                empty.flagged_on_normal_rate(),
                empty.production_flags_caught()
            ),
            (0.0, 1.0)
        );
    }

    #[test]
    fn inconsistent_counts_and_bad_summaries_are_refused() {
        let mut r = report();
        r.counts.flagged_on_normal = 9;
        assert!(matches!(
            r.validate(),
            Err(InvalidMessage::OutOfRange {
                field: "flagged_on_normal",
                ..
            })
        ));
        let mut r = report();
        r.counts.production_normal = 7;
        assert!(
            r.validate().is_err(),
            "normal + flagged must be every window"
        );
        let mut r = report();
        r.windows[0].score = f32::NAN;
        assert!(matches!(
            r.validate(),
            Err(InvalidMessage::NonFinite { .. })
        ));
        let mut r = report();
        r.windows = vec![r.windows[0]; MAX_SHADOW_WINDOWS + 1];
        assert!(matches!(
            r.validate(),
            Err(InvalidMessage::OutOfRange {
                field: "windows",
                ..
            })
        ));
    }

    #[test]
    fn the_candidate_key_tells_a_withdrawal_from_a_bundle() {
        let w = CandidateWithdrawal {
            robot: RobotId::new("arm-01").unwrap(),
            version: 3,
            reason: "flagged 9% of normal windows".into(),
        };
        let bytes = crate::encode(&w).unwrap();
        match CandidateOrder::read(&bytes).unwrap() {
            CandidateOrder::Withdraw(back) => assert_eq!(back, w),
            CandidateOrder::Shadow(_) => panic!("a withdrawal read as a bundle"),
        }
        assert!(matches!(
            CandidateOrder::read(b"junk"),
            Ok(CandidateOrder::Shadow(_))
        ));
        let mut truncated = bytes.clone();
        truncated.truncate(6);
        assert!(CandidateOrder::read(&truncated).is_err());
    }
}
