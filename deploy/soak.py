#!/usr/bin/env python3
"""The soak run of deploy/soak.sh: `lfd run peg-in-hole --episodes 0` (lockstep) for MINUTES,
every service's resident memory sampled, its health followed, and a table at the end.

Started by deploy/soak.sh (which finds the binaries and the Python environment); see
deploy/DEPLOY.md, "Soak run". Not part of CI.

It starts `lfd run` with `--listen tcp/127.0.0.1:PORT` and a key prefix of its own, reads
"started NAME as `BIN` pid N" and the episode lines from its output, joins its bus as a zenoh
peer, subscribes to PREFIX/health/*, and every --sample-secs writes each service's VmRSS
(/proc/PID/status) and its health counters to samples.csv (long format: t_secs, service,
pid, metric, value). After MINUTES it sends SIGINT to `lfd run` and keeps listening until
it has exited, so that every service's last health (published when it stops) is counted.
"""

import argparse
import csv
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import cbor2
import zenoh

STARTED = re.compile(r"started (\S+) as `([^`]+)` pid (\d+)")
EPISODE = re.compile(r"^episode (\d+) \(seed (\d+)\): (\S+) .*; ticks (\d+),")


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_kb(pid):
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def cache_dir():
    for var, tail in (("LFD_CACHE_DIR", ()), ("XDG_CACHE_HOME", ("lfd", "pipeline")),
                      ("HOME", (".cache", "lfd", "pipeline"))):
        v = os.environ.get(var)
        if v:
            return os.path.join(v, *tail)
    return None


def learned_policy_cached(cache):
    """Whether `lfd run peg-in-hole` would start no learning stage: the three files exist and
    the model is not older than the demonstrations (pipeline.rs, ensure_stages)."""
    if cache is None:
        return False, "no cache directory (LFD_CACHE_DIR, XDG_CACHE_HOME, HOME unset)"
    files = [os.path.join(cache, n) for n in
             ("calibration.model", "peg_in_hole.dataset", "peg_in_hole.model")]
    missing = [f for f in files if not os.path.exists(f)]
    if missing:
        return False, f"not in the cache: {', '.join(missing)}"
    if os.path.getmtime(files[1]) > os.path.getmtime(files[2]):
        return False, f"{files[1]} is newer than {files[2]} (lfd run would train again)"
    return True, f"cached in {cache}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--bin-dir", required=True)
    ap.add_argument("--out", required=True, help="directory for run.log, samples.csv, logs/")
    ap.add_argument("--sample-secs", type=float, default=12.0)
    ap.add_argument("--policy", help="force a controller (default: the learned policy if "
                    "cached, else expert)")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)

    if args.policy:
        policy, why = args.policy, "--policy given"
    else:
        ok, why = learned_policy_cached(cache_dir())
        policy = None if ok else "expert"
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    prefix = f"soak{os.getpid()}"
    cmd = [os.path.join(args.bin_dir, "lfd"), "run", "peg-in-hole", "--episodes", "0",
           "--lockstep", "--listen", endpoint, "--key-prefix", prefix,
           "--bin-dir", args.bin_dir, "--log-dir", os.path.join(args.out, "logs")]
    if policy:
        cmd += ["--policy", policy]
    print(f"soak: controller {policy or 'learned policy (default combination)'} ({why})")
    print(f"soak: {' '.join(cmd)}")
    print(f"soak: {args.minutes:g} min, RSS every {args.sample_secs:g} s, output in {args.out}",
          flush=True)

    run_log = open(os.path.join(args.out, "run.log"), "w", encoding="utf-8")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            bufsize=1)
    pids = {"lfd-run": proc.pid}
    episodes = []  # (n, outcome, ticks)
    lock = threading.Lock()

    def read_output():
        for line in proc.stdout:
            run_log.write(line)
            run_log.flush()
            m = STARTED.search(line)
            if m:
                with lock:
                    pids[m.group(1)] = int(m.group(3))
            m = EPISODE.match(line.strip())
            if m:
                with lock:
                    episodes.append((int(m.group(1)), m.group(3), int(m.group(4))))
                print(f"soak: {line.strip()[:110]}", flush=True)
    reader = threading.Thread(target=read_output, daemon=True)
    reader.start()

    # Wait for the listener, then join the bus.
    deadline = time.monotonic() + 120
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                sys.exit(f"soak: lfd run did not listen on {endpoint} (see {run_log.name})")
            time.sleep(0.5)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    health = {}  # service -> last Health (dict)
    health_msgs = {}

    def on_health(sample):
        try:
            h = cbor2.loads(bytes(sample.payload.to_bytes()))
        except Exception as e:  # noqa: BLE001 - counted, not fatal
            print(f"soak: undecodable health on {sample.key_expr}: {e}", flush=True)
            return
        with lock:
            health[h["service"]] = h
            health_msgs[h["service"]] = health_msgs.get(h["service"], 0) + 1
    sub = session.declare_subscriber(f"{prefix}/health/*", on_health)

    samples = open(os.path.join(args.out, "samples.csv"), "w", newline="", encoding="utf-8")
    out = csv.writer(samples)
    out.writerow(["t_secs", "service", "pid", "metric", "value"])
    rss = {}  # service -> [(t, kb)]
    t0 = time.monotonic()
    end = t0 + args.minutes * 60

    def sample():
        t = round(time.monotonic() - t0, 1)
        with lock:
            known = dict(pids)
            hs = {k: dict(v) for k, v in health.items()}
        for name, pid in known.items():
            kb = rss_kb(pid)
            if kb is not None:
                rss.setdefault(name, []).append((t, kb))
                out.writerow([t, name, pid, "rss_kb", kb])
            h = hs.get(name)
            if h:
                for metric in ("received", "published", "rejected"):
                    out.writerow([t, name, pid, metric, h.get(metric, 0)])
                for metric, value in sorted(h.get("counters", {}).items()):
                    out.writerow([t, name, pid, metric, value])
        samples.flush()
        line = " ".join(f"{n}={kb[-1][1] / 1024:.0f}M" for n, kb in sorted(rss.items()) if kb)
        print(f"soak: t={t:6.0f} s  episodes {len(episodes)}  rss {line}", flush=True)

    next_sample = t0
    while time.monotonic() < end:
        if proc.poll() is not None:
            print(f"soak: lfd run exited early with {proc.returncode} (see {run_log.name})",
                  flush=True)
            break
        if time.monotonic() >= next_sample:
            sample()
            next_sample += args.sample_secs
        time.sleep(0.5)
    prestop = {}
    if proc.poll() is None:
        sample()
        with lock:
            prestop = {k: dict(v) for k, v in health.items()}
        stop_t = time.monotonic()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            print("soak: lfd run did not stop within 60 s of SIGINT; killing it", flush=True)
            proc.kill()
            proc.wait()
        print(f"soak: lfd run stopped in {time.monotonic() - stop_t:.1f} s with status "
              f"{proc.returncode}", flush=True)
    time.sleep(1.0)  # the last health messages
    reader.join(timeout=5)
    sub.undeclare()
    session.close()
    with lock:
        final = {k: dict(v) for k, v in health.items()}
    for name, h in final.items():
        out.writerow([round(time.monotonic() - t0, 1), name, pids.get(name, ""), "final_state",
                      h.get("state")])
    samples.close()
    report(args, rss, final, prestop, episodes, health_msgs)


def at(series, t):
    """The sample nearest to t seconds."""
    return min(series, key=lambda p: abs(p[0] - t))[1] if series else None


def report(args, rss, final, prestop, episodes, health_msgs):
    print()
    print("RSS (MiB)      start   1 min     end   growth/min after 1 min   samples")
    for name, s in sorted(rss.items()):
        start, one, last = s[0][1], at(s, 60), s[-1][1]
        span = (s[-1][0] - 60) / 60
        growth = f"{(last - one) / 1024 / span:+8.2f}" if span > 0.5 else "       -"
        print(f"{name:<12} {start / 1024:7.1f} {one / 1024:7.1f} {last / 1024:7.1f}   "
              f"{growth}                    {len(s):4d}")
    print()
    print("health (last)  state       received  published  rejected   health msgs")
    for name, h in sorted(final.items()):
        print(f"{name:<14} {h.get('state', '?'):<10} {h.get('received', 0):9d} "
              f"{h.get('published', 0):10d} {h.get('rejected', 0):9d}   {health_msgs.get(name, 0)}")
        if h.get("rejected"):
            print(f"  rejected by key: {h.get('rejected_by_key')}")
            for r in h.get("recent_rejections", [])[-3:]:
                print(f"  recent: {r.get('key')}: {r.get('reason')}")
    c = {name: h.get("counters", {}) for name, h in final.items()}
    ctrl_name = "policy" if "policy" in c else "expert"
    print()
    print("counters (last health)")
    for name in sorted(c):
        keep = {k: v for k, v in sorted(c[name].items()) if not k.startswith("matched")}
        print(f"  {name}: " + ", ".join(f"{k}={v:g}" for k, v in keep.items()))
    outcomes = {}
    for _, o, _ in episodes:
        outcomes[o] = outcomes.get(o, 0) + 1
    ep_ticks = sum(t for _, _, t in episodes)
    print(f"episodes: {len(episodes)} ended ({', '.join(f'{v} {k}' for k, v in outcomes.items())}),"
          f" {ep_ticks} ticks in them")

    def losses(hs):
        def g(service, k):
            return int(hs.get(service, {}).get("counters", {}).get(k, 0))
        seen = g("vision", "frames_tracked") + g("vision", "tracker_errors") + \
            g("vision", "frames_out_of_order")
        return [
            g("sim", "ticks") - g(ctrl_name, "commands"),
            g(ctrl_name, "commands") - g("sim", "commands_applied"),
            g("sim", "frames") - seen,
            g("sim", "lockstep_timeouts"),
            g("sim", "watchdog_holds"),
            sum(h.get("rejected", 0) for h in hs.values()),
        ]
    names = [
        f"sim steps (ticks) - commands by {ctrl_name}",
        f"commands by {ctrl_name} - commands applied by sim",
        "frames rendered by sim - frames handled by vision",
        "sim lockstep_timeouts",
        "sim watchdog_holds",
        "messages rejected (all services)",
    ]
    before = losses(prestop) if prestop else [None] * len(names)
    after = losses(final)
    print()
    print(f"lockstep losses{'':<48} before stop   at the end")
    for what, b, a in zip(names, before, after):
        print(f"  {what:<62} {'-' if b is None else b:>10} {a:>12}")
    print("  (before stop: the health snapshots of the last sample, taken at slightly different\n"
          "   instants, so a tick or two in flight may show; at the end: each service's last\n"
          "   health, published as it stopped. `ticks` counts the steps taken (a command or a\n"
          "   hold applied); each step follows a published state and its two frames. The state\n"
          "   published last, when the services were stopped, gets no command and no step: its\n"
          "   two frames show at the end as 2. That is the stop, not a loss.)")
    print(f"\nsamples: {os.path.join(args.out, 'samples.csv')}; lfd run output: "
          f"{os.path.join(args.out, 'run.log')}; service logs: {os.path.join(args.out, 'logs')}")


if __name__ == "__main__":
    main()
