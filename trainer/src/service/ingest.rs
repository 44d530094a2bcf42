//! What arrives from agents: torque chunks (stored, then acknowledged), alarm events and model
//! acks. Each handler decodes strictly, believes the message only when [`Admission`] does (the
//! key's robot is the payload's, of this fleet, enrolled; torque within its rate), counts every
//! refusal, and never panics on what it reads.

use sentinel_protocol::{AlarmState, Message, ShadowReport};

use super::*;
use crate::admission::Refusal;

/// A message an agent sends about itself.
pub(super) trait AgentMessage: Message {
    /// What it is, for logs and the `kind` label of refusals.
    const WHAT: &'static str;
    /// The robot it names.
    fn robot(&self) -> &RobotId;
}

macro_rules! agent_message {
    ($($message:ty => $what:literal),+ $(,)?) => {$(
        impl AgentMessage for $message {
            const WHAT: &'static str = $what;
            fn robot(&self) -> &RobotId {
                &self.robot
            }
        }
    )+};
}

agent_message! {
    TorqueChunk => "torque",
    AlarmEvent => "alarm",
    ModelAck => "ack",
    ShadowReport => "shadow",
}

/// Why an agent's message was not believed.
#[derive(Debug, Clone, Copy)]
pub(super) enum Inadmissible {
    /// It did not decode ([`sentinel_protocol::DecodeError::reason`]).
    Malformed(&'static str),
    /// [`Admission`] refused it ([`Refusal::label`]).
    Refused(&'static str),
}

impl Inadmissible {
    /// The `reason` of a refused message's metric: `malformed` or the admission's label.
    pub(super) fn label(self) -> &'static str {
        match self {
            Inadmissible::Malformed(_) => "malformed",
            Inadmissible::Refused(label) => label,
        }
    }
}

/// The admit step every handler shares: decodes `payload` (from `key`) strictly, believes it
/// only when [`Admission`] does (the key's robot is the payload's, of this fleet, enrolled, and
/// `also` agrees), notes the sender's wire format, and logs a refusal (the caller counts it):
/// the first few of each key and reason, then one in a thousand, so a robot sending garbage
/// cannot fill the trainer's journal.
pub(super) fn admit<M: AgentMessage>(
    shared: &Shared,
    key: &str,
    payload: &[u8],
    also: impl FnOnce(&mut Admission, &M) -> Result<(), Refusal>,
) -> Result<M, Inadmissible> {
    let message: M = decode(payload).map_err(|e| {
        if let Some(nth) = lock(&shared.refusal_log).note(&format!("{key} malformed")) {
            tracing::warn!(key, error = %e, nth, "malformed {}", M::WHAT);
        }
        Inadmissible::Malformed(e.reason())
    })?;
    let admitted = {
        let mut admission = lock(&shared.admission);
        admission
            .sender(key, message.robot())
            .and_then(|()| also(&mut admission, &message))
    };
    if let Err(refusal) = admitted {
        let kind = format!("{key} {}", refusal.label());
        if let Some(nth) = lock(&shared.refusal_log).note(&kind) {
            tracing::warn!(key, robot = %message.robot(), %refusal, nth, "{} refused", M::WHAT);
        }
        return Err(Inadmissible::Refused(refusal.label()));
    }
    shared.heard(message.robot(), payload);
    Ok(message)
}

/// Stores a chunk; returns the acknowledgement to send when it is stored, or was already.
pub(super) fn on_chunk(shared: &Shared, key: &str, payload: &[u8]) -> Option<StoredAck> {
    let admitted = admit(shared, key, payload, |admission, chunk: &TorqueChunk| {
        admission.take(&chunk.robot, payload.len(), std::time::Instant::now())
    });
    let chunk = match admitted {
        Ok(chunk) => chunk,
        Err(Inadmissible::Malformed(reason) | Inadmissible::Refused(reason)) => {
            shared.metrics.refused(reason);
            return None;
        }
    };
    let robot = chunk.robot.clone();
    let outcome = shared.with_store(&robot, |s| {
        (
            s.insert(&chunk, payload),
            s.frames(),
            s.stored_through(chunk.stream),
        )
    });
    let ack = |next_seq: Option<u64>| {
        next_seq.map(|next_seq| StoredAck {
            robot: robot.clone(),
            stream: chunk.stream,
            next_seq,
        })
    };
    match outcome {
        Ok((Ok(Ok(())), frames, through)) => {
            shared.metrics.chunks_stored.inc();
            shared
                .metrics
                .frames_stored
                .get_or_create(&Robot::of(&robot))
                .set(frames as i64);
            return ack(through);
        }
        Ok((Ok(Err(refused)), _, through)) => {
            tracing::debug!(%robot, reason = %refused, "chunk not stored");
            shared.metrics.refused(refused.label());
            if matches!(refused, Refused::Duplicate { .. }) {
                // Its first acknowledgement was lost: say again what is stored.
                return ack(through);
            }
        }
        Ok((Err(e), _, _)) => {
            // A full disk fails every chunk: the first few per robot and then one in a
            // thousand reach the journal (the counters below count every one).
            if let Some(nth) = lock(&shared.refusal_log).note(&format!("{robot} store write")) {
                tracing::error!(%robot, error = %e, nth, "storing a chunk failed");
            }
            shared.metrics.refused("store");
            shared.metrics.store_write_failures.inc();
        }
        Err(e) => {
            tracing::error!(%robot, error = %e, "opening the store failed");
            shared.metrics.refused("store");
        }
    }
    None
}

pub(super) fn on_alarm(shared: &Shared, key: &str, payload: &[u8]) {
    let event: AlarmEvent = match admit(shared, key, payload, |_, _| Ok(())) {
        Ok(event) => event,
        Err(why) => {
            shared
                .metrics
                .message_refused(AlarmEvent::WHAT, why.label());
            return;
        }
    };
    let robot = event.robot.clone();
    if event.state == AlarmState::Raised {
        shared.alarm_raised(&robot);
        shared.clip_alarm(&event);
    }
    match shared.with_store(&robot, |s| s.record_alarm(&event, payload)) {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            tracing::error!(%robot, error = %e, "storing an alarm failed");
            shared.metrics.store_write_failures.inc();
        }
        Err(e) => tracing::error!(%robot, error = %e, "opening the store failed"),
    }
}

pub(super) fn on_ack(shared: &Shared, key: &str, payload: &[u8]) {
    // A forged ack would mark a model delivered that its robot never took.
    let ack: ModelAck = match admit(shared, key, payload, |_, _| Ok(())) {
        Ok(ack) => ack,
        Err(why) => {
            shared.metrics.message_refused(ModelAck::WHAT, why.label());
            return;
        }
    };
    let needs_format = match &ack.verdict {
        AckVerdict::Rejected {
            reason: sentinel_protocol::RejectReason::NeedsUpgrade,
            detail,
        } => Some(needs_format_in(detail)),
        _ => None,
    };
    settle_ack(shared, &ack, needs_format);
}

/// The format a `NeedsUpgrade` refusal names ("... needs format 8 ..."), or ours + 1 when the
/// agent did not say.
fn needs_format_in(detail: &str) -> u8 {
    detail
        .split("needs format ")
        .nth(1)
        .and_then(|rest| rest.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|digits| digits.parse().ok())
        .unwrap_or(sentinel_protocol::FORMAT_VERSION + 1)
}

/// Acts on an agent's verdict on a bundle (or the trainer's own, for a bundle it withheld):
/// the candidate's shadow, the delivery, the registry, and what it says of an upgrade.
pub(super) fn settle_ack(shared: &Shared, ack: &ModelAck, needs_format: Option<u8>) {
    match (&ack.verdict, needs_format) {
        (_, Some(needs)) => shared.note_upgrade(&ack.robot, Some(needs)),
        (AckVerdict::Accepted, None) => shared.note_upgrade(&ack.robot, None),
        _ => {}
    }
    let candidate = lock(&shared.registry).candidate(&ack.robot).map(|c| c.0);
    let (label, verdict) = match &ack.verdict {
        // The agent verified its candidate and shadows it.
        AckVerdict::Accepted if candidate == Some(ack.version) => {
            ("shadowing", "shadowing".to_owned())
        }
        AckVerdict::Rejected { reason, detail } if candidate == Some(ack.version) => {
            let why = crate::promotion::RejectionReason::RefusedByAgent(format!(
                "{}: {detail}",
                reason.name()
            ));
            shared.settle_rejection(&ack.robot, ack.version, &why);
            (
                reason.name(),
                format!("rejected: {}: {detail}", reason.name()),
            )
        }
        AckVerdict::Accepted => ("accepted", "accepted".to_owned()),
        AckVerdict::Rejected { reason, detail } => (
            reason.name(),
            format!("rejected: {}: {detail}", reason.name()),
        ),
    };
    tracing::info!(robot = %ack.robot, version = ack.version, verdict, "ack");
    shared
        .metrics
        .acks
        .get_or_create(&Outcome { result: label })
        .inc();
    lock(&shared.deliveries).answered(&ack.robot, ack.version);
    if let Err(e) = lock(&shared.registry).record_ack(&ack.robot, ack.version, verdict) {
        tracing::error!(error = %e, "recording an ack");
    }
}
