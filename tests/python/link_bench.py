"""Zenoh's own links side by side: tls/ against quic/ with the fleet's mutual-TLS certificates.

Issue 28 weighs two sound transports for the fleet: a corrected tls/ link (vendor/) and Zenoh's
QUIC link (quinn). Sentinel's build carries only TCP and TLS, so this measures both links in
Zenoh's own Python API (eclipse-zenoh, the upstream build with every transport), two peer
processes on loopback:

  load   both peers publish `--payload`-byte messages at each other as fast as the link takes
         them for `--seconds` (the shape that breaks the upstream tls/ link: eclipse-zenoh/zenoh#2557);
         each peer reports messages received, CPU seconds and whether it survived.
  rtt    one small message each way at 100 Hz: round-trip p50 and p99.
  acl    the listener runs an access control by `cert_common_names`: the dialer's certificate may
         put on `bench/allowed` only, so a put on `bench/denied` must never arrive.

Every session has multicast and gossip scouting off and names explicit loopback endpoints.
Usage: link_bench.py --pki DIR --listener router/router --dialer robots/arm-01 [--proto tls|quic]
Prints one JSON object per protocol.
"""

import argparse
import json
import multiprocessing as mp
import os
import socket
import time

import zenoh


def free_port(kind):
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config(pki, identity, listen=None, connect=None, acl=None):
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    c.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    tls = "transport/link/tls/"
    c.insert_json5(tls + "root_ca_certificate", json.dumps(f"{pki}/ca.pem"))
    side = "listen" if listen else "connect"
    c.insert_json5(tls + f"{side}_certificate", json.dumps(f"{pki}/{identity}.pem"))
    c.insert_json5(tls + f"{side}_private_key", json.dumps(f"{pki}/{identity}.key"))
    c.insert_json5(tls + "enable_mtls", "true")
    c.insert_json5(tls + "verify_name_on_connect", "false")
    if acl:
        c.insert_json5("access_control", json.dumps(acl))
    return c


def acl_for(dialer_cn):
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "bench",
                "messages": ["put", "declare_subscriber", "declare_queryable", "query", "reply"],
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": ["bench/allowed", "bench/a2b", "bench/b2a", "bench/ping", "bench/pong"],
            }
        ],
        "subjects": [{"id": "dialer", "cert_common_names": [dialer_cn]}],
        "policies": [{"id": "dialer", "rules": ["bench"], "subjects": ["dialer"]}],
    }


def peer(role, args, endpoint, ready, go, load, out):
    """One side: `listener` (with the ACL) or `dialer`."""
    identity = args.listener if role == "listener" else args.dialer
    acl = acl_for(os.path.basename(args.dialer)) if role == "listener" else None
    cfg = config(
        args.pki,
        identity,
        listen=endpoint if role == "listener" else None,
        connect=endpoint if role == "dialer" else None,
        acl=acl,
    )
    session = zenoh.open(cfg)
    mine, theirs = ("bench/a2b", "bench/b2a") if role == "listener" else ("bench/b2a", "bench/a2b")
    received = {"n": 0, "bytes": 0, "denied": 0, "allowed": 0}

    def on_load(sample):
        received["n"] += 1
        received["bytes"] += len(sample.payload.to_bytes())

    def on_probe(sample):
        key = str(sample.key_expr)
        received["denied" if key == "bench/denied" else "allowed"] += 1

    subs = [session.declare_subscriber(theirs, on_load)]
    if role == "listener":
        subs.append(session.declare_subscriber("bench/allowed", on_probe))
        subs.append(session.declare_subscriber("bench/denied", on_probe))
        rtt_echo = session.declare_publisher("bench/pong")
        subs.append(session.declare_subscriber("bench/ping", lambda s: rtt_echo.put(s.payload)))
    ready.put(role)
    go.wait()
    result = {"role": role}
    if role == "dialer":
        # The ACL probe: one allowed put, one denied, each several times.
        for _ in range(5):
            session.put("bench/allowed", b"x")
            session.put("bench/denied", b"x")
        # Round trips at 100 Hz, before the load.
        got = mp.Queue()
        pong = session.declare_subscriber("bench/pong", lambda s: got.put(time.perf_counter()))
        ping = session.declare_publisher("bench/ping")
        rtts = []
        for _ in range(300):
            t0 = time.perf_counter()
            ping.put(b"p" * 64)
            try:
                rtts.append((got.get(timeout=2.0) - t0) * 1e3)
            except Exception:
                break
            time.sleep(0.01)
        rtts.sort()
        result["rtt_ms"] = {
            "n": len(rtts),
            "p50": rtts[len(rtts) // 2] if rtts else None,
            "p99": rtts[int(len(rtts) * 0.99) - 1] if rtts else None,
        }
        pong.undeclare()
        load.set()
    # The load starts after the round trips, on both sides at once.
    load.wait()
    pub = session.declare_publisher(mine)
    payload = b"\x5a" * args.payload
    cpu0 = sum(os.times()[:2])
    t0 = time.monotonic()
    sent = 0
    while time.monotonic() - t0 < args.seconds:
        pub.put(payload)
        sent += 1
    time.sleep(1.0)
    result.update(
        sent=sent,
        received=received["n"],
        received_mb=received["bytes"] / 1e6,
        cpu_s=sum(os.times()[:2]) - cpu0,
        wall_s=time.monotonic() - t0,
    )
    if role == "listener":
        result["acl"] = {"allowed": received["allowed"], "denied": received["denied"]}
    session.close()
    out.put(result)


def run(proto, args):
    kind = socket.SOCK_DGRAM if proto == "quic" else socket.SOCK_STREAM
    endpoint = f"{proto}/127.0.0.1:{free_port(kind)}"
    ctx = mp.get_context("spawn")
    ready, out, go, load = ctx.Queue(), ctx.Queue(), ctx.Event(), ctx.Event()
    procs = {
        role: ctx.Process(target=peer, args=(role, args, endpoint, ready, go, load, out))
        for role in ("listener", "dialer")
    }
    procs["listener"].start()
    ready.get(timeout=30)
    procs["dialer"].start()
    ready.get(timeout=30)
    time.sleep(1.0)  # the dialer's session is up and its declarations propagated
    go.set()
    results = {}
    deadline = time.monotonic() + args.seconds + 60
    for _ in procs:
        try:
            r = out.get(timeout=max(1.0, deadline - time.monotonic()))
            results[r["role"]] = r
        except Exception:
            break
    for role, p in procs.items():
        p.join(timeout=10)
        if p.is_alive():
            p.kill()
        results.setdefault(role, {})["exit_code"] = p.exitcode
    return {"proto": proto, "payload": args.payload, "seconds": args.seconds, **results}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pki", required=True, help="a `sentinel pki` directory")
    ap.add_argument("--listener", default="router/router", help="identity under --pki")
    ap.add_argument("--dialer", default="robots/arm-01", help="identity under --pki")
    ap.add_argument("--proto", choices=["tls", "quic"], action="append")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--payload", type=int, default=65536)
    args = ap.parse_args()
    for proto in args.proto or ["tls", "quic"]:
        print(json.dumps(run(proto, args)), flush=True)


if __name__ == "__main__":
    main()
