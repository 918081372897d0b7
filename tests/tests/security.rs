//! The secure profile (`deploy/make-credentials.sh`, deploy/DEPLOY.md "Authentication and
//! access control") over loopback: `lfd router` with the profile's dictionary and access-control
//! rules, the simulator as `robot` and the expert as `controller`, each a client of the router.
//!
//! - the authorised path works: an episode runs, the simulator applies the expert's commands;
//! - a session with valid credentials of another role (`vision`, `tools`) that puts robot
//!   commands and robot states (valid ones, undecodable ones, on wildcard keys too) reaches
//!   nobody: the router drops them, the simulator and the expert never count them, a subscriber
//!   never sees them; nor can it drive the episodes or impersonate the simulator's queryable;
//! - a session without credentials, with a wrong password or an unknown user cannot join: its
//!   client open fails;
//! - a role publishes health and holds liveliness tokens only under its own services' names:
//!   another role cannot fake a service's health or its liveliness (which `lfd run` and the
//!   services supervise).

use lfd_msg::health::Health;
use lfd_msg::robot::{ControlMode, N_JOINTS, RobotCommand, RobotState};
use lfd_msg::sim::{EpisodeAction, EpisodePhase, EpisodeReply, EpisodeRequest, EpisodeStatus};
use lfd_msg::topics;
use lfd_msg::{ClockKind, Header};
use lfd_tests::{
    ChildProcess, Endpoints, TIMEOUT, TestBus, make_credentials_with, next_msg, temp_dir,
    unique_prefix,
};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What an intruder sends on the robot's keys that no service could send by mistake.
const INTRUDER_BYTES: &[u8] = b"intruder: not a message";
/// What an authorised session sends to show that undecodable messages are counted.
const AUTHORISED_BYTES: &[u8] = b"authorised: not a message either";

/// A router with the secure profile of a fresh credentials directory, for one test.
struct Secure {
    dir: PathBuf,
    router: String,
    prefix: String,
    _router: ChildProcess,
}

impl Secure {
    /// Makes the credentials and starts `lfd router` with them; returns once a `tools` session
    /// can open (the router accepts authenticated clients).
    async fn start(test: &str) -> Secure {
        Secure::start_with(test, &[]).await
    }

    /// [`Secure::start`] with more options of `make-credentials.sh`.
    async fn start_with(test: &str, options: &[&str]) -> Secure {
        let dir = temp_dir(test);
        let router = Endpoints::next();
        let prefix = unique_prefix(test);
        make_credentials_with(&dir.join("secrets"), &prefix, &router, 20_000, options);
        let dir = dir.join("secrets");
        let child = ChildProcess::spawn(
            "router",
            "lfd",
            &[
                "router".into(),
                "--zenoh-config".into(),
                dir.join("router.json5").display().to_string(),
            ],
        );
        let secure = Secure {
            dir,
            router,
            prefix,
            _router: child,
        };
        // The clients wait up to 20 s for the router to listen.
        if let Err(e) = secure.session("tools").await {
            panic!("a tools session did not open: {e}");
        }
        secure
    }

    /// The client configuration of `role`.
    fn config(&self, role: &str) -> PathBuf {
        self.dir.join(format!("{role}.json5"))
    }

    /// A client session with `role`'s credentials.
    async fn session(&self, role: &str) -> Result<TestBus, String> {
        TestBus::client(&self.config(role), &self.router, &self.prefix).await
    }

    /// Starts a service binary with `role`'s credentials.
    fn spawn(&self, name: &str, bin: &str, role: &str, args: &[&str]) -> ChildProcess {
        let mut all: Vec<String> = args.iter().map(|s| (*s).to_owned()).collect();
        all.extend([
            "--zenoh-config".into(),
            self.config(role).display().to_string(),
            "--key-prefix".into(),
            self.prefix.clone(),
            "--health-period-ms".into(),
            "200".into(),
        ]);
        ChildProcess::spawn(name, bin, &all)
    }
}

type RawSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// Every sample already received: (key, payload).
fn drain(sub: &RawSubscriber) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    while let Ok(Some(s)) = sub.try_recv() {
        out.push((
            s.key_expr().as_str().to_owned(),
            s.payload().to_bytes().to_vec(),
        ));
    }
    out
}

/// The source named in a payload's header, if it decodes as `T`.
fn source<T: lfd_msg::Message>(bytes: &[u8]) -> Option<String> {
    lfd_msg::decode::<T>(bytes)
        .ok()
        .map(|m| m.header().source.clone())
}

/// The next health message of a service at most `timeout` away.
async fn next_health(sub: &RawSubscriber, timeout: Duration) -> Health {
    next_msg::<Health>(sub, timeout)
        .await
        .expect("a health message")
}

/// A health message published after this call: the queued ones dropped, then the second
/// one to arrive (the first may have been on its way already).
async fn settled(sub: &RawSubscriber) -> Health {
    drain(sub);
    next_health(sub, TIMEOUT).await;
    next_health(sub, TIMEOUT).await
}

/// Health messages until `done` holds for one (at most [`TIMEOUT`]); that one.
async fn health_until(sub: &RawSubscriber, what: &str, done: impl Fn(&Health) -> bool) -> Health {
    let deadline = Instant::now() + TIMEOUT;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match next_msg::<Health>(sub, left).await {
            Some(h) if done(&h) => return h,
            Some(_) => {}
            None => panic!("no health message with {what} within {TIMEOUT:?}"),
        }
    }
}

/// Puts raw `bytes` on `key` from `bus` once a subscriber matches (what is put before the
/// session knows a subscriber is dropped by the session itself, which would prove nothing).
async fn put_matched(bus: &TestBus, key: &str, bytes: Vec<u8>) {
    let publisher = bus.matched_publisher(key, TIMEOUT).await;
    publisher.put(bytes).await.expect("a put");
}

/// A liveliness query of `bus` answered by the router: the router has handled what the
/// session sent before it.
async fn round_trip(bus: &TestBus) {
    let replies = bus
        .session
        .liveliness()
        .get(bus.key(topics::ALIVE, &["sim"]))
        .timeout(Duration::from_secs(10))
        .await
        .expect("a liveliness query");
    while replies.recv_async().await.is_ok() {}
}

/// Every reply to an episode-control status query from `bus` (at most `timeout`): decoded
/// replies, or the text of the others.
async fn status_replies(bus: &TestBus, timeout: Duration) -> Vec<Result<EpisodeReply, String>> {
    let req = EpisodeRequest::new(bus.header(), EpisodeAction::Status);
    let replies = bus
        .session
        .get(bus.key(topics::SIM_EPISODE_CONTROL, &[]))
        .payload(lfd_msg::encode(&req).unwrap())
        .timeout(timeout)
        .await
        .expect("a query");
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        out.push(match reply.result() {
            Ok(s) => lfd_msg::decode::<EpisodeReply>(&s.payload().to_bytes())
                .map_err(|e| format!("undecodable reply: {e}")),
            Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
        });
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_the_controller_commands_and_only_the_robot_publishes_states() {
    let secure = Secure::start("acl_roles").await;
    let watch = secure.session("tools").await.expect("a tools session");
    let sup = secure
        .session("supervisor")
        .await
        .expect("a supervisor session");
    let sim_health = watch.subscribe(&watch.key(topics::HEALTH, &["sim"])).await;
    let expert_health = watch
        .subscribe(&watch.key(topics::HEALTH, &["expert"]))
        .await;
    let episodes = watch.subscribe(&watch.key(topics::SIM_EPISODE, &[])).await;
    let commands = watch
        .subscribe(&watch.key(topics::ROBOT_COMMAND, &[]))
        .await;
    let states = watch.subscribe(&watch.key(topics::ROBOT_STATE, &[])).await;

    // The authorised path: the expert as `controller`, the simulator as `robot`.
    let mut expert = secure.spawn(
        "expert",
        "lfd-expert",
        "controller",
        &["--task", "obstacle"],
    );
    let mut sim = secure.spawn(
        "sim",
        "lfd-sim",
        "robot",
        &["--scene", "obstacle", "--lockstep"],
    );
    for (name, child) in [("expert", &mut expert), ("sim", &mut sim)] {
        let ok = watch.wait_alive(name, TIMEOUT).await && watch.wait_running(name, TIMEOUT).await;
        assert!(ok && child.is_running(), "{name}:\n{}", child.log());
    }
    assert!(
        watch.wait_matched("expert", "robot/command", TIMEOUT).await,
        "the expert never saw the simulator's command subscriber:\n{}",
        expert.log()
    );
    let reply = sup.episode(&sup.reset(1)).await.expect("a reset reply");
    let number = reply.status.episode;
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let st = next_msg::<EpisodeStatus>(&episodes, left)
            .await
            .unwrap_or_else(|| panic!("episode {number} did not end:\n{}", sim.log()));
        if st.episode == number && st.phase == EpisodePhase::Ended {
            break;
        }
    }
    let h = health_until(&sim_health, "commands applied", |h| {
        h.counters.get("commands_applied").copied().unwrap_or(0.0) > 100.0
    })
    .await;
    println!(
        "the simulator applied {} commands of the expert",
        h.counters["commands_applied"]
    );
    let seen_commands = drain(&commands);
    let seen_states = drain(&states);
    assert!(seen_commands.len() > 100 && seen_states.len() > 100);
    // Quiet now (the episode ended): the counters to compare with, from health messages
    // published after the end (the queued ones may be older).
    let sim_before = settled(&sim_health).await;
    let expert_before = settled(&expert_health).await;
    let applied = sim_before.counters["commands_applied"];

    // Intruders: valid credentials of roles that may not publish on the robot's keys.
    let command_key = watch.key(topics::ROBOT_COMMAND, &[]);
    let state_key = watch.key(topics::ROBOT_STATE, &[]);
    let p = &secure.prefix;
    for role in ["vision", "tools"] {
        let intruder = secure.session(role).await.expect("an intruder session");
        let header = Header::new("intruder", 0, lfd_msg::wall_clock_ns(), ClockKind::Sim);
        let hold = RobotCommand::hold(header.clone(), 0);
        let push = RobotCommand {
            header: header.clone(),
            tick: 0,
            mode: ControlMode::JointVelocity,
            values: vec![0.5; N_JOINTS],
        };
        let state = RobotState::at_rest(
            header.clone(),
            0,
            ControlMode::Hold,
            [0.0; N_JOINTS],
            [0.5, 0.0, 0.3],
        );
        for bytes in [
            lfd_msg::encode(&hold).unwrap(),
            lfd_msg::encode(&push).unwrap(),
            INTRUDER_BYTES.to_vec(),
        ] {
            put_matched(&intruder, &command_key, bytes).await;
        }
        for bytes in [lfd_msg::encode(&state).unwrap(), INTRUDER_BYTES.to_vec()] {
            put_matched(&intruder, &state_key, bytes).await;
        }
        // Keys with wildcards reach every subscriber they intersect: the rules allow no role
        // a put on them.
        for key in [
            format!("{p}/robot/*"),
            format!("{p}/robot/**"),
            format!("{p}/**"),
            "**".to_owned(),
        ] {
            put_matched(&intruder, &key, INTRUDER_BYTES.to_vec()).await;
        }
        // Nor can it drive the episodes...
        let replies = status_replies(&intruder, Duration::from_secs(3)).await;
        assert!(
            replies.iter().all(|r| r.is_err()),
            "{role} got episode-control replies: {replies:?}"
        );
        // ... or stand in for the simulator's queryable.
        let fake = intruder
            .session
            .declare_queryable(intruder.key(topics::SIM_EPISODE_CONTROL, &[]))
            .callback(|q| {
                let _ = zenoh::Wait::wait(q.reply(q.key_expr().clone(), INTRUDER_BYTES.to_vec()));
            })
            .await
            .expect("declaring a queryable (the router drops the declaration)");
        round_trip(&intruder).await;
        let replies = status_replies(&sup, Duration::from_secs(10)).await;
        assert_eq!(replies.len(), 1, "{replies:?}");
        let status = replies[0].as_ref().expect("the simulator's reply");
        assert_eq!(status.status.episode, number);
        drop(fake);
        round_trip(&intruder).await;
    }

    // What the authorised roles send does arrive: an undecodable command from a controller
    // and an undecodable state from a robot are counted as rejected.
    let controller = secure.session("controller").await.expect("a session");
    put_matched(&controller, &command_key, AUTHORISED_BYTES.to_vec()).await;
    let robot = secure.session("robot").await.expect("a session");
    put_matched(&robot, &state_key, AUTHORISED_BYTES.to_vec()).await;
    let sim_after = health_until(&sim_health, "the controller's rejected command", |h| {
        h.rejected > sim_before.rejected
    })
    .await;
    let expert_after = health_until(&expert_health, "the robot's rejected state", |h| {
        h.rejected > expert_before.rejected
    })
    .await;
    // Two more reports each: nothing else arrives late.
    let mut sim_last = sim_after;
    let mut expert_last = expert_after;
    for _ in 0..2 {
        sim_last = next_health(&sim_health, TIMEOUT).await;
        expert_last = next_health(&expert_health, TIMEOUT).await;
    }
    assert_eq!(
        sim_last.rejected,
        sim_before.rejected + 1,
        "the simulator rejected more than the controller's one undecodable command: {:?}",
        sim_last.recent_rejections
    );
    assert_eq!(
        expert_last.rejected,
        expert_before.rejected + 1,
        "the expert rejected more than the robot's one undecodable state: {:?}",
        expert_last.recent_rejections
    );
    assert_eq!(
        sim_last.counters["commands_applied"], applied,
        "the simulator applied commands after the episode"
    );
    for key in sim_last
        .rejected_by_key
        .keys()
        .chain(expert_last.rejected_by_key.keys())
    {
        assert!(
            *key == command_key || *key == state_key,
            "a rejection on {key}"
        );
    }
    // A subscriber of the robot's keys (through the router, as the services) saw the
    // authorised messages and none of the intruders'.
    let commands_now = drain(&commands);
    let states_now = drain(&states);
    for (what, seen) in [("command", &commands_now), ("state", &states_now)] {
        assert!(
            seen.iter().any(|(_, b)| b == AUTHORISED_BYTES),
            "the authorised undecodable {what} was not seen: {seen:?}"
        );
        for (key, bytes) in seen.iter() {
            assert_ne!(bytes, INTRUDER_BYTES, "an intruder's {what} on {key}");
        }
    }
    for (key, bytes) in seen_commands.iter().chain(&commands_now) {
        assert_ne!(
            source::<RobotCommand>(bytes).as_deref(),
            Some("intruder"),
            "{key}"
        );
    }
    for (key, bytes) in seen_states.iter().chain(&states_now) {
        assert_ne!(
            source::<RobotState>(bytes).as_deref(),
            Some("intruder"),
            "{key}"
        );
    }
    assert!(expert.is_running() && sim.is_running());
}

/// The liveliness tokens under `prefix/alive/*` the router knows, by name.
async fn alive_names(bus: &TestBus) -> Vec<String> {
    let replies = bus
        .session
        .liveliness()
        .get(format!("{}/alive/*", bus.prefix))
        .timeout(Duration::from_secs(10))
        .await
        .expect("a liveliness query");
    let mut names = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(s) = reply.result() {
            names.push(
                s.key_expr()
                    .as_str()
                    .rsplit('/')
                    .next()
                    .unwrap_or("")
                    .to_owned(),
            );
        }
    }
    names.sort();
    names
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_role_publishes_health_and_holds_liveliness_only_under_its_own_names() {
    // vision's services: `vision` and a camera driver named `cam-driver` (--names).
    let secure = Secure::start_with("acl_names", &["--names", "vision=vision,cam-driver"]).await;
    let watch = secure.session("tools").await.expect("a tools session");
    let p = secure.prefix.clone();
    let health = watch.subscribe(&format!("{p}/health/*")).await;
    let alive = watch
        .session
        .liveliness()
        .declare_subscriber(format!("{p}/alive/*"))
        .await
        .expect("a liveliness subscriber");

    // Impersonations first, then the role's own names, from the same sessions: the router
    // handles a session's messages in order, so once the own ones arrived the others would
    // have.
    let mut tokens = Vec::new();
    let mut sessions = Vec::new();
    for (role, others, own) in [
        (
            "vision",
            &["sim", "policy", "expert", "recorder"][..],
            &["vision", "cam-driver"][..],
        ),
        ("learner", &["sim", "vision"][..], &["learner"][..]),
        // `lfd run`'s own name: its health comes after its impersonations, last of all.
        ("supervisor", &["sim", "policy"][..], &["lfd-run"][..]),
    ] {
        let bus = secure.session(role).await.expect("a session");
        let impersonated = others.iter().map(|n| (n, INTRUDER_BYTES.to_vec()));
        let owned = own
            .iter()
            .map(|n| (n, format!("{role}: own health").into_bytes()));
        for (name, bytes) in impersonated.chain(owned) {
            tokens.push(
                bus.session
                    .liveliness()
                    .declare_token(format!("{p}/alive/{name}"))
                    .await
                    .expect("declaring a token (the router drops another role's)"),
            );
            put_matched(&bus, &format!("{p}/health/{name}"), bytes).await;
        }
        round_trip(&bus).await;
        sessions.push(bus);
    }
    // Every role's own health arrived (each after its impersonations): any impersonation that
    // got through would be here too.
    let own = ["cam-driver", "learner", "lfd-run", "vision"];
    let deadline = Instant::now() + TIMEOUT;
    let mut seen_health: Vec<(String, Vec<u8>)> = Vec::new();
    while seen_health.len() < own.len() && Instant::now() < deadline {
        seen_health.extend(drain(&health));
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    seen_health.extend(drain(&health));
    let mut health_names: Vec<String> = seen_health
        .iter()
        .map(|(k, _)| k.rsplit('/').next().unwrap_or("").to_owned())
        .collect();
    health_names.sort();
    assert_eq!(health_names, own, "{seen_health:?}");
    assert!(seen_health.iter().all(|(_, b)| b != INTRUDER_BYTES));

    let mut seen_alive = Vec::new();
    while let Ok(Some(s)) = alive.try_recv() {
        seen_alive.push(
            s.key_expr()
                .as_str()
                .rsplit('/')
                .next()
                .unwrap_or("")
                .to_owned(),
        );
    }
    seen_alive.sort();
    assert_eq!(seen_alive, own, "liveliness tokens announced");
    assert_eq!(
        alive_names(&watch).await,
        own,
        "liveliness tokens the router answers for"
    );
    drop(tokens);
    drop(sessions);
}

/// A client configuration for `router` without credentials, waiting at most 3 s.
fn anonymous_config(dir: &Path, router: &str) -> PathBuf {
    let path = dir.join("anonymous.json5");
    std::fs::write(
        &path,
        format!(
            "{{ mode: \"client\", connect: {{ endpoints: [\"{router}\"], timeout_ms: 3000, \
             exit_on_failure: true }}, scouting: {{ multicast: {{ enabled: false }} }} }}"
        ),
    )
    .unwrap();
    path
}

/// `role`'s configuration with its user and password replaced, waiting at most 3 s.
fn forged_config(secure: &Secure, role: &str, user: &str, password: &str) -> PathBuf {
    let text = std::fs::read_to_string(secure.config(role)).unwrap();
    let line = text
        .lines()
        .find(|l| l.contains("usrpwd"))
        .expect("the usrpwd line")
        .to_owned();
    let forged = text
        .replace(
            &line,
            &format!("    auth: {{ usrpwd: {{ user: \"{user}\", password: \"{password}\" }} }},"),
        )
        .replace("timeout_ms: 20000", "timeout_ms: 3000");
    assert_ne!(forged, text);
    let path = secure.dir.join(format!("forged-{role}-{user}.json5"));
    std::fs::write(&path, forged).unwrap();
    path
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_without_valid_credentials_cannot_join() {
    let secure = Secure::start("acl_join").await;
    let dict = std::fs::read_to_string(secure.dir.join("dictionary.txt")).unwrap();
    let vision_password = dict
        .lines()
        .find_map(|l| l.strip_prefix("vision:"))
        .expect("vision's password")
        .to_owned();
    let cases = [
        (
            "no credentials",
            anonymous_config(&secure.dir, &secure.router),
        ),
        (
            "a wrong password",
            forged_config(&secure, "vision", "vision", "0123456789abcdef"),
        ),
        (
            "another role's password",
            forged_config(&secure, "vision", "robot", &vision_password),
        ),
        (
            "an unknown user",
            forged_config(&secure, "vision", "intruder", &vision_password),
        ),
    ];
    for (what, config) in &cases {
        match TestBus::client(config, &secure.router, &secure.prefix).await {
            Ok(_) => panic!("a client with {what} joined the router"),
            Err(e) => {
                println!("{what}: {e}");
                assert!(e.contains("cannot open the zenoh session"), "{what}: {e}");
            }
        }
    }
    // The same configuration with the right password joins (the forgery is what fails).
    let right = forged_config(&secure, "vision", "vision", &vision_password);
    let vision = TestBus::client(&right, &secure.router, &secure.prefix)
        .await
        .expect("the right password joins");
    // A peer without credentials opens (a peer does not wait for its `connect` endpoints),
    // keeps retrying in the background and receives nothing; a tools client receives what the
    // vision session publishes.
    let peer_args = lfd_bus::BusArgs {
        mode: Some(lfd_bus::Mode::Peer),
        connect: vec![secure.router.clone()],
        ..lfd_bus::BusArgs::default()
    };
    let peer = TestBus {
        session: lfd_bus::open_async(&peer_args)
            .await
            .expect("a peer opens without its connect endpoint"),
        prefix: secure.prefix.clone(),
        endpoint: secure.router.clone(),
    };
    let key = vision.key(topics::VISION_PIXEL_STATE, &[]);
    let at_peer = peer.subscribe(&key).await;
    let tools = secure.session("tools").await.expect("a tools session");
    let at_tools = tools.subscribe(&key).await;
    put_matched(&vision, &key, AUTHORISED_BYTES.to_vec()).await;
    let got = tokio::time::timeout(TIMEOUT, at_tools.recv_async())
        .await
        .expect("the tools client receives the put")
        .expect("a sample");
    assert_eq!(got.payload().to_bytes().as_ref(), AUTHORISED_BYTES);
    round_trip(&vision).await;
    round_trip(&tools).await;
    assert!(
        drain(&at_peer).is_empty(),
        "the peer without credentials received a sample"
    );
}
