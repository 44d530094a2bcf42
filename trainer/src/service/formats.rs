//! Answering each agent in the format it speaks ([`crate::peers`]): what it sent tells its
//! format; acknowledgements, withdrawals and bundles go back in it, and a model a format-6
//! agent cannot read is withheld from it and noted as "needs upgrade", as if it had refused it.

use sentinel_protocol::{encode_as, EncodeError, Message};

use super::*;
use crate::peers::BundleRoute;

impl Shared {
    /// Notes the format of `payload`, an admitted message from `robot`.
    pub(super) fn heard(&self, robot: &RobotId, payload: &[u8]) {
        if let Some(format) = lock(&self.peers).heard(robot, payload) {
            self.metrics
                .agent_format
                .get_or_create(&Robot::of(robot))
                .set(i64::from(format));
            tracing::info!(%robot, format, "the agent speaks wire format {format}");
        }
    }

    /// `message` encoded for `robot`'s agent, in its format.
    pub(super) fn encode_for<M: Message>(
        &self,
        robot: &RobotId,
        message: &M,
    ) -> Result<Vec<u8>, EncodeError> {
        encode_as(message, lock(&self.peers).format_for(robot))
    }

    /// `bundle` (version `version` of `robot`'s model, as stored) framed for its agent, or
    /// `None` when the agent cannot read it: then it is settled as refused with
    /// `NeedsUpgrade`, and the agent keeps the model it runs.
    pub(super) fn frame_bundle(
        &self,
        robot: &RobotId,
        version: u64,
        bundle: Vec<u8>,
    ) -> Option<Vec<u8>> {
        let parsed = match ModelBundle::from_bytes(&bundle) {
            Ok(parsed) => parsed,
            Err(e) => {
                tracing::error!(%robot, version, error = %e, "a stored bundle does not decode");
                return None;
            }
        };
        let min_format = parsed
            .min_format()
            .unwrap_or(sentinel_protocol::OLDEST_FORMAT);
        let route = lock(&self.peers).route_bundle(robot, min_format);
        match route {
            BundleRoute::Send(format) if sentinel_protocol::format_of(&bundle) == Some(format) => {
                Some(bundle)
            }
            BundleRoute::Send(format) => match encode_as(&parsed, format) {
                Ok(framed) => Some(framed),
                Err(e) => {
                    tracing::error!(%robot, version, error = %e, "framing a bundle");
                    None
                }
            },
            BundleRoute::Withhold { speaks, needs } => {
                tracing::warn!(%robot, version, speaks, needs,
                    "model not sent: the agent speaks an older wire format than the model needs; upgrade the agent");
                let ack = ModelAck {
                    robot: robot.clone(),
                    version,
                    verdict: AckVerdict::Rejected {
                        reason: sentinel_protocol::RejectReason::NeedsUpgrade,
                        detail: format!(
                            "withheld by the trainer: the agent speaks format {speaks}, model v{version} needs format {needs}"
                        ),
                    },
                };
                ingest::settle_ack(self, &ack, Some(needs));
                None
            }
        }
    }

    /// Notes what `robot`'s answer says of its upgrade: the format a model it refused needs,
    /// or none once it runs what it was sent.
    pub(super) fn note_upgrade(&self, robot: &RobotId, needs_format: Option<u8>) {
        self.metrics
            .agent_needs_format
            .get_or_create(&Robot::of(robot))
            .set(needs_format.map_or(0, i64::from));
    }
}
