//! Faults during lockstep episodes of `lfd run` (issue #14): each service killed with SIGKILL
//! in turn, and a frozen one (SIGSTOP). `lfd run` reports which service died and how, restarts
//! it (`--restarts`, default 3), and the episode goes on: while the controller or lfd-vision is
//! down the simulator waits, holds the arm at its lockstep timeout, and resumes with the
//! restarted service's commands. A killed simulator cannot resume its episode: that episode
//! ends as aborted, the next one starts on the restarted simulator. (`--restarts 0`, a dead
//! service ends the run: `cli.rs`.)

use lfd_msg::robot::{ControlMode, RobotState};
use lfd_msg::topics;
use lfd_msg::vision::PixelState;
use lfd_tasks::{Recipe, Task};
use lfd_tests::{
    ChildProcess, Endpoints, TestBus, decode_all, poll, process_exists, temp_dir, unique_prefix,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The pids `lfd run` printed for the service `name`, in start order.
fn pids(log: &str, name: &str) -> Vec<u32> {
    let marker = format!("started {name} as ");
    log.lines()
        .filter(|l| l.contains(&marker))
        .filter_map(|l| {
            l.split(" pid ")
                .nth(1)?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .collect()
}

fn signal(pid: u32, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args(["-s", sig, &pid.to_string()])
        .status()
        .expect("kill")
        .success();
    assert!(ok, "kill -s {sig} {pid}");
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// A cache for `lfd run obstacle --policy im+cs`: robot_sim's scripted demonstrations and the
/// model trained on them.
fn obstacle_cache() -> PathBuf {
    let dir = temp_dir("faults_cache");
    let (data, _) = robot_sim::demos::obstacle::demonstrations(0).expect("demonstrations");
    data.save(&dir.join("obstacle.dataset"))
        .expect("saving the dataset");
    let model = lfd_tasks::train(&[data], &Recipe::default_for(Task::Obstacle), &mut |_| {})
        .expect("training");
    model
        .save(&dir.join("obstacle.model"))
        .expect("saving the model");
    dir
}

/// `lfd run TASK ARGS --episodes N --lockstep` listening on an endpoint of its own, and a test
/// session connected to it.
struct Run {
    lfd: ChildProcess,
    bus: TestBus,
    states: lfd_tests::Fifo,
    /// Every state received, and the number of episodes they span.
    all: Vec<RobotState>,
    episodes: usize,
}

impl Run {
    async fn start(test: &str, task: &str, episodes: u64, extra: &[&str]) -> Run {
        let prefix = unique_prefix(test);
        let endpoint = Endpoints::next();
        let mut args: Vec<String> = [
            "run",
            task,
            "--episodes",
            &episodes.to_string(),
            "--lockstep",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        args.extend([
            "--listen".into(),
            endpoint.clone(),
            "--key-prefix".into(),
            prefix.clone(),
        ]);
        let mut lfd = ChildProcess::spawn("lfd", "lfd", &args);
        assert!(
            poll(Duration::from_secs(120), || lfd
                .log()
                .contains("zenoh peer")
                .then_some(()))
            .is_some(),
            "lfd run did not start:\n{}",
            lfd.log()
        );
        assert!(lfd.is_running(), "{}", lfd.log());
        let bus = TestBus::connect(&endpoint, &prefix).await;
        let states = bus.subscribe(&bus.key(topics::ROBOT_STATE, &[])).await;
        Run {
            lfd,
            bus,
            states,
            all: Vec::new(),
            episodes: 0,
        }
    }

    /// Waits until `text` is in the log.
    fn wait_log(&mut self, text: &str, timeout: Duration) {
        let found = poll(timeout, || self.lfd.log().contains(text).then_some(()));
        assert!(
            found.is_some(),
            "no `{text}` in lfd run's output:\n{}",
            self.lfd.log()
        );
    }

    /// Takes in the states received; returns the number of episodes seen (a state whose tick
    /// is not above the previous one's starts an episode).
    fn take(&mut self) -> usize {
        for st in decode_all::<RobotState>(&self.states) {
            if self.all.last().is_none_or(|p| st.tick <= p.tick) {
                self.episodes += 1;
            }
            self.all.push(st);
        }
        self.episodes
    }

    /// Waits for a state of tick >= `tick` in the `episode`-th episode seen; the index of that
    /// state in `all`.
    async fn wait_tick(&mut self, episode: usize, tick: u64, timeout: Duration) -> usize {
        let deadline = Instant::now() + timeout;
        loop {
            let n = self.take();
            if n == episode && self.all.last().is_some_and(|s| s.tick >= tick) {
                return self.all.len() - 1;
            }
            assert!(
                n <= episode && Instant::now() < deadline,
                "no state of tick {tick} in episode {episode} (seen {n} episodes); log:\n{}",
                self.lfd.log()
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Prints what `lfd run` said about the services and the episodes (shown with
    /// `--nocapture`).
    fn print_log(&self) {
        for line in self.lfd.log().lines().filter(|l| {
            [
                "died",
                "restart",
                "running again",
                "episode",
                "lost its liveliness",
                "cannot resume",
            ]
            .iter()
            .any(|w| l.contains(w))
        }) {
            eprintln!("    {line}");
        }
    }

    /// Waits for `lfd run` to end, prints its log's summary lines and checks it succeeded;
    /// its whole output.
    fn finish(&mut self, timeout: Duration) -> String {
        let status = self
            .lfd
            .wait_timeout(timeout)
            .unwrap_or_else(|| panic!("lfd run did not finish:\n{}", self.lfd.log()));
        self.print_log();
        let log = self.lfd.log();
        assert!(status.success(), "{status:?}\n{log}");
        log
    }

    /// The newest pid of `name`.
    fn pid(&self, name: &str) -> u32 {
        *pids(&self.lfd.log(), name)
            .last()
            .unwrap_or_else(|| panic!("no pid of {name}:\n{}", self.lfd.log()))
    }
}

/// lfd-sim's default `--lockstep-timeout-ms`: how long a lockstep tick waits for its command
/// before the simulator holds.
const LOCKSTEP_TIMEOUT: Duration = Duration::from_millis(2000);

/// Kills (or freezes, `sig`) `name` at tick >= 25 of the running episode, then checks that
/// `lfd run` names it and restarts it, and that the episode goes on; for the controller
/// (`controller`), that the arm held meanwhile (or, after a restart quicker than the lockstep
/// timeout, that the simulator waited for the new controller) and is commanded again after.
async fn fault_and_recover(
    run: &mut Run,
    episode: usize,
    name: &str,
    sig: &str,
    report: &str,
    controller: bool,
) {
    let at = run.wait_tick(episode, 25, Duration::from_secs(120)).await;
    let moving = run.all[at].clone();
    let old = run.pid(name);
    let killed_at = Instant::now();
    signal(old, sig);
    run.wait_log(
        &format!("restarting {name} (restart"),
        Duration::from_secs(60),
    );
    run.wait_log(
        &format!("{name} is running again"),
        Duration::from_secs(120),
    );
    let down = killed_at.elapsed();
    let log = run.lfd.log();
    assert!(
        log.contains(&format!("a service died: {name} (pid {old})")),
        "{log}"
    );
    assert!(log.contains(report), "no `{report}`:\n{log}");
    assert!(
        !process_exists(old),
        "the old {name} (pid {old}) is still there"
    );
    let new = run.pid(name);
    assert_ne!(new, old);
    // While it was down: states held (mode hold, watchdog flag), the arm slowing or still.
    let end = run
        .wait_tick(episode, moving.tick + 40, Duration::from_secs(120))
        .await;
    let after = &run.all[at + 1..=end];
    if !controller {
        return;
    }
    let held: Vec<&RobotState> = after.iter().filter(|s| s.watchdog_hold).collect();
    if held.is_empty() {
        // The restarted controller answered the waiting tick before the lockstep timeout:
        // the simulator waited for it, so no tick was stepped without a command. That is only
        // possible if the restart was quicker than the timeout (a margin for the log's latency).
        assert!(
            down < LOCKSTEP_TIMEOUT + Duration::from_millis(500),
            "no state held by the lockstep timeout although {name} was down for {down:?} \
             after SIG{sig}"
        );
        assert!(
            after.iter().all(|s| s.mode != ControlMode::Hold),
            "a state in hold without the lockstep timeout's flag"
        );
        return;
    }
    let mut previous = max_abs(&moving.dq_rad_per_sec);
    for s in &held {
        assert_eq!(s.mode, ControlMode::Hold, "tick {}", s.tick);
        let speed = max_abs(&s.dq_rad_per_sec);
        assert!(
            speed <= previous + 1e-3,
            "tick {}: the arm sped up while held",
            s.tick
        );
        previous = speed;
    }
    // And after the restart the controller commands it again.
    let last_held = held.last().expect("held").tick;
    assert!(
        after.iter().any(|s| s.tick > last_held && !s.watchdog_hold),
        "no commanded state after the restart"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_policy_server_and_simulator_are_restarted_and_the_episodes_go_on() {
    let cache = obstacle_cache();
    let cache_arg = cache.display().to_string();
    let mut run = Run::start(
        "faults_policy_sim",
        "obstacle",
        3,
        &["--policy", "im+cs", "--cache", &cache_arg],
    )
    .await;
    // Episode 1: the policy server is killed; the episode goes on to its own end.
    fault_and_recover(&mut run, 1, "policy", "KILL", "signal: 9", true).await;
    run.wait_log("episode 1 (seed 1): ", Duration::from_secs(300));
    let log = run.lfd.log();
    let line = log
        .lines()
        .find(|l| l.contains("episode 1 (seed 1): "))
        .expect("line");
    assert!(!line.contains("Aborted"), "{line}");
    // Episode 2: the simulator is killed: aborted; episode 3 runs on the new simulator.
    run.wait_tick(2, 25, Duration::from_secs(120)).await;
    let sim = run.pid("sim");
    signal(sim, "KILL");
    run.wait_log("restarting sim (restart 1 of 3)", Duration::from_secs(60));
    run.wait_log("sim is running again", Duration::from_secs(120));
    run.wait_log("episode 2 (seed 2): Aborted", Duration::from_secs(60));
    let log = run.finish(Duration::from_secs(400));
    assert!(log.contains("cannot resume"), "{log}");
    let line = log
        .lines()
        .find(|l| l.contains("episode 3 (seed 3): "))
        .expect("episode 3");
    assert!(!line.contains("Aborted"), "{line}");
    assert!(
        log.contains("3 episode(s)") && log.contains("services restarted: policy 1, sim 1"),
        "{log}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn peg_in_hole_survives_a_killed_vision_and_a_killed_controller() {
    let mut run = Run::start("faults_peg", "peg-in-hole", 2, &["--policy", "expert"]).await;
    // The expert steers by the scene truth, so it goes on without lfd-vision (counting pixel
    // state timeouts); the restarted lfd-vision tracks the frames again.
    let pixels = run
        .bus
        .subscribe(&run.bus.key(topics::VISION_PIXEL_STATE, &[]))
        .await;
    fault_and_recover(&mut run, 1, "vision", "KILL", "signal: 9", false).await;
    let _ = decode_all::<PixelState>(&pixels);
    let fresh = poll(Duration::from_secs(60), || {
        decode_all::<PixelState>(&pixels)
            .into_iter()
            .find(|p| p.x_px.is_some())
    });
    assert!(
        fresh.is_some(),
        "no pixel state from the restarted lfd-vision"
    );
    fault_and_recover(&mut run, 2, "expert", "KILL", "signal: 9", true).await;
    let log = run.finish(Duration::from_secs(400));
    for line in log
        .lines()
        .filter(|l| l.contains(" (seed ") && l.contains("ticks"))
    {
        assert!(!line.contains("Aborted"), "{line}");
    }
    assert!(
        log.contains("services restarted: expert 1, vision 1"),
        "{log}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frozen_controller_is_detected_by_its_liveliness_replaced_and_the_episode_goes_on() {
    let mut run = Run::start("faults_frozen", "obstacle", 1, &["--policy", "expert"]).await;
    fault_and_recover(
        &mut run,
        1,
        "expert",
        "STOP",
        "lost its liveliness; process: still running (frozen or disconnected)",
        true,
    )
    .await;
    let log = run.finish(Duration::from_secs(300));
    assert!(log.contains("episode 1 (seed 1): Success"), "{log}");
}
