//! Sentinel's wire contract: everything two Sentinel processes must agree on.
//!
//! - [`keys`]: the key-expression space `sentinel/v1/<fleet>/<robot>/<topic>`, built only here.
//! - [`ids`]: [`FleetId`] and [`RobotId`], validated so they are always safe key chunks.
//! - [`channels`]: the channel order `A1, B1, …, A6, B6`, stated once.
//! - [`clock`]: the wall clock every timestamp is read from ([`clock::unix_now_ns`]).
//! - [`inputs`]: what a model reads ([`InputChannels`]: reconstructed and context channels) and
//!   the named [`InputSet`]s.
//! - [`rate`]: the supported frame rates ([`Rate`]), their dividers and the paper's windows.
//! - [`agent_to_trainer`]: [`TorqueChunk`], [`AlarmEvent`], [`AgentStatus`], [`ModelAck`].
//! - [`operator_to_trainer`]: [`RetrainRequest`], [`RollbackRequest`] and their [`ControlReply`];
//!   [`RolloutRequest`] and its [`RolloutReply`].
//! - [`shadow`]: a candidate in shadow ([`CandidateOrder`]) and the agent's [`ShadowReport`].
//! - [`bundle`]: the signed [`ModelBundle`] (trainer → agent): manifest, safetensors weights with
//!   the PyTorch state_dict names, ed25519 signature.
//! - [`alarm`]: how window decisions become alarms ([`alarm::Hysteresis`] under an
//!   [`alarm::AlarmPolicy`]), for agents and for the evaluation's false-alarm count.
//! - [`scoring`]: how window errors become anomaly scores ([`ErrorScore`], [`ScoreSmoother`]),
//!   as calibrated by the trainer and applied by every agent.
//! - [`codec`]: [`encode`] / [`decode`], a versioned, strict binary format.
//! - [`vocabulary`](mod@vocabulary): named enums stated once ([`vocabulary!`](macro@crate::vocabulary)).
//!
//! No Zenoh and no async runtime: the configs, sessions and access control that carry this
//! contract are `sentinel-net`, so the scorer, the data sets and the model link none of it.
//!
//! # Example
//! ```
//! use sentinel_protocol::{decode, encode, keys, ChannelLayout, FleetId, RobotId, TorqueChunk};
//!
//! let robot: RobotId = "arm-01".parse()?;
//! let key = keys::robot_key(&"plant-a".parse::<FleetId>()?, &robot, keys::Topic::Torque);
//! assert_eq!(key, "sentinel/v1/plant-a/arm-01/torque");
//!
//! let chunk = TorqueChunk {
//!     robot, stream: 7, seq: 0, oldest_unacked_seq: 0, first_frame: 0, timestamp_ns: 0,
//!     sample_rate_hz: 100.0,
//!     channels: ChannelLayout::STANDARD, frame_count: 1, frames: vec![0.0; 12],
//! };
//! let bytes = encode(&chunk)?;
//! assert_eq!(decode::<TorqueChunk>(&bytes)?, chunk);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # Feature flags
//! - `test-util`: random message constructors, manifests and forged bundles ([`test_util`]),
//!   for tests in other crates.
//! - `clap`: `clap::ValueEnum` for [`Rate`], [`InputSet`] and [`ErrorRule`], for binaries that
//!   take them as flags.

pub mod agent_to_trainer;
pub mod alarm;
pub mod bundle;
pub mod channels;
pub mod clock;
pub mod codec;
pub mod ids;
pub mod inputs;
pub mod keys;
pub mod operator_to_trainer;
pub mod rate;
pub mod scoring;
pub mod shadow;
pub mod signing;
#[cfg(feature = "test-util")]
pub mod test_util;
pub mod trainer_to_agent;
pub mod vocabulary;

pub use agent_to_trainer::{
    AckVerdict, AgentState, AgentStatus, AlarmEvent, AlarmState, ChannelLayout, ModelAck,
    RejectReason, TorqueChunk,
};
pub use bundle::{
    expected_tensors, Architecture, BundleError, Calibration, Manifest, ModelBundle, Normalization,
    Tensor, TrainingSummary, UnsignedBundle, VerifiedBundle, VerifyPolicy, Weights, WindowSpec,
};
pub use channels::{CHANNEL_NAMES, N_CHANNELS, N_JOINTS};
pub use codec::{
    decode, decode_with_limits, encode, encode_as, format_of, reply_format, DecodeError,
    DecodeLimits, EncodeError, Message, FORMAT_VERSION, OLDEST_FORMAT,
};
pub use ids::{FleetId, IdError, RobotId};
pub use inputs::{ChannelError, InputChannels, InputSet};
pub use operator_to_trainer::{
    ClipCommand, ClipEntry, ClipReply, ClipRequest, ControlOutcome, ControlRefusal, ControlReply,
    RetrainRequest, RollbackRequest, RolloutCommand, RolloutPhase, RolloutPlan, RolloutReply,
    RolloutRequest, RolloutRobotView, RolloutView,
};
pub use rate::{Rate, RateError};
pub use scoring::{ChannelStats, ErrorRule, ErrorScore, ScoreSmoother};
pub use vocabulary::UnknownName;

/// clap, for [`vocabulary!`](macro@crate::vocabulary)'s `ValueEnum` (feature `clap`).
#[cfg(feature = "clap")]
#[doc(hidden)]
pub use clap as __clap;
/// serde, for [`vocabulary!`](macro@crate::vocabulary)'s serde by name.
#[doc(hidden)]
pub use serde as __serde;
pub use shadow::{CandidateOrder, CandidateWithdrawal, ShadowCounts, ShadowReport, ShadowSummary};
pub use signing::{KeyError, PublicKey, TrainerKey, TrustedKeys};
pub use trainer_to_agent::StoredAck;
