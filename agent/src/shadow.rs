//! Shadow scoring: a candidate model scores every window next to the production model, on the
//! scoring thread, right after it, and never raises an alarm.
//!
//! The candidate is verified exactly like a production bundle ([`crate::update::load`]); here
//! it only keeps its own hysteresis (what it *would* have alarmed) and a tally of how it
//! compares with production, which the trainer's promotion policy reads: how often it flags
//! windows production calls normal, and how much of what production flags it flags too.
//! [`Shadow::score`] is a plain function of its state and the window, so tests drive it
//! without a thread or a network.

use sentinel_protocol::alarm::{AlarmPolicy, Hysteresis, Transition};

use crate::update::LoadedModel;

/// What the candidate made of one window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShadowWindow {
    /// The window's index in the stream (the production window's).
    pub index: u64,
    /// The candidate's version.
    pub version: u64,
    /// The candidate's score.
    pub score: f32,
    /// The candidate's threshold.
    pub threshold: f32,
    /// Whether the candidate's score is above its threshold.
    pub anomalous: bool,
    /// Whether the candidate's own hysteresis would have an alarm active after this window.
    pub would_alarm: bool,
    /// Whether the candidate's hysteresis would have raised an alarm at this window.
    pub would_raise: bool,
    /// Whether the candidate called the window as production did.
    pub agrees: bool,
}

/// How a candidate compares with production over the windows it shadowed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ShadowTally {
    /// Windows scored by both.
    pub windows: u64,
    /// Windows both called the same way.
    pub agreed: u64,
    /// Windows production called normal.
    pub production_normal: u64,
    /// Of those, the ones the candidate flagged (its false alarms, as far as production knows).
    pub flagged_on_normal: u64,
    /// Windows production flagged.
    pub production_flagged: u64,
    /// Of those, the ones the candidate flagged too.
    pub flagged_with_production: u64,
    /// Alarms the candidate's hysteresis would have raised.
    pub would_raise: u64,
}

impl ShadowTally {
    /// Share of production-normal windows the candidate flagged (0 before any).
    pub fn flagged_on_normal_rate(&self) -> f64 {
        ratio(self.flagged_on_normal, self.production_normal)
    }

    /// Share of production-flagged windows the candidate flagged too (1 before any: it has
    /// missed nothing yet).
    pub fn production_flags_caught(&self) -> f64 {
        if self.production_flagged == 0 {
            1.0
        } else {
            ratio(self.flagged_with_production, self.production_flagged)
        }
    }

    /// Share of windows both called the same way (1 before any).
    pub fn agreement(&self) -> f64 {
        if self.windows == 0 {
            1.0
        } else {
            ratio(self.agreed, self.windows)
        }
    }
}

fn ratio(part: u64, whole: u64) -> f64 {
    if whole == 0 {
        0.0
    } else {
        part as f64 / whole as f64
    }
}

/// A candidate model in shadow: its scorer, its hysteresis, its tally.
pub struct Shadow {
    model: LoadedModel,
    hysteresis: Hysteresis,
    tally: ShadowTally,
}

impl Shadow {
    /// Shadows `model` with the agent's alarm policy.
    pub fn new(model: LoadedModel, policy: AlarmPolicy) -> Shadow {
        Shadow {
            model,
            hysteresis: Hysteresis::new(policy),
            tally: ShadowTally::default(),
        }
    }

    /// The candidate's version.
    pub fn version(&self) -> u64 {
        self.model.version
    }

    /// The tally so far.
    pub fn tally(&self) -> ShadowTally {
        self.tally
    }

    /// The stream broke (a bad frame or a gap): the candidate's smoothing starts over, as
    /// production's does.
    pub fn reset_stream(&mut self) {
        self.model.scorer.reset_stream();
    }

    /// Scores window `index` (production called it `production_anomalous`); `None` when the
    /// candidate cannot score it (it was laid out for these frames, so this does not happen).
    pub fn score(
        &mut self,
        index: u64,
        window: &[f32],
        production_anomalous: bool,
    ) -> Option<ShadowWindow> {
        let s = self.model.score(window).ok()?;
        let t = &mut self.tally;
        t.windows += 1;
        let agrees = s.is_anomalous == production_anomalous;
        t.agreed += u64::from(agrees);
        if production_anomalous {
            t.production_flagged += 1;
            t.flagged_with_production += u64::from(s.is_anomalous);
        } else {
            t.production_normal += 1;
            t.flagged_on_normal += u64::from(s.is_anomalous);
        }
        let would_raise = self.hysteresis.update(s.is_anomalous) == Some(Transition::Raised);
        t.would_raise += u64::from(would_raise);
        Some(ShadowWindow {
            index,
            version: self.model.version,
            score: s.score,
            threshold: self.model.threshold,
            anomalous: s.is_anomalous,
            would_alarm: self.hysteresis.active(),
            would_raise,
            agrees,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tally_compares_the_candidate_with_production() {
        let mut t = ShadowTally::default();
        assert_eq!(
            (
                t.flagged_on_normal_rate(),
                t.production_flags_caught(),
                t.agreement()
            ),
            (0.0, 1.0, 1.0),
            "nothing shadowed yet: no false alarm, nothing missed"
        );
        t = ShadowTally {
            windows: 10,
            agreed: 7,
            production_normal: 8,
            flagged_on_normal: 2,
            production_flagged: 2,
            flagged_with_production: 1,
            would_raise: 1,
        };
        assert_eq!(t.flagged_on_normal_rate(), 0.25);
        assert_eq!(t.production_flags_caught(), 0.5);
        assert_eq!(t.agreement(), 0.7);
    }
}
