//! What the Foxglove live view costs the control loop: `cargo bench -p lfd_tests --bench view`
//! (needs `cargo build --release --workspace --bins` first for `lfd` and the services it
//! starts, `lfd-view` among them, and `deploy/python-env.sh`'s interpreter for the Foxglove
//! client `tests/python/foxglove_client.py`; the script creates it once).
//!
//! Every row runs `lfd run peg-in-hole --policy expert --episodes N` (the simulator, the
//! tracker and the scripted controller as separate processes; episode seeds 1..N in every run,
//! so all runs have the same episodes) and measures, from its `episode ...: OUTCOME — ...;
//! ticks T, sim time S s, wall time W s` lines, the control rate Σticks / Σwall seconds (the
//! wall time of an episode includes its reset); per row the mean of that over the rounds, its
//! min and max, and the ratio of the means to the row's reference.
//!
//! - **a** `--lockstep`, no viewer: the reference of b, c, d and f;
//! - **b** `--lockstep --view`: `lfd-view` converting the bus, no Foxglove client connected
//!   (what is left is the zenoh subscription of every key and the decoding of the small
//!   messages: a channel nobody subscribes to is not encoded);
//! - **c** `--lockstep --view` with a client subscribed to every advertised topic and decoding
//!   everything it receives: `foxglove_client.py subscribe` on [`ALL_TOPICS`] (the 14 topics
//!   of peg-in-hole with the expert), started with `lfd run` and connecting as soon as the
//!   port answers, so that it is connected before the simulator starts; the camera frames
//!   missing between the images it received (gaps in their stamps) show whether it kept up
//!   (in lockstep each reset between two episodes skips one frame per camera: N - 1 per
//!   camera are no loss; and a lockstep run faster than `lfd-view --max-image-hz`, 60 images
//!   a second per camera, is thinned to it on purpose);
//! - **d** `--lockstep --view` with an `idle` client: subscribed to both cameras' images and
//!   never reading (the server's per-client backlog full from then on);
//! - **f** `--lockstep --view` with a client subscribed to every topic that reads every
//!   message off the socket and decodes none (`subscribe --no-decode`): a viewer on another
//!   machine, so the server's whole cost and none of a client's decoding;
//! - **e** `--realtime` (the deployment case, a 50 Hz target) without a viewer, and with
//!   `--view` and a decoding client as in c: the rate should stay at 50 ticks/s either way
//!   (a little below it from the resets in the wall time).
//!
//! The notes give, while the episodes ran (from the simulator coming alive to the summary
//! line), the CPU of `lfd-view` and of the client in % of one core (`/proc/PID/stat`); for a
//! decoding client the messages it decoded, the frames missing, the topics it had to subscribe
//! to again (below) and `lfd-view`'s own drop counters (`frames_replaced`, `dropped`) from the
//! last `/health/view` it decoded; in real time the ratio of simulated to wall time.
//!
//! The modes alternate within each round (and each round starts one mode later), so that the
//! machine's drift affects all alike. Each run has its own key prefix, log directory and view
//! port (a free one, from binding 127.0.0.1:0); `--restarts 0`, so a service that dies fails
//! the run instead of hiding in the figures. A run that fails (lfd's exit status, fewer
//! episode lines than episodes, a client that stops or never subscribes) panics with the tail
//! of its log.
//!
//! The client runs behind a small wrapper ([`CLIENT_WRAPPER`]) that imports it before the
//! port answers, and works around a race of the Foxglove SDK's server (0.30): it sends a
//! channel's `advertise` before it registers the channel for subscriptions, so a client that
//! subscribes at once on loopback can be answered `Unknown channel ID` and never get that
//! topic; the client subscribes again on that answer (counted in the notes) and the wrapper
//! lets the idle client wait 0.2 s before it subscribes (it reads no answers).
//!
//! `-- --episodes N` (default 4), `--rounds R` (default 3), `--rows LETTERS` (default
//! `abcdef`; b, c, d and f bring a, their reference). Targets are printed after the table: b,
//! c, d and f within 5 % of a, e at 50 ticks/s with and without the viewer; nothing is asserted
//! (the figures depend on the machine and its load).

use lfd_tests::{ChildProcess, bin_path, temp_dir, unique_prefix};
use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The Foxglove topics `lfd-view` advertises in a peg-in-hole run with the expert (no
/// `/policy`: lfd-expert publishes no policy output).
const ALL_TOPICS: &[&str] = &[
    "/camera/cam1/image",
    "/camera/cam1/annotations",
    "/camera/cam2/image",
    "/camera/cam2/annotations",
    "/tf",
    "/scene",
    "/pixel_state",
    "/robot/state",
    "/episode",
    "/health/expert",
    "/health/lfd-run",
    "/health/sim",
    "/health/view",
    "/health/vision",
];
const IMAGE_TOPICS: &[&str] = &["/camera/cam1/image", "/camera/cam2/image"];

/// The real-time target rate (ticks per second).
const TARGET_HZ: f64 = 50.0;
/// How far below the reference a row may be (fraction).
const TOLERANCE: f64 = 0.05;
/// `--episode-timeout-secs` of every run (an episode takes 1-4 s).
const EPISODE_TIMEOUT_SECS: u64 = 120;
/// How long the decoding client may take to subscribe to every topic after `lfd run` started.
const SUBSCRIBE_TIMEOUT: Duration = Duration::from_secs(60);
/// The start of `lfd run`'s summary line, after the last episode.
const SUMMARY: &str = "lfd run peg-in-hole:";
/// How often a run's output is looked at.
const POLL: Duration = Duration::from_millis(50);

/// Runs `foxglove_client.main(ARGS)` (argv: the client's directory, the port, then the
/// client's own arguments) once 127.0.0.1:PORT accepts a connection, the client imported
/// before (so it connects a few milliseconds after the server listens); the client itself
/// subscribes again after the SDK's advertise/subscribe race (see the module doc) and says
/// `resubscribed: TOPIC` on stderr; the wrapper says, for `subscribe`, `unlisted: TOPIC` for an
/// advertised topic not in `--topics`.
const CLIENT_WRAPPER: &str = r#"
import asyncio, socket, sys, time
sys.path.insert(0, sys.argv[1])
import foxglove_client as fc
port, argv = int(sys.argv[2]), sys.argv[3:]
idle = "idle" in argv
listed = set(fc.split_topics(argv[argv.index("--topics") + 1])) if "--topics" in argv else set()
_recv, _subscribe = fc.FoxgloveClient.recv, fc.FoxgloveClient.subscribe

async def recv(self, timeout=None):
    ev = await _recv(self, timeout)
    if ev[0] == "advertise" and not idle:
        for ch in ev[1]:
            if ch.topic not in listed:
                print(f"unlisted: {ch.topic}", file=sys.stderr, flush=True)
    return ev

async def subscribe(self, channels):
    if idle:
        await asyncio.sleep(0.2)
    return await _subscribe(self, channels)

fc.FoxgloveClient.recv, fc.FoxgloveClient.subscribe = recv, subscribe
while True:
    try:
        socket.create_connection(("127.0.0.1", port), 0.5).close()
        break
    except OSError:
        time.sleep(0.01)
sys.exit(fc.main(argv))
"#;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Clock {
    Lockstep,
    Realtime,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Viewer {
    /// No `--view`.
    Off,
    /// `--view`, no client.
    NoClient,
    /// `--view`, a client decoding every topic.
    Decoding,
    /// `--view`, a client subscribed to the images that never reads.
    Idle,
    /// `--view`, a client reading every topic's messages off the socket, decoding none (a
    /// viewer on another machine: the server's whole cost, none of the client's decoding).
    Reading,
}

#[derive(Debug, Clone, Copy)]
struct Mode {
    /// The row's letter.
    row: char,
    /// A short name (key prefixes, log directories).
    key: &'static str,
    label: &'static str,
    clock: Clock,
    viewer: Viewer,
}

const MODES: &[Mode] = &[
    Mode {
        row: 'a',
        key: "a",
        label: "a. lockstep, no viewer",
        clock: Clock::Lockstep,
        viewer: Viewer::Off,
    },
    Mode {
        row: 'b',
        key: "b",
        label: "b. lockstep, --view, no client",
        clock: Clock::Lockstep,
        viewer: Viewer::NoClient,
    },
    Mode {
        row: 'c',
        key: "c",
        label: "c. lockstep, --view, client decoding all topics",
        clock: Clock::Lockstep,
        viewer: Viewer::Decoding,
    },
    Mode {
        row: 'd',
        key: "d",
        label: "d. lockstep, --view, idle client (reads nothing)",
        clock: Clock::Lockstep,
        viewer: Viewer::Idle,
    },
    Mode {
        row: 'f',
        key: "f",
        label: "f. lockstep, --view, client reading all, decoding none",
        clock: Clock::Lockstep,
        viewer: Viewer::Reading,
    },
    Mode {
        row: 'e',
        key: "e0",
        label: "e. realtime, no viewer",
        clock: Clock::Realtime,
        viewer: Viewer::Off,
    },
    Mode {
        row: 'e',
        key: "e1",
        label: "e. realtime, --view, client decoding all topics",
        clock: Clock::Realtime,
        viewer: Viewer::Decoding,
    },
];

/// One `episode ...` line of `lfd run`.
#[derive(Debug, Clone)]
struct Episode {
    outcome: String,
    ticks: u64,
    sim_secs: f64,
    wall_secs: f64,
}

/// What a Foxglove client did in a run.
#[derive(Debug, Default, Clone)]
struct ClientReport {
    /// Messages decoded per topic (the decoding client).
    messages: BTreeMap<String, u64>,
    /// Topics subscribed again after the SDK's `Unknown channel ID`.
    resubscribed: Vec<String>,
    /// Advertised topics not in [`ALL_TOPICS`] (not decoded).
    unlisted: Vec<String>,
    /// `lfd-view`'s last health counters as the client decoded them (`frames_replaced`,
    /// `dropped`, ...).
    view_counters: BTreeMap<String, f64>,
    /// Whether `ready: connected` came before `lfd run` said `sim is alive`.
    connected_before_sim: bool,
    /// Camera frames missing between the first and the last image received ([`missed_frames`]).
    missed_frames: u64,
    /// Seconds from `lfd run`'s start to `ready: subscribed`.
    subscribed_after_secs: Option<f64>,
}

#[derive(Debug, Clone)]
struct RunResult {
    episodes: Vec<Episode>,
    client: Option<ClientReport>,
    /// `lfd run`'s summary line.
    summary: String,
    /// CPU of lfd-view and of the client while the episodes ran (% of one core).
    view_cpu: Option<f64>,
    client_cpu: Option<f64>,
}

/// When, and the CPU seconds of lfd-view and of the client then.
type Snapshot = (Instant, Option<f64>, Option<f64>);

impl RunResult {
    fn ticks(&self) -> u64 {
        self.episodes.iter().map(|e| e.ticks).sum()
    }
    fn wall_secs(&self) -> f64 {
        self.episodes.iter().map(|e| e.wall_secs).sum()
    }
    fn sim_secs(&self) -> f64 {
        self.episodes.iter().map(|e| e.sim_secs).sum()
    }
    fn rate(&self) -> f64 {
        self.ticks() as f64 / self.wall_secs().max(1e-9)
    }
}

/// The command-line options after `--`.
#[derive(Debug)]
struct Options {
    episodes: u64,
    rounds: usize,
    rows: String,
}

fn options() -> Options {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| {
        args.iter().position(|a| a == flag).map(|i| {
            args.get(i + 1)
                .unwrap_or_else(|| panic!("{flag} needs a value"))
                .clone()
        })
    };
    let number = |flag: &str, default: u64| {
        value(flag).map_or(default, |v| {
            v.parse()
                .unwrap_or_else(|_| panic!("{flag} {v}: give a whole number"))
        })
    };
    let episodes = number("--episodes", 4);
    let rounds = number("--rounds", 3) as usize;
    assert!(
        episodes >= 1 && rounds >= 1,
        "--episodes and --rounds must be at least 1"
    );
    let mut rows = value("--rows").unwrap_or_else(|| "abcdef".into());
    if let Some(bad) = rows.chars().find(|c| !"abcdef".contains(*c)) {
        panic!("--rows {rows}: `{bad}` is not a row (a, b, c, d, e, f)");
    }
    if rows.contains(['b', 'c', 'd', 'f']) && !rows.contains('a') {
        rows.push('a');
    }
    Options {
        episodes,
        rounds,
        rows,
    }
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let opts = options();
    let modes: Vec<Mode> = MODES
        .iter()
        .filter(|m| opts.rows.contains(m.row))
        .copied()
        .collect();
    let python = modes
        .iter()
        .any(|m| matches!(m.viewer, Viewer::Decoding | Viewer::Idle | Viewer::Reading))
        .then(python_env);
    let lfd = bin_path("lfd");
    let load_before = load_average();

    let mut results: BTreeMap<&'static str, Vec<RunResult>> = BTreeMap::new();
    for round in 0..opts.rounds {
        let mut order = modes.clone();
        let shift = round % order.len();
        order.rotate_left(shift);
        for mode in &order {
            let r = run_once(&lfd, mode, opts.episodes, round, python.as_deref());
            eprintln!(
                "round {}/{}: {}: {:.1} ticks/s ({} ticks in {:.2} s; {})",
                round + 1,
                opts.rounds,
                mode.label,
                r.rate(),
                r.ticks(),
                r.wall_secs(),
                outcomes(std::slice::from_ref(&r))
            );
            results.entry(mode.key).or_default().push(r);
        }
    }
    let load_after = load_average();
    report(&opts, &modes, &results, &load_before, &load_after);
}

/// The interpreter of `deploy/python-env.sh` (which creates the environment once).
fn python_env() -> PathBuf {
    PathBuf::from(lfd_tests::interop_python())
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

/// The last `n` lines of `text`.
fn tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// A Foxglove client process (stdout and stderr in their own files); killed on drop.
#[derive(Debug)]
struct Client {
    child: Child,
    out: PathBuf,
    err: PathBuf,
}

impl Client {
    fn start(python: &Path, port: u16, viewer: Viewer, dir: &Path) -> Client {
        let scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("python");
        let url = format!("ws://127.0.0.1:{port}");
        let mut args: Vec<String> = vec![
            "-c".into(),
            CLIENT_WRAPPER.into(),
            scripts.to_str().expect("a UTF-8 path").into(),
            port.to_string(),
            "--url".into(),
            url,
            "--timeout".into(),
            "36000".into(),
        ];
        match viewer {
            Viewer::Decoding => args.extend([
                "subscribe".into(),
                "--topics".into(),
                ALL_TOPICS.join(","),
                "--count".into(),
                "1000000000".into(),
            ]),
            Viewer::Reading => args.extend([
                "subscribe".into(),
                "--topics".into(),
                ALL_TOPICS.join(","),
                "--count".into(),
                "1000000000".into(),
                "--no-decode".into(),
            ]),
            Viewer::Idle => args.extend([
                "idle".into(),
                "--secs".into(),
                "36000".into(),
                "--topics".into(),
                IMAGE_TOPICS.join(","),
            ]),
            Viewer::Off | Viewer::NoClient => unreachable!("no client in this mode"),
        }
        let (out, err) = (dir.join("client.out"), dir.join("client.err"));
        let child = Command::new(python)
            .args(&args)
            .stdin(Stdio::null())
            .stdout(File::create(&out).expect("the client's stdout file"))
            .stderr(File::create(&err).expect("the client's stderr file"))
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", python.display()));
        Client { child, out, err }
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.err).unwrap_or_default()
    }

    fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    fn stop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Runs `lfd run` once in `mode` (with its client) to its end; panics with the log tails when
/// it fails.
fn run_once(
    lfd: &Path,
    mode: &Mode,
    episodes: u64,
    round: usize,
    python: Option<&Path>,
) -> RunResult {
    let name = format!("bench_view_{}_{round}", mode.key);
    let prefix = unique_prefix(&name);
    let dir = temp_dir(&name);
    let port = lfd_tests::free_tcp_port();
    let mut args: Vec<String> = [
        "run",
        "peg-in-hole",
        "--policy",
        "expert",
        "--episodes",
        &episodes.to_string(),
        match mode.clock {
            Clock::Lockstep => "--lockstep",
            Clock::Realtime => "--realtime",
        },
        "--key-prefix",
        &prefix,
        "--log-dir",
        dir.to_str().expect("a UTF-8 path"),
        "--restarts",
        "0",
        "--episode-timeout-secs",
        &EPISODE_TIMEOUT_SECS.to_string(),
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    if mode.viewer != Viewer::Off {
        args.extend(["--view".into(), "--view-port".into(), port.to_string()]);
    }
    let started = Instant::now();
    let mut run = ChildProcess::spawn("lfd run", lfd.to_str().expect("a UTF-8 path"), &args);
    let mut client = match mode.viewer {
        Viewer::Decoding | Viewer::Idle | Viewer::Reading => Some(Client::start(
            python.expect("the python environment"),
            port,
            mode.viewer,
            &dir,
        )),
        Viewer::Off | Viewer::NoClient => None,
    };
    let mut report = client.as_ref().map(|_| ClientReport::default());
    let ctx = format!("{}, round {}", mode.label, round + 1);
    let fail = |what: &str, run: &ChildProcess, client: Option<&Client>| {
        fail(&ctx, &dir, what, run, client)
    };

    let deadline = started + Duration::from_secs(60 + episodes * (EPISODE_TIMEOUT_SECS + 30));
    let mut sim_alive = false;
    let mut view_pid = None;
    // (when, CPU seconds of lfd-view, of the client) when the simulator came alive, and at the
    // last look before the summary line.
    let (mut first, mut last) = (None, None);
    while run.is_running() {
        if Instant::now() > deadline {
            run.signal("TERM");
            let _ = run.wait_timeout(Duration::from_secs(15));
            fail("lfd run did not finish in time", &run, client.as_ref());
        }
        let log = run.log();
        if view_pid.is_none() {
            view_pid = started_pid(&log, "lfd-view");
        }
        let was_alive = sim_alive;
        sim_alive |= log.contains("sim is alive");
        if sim_alive && !log.contains(SUMMARY) {
            let client_pid = client.as_ref().map(|c| c.child.id());
            let snapshot = (
                Instant::now(),
                view_pid.map(cpu_secs),
                client_pid.map(cpu_secs),
            );
            first.get_or_insert(snapshot);
            last = Some(snapshot);
        }
        if let (Some(c), Some(rep)) = (client.as_mut(), report.as_mut()) {
            let err = c.stderr();
            if !was_alive {
                rep.connected_before_sim |= !sim_alive && err.contains("ready: connected");
            }
            if rep.subscribed_after_secs.is_none() && err.contains("ready: subscribed") {
                rep.subscribed_after_secs = Some(started.elapsed().as_secs_f64());
            }
            if rep.subscribed_after_secs.is_none() && started.elapsed() > SUBSCRIBE_TIMEOUT {
                run.signal("TERM");
                let _ = run.wait_timeout(Duration::from_secs(15));
                fail(
                    &format!("the client did not subscribe within {SUBSCRIBE_TIMEOUT:?}"),
                    &run,
                    Some(&*c),
                );
            }
            // The decoding client ends when lfd-view stops, after lfd run's summary line.
            if !c.is_running() && run.is_running() && !log.contains(SUMMARY) {
                run.signal("TERM");
                let _ = run.wait_timeout(Duration::from_secs(15));
                fail(
                    "the Foxglove client stopped before the episodes ended",
                    &run,
                    Some(&*c),
                );
            }
        }
        std::thread::sleep(POLL);
    }
    let status = run.wait_timeout(Duration::from_secs(5));
    let log = run.log();
    if !status.is_some_and(|s| s.success()) {
        fail(
            &format!("lfd run failed ({status:?})"),
            &run,
            client.as_ref(),
        );
    }
    let found: Vec<Episode> = log.lines().filter_map(parse_episode).collect();
    if found.len() as u64 != episodes {
        fail(
            &format!("{} episode lines for {episodes} episodes", found.len()),
            &run,
            client.as_ref(),
        );
    }
    if let (Some(c), Some(rep)) = (client.as_mut(), report.as_mut()) {
        if rep.subscribed_after_secs.is_none() {
            fail("the client never said `ready: subscribed`", &run, Some(&*c));
        }
        // The decoding client ends when the server closes; the idle one is stopped here.
        let _ = poll_exit(c, Duration::from_secs(2));
        c.stop();
        let err = c.stderr();
        let unexpected: Vec<&str> = err
            .lines()
            .filter(|l| l.starts_with("error:") && !l.contains("server closed the connection"))
            .collect();
        if !unexpected.is_empty() {
            fail("the client reported an error", &run, Some(&*c));
        }
        for line in err.lines() {
            if let Some(t) = line.strip_prefix("resubscribed: ") {
                rep.resubscribed.push(t.to_owned());
            }
            if let Some(t) = line.strip_prefix("unlisted: ")
                && !rep.unlisted.iter().any(|u| u == t)
            {
                rep.unlisted.push(t.to_owned());
            }
        }
        read_client_output(&c.out, rep);
    }
    let summary = log
        .lines()
        .find(|l| l.starts_with(SUMMARY))
        .unwrap_or_default()
        .to_owned();
    drop(client);
    drop(run);
    let _ = std::fs::remove_dir_all(&dir);
    let cpu = |pick: fn(&Snapshot) -> Option<f64>| -> Option<f64> {
        let (a, b) = (first?, last?);
        let secs = b.0.duration_since(a.0).as_secs_f64();
        (secs > 0.5).then_some(100.0 * (pick(&b)? - pick(&a)?) / secs)
    };
    RunResult {
        episodes: found,
        client: report,
        summary,
        view_cpu: cpu(|s| s.1),
        client_cpu: cpu(|s| s.2),
    }
}

/// Panics with what failed and the tails of `lfd run`'s output and of the client's stderr.
fn fail(ctx: &str, dir: &Path, what: &str, run: &ChildProcess, client: Option<&Client>) -> ! {
    let client_log = client.map_or(String::new(), |c| {
        format!(
            "\n---- client stderr (tail) ----\n{}",
            tail(&c.stderr(), 20)
        )
    });
    panic!(
        "{ctx}: {what}\n---- lfd run (tail; service logs in {}) ----\n{}{client_log}",
        dir.display(),
        tail(&run.log(), 40)
    );
}

/// The pid of `bin` from `lfd run`'s line `started NAME as `BIN` pid N (log ...)`.
fn started_pid(log: &str, bin: &str) -> Option<u32> {
    let marker = format!("as `{bin}` pid ");
    let line = log.lines().find(|l| l.contains(&marker))?;
    let rest = &line[line.find(&marker)? + marker.len()..];
    rest.split_whitespace().next()?.parse().ok()
}

fn cpu_secs(pid: u32) -> f64 {
    lfd_tests::process_cpu_secs(pid)
}

fn poll_exit(c: &mut Client, timeout: Duration) -> bool {
    let deadline = Instant::now() + timeout;
    while c.is_running() {
        if Instant::now() > deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    true
}

/// The decoding client's JSON lines: messages per topic and lfd-view's last health counters.
fn read_client_output(out: &Path, rep: &mut ClientReport) {
    let text = std::fs::read_to_string(out).unwrap_or_default();
    let mut stamps: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for line in text.lines().filter(|l| l.starts_with('{')) {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if v["event"] != "message" {
            continue;
        }
        let Some(topic) = v["topic"].as_str() else {
            continue;
        };
        *rep.messages.entry(topic.to_owned()).or_default() += 1;
        if IMAGE_TOPICS.contains(&topic)
            && let Some(stamp) = v["stamp_ns"].as_u64()
        {
            stamps.entry(topic.to_owned()).or_default().push(stamp);
        }
        if topic == "/health/view"
            && let Some(counters) = v["message"]["counters"].as_object()
        {
            rep.view_counters = counters
                .iter()
                .filter_map(|(k, v)| Some((k.clone(), v.as_f64()?)))
                .collect();
        }
    }
    rep.missed_frames = stamps.values().map(|s| missed_frames(s)).sum();
}

/// Frames of a camera not received between its first and its last received one: the gaps
/// between consecutive stamps, in camera periods (the most common gap) minus one.
fn missed_frames(stamps: &[u64]) -> u64 {
    let gaps: Vec<u64> = stamps
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .collect();
    let mut count: BTreeMap<u64, usize> = BTreeMap::new();
    for g in &gaps {
        *count.entry(*g).or_default() += 1;
    }
    let Some((&period, _)) = count.iter().max_by_key(|(_, n)| **n) else {
        return 0;
    };
    gaps.iter()
        .map(|g| ((*g as f64 / period.max(1) as f64).round() as u64).saturating_sub(1))
        .sum()
}

/// `episode 1 (seed 1): Success — inserted without a touch; ticks 123, sim time 2.46 s, wall
/// time 1.21 s; metrics: ...` (not the status lines `episode 1/4 (seed 1)  tick 51  | ...`).
fn parse_episode(line: &str) -> Option<Episode> {
    let rest = line.strip_prefix("episode ")?;
    let (_, after) = rest.split_once("): ")?;
    let (outcome, _) = after.split_once(" — ")?;
    let at = |label: &str| -> Option<f64> {
        let i = after.rfind(label)? + label.len();
        after[i..].split([',', ' ', ';']).next()?.parse().ok()
    };
    Some(Episode {
        outcome: outcome.to_owned(),
        ticks: at("; ticks ")? as u64,
        sim_secs: at(", sim time ")?,
        wall_secs: at(", wall time ")?,
    })
}

/// "8 Success" or "7 Success, 1 Timeout" over the runs' episodes.
fn outcomes(runs: &[RunResult]) -> String {
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    for e in runs.iter().flat_map(|r| &r.episodes) {
        *counts.entry(e.outcome.as_str()).or_default() += 1;
    }
    counts
        .iter()
        .map(|(k, v)| format!("{v} {k}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Mean, min and max of the runs' rates.
fn rates(runs: &[RunResult]) -> (f64, f64, f64) {
    let r: Vec<f64> = runs.iter().map(RunResult::rate).collect();
    let mean = r.iter().sum::<f64>() / r.len().max(1) as f64;
    let min = r.iter().copied().fold(f64::INFINITY, f64::min);
    let max = r.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (mean, min, max)
}

/// The notes of a row: the clients' figures summed over its runs.
fn notes(mode: &Mode, runs: &[RunResult]) -> String {
    let mut notes = Vec::new();
    if mode.clock == Clock::Realtime {
        let sim: f64 = runs.iter().map(RunResult::sim_secs).sum();
        let wall: f64 = runs.iter().map(RunResult::wall_secs).sum();
        notes.push(format!("sim/wall {:.3}", sim / wall.max(1e-9)));
    }
    let clients: Vec<&ClientReport> = runs.iter().filter_map(|r| r.client.as_ref()).collect();
    if !clients.is_empty() {
        let late = clients.iter().filter(|c| !c.connected_before_sim).count();
        if late > 0 {
            notes.push(format!(
                "client connected after `sim is alive` in {late} of {} runs",
                clients.len()
            ));
        }
        let subscribed: Vec<f64> = clients
            .iter()
            .filter_map(|c| c.subscribed_after_secs)
            .collect();
        let worst = subscribed.iter().copied().fold(0.0, f64::max);
        notes.push(format!("subscribed <= {worst:.1} s after start"));
    }
    let mean_of = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let view_cpu = mean_of(runs.iter().filter_map(|r| r.view_cpu).collect());
    let client_cpu = mean_of(runs.iter().filter_map(|r| r.client_cpu).collect());
    if view_cpu.is_some() || client_cpu.is_some() {
        let show = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.0} %"));
        notes.push(format!(
            "CPU view {}, client {}",
            show(view_cpu),
            show(client_cpu)
        ));
    }
    if mode.viewer == Viewer::Decoding {
        let images: u64 = clients
            .iter()
            .map(|c| {
                IMAGE_TOPICS
                    .iter()
                    .map(|t| c.messages.get(*t).copied().unwrap_or(0))
                    .sum::<u64>()
            })
            .sum();
        let missed: u64 = clients.iter().map(|c| c.missed_frames).sum();
        let all: u64 = clients.iter().flat_map(|c| c.messages.values()).sum();
        notes.push(format!(
            "client decoded {all} msgs, {images} images, {missed} frames missing between them"
        ));
        let missing: Vec<&str> = ALL_TOPICS
            .iter()
            .copied()
            .filter(|t| clients.iter().any(|c| !c.messages.contains_key(*t)))
            .collect();
        if !missing.is_empty() {
            notes.push(format!("no message on {} in some run", missing.join(", ")));
        }
        let resub: Vec<String> = clients
            .iter()
            .flat_map(|c| c.resubscribed.clone())
            .collect();
        if !resub.is_empty() {
            notes.push(format!(
                "resubscribed after `Unknown channel ID` {}x ({})",
                resub.len(),
                resub.join(", ")
            ));
        }
        let mut unlisted: Vec<String> = clients.iter().flat_map(|c| c.unlisted.clone()).collect();
        unlisted.dedup();
        if !unlisted.is_empty() {
            notes.push(format!("advertised, not decoded: {}", unlisted.join(", ")));
        }
        let counter = |k: &str| -> f64 {
            clients
                .iter()
                .map(|c| c.view_counters.get(k).copied().unwrap_or(0.0))
                .sum()
        };
        notes.push(format!(
            "view frames_replaced {}, dropped {}",
            counter("frames_replaced"),
            counter("dropped")
        ));
    }
    let restarted: Vec<&str> = runs
        .iter()
        .map(|r| r.summary.as_str())
        .filter(|s| s.contains("restarted"))
        .collect();
    if !restarted.is_empty() {
        notes.push(restarted.join("; "));
    }
    notes.join("; ")
}

fn report(
    opts: &Options,
    modes: &[Mode],
    results: &BTreeMap<&'static str, Vec<RunResult>>,
    load_before: &str,
    load_after: &str,
) {
    struct Line {
        row: String,
        figures: [String; 4],
        ratio: String,
        episodes: String,
        notes: String,
    }
    let mean_of = |key: &str| results.get(key).map(|r| rates(r).0);
    let reference = |mode: &Mode| match mode.row {
        'e' => ("e0", "e no viewer"),
        _ => ("a", "a"),
    };
    let mut lines = Vec::new();
    for mode in modes {
        let runs = &results[mode.key];
        let (mean, min, max) = rates(runs);
        let (ref_key, ref_name) = reference(mode);
        let ratio = if ref_key == mode.key {
            "reference".to_owned()
        } else {
            mean_of(ref_key).map_or("-".into(), |r| format!("{:.3} x {ref_name}", mean / r))
        };
        lines.push(Line {
            row: mode.label.to_owned(),
            figures: [
                format!("{mean:.1}"),
                format!("{min:.1}"),
                format!("{max:.1}"),
                format!("{}", runs.len()),
            ],
            ratio,
            episodes: outcomes(runs),
            notes: notes(mode, runs),
        });
    }

    println!();
    println!(
        "view benchmark: lfd run peg-in-hole --policy expert, {} episodes per run (seeds 1..{}), \
         {} rounds; {} cores; load average {load_before} before, {load_after} after",
        opts.episodes,
        opts.episodes,
        opts.rounds,
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    let heads = ["ticks/s mean", "min", "max", "runs"];
    let w = lines.iter().map(|l| l.row.len()).max().unwrap_or(0).max(3);
    let fw: Vec<usize> = (0..4)
        .map(|i| {
            lines
                .iter()
                .map(|l| l.figures[i].len())
                .max()
                .unwrap_or(0)
                .max(heads[i].len())
        })
        .collect();
    let rw = lines
        .iter()
        .map(|l| l.ratio.len())
        .max()
        .unwrap_or(0)
        .max(5);
    let ew = lines
        .iter()
        .map(|l| l.episodes.len())
        .max()
        .unwrap_or(0)
        .max(8);
    println!(
        "| {:w$} | {:>f0$} | {:>f1$} | {:>f2$} | {:>f3$} | {:rw$} | {:ew$} | notes",
        "row",
        heads[0],
        heads[1],
        heads[2],
        heads[3],
        "ratio",
        "episodes",
        f0 = fw[0],
        f1 = fw[1],
        f2 = fw[2],
        f3 = fw[3],
    );
    println!(
        "|-{}-|-{}-|-{}-|-{}-|-{}-|-{}-|-{}-|------",
        "-".repeat(w),
        "-".repeat(fw[0]),
        "-".repeat(fw[1]),
        "-".repeat(fw[2]),
        "-".repeat(fw[3]),
        "-".repeat(rw),
        "-".repeat(ew)
    );
    for l in &lines {
        println!(
            "| {:w$} | {:>f0$} | {:>f1$} | {:>f2$} | {:>f3$} | {:rw$} | {:ew$} | {}",
            l.row,
            l.figures[0],
            l.figures[1],
            l.figures[2],
            l.figures[3],
            l.ratio,
            l.episodes,
            l.notes,
            f0 = fw[0],
            f1 = fw[1],
            f2 = fw[2],
            f3 = fw[3],
        );
    }
    println!(
        "(ticks/s: Σticks / Σwall seconds of a run's episodes, resets included; mean, min and \
         max over the rounds; ratio: of the means)"
    );

    println!();
    let verdict = |ok: bool| if ok { "met" } else { "missed" };
    for mode in modes {
        let mean = rates(&results[mode.key]).0;
        match mode.key {
            "a" => println!("a: the reference of b, c, d and f ({mean:.1} ticks/s)"),
            "b" | "c" | "d" | "f" => {
                let a = mean_of("a").expect("row a runs with b, c, d and f");
                let ratio = mean / a;
                println!(
                    "{} within {:.0} % of a: {ratio:.3} x ({mean:.1} vs {a:.1} ticks/s): {}",
                    mode.key,
                    100.0 * TOLERANCE,
                    verdict(ratio >= 1.0 - TOLERANCE)
                );
            }
            "e1" => {
                let off = mean_of("e0").expect("e's two halves run together");
                let floor = (1.0 - TOLERANCE) * TARGET_HZ;
                println!(
                    "e at {TARGET_HZ:.0} ticks/s either way (>= {floor:.1}): no viewer {off:.1} \
                     ({}), with a decoding client {mean:.1} ({}); {:.3} x the no-viewer half \
                     (within {:.0} %: {})",
                    verdict(off >= floor),
                    verdict(mean >= floor),
                    mean / off,
                    100.0 * TOLERANCE,
                    verdict(mean / off >= 1.0 - TOLERANCE)
                );
            }
            _ => {}
        }
    }
}
