//! Whom the trainer believes. Every message from an agent names its robot twice, in its key and
//! in its payload; the trainer takes it only when both agree, the key is of its own fleet, the
//! robot is enrolled and, for torque, within its byte rate. A refusal is a typed
//! [`Refusal`] with a fixed label for `/metrics`, and nothing of a refused message reaches the
//! store or the registry.
//!
//! Pure: the clock is an argument, so tests drive the rate limit without waiting.

use std::collections::{BTreeSet, HashMap};
use std::time::Instant;

use sentinel_protocol::keys::parse_key;
use sentinel_protocol::{FleetId, RobotId};
use serde::{Deserialize, Serialize};

use crate::invalid_setting::{check, InvalidSetting};

/// Who may send data, and how fast (`[enrollment]` in trainer.toml).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Enrollment {
    /// The robots whose data is accepted. Absent: any robot id of the fleet (the demo and
    /// loopback tests; the trainer warns at start). A deployed trainer lists its robots.
    pub robots: Option<Vec<RobotId>>,
    /// Sustained torque bytes per second one robot may send (about 20x a robot's 12 kB/s at
    /// 100 Hz, so an agent that comes back after an outage catches up fast).
    pub max_bytes_per_s: u64,
    /// Seconds at that rate one robot may send at once (its bucket's capacity).
    pub burst_s: f64,
}

impl Default for Enrollment {
    fn default() -> Self {
        Enrollment {
            robots: None,
            max_bytes_per_s: 256 * 1024,
            burst_s: 60.0,
        }
    }
}

impl Enrollment {
    /// Checks the limits: a positive rate and burst.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        check(
            self.max_bytes_per_s >= 1,
            "enrollment.max_bytes_per_s",
            || "must be >= 1".into(),
        )?;
        check(
            self.burst_s.is_finite() && self.burst_s >= 1.0,
            "enrollment.burst_s",
            || "must be >= 1".into(),
        )
    }
}

/// Why a message from an agent is not believed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// The key is not a robot key of this trainer's fleet.
    #[error("key {key:?} is not a robot key of fleet {fleet}")]
    ForeignKey {
        /// The key it came on.
        key: String,
        /// This trainer's fleet.
        fleet: FleetId,
    },
    /// The key names one robot and the payload another.
    #[error("published under {key_robot}'s key but names {payload_robot}")]
    WrongKey {
        /// The robot of the key.
        key_robot: RobotId,
        /// The robot of the payload.
        payload_robot: RobotId,
    },
    /// The robot is not in the enrollment list.
    #[error("robot {robot} is not enrolled")]
    NotEnrolled {
        /// The robot.
        robot: RobotId,
    },
    /// The robot sent more than its byte rate allows; its agent sends the chunk again later.
    #[error("robot {robot} is over its rate of {limit} bytes/s")]
    RateLimited {
        /// The robot.
        robot: RobotId,
        /// Its sustained limit.
        limit: u64,
    },
    /// The robot sent shadow reports faster than an agent does (one a second).
    #[error("robot {robot} sends more than {limit} shadow reports/s")]
    TooManyReports {
        /// The robot.
        robot: RobotId,
        /// The sustained limit.
        limit: u64,
    },
}

impl Refusal {
    /// Its `reason` label.
    pub fn label(&self) -> &'static str {
        match self {
            Refusal::ForeignKey { .. } | Refusal::WrongKey { .. } => "wrong_key",
            Refusal::NotEnrolled { .. } => "not_enrolled",
            Refusal::RateLimited { .. } | Refusal::TooManyReports { .. } => "rate_limited",
        }
    }

    /// Every label, for series that exist from the start.
    pub const LABELS: [&'static str; 3] = ["wrong_key", "not_enrolled", "rate_limited"];
}

/// Shadow reports a robot may send per second, sustained (its agent sends one a second, so
/// twice that leaves room for a reconnect's catch-up) and in a burst.
pub const SHADOW_REPORTS_PER_S: f64 = 2.0;
/// See [`SHADOW_REPORTS_PER_S`].
pub const SHADOW_REPORT_BURST: f64 = 10.0;

/// A token bucket (of bytes, or of reports).
#[derive(Debug, Clone)]
struct Bucket {
    tokens: f64,
    last: Instant,
}

impl Bucket {
    /// Takes `cost` tokens at `now` from a bucket refilled at `rate` up to `capacity`; false
    /// (taking nothing) when it holds less, so a sender over its rate is slowed, never starved.
    fn take(&mut self, cost: f64, rate: f64, capacity: f64, now: Instant) -> bool {
        let elapsed = now.saturating_duration_since(self.last).as_secs_f64();
        self.tokens = (self.tokens + elapsed * rate).min(capacity);
        self.last = now;
        if cost > self.tokens {
            return false;
        }
        self.tokens -= cost;
        true
    }
}

/// The trainer's admission state: the fleet, the enrolled robots and each robot's bucket.
#[derive(Debug)]
pub struct Admission {
    fleet: FleetId,
    enrolled: Option<BTreeSet<RobotId>>,
    rate: f64,
    capacity: f64,
    buckets: HashMap<RobotId, Bucket>,
    reports: HashMap<RobotId, Bucket>,
}

impl Admission {
    /// Admission for `fleet` under `enrollment`.
    pub fn new(fleet: FleetId, enrollment: &Enrollment) -> Admission {
        let rate = enrollment.max_bytes_per_s.max(1) as f64;
        Admission {
            fleet,
            enrolled: enrollment
                .robots
                .as_ref()
                .map(|r| r.iter().cloned().collect()),
            rate,
            capacity: rate * enrollment.burst_s.max(1.0),
            buckets: HashMap::new(),
            reports: HashMap::new(),
        }
    }

    /// Whether any robot id is accepted (no enrollment list).
    pub fn is_open(&self) -> bool {
        self.enrolled.is_none()
    }

    /// A message that arrived on `key` and names `payload_robot`: believed when the key is a
    /// robot key of this fleet, its robot is the payload's and that robot is enrolled.
    pub fn sender(&self, key: &str, payload_robot: &RobotId) -> Result<(), Refusal> {
        let parsed = match parse_key(key) {
            Ok(p) if p.fleet == self.fleet => p,
            _ => {
                return Err(Refusal::ForeignKey {
                    key: key.to_owned(),
                    fleet: self.fleet.clone(),
                })
            }
        };
        if parsed.robot != *payload_robot {
            return Err(Refusal::WrongKey {
                key_robot: parsed.robot,
                payload_robot: payload_robot.clone(),
            });
        }
        self.enrolled(payload_robot)
    }

    /// Whether `robot` is enrolled (always, when enrollment is open).
    pub fn enrolled(&self, robot: &RobotId) -> Result<(), Refusal> {
        match &self.enrolled {
            Some(set) if !set.contains(robot) => Err(Refusal::NotEnrolled {
                robot: robot.clone(),
            }),
            _ => Ok(()),
        }
    }

    /// Takes `bytes` from `robot`'s bucket at `now`; refused when the bucket holds less. A
    /// refused message takes nothing, so a robot over its rate is slowed, never starved.
    pub fn take(&mut self, robot: &RobotId, bytes: usize, now: Instant) -> Result<(), Refusal> {
        let (rate, capacity) = (self.rate, self.capacity);
        let bucket = self.buckets.entry(robot.clone()).or_insert(Bucket {
            tokens: capacity,
            last: now,
        });
        if bucket.take(bytes as f64, rate, capacity, now) {
            Ok(())
        } else {
            Err(Refusal::RateLimited {
                robot: robot.clone(),
                limit: rate as u64,
            })
        }
    }

    /// Takes one shadow report of `robot` at `now` from its report bucket
    /// ([`SHADOW_REPORTS_PER_S`], [`SHADOW_REPORT_BURST`]).
    pub fn take_report(&mut self, robot: &RobotId, now: Instant) -> Result<(), Refusal> {
        let bucket = self.reports.entry(robot.clone()).or_insert(Bucket {
            tokens: SHADOW_REPORT_BURST,
            last: now,
        });
        if bucket.take(1.0, SHADOW_REPORTS_PER_S, SHADOW_REPORT_BURST, now) {
            Ok(())
        } else {
            Err(Refusal::TooManyReports {
                robot: robot.clone(),
                limit: SHADOW_REPORTS_PER_S as u64,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use sentinel_protocol::keys::{robot_key, Topic};

    use super::*;

    fn id(text: &str) -> RobotId {
        RobotId::new(text).unwrap()
    }

    fn fleet() -> FleetId {
        FleetId::new("plant-a").unwrap()
    }

    fn enrolled(robots: &[&str]) -> Enrollment {
        Enrollment {
            robots: Some(robots.iter().map(|r| id(r)).collect()),
            max_bytes_per_s: 1000,
            burst_s: 2.0,
        }
    }

    #[test]
    fn a_message_is_believed_only_under_its_own_robots_key_of_this_fleet() {
        let a = Admission::new(fleet(), &enrolled(&["arm-01", "arm-02"]));
        let key = |f: &FleetId, r: &str, t| robot_key(f, &id(r), t);
        for topic in [Topic::Torque, Topic::Alarm, Topic::ModelAck] {
            assert_eq!(
                a.sender(&key(&fleet(), "arm-01", topic), &id("arm-01")),
                Ok(())
            );
            assert_eq!(
                a.sender(&key(&fleet(), "arm-01", topic), &id("arm-02")),
                Err(Refusal::WrongKey {
                    key_robot: id("arm-01"),
                    payload_robot: id("arm-02")
                })
            );
            let other = FleetId::new("plant-b").unwrap();
            let refused = a.sender(&key(&other, "arm-01", topic), &id("arm-01"));
            assert!(
                matches!(refused, Err(Refusal::ForeignKey { .. })),
                "{refused:?}"
            );
        }
        let refused = a.sender("not/a/key", &id("arm-01")).unwrap_err();
        assert_eq!(refused.label(), "wrong_key");
        assert!(refused.to_string().contains("not/a/key"), "{refused}");
    }

    #[test]
    fn a_robot_outside_the_enrollment_list_is_refused_and_an_open_list_takes_any() {
        let listed = Admission::new(fleet(), &enrolled(&["arm-01"]));
        let key = robot_key(&fleet(), &id("arm-09"), Topic::Torque);
        let refused = listed.sender(&key, &id("arm-09")).unwrap_err();
        assert_eq!(
            refused,
            Refusal::NotEnrolled {
                robot: id("arm-09")
            }
        );
        assert_eq!(refused.label(), "not_enrolled");
        assert!(!listed.is_open());
        let open = Admission::new(fleet(), &Enrollment::default());
        assert!(open.is_open());
        assert_eq!(open.sender(&key, &id("arm-09")), Ok(()));
    }

    #[test]
    fn the_rate_limit_allows_a_burst_then_the_sustained_rate_per_robot() {
        // 1000 B/s, a 2 s burst: 2000 bytes at once, then 1000 per second.
        let mut a = Admission::new(fleet(), &enrolled(&["arm-01", "arm-02"]));
        let t0 = Instant::now();
        let arm1 = id("arm-01");
        assert_eq!(a.take(&arm1, 1500, t0), Ok(()));
        assert_eq!(a.take(&arm1, 500, t0), Ok(()));
        let refused = a.take(&arm1, 1, t0).unwrap_err();
        assert_eq!(
            refused,
            Refusal::RateLimited {
                robot: arm1.clone(),
                limit: 1000
            }
        );
        // Another robot has its own bucket.
        assert_eq!(a.take(&id("arm-02"), 2000, t0), Ok(()));
        // Half a second refills 500 bytes; a refused take costs nothing.
        let t1 = t0 + Duration::from_millis(500);
        assert!(a.take(&arm1, 600, t1).is_err());
        assert_eq!(a.take(&arm1, 500, t1), Ok(()));
        // A long pause refills up to the burst, not beyond.
        let t2 = t1 + Duration::from_secs(3600);
        assert_eq!(a.take(&arm1, 2000, t2), Ok(()));
        assert!(a.take(&arm1, 1, t2).is_err());
    }

    #[test]
    fn limits_must_be_positive() {
        let mut e = Enrollment::default();
        assert!(e.validate().is_ok());
        e.max_bytes_per_s = 0;
        assert!(e.validate().is_err());
        e = Enrollment {
            burst_s: f64::NAN,
            ..Enrollment::default()
        };
        assert!(e.validate().is_err());
    }

    #[test]
    fn shadow_reports_are_held_to_an_agent_s_pace() {
        let mut a = Admission::new(FleetId::new("demo").unwrap(), &Enrollment::default());
        let (arm, t0) = (id("arm-01"), Instant::now());
        let burst = SHADOW_REPORT_BURST as usize;
        for _ in 0..burst {
            a.take_report(&arm, t0).unwrap();
        }
        let refused = a.take_report(&arm, t0).unwrap_err();
        assert_eq!(refused.label(), "rate_limited");
        assert!(refused.to_string().contains("shadow reports"), "{refused}");
        assert!(
            a.take_report(&id("arm-02"), t0).is_ok(),
            "each robot has its own bucket"
        );
        // A second later, two more (an agent sends one a second).
        let t1 = t0 + Duration::from_secs(1);
        a.take_report(&arm, t1).unwrap();
        a.take_report(&arm, t1).unwrap();
        assert!(a.take_report(&arm, t1).is_err());
        // Torque is not charged for reports.
        assert!(a.take(&arm, 1000, t1).is_ok());
    }
}
