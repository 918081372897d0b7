//! The distributed pipeline's latencies and rates, every row in one run:
//! `cargo bench -p lfd_tests --bench pipeline` (needs `cargo build --release --workspace --bins`
//! first for `lfd-sim`, and `lfd-vision` for row c).
//!
//! - **a** raw zenoh round trip between two processes on loopback: this bench and a copy of
//!   itself started with the role `echo` (a 90-byte CBOR `RobotCommand`; ping with the state's
//!   QoS, pong with the command's), p50 and p99 over [`ROUND_TRIPS`];
//! - **b** robot state -> command -> next state: this process is a trivial controller answering
//!   every `RobotState` with a hold naming its tick, against `lfd-sim --scene obstacle
//!   --lockstep`; the interval between consecutive states as the controller sees them over
//!   [`CONTROL_TICKS`], and the same minus the physics time of one control period (measured
//!   here in-process: `PandaSim::step(0.02)` holding, on the obstacle scene), and minus the
//!   simulator's whole work of a tick without the transport (physics, episode judge, read-outs,
//!   conversion and encoding of the tick's three messages, also in-process); target: the
//!   interval minus the physics within 1.3 x the round trip of row a;
//! - **c** frame pair -> pixel state through `lfd-vision`: a synthetic 320x240 RGB frame pair
//!   (a red and a blue disc) published on `camera/cam1/frame` and `camera/cam2/frame`, timed
//!   until the pixel state stamped like the pair with both cameras measured at that stamp
//!   arrives; skipped when `target/release/lfd-vision` is not built;
//! - **d** lockstep peg-in-hole ticks per second with both cameras rendered (`lfd-sim --scene
//!   peg-in-hole --lockstep`, this process answering hold), beside the render time of the two
//!   cameras alone (`RenderThread` on the peg-in-hole scene at 320x240, in this process, as
//!   many renders as ticks, half before and half after the lockstep run);
//! - **e** the render floor: both cameras at 320x240 per tick on the same 720 ticks of four
//!   scripted peg-in-hole approaches (the tip above the hole, then 1.5 cm into it), with the
//!   scenes' [`RenderQuality::DEFAULT`] and with MuJoCo's defaults ([`RenderQuality::MUJOCO`],
//!   4x multisampling, the scenes' quality before 2026-12-24), and the default tracker's error
//!   against the projected truth on those frames (the peg only while it is wholly above the
//!   rim).
//!
//! - **f** a 320x240 RGB frame (230 kB and an 8-byte sequence number) published by this process
//!   and acknowledged from the subscriber's callback of a copy of it (role `frame_sink`), one
//!   frame at a time, [`FRAME_HOPS`] per mode: both sessions with shared memory off (loopback
//!   TCP), then on (`lfd_bus::SharedMemory::On`; the sink reports whether each payload came
//!   through shared memory); the time from before the `put` to the callback, on the system
//!   clock both processes read.
//!
//! - **g** the control hop through a router, plain TCP against TLS: this process as the `robot`
//!   of the secure profile (`deploy/make-credentials.sh`) publishes a `RobotState` and waits
//!   for the `RobotCommand` that a copy of it (role `controller_echo`, the `controller`)
//!   answers it with, through `lfd router`; two routers with the same user/password login and
//!   access-control rules, one on `tcp/` and one on `tls/` with mutual authentication, each
//!   with its own robot and controller sessions, measured alternately in blocks of 100 round
//!   trips ([`CONTROL_TICKS`] each); p50, p95 and p99 of each, and the ratio.
//!
//! `-- --rows LETTERS` runs only those rows (b also runs a, its reference).
//!
//! Targets are printed next to the figures; nothing is asserted (timings depend on the
//! machine and its load).

use lfd_bus::SharedMemory;
use lfd_msg::camera::Frame;
use lfd_msg::robot::{RobotCommand, RobotState};
use lfd_msg::sim::SimClock;
use lfd_msg::topics;
use lfd_msg::vision::{PixelState, PixelStatus};
use lfd_msg::{ClockKind, Header};
use lfd_sim::episode::Judge;
use lfd_tests::{ChildProcess, Endpoints, TestBus, bin_dir, make_credentials, temp_dir};
use robot_sim::camera::CameraModel;
use robot_sim::panda::{Command, PandaSim};
use robot_sim::render::{RenderThread, StateSnapshot};
use robot_sim::scenes::{RenderQuality, Scene, site_id};
use robot_sim::wire::{self as convert, TickFlags};
use std::time::{Duration, Instant};
use vision::{Tracker, TrackerConfig};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// Round trips of row a (after [`WARMUP`]).
const ROUND_TRIPS: usize = 2000;
/// Control ticks of row b (after [`WARMUP`]).
const CONTROL_TICKS: usize = 1000;
/// Frame pairs of row c (after [`WARMUP`]).
const FRAME_PAIRS: usize = 300;
/// Ticks of row d (after [`WARMUP`]) and renders of its reference.
const RENDER_TICKS: usize = 300;
/// Untimed iterations before each measurement.
const WARMUP: usize = 20;
/// The simulator's default control period (seconds).
const CONTROL_PERIOD_SECS: f64 = 0.02;
const WAIT: Duration = Duration::from_secs(60);

type Sub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    // `cargo bench` passes `--bench`; a role is the first argument that is not a flag.
    if let Some(i) = args.iter().position(|a| a == "echo") {
        echo(&args[i + 1], &args[i + 2]);
        return;
    }
    if let Some(i) = args.iter().position(|a| a == "frame_sink") {
        frame_sink(&args[i + 1], &args[i + 2], &args[i + 3]);
        return;
    }
    if let Some(i) = args.iter().position(|a| a == "controller_echo") {
        controller_echo(&args[i + 1], &args[i + 2]);
        return;
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a tokio runtime");
    // `--rows LETTERS` (e.g. `--rows de`): only those rows (b brings a, its reference).
    let rows = args
        .iter()
        .position(|a| a == "--rows")
        .and_then(|i| args.get(i + 1))
        .cloned()
        .unwrap_or_else(|| "abcdefg".into());
    rt.block_on(run(&rows));
}

/// Statistics of a sample in microseconds.
#[derive(Debug, Clone, Copy)]
struct Stats {
    p50: f64,
    p95: f64,
    p99: f64,
    n: usize,
}

fn stats(mut us: Vec<f64>) -> Stats {
    us.sort_by(|a, b| a.total_cmp(b));
    let at = |p: f64| us[((us.len() - 1) as f64 * p).round() as usize];
    Stats {
        p50: at(0.5),
        p95: at(0.95),
        p99: at(0.99),
        n: us.len(),
    }
}

fn us(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

fn fmt_us(v: f64) -> String {
    if v >= 10_000.0 {
        format!("{:.1} ms", v / 1000.0)
    } else {
        format!("{v:.0} us")
    }
}

struct Row {
    name: &'static str,
    figures: String,
    target: String,
}

async fn run(want: &str) {
    let want = |c: char| want.contains(c);
    let mut rows = Vec::new();
    if want('a') || want('b') {
        let rtt = raw_round_trip().await;
        rows.push(Row {
            name: "a. zenoh round trip, 2 processes, loopback, 90-byte CBOR",
            figures: format!(
                "p50 {}  p99 {}  (n={})",
                fmt_us(rtt.p50),
                fmt_us(rtt.p99),
                rtt.n
            ),
            target: "reference of row b".into(),
        });

        let (physics_us, tick_work_us) = physics_step_us();
        let hop = control_hop().await;
        let hop_net = hop.p50 - physics_us;
        rows.push(Row {
            name: "b. state -> hold command -> next state, lfd-sim obstacle lockstep",
            figures: format!(
                "p50 {}  p99 {}  (n={});  minus physics {} = p50 {};  minus the whole tick's work \
             in-process {} = p50 {}",
                fmt_us(hop.p50),
                fmt_us(hop.p99),
                hop.n,
                fmt_us(physics_us),
                fmt_us(hop_net),
                fmt_us(tick_work_us),
                fmt_us(hop.p50 - tick_work_us)
            ),
            target: format!(
                "minus physics <= 1.3 x round trip = {}: {:.2} x ({})",
                fmt_us(1.3 * rtt.p50),
                hop_net / rtt.p50,
                if hop_net <= 1.3 * rtt.p50 {
                    "met"
                } else {
                    "missed"
                }
            ),
        });
    }

    if want('c') {
        rows.push(Row {
            name: "c. 320x240 frame pair -> pixel state, lfd-vision",
            figures: match vision_latency().await {
                Some(Ok(v)) => format!("p50 {}  p99 {}  (n={})", fmt_us(v.p50), fmt_us(v.p99), v.n),
                Some(Err(e)) => format!("failed: {e}"),
                None => "skipped: lfd-vision not built".into(),
            },
            target: "-".into(),
        });
    }

    if want('d') {
        // The render reference is measured half before and half after the lockstep run, so that
        // a change of the machine's load affects both alike.
        let mut render_us = render_alone(RENDER_TICKS / 2);
        let (tick_us, ticks_per_sec) = peg_lockstep().await;
        render_us.extend(render_alone(RENDER_TICKS - RENDER_TICKS / 2));
        let render = stats(render_us);
        let ratio = tick_us / render.p50;
        rows.push(Row {
            name: "d. peg-in-hole lockstep, 2 cameras rendered, hold controller",
            figures: format!(
                "{ticks_per_sec:.1} ticks/s ({} per tick); render 2 cameras alone p50 {} p99 {} \
             (n={}); ratio {ratio:.2}",
                fmt_us(tick_us),
                fmt_us(render.p50),
                fmt_us(render.p99),
                render.n
            ),
            target: format!(
                "tick <= 1.25 x render: {}",
                if ratio <= 1.25 { "met" } else { "missed" }
            ),
        });
    }

    if want('e') {
        let floors = render_floor(&[RenderQuality::MUJOCO, RenderQuality::DEFAULT]);
        let before = floors[0].render.p50;
        for f in &floors {
            let q = f.quality;
            rows.push(Row {
                name: if q == RenderQuality::DEFAULT {
                    "e. 2 cameras 320x240 per tick, the scenes' render quality"
                } else {
                    "e. same ticks, MuJoCo's default quality (before)"
                },
                figures: format!(
                    "offsamples {} numslices {}: render p50 {} p99 {} (n={}); tracker error vs \
                 projected truth, px mean/p95/max: peg {:.2}/{:.2}/{:.2}, tube top \
                 {:.2}/{:.2}/{:.2}; {} of {} images without both blobs",
                    q.multisamples,
                    q.slices,
                    fmt_us(f.render.p50),
                    fmt_us(f.render.p99),
                    f.render.n,
                    f.red_px[0],
                    f.red_px[1],
                    f.red_px[2],
                    f.blue_px[0],
                    f.blue_px[1],
                    f.blue_px[2],
                    f.misses,
                    f.images
                ),
                target: if q == RenderQuality::DEFAULT {
                    format!(
                        "<= 5 ms: {} ({:.2} x before)",
                        if f.render.p50 <= 5000.0 {
                            "met"
                        } else {
                            "missed"
                        },
                        f.render.p50 / before
                    )
                } else {
                    "reference of the row above".into()
                },
            });
        }
    }

    if want('f') {
        let tcp = frame_hop(SharedMemory::Off).await;
        let shm = frame_hop(SharedMemory::On).await;
        rows.push(Row {
            name: "f. 320x240 RGB frame, publish -> callback, 2 processes: TCP",
            figures: format!(
                "p50 {}  p99 {}  (n={}; {} through shared memory)",
                fmt_us(tcp.0.p50),
                fmt_us(tcp.0.p99),
                tcp.0.n,
                tcp.1
            ),
            target: "reference of the row below".into(),
        });
        rows.push(Row {
            name: "f. same, shared memory (lfd_bus --shared-memory on)",
            figures: format!(
                "p50 {}  p99 {}  (n={}; {} through shared memory)",
                fmt_us(shm.0.p50),
                fmt_us(shm.0.p99),
                shm.0.n,
                shm.1
            ),
            target: format!(
                "<= 300 us: {} ({:.2} x TCP)",
                if shm.0.p50 <= 300.0 && shm.1 == shm.0.n {
                    "met"
                } else {
                    "missed"
                },
                shm.0.p50 / tcp.0.p50
            ),
        });
    }

    if want('g') {
        let (tcp, tls) = router_hop().await;
        rows.push(Row {
            name: "g. state -> command through lfd router, secure profile: tcp/",
            figures: format!(
                "p50 {}  p95 {}  p99 {}  (n={})",
                fmt_us(tcp.p50),
                fmt_us(tcp.p95),
                fmt_us(tcp.p99),
                tcp.n
            ),
            target: "reference of the row below".into(),
        });
        rows.push(Row {
            name: "g. same, tls/ with mutual authentication",
            figures: format!(
                "p50 {}  p95 {}  p99 {}  (n={})",
                fmt_us(tls.p50),
                fmt_us(tls.p95),
                fmt_us(tls.p99),
                tls.n
            ),
            target: format!(
                "ratio tls/tcp: p50 {:.2} x, p95 {:.2} x",
                tls.p50 / tcp.p50,
                tls.p95 / tcp.p95
            ),
        });
    }

    println!();
    println!("pipeline benchmark ({} cores)", num_cpus());
    let w = rows.iter().map(|r| r.name.len()).max().unwrap_or(0);
    let f = rows.iter().map(|r| r.figures.len()).max().unwrap_or(0);
    println!("| {:w$} | {:f$} | target", "row", "measured");
    println!("|-{}-|-{}-|-------", "-".repeat(w), "-".repeat(f));
    for r in &rows {
        println!("| {:w$} | {:f$} | {}", r.name, r.figures, r.target);
    }
}

fn num_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The child of row a: echoes every sample of `PREFIX/bench/ping` on `PREFIX/bench/pong`.
fn echo(endpoint: &str, prefix: &str) {
    let args = lfd_bus::BusArgs::loopback(&[], &[endpoint]);
    let session = lfd_bus::open(&args).expect("the echo's zenoh session");
    let ping = session
        .declare_subscriber(format!("{prefix}/bench/ping"))
        .wait()
        .expect("the ping subscriber");
    let pong = session
        .declare_publisher(format!("{prefix}/bench/pong"))
        .congestion_control(CongestionControl::Block)
        .priority(Priority::InteractiveHigh)
        .express(true)
        .wait()
        .expect("the pong publisher");
    lfd_bus::wait_for_subscriber(&pong, WAIT);
    let _token = session
        .liveliness()
        .declare_token(format!("{prefix}/alive/echo"))
        .wait()
        .expect("the echo's token");
    while let Ok(sample) = ping.recv() {
        if pong.put(sample.payload().clone()).wait().is_err() {
            break;
        }
    }
}

/// Starts a copy of this bench in `role` (its arguments: the bus's endpoint and prefix, then
/// `extra`), waits for its liveliness token, and returns it with a publisher on
/// `PREFIX/bench/{topic}` that it has matched.
async fn start_role(
    bus: &TestBus,
    role: &str,
    extra: &[&str],
    topic: &str,
) -> (ChildProcess, zenoh::pubsub::Publisher<'static>) {
    let exe = std::env::current_exe().expect("this bench's path");
    let mut args = vec![role.to_owned(), bus.endpoint.clone(), bus.prefix.clone()];
    args.extend(extra.iter().map(|a| (*a).to_owned()));
    let child = ChildProcess::spawn(role, exe.to_str().expect("a UTF-8 path"), &args);
    assert!(
        bus.wait_alive(role, WAIT).await,
        "the {role} process did not start"
    );
    let publisher = bus
        .session
        .declare_publisher(format!("{}/bench/{topic}", bus.prefix))
        .congestion_control(CongestionControl::Block)
        .priority(Priority::Data)
        .await
        .expect("the bench's publisher");
    assert!(lfd_bus::wait_for_subscriber(&publisher, WAIT));
    (child, publisher)
}

fn small_message() -> Vec<u8> {
    let cmd = RobotCommand::hold(Header::new("bench", 0, 0, ClockKind::Sim), 12_345);
    lfd_msg::encode(&cmd).expect("a hold command")
}

async fn raw_round_trip() -> Stats {
    let bus = TestBus::open("bench_rtt").await;
    let pong = bus.subscribe(&format!("{}/bench/pong", bus.prefix)).await;
    let (_child, ping) = start_role(&bus, "echo", &[], "ping").await;
    let payload = small_message();
    let mut out = Vec::with_capacity(ROUND_TRIPS);
    for i in 0..WARMUP + ROUND_TRIPS {
        let t0 = Instant::now();
        ping.put(payload.clone()).await.expect("a ping");
        tokio::time::timeout(WAIT, pong.recv_async())
            .await
            .expect("a pong within the timeout")
            .expect("the pong subscriber");
        if i >= WARMUP {
            out.push(us(t0.elapsed()));
        }
    }
    stats(out)
}

/// Median microseconds per control period on the obstacle scene, holding, in this process:
/// the physics (`PandaSim::step`) alone, and the simulator's whole work of a tick without the
/// transport (the physics, the episode judge, the state and truth read-outs, their conversion
/// to wire messages with the clock, and the three encodings).
fn physics_step_us() -> (f64, f64) {
    let mut sim = PandaSim::new(Scene::ObstacleNavigation, 1).expect("the scene");
    sim.reset(1, None).expect("an episode start");
    let mut judge = Judge::new(&sim, 3600.0).expect("the obstacle judge");
    sim.command(Command::Hold).expect("hold");
    let (mut physics, mut tick_work) = (Vec::new(), Vec::new());
    for i in 0..WARMUP + 200 {
        let t0 = Instant::now();
        sim.step(CONTROL_PERIOD_SECS).expect("a step");
        let t1 = Instant::now();
        let t = sim.data().time();
        std::hint::black_box(judge.update(&sim, t, 3600.0));
        let stamp = (t * 1e9).round() as u64;
        let header = || Header::new("sim", i as u64, stamp, ClockKind::Sim);
        let truth = convert::scene_truth(header(), "obstacle", 1, i as u64, &sim.scene_truth());
        let clock = SimClock {
            header: header(),
            episode: 1,
            tick: i as u64,
            episode_time_ns: stamp,
            lockstep: true,
            control_period_ns: 20_000_000,
            camera_period_ns: 0,
        };
        let state = convert::robot_state(
            header(),
            i as u64,
            &Command::Hold,
            &sim.robot_state(),
            TickFlags::default(),
        );
        std::hint::black_box((
            lfd_msg::encode(&truth).expect("truth"),
            lfd_msg::encode(&clock).expect("clock"),
            lfd_msg::encode(&state).expect("state"),
        ));
        if i >= WARMUP {
            physics.push(us(t1 - t0));
            tick_work.push(us(t0.elapsed()));
        }
    }
    (stats(physics).p50, stats(tick_work).p50)
}

/// `lfd-sim` in lockstep on `scene` with one episode running (reset by query, a long time
/// limit), a state subscriber and a command publisher ready.
struct LockstepSim {
    _bus: TestBus,
    _sim: ChildProcess,
    states: Sub,
    commands: zenoh::pubsub::Publisher<'static>,
}

async fn lockstep_sim(test: &str, scene: &str) -> LockstepSim {
    let bus = TestBus::open(test).await;
    let states = bus.subscribe(&bus.key(topics::ROBOT_STATE, &[])).await;
    let mut args = bus.service_args();
    args.extend(["--scene".into(), scene.into(), "--lockstep".into()]);
    let sim = ChildProcess::spawn("lfd-sim", "lfd-sim", &args);
    assert!(bus.wait_alive("sim", WAIT).await, "lfd-sim did not start");
    let commands = bus
        .session
        .declare_publisher(bus.key(topics::ROBOT_COMMAND, &[]))
        .congestion_control(CongestionControl::Block)
        .priority(Priority::InteractiveHigh)
        .express(true)
        .await
        .expect("the command publisher");
    assert!(lfd_bus::wait_for_subscriber(&commands, WAIT));
    let mut reset = bus.reset(1);
    reset.time_limit_secs = Some(3600.0);
    bus.episode(&reset).await.expect("a reset");
    LockstepSim {
        _bus: bus,
        _sim: sim,
        states,
        commands,
    }
}

impl LockstepSim {
    /// Answers `n` states with hold; returns the arrival instant of each state.
    async fn hold_for(&self, n: usize) -> Vec<Instant> {
        let mut arrivals = Vec::with_capacity(n);
        for _ in 0..n {
            let sample = tokio::time::timeout(WAIT, self.states.recv_async())
                .await
                .expect("a robot state within the timeout")
                .expect("the state subscriber");
            arrivals.push(Instant::now());
            let state: RobotState =
                lfd_msg::decode(&sample.payload().to_bytes()).expect("a valid robot state");
            let cmd = RobotCommand::hold(
                Header::new("bench", state.tick, state.header.stamp_ns, ClockKind::Sim),
                state.tick,
            );
            self.commands
                .put(lfd_msg::encode(&cmd).expect("a hold"))
                .await
                .expect("a command");
        }
        arrivals
    }
}

fn intervals_us(arrivals: &[Instant]) -> Vec<f64> {
    arrivals.windows(2).map(|w| us(w[1] - w[0])).collect()
}

async fn control_hop() -> Stats {
    let sim = lockstep_sim("bench_hop", "obstacle").await;
    let arrivals = sim.hold_for(WARMUP + CONTROL_TICKS + 1).await;
    stats(intervals_us(&arrivals[WARMUP..]))
}

/// Returns (microseconds per tick, ticks per second) over [`RENDER_TICKS`].
async fn peg_lockstep() -> (f64, f64) {
    let sim = lockstep_sim("bench_peg", "peg-in-hole").await;
    let arrivals = sim.hold_for(WARMUP + RENDER_TICKS + 1).await;
    let span = arrivals[WARMUP + RENDER_TICKS] - arrivals[WARMUP];
    let per_tick = us(span) / RENDER_TICKS as f64;
    (per_tick, 1e6 / per_tick)
}

/// Two-camera render times on the peg-in-hole scene, 320x240, in this process (microseconds).
fn render_alone(n: usize) -> Vec<f64> {
    let mut sim = PandaSim::new(Scene::PegInHole, 1).expect("the peg-in-hole scene");
    let renderer = RenderThread::spawn(sim.model().clone(), &["cam1", "cam2"], 320, 240)
        .expect("the offscreen renderer");
    sim.command(Command::Hold).expect("hold");
    let mut out = Vec::with_capacity(n);
    for i in 0..WARMUP + n {
        sim.step(CONTROL_PERIOD_SECS).expect("a step");
        let snapshot = StateSnapshot::of(sim.data());
        let t0 = Instant::now();
        let images = renderer.render(snapshot).expect("a render");
        if i >= WARMUP {
            out.push(us(t0.elapsed()));
        }
        assert_eq!(images.len(), 2);
    }
    out
}

/// A 320x240 RGB frame on a grey background with a red disc at `red` and a blue one at `blue`.
fn synthetic_rgb(red: (f64, f64), blue: (f64, f64)) -> Vec<u8> {
    let (w, h) = (320usize, 240usize);
    let mut rgb = vec![128u8; w * h * 3];
    for v in 0..h {
        for u in 0..w {
            let d = |c: (f64, f64)| ((u as f64 - c.0).powi(2) + (v as f64 - c.1).powi(2)).sqrt();
            let px = &mut rgb[(v * w + u) * 3..(v * w + u) * 3 + 3];
            if d(red) <= 12.0 {
                px.copy_from_slice(&[230, 20, 20]);
            } else if d(blue) <= 12.0 {
                px.copy_from_slice(&[20, 20, 230]);
            }
        }
    }
    rgb
}

/// `None` when `lfd-vision` is not built; `Err` when it never reports both cameras fresh.
async fn vision_latency() -> Option<Result<Stats, String>> {
    if !bin_dir().join("lfd-vision").exists() {
        return None;
    }
    let bus = TestBus::open("bench_vision").await;
    let pixels = bus
        .subscribe(&bus.key(topics::VISION_PIXEL_STATE, &[]))
        .await;
    let _vision = ChildProcess::spawn("lfd-vision", "lfd-vision", &bus.service_args());
    assert!(
        bus.wait_alive("vision", WAIT).await,
        "lfd-vision did not start"
    );
    let mut pubs = Vec::new();
    for cam in ["cam1", "cam2"] {
        let p = bus
            .session
            .declare_publisher(bus.key(topics::CAMERA_FRAME, &[cam]))
            .congestion_control(CongestionControl::Block)
            .priority(Priority::Data)
            .await
            .expect("a frame publisher");
        assert!(lfd_bus::wait_for_subscriber(&p, WAIT));
        pubs.push(p);
    }
    let images = [
        synthetic_rgb((100.0, 120.0), (160.0, 130.0)),
        synthetic_rgb((200.0, 100.0), (150.0, 90.0)),
    ];
    let mut out = Vec::with_capacity(FRAME_PAIRS);
    for i in 0..WARMUP + FRAME_PAIRS {
        let stamp_ns = (i as u64 + 1) * 20_000_000;
        let payloads: Vec<Vec<u8>> = ["cam1", "cam2"]
            .iter()
            .zip(&images)
            .map(|(cam, rgb)| {
                let header = Header::new("bench", i as u64, stamp_ns, ClockKind::Sim);
                let frame = Frame::rgb8(header, *cam, 320, 240, rgb.clone()).expect("a frame");
                lfd_msg::encode(&frame).expect("an encoded frame")
            })
            .collect();
        let t0 = Instant::now();
        for (p, bytes) in pubs.iter().zip(payloads) {
            p.put(bytes).await.expect("a frame put");
        }
        // lfd-vision publishes one pixel state per frame: the second one stamped like the pair
        // has both cameras measured at that stamp, unless a disc was not seen.
        let mut seen = 0;
        loop {
            let sample = tokio::time::timeout(WAIT, pixels.recv_async())
                .await
                .expect("a pixel state within the timeout")
                .expect("the pixel-state subscriber");
            let state: PixelState =
                lfd_msg::decode(&sample.payload().to_bytes()).expect("a valid pixel state");
            let complete = state.header.stamp_ns == stamp_ns
                && state
                    .pixels
                    .iter()
                    .all(|p| p.measured_ns == stamp_ns && p.status == PixelStatus::Fresh);
            if complete {
                break;
            }
            if state.header.stamp_ns >= stamp_ns {
                seen += 1;
                if seen == 2 {
                    return Some(Err(format!(
                        "pixel state stamped {stamp_ns} ns without both cameras fresh: {:?}",
                        state.pixels
                    )));
                }
            }
        }
        if i >= WARMUP {
            out.push(us(t0.elapsed()));
        }
    }
    Some(Ok(stats(out)))
}

/// One render quality's figures of row e.
struct RenderFloor {
    quality: RenderQuality,
    render: Stats,
    /// Peg (red part's centre) error in px over the ticks with the tip >= 1 cm above the rim
    /// (the peg wholly visible): mean, p95, max.
    red_px: [f64; 3],
    /// Tube top (blue) error in px over every tick: mean, p95, max.
    blue_px: [f64; 3],
    /// Camera images without a valid red or blue blob.
    misses: usize,
    images: usize,
}

/// A recorded tick of row e: the state and the projected truth per camera (red, blue, and
/// whether the peg is wholly above the rim).
struct FloorTick {
    snapshot: StateSnapshot,
    truth: Vec<([f64; 2], [f64; 2])>,
    above_rim: bool,
}

/// Row e's episodes: from the start postures of seeds 0-3, the peg tip driven (Cartesian
/// velocity, 20 ms ticks) to 12 cm above the hole with an offset, to 3 cm above it, and 1.5
/// cm down into it; every tick's state and the projection of the peg's red part and the tube's
/// blue top in both cameras.
fn floor_episodes(w: u32, h: u32) -> Vec<FloorTick> {
    let mut ticks = Vec::new();
    for seed in 0..4u64 {
        let mut sim = PandaSim::new(Scene::PegInHole, seed).expect("the peg-in-hole scene");
        let hole = site_id(sim.model(), "hole_top").expect("the hole's site");
        let top = sim.data().site_xpos()[hole];
        let side = if seed % 2 == 0 { 1.0 } else { -1.0 };
        let waypoints = [
            [top[0] + 0.04 * side, top[1] - 0.03 * side, top[2] + 0.12],
            [top[0], top[1], top[2] + 0.03],
            [top[0], top[1], top[2] - 0.015],
        ];
        for target in waypoints {
            for _ in 0..60 {
                let ee = sim.robot_state().ee_pos_metres;
                let e: Vec<f64> = (0..3).map(|i| target[i] - ee[i]).collect();
                let n = e.iter().map(|v| v * v).sum::<f64>().sqrt();
                if n < 1e-3 {
                    break;
                }
                let gain = (3.0f64).min(0.15 / n);
                sim.command(Command::CartesianVelocity {
                    v_metres_per_sec: [e[0] * gain, e[1] * gain, e[2] * gain],
                })
                .expect("a velocity command");
                sim.step(CONTROL_PERIOD_SECS).expect("a step");
                let (peg, band) = sim.tracked_points_metres().expect("peg-in-hole points");
                let truth = ["cam1", "cam2"]
                    .iter()
                    .map(|cam| {
                        let c = CameraModel::from_mujoco(sim.model(), sim.data(), cam, w, h)
                            .expect("a camera model");
                        let p = |x: nalgebra::Vector3<f64>| {
                            c.project(&nalgebra::Point3::from(x))
                                .expect("a point in front of the camera")
                        };
                        (p(peg), p(band))
                    })
                    .collect();
                ticks.push(FloorTick {
                    snapshot: StateSnapshot::of(sim.data()),
                    truth,
                    above_rim: sim.robot_state().ee_pos_metres[2] >= top[2] + 0.01,
                });
            }
        }
    }
    ticks
}

fn mean_p95_max(mut v: Vec<f64>) -> [f64; 3] {
    if v.is_empty() {
        return [f64::NAN; 3];
    }
    v.sort_by(f64::total_cmp);
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    [
        mean,
        v[((v.len() - 1) as f64 * 0.95).round() as usize],
        v[v.len() - 1],
    ]
}

/// Row e: for each quality, the two-camera render time per tick of the same episodes and the
/// default tracker's error against the projected truth.
fn render_floor(qualities: &[RenderQuality]) -> Vec<RenderFloor> {
    let (w, h) = (320, 240);
    let ticks = floor_episodes(w, h);
    let mut out = Vec::new();
    for &quality in qualities {
        let model = Scene::PegInHole
            .load_with(quality)
            .expect("the peg-in-hole scene");
        let renderer =
            RenderThread::spawn(model, &["cam1", "cam2"], w, h).expect("the offscreen renderer");
        let mut tracker = Tracker::new(TrackerConfig::default()).expect("the tracker");
        for t in ticks.iter().take(WARMUP) {
            renderer.render(t.snapshot.clone()).expect("a render");
        }
        let (mut times, mut red, mut blue, mut misses) = (Vec::new(), Vec::new(), Vec::new(), 0);
        for t in &ticks {
            let t0 = Instant::now();
            let images = renderer.render(t.snapshot.clone()).expect("a render");
            times.push(us(t0.elapsed()));
            for (image, (red_px, blue_px)) in images.iter().zip(&t.truth) {
                let seen = tracker.track_rgb(&image.rgb, w, h).expect("tracking");
                let d = |b: &vision::BlobDetection, p: &[f64; 2]| {
                    ((b.u_px - p[0]).powi(2) + (b.v_px - p[1]).powi(2)).sqrt()
                };
                match (
                    seen.red.filter(|b| b.is_valid()),
                    seen.blue.filter(|b| b.is_valid()),
                ) {
                    (Some(r), Some(b)) => {
                        if t.above_rim {
                            red.push(d(&r, red_px));
                        }
                        blue.push(d(&b, blue_px));
                    }
                    _ => misses += 1,
                }
            }
        }
        out.push(RenderFloor {
            quality,
            render: stats(times),
            red_px: mean_p95_max(red),
            blue_px: mean_p95_max(blue),
            misses,
            images: 2 * ticks.len(),
        });
    }
    out
}

/// Row f's payload: a 320x240 RGB frame after an 8-byte sequence number.
const FRAME_BYTES: usize = 320 * 240 * 3;
/// Frames of row f per mode (after [`WARMUP`]).
const FRAME_HOPS: usize = 500;

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The child of row f: in its subscriber's callback, acknowledges every sample of
/// `PREFIX/bench/frame` on `PREFIX/bench/frame_ack` with 24 bytes: the frame's sequence
/// number, the receive time (ns since the UNIX epoch, the same clock as the sender's on one
/// machine) and 1 if the payload came through shared memory.
fn frame_sink(endpoint: &str, prefix: &str, shared_memory: &str) {
    let args = lfd_bus::BusArgs {
        shared_memory: shared_memory.parse().expect("auto, on or off"),
        ..lfd_bus::BusArgs::loopback(&[], &[endpoint])
    };
    let session = lfd_bus::open(&args).expect("the frame sink's zenoh session");
    let ack = std::sync::Arc::new(
        session
            .declare_publisher(format!("{prefix}/bench/frame_ack"))
            .congestion_control(CongestionControl::Block)
            .priority(Priority::InteractiveHigh)
            .express(true)
            .wait()
            .expect("the ack publisher"),
    );
    lfd_bus::wait_for_subscriber(&ack, WAIT);
    let ack_in_callback = ack.clone();
    let _frames = session
        .declare_subscriber(format!("{prefix}/bench/frame"))
        .callback(move |sample| {
            let received_ns = now_ns();
            let payload = sample.payload();
            let via_shm = payload.as_shm().is_some();
            let bytes = payload.to_bytes();
            let seq = bytes.get(..8).map_or(u64::MAX, |b| {
                u64::from_le_bytes(b.try_into().unwrap_or([0xff; 8]))
            });
            let mut out = Vec::with_capacity(24);
            out.extend_from_slice(&seq.to_le_bytes());
            out.extend_from_slice(&received_ns.to_le_bytes());
            out.extend_from_slice(&u64::from(via_shm).to_le_bytes());
            let _ = ack_in_callback.put(out).wait();
        })
        .wait()
        .expect("the frame subscriber");
    let _token = session
        .liveliness()
        .declare_token(format!("{prefix}/alive/frame_sink"))
        .wait()
        .expect("the sink's token");
    // Killed by the bench when the row is done.
    loop {
        std::thread::sleep(Duration::from_secs(1));
    }
}

/// Row f: [`FRAME_HOPS`] frames, one at a time, from this process to a [`frame_sink`] child
/// with both sessions' shared memory as `shared_memory` says; the publish -> callback times
/// and how many frames came through shared memory.
async fn frame_hop(shared_memory: SharedMemory) -> (Stats, usize) {
    let bus = TestBus::open_with_shared_memory("bench_frame", shared_memory).await;
    let acks = bus
        .subscribe(&format!("{}/bench/frame_ack", bus.prefix))
        .await;
    let (_child, frames) = start_role(&bus, "frame_sink", &[shared_memory.as_str()], "frame").await;
    let rgb: Vec<u8> = (0..FRAME_BYTES).map(|i| (i % 251) as u8).collect();
    let (mut out, mut via_shm) = (Vec::with_capacity(FRAME_HOPS), 0);
    for i in 0..WARMUP + FRAME_HOPS {
        let mut payload = Vec::with_capacity(8 + FRAME_BYTES);
        payload.extend_from_slice(&(i as u64).to_le_bytes());
        payload.extend_from_slice(&rgb);
        let sent_ns = now_ns();
        frames.put(payload).await.expect("a frame put");
        let sample = tokio::time::timeout(WAIT, acks.recv_async())
            .await
            .expect("an ack within the timeout")
            .expect("the ack subscriber");
        let b = sample.payload().to_bytes();
        let word = |k: usize| u64::from_le_bytes(b[8 * k..8 * k + 8].try_into().expect("24 bytes"));
        assert_eq!(word(0), i as u64, "acks come in order");
        if i >= WARMUP {
            out.push(word(1).saturating_sub(sent_ns) as f64 / 1e3);
            via_shm += word(2) as usize;
        }
    }
    (stats(out), via_shm)
}

/// The child of row g, the `controller` of the secure profile (its client file `config`):
/// answers every `RobotState` on `PREFIX/robot/state` with a hold naming its tick on
/// `PREFIX/robot/command`, from the subscriber's callback.
fn controller_echo(config: &str, prefix: &str) {
    let args = lfd_bus::BusArgs {
        zenoh_config: Some(config.into()),
        prefix: prefix.to_owned(),
        ..lfd_bus::BusArgs::default()
    };
    let session = lfd_bus::open(&args).expect("the controller's zenoh session");
    let commands = std::sync::Arc::new(
        session
            .declare_publisher(format!("{prefix}/robot/command"))
            .congestion_control(CongestionControl::Block)
            .priority(Priority::InteractiveHigh)
            .express(true)
            .wait()
            .expect("the command publisher"),
    );
    lfd_bus::wait_for_subscriber(&commands, WAIT);
    let in_callback = commands.clone();
    let _states = session
        .declare_subscriber(format!("{prefix}/robot/state"))
        .callback(move |sample| {
            let Ok(state) = lfd_msg::decode::<RobotState>(&sample.payload().to_bytes()) else {
                return;
            };
            let cmd = RobotCommand::hold(
                Header::new("expert", state.tick, state.header.stamp_ns, ClockKind::Sim),
                state.tick,
            );
            if let Ok(bytes) = lfd_msg::encode(&cmd) {
                let _ = in_callback.put(bytes).wait();
            }
        })
        .wait()
        .expect("the state subscriber");
    // `expert` is a name the controller role may hold a token under.
    let _token = session
        .liveliness()
        .declare_token(format!("{prefix}/alive/expert"))
        .wait()
        .expect("the controller's token");
    loop {
        std::thread::sleep(Duration::from_secs(1));
    }
}

/// One router of row g: `lfd router` with a secure profile, a `robot` session of this process
/// (a state publisher matched by the controller, a command subscriber) and the
/// [`controller_echo`] child.
struct RoutedHop {
    _router: ChildProcess,
    _controller: ChildProcess,
    _robot: TestBus,
    states: zenoh::pubsub::Publisher<'static>,
    commands: Sub,
    tick: u64,
}

impl RoutedHop {
    /// `tls`: the profile on `tls/`, else on `tcp/`.
    async fn start(tls: bool) -> RoutedHop {
        let name = if tls {
            "bench_router_tls"
        } else {
            "bench_router_tcp"
        };
        let dir = temp_dir(name).join("secrets");
        let tcp = Endpoints::next();
        let endpoint = if tls {
            tcp.replacen("tcp/", "tls/", 1)
        } else {
            tcp
        };
        let prefix = lfd_tests::unique_prefix(name);
        make_credentials(&dir, &prefix, &endpoint, 20_000);
        let router = ChildProcess::spawn(
            "router",
            "lfd",
            &[
                "router".into(),
                "--zenoh-config".into(),
                dir.join("router.json5").display().to_string(),
            ],
        );
        let robot = TestBus::client(&dir.join("robot.json5"), &endpoint, &prefix)
            .await
            .unwrap_or_else(|e| panic!("the robot session on {endpoint}: {e}"));
        let commands = robot
            .subscribe(&robot.key(topics::ROBOT_COMMAND, &[]))
            .await;
        let exe = std::env::current_exe().expect("this bench's path");
        let controller = ChildProcess::spawn(
            "controller_echo",
            exe.to_str().expect("a UTF-8 path"),
            &[
                "controller_echo".into(),
                dir.join("controller.json5").display().to_string(),
                prefix.clone(),
            ],
        );
        assert!(
            robot.wait_alive("expert", WAIT).await,
            "the controller_echo process did not join {endpoint}:\n{}",
            controller.log()
        );
        let states = robot
            .session
            .declare_publisher(robot.key(topics::ROBOT_STATE, &[]))
            .congestion_control(CongestionControl::Block)
            .priority(Priority::Data)
            .await
            .expect("the state publisher");
        assert!(lfd_bus::wait_for_subscriber(&states, WAIT));
        // The controller's command publisher may match only after its first state: wait for
        // the first command before measuring.
        let mut hop = RoutedHop {
            _router: router,
            _controller: controller,
            _robot: robot,
            states,
            commands,
            tick: 0,
        };
        hop.round_trips(WARMUP).await;
        hop
    }

    /// `n` states, one at a time, each until its command arrives; microseconds each.
    async fn round_trips(&mut self, n: usize) -> Vec<f64> {
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            self.tick += 1;
            let state = RobotState::at_rest(
                Header::new("sim", self.tick, self.tick * 20_000_000, ClockKind::Sim),
                self.tick,
                lfd_msg::robot::ControlMode::Hold,
                [0.0; lfd_msg::robot::N_JOINTS],
                [0.5, 0.0, 0.3],
            );
            let bytes = lfd_msg::encode(&state).expect("a state");
            let t0 = Instant::now();
            self.states.put(bytes).await.expect("a state put");
            loop {
                let sample = tokio::time::timeout(WAIT, self.commands.recv_async())
                    .await
                    .expect("a command within the timeout")
                    .expect("the command subscriber");
                let cmd: RobotCommand =
                    lfd_msg::decode(&sample.payload().to_bytes()).expect("a valid command");
                if cmd.tick == self.tick {
                    break;
                }
            }
            out.push(us(t0.elapsed()));
        }
        out
    }
}

/// Row g: (tcp, tls) round trips, [`CONTROL_TICKS`] each, in alternate blocks of 100.
async fn router_hop() -> (Stats, Stats) {
    let mut tcp = RoutedHop::start(false).await;
    let mut tls = RoutedHop::start(true).await;
    let (mut a, mut b) = (Vec::new(), Vec::new());
    while a.len() < CONTROL_TICKS {
        a.extend(tcp.round_trips(100).await);
        b.extend(tls.round_trips(100).await);
    }
    (stats(a), stats(b))
}
