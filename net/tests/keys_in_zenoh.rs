//! The protocol's keys as Zenoh sees them: every key is a valid, concrete key expression, and a
//! fleet wildcard matches its own topic only (checked here because the protocol links no Zenoh).

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use sentinel_protocol::keys::{fleet_wildcard, parse_key, robot_key, ParsedKey, Topic};
use sentinel_protocol::{FleetId, RobotId};
use zenoh::key_expr::KeyExpr;

fn ids() -> (FleetId, RobotId) {
    (
        FleetId::new("plant-a").unwrap(),
        RobotId::new("arm-07").unwrap(),
    )
}

#[test]
fn every_key_is_a_valid_zenoh_key_and_parses_back() {
    let (fleet, robot) = ids();
    for topic in Topic::ALL {
        let key = robot_key(&fleet, &robot, topic);
        let ke = KeyExpr::try_from(key.clone()).expect("valid key expression");
        assert!(!key.contains('*'), "{key} must be concrete");
        let parsed = parse_key(&key).unwrap();
        assert_eq!(
            parsed,
            ParsedKey {
                fleet: fleet.clone(),
                robot: robot.clone(),
                topic
            }
        );
        let wild = KeyExpr::try_from(fleet_wildcard(&fleet, topic)).unwrap();
        assert!(wild.intersects(&ke), "{wild} should match {ke}");
    }
}

#[test]
fn wildcard_of_one_topic_does_not_match_another() {
    let (fleet, robot) = ids();
    let wild = KeyExpr::try_from(fleet_wildcard(&fleet, Topic::Torque)).unwrap();
    let alarm = KeyExpr::try_from(robot_key(&fleet, &robot, Topic::Alarm)).unwrap();
    assert!(!wild.intersects(&alarm));
}
