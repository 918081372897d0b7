#!/usr/bin/env python3
"""A kinematic Franka Panda driver that speaks the lfd topic contract (deploy/CONTRACT.md).

Written from the contract alone (no lfd code): it is what a real robot's driver has to do,
with the motors replaced by integrating the commanded joint velocities. It serves

- `robot/state` (section 5), from the contract's kinematics (section 14: the DH table, the
  peg-tip offset) and the joint-velocity limits of section 6 (velocity and acceleration
  clamped and flagged, position limits held and flagged);
- `robot/command` in `hold` and `joint_velocity` (the obstacle scene's modes), validated and
  rejected as section 9 says, in **lockstep** (section 7: one tick per command naming the
  state's tick, a timeout with `hold`) or **real time** (section 8: one tick per period, the
  newest valid command, a watchdog);
- episode control on the queryable `sim/episode/control` (section 10: `reset` with a seed from
  the contract's table of start postures or an explicit `posture_rad`, `end`, `status`;
  `push` and `move_receptacle` are refused, a kinematic arm has neither), with `EpisodeStatus`
  `started`/`ended` on `sim/episode`, the outcome decided by its own judge: the obstacle
  task's goal and tolerances (section 14) and the time limit (it has no collision model);
- liveliness `alive/NAME` and health `health/NAME` (section 11), with the `matched/robot/state`
  counter that `lfd run --robot external` waits for.

    python3 deploy/drivers/kinematic_robot.py --connect tcp/127.0.0.1:7447 --lockstep

Fault injection, for the tests of a controller and of `lfd run`'s supervision (section 11):
`--invalid-state TICK=nan|short` publishes, at that tick of each episode, a state with a NaN
joint angle or a 6-element `q_rad` (the controller must answer it with `hold`, section 10b);
`--stall-states AT=SECS` stops publishing states (token, health and ticking go on) at episode
time AT for SECS seconds of wall time.

Needs `pip install eclipse-zenoh==1.10.2 cbor2` (deploy/python-env.sh makes such a venv).
SIGINT/SIGTERM: ends a running episode (`aborted`), publishes the `stopping` health, exits 0.
"""

import argparse
import math
import signal
import sys
import time

import cbor2
import zenoh

# --- Section 14: kinematics of the Panda with the peg (modified DH: a, d, alpha per row). ----
DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
]
FLANGE_D = 0.107
TIP_OFFSET = 0.15          # flange z to the peg tip (metres)
HAND_YAW = -math.pi / 4    # hand about the flange z
Q_MIN = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
Q_MAX = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
Q_HOME = [0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4]
# --- Section 6: joint-velocity limits. ---------------------------------------------------------
DQ_MAX = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
DDQ_MAX = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
LIMIT_MARGIN = 0.01        # the braking envelope stops this far inside the position limits
# --- Section 14: the obstacle task. ------------------------------------------------------------
GOAL_POS = [0.45, -0.3, 0.12]
POS_TOL, ORI_TOL = 0.01, 0.1
DEFAULT_TIME_LIMIT = {"obstacle": 30.0}
# The simulator's start postures of the obstacle seeds 1-30, exact (section 14's table).
START_POSTURES = {
    1: [-0.27544738334065455, -0.30458436561350305, 0.7618727293638895, -2.318786948761443, 0.2549948495429518, 1.9769639212243257, 1.346937715256754],
    2: [0.3850178874247175, 0.09594443499967038, 0.16800280495584297, -1.8657069034088454, 0.05401399937996391, 1.884158208708286, 1.033788112326311],
    3: [-0.30167641309142024, -0.16091851534387092, 0.8399972409921546, -2.3840404665356587, -0.002079709502467917, 2.2847938698607484, 1.6522205895137545],
    4: [-0.1785872638459436, -0.1252868452943587, 0.5880615680324269, -2.0563158638016295, 0.167365768024324, 1.8556922389876231, 0.9241007109851277],
    5: [0.2171794667710854, -0.23996207432871805, 0.5284903656018345, -2.2060965029165165, 0.11249409333195583, 1.9554243808111909, 1.1778018542432531],
    6: [-0.19294018311296166, -0.14062618449712683, 0.881123347571672, -2.362913969119252, 0.009159452390434721, 2.261846662552161, 1.2477927531392834],
    7: [0.11639569837224076, -0.4776907675238393, 0.5060649025694394, -2.471917462974875, 0.19214221651913238, 2.0426039178330067, 1.0902546370934558],
    8: [0.25706139737083056, -0.28969899843121805, 0.5696737571052267, -2.234270794332754, 0.04278753751190199, 1.934875152771421, 1.5276438685317233],
    9: [-0.2333225672520102, -0.2725556214051481, 1.04834341425283, -2.3893509043619123, 0.24080412993807604, 2.224466721025086, 1.6943679495366102],
    10: [0.4281021182493392, -0.22662330652437, 0.06707275793233797, -2.391329291304824, 0.005628336983210618, 2.187511675762382, 0.986145724246973],
    11: [-0.08636881938649132, -0.23525655413102078, 0.5913643530863318, -2.4104896523615413, 0.2535897455220008, 2.101855443150461, 1.0872660782892094],
    12: [0.20044563403619392, -0.3317011197189926, 0.664009568904562, -2.334208602282773, 0.08627997453276204, 2.0487237114437105, 1.7752229094001386],
    13: [-0.00117975690236709, -0.35447096526553384, 0.5967888158163521, -2.6190066144030952, 0.22143434338499499, 2.408435686309171, 1.391889659449808],
    14: [-0.1521485776433283, 0.11628884722201921, 0.7327471729093763, -2.290972550467662, -0.135468971154077, 2.3651547553319294, 1.0977750952149874],
    15: [-0.043573699880230715, -0.01856292996673347, 0.5139850095406097, -2.2627479371419374, 0.008835999842959553, 2.2392788201520006, 1.6485533484780575],
    16: [0.020070993379195216, -0.02741109702692417, 0.744404051451782, -2.4434849153677938, 0.11766207693504202, 2.3670214745866933, 1.7392626426164823],
    17: [0.1647693878162607, 0.04276567615641148, 0.4910829963559038, -2.065653735361415, -0.07351912649931203, 2.0710104436719265, 1.29492621903359],
    18: [0.1237845478725419, -0.31100743453774354, 0.5566551762744653, -2.637786198961831, 0.2954550062113378, 2.3869018589596633, 1.504329114924266],
    19: [-0.016083094679954762, -0.2975553527305885, 0.5536753149705747, -2.2497707375115272, 0.26800455911660415, 2.0190794108576093, 1.398037825141176],
    20: [0.12977462455650715, 0.12446266913686604, 0.4932639491195687, -1.9581278096072259, -0.13776319459211767, 1.9723036872444188, 1.170490719076155],
    21: [0.043344813442411714, 0.1399242420290287, 0.6569202169933596, -2.22522564862813, -0.14068607502974884, 2.207939796073628, 1.8639729791648654],
    22: [0.021094980428076178, -0.16891797117107088, 0.4152811112229867, -2.2290652993950424, 0.23131887316402036, 2.102972990881489, 1.486284434502271],
    23: [0.041550256825005835, -0.11759963574950946, 0.5239313723297792, -2.387686899474602, 0.06637992295173785, 2.2917458458481477, 1.0161498427796305],
    24: [-0.06602757311959756, 0.15589768743279425, 0.6963166211950607, -1.7553690725466857, -0.07339828701367282, 1.8166003489771205, 1.1966818349951942],
    25: [-0.008506736781520148, -0.2943973549307521, 0.7228433917366834, -2.429767175869867, 0.22524694107019141, 2.1708002191309004, 1.5706044375531918],
    26: [-0.22736515256550727, 0.06549044584132915, 0.8735225138137508, -2.216764422640378, -0.03237147534559945, 2.2508901844182887, 1.7480894890912029],
    27: [-0.10607017764052869, -0.005624596876077282, 0.7202581897406377, -2.2915266638041003, -0.030628838512979383, 2.3358213493312445, 1.4503734364550507],
    28: [0.17298479525641253, 0.2520217285221412, 0.5722964922899879, -1.8872786071272454, -0.2445604574315567, 2.026382376080732, 1.3673880562231948],
    29: [0.04088109561549704, -0.2622519039184645, 0.4672006364423367, -2.3899524068404756, 0.18719243221978749, 2.1102242951621197, 1.2733931305170128],
    30: [0.297853497688589, -0.12244149707489436, 0.20493260828441895, -2.3677976239090097, 0.13073113951873425, 2.2231128195604093, 1.4404541253579228],
}
NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-.")


# --- Small linear algebra (4x4 homogeneous transforms as nested lists). ----------------------
def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def rot_x(t):
    c, s = math.cos(t), math.sin(t)
    return [[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]]


def rot_z(t):
    c, s = math.cos(t), math.sin(t)
    return [[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]


def trans(x, y, z):
    return [[1, 0, 0, x], [0, 1, 0, y], [0, 0, 1, z], [0, 0, 0, 1]]


def tip_pose(q):
    """World from peg tip: (position, 3x3 rotation)."""
    t = trans(0, 0, 0)
    for (a, d, alpha), qi in zip(DH, q):
        t = matmul(t, matmul(matmul(trans(a, 0, 0), rot_x(alpha)), matmul(trans(0, 0, d), rot_z(qi))))
    t = matmul(t, trans(0, 0, FLANGE_D))
    t = matmul(t, matmul(trans(0, 0, TIP_OFFSET), rot_z(HAND_YAW)))
    return [t[i][3] for i in range(3)], [row[:3] for row in t[:3]]


def quat_wxyz(r):
    """Unit quaternion of a rotation matrix (w >= 0)."""
    tr = r[0][0] + r[1][1] + r[2][2]
    if tr > 0:
        s = 2 * math.sqrt(tr + 1)
        q = [0.25 * s, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s]
    elif r[0][0] > r[1][1] and r[0][0] > r[2][2]:
        s = 2 * math.sqrt(1 + r[0][0] - r[1][1] - r[2][2])
        q = [(r[2][1] - r[1][2]) / s, 0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s]
    elif r[1][1] > r[2][2]:
        s = 2 * math.sqrt(1 + r[1][1] - r[0][0] - r[2][2])
        q = [(r[0][2] - r[2][0]) / s, (r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s]
    else:
        s = 2 * math.sqrt(1 + r[2][2] - r[0][0] - r[1][1])
        q = [(r[1][0] - r[0][1]) / s, (r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s]
    n = math.sqrt(sum(x * x for x in q))
    q = [x / n for x in q]
    return [-x for x in q] if q[0] < 0 else q


def rotation_angle(ra, rb):
    """Angle of ra rb^T (radians)."""
    tr = sum(ra[i][k] * rb[i][k] for i in range(3) for k in range(3))
    return math.acos(max(-1.0, min(1.0, (tr - 1) / 2)))


def rotvec_rate(r0, r1, dt):
    """Angular velocity (world) taking r0 to r1 in dt."""
    m = [[sum(r1[i][k] * r0[j][k] for k in range(3)) for j in range(3)] for i in range(3)]
    angle = rotation_angle(r1, r0)
    if angle < 1e-12:
        return [0.0, 0.0, 0.0]
    f = angle / (2 * math.sin(angle)) / dt
    return [f * (m[2][1] - m[1][2]), f * (m[0][2] - m[2][0]), f * (m[1][0] - m[0][1])]


GOAL_ROT = tip_pose(Q_HOME)[1]


# --- Validation (section 2 and 9). -------------------------------------------------------------
class Invalid(Exception):
    pass


def is_uint(v):
    return isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**64


def is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_name(what, v):
    if not isinstance(v, str) or not 1 <= len(v.encode()) <= 64 or not set(v) <= NAME_CHARS:
        raise Invalid(f"{what} must be a name of 1 to 64 letters, digits, `_`, `-`, `.`, got {v!r}")


def check_header(h, what):
    if not isinstance(h, dict):
        raise Invalid(f"{what}: `header` is missing or not a map")
    for key in ("schema", "source", "seq", "stamp_ns", "clock"):
        if key not in h:
            raise Invalid(f"{what}: header.{key} is missing")
    if h["schema"] != 1 or not is_uint(h["schema"]):
        raise Invalid(f"{what} has schema version {h['schema']!r}, this driver speaks version 1")
    check_name("header.source", h["source"])
    if not is_uint(h["seq"]) or not is_uint(h["stamp_ns"]):
        raise Invalid(f"{what}: header.seq and header.stamp_ns must be unsigned integers")
    if h["clock"] not in ("sim", "wall"):
        raise Invalid(f"{what}: header.clock must be `sim` or `wall`, got {h['clock']!r}")


def decode(payload, what):
    try:
        msg = cbor2.loads(payload)
    except Exception as e:  # not CBOR, truncated, trailing bytes, empty
        raise Invalid(f"cannot decode {what} from {len(payload)} bytes: {e}") from None
    if not isinstance(msg, dict):
        raise Invalid(f"cannot decode {what} from {len(payload)} bytes: not a CBOR map")
    check_header(msg.get("header"), what)
    return msg


def check_command(msg, allowed):
    """(mode, values) of a valid command; raises Invalid with the reason otherwise."""
    for key in ("tick", "mode", "values"):
        if key not in msg:
            raise Invalid(f"cannot decode RobotCommand: missing field `{key}`")
    if not is_uint(msg["tick"]):
        raise Invalid("invalid RobotCommand: tick must be an unsigned integer")
    mode, values = msg["mode"], msg["values"]
    counts = {"hold": 0, "joint_velocity": 7, "cartesian_velocity": 3, "cartesian_force": 3}
    if mode not in counts:
        raise Invalid(f"cannot decode RobotCommand: unknown mode {mode!r}")
    if not isinstance(values, list) or not all(is_num(v) for v in values):
        raise Invalid("cannot decode RobotCommand: values must be an array of numbers")
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise Invalid(f"invalid RobotCommand: values[{i}] is {v}, not a finite number")
    if len(values) != counts[mode]:
        raise Invalid(f"invalid RobotCommand: mode {mode} takes {counts[mode]} values, got {len(values)}")
    if mode not in allowed:
        raise Invalid(f"mode {mode} is not used in the {allowed_scene} scene")
    if mode == "joint_velocity":
        for i, (v, m) in enumerate(zip(values, DQ_MAX)):
            if abs(v) > 2 * m:
                raise Invalid(f"values[{i}] = {v} rad/s is beyond 2 x the limit {m}")
    return mode, [float(v) for v in values]


allowed_scene = "obstacle"


class Driver:
    def __init__(self, args):
        self.args = args
        self.period = 1.0 / args.control_hz
        p, n = args.key_prefix, args.name
        conf = zenoh.Config()
        conf.insert_json5("mode", f'"{args.zenoh_mode}"')
        conf.insert_json5("connect/endpoints", repr(list(args.connect)).replace("'", '"'))
        listen = [] if args.zenoh_mode == "client" else (args.listen or ["tcp/127.0.0.1:0"])
        conf.insert_json5("listen/endpoints", repr(list(listen)).replace("'", '"'))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/link/tx/lease", "1000")
        conf.insert_json5("transport/link/tx/keep_alive", "4")
        self.session = zenoh.open(conf)
        s = self.session
        block, data = zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA
        self.keys = {"state": f"{p}/robot/state", "episode": f"{p}/sim/episode",
                     "command": f"{p}/robot/command", "control": f"{p}/sim/episode/control"}
        self.pub_state = s.declare_publisher(self.keys["state"], congestion_control=block, priority=data, express=True)
        self.pub_episode = s.declare_publisher(self.keys["episode"], congestion_control=block, priority=data, express=True)
        self.pub_health = s.declare_publisher(f"{p}/health/{n}", congestion_control=block, priority=data)
        self.commands = s.declare_subscriber(self.keys["command"])
        self.queries = s.declare_queryable(self.keys["control"])
        self.token = s.liveliness().declare_token(f"{p}/alive/{n}")
        self.seq = {"state": 0, "episode": 0, "health": 0}
        self.start = time.monotonic()
        self.received = self.published = self.rejected = 0
        self.rejected_by_key, self.recent = {}, []
        self.counters = {"ticks": 0.0, "commands_applied": 0.0, "lockstep_timeouts": 0.0,
                         "watchdog_holds": 0.0, "episodes_ended": 0.0,
                         "invalid_states_sent": 0.0, "invalid_states_answered": 0.0,
                         "state_stalls": 0.0}
        self.invalid_sent_at = None   # (tick, kind, monotonic time) of the pending invalid state
        self.ep_started = time.monotonic()
        self.q = list(Q_HOME)
        self.dq = [0.0] * 7
        self.tick = 0
        self.mode = "hold"
        self.flags = {"command_clamped": False, "at_position_limit": False, "watchdog_hold": False}
        self.episode = 0
        self.running = False
        self.ep = {"seed": 0, "limit": args.time_limit_secs, "ticks": 0}
        self.last_status = None
        self.stopping = False
        self.next_health = time.monotonic()

    # --- Bookkeeping. ---------------------------------------------------------------------
    def header(self, kind, stamp_ns=None):
        seq = 0
        if kind is not None:
            seq = self.seq[kind]
            self.seq[kind] += 1
        return {"schema": 1, "source": self.args.name, "seq": seq,
                "stamp_ns": time.time_ns() if stamp_ns is None else stamp_ns, "clock": "wall"}

    def reject(self, key, reason):
        self.rejected += 1
        self.rejected_by_key[key] = self.rejected_by_key.get(key, 0) + 1
        reason = reason if len(reason.encode()) <= 512 else reason[:500] + "..."
        self.recent = (self.recent + [{"key": key, "reason": reason, "wall_ns": time.time_ns()}])[-16:]
        print(f"kinematic_robot: rejected on {key}: {reason}", file=sys.stderr, flush=True)

    def health(self, state="running", force=False):
        now = time.monotonic()
        if not force and now < self.next_health:
            return
        self.next_health = now + self.args.health_period_ms / 1000.0
        counters = dict(self.counters)
        for what, pub in (("robot/state", self.pub_state), ("sim/episode", self.pub_episode)):
            status = pub.matching_status
            matched = bool(getattr(status, "matching", status))
            counters[f"matched/{what}"] = 1.0 if matched else 0.0
        self.pub_health.put(cbor2.dumps({
            "header": self.header("health"), "service": self.args.name, "state": state,
            "uptime_secs": now - self.start, "received": self.received,
            "rejected": self.rejected, "published": self.published,
            "rejected_by_key": dict(self.rejected_by_key), "recent_rejections": list(self.recent),
            "counters": counters}))

    # --- Episodes (section 10). ----------------------------------------------------------------
    def status(self, phase, outcome=None, reason="", metrics=None):
        return {"header": self.header(None), "episode": self.episode, "seed": self.ep["seed"],
                "scene": "obstacle", "phase": phase, "ticks": self.ep["ticks"],
                "time_secs": self.ep["ticks"] * self.period, "outcome": outcome,
                "reason": reason, "metrics": metrics or {}}

    def publish_status(self, st):
        st = dict(st, header=self.header("episode"))
        self.pub_episode.put(cbor2.dumps(st))
        self.published += 1
        self.last_status = st

    def errors(self):
        pos, rot = tip_pose(self.q)
        return math.dist(pos, GOAL_POS), rotation_angle(GOAL_ROT, rot)

    def end(self, outcome, reason):
        ep, er = self.errors()
        self.running = False
        self.counters["episodes_ended"] += 1
        self.publish_status(self.status("ended", outcome, reason,
                                        {"position_error_metres": ep, "orientation_error_rad": er}))

    def judge(self):
        """After a step: the outcome, if decided (goal reached, or the time limit)."""
        ep, er = self.errors()
        if ep < POS_TOL and er < ORI_TOL:
            self.end("success", f"the peg tip reached the grasp pose ({ep * 100:.2f} cm, {er:.3f} rad)")
        elif self.ep["ticks"] * self.period >= self.ep["limit"] - 1e-9:
            self.end("timeout", f"time limit of {self.ep['limit']:.1f} s reached ({ep * 100:.1f} cm from the goal)")

    def reset(self, req):
        seed, posture = req.get("seed"), req.get("posture_rad")
        limit = req.get("time_limit_secs")
        if seed is None and posture is None:
            raise Invalid("invalid EpisodeRequest: action Reset needs `seed` or `posture_rad`")
        if seed is not None and not is_uint(seed):
            raise Invalid("invalid EpisodeRequest: seed must be an unsigned integer")
        if req.get("demonstration") is not None:
            raise Invalid("rejected reset: this driver has no demonstration starts (`demonstration` must be null)")
        if posture is not None:
            if not (isinstance(posture, list) and len(posture) == 7 and all(is_num(v) and math.isfinite(v) for v in posture)):
                raise Invalid("invalid EpisodeRequest: posture_rad must be 7 finite numbers")
            if not all(lo <= v <= hi for v, lo, hi in zip(posture, Q_MIN, Q_MAX)):
                raise Invalid("rejected reset: posture_rad is outside the joint position limits")
            q = [float(v) for v in posture]
        elif seed in START_POSTURES:
            q = list(START_POSTURES[seed])
        else:
            raise Invalid(f"rejected reset: seed {seed} has no start posture in the contract's table "
                          f"(seeds {min(START_POSTURES)}-{max(START_POSTURES)}); give posture_rad")
        if limit is not None and not (is_num(limit) and math.isfinite(limit) and limit > 0):
            raise Invalid("invalid EpisodeRequest: time_limit_secs must be finite and > 0")
        if self.running:
            self.end("aborted", "reset before an outcome")
        self.episode += 1
        self.ep = {"seed": seed if seed is not None else 0,
                   "limit": float(limit) if limit is not None else self.args.time_limit_secs, "ticks": 0}
        self.q, self.dq, self.mode, self.tick = q, [0.0] * 7, "hold", 0
        self.prev_q, self.target = list(q), [0.0] * 7  # at rest: no velocity across the reset
        self.flags = dict.fromkeys(self.flags, False)
        self.last_cmd = time.monotonic()
        self.running = True
        self.ep_started = time.monotonic()
        self.publish_status(self.status("started"))
        print(f"kinematic_robot: episode {self.episode} started (seed {self.ep['seed']})", flush=True)

    def serve_queries(self):
        """Answers every pending episode-control query; True if a reset happened."""
        did_reset = False
        while (query := self.queries.try_recv()) is not None:
            key = str(query.key_expr)
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                req = decode(payload, "EpisodeRequest")
                action = req.get("action")
                if action == "reset":
                    self.reset(req)
                    did_reset = True
                elif action == "end":
                    if self.running:
                        self.end("aborted", "ended on request")
                elif action == "status":
                    pass
                elif action in ("push", "move_receptacle"):
                    raise Invalid(f"rejected {action}: the kinematic driver has no physics to push "
                                  "and no receptacle carrier")
                else:
                    raise Invalid(f"cannot decode EpisodeRequest: unknown action {action!r}")
                self.received += 1
                # Section 5, EpisodeReply: after a reset, the `started` status as published
                # (its header too); otherwise the status now, header seq 0 stamped now.
                if action == "reset":
                    st = self.last_status
                elif self.last_status is None:
                    st = self.status("started", reason="no episode yet")
                else:
                    st = dict(self.last_status, ticks=self.ep["ticks"], time_secs=self.ep["ticks"] * self.period,
                              header=self.header(None))
                query.reply(query.key_expr, cbor2.dumps({"header": self.header(None), "status": st}))
            except Invalid as e:
                self.reject(key, str(e))
                query.reply_err(str(e))
            finally:
                query.drop()
        return did_reset

    # --- Commands and the arm. -------------------------------------------------------------
    def take_command(self, sample, awaited_tick):
        """The valid command of `sample` as (tick, mode, values), or None (rejected)."""
        key = str(sample.key_expr)
        try:
            msg = decode(sample.payload.to_bytes(), "RobotCommand")
            mode, values = check_command(msg, ("hold", "joint_velocity"))
            if self.args.lockstep and not self.running:
                raise Invalid("no episode is running")
            if awaited_tick is not None and msg["tick"] != awaited_tick:
                raise Invalid(f"command for tick {msg['tick']} while waiting for tick {awaited_tick} "
                              "(stale or from the future)")
        except Invalid as e:
            self.reject(key, str(e))
            return None
        self.received += 1
        pending = self.invalid_sent_at
        if pending is not None and msg["tick"] == pending[0]:
            self.invalid_sent_at = None
            self.counters["invalid_states_answered"] += 1
            print(f"kinematic_robot: the invalid state of tick {pending[0]} ({pending[1]}) was "
                  f"answered with {mode} in {(time.monotonic() - pending[2]) * 1e3:.1f} ms", flush=True)
        return msg["tick"], mode, values

    def apply(self, mode, values):
        self.mode = mode
        self.flags["watchdog_hold"] = False
        self.target = values if mode == "joint_velocity" else [0.0] * 7
        self.counters["commands_applied"] += 1

    def step(self):
        """Integrates one control period: velocity and acceleration limits, position limits."""
        target = getattr(self, "target", [0.0] * 7)
        clamped, at_limit, dq = False, False, []
        for i in range(7):
            # Section 6: the velocity limit (flagged), the acceleration limit (not flagged;
            # `hold` brakes under it too), the braking envelope before the position limits.
            v = max(-DQ_MAX[i], min(DQ_MAX[i], target[i]))
            clamped |= v != target[i]
            lo, hi = self.dq[i] - DDQ_MAX[i] * self.period, self.dq[i] + DDQ_MAX[i] * self.period
            w = max(lo, min(hi, v))
            up = math.sqrt(2 * DDQ_MAX[i] * max(0.0, Q_MAX[i] - LIMIT_MARGIN - self.q[i]))
            down = -math.sqrt(2 * DDQ_MAX[i] * max(0.0, self.q[i] - Q_MIN[i] - LIMIT_MARGIN))
            if w > up or w < down:
                w, at_limit = max(down, min(up, w)), True
            dq.append(w)
        q = []
        for i in range(7):
            qi = self.q[i] + self.period * dq[i]
            if qi < Q_MIN[i] or qi > Q_MAX[i]:
                qi, dq[i], at_limit = max(Q_MIN[i], min(Q_MAX[i], qi)), 0.0, True
            q.append(qi)
        self.prev_q, self.q, self.dq = self.q, q, dq
        self.flags["command_clamped"], self.flags["at_position_limit"] = clamped, at_limit
        self.tick += 1
        self.counters["ticks"] += 1
        if self.running:
            self.ep["ticks"] += 1

    def stalled(self):
        """Whether `--stall-states` holds the states back now."""
        if self.args.stall_states is None or not self.running:
            return False
        at, secs = self.args.stall_states
        t = time.monotonic() - self.ep_started
        if at <= t < at + secs:
            if not getattr(self, "in_stall", False):
                self.in_stall = True
                self.counters["state_stalls"] += 1
                print(f"kinematic_robot: states stalled for {secs:g} s (episode time {t:.2f} s)", flush=True)
            return True
        if getattr(self, "in_stall", False):
            self.in_stall = False
            print("kinematic_robot: states resumed", flush=True)
        return False

    def publish_state(self):
        if self.stalled():
            return
        pos, rot = tip_pose(self.q)
        prev = getattr(self, "prev_q", self.q)
        p0, r0 = tip_pose(prev)
        vel = [(a - b) / self.period for a, b in zip(pos, p0)]
        state = {
            "header": self.header("state"), "tick": self.tick, "mode": self.mode,
            "q_rad": self.q, "dq_rad_per_sec": self.dq, "tau_newton_metres": [0.0] * 7,
            "ee_pos_metres": pos, "ee_quat_wxyz": quat_wxyz(rot),
            "ee_vel_metres_per_sec": vel, "ee_angvel_rad_per_sec": rotvec_rate(r0, rot, self.period),
            "ee_force_newtons": [0.0] * 3, "ee_torque_newton_metres": [0.0] * 3,
            "command_clamped": self.flags["command_clamped"], "torque_saturated": False,
            "at_position_limit": self.flags["at_position_limit"],
            "watchdog_hold": self.flags["watchdog_hold"],
        }
        kind = self.args.invalid_state.get(self.tick) if self.running else None
        if kind is not None and self.ep["ticks"] == self.tick:
            if kind == "nan":
                state["q_rad"] = list(self.q[:3]) + [float("nan")] + list(self.q[4:])
            else:
                state["q_rad"] = list(self.q[:6])
            self.invalid_sent_at = (self.tick, kind, time.monotonic())
            self.counters["invalid_states_sent"] += 1
        self.pub_state.put(cbor2.dumps(state))
        self.published += 1

    def hold(self, why):
        self.mode, self.target = "hold", [0.0] * 7
        self.flags["watchdog_hold"] = True
        self.counters[why] += 1

    # --- The two clocks. -------------------------------------------------------------------
    def run_lockstep(self):
        timeout = self.args.lockstep_timeout_ms / 1000.0
        while not self.stopping:
            self.health()
            self.serve_queries()
            if not self.running:  # idle: nothing but health; commands are rejected
                while (sample := self.commands.try_recv()) is not None:
                    self.take_command(sample, None)
                time.sleep(0.001)
                continue
            self.publish_state()
            awaited, deadline, answered = self.tick, time.monotonic() + timeout, False
            while not answered and not self.stopping:
                if self.serve_queries() or not self.running:
                    break  # a reset (tick 0 is published next) or an end (idle)
                sample = self.commands.try_recv()
                if sample is None:
                    if time.monotonic() >= deadline:
                        self.hold("lockstep_timeouts")
                        answered = True
                        break
                    self.health()
                    time.sleep(0.0002)
                    continue
                cmd = self.take_command(sample, awaited)
                if cmd is not None:
                    self.apply(cmd[1], cmd[2])
                    answered = True
            if answered and self.running:
                self.step()
                self.judge()

    def run_realtime(self):
        watchdog = self.args.watchdog_ms / 1000.0
        self.last_cmd = time.monotonic()
        next_t = time.monotonic()
        while not self.stopping:
            self.health()
            self.serve_queries()
            self.publish_state()
            newest = None
            while (sample := self.commands.try_recv()) is not None:
                newest = self.take_command(sample, None) or newest
            if newest is not None:
                self.apply(newest[1], newest[2])
                self.last_cmd = time.monotonic()
            elif time.monotonic() - self.last_cmd > watchdog and self.mode != "hold":
                self.hold("watchdog_holds")
            self.step()
            if self.running:
                self.judge()
            next_t += self.period
            delay = next_t - time.monotonic()
            if delay < -10 * self.period:
                next_t = time.monotonic()
            time.sleep(max(0.0, delay))

    def stop(self):
        if self.running:
            self.end("aborted", "the driver is stopping")
        self.health("stopping", force=True)
        self.token.undeclare()
        self.session.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                    help="a zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    ap.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                    help="where to listen (default tcp/127.0.0.1:0; none as a client)")
    ap.add_argument("--zenoh-mode", choices=["peer", "client"], default="peer")
    ap.add_argument("--key-prefix", default="lfd")
    ap.add_argument("--name", default="sim", help="service name (liveliness, health, header.source)")
    clock = ap.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true", help="a tick per command (section 7)")
    clock.add_argument("--realtime", action="store_true", help="a tick per period, the default (section 8)")
    ap.add_argument("--control-hz", type=float, default=50.0)
    ap.add_argument("--lockstep-timeout-ms", type=float, default=2000.0)
    ap.add_argument("--watchdog-ms", type=float, default=200.0)
    ap.add_argument("--health-period-ms", type=float, default=1000.0)
    ap.add_argument("--time-limit-secs", type=float, default=DEFAULT_TIME_LIMIT["obstacle"],
                    help="time limit of an episode whose reset gives none (seconds)")
    ap.add_argument("--invalid-state", action="append", default=[], metavar="TICK=nan|short",
                    help="fault injection: at this tick of each episode publish an invalid state "
                         "(a NaN joint angle, or a 6-element q_rad); repeatable")
    ap.add_argument("--stall-states", default=None, metavar="AT=SECS",
                    help="fault injection: stop publishing states at episode time AT (wall "
                         "seconds since the reset) for SECS seconds; health and liveliness go on")
    args = ap.parse_args()
    invalid = {}
    for spec in args.invalid_state:
        tick, _, kind = spec.partition("=")
        if not tick.isdigit() or kind not in ("nan", "short"):
            ap.error(f"--invalid-state {spec!r}: give TICK=nan or TICK=short")
        invalid[int(tick)] = kind
    args.invalid_state = invalid
    if args.stall_states is not None:
        at, _, secs = args.stall_states.partition("=")
        try:
            args.stall_states = (float(at), float(secs))
        except ValueError:
            ap.error(f"--stall-states {args.stall_states!r}: give AT=SECS in seconds")
        if not all(math.isfinite(v) and v >= 0 for v in args.stall_states):
            ap.error("--stall-states: AT and SECS must be finite and >= 0")
    if not (math.isfinite(args.time_limit_secs) and args.time_limit_secs > 0):
        ap.error(f"--time-limit-secs must be > 0, got {args.time_limit_secs}")
    if not (0 < args.control_hz <= 1000):
        ap.error(f"--control-hz must be in (0, 1000], got {args.control_hz}")
    for what, v in (("--key-prefix", args.key_prefix), ("--name", args.name)):
        for part in v.split("/") if what == "--key-prefix" else [v]:
            try:
                check_name(what, part)
            except Invalid as e:
                ap.error(str(e))
    driver = Driver(args)

    def on_signal(signum, _frame):
        driver.stopping = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(f"kinematic_robot: `{args.name}` under `{args.key_prefix}`, "
          f"{'lockstep' if args.lockstep else 'real time'} at {args.control_hz:g} Hz", flush=True)
    try:
        driver.run_lockstep() if args.lockstep else driver.run_realtime()
    finally:
        driver.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
