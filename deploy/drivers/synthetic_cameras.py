#!/usr/bin/env python3
"""Two synthetic cameras (`cam1`, `cam2`) publishing RGB frames per the lfd topic contract.

The camera driver of deploy/CONTRACT.md section 12, for both cameras of peg-in-hole: a red
disc (the peg) circling a blue disc (the hole's top) on a grey background, frames with QoS
`latest` on `camera/{camera}/frame`, a liveliness token and health. Stand-in for real cameras
when trying `lfd run peg-in-hole --cameras external`.

    python3 deploy/drivers/synthetic_cameras.py --connect tcp/127.0.0.1:7447            # wall clock
    python3 deploy/drivers/synthetic_cameras.py --connect tcp/127.0.0.1:7447 --clock sim

`--clock sim` stamps each frame with the newest `sim/clock` stamp (for a simulated robot with
external cameras, section 14: the policy pairs states and pixel states on one clock), and
publishes only when the simulation clock has moved on. `--stall AT=SECS` (fault injection)
publishes no frame from AT to AT + SECS seconds (wall time) after the first frame; health and
liveliness go on.
"""

import argparse
import math
import signal
import sys
import time

import cbor2
import zenoh

W, H = 320, 240
CAMERAS = ("cam1", "cam2")


def image(t, camera):
    rgb = bytearray([128] * (W * H * 3))
    phase = 0.0 if camera == "cam1" else 1.0
    red = (160 + 50 * math.cos(t + phase), 120 + 40 * math.sin(t + phase))
    blue = (160.0, 120.0)
    for (cu, cv), colour in ((red, (230, 20, 20)), (blue, (20, 20, 230))):
        for v in range(int(cv) - 12, int(cv) + 14):
            for u in range(int(cu) - 12, int(cu) + 14):
                if 0 <= u < W and 0 <= v < H and (u - cu) ** 2 + (v - cv) ** 2 <= 144:
                    i = 3 * (v * W + u)
                    rgb[i:i + 3] = bytes(colour)
    return bytes(rgb)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    ap.add_argument("--key-prefix", default="lfd")
    ap.add_argument("--name", default="synthetic-cameras")
    ap.add_argument("--clock", choices=["wall", "sim"], default="wall")
    ap.add_argument("--fps", type=float, default=25.0)
    ap.add_argument("--stall", default=None, metavar="AT=SECS",
                    help="fault injection: no frames from AT to AT + SECS seconds after the first")
    args = ap.parse_args()
    stall = None
    if args.stall is not None:
        at, _, secs = args.stall.partition("=")
        try:
            stall = (float(at), float(secs))
        except ValueError:
            ap.error(f"--stall {args.stall!r}: give AT=SECS in seconds")
    p = args.key_prefix
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", repr(args.connect).replace("'", '"'))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", "1000")
    conf.insert_json5("transport/link/tx/keep_alive", "4")
    session = zenoh.open(conf)
    token = session.liveliness().declare_token(f"{p}/alive/{args.name}")
    frames = {c: session.declare_publisher(f"{p}/camera/{c}/frame",
                                           congestion_control=zenoh.CongestionControl.DROP,
                                           priority=zenoh.Priority.DATA_LOW)
              for c in CAMERAS}
    health = session.declare_publisher(f"{p}/health/{args.name}",
                                       congestion_control=zenoh.CongestionControl.BLOCK,
                                       priority=zenoh.Priority.DATA)
    clock = session.declare_subscriber(f"{p}/sim/clock") if args.clock == "sim" else None
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    seq = {c: 0 for c in CAMERAS}
    health_seq, published, start, last_stamp, next_health = 0, 0, time.monotonic(), None, 0.0
    first, stalled = None, False

    def send_health(state):
        nonlocal health_seq
        health.put(cbor2.dumps({
            "header": {"schema": 1, "source": args.name, "seq": health_seq,
                       "stamp_ns": time.time_ns(), "clock": "wall"},
            "service": args.name, "state": state, "uptime_secs": time.monotonic() - start,
            "received": 0, "rejected": 0, "published": published, "rejected_by_key": {},
            "recent_rejections": [], "counters": {"frames": float(published)}}))
        health_seq += 1

    while not stop:
        if time.monotonic() >= next_health:
            send_health("running")
            next_health = time.monotonic() + 1.0
        if clock is not None:
            newest = None
            while (sample := clock.try_recv()) is not None:
                newest = cbor2.loads(sample.payload.to_bytes())
            if newest is None or newest["header"]["stamp_ns"] == last_stamp:
                time.sleep(0.002)
                continue
            stamp, kind = newest["header"]["stamp_ns"], "sim"
            last_stamp = stamp
        else:
            stamp, kind = time.time_ns(), "wall"
        t = time.monotonic() - start
        if first is None:
            first = time.monotonic()
        since = time.monotonic() - first
        if stall is not None and stall[0] <= since < stall[0] + stall[1]:
            if not stalled:
                print(f"synthetic_cameras: frames stalled for {stall[1]:g} s", flush=True)
            stalled = True
            time.sleep(1.0 / args.fps)
            continue
        if stalled:
            print("synthetic_cameras: frames resumed", flush=True)
            stalled = False
        for c in CAMERAS:
            frames[c].put(cbor2.dumps({
                "header": {"schema": 1, "source": args.name, "seq": seq[c], "stamp_ns": stamp,
                           "clock": kind},
                "camera": c, "width": W, "height": H, "encoding": "rgb8", "data": image(t, c)}))
            seq[c] += 1
            published += 1
        time.sleep(1.0 / args.fps)
    send_health("stopping")
    token.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
