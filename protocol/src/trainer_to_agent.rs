//! What the trainer tells an agent about its data (model bundles, the other trainer-to-agent
//! message, are in [`crate::bundle`]).

use serde::{Deserialize, Serialize};

use crate::codec::{check_counter, InvalidMessage, Message, MessageKind};
use crate::ids::RobotId;

/// The trainer has stored every chunk of `stream` below `next_seq`, except those the agent
/// said it dropped (below a chunk's `oldest_unacked_seq`): the agent may forget them. Sent on
/// the robot's [`Topic::TorqueAck`](crate::keys::Topic::TorqueAck) key after every chunk the
/// trainer stores, and again for a duplicate (whose first acknowledgement was lost).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StoredAck {
    /// The robot whose chunks were stored.
    pub robot: RobotId,
    /// The agent process's stream id ([`crate::TorqueChunk::stream`]).
    pub stream: u64,
    /// Every chunk with a lower seq is settled; at most
    /// [`MAX_COUNTER`](crate::agent_to_trainer::MAX_COUNTER) + 1.
    pub next_seq: u64,
}

impl Message for StoredAck {
    const KIND: MessageKind = MessageKind::StoredAck;

    fn validate(&self) -> Result<(), InvalidMessage> {
        check_counter("next_seq", self.next_seq.saturating_sub(1))
    }
}
