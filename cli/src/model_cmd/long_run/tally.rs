//! What the long run counts, as plain data driven by the scoring core's outcomes: normal
//! operation's windows, onsets and false alarms, each fault's alarm and delay, and the
//! operating curve replayed over the recorded scores. Pure: tested without a model.

use sentinel_agent::scoring::FrameOutcome;
use sentinel_protocol::alarm::{AlarmPolicy, Hysteresis, Transition};
use sentinel_protocol::AlarmState;

/// One fault's stream of windows: each one's score, and its seconds after the fault's onset
/// when it belongs to the fault's cycle.
pub type FaultWindows = Vec<(f32, Option<f64>)>;

/// What normal operation produced.
#[derive(Debug, Default, Clone, PartialEq, serde::Serialize)]
pub struct NormalTally {
    /// Hours streamed.
    pub hours: f64,
    /// Windows scored.
    pub windows: u64,
    /// Single-window onsets: a window above the threshold after one below (or a run's first).
    pub window_onsets: u64,
    /// Alarms raised (the agent's hysteresis): each one a false alarm.
    pub alarms: u64,
    #[serde(skip)]
    above: bool,
    /// Every run's window scores, for [`operating_curve`].
    #[serde(skip)]
    pub scores: Vec<Vec<f32>>,
}

impl NormalTally {
    /// Counts one frame's outcome.
    pub fn observe(&mut self, out: &FrameOutcome) {
        if let Some(w) = out.scored {
            self.windows += 1;
            if let Some(run) = self.scores.last_mut() {
                run.push(w.score);
            }
            let above = w.score > w.threshold;
            if above && !self.above {
                self.window_onsets += 1;
            }
            self.above = above;
        }
        if out
            .alarm
            .as_ref()
            .is_some_and(|a| a.state == AlarmState::Raised)
        {
            self.alarms += 1;
        }
    }

    /// A new run: its first window above the threshold is an onset.
    pub fn restart(&mut self) {
        self.above = false;
        self.scores.push(Vec::new());
    }

    /// Per robot-day (24 h).
    pub fn per_day(&self, count: u64) -> f64 {
        if self.hours > 0.0 {
            count as f64 * 24.0 / self.hours
        } else {
            f64::NAN
        }
    }
}

/// One category's faults.
#[derive(Debug, Default, Clone, PartialEq, serde::Serialize)]
pub struct FaultTally {
    /// Faults run.
    pub samples: usize,
    /// Seconds from each alarmed fault's onset to the first window end in alarm.
    pub delays_s: Vec<f64>,
    /// Each fault's windows: score, and seconds after the onset for windows of its cycle.
    #[serde(skip)]
    pub windows: Vec<FaultWindows>,
}

impl FaultTally {
    /// Share of its faults alarmed.
    pub fn alarmed_share(&self) -> f64 {
        if self.samples == 0 {
            return f64::NAN;
        }
        self.delays_s.len() as f64 / self.samples as f64
    }

    /// Median time to alarm, seconds (NaN when none was alarmed).
    pub fn median_delay_s(&self) -> f64 {
        let mut d = self.delays_s.clone();
        if d.is_empty() {
            return f64::NAN;
        }
        d.sort_by(f64::total_cmp);
        let mid = d.len() / 2;
        if d.len() % 2 == 1 {
            d[mid]
        } else {
            0.5 * (d[mid - 1] + d[mid])
        }
    }
}

/// Whether the fault in a stream was alarmed and when: the alarm state at each window end
/// of the fault's cycle (a fault is alarmed when the alarm is up at any window during its
/// sample), timed from its onset.
#[derive(Debug, Default)]
pub struct FaultWatch {
    raised: bool,
    /// Seconds from onset to the first window end in alarm, once seen.
    pub delay_s: Option<f64>,
    /// The stream's windows: score, and seconds after the onset within the fault's cycle.
    pub windows: FaultWindows,
}

impl FaultWatch {
    /// Counts one frame's outcome; `since_onset_s` is the frame's time after the fault's onset
    /// (`None` outside the fault's cycle).
    pub fn observe(&mut self, out: &FrameOutcome, since_onset_s: Option<f64>) {
        if let Some(alarm) = &out.alarm {
            self.raised = alarm.state == AlarmState::Raised;
        }
        if let Some(w) = out.scored {
            self.windows.push((w.score, since_onset_s));
        }
        if let (true, Some(t), None, Some(_)) =
            (self.raised, since_onset_s, self.delay_s, out.scored)
        {
            self.delay_s = Some(t.max(0.0));
        }
    }
}

/// One threshold's operating point, replayed with the agent's hysteresis over the recorded
/// window scores.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct OperatingPoint {
    /// The threshold, as a multiple of the model's.
    pub factor: f32,
    /// False alarms per robot-day.
    pub false_alarms_per_day: f64,
    /// Mean over categories of the share of faults alarmed.
    pub alarmed_share: f64,
}

/// The operating point at each `factor` times `threshold`: false alarms per robot-day over
/// the normal runs (`hours` in all) and the mean alarmed share over the categories' faults (a
/// fault is alarmed when the alarm is up at a window of its cycle).
pub fn operating_curve(
    runs: &[Vec<f32>],
    hours: f64,
    faults: &[&[FaultWindows]],
    threshold: f32,
    factors: &[f32],
) -> Vec<OperatingPoint> {
    factors
        .iter()
        .map(|&factor| {
            let t = threshold * factor;
            let alarms: usize = runs
                .iter()
                .map(|run| {
                    let mut h = Hysteresis::new(AlarmPolicy::default());
                    run.iter()
                        .filter(|&&s| h.update(s > t) == Some(Transition::Raised))
                        .count()
                })
                .sum();
            let shares: Vec<f64> = faults
                .iter()
                .map(|category| {
                    let alarmed = category
                        .iter()
                        .filter(|windows| {
                            let mut h = Hysteresis::new(AlarmPolicy::default());
                            windows.iter().any(|&(s, in_fault)| {
                                h.update(s > t);
                                h.active() && in_fault.is_some()
                            })
                        })
                        .count();
                    alarmed as f64 / category.len().max(1) as f64
                })
                .collect();
            OperatingPoint {
                factor,
                false_alarms_per_day: alarms as f64 * 24.0 / hours,
                alarmed_share: shares.iter().sum::<f64>() / shares.len().max(1) as f64,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use sentinel_agent::scoring::ScoredWindow;
    use sentinel_protocol::{AlarmEvent, RobotId};

    fn window(score: f32) -> FrameOutcome {
        FrameOutcome {
            scored: Some(ScoredWindow {
                index: 0,
                version: 1,
                start_ns: 0,
                end_ns: 0,
                score,
                threshold: 1.0,
                latency_s: 0.0,
                joint_shares: [0.0; 6],
            }),
            ..FrameOutcome::default()
        }
    }

    fn alarm(state: AlarmState, score: f32) -> FrameOutcome {
        FrameOutcome {
            alarm: Some(AlarmEvent {
                robot: RobotId::new("arm-01").unwrap(),
                state,
                window_start_ns: 0,
                window_end_ns: 0,
                score,
                threshold: 1.0,
                channel_contributions: Vec::new(),
                model_version: 1,
            }),
            ..window(score)
        }
    }

    #[test]
    fn normal_operation_counts_onsets_and_alarms_per_day() {
        let mut t = NormalTally::default();
        for out in [
            window(0.5),
            window(2.0),
            alarm(AlarmState::Raised, 2.0),
            window(0.1),
        ] {
            t.observe(&out);
        }
        t.restart();
        t.observe(&window(3.0));
        t.hours = 12.0;
        assert_eq!((t.windows, t.window_onsets, t.alarms), (5, 2, 1));
        assert_eq!(t.per_day(t.alarms), 2.0);
    }

    #[test]
    fn a_fault_is_alarmed_from_the_first_window_in_alarm_during_it() {
        let mut w = FaultWatch::default();
        w.observe(&window(0.1), None);
        w.observe(&window(2.0), Some(-1.0));
        assert_eq!(w.delay_s, None, "no alarm yet");
        w.observe(&alarm(AlarmState::Raised, 2.0), Some(0.5));
        w.observe(&window(2.0), Some(1.0));
        assert_eq!(w.delay_s, Some(0.5));

        let mut missed = FaultWatch::default();
        missed.observe(&alarm(AlarmState::Raised, 2.0), None);
        missed.observe(&alarm(AlarmState::Cleared, 0.1), None);
        missed.observe(&window(0.1), Some(3.0));
        assert_eq!(
            missed.delay_s, None,
            "an alarm before the fault, cleared, is not its alarm"
        );
    }

    #[test]
    fn the_curve_replays_the_hysteresis_at_each_threshold() {
        // One hour of normal windows with one pair above 1.5 and a lone one above 3.
        let mut run = vec![1.0_f32; 100];
        run[10] = 1.6;
        run[11] = 1.7;
        run[50] = 3.5;
        // A fault whose two windows in its cycle score 2.5.
        let fault = vec![(1.0, None), (2.5, Some(0.0)), (2.5, Some(0.5)), (1.0, None)];
        let faults = [std::slice::from_ref(&fault)];
        let curve = operating_curve(&[run], 1.0, &faults, 1.0, &[1.2, 2.0, 3.0]);
        assert_eq!(
            curve[0].false_alarms_per_day, 24.0,
            "the pair raises one alarm"
        );
        assert_eq!(curve[1].false_alarms_per_day, 0.0, "a lone window does not");
        assert_eq!(curve[0].alarmed_share, 1.0);
        assert_eq!(curve[1].alarmed_share, 1.0);
        assert_eq!(curve[2].alarmed_share, 0.0);
    }

    #[test]
    fn medians_and_shares() {
        let t = FaultTally {
            samples: 4,
            delays_s: vec![3.0, 1.0, 2.0],
            windows: Vec::new(),
        };
        assert_eq!((t.alarmed_share(), t.median_delay_s()), (0.75, 2.0));
        assert!(FaultTally::default().median_delay_s().is_nan());
    }
}
