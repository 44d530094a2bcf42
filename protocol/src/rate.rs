//! The frame rates Sentinel trains and scores at, stated once.
//!
//! voraus-AD records at 100 Hz; the paper evaluates that rate and three thinnings of it (every
//! 2nd, 4th and 10th frame). A [`Rate`] knows its divider from the 100 Hz source and the paper's
//! window at that rate, so no caller spells `100 | 50 | 25 | 10` again. In config files it is
//! the plain number (`rate_hz = 100`); on the command line too (`--rate 50`).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::bundle::WindowSpec;

/// A supported frame rate.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default, Serialize, Deserialize,
)]
#[serde(try_from = "u32", into = "u32")]
pub enum Rate {
    /// 100 Hz: every frame of a voraus-AD recording or of the simulator.
    #[default]
    Hz100,
    /// 50 Hz: every 2nd frame.
    Hz50,
    /// 25 Hz: every 4th frame.
    Hz25,
    /// 10 Hz: every 10th frame.
    Hz10,
}

/// A rate that is not one of [`Rate::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{given} Hz is not a supported rate; expected one of 100, 50, 25, 10")]
pub struct RateError {
    /// What was asked for, as written.
    pub given: String,
}

impl Rate {
    /// Every rate, fastest first.
    pub const ALL: [Rate; 4] = [Rate::Hz100, Rate::Hz50, Rate::Hz25, Rate::Hz10];

    /// The rate recordings and the simulator produce; the others keep every
    /// [`Rate::divider`]-th frame of it.
    pub const SOURCE: Rate = Rate::Hz100;

    /// Frames per second.
    pub const fn hz(self) -> u32 {
        match self {
            Rate::Hz100 => 100,
            Rate::Hz50 => 50,
            Rate::Hz25 => 25,
            Rate::Hz10 => 10,
        }
    }

    /// Frames per second, as the `f32` that messages and manifests carry.
    pub const fn hz_f32(self) -> f32 {
        self.hz() as f32
    }

    /// Keep every n-th frame of a [`Rate::SOURCE`] stream to get this rate.
    pub const fn divider(self) -> u64 {
        (Rate::SOURCE.hz() / self.hz()) as u64
    }

    /// The rate of `hz` frames per second.
    pub fn from_hz(hz: u32) -> Result<Rate, RateError> {
        Rate::ALL
            .into_iter()
            .find(|r| r.hz() == hz)
            .ok_or_else(|| RateError {
                given: hz.to_string(),
            })
    }

    /// The rate a message or manifest states as a float (exact match only).
    pub fn from_hz_f32(hz: f32) -> Result<Rate, RateError> {
        Rate::ALL
            .into_iter()
            .find(|r| r.hz_f32() == hz)
            .ok_or_else(|| RateError {
                given: hz.to_string(),
            })
    }

    /// The paper's windows at this rate: 150/50 frames at 100 and 50 Hz, 75/25 at 25 Hz, 30/10
    /// at 10 Hz. The trainer cuts these and agents expect them.
    pub const fn paper_window(self) -> WindowSpec {
        let (length, stride) = match self {
            Rate::Hz100 | Rate::Hz50 => (150, 50),
            Rate::Hz25 => (75, 25),
            Rate::Hz10 => (30, 10),
        };
        WindowSpec {
            length,
            stride,
            rate_hz: self.hz_f32(),
        }
    }
}

impl TryFrom<u32> for Rate {
    type Error = RateError;

    fn try_from(hz: u32) -> Result<Rate, RateError> {
        Rate::from_hz(hz)
    }
}

impl From<Rate> for u32 {
    fn from(rate: Rate) -> u32 {
        rate.hz()
    }
}

impl FromStr for Rate {
    type Err = RateError;

    /// `100`, `50`, `25` or `10` (a trailing `hz` or ` Hz` is accepted).
    fn from_str(text: &str) -> Result<Rate, RateError> {
        let digits = text.trim();
        let digits = digits
            .strip_suffix("Hz")
            .or_else(|| digits.strip_suffix("hz"))
            .unwrap_or(digits)
            .trim_end();
        digits
            .parse::<u32>()
            .ok()
            .and_then(|hz| Rate::from_hz(hz).ok())
            .ok_or_else(|| RateError {
                given: text.to_owned(),
            })
    }
}

/// Prints the number of frames per second (`100`), so `"{rate} Hz"` reads naturally.
impl fmt::Display for Rate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.hz())
    }
}

#[cfg(feature = "clap")]
impl clap::ValueEnum for Rate {
    fn value_variants<'a>() -> &'a [Self] {
        &Rate::ALL
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(match self {
            Rate::Hz100 => clap::builder::PossibleValue::new("100").help("every frame"),
            Rate::Hz50 => clap::builder::PossibleValue::new("50").help("every 2nd frame"),
            Rate::Hz25 => clap::builder::PossibleValue::new("25").help("every 4th frame"),
            Rate::Hz10 => clap::builder::PossibleValue::new("10").help("every 10th frame"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dividers_and_windows_are_the_papers() {
        let table: Vec<_> = Rate::ALL
            .iter()
            .map(|r| {
                let w = r.paper_window();
                (r.hz(), r.divider(), w.length, w.stride, w.rate_hz)
            })
            .collect();
        assert_eq!(
            table,
            [
                (100, 1, 150, 50, 100.0),
                (50, 2, 150, 50, 50.0),
                (25, 4, 75, 25, 25.0),
                (10, 10, 30, 10, 10.0)
            ]
        );
    }

    #[test]
    fn parsing_names_the_valid_rates() {
        assert_eq!("50".parse::<Rate>(), Ok(Rate::Hz50));
        assert_eq!("25 Hz".parse::<Rate>(), Ok(Rate::Hz25));
        let err = "33".parse::<Rate>().unwrap_err().to_string();
        assert_eq!(
            err,
            "33 Hz is not a supported rate; expected one of 100, 50, 25, 10"
        );
        assert!(Rate::from_hz_f32(99.5).is_err());
        assert_eq!(Rate::from_hz_f32(10.0), Ok(Rate::Hz10));
    }

    #[test]
    fn serde_writes_the_number() {
        #[derive(Serialize, Deserialize, PartialEq, Debug)]
        struct C {
            rate_hz: Rate,
        }
        let json = serde_json::to_string(&C {
            rate_hz: Rate::Hz10,
        })
        .unwrap();
        assert_eq!(json, r#"{"rate_hz":10}"#);
        assert!(serde_json::from_str::<C>(r#"{"rate_hz":33}"#)
            .unwrap_err()
            .to_string()
            .contains("expected one of 100, 50, 25, 10"));
    }
}
