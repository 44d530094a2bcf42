"""A stand-in ROS 2 arm for tests/tests/ros2.rs, written with clients no one here wrote.

    ros2_robot.py bag OUT_DIR --seconds S [--collision] [--seed N]
                                                      rosbag2 MCAP of /joint_states (rosbags)
    ros2_robot.py publish --connect EP --layout rmw|bridge [--rate HZ] [--seconds S]
                  [--skip FIRST:COUNT] [--faults]     live JointState over Zenoh (eclipse-zenoh)

The arm moves its six joints through one smooth 4 s cycle; each joint's effort is inertia,
friction and gravity of that motion plus a little noise (seeded). The publisher lists the joints
in reverse order (the agent is configured with the forward one) and, for rmw_zenoh, attaches
rmw_zenoh's attachment (sequence number, source timestamp, GID) serialized with zenoh.ext.
`--skip` leaves out sequence numbers FIRST..FIRST+COUNT (messages lost on the way); `--faults`
sends, after 4 s, one message each that is not CDR, has no effort, renames a joint, and goes
back in time. `--collision` makes the elbow hit something in every cycle (3 N m for 0.3 s,
unexplained by its motion). The summary is printed as JSON.
"""

import argparse
import json
import math
import random
import sys
import time

JOINTS = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
]
CYCLE_S = 4.0
TYPE = "sensor_msgs::msg::dds_::JointState_"
# rmw_zenoh's type hash of sensor_msgs/msg/JointState is matched by a wildcard: any will do.
HASH = "RIHS01_" + "ab" * 32


def motion(t, rng, collision=False):
    """Positions, velocities and efforts of the six joints at time t (s)."""
    w = 2 * math.pi / CYCLE_S
    pos, vel, eff = [], [], []
    for j in range(6):
        p = 0.6 * math.sin(w * t + 0.7 * j) + 0.1 * j
        v = 0.6 * w * math.cos(w * t + 0.7 * j)
        a = -0.6 * w * w * math.sin(w * t + 0.7 * j)
        gravity = 4.9 * math.cos(p) * (1.0 if j in (1, 2) else 0.2)
        pos.append(p)
        vel.append(v)
        eff.append((1.5 + 0.3 * j) * a + 0.8 * v + gravity + rng.gauss(0.0, 0.02))
    if collision and 1.5 <= t % CYCLE_S < 1.8:
        eff[2] += 3.0
    return pos, vel, eff


def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def message(ts, stamp_ns, names, pos, vel, eff):
    import numpy as np

    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    return JointState(
        header=Header(
            stamp=Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
            frame_id="base_link",
        ),
        name=list(names),
        position=np.array(pos, dtype=np.float64),
        velocity=np.array(vel, dtype=np.float64),
        effort=np.array(eff, dtype=np.float64),
    )


def serialize(ts, msg):
    return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def bag(args):
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    rng = random.Random(args.seed)
    start = 1_700_000_000_000_000_000
    count = int(args.seconds * args.rate)
    with Writer(args.out, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(
            "/joint_states", "sensor_msgs/msg/JointState", typestore=ts
        )
        for i in range(count):
            t = i / args.rate
            stamp = start + round(t * 1e9)
            pos, vel, eff = motion(t, rng, args.collision)
            writer.write(conn, stamp, serialize(ts, message(ts, stamp, JOINTS, pos, vel, eff)))
    print(json.dumps({"messages": count}))


def publish(args):
    import zenoh
    import zenoh.ext

    conf = zenoh.Config()
    # Never a session with scouting on (zenoh's default): client of the one router given.
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    key = (
        f"{args.domain}/joint_states/{TYPE}/{HASH}"
        if args.layout == "rmw"
        else "joint_states"
    )
    ts = typestore()
    rng = random.Random(11)
    gid = bytes(range(16))
    skip_first, skip_count = (int(x) for x in args.skip.split(":")) if args.skip else (0, 0)
    names = list(reversed(JOINTS))
    sent = skipped = 0
    faults = {}
    seq = 0
    with zenoh.open(conf) as session:
        pub = session.declare_publisher(key)
        # Give the router time to tell the subscriber's interest to this session.
        time.sleep(1.0)

        def put(payload):
            nonlocal seq
            seq += 1
            attachment = None
            if args.layout == "rmw":
                attachment = zenoh.ext.z_serialize(
                    (zenoh.ext.Int64(seq), zenoh.ext.Int64(time.time_ns()), gid)
                )
            if skip_first <= seq < skip_first + skip_count:
                return False
            pub.put(payload, attachment=attachment)
            return True

        count = int(args.seconds * args.rate)
        begin = time.monotonic()
        for i in range(count):
            due = begin + i / args.rate
            pause = due - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            t = i / args.rate
            stamp = time.time_ns()
            pos, vel, eff = motion(t, rng)
            order = [JOINTS.index(n) for n in names]
            pick = lambda v: [v[k] for k in order]
            if put(serialize(ts, message(ts, stamp, names, pick(pos), pick(vel), pick(eff)))):
                sent += 1
            else:
                skipped += 1
            if args.faults and i == int(4 * args.rate):
                put(b"\x00\x01\x00\x00\xff\xff\xff\x7f")
                faults["malformed"] = 1
                put(serialize(ts, message(ts, stamp + 1, names, pick(pos), pick(vel), [])))
                faults["no_effort"] = 1
                renamed = ["gripper_joint"] + names[1:]
                put(serialize(ts, message(ts, stamp + 2, renamed, pick(pos), pick(vel), pick(eff))))
                faults["missing_joint"] = 1
                put(serialize(ts, message(ts, stamp - 500_000_000, names, pick(pos), pick(vel), pick(eff))))
                faults["stamp_backwards"] = 1
        pub.undeclare()
    print(json.dumps({"sent": sent, "skipped": skipped, "faults": faults, "key": key}))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bag")
    b.add_argument("out")
    b.add_argument("--seconds", type=float, default=60.0)
    b.add_argument("--rate", type=float, default=250.0)
    b.add_argument("--seed", type=int, default=7)
    b.add_argument("--collision", action="store_true")
    p = sub.add_parser("publish")
    p.add_argument("--connect", required=True)
    p.add_argument("--layout", choices=["rmw", "bridge"], required=True)
    p.add_argument("--domain", type=int, default=0)
    p.add_argument("--rate", type=float, default=250.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--skip", default="")
    p.add_argument("--faults", action="store_true")
    args = parser.parse_args()
    {"bag": bag, "publish": publish}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
