//! # lfd_tests: the harness of the distributed tests
//!
//! Tests in `tests/tests` run the services as separate OS processes talking zenoh on loopback,
//! as users deploy them. This library gives them
//!
//! - [`Endpoints`]: `tcp/127.0.0.1:PORT` endpoints that no other test of this process is given
//!   (a per-process port block, each port checked free before it is handed out);
//! - [`ChildProcess`]: a service started from its binary in `target/release` ([`bin_path`])
//!   with its stderr kept in a log file; dropping it kills it (`SIGKILL`) and reaps it, so a
//!   failing test leaves no process behind; every wait is bounded ([`ChildProcess::wait_timeout`]);
//! - [`TestBus`]: the test's own zenoh peer session, listening on an endpoint the services
//!   connect to, with typed subscriptions, liveliness waits and episode-control queries, each
//!   with a timeout.
//!
//! The binaries are built by `cargo build --release --workspace --bins` (the README's test
//! command does it before `cargo test`).

pub mod bad_input;
pub mod netns;

use lfd_bus::BusArgs;
use lfd_msg::sim::{EpisodeAction, EpisodeReply, EpisodeRequest};
use lfd_msg::topics::{self, Topic};
use lfd_msg::{ClockKind, Header, Message};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU16, Ordering};
use std::time::{Duration, Instant};

/// A raw subscriber with a queue (what [`TestBus::subscribe`] returns).
pub type Fifo =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The default bound of every wait in the tests.
pub const TIMEOUT: Duration = Duration::from_secs(60);

/// Where the workspace's release binaries are (next to the test executable's `deps/`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    let deps = exe.parent().expect("deps/");
    if deps.file_name().is_some_and(|n| n == "deps") {
        deps.parent().expect("target/release").to_path_buf()
    } else {
        deps.to_path_buf()
    }
}

/// The path of the workspace binary `name` (e.g. `lfd-sim`); panics with the fix when it is
/// missing.
pub fn bin_path(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} does not exist: build the services first with `cargo build --release --workspace --bins`",
        p.display()
    );
    p
}

/// Loopback endpoints unique within this test process.
#[derive(Debug)]
pub struct Endpoints;

static NEXT_PORT: AtomicU16 = AtomicU16::new(0);

impl Endpoints {
    /// A fresh `tcp/127.0.0.1:PORT`. Ports come from a 400-port block chosen by the process
    /// id (so concurrently running test binaries use different blocks) and are checked free
    /// by binding them first.
    pub fn next() -> String {
        let base = 20_000 + (std::process::id() % 100) as u16 * 400;
        loop {
            let i = NEXT_PORT.fetch_add(1, Ordering::Relaxed);
            assert!(i < 400, "more than 400 endpoints in one test process");
            let port = base + i;
            if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
                return format!("tcp/127.0.0.1:{port}");
            }
        }
    }
}

/// The interpreter of the interoperability venv (`deploy/python-env.sh`, which creates it once:
/// eclipse-zenoh, cbor2, mcap, websockets, protobuf, Pillow); panics with the script's error.
pub fn interop_python() -> String {
    static PY: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    PY.get_or_init(|| {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/python-env.sh");
        let out = Command::new(&script)
            .output()
            .unwrap_or_else(|e| panic!("running {}: {e}", script.display()));
        assert!(
            out.status.success(),
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout)
            .expect("a UTF-8 path")
            .trim()
            .to_owned()
    })
    .clone()
}

/// CPU time (user + system) of process `pid` so far, in seconds (Linux `/proc`; 0 once it is
/// gone).
pub fn process_cpu_secs(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let rest = stat.rsplit(')').next().unwrap_or_default();
    let f: Vec<&str> = rest.split_whitespace().collect();
    // After the command: state is field 3, utime 14 and stime 15 (1-based) of the whole line.
    let ticks = |i: usize| {
        f.get(i - 3)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    // The kernel's USER_HZ is 100 on Linux.
    (ticks(14) + ticks(15)) / 100.0
}

/// A free TCP port on loopback (bound to 127.0.0.1:0, then released).
pub fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free loopback port")
        .port()
}

/// A key prefix unique to one test (so tests never see each other's messages).
pub fn unique_prefix(test: &str) -> String {
    static N: AtomicU16 = AtomicU16::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let clean: String = test
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("t{}_{n}_{clean}", std::process::id())
}

/// A service process; killed and reaped on drop.
#[derive(Debug)]
pub struct ChildProcess {
    /// A name for messages.
    pub name: String,
    child: std::process::Child,
    log: PathBuf,
}

impl ChildProcess {
    /// Starts `bin` (a workspace binary name or a path) with `args`; stdout and stderr go to a
    /// log file in the system's temporary directory.
    pub fn spawn(name: &str, bin: &str, args: &[String]) -> ChildProcess {
        let path = if Path::new(bin).is_absolute() {
            PathBuf::from(bin)
        } else {
            bin_path(bin)
        };
        static LOG_N: AtomicU16 = AtomicU16::new(0);
        let log = std::env::temp_dir().join(format!(
            "lfd-test-{}-{}-{name}.log",
            std::process::id(),
            LOG_N.fetch_add(1, Ordering::Relaxed)
        ));
        let out = std::fs::File::create(&log).expect("a log file in the temporary directory");
        let err = out.try_clone().expect("clone the log file");
        let child = Command::new(&path)
            .args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", path.display()));
        ChildProcess {
            name: name.to_owned(),
            child,
            log,
        }
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// What it printed so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Whether it is still running.
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Polls its output until it contains `text` (at most `timeout`; false if it exits first
    /// without having printed it).
    pub fn wait_output(&mut self, text: &str, timeout: Duration) -> bool {
        let deadline = std::time::Instant::now() + timeout;
        while std::time::Instant::now() < deadline {
            if self.log().contains(text) {
                return true;
            }
            if !self.is_running() {
                return self.log().contains(text);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        false
    }

    /// Sends a signal (`libc`-free: through `kill(1)`).
    pub fn signal(&self, signal: &str) {
        let _ = Command::new("kill")
            .args([&format!("-{signal}"), &self.child.id().to_string()])
            .status();
    }

    /// Waits for it to exit, at most `timeout`.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Kills it now (`SIGKILL`) and reaps it.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for ChildProcess {
    fn drop(&mut self) {
        if self.is_running() {
            self.kill();
        }
        if std::thread::panicking() {
            eprintln!("---- log of {} ----\n{}", self.name, self.log());
        }
    }
}

/// The test's zenoh peer session, listening on `endpoint` for the services to connect to.
#[derive(Debug)]
pub struct TestBus {
    /// The session.
    pub session: zenoh::Session,
    /// The key prefix of this test.
    pub prefix: String,
    /// Where the session listens.
    pub endpoint: String,
}

impl TestBus {
    /// Opens the test's session on a fresh endpoint with a unique prefix (shared memory as the
    /// services' default, `auto`).
    pub async fn open(test: &str) -> TestBus {
        Self::open_with_shared_memory(test, lfd_bus::SharedMemory::Auto).await
    }

    /// [`TestBus::open`] with shared memory as `shared_memory` says.
    pub async fn open_with_shared_memory(
        test: &str,
        shared_memory: lfd_bus::SharedMemory,
    ) -> TestBus {
        let endpoint = Endpoints::next();
        let args = BusArgs {
            shared_memory,
            ..BusArgs::loopback(&[&endpoint], &[])
        };
        let session = lfd_bus::open_async(&args)
            .await
            .expect("opening the test's zenoh session");
        TestBus {
            session,
            prefix: unique_prefix(test),
            endpoint,
        }
    }

    /// A session that connects to `endpoint` (e.g. an `lfd run --listen` started elsewhere),
    /// with the key prefix `prefix`.
    pub async fn connect(endpoint: &str, prefix: &str) -> TestBus {
        let args = BusArgs::loopback(&[], &[endpoint]);
        let session = lfd_bus::open_async(&args)
            .await
            .expect("opening the test's zenoh session");
        TestBus {
            session,
            prefix: prefix.to_owned(),
            endpoint: endpoint.to_owned(),
        }
    }

    /// Waits until the service `name` publishes a health message saying `running` (its
    /// subscribers are declared), at most `timeout`.
    pub async fn wait_running(&self, name: &str, timeout: Duration) -> bool {
        let sub = self.subscribe(&self.key(topics::HEALTH, &[name])).await;
        let deadline = Instant::now() + timeout;
        while let Some(h) = next_msg::<lfd_msg::health::Health>(
            &sub,
            deadline.saturating_duration_since(Instant::now()),
        )
        .await
        {
            if h.state == lfd_msg::health::ServiceState::Running {
                return true;
            }
        }
        false
    }

    /// Waits until the service `name`'s health reports its publisher on `key` (below the
    /// prefix, e.g. `robot/command`) matched by a subscriber.
    pub async fn wait_matched(&self, name: &str, key: &str, timeout: Duration) -> bool {
        let sub = self.subscribe(&self.key(topics::HEALTH, &[name])).await;
        let counter = lfd_msg::health::matched_counter(key);
        let deadline = Instant::now() + timeout;
        while let Some(h) = next_msg::<lfd_msg::health::Health>(
            &sub,
            deadline.saturating_duration_since(Instant::now()),
        )
        .await
        {
            if h.counters.get(&counter) == Some(&1.0) {
                return true;
            }
        }
        false
    }

    /// Starts the service binary `bin` (health name `name`) connected to this bus with `args`,
    /// and waits until it is alive and running.
    pub async fn start(&self, name: &str, bin: &str, args: &[&str]) -> ChildProcess {
        let mut all: Vec<String> = args.iter().map(|s| (*s).to_owned()).collect();
        all.extend(self.service_args());
        let mut child = ChildProcess::spawn(name, bin, &all);
        let ok = self.wait_alive(name, TIMEOUT).await && self.wait_running(name, TIMEOUT).await;
        assert!(
            ok && child.is_running(),
            "{bin} did not come alive and running; log:\n{}",
            child.log()
        );
        child
    }

    /// The service flags that connect a service to this bus.
    pub fn service_args(&self) -> Vec<String> {
        vec![
            "--connect".into(),
            self.endpoint.clone(),
            "--key-prefix".into(),
            self.prefix.clone(),
            "--health-period-ms".into(),
            "200".into(),
        ]
    }

    /// The key of `topic` under this test's prefix.
    pub fn key<T>(&self, topic: Topic<T>, names: &[&str]) -> String {
        topic.key(&self.prefix, names).expect("a valid key")
    }

    /// Waits until the service `name`'s liveliness token is seen.
    pub async fn wait_alive(&self, name: &str, timeout: Duration) -> bool {
        let key = self.key(topics::ALIVE, &[name]);
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Ok(replies) = self.session.liveliness().get(key.clone()).await {
                while let Ok(reply) = replies.recv_async().await {
                    if reply.result().is_ok() {
                        return true;
                    }
                }
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        false
    }

    /// Waits until the service `name`'s liveliness token is gone.
    pub async fn wait_gone(&self, name: &str, timeout: Duration) -> bool {
        let key = self.key(topics::ALIVE, &[name]);
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            let mut alive = false;
            if let Ok(replies) = self.session.liveliness().get(key.clone()).await {
                while let Ok(reply) = replies.recv_async().await {
                    alive |= reply.result().is_ok();
                }
            }
            if !alive {
                return true;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        false
    }

    /// A raw subscriber on `key` (decode with [`decode_all`] or [`next_msg`]).
    pub async fn subscribe(
        &self,
        key: &str,
    ) -> zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>> {
        self.session
            .declare_subscriber(key.to_owned())
            .with(zenoh::handlers::FifoChannel::new(100_000))
            .await
            .expect("declaring a subscriber")
    }

    /// Publishes raw bytes on `key` (reliably).
    pub async fn put_bytes(&self, key: &str, bytes: Vec<u8>) {
        self.session
            .put(key.to_owned(), bytes)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .expect("a put");
    }

    /// Sends an episode-control request; `Ok(reply)` or `Err(the simulator's reason)`.
    pub async fn episode(&self, req: &EpisodeRequest) -> Result<EpisodeReply, String> {
        let key = self.key(topics::SIM_EPISODE_CONTROL, &[]);
        let payload = lfd_msg::encode(req).map_err(|e| e.to_string())?;
        self.episode_raw(&key, payload).await
    }

    /// Sends raw bytes to the episode-control queryable.
    pub async fn episode_raw(&self, key: &str, payload: Vec<u8>) -> Result<EpisodeReply, String> {
        self.query(key, payload).await
    }

    /// Queries `key` with `payload` (20 s timeout): the decoded reply, or the queryable's
    /// error text, or that nothing answered.
    pub async fn query<R: Message>(&self, key: &str, payload: Vec<u8>) -> Result<R, String> {
        let replies = self
            .session
            .get(key.to_owned())
            .payload(payload)
            .timeout(Duration::from_secs(20))
            .await
            .map_err(|e| e.to_string())?;
        match replies.recv_async().await {
            Ok(reply) => match reply.result() {
                Ok(sample) => {
                    lfd_msg::decode(&sample.payload().to_bytes()).map_err(|e| e.to_string())
                }
                Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
            },
            Err(_) => Err(format!("no reply from {key}")),
        }
    }

    /// A reset request for `seed`.
    pub fn reset(&self, seed: u64) -> EpisodeRequest {
        let mut req = EpisodeRequest::new(self.header(), EpisodeAction::Reset);
        req.seed = Some(seed);
        req
    }

    /// A header from the test.
    pub fn header(&self) -> Header {
        Header::new("test", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall)
    }
}

/// A raw subscriber of the test's bus ([`TestBus::subscribe`]): a FIFO of samples.
pub type Zsub =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The next message of type `T` on a raw subscriber, at most `timeout` away; undecodable
/// samples are an error naming the key.
pub async fn next_msg<T: Message>(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    timeout: Duration,
) -> Option<T> {
    let sample = tokio::time::timeout(timeout, sub.recv_async())
        .await
        .ok()?
        .ok()?;
    match lfd_msg::decode::<T>(&sample.payload().to_bytes()) {
        Ok(m) => Some(m),
        Err(e) => panic!("{}: {e}", sample.key_expr()),
    }
}

/// Every message already received on a raw subscriber.
pub fn decode_all<T: Message>(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> Vec<T> {
    let mut out = Vec::new();
    while let Ok(Some(sample)) = sub.try_recv() {
        out.push(lfd_msg::decode::<T>(&sample.payload().to_bytes()).expect("a valid message"));
    }
    out
}

/// Messages of type `T` on a raw subscriber until one satisfies `pred`, at most `timeout`
/// overall: every message received, the matching one last, or `Err` with those received when
/// none matched in time. The event waits of the tests (instead of sleeping before reading what
/// arrived).
pub async fn collect_until<T: Message>(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    timeout: Duration,
    mut pred: impl FnMut(&T) -> bool,
) -> Result<Vec<T>, Vec<T>> {
    let deadline = Instant::now() + timeout;
    let mut got = Vec::new();
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match next_msg::<T>(sub, left).await {
            Some(m) => {
                let done = pred(&m);
                got.push(m);
                if done {
                    return Ok(got);
                }
            }
            None => return Err(got),
        }
    }
}

/// The first health message on a raw subscriber (of one service's `health/NAME`) that
/// satisfies `pred`, at most `timeout` away: e.g. a counter reaching the count a test sent.
pub async fn health_until(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    timeout: Duration,
    mut pred: impl FnMut(&lfd_msg::health::Health) -> bool,
) -> Option<lfd_msg::health::Health> {
    collect_until(sub, timeout, |h| pred(h))
        .await
        .ok()
        .and_then(|mut all| all.pop())
}

/// Runs the `lfd` CLI with `args` to its end (at most `timeout`); its exit status (`None`:
/// timed out and killed) and its output (stdout and stderr).
pub fn run_lfd(args: &[&str], timeout: Duration) -> (Option<ExitStatus>, String) {
    let args: Vec<String> = args.iter().map(|s| (*s).to_owned()).collect();
    let mut child = ChildProcess::spawn("lfd", "lfd", &args);
    let status = child.wait_timeout(timeout);
    (status, child.log())
}

/// Polls `f` every 50 ms until it returns `Some`, at most `timeout`.
pub fn poll<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Whether a process with this pid exists (and is not a zombie).
pub fn process_exists(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !stat
            .rsplit(')')
            .next()
            .is_some_and(|rest| rest.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

// ---------------------------------------------------------------------------------------------
// The policy server's tests: a test that plays the robot (or the learner) publishes on the
// policy's inputs, and queries its control.
// ---------------------------------------------------------------------------------------------

impl TestBus {
    /// A publisher on `key` (reliable, blocking), returned once a subscriber matches it (at
    /// most `timeout`; panics naming the key otherwise): what it puts then is not lost.
    pub async fn matched_publisher(
        &self,
        key: &str,
        timeout: Duration,
    ) -> zenoh::pubsub::Publisher<'static> {
        let publisher = self
            .session
            .declare_publisher(key.to_owned())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .expect("declaring a publisher");
        let deadline = Instant::now() + timeout;
        loop {
            if publisher
                .matching_status()
                .await
                .map(|s| s.matching())
                .unwrap_or(false)
            {
                return publisher;
            }
            assert!(
                Instant::now() < deadline,
                "no subscriber on {key} within {timeout:?}"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    /// Sends a request to the policy server's `policy/control`; `Ok(reply)` or `Err(its
    /// reason)`.
    pub async fn policy(
        &self,
        req: &lfd_msg::policy::PolicyRequest,
    ) -> Result<lfd_msg::policy::PolicyReply, String> {
        let key = self.key(topics::POLICY_CONTROL, &[]);
        let payload = lfd_msg::encode(req).map_err(|e| e.to_string())?;
        self.query(&key, payload).await
    }
}

// ---------------------------------------------------------------------------------------------
// The learning stages (`lfd calibrate`, `lfd demos record`, `lfd train`, `lfd run --policy`)
// ---------------------------------------------------------------------------------------------

/// A new, empty directory under the system's temporary directory, unique to this test
/// process and `test` (a stage cache for one test).
pub fn temp_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(unique_prefix(test));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("creating a temporary directory");
    dir
}

/// A file's modification time; panics naming the file when it has none.
pub fn mtime(path: &Path) -> std::time::SystemTime {
    std::fs::metadata(path)
        .and_then(|m| m.modified())
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

// ------------------------------------------------------------------------------------------
// The learner's jobs (lfd-learner): one-shot processes run to their end.
// ------------------------------------------------------------------------------------------

/// Runs `lfd-learner ARGS` connected to `bus` to its end (at most `timeout`, then killed),
/// without blocking the async runtime; its exit status (`None`: timed out) and its log.
pub async fn run_learner(
    bus: &TestBus,
    args: &[&str],
    timeout: Duration,
) -> (Option<ExitStatus>, String) {
    let mut all: Vec<String> = args.iter().map(|s| (*s).to_owned()).collect();
    all.extend(bus.service_args());
    let mut child = ChildProcess::spawn("learner", "lfd-learner", &all);
    let deadline = Instant::now() + timeout;
    while child.is_running() && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let status = child.wait_timeout(Duration::from_secs(1));
    (status, child.log())
}

// ---------------------------------------------------------------------------------------------
// The secure profile (deploy/make-credentials.sh): a router that authenticates every session
// and enforces access-control rules, and sessions with a role's credentials.
// ---------------------------------------------------------------------------------------------

/// Runs `deploy/make-credentials.sh` into `dir` for the key prefix `prefix` and the router
/// endpoint `router` (clients wait at most `timeout_ms` for it); panics with the script's
/// output when it fails.
pub fn make_credentials(dir: &Path, prefix: &str, router: &str, timeout_ms: u64) {
    make_credentials_with(dir, prefix, router, timeout_ms, &[]);
}

/// [`make_credentials`] with more options of the script (e.g. `--names vision=cam`).
pub fn make_credentials_with(
    dir: &Path,
    prefix: &str,
    router: &str,
    timeout_ms: u64,
    extra: &[&str],
) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/make-credentials.sh");
    let out = Command::new(&script)
        .args(["--key-prefix", prefix, "--router", router])
        .args(["--connect-timeout-ms", &timeout_ms.to_string()])
        .args(extra)
        .arg(dir)
        .output()
        .unwrap_or_else(|e| panic!("running {}: {e}", script.display()));
    assert!(
        out.status.success(),
        "{} failed: {}{}",
        script.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

impl TestBus {
    /// A client session opened with the zenoh file `config` (e.g. a role's credentials from
    /// [`make_credentials`]), connecting to the router at `router`; zenoh's error when the
    /// session cannot be opened.
    pub async fn client(config: &Path, router: &str, prefix: &str) -> Result<TestBus, String> {
        let args = BusArgs {
            mode: Some(lfd_bus::Mode::Client),
            zenoh_config: Some(config.to_path_buf()),
            connect: vec![router.to_owned()],
            ..BusArgs::default()
        };
        let session = lfd_bus::open_async(&args)
            .await
            .map_err(|e| e.to_string())?;
        Ok(TestBus {
            session,
            prefix: prefix.to_owned(),
            endpoint: router.to_owned(),
        })
    }
}
