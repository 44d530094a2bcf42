//! Operators' requests on the trainer's queryables (retrain, rollback): decoded strictly,
//! answered with a typed [`ControlReply`].

use super::*;
use crate::registry::RegistryError;

/// Decodes a control request ([`control::decode_request`]); a refusal is logged, counted and
/// returned as the reply to send.
pub(super) fn control_request<M: ControlRequest>(
    shared: &Shared,
    query: &Query,
) -> Result<M, ControlReply> {
    let payload = query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    let request: M =
        control::decode_request(query.key_expr().as_str(), &payload).map_err(|refused| {
            tracing::warn!(reply = %refused.reply, reason = refused.reason, "control request refused");
            shared.metrics.refused(refused.reason);
            refused.reply
        })?;
    if let Err(refusal) = lock(&shared.admission).enrolled(request.robot()) {
        tracing::warn!(%refusal, "control request refused");
        shared.metrics.refused(refusal.label());
        return Err(ControlReply::refused(
            request.robot().clone(),
            ControlRefusal::BadRequest,
            refusal.to_string(),
        ));
    }
    Ok(request)
}

pub(super) async fn rollback_reply(shared: &Arc<Shared>, request: RollbackRequest) -> ControlReply {
    let robot = request.robot.clone();
    match do_rollback(shared, &robot, request.to_version).await {
        Ok(version) => ControlReply {
            robot,
            outcome: ControlOutcome::RolledBack {
                version,
                weights_of: request.to_version,
            },
        },
        Err(RollbackError::Unknown(e)) => {
            ControlReply::refused(robot, ControlRefusal::UnknownVersion, format!("{e:#}"))
        }
        Err(RollbackError::Failed(e)) => {
            ControlReply::refused(robot, ControlRefusal::Failed, format!("{e:#}"))
        }
    }
}

pub(super) enum RollbackError {
    /// The version is not in the registry.
    Unknown(RegistryError),
    /// Re-signing, storing or publishing failed.
    Failed(ServiceError),
}

pub(super) async fn do_rollback(
    shared: &Shared,
    robot: &RobotId,
    to: u64,
) -> Result<u64, RollbackError> {
    let (version, record, bundle) = {
        let mut registry = lock(&shared.registry);
        let old = registry.bundle(robot, to).map_err(RollbackError::Unknown)?;
        let version = registry
            .reserve(robot)
            .map_err(|e| RollbackError::Failed(e.into()))?;
        let (record, bundle) = jobs::rollback_version(&old, version, &shared.key, &shared.trusted)
            .map_err(|e| RollbackError::Failed(e.into()))?;
        registry
            .add(robot, record.clone(), &bundle)
            .map_err(|e| RollbackError::Failed(e.into()))?;
        (version, record, bundle)
    };
    // The rollback outranks a candidate in shadow (agents drop it too: its version is now
    // below production's).
    let candidate = lock(&shared.registry).candidate(robot);
    if let Some((candidate, _)) = candidate {
        let why = crate::promotion::RejectionReason::Withdrawn(format!(
            "superseded by the rollback to the weights of v{to} (v{version})"
        ));
        shared.settle_rejection(robot, candidate, &why);
    }
    let loaded = shared.load_model(&bundle).map_err(RollbackError::Failed)?;
    shared.set_model(robot, Arc::new(loaded));
    shared.note_current(robot, version, record.created_at_ns);
    shared
        .publish(robot, version, bundle)
        .await
        .map_err(RollbackError::Failed)?;
    tracing::info!(%robot, version, rollback_of = to, "rollback published");
    Ok(version)
}
