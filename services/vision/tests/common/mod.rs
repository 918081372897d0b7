//! Helpers of the service tests: the service as a child process (killed on drop), a zenoh
//! session connected to it, synthetic frames, bounded waits.

#![allow(dead_code)]

use lfd_msg::camera::Frame;
use lfd_msg::health::Health;
use lfd_msg::topics;
use lfd_msg::{ClockKind, Header};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::Sample;

pub const W: u32 = 320;
pub const H: u32 = 240;
/// Bound of every wait for a message.
pub const TIMEOUT: Duration = Duration::from_secs(10);

/// The service process; killed (and reaped) when dropped, so a failing test leaves nothing.
pub struct ServiceProcess {
    pub child: Child,
    pub endpoint: String,
    pub prefix: String,
}

impl Drop for ServiceProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

impl ServiceProcess {
    /// Starts `lfd-vision` listening on a free loopback port under `prefix`.
    pub fn start(prefix: &str, args: &[&str]) -> ServiceProcess {
        Self::start_with(prefix, args, Stdio::inherit())
    }

    /// [`ServiceProcess::start`] with stderr piped (to read the error of a failed start).
    pub fn start_piped(prefix: &str, args: &[&str]) -> ServiceProcess {
        Self::start_with(prefix, args, Stdio::piped())
    }

    fn start_with(prefix: &str, args: &[&str], stderr: Stdio) -> ServiceProcess {
        let endpoint = lfd_bus::free_loopback_endpoint().unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_lfd-vision"))
            .args(["--listen", &endpoint, "--key-prefix", prefix])
            .args(["--health-period-ms", "100"])
            .args(args)
            .stdin(Stdio::null())
            .stderr(stderr)
            .spawn()
            .expect("starting lfd-vision");
        ServiceProcess {
            child,
            endpoint,
            prefix: prefix.to_owned(),
        }
    }

    /// Sends SIGTERM and waits (bounded) for the exit status.
    pub fn terminate(&mut self, within: Duration) -> std::process::ExitStatus {
        let pid = self.child.id().to_string();
        let ok = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        assert!(ok.success(), "kill -TERM {pid}");
        let deadline = Instant::now() + within;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(
                Instant::now() < deadline,
                "lfd-vision did not exit within {within:?} of SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Fails the test if the process has exited.
    pub fn assert_running(&mut self) {
        if let Some(status) = self.child.try_wait().unwrap() {
            panic!("lfd-vision exited early: {status}");
        }
    }
}

/// A zenoh peer session connected to the service.
pub async fn connect(service: &ServiceProcess) -> zenoh::Session {
    lfd_bus::open_async(&lfd_bus::BusArgs::loopback(&[], &[&service.endpoint]))
        .await
        .unwrap()
}

/// Waits until the service's liveliness token answers.
pub async fn wait_alive(session: &zenoh::Session, service: &mut ServiceProcess) {
    let key = topics::ALIVE.key(&service.prefix, &["vision"]).unwrap();
    let deadline = Instant::now() + TIMEOUT;
    loop {
        service.assert_running();
        let replies = session
            .liveliness()
            .get(&key)
            .timeout(Duration::from_millis(500))
            .await
            .unwrap();
        if let Ok(Ok(reply)) =
            tokio::time::timeout(Duration::from_secs(1), replies.recv_async()).await
            && reply.result().is_ok()
        {
            return;
        }
        assert!(Instant::now() < deadline, "lfd-vision not alive on {key}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// A typed FIFO subscriber.
pub struct Sub {
    pub key: String,
    inner: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
}

impl Sub {
    pub async fn new(session: &zenoh::Session, key: String) -> Sub {
        let inner = session.declare_subscriber(key.clone()).await.unwrap();
        Sub { key, inner }
    }

    /// The next message, decoded, within [`TIMEOUT`].
    pub async fn next<T: lfd_msg::Message>(&self) -> T {
        let sample = tokio::time::timeout(TIMEOUT, self.inner.recv_async())
            .await
            .unwrap_or_else(|_| panic!("nothing on {} within {TIMEOUT:?}", self.key))
            .unwrap();
        lfd_msg::decode(&sample.payload().to_bytes()).unwrap()
    }

    /// Messages until one satisfies `pred` (within [`TIMEOUT`] overall).
    pub async fn until<T: lfd_msg::Message>(&self, mut pred: impl FnMut(&T) -> bool) -> T {
        let deadline = Instant::now() + TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let sample = tokio::time::timeout(left, self.inner.recv_async())
                .await
                .unwrap_or_else(|_| panic!("no matching message on {} in time", self.key))
                .unwrap();
            let msg: T = lfd_msg::decode(&sample.payload().to_bytes()).unwrap();
            if pred(&msg) {
                return msg;
            }
        }
    }

    /// Whether nothing arrives within `d`.
    pub async fn silent_for(&self, d: Duration) -> bool {
        tokio::time::timeout(d, self.inner.recv_async())
            .await
            .is_err()
    }
}

/// A declared publisher of one camera's frames, once the service subscribes to them.
pub async fn frame_publisher(
    session: &zenoh::Session,
    prefix: &str,
    camera: &str,
) -> zenoh::pubsub::Publisher<'static> {
    let key = topics::CAMERA_FRAME.key(prefix, &[camera]).unwrap();
    let publisher = session
        .declare_publisher(key.clone())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .unwrap();
    let deadline = Instant::now() + TIMEOUT;
    while !publisher.matching_status().await.unwrap().matching() {
        assert!(Instant::now() < deadline, "nobody subscribes to {key}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    publisher
}

/// A grey 320x240 RGB image with a red and a blue disc (radius 10) at integer centres.
pub fn image(red: Option<(i64, i64)>, blue: Option<(i64, i64)>) -> Vec<u8> {
    let mut data = vec![0u8; (W * H * 3) as usize];
    for px in data.chunks_exact_mut(3) {
        px.copy_from_slice(&[150, 150, 145]);
    }
    for (centre, rgb) in [(red, [220u8, 20, 20]), (blue, [20u8, 30, 220])] {
        let Some((cu, cv)) = centre else { continue };
        for v in 0..H as i64 {
            for u in 0..W as i64 {
                if (u - cu).pow(2) + (v - cv).pow(2) <= 100 {
                    let i = ((v * W as i64 + u) * 3) as usize;
                    data[i..i + 3].copy_from_slice(&rgb);
                }
            }
        }
    }
    data
}

/// A simulated-clock frame of `camera`.
pub fn frame(
    camera: &str,
    seq: u64,
    stamp_ns: u64,
    red: Option<(i64, i64)>,
    blue: Option<(i64, i64)>,
) -> Frame {
    Frame::rgb8(
        Header::new("test", seq, stamp_ns, ClockKind::Sim),
        camera,
        W,
        H,
        image(red, blue),
    )
    .unwrap()
}

pub async fn put(publisher: &zenoh::pubsub::Publisher<'_>, frame: &Frame) {
    publisher
        .put(lfd_msg::encode(frame).unwrap())
        .await
        .unwrap();
}

/// The health subscriber of the service.
pub async fn health_sub(session: &zenoh::Session, prefix: &str) -> Sub {
    Sub::new(session, topics::HEALTH.key(prefix, &["vision"]).unwrap()).await
}

pub fn counter(h: &Health, name: &str) -> f64 {
    h.counters.get(name).copied().unwrap_or(0.0)
}

/// `|a - b| <= 1` pixel, per coordinate.
pub fn near(a: (f64, f64), b: (i64, i64)) -> bool {
    (a.0 - b.0 as f64).abs() <= 1.0 && (a.1 - b.1 as f64).abs() <= 1.0
}
