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
use sentinel_protocol::ShadowCounts;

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
    /// Production's version, score and threshold for the window.
    pub production: (u64, f32, f32),
}

/// One shadowed window and the tally after it, from the scoring thread to the shadow
/// report's publisher.
#[derive(Debug, Clone, Copy)]
pub struct ShadowNote {
    /// The window.
    pub window: ShadowWindow,
    /// Everything since the candidate was loaded.
    pub counts: ShadowCounts,
}

/// A candidate model in shadow: its scorer, its hysteresis, its tally.
pub struct Shadow {
    model: LoadedModel,
    hysteresis: Hysteresis,
    tally: ShadowCounts,
}

impl Shadow {
    /// Shadows `model` with the agent's alarm policy.
    pub fn new(model: LoadedModel, policy: AlarmPolicy) -> Shadow {
        Shadow {
            model,
            hysteresis: Hysteresis::new(policy),
            tally: ShadowCounts::default(),
        }
    }

    /// The candidate's version.
    pub fn version(&self) -> u64 {
        self.model.version
    }

    /// The tally so far.
    pub fn tally(&self) -> ShadowCounts {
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
        production: (u64, f32, f32),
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
            production,
        })
    }
}
