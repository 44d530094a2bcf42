//! Which wire format each robot's agent speaks, and so how every message to it goes out: a fleet
//! upgrades agent by agent (trainer first), and the trainer answers each agent in its format.
//!
//! The format is the version byte of what the agent last sent ([`sentinel_protocol::format_of`]).
//! A bundle goes to an agent in the agent's format ([`PeerFormats::route_bundle`]); a model that
//! needs a newer format ([`sentinel_protocol::Manifest::min_format`]) still goes to an agent of
//! format 7 or newer, which reads that and answers `NeedsUpgrade`, but is withheld from a
//! format-6 agent, which cannot read it: the trainer notes "needs upgrade" itself and the agent
//! keeps the model it runs.

use std::collections::HashMap;

use sentinel_protocol::codec::EXTENSIBLE_FORMAT;
use sentinel_protocol::{format_of, reply_format, RobotId, OLDEST_FORMAT};

/// How a bundle reaches one agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BundleRoute {
    /// Send it framed in this format.
    Send(u8),
    /// Do not send it: the agent speaks `speaks` and cannot read a model needing `needs`.
    Withhold {
        /// The agent's format.
        speaks: u8,
        /// The model's `min_format`.
        needs: u8,
    },
}

/// The formats heard from each robot.
#[derive(Debug, Default)]
pub struct PeerFormats {
    heard: HashMap<RobotId, u8>,
}

impl PeerFormats {
    /// Notes the format of `payload`, a message `robot` sent (admitted already). Returns the
    /// format when it is new or changed (an agent upgraded or downgraded).
    pub fn heard(&mut self, robot: &RobotId, payload: &[u8]) -> Option<u8> {
        let format = format_of(payload)?;
        match self.heard.insert(robot.clone(), format) {
            Some(before) if before == format => None,
            _ => Some(format),
        }
    }

    /// The format `robot` last spoke, if it has sent anything.
    pub fn speaks(&self, robot: &RobotId) -> Option<u8> {
        self.heard.get(robot).copied()
    }

    /// The format to write `robot`'s messages in: its own (capped at ours), or, before it has
    /// said anything, the oldest, which every agent reads.
    pub fn format_for(&self, robot: &RobotId) -> u8 {
        self.speaks(robot).map_or(OLDEST_FORMAT, reply_format)
    }

    /// How a bundle whose model needs `min_format` reaches `robot`.
    pub fn route_bundle(&self, robot: &RobotId, min_format: u8) -> BundleRoute {
        match self.speaks(robot) {
            Some(speaks) if min_format > speaks && speaks < EXTENSIBLE_FORMAT => {
                BundleRoute::Withhold {
                    speaks,
                    needs: min_format,
                }
            }
            Some(speaks) => BundleRoute::Send(reply_format(speaks)),
            // Unknown yet: a model every agent can run goes in the format all read; one that
            // needs more goes in ours (a format-6 agent refuses it, and is known after).
            None if min_format <= OLDEST_FORMAT => BundleRoute::Send(OLDEST_FORMAT),
            None => BundleRoute::Send(reply_format(min_format)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sentinel_protocol::FORMAT_VERSION;

    fn robot() -> RobotId {
        RobotId::new("arm-01").unwrap()
    }

    fn payload(format: u8) -> Vec<u8> {
        vec![b'S', b'N', format, 1, 0]
    }

    #[test]
    fn the_format_heard_last_is_the_one_answered_in() {
        let mut peers = PeerFormats::default();
        assert_eq!(peers.format_for(&robot()), OLDEST_FORMAT);
        assert_eq!(peers.heard(&robot(), &payload(6)), Some(6));
        assert_eq!(peers.heard(&robot(), &payload(6)), None);
        assert_eq!(peers.format_for(&robot()), 6);
        // The agent was upgraded.
        assert_eq!(peers.heard(&robot(), &payload(7)), Some(7));
        assert_eq!(peers.format_for(&robot()), 7);
        // A newer agent than this trainer is answered in this trainer's format.
        peers.heard(&robot(), &payload(FORMAT_VERSION + 2));
        assert_eq!(peers.format_for(&robot()), FORMAT_VERSION);
        // Not ours: nothing learnt.
        assert_eq!(peers.heard(&robot(), b"xx\x07\x01"), None);
        assert_eq!(peers.heard(&robot(), &payload(5)), None);
    }

    #[test]
    fn a_model_a_format_6_agent_cannot_read_is_withheld_and_a_newer_agent_is_told() {
        let mut peers = PeerFormats::default();
        assert_eq!(peers.route_bundle(&robot(), 6), BundleRoute::Send(6));
        assert_eq!(peers.route_bundle(&robot(), 7), BundleRoute::Send(7));
        peers.heard(&robot(), &payload(6));
        assert_eq!(peers.route_bundle(&robot(), 6), BundleRoute::Send(6));
        assert_eq!(
            peers.route_bundle(&robot(), 7),
            BundleRoute::Withhold {
                speaks: 6,
                needs: 7
            }
        );
        peers.heard(&robot(), &payload(7));
        assert_eq!(peers.route_bundle(&robot(), 7), BundleRoute::Send(7));
        // Format 7 reads min_format: it is sent, and answers NeedsUpgrade itself.
        assert_eq!(peers.route_bundle(&robot(), 9), BundleRoute::Send(7));
    }
}
