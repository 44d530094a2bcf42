//! The trainer's Zenoh endpoints (its subscriptions and queryables on every robot's keys) and
//! one task per endpoint, each started by [`serve_each`], handing every sample or query to its
//! handler in order for the trainer's whole life.

use std::future::Future;

use sentinel_protocol::{encode_as, format_of, reply_format, ClipReply, ClipRequest, Message};
use tokio::task::JoinSet;
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::Sample;

use super::*;

type Samples =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;
type Queries = zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<Query>>;

/// Subscribes to `topic` of every robot of the fleet.
async fn subscribe(
    session: &Session,
    fleet: &sentinel_protocol::FleetId,
    topic: Topic,
) -> Result<Samples, ServiceError> {
    let key = fleet_wildcard(fleet, topic);
    session
        .declare_subscriber(&key)
        .await
        .map_err(|e| ServiceError::network(format!("subscribing to {key}"), e))
}

/// Declares the queryable of `topic` for every robot of the fleet.
async fn serve(
    session: &Session,
    fleet: &sentinel_protocol::FleetId,
    topic: Topic,
) -> Result<Queries, ServiceError> {
    let key = fleet_wildcard(fleet, topic);
    session
        .declare_queryable(&key)
        .await
        .map_err(|e| ServiceError::network(format!("declaring the queryable {key}"), e))
}

/// Every subscription and queryable the trainer serves.
pub(super) struct Endpoints {
    torque: Samples,
    alarms: Samples,
    acks: Samples,
    shadow_reports: Samples,
    alive: Samples,
    current: Queries,
    retrain: Queries,
    rollback: Queries,
    rollout: Queries,
    clips: Queries,
}

impl Endpoints {
    /// Declares them all on the fleet's keys.
    pub(super) async fn declare(
        session: &Session,
        fleet: &sentinel_protocol::FleetId,
    ) -> Result<Endpoints, ServiceError> {
        let rollout_key = sentinel_protocol::keys::rollout_key(fleet);
        Ok(Endpoints {
            torque: subscribe(session, fleet, Topic::Torque).await?,
            alarms: subscribe(session, fleet, Topic::Alarm).await?,
            acks: subscribe(session, fleet, Topic::ModelAck).await?,
            shadow_reports: subscribe(session, fleet, Topic::Shadow).await?,
            // With history: the agents already online are declared to this session too, so
            // their tokens' later undeclarations carry ids it knows (without it the router
            // sends a one-shot undeclaration, id 0, that zenoh's client logs as an ERROR
            // "Unknown token" each time such an agent leaves).
            alive: session
                .liveliness()
                .declare_subscriber(fleet_wildcard(fleet, Topic::Alive))
                .history(true)
                .await
                .map_err(|e| ServiceError::network("subscribing to liveliness tokens", e))?,
            current: serve(session, fleet, Topic::ModelCurrent).await?,
            retrain: serve(session, fleet, Topic::ModelRetrain).await?,
            rollback: serve(session, fleet, Topic::ModelRollback).await?,
            clips: serve(session, fleet, Topic::Clips).await?,
            rollout: session.declare_queryable(&rollout_key).await.map_err(|e| {
                ServiceError::network(format!("declaring the queryable {rollout_key}"), e)
            })?,
        })
    }
}

/// Starts one task per endpoint.
pub(super) fn start(shared: &Arc<Shared>, endpoints: Endpoints) -> JoinSet<()> {
    let mut tasks = JoinSet::new();
    let e = endpoints;
    serve_each(&mut tasks, shared, e.torque, |s, sample| async move {
        let ack = on_chunk(&s, sample.key_expr().as_str(), &sample.payload().to_bytes());
        if let Some(ack) = ack {
            s.acknowledge(ack).await;
        }
    });
    serve_each(&mut tasks, shared, e.alarms, |s, sample| async move {
        on_alarm(&s, sample.key_expr().as_str(), &sample.payload().to_bytes());
    });
    serve_each(&mut tasks, shared, e.acks, |s, sample| async move {
        on_ack(&s, sample.key_expr().as_str(), &sample.payload().to_bytes());
    });
    serve_each(
        &mut tasks,
        shared,
        e.shadow_reports,
        |s, sample| async move {
            shadow::on_shadow(&s, sample.key_expr().as_str(), &sample.payload().to_bytes());
        },
    );
    serve_each(&mut tasks, shared, e.alive, on_alive);
    serve_each(&mut tasks, shared, e.current, answer_current);
    serve_each(&mut tasks, shared, e.retrain, |s, query| async move {
        let reply = match control_request::<RetrainRequest>(&s, &query) {
            Ok(request) => {
                let queued = s.enqueue(&request.robot, Trigger::Request);
                control::retrain_reply(request.robot, queued)
            }
            Err(reply) => reply,
        };
        answer(&query, reply).await;
    });
    serve_each(&mut tasks, shared, e.rollback, |s, query| async move {
        let reply = match control_request::<RollbackRequest>(&s, &query) {
            Ok(request) => rollback_reply(&s, request).await,
            Err(reply) => reply,
        };
        answer(&query, reply).await;
    });
    serve_each(&mut tasks, shared, e.rollout, |s, query| async move {
        let reply = rollout::rollout_reply(&s, &query).await;
        answer(&query, reply).await;
    });
    serve_each(&mut tasks, shared, e.clips, |s, query| async move {
        let reply = match control_request::<ClipRequest>(&s, &query) {
            Ok(request) => {
                let store = s.clips.clone();
                tokio::task::spawn_blocking(move || crate::clips::reply(store.as_ref(), &request))
                    .await
                    .unwrap_or_else(|e| ClipReply::Refused(format!("reading the clip failed: {e}")))
            }
            Err(refused) => ClipReply::Refused(refused.to_string()),
        };
        answer(&query, reply).await;
    });
    tasks
}

/// Starts a task that hands every item `source` receives to `handle`, one at a time.
fn serve_each<T, S, F, Fut>(tasks: &mut JoinSet<()>, shared: &Arc<Shared>, source: S, handle: F)
where
    T: Send + 'static,
    S: std::ops::Deref<Target = FifoChannelHandler<T>> + Send + 'static,
    F: Fn(Arc<Shared>, T) -> Fut + Send + 'static,
    Fut: Future<Output = ()> + Send,
{
    let shared = shared.clone();
    tasks.spawn(async move {
        while let Ok(item) = source.recv_async().await {
            handle(shared.clone(), item).await;
        }
    });
}

/// Answers a query with `reply`, in the format the query's payload came in (an operator's
/// tool of an older format reads it).
pub(super) async fn answer<M: Message>(query: &Query, reply: M) {
    let format = query
        .payload()
        .and_then(|p| format_of(&p.to_bytes()))
        .map_or(sentinel_protocol::FORMAT_VERSION, reply_format);
    match encode_as(&reply, format) {
        Ok(bytes) => {
            if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
                tracing::warn!(error = %e, "answering a query");
            }
        }
        Err(e) => tracing::error!(error = %e, "a reply failed to encode"),
    }
}

/// An agent asks for its current model: sent in the format it speaks.
async fn answer_current(s: Arc<Shared>, query: Query) {
    let Ok(parsed) = parse_key(query.key_expr().as_str()) else {
        return;
    };
    let bundle = lock(&s.registry).current_bundle(&parsed.robot);
    let framed = bundle.and_then(|(version, bytes)| s.frame_bundle(&parsed.robot, version, bytes));
    if let Some(bytes) = framed {
        if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
            tracing::warn!(error = %e, "answering a current-model query");
        }
    }
}

/// An agent's liveliness token appeared: models waiting for it are due again, and its
/// candidate is sent again (agents do not keep candidates across restarts).
async fn on_alive(s: Arc<Shared>, sample: Sample) {
    if sample.kind() != zenoh::sample::SampleKind::Put {
        return;
    }
    let Ok(parsed) = parse_key(sample.key_expr().as_str()) else {
        return;
    };
    lock(&s.deliveries).appeared(&parsed.robot, Instant::now());
    let candidate = {
        let registry = lock(&s.registry);
        registry
            .candidate(&parsed.robot)
            .and_then(|(v, _)| Some((v, registry.bundle(&parsed.robot, v).ok()?)))
    };
    if let Some((version, bundle)) = candidate {
        if let Err(e) = s.publish_candidate(&parsed.robot, version, bundle).await {
            tracing::warn!(robot = %parsed.robot, error = %e, "sending a candidate again");
        }
    }
}
