//! The supervisor: the services of a run as child processes and what it hears of them on the
//! bus. Every command that starts services (`lfd run`, `lfd run --deploy`, the learning stages
//! of `lfd calibrate`, `lfd demos record`, `lfd train`, and `lfd eval`) sits on it.
//!
//! A [`Supervisor`] opens a zenoh session (listening on `--listen`, default a free
//! `tcp/127.0.0.1` port, or on a deployment host's network) and starts each service binary with
//! `--connect` to it and the key prefix, each in a process group of its own with its output in
//! a log file ([`process`]). It waits until each one's liveliness token is seen and its health
//! says `running` ([`pump`]), runs episodes through the simulator's episode control
//! ([`episode`]), watches the episodes' streams for stalls ([`streams`]), shows a status line or
//! a learner job's progress ([`status`]), and waits for external devices ([`external`]). A
//! child that exits or loses its liveliness is restarted while it has restarts left, else
//! reported with its exit status and the tail of its log. Stopping (at the end, on Ctrl-C or
//! SIGTERM, on an error) sends SIGTERM to each child's process group, waits, then SIGKILLs
//! what is left; a guard kills every child when this process unwinds. [`launch`] says what each
//! service is started with.
//!
//! What it is not: a command. It parses no command line but its own flags
//! ([`SuperviseArgs`]), and knows nothing of `lfd run`, the learning pipeline, deployments'
//! runners or the evaluation, which use it (this module imports none of them).

use anyhow::{Context, Result, anyhow};
use lfd_bus::BusArgs;
use lfd_deploy::{Deployment, Host, ZenohMode};
use lfd_msg::health::Health;
use lfd_msg::learner::LearnerProgress;
use lfd_msg::sim::{EpisodeStatus, SimClock};
use lfd_msg::topics;
use std::collections::{BTreeMap, HashMap};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::Sample;

pub(crate) mod episode;
pub(crate) mod external;
pub(crate) mod launch;
pub(crate) mod process;
pub(crate) mod pump;
pub(crate) mod smoke;
pub(crate) mod status;
pub(crate) mod streams;
#[cfg(test)]
mod tests;

pub(crate) use episode::outcome_name;
pub(crate) use launch::{Customise, Launch, Spec, required_edges, specs};
use process::Children;
use smoke::Smoke;
use status::JobView;
use streams::Watched;

/// The flags of every command that starts and supervises services (`run`, `calibrate`,
/// `demos record`, `train`).
#[derive(Debug, Clone, clap::Args)]
pub struct SuperviseArgs {
    /// Where the service binaries are (default: next to this executable).
    #[arg(long, value_name = "DIR")]
    pub bin_dir: Option<PathBuf>,
    /// Where the services' logs go (default: a new temporary directory, printed).
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// How long each service may take to come alive (seconds).
    #[arg(long, default_value_t = 60)]
    pub start_timeout_secs: u64,
    /// After SIGTERM, how long a service may take to stop before SIGKILL (milliseconds).
    #[arg(long, default_value_t = 5000)]
    pub stop_timeout_ms: u64,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Why the supervision stopped early.
#[derive(Debug)]
pub(crate) enum Stop {
    /// Ctrl-C or SIGTERM.
    Interrupted(&'static str),
    /// A child died; the report is printed.
    ChildDied(String),
    /// An external device (`--robot external`) was out of sight for longer than its grace.
    DeviceLost(String),
    /// Anything else.
    Error(anyhow::Error),
}

impl From<anyhow::Error> for Stop {
    fn from(e: anyhow::Error) -> Self {
        Stop::Error(e)
    }
}

pub(crate) type Fifo = zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>;

/// The supervisor: children, subscriptions and the status line (or a learner job's progress
/// bar).
pub(crate) struct Supervisor {
    /// The command, for messages (`lfd run`, `lfd calibrate`, ...).
    pub who: String,
    session: zenoh::Session,
    prefix: String,
    /// The zenoh flags of every child (where to connect, the mode).
    child_bus: Vec<String>,
    /// Services of the deployment that run on other hosts: watched through their liveliness.
    pub(crate) remote: Vec<String>,
    /// How long a service may be out of sight before it counts as dead.
    grace: Duration,
    /// Services whose liveliness token went away, and when.
    lost_since: HashMap<String, Instant>,
    log_dir: PathBuf,
    bin_dir: PathBuf,
    /// Prepended to the log files' names (a stage of `lfd run`).
    pub log_tag: String,
    pub(crate) start_timeout: Duration,
    stop_timeout: Duration,
    progress_sub: Fifo,
    /// The learner's last progress message.
    progress: Option<LearnerProgress>,
    job: Option<JobView>,
    children: Children,
    episodes_sub: Fifo,
    clock_sub: Fifo,
    health_sub: Fifo,
    alive_sub: Fifo,
    blobs_sub: Option<Fifo>,
    truth_sub: Option<Fifo>,
    interrupted: Arc<std::sync::Mutex<Option<&'static str>>>,
    statuses: Vec<EpisodeStatus>,
    clock: Option<SimClock>,
    health: BTreeMap<String, Health>,
    rate: Option<(Instant, u64, f64)>,
    tty: bool,
    status_shown: bool,
    last_status: Instant,
    pub(crate) episode_label: String,
    smoke: Smoke,
    /// External devices (not children) whose liveliness loss ends the run (`--robot external`).
    pub(crate) external_devices: Vec<String>,
    /// How long an external device may be out of sight before the run ends
    /// (`--external-grace-secs`).
    pub(crate) external_grace: Duration,
    /// The streams watched for stalls while an episode runs ([`Supervisor::watch_streams`]).
    streams: Vec<Watched>,
    /// The robot's newest tick in the running episode, from its states (the status line's
    /// tick for an external robot, which publishes no `sim/clock`).
    robot_tick: Option<u64>,
    /// The counters of this supervisor's own health (`health/lfd-run`), once it publishes one.
    own_counters: Option<Arc<std::sync::Mutex<BTreeMap<String, f64>>>>,
    own_health_task: Option<tokio::task::JoinHandle<()>>,
    /// Why the episode being waited for cannot go on (its robot was restarted).
    restart_reason: String,
    /// How many restarts each child may have (0 during the learning stages: a dead child ends
    /// the stage), and how many each had.
    pub(crate) max_restarts: u32,
    restarts: BTreeMap<&'static str, u32>,
    /// Children that died and are to be started again.
    to_restart: Vec<Spec>,
    /// The (publisher, key) edges the episodes need (checked again after a restart).
    pub(crate) edges: Vec<(&'static str, &'static str)>,
    /// The simulator was restarted during the episode being waited for.
    sim_restarted: bool,
}

/// The network of a deployment's host, for [`Supervisor::open_with`].
#[derive(Debug, Clone)]
pub(crate) struct DeployedNetwork {
    /// The supervisor's session.
    pub bus: BusArgs,
    /// The zenoh flags of the children.
    pub child_bus: Vec<String>,
    /// How long a service may be out of sight before it counts as dead.
    pub grace: Duration,
    /// The deployment's services on other hosts.
    pub remote: Vec<String>,
}

/// The supervisor's session and the children's flags on `host` (the key prefix and the shared
/// memory from `sup_bus`, the supervisor's flags).
pub(crate) fn network(
    dep: &Deployment,
    host: &Host,
    sup_bus: &BusArgs,
    supervising: bool,
    remote: &[Spec],
) -> Result<DeployedNetwork> {
    let z = &host.zenoh;
    let config = z.config.as_ref().map(|c| dep.resolve(c.get_ref()));
    let mut bus = BusArgs {
        mode: Some(match z.mode {
            ZenohMode::Peer => lfd_bus::Mode::Peer,
            ZenohMode::Client => lfd_bus::Mode::Client,
        }),
        zenoh_config: config,
        listen: z.listen.clone(),
        connect: z.connect.clone(),
        prefix: sup_bus.prefix.clone(),
        shared_memory: sup_bus.shared_memory,
    };
    let mut child_bus = vec![
        "--zenoh-mode".to_owned(),
        bus.mode.expect("set above").as_str().to_owned(),
    ];
    // The children's `--zenoh-config` (the host's, or a service's own) is in their arguments
    // (`Deployment::zenoh_config_of`).
    match z.mode {
        ZenohMode::Client => {
            for c in &z.connect {
                child_bus.extend(["--connect".to_owned(), c.clone()]);
            }
        }
        ZenohMode::Peer => {
            // The children connect to this host's supervisor session (which listens on
            // loopback unless told where), and through it to the other peers.
            if bus.listen.is_empty() {
                bus.listen.push(lfd_bus::free_loopback_endpoint()?);
            }
            child_bus.extend(["--connect".to_owned(), bus.listen[0].clone()]);
        }
    }
    Ok(DeployedNetwork {
        bus,
        child_bus,
        grace: Duration::from_secs_f64(dep.descriptor.liveliness_grace_secs),
        remote: if supervising {
            remote.iter().map(|s| s.name.to_owned()).collect()
        } else {
            Vec::new()
        },
    })
}

fn bin_dir(explicit: Option<PathBuf>) -> Result<PathBuf> {
    match explicit {
        Some(d) => Ok(d),
        None => Ok(std::env::current_exe()
            .context("locating this executable")?
            .parent()
            .ok_or_else(|| anyhow!("this executable has no directory"))?
            .to_path_buf()),
    }
}

async fn subscribe(session: &zenoh::Session, key: String) -> Result<Fifo> {
    session
        .declare_subscriber(key.clone())
        .with(zenoh::handlers::FifoChannel::new(100_000))
        .await
        .map_err(|e| anyhow!("subscribing to {key}: {e}"))
}

impl Supervisor {
    /// Opens the zenoh peer session (listening on `--listen`, default a free loopback port),
    /// the subscriptions and the signal handlers; `who` names the command in messages.
    pub(crate) async fn open(args: &SuperviseArgs, who: &str, smoke: bool) -> Result<Supervisor> {
        Self::open_with(args, who, smoke, None).await
    }

    /// As [`Supervisor::open`], or on a deployment's network (`deployed`): the session and the
    /// children's flags come from the descriptor's host.
    pub(crate) async fn open_with(
        args: &SuperviseArgs,
        who: &str,
        smoke: bool,
        deployed: Option<DeployedNetwork>,
    ) -> Result<Supervisor> {
        let bin_dir = bin_dir(args.bin_dir.clone())?;
        let log_dir = match &args.log_dir {
            Some(d) => d.clone(),
            None => std::env::temp_dir().join(format!(
                "{}-{}",
                who.replace(' ', "-"),
                std::process::id()
            )),
        };
        std::fs::create_dir_all(&log_dir)
            .with_context(|| format!("creating the log directory {}", log_dir.display()))?;
        let (bus, child_bus, grace, remote) = match deployed {
            None => {
                let mut bus = args.bus.clone();
                if bus.listen.is_empty() {
                    bus.listen.push(lfd_bus::free_loopback_endpoint()?);
                }
                let child_bus = vec!["--connect".to_owned(), bus.listen[0].clone()];
                (bus, child_bus, Duration::ZERO, Vec::new())
            }
            Some(d) => (d.bus, d.child_bus, d.grace, d.remote),
        };
        // The children share memory as the supervisor was told (`auto` decides in each).
        let mut child_bus = child_bus;
        child_bus.extend([
            "--shared-memory".to_owned(),
            args.bus.shared_memory.as_str().to_owned(),
        ]);
        let prefix = bus.prefix.clone();
        topics::check_prefix(&prefix).map_err(|e| anyhow!("--key-prefix: {e}"))?;
        let session = lfd_bus::open_async(&bus).await?;
        let config = bus.config()?;
        let mode = bus.effective_mode(&config).as_str();
        let place = match (bus.listen.as_slice(), bus.connect.as_slice()) {
            ([], []) => String::new(),
            ([], connect) => format!(" connected to {}", connect.join(", ")),
            (listen, []) => format!(" listening on {}", listen.join(", ")),
            (listen, connect) => format!(
                " listening on {}, connected to {}",
                listen.join(", "),
                connect.join(", ")
            ),
        };
        println!(
            "{who}: zenoh {mode}{place}, key prefix `{prefix}`, logs in {}",
            log_dir.display()
        );

        // Signals: Ctrl-C and SIGTERM stop the run cleanly.
        let interrupted = Arc::new(std::sync::Mutex::new(None));
        {
            use tokio::signal::unix::{SignalKind, signal};
            let flag = interrupted.clone();
            let mut int =
                signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
            let mut term =
                signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
            tokio::spawn(async move {
                let which = tokio::select! {
                    _ = int.recv() => "SIGINT",
                    _ = term.recv() => "SIGTERM",
                };
                *flag.lock().expect("signal flag") = Some(which);
            });
        }

        let key = |t: &str| format!("{prefix}/{t}");
        Ok(Supervisor {
            who: who.to_owned(),
            episodes_sub: subscribe(&session, key(topics::SIM_EPISODE.pattern)).await?,
            clock_sub: subscribe(&session, key(topics::SIM_CLOCK.pattern)).await?,
            progress_sub: subscribe(&session, key(topics::LEARNER_PROGRESS.pattern)).await?,
            health_sub: subscribe(&session, topics::HEALTH.wildcard(&prefix)?).await?,
            alive_sub: session
                .liveliness()
                .declare_subscriber(topics::ALIVE.wildcard(&prefix)?)
                // The tokens that exist already too: a token this subscriber never saw
                // appear is not reliably reported when it goes away (a service on another
                // host started before this supervisor).
                .history(true)
                .with(zenoh::handlers::FifoChannel::new(1024))
                .await
                .map_err(|e| anyhow!("subscribing to liveliness: {e}"))?,
            blobs_sub: if smoke {
                Some(subscribe(&session, topics::VISION_BLOBS.wildcard(&prefix)?).await?)
            } else {
                None
            },
            truth_sub: if smoke {
                Some(subscribe(&session, topics::SIM_GROUND_TRUTH.wildcard(&prefix)?).await?)
            } else {
                None
            },
            session,
            prefix,
            child_bus,
            remote,
            grace,
            lost_since: HashMap::new(),
            max_restarts: 0,
            restarts: BTreeMap::new(),
            to_restart: Vec::new(),
            edges: Vec::new(),
            sim_restarted: false,
            log_dir,
            bin_dir,
            log_tag: String::new(),
            start_timeout: Duration::from_secs(args.start_timeout_secs),
            stop_timeout: Duration::from_millis(args.stop_timeout_ms),
            progress: None,
            job: None,
            children: Children::default(),
            interrupted,
            statuses: Vec::new(),
            clock: None,
            health: BTreeMap::new(),
            rate: None,
            tty: std::io::stdout().is_terminal(),
            status_shown: false,
            last_status: Instant::now(),
            episode_label: "starting".into(),
            smoke: Smoke::default(),
            external_devices: Vec::new(),
            external_grace: Duration::ZERO,
            streams: Vec::new(),
            robot_tick: None,
            own_counters: None,
            own_health_task: None,
            restart_reason: String::new(),
        })
    }

    pub(crate) fn line(&mut self, text: &str) {
        if let Some(bar) = self.job.as_ref().and_then(|j| j.bar.as_ref()) {
            bar.println(text);
            return;
        }
        if self.tty && self.status_shown {
            print!("\r\x1b[K");
            self.status_shown = false;
        }
        println!("{text}");
    }

    /// Stops every service of the current stage and forgets their health, so that the next
    /// stage's readiness is judged on its own services.
    pub(crate) async fn end_stage(&mut self) {
        let who = self.who.clone();
        self.children.stop(self.stop_timeout, false, &who);
        // The stopped services' last health and liveliness messages.
        tokio::time::sleep(Duration::from_millis(300)).await;
        while let Ok(Some(_)) = self.health_sub.try_recv() {}
        while let Ok(Some(_)) = self.alive_sub.try_recv() {}
        while let Ok(Some(_)) = self.episodes_sub.try_recv() {}
        while let Ok(Some(_)) = self.clock_sub.try_recv() {}
        while let Ok(Some(_)) = self.progress_sub.try_recv() {}
        self.children.0.clear();
        self.lost_since.clear();
        self.health.clear();
        self.statuses.clear();
        self.clock = None;
        self.progress = None;
        self.log_tag.clear();
    }

    /// Reports how the supervision ended, stops everything, closes the session; the exit code.
    pub(crate) async fn finish(mut self, result: Result<(), Stop>) -> std::process::ExitCode {
        if self.tty && self.status_shown {
            println!();
        }
        if let Some(job) = self.job.take()
            && let Some(bar) = job.bar
        {
            bar.abandon();
        }
        let who = self.who.clone();
        let code = match result {
            Ok(()) => std::process::ExitCode::SUCCESS,
            Err(Stop::Interrupted(sig)) => {
                println!("{who}: {sig}: stopping the services");
                std::process::ExitCode::from(130)
            }
            Err(Stop::ChildDied(report)) => {
                eprintln!("{who}: a service died: {report}");
                eprintln!("{who}: stopping the other services");
                std::process::ExitCode::FAILURE
            }
            Err(Stop::DeviceLost(report)) => {
                eprintln!("{who}: error: {report}");
                std::process::ExitCode::FAILURE
            }
            Err(Stop::Error(e)) => {
                eprintln!("{who}: error: {e:#}");
                std::process::ExitCode::FAILURE
            }
        };
        if let Some(task) = self.own_health_task.take() {
            task.abort();
        }
        self.children.stop(self.stop_timeout, false, &who);
        let _ = self.session.close().await;
        code
    }
}
