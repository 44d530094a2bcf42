//! The router's access control, generated from the fleet's robot list: who may put, subscribe
//! to and query which keys, by the common name of the certificate a session presents (Zenoh's
//! `cert_common_names`, with mutual TLS). Default deny.
//!
//! - Robot `R` (CN `R`) may put its own torque, alarm, status, model ack and shadow report,
//!   hold its own liveliness token, subscribe to its own stored-acks, bundles and candidates,
//!   query its own current
//!   model, and receive what those deliver. Nothing of another robot.
//! - The trainer (one CN) may do everything under the fleet's keys.
//! - An operator (each CN) may query retrain, rollback, any robot's alarm clips and the
//!   fleet's rollout, and receive the replies. No robot may query clips, its own included: a
//!   clip is evidence about the robot, for people.

use serde_json::{json, Value};

use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::{FleetId, RobotId};

/// Topics a robot writes.
const ROBOT_PUTS: [Topic; 5] = [
    Topic::Torque,
    Topic::Alarm,
    Topic::Status,
    Topic::ModelAck,
    Topic::Shadow,
];
/// Topics a robot subscribes to.
const ROBOT_SUBSCRIBES: [Topic; 3] = [Topic::TorqueAck, Topic::ModelBundle, Topic::ModelCandidate];

/// The rule every robot's policy shares: it may be told of subscribers and queryables.
const SEES_DECLARATIONS: &str = "robots-see-declarations";

/// Who the router admits, by certificate common name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FleetIdentities {
    /// The fleet.
    pub fleet: FleetId,
    /// Its robots (each a certificate with the robot id as common name).
    pub robots: Vec<RobotId>,
    /// The trainer's common name.
    pub trainer: String,
    /// Operators' common names.
    pub operators: Vec<String>,
}

fn rule(id: String, messages: &[&str], flows: &[&str], keys: Vec<String>) -> Value {
    json!({
        "id": id,
        "messages": messages,
        "flows": flows,
        "permission": "allow",
        "key_exprs": keys,
    })
}

/// Zenoh's `access_control` section for these identities (JSON, which JSON5 reads).
pub fn router_access_control(who: &FleetIdentities) -> Value {
    let fleet = &who.fleet;
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for robot in &who.robots {
        let keys = |topics: &[Topic]| -> Vec<String> {
            topics.iter().map(|t| robot_key(fleet, robot, *t)).collect()
        };
        let writes = format!("{robot}-writes");
        let asks = format!("{robot}-asks");
        let receives = format!("{robot}-receives");
        let read_keys: Vec<String> = keys(&ROBOT_SUBSCRIBES)
            .into_iter()
            .chain(keys(&[Topic::ModelCurrent]))
            .collect();
        rules.push(rule(
            writes.clone(),
            &["put", "liveliness_token"],
            &["ingress"],
            keys(&ROBOT_PUTS)
                .into_iter()
                .chain(keys(&[Topic::Alive]))
                .collect(),
        ));
        // Subscribing and asking go in; what they deliver comes out. Never the other way:
        // a robot puts no bundle and answers no query.
        rules.push(rule(
            asks.clone(),
            &["declare_subscriber", "query"],
            &["ingress"],
            read_keys.clone(),
        ));
        rules.push(rule(
            receives.clone(),
            &["put", "reply"],
            &["egress"],
            read_keys,
        ));
        subjects.push(json!({ "id": robot.as_str(), "cert_common_names": [robot.as_str()] }));
        policies.push(json!({
            "id": robot.as_str(),
            "rules": [writes, asks, receives, SEES_DECLARATIONS],
            "subjects": [robot.as_str()],
        }));
    }
    let fleet_keys = vec![format!("{}/{fleet}/**", sentinel_protocol::keys::PREFIX)];
    // A publisher learns that someone subscribes from the router's declarations (the trainer
    // subscribes to `*/torque`); an agent waits for that before it sends, so robots must
    // receive declarations. They carry key expressions, never data.
    rules.push(rule(
        SEES_DECLARATIONS.into(),
        &["declare_subscriber", "declare_queryable"],
        &["egress"],
        fleet_keys.clone(),
    ));
    rules.push(rule(
        "trainer-everything".into(),
        &[
            "put",
            "delete",
            "declare_subscriber",
            "query",
            "reply",
            "declare_queryable",
            "liveliness_token",
            "liveliness_query",
            "declare_liveliness_subscriber",
        ],
        &["ingress", "egress"],
        fleet_keys,
    ));
    subjects.push(json!({ "id": "trainer", "cert_common_names": [who.trainer] }));
    policies.push(json!({
        "id": "trainer",
        "rules": ["trainer-everything"],
        "subjects": ["trainer"],
    }));
    if !who.operators.is_empty() {
        let control = [Topic::ModelRetrain, Topic::ModelRollback, Topic::Clips]
            .iter()
            .map(|t| format!("{}/{fleet}/*/{}", sentinel_protocol::keys::PREFIX, t.name()))
            .chain([sentinel_protocol::keys::rollout_key(fleet)])
            .collect();
        rules.push(rule(
            "operators-control".into(),
            &["query", "reply"],
            &["ingress", "egress"],
            control,
        ));
        subjects.push(json!({ "id": "operators", "cert_common_names": who.operators }));
        policies.push(json!({
            "id": "operators",
            "rules": ["operators-control"],
            "subjects": ["operators"],
        }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn identities() -> FleetIdentities {
        FleetIdentities {
            fleet: FleetId::new("plant-a").unwrap(),
            robots: vec![
                RobotId::new("arm-01").unwrap(),
                RobotId::new("arm-02").unwrap(),
            ],
            trainer: "trainer".into(),
            operators: vec!["alice".into()],
        }
    }

    #[test]
    fn zenoh_loads_the_generated_access_control() {
        let acl = router_access_control(&identities());
        let mut config =
            crate::config::router_config(&[crate::config::LOOPBACK_ANY_PORT.to_owned()]).unwrap();
        config
            .insert_json5("access_control", &acl.to_string())
            .unwrap();
        assert_eq!(config.get_json("access_control/enabled").unwrap(), "true");
        assert_eq!(
            config
                .get_json("access_control/default_permission")
                .unwrap(),
            "\"deny\""
        );
    }

    /// A router with `acl` (or none), a subscriber and a publisher without certificates on
    /// arm-01's torque key: whether a put gets through within a few seconds.
    async fn gets_through(acl: Option<&Value>) -> bool {
        use crate::config::{client_config, router_config, LOOPBACK_ANY_PORT};
        use crate::test_util::within;
        let mut config = router_config(&[LOOPBACK_ANY_PORT.to_owned()]).unwrap();
        if let Some(acl) = acl {
            config
                .insert_json5("access_control", &acl.to_string())
                .unwrap();
        }
        let router = within("router open", zenoh::open(config)).await.unwrap();
        let endpoint = crate::session::bound_loopback_endpoint(&router)
            .await
            .unwrap();
        let client = || async {
            within(
                "client open",
                zenoh::open(client_config(std::slice::from_ref(&endpoint)).unwrap()),
            )
            .await
            .unwrap()
        };
        let (reader, writer) = (client().await, client().await);
        let key = "sentinel/v1/plant-a/arm-01/torque";
        let subscriber = reader.declare_subscriber(key).await.unwrap();
        // Put until it arrives or the bound passes: the subscription takes a moment to reach
        // the publisher's side.
        let arrived = tokio::time::timeout(std::time::Duration::from_secs(3), async {
            loop {
                writer.put(key, vec![1u8]).await.unwrap();
                if let Ok(Some(_)) = tokio::time::timeout(
                    std::time::Duration::from_millis(100),
                    subscriber.recv_async(),
                )
                .await
                .map(Result::ok)
                {
                    return;
                }
            }
        })
        .await
        .is_ok();
        for session in [writer, reader, router] {
            within("close", session.close()).await.unwrap();
        }
        arrived
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_router_with_it_starts_and_lets_nothing_through_for_a_session_without_a_certificate()
    {
        // The control: without access control the put arrives.
        assert!(gets_through(None).await, "the control run must deliver");
        let acl = router_access_control(&identities());
        assert!(!gets_through(Some(&acl)).await, "default deny");
    }

    #[test]
    fn a_robot_is_granted_only_its_own_keys() {
        let acl = router_access_control(&identities());
        let rules = acl["rules"].as_array().unwrap();
        for robot in ["arm-01", "arm-02"] {
            let own: Vec<&Value> = rules
                .iter()
                .filter(|r| r["id"].as_str().unwrap().starts_with(robot))
                .collect();
            assert_eq!(own.len(), 3, "{robot}");
            for r in own {
                for key in r["key_exprs"].as_array().unwrap() {
                    let key = key.as_str().unwrap();
                    assert!(
                        key.starts_with(&format!("sentinel/v1/plant-a/{robot}/")),
                        "{key}"
                    );
                    assert!(!key.contains('*'), "no wildcard for a robot: {key}");
                }
            }
        }
        let writes = rules.iter().find(|r| r["id"] == "arm-01-writes").unwrap();
        let written: Vec<&str> = writes["key_exprs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|k| k.as_str().unwrap())
            .collect();
        assert!(written.contains(&"sentinel/v1/plant-a/arm-01/torque"));
        assert!(!written.contains(&"sentinel/v1/plant-a/arm-01/model/bundle"));
        // Only the trainer puts bundles: a robot's puts on its bundle key come out, never in.
        for r in rules
            .iter()
            .filter(|r| r["id"].as_str().unwrap().starts_with("arm-01"))
        {
            let puts = r["messages"].as_array().unwrap().contains(&json!("put"));
            let bundle = r["key_exprs"]
                .as_array()
                .unwrap()
                .contains(&json!("sentinel/v1/plant-a/arm-01/model/bundle"));
            if puts && bundle {
                assert_eq!(r["flows"], json!(["egress"]), "{r}");
            }
        }
        let shared = rules.iter().find(|r| r["id"] == SEES_DECLARATIONS).unwrap();
        assert_eq!(shared["flows"], json!(["egress"]));
        assert_eq!(
            shared["messages"],
            json!(["declare_subscriber", "declare_queryable"])
        );
        let subjects = acl["subjects"].as_array().unwrap();
        assert!(subjects
            .iter()
            .any(|s| s["cert_common_names"] == json!(["arm-02"])));
    }
}
