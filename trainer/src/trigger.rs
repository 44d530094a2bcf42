//! Why a version exists, as the scheduler queues it, the metrics label it and the registry
//! keeps it.

sentinel_protocol::vocabulary! {
    /// Why a version exists: what started its training, or what else made it. The registry
    /// keeps it by name.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub enum Trigger("trigger", serde) {
        /// Enough normal data for a first model.
        First => "first",
        /// The periodic schedule.
        Periodic => "periodic",
        /// Recent normal windows drifted past the bound.
        Drift => "drift",
        /// Someone asked (`sentinel-trainer retrain`).
        Request => "request",
        /// A staged rollout retrains the robot with its settings.
        Rollout => "rollout",
        /// No training: an earlier version's weights re-signed as a new version (a rollback,
        /// by an operator or a rollout).
        Rollback => "rollback",
        /// No training known: a bundle found on disk without its registry entry.
        Recovered => "recovered",
    }
}
