#!/usr/bin/env python3
"""Interoperability check: a Python eclipse-zenoh client with the generic cbor2 decoder against
a running lfd system, judged by deploy/CONTRACT.md itself.

It parses the contract's key table (section 4: key pattern -> message type) and message tables
(section 5: the fields of each type and their types), subscribes to everything under the key
prefix and to the liveliness tokens, sends a `status` request to the episode-control queryable,
and checks that every message decodes with cbor2 into exactly the documented fields (nested
types too), of the documented types. It exits 0 once every message type of `--require` was
seen `--min-count` times with no error, and 1 naming the key, the type and the missing or
extra field at the first mismatch, or the types never seen at the timeout.

    python tests/python/contract_topics.py --connect tcp/127.0.0.1:7447 --key-prefix lfd
"""

import argparse
import math
import re
import sys
import time

import cbor2
import zenoh

DEFAULT_REQUIRED = ["Frame", "GroundTruthPixels", "BlobObservation", "PixelState", "SceneTruth",
                    "SimClock", "RobotState", "RobotCommand", "EpisodeStatus", "Health",
                    "EpisodeReply"]


def tables(doc):
    """Section 4's key table {pattern: message} and section 5's {type: [(field, type)]}."""
    sec4 = doc[doc.index("## 4. Keys"):doc.index("## 5. Messages")]
    keys = {}
    for line in sec4.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 9 and cells[0].startswith("`") and cells[1] in ("pub/sub", "query"):
            keys[cells[0].strip("`")] = (cells[1], cells[2].strip("`"), cells[3].strip("`"))
    # Section 3 (`Header`) and section 5 (the messages and their nested types).
    sec5 = doc[doc.index("## 3. The common header"):doc.index("## 4. Keys")] + \
        doc[doc.index("## 5. Messages"):doc.index("## 6. Control modes")]
    types, current = {}, None
    for line in sec5.splitlines():
        m = re.match(r"^### `(\w+)`", line)
        if m:
            current = m.group(1)
            types[current] = []
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if current and len(cells) >= 3 and cells[0].startswith("`"):
            types[current].append((cells[0].strip("`"), cells[1]))
    if not keys or not types:
        sys.exit("contract_topics: could not parse the key or message tables of the contract")
    return keys, types


class Mismatch(Exception):
    pass


def check_value(types, where, ty, v):
    """Checks `v` against the contract's type text `ty`; raises Mismatch naming `where`."""
    ty = ty.strip()
    nullable = ty.endswith(" or null")
    if nullable:
        ty = ty[: -len(" or null")].strip()
        if v is None:
            return
    if v is None:
        raise Mismatch(f"{where} is null, the contract's type `{ty}` is not nullable")

    def number(x):
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

    m = re.fullmatch(r"`(\w+)`", ty)
    if m and m.group(1) in types:
        check_message(types, where, m.group(1), v)
        return
    m = re.fullmatch(r"\[(.+?); (\d+)\]", ty) or re.fullmatch(r"\[(.+?)\]()", ty) \
        or re.fullmatch(r"array of (.+)()", ty)
    if m:
        if not isinstance(v, list):
            raise Mismatch(f"{where} is {type(v).__name__}, the contract says `{ty}` (an array)")
        if m.group(2) and len(v) != int(m.group(2)):
            raise Mismatch(f"{where} has {len(v)} elements, the contract says `{ty}`")
        for i, x in enumerate(v):
            check_value(types, f"{where}[{i}]", m.group(1), x)
        return
    if ty.startswith("map text -> "):
        if not isinstance(v, dict) or not all(isinstance(k, str) for k in v):
            raise Mismatch(f"{where} is not a map with text keys (`{ty}`)")
        for k, x in v.items():
            check_value(types, f"{where}[{k!r}]", ty[len("map text -> "):], x)
        return
    base = ty.split()[0]
    ok = {
        "u32": lambda x: isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 2**32,
        "u64": lambda x: isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 2**64,
        "f64": number,
        "bool": lambda x: isinstance(x, bool),
        "text": lambda x: isinstance(x, str),
        "bytes": lambda x: isinstance(x, bytes),
    }.get(base)
    if ok is None:
        raise Mismatch(f"{where}: the contract's type `{ty}` is not one this checker knows")
    if not ok(v):
        raise Mismatch(f"{where} = {v!r:.60} is not a `{ty}`")


def check_message(types, where, name, msg):
    if not isinstance(msg, dict):
        raise Mismatch(f"{where}: a `{name}` must be a CBOR map, got {type(msg).__name__}")
    fields = dict(types[name])
    missing = [f for f in fields if f not in msg]
    extra = [k for k in msg if k not in fields]
    if missing or extra:
        raise Mismatch(f"{where}: `{name}` missing fields {missing}, extra fields {extra} "
                       f"(contract: {list(fields)})")
    for f, ty in fields.items():
        check_value(types, f"{where}.{f}", ty, msg[f])


def pattern_of(keys, below):
    for pattern in keys:
        rx = "^" + re.sub(r"\\\{\w+\\\}", "[^/]+", re.escape(pattern)) + "$"
        if re.match(rx, below):
            return pattern
    return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", required=True, metavar="ENDPOINT")
    ap.add_argument("--key-prefix", default="lfd")
    ap.add_argument("--contract", default="deploy/CONTRACT.md")
    ap.add_argument("--require", default=",".join(DEFAULT_REQUIRED),
                    help="message types that must be seen, comma-separated")
    ap.add_argument("--alive", default="sim,vision,expert", help="liveliness tokens to see")
    ap.add_argument("--min-count", type=int, default=3)
    ap.add_argument("--timeout-secs", type=float, default=120.0)
    args = ap.parse_args()
    with open(args.contract, encoding="utf-8") as f:
        keys, types = tables(f.read())
    required = [t for t in args.require.split(",") if t]
    for t in required:
        if t not in types:
            sys.exit(f"contract_topics: --require {t}: the contract has no table of `{t}`")
    p = args.key_prefix
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", f'["{args.connect}"]')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    sub = session.declare_subscriber(f"{p}/**")
    alive = session.liveliness().declare_subscriber(f"{p}/alive/*", history=True)
    counts, seen_keys, alive_seen = {}, {}, set()
    deadline = time.monotonic() + args.timeout_secs
    next_query = 0.0
    # Ready once connected: the first liveliness token seen (a test starts the publishers it
    # checks only then).
    while not alive_seen and time.monotonic() < deadline:
        while (s := alive.try_recv()) is not None:
            alive_seen.add(str(s.key_expr).rsplit("/", 1)[-1])
        time.sleep(0.005)
    print(f"ready: connected, alive {sorted(alive_seen)}", flush=True)

    def fail(text):
        print(f"FAIL {text}", flush=True)
        session.close()
        sys.exit(1)

    def done():
        return all(counts.get(t, 0) >= args.min_count for t in required) and \
            all(a in alive_seen for a in args.alive.split(",") if a)

    while not done():
        if time.monotonic() > deadline:
            missing = [f"{t} ({counts.get(t, 0)} seen)" for t in required
                       if counts.get(t, 0) < args.min_count]
            missing += [f"liveliness alive/{a}" for a in args.alive.split(",")
                        if a and a not in alive_seen]
            fail(f"after {args.timeout_secs:g} s, not seen enough: {', '.join(missing)}")
        while (s := alive.try_recv()) is not None:
            alive_seen.add(str(s.key_expr).rsplit("/", 1)[-1])
        if time.monotonic() >= next_query:
            # The episode-control queryable: a status request, its reply checked too.
            next_query = time.monotonic() + 1.0
            req = {"header": {"schema": 1, "source": "interop", "seq": 0,
                              "stamp_ns": time.time_ns(), "clock": "wall"},
                   "action": "status", "seed": None, "posture_rad": None,
                   "time_limit_secs": None, "demonstration": None, "target_xy_metres": None,
                   "force_newtons": None, "torque_newton_metres": None, "duration_secs": None,
                   "at_secs": None}
            check_message(types, "(the request this script sends)", "EpisodeRequest", req)
            for reply in session.get(f"{p}/sim/episode/control", payload=cbor2.dumps(req),
                                     timeout=5.0):
                if reply.ok is None:
                    fail(f"sim/episode/control refused a status request: "
                         f"{reply.err.payload.to_bytes()!r}")
                try:
                    check_message(types, "sim/episode/control (reply)", "EpisodeReply",
                                  cbor2.loads(reply.ok.payload.to_bytes()))
                except Mismatch as e:
                    fail(str(e))
                counts["EpisodeReply"] = counts.get("EpisodeReply", 0) + 1
        got = False
        while (s := sub.try_recv()) is not None:
            got = True
            key = str(s.key_expr)
            below = key[len(p) + 1:]
            pattern = pattern_of(keys, below)
            if pattern is None:
                fail(f"{key}: a key the contract's key table does not list")
            kind, message, _ = keys[pattern]
            try:
                msg = cbor2.loads(s.payload.to_bytes())
            except Exception as e:
                fail(f"{key}: cbor2 cannot decode the `{message}` payload: {e}")
            try:
                check_message(types, key, message, msg)
            except Mismatch as e:
                fail(str(e))
            counts[message] = counts.get(message, 0) + 1
            seen_keys.setdefault(message, set()).add(pattern)
        if not got:
            time.sleep(0.005)
    for t in sorted(counts):
        print(f"ok {t}: {counts[t]} messages, keys {sorted(seen_keys.get(t, {'sim/episode/control'}))}")
    print(f"ok liveliness: {sorted(alive_seen)}", flush=True)
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
