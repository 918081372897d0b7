//! `lfd`: the command line of the Bayesian policy imitation system.
//!
//! It links neither MuJoCo nor OpenCV (the simulator and the tracker live in the `lfd-sim` and
//! `lfd-vision` service binaries), so that `lfd doctor` can run, and say what to do, on a
//! machine where they are missing. `lfd run` starts and supervises the services (with the
//! scripted expert or the learned policy); `lfd calibrate`, `lfd demos record` and `lfd train`
//! run the learning stages through lfd-learner; `lfd topic` inspects the wire; `lfd record` and
//! `lfd replay` write and replay MCAP recordings of it; `lfd view` shows it live in Foxglove and
//! `lfd export-foxglove` turns a recording into a file the Foxglove app shows; `lfd run --deploy FILE` runs one
//! machine's part of a launch descriptor and `lfd router` is the zenoh router of deployments
//! over several machines.

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod bgmm;
mod cache;
mod deploy;
mod doctor;
mod eval;
mod figures;
mod pipeline;
mod record;
mod router;
mod run;
mod run_args;
mod supervisor;
mod topic;
mod watch;

#[derive(Debug, Parser)]
#[command(
    name = "lfd",
    version,
    about = "Bayesian GMM policy imitation for robots"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check the environment: MuJoCo, headless EGL, OpenCV, zenoh on loopback.
    Doctor,
    /// Run a task's services as separate processes and supervise them: episodes, outcomes,
    /// health.
    Run(run_args::RunArgs),
    /// A zenoh router for deployments over several machines (loopback only unless given the
    /// addresses to listen on).
    Router(router::RouterArgs),
    /// Evaluate the learned policies through the services: `eval peg-in-hole` (the paper's
    /// Table I), `eval obstacle`, `eval wiping` (Fig. 8), `eval all`: every combination on the
    /// same trials, with results, report and plots (`--workers N` pipelines in parallel).
    Eval(eval::EvalArgs),
    /// Calibrate the peg-in-hole cameras: random motion under lfd-sim and lfd-vision, fitted
    /// by lfd-learner into the cache (`calibration.model`).
    Calibrate(pipeline::CalibrateArgs),
    /// Demonstrations of the scripted expert, recorded by lfd-learner: `record TASK`.
    Demos {
        #[command(subcommand)]
        command: pipeline::DemosCommand,
    },
    /// Train a task's model from its cached demonstrations with lfd-learner (`{task}.model`).
    Train(pipeline::TrainArgs),
    /// The topic contract and what is on the wire: `list`, `echo`, `hz`.
    Topic {
        #[command(subcommand)]
        command: topic::TopicCommand,
    },
    /// Record topics into an MCAP file (a channel per key, cbor messages, a JSON Schema per
    /// message type); prints per-topic counts and MB at the end.
    Record(record::RecordArgs),
    /// Publish an MCAP recording again, in its recorded timing scaled by --rate (`--view`:
    /// and show it in Foxglove).
    Replay(record::ReplayArgs),
    /// The live view: a Foxglove WebSocket server (loopback, port 8765) showing the cameras
    /// with the tracked blobs, the arm, the scene and the policy's uncertainty from the bus.
    View(lfd_view::live::ViewArgs),
    /// Rewrite an `lfd record` MCAP file for the Foxglove app: the raw CBOR channels as they
    /// were, and beside them the live view's channels (images, annotations, transforms, ...).
    ExportFoxglove(record::ExportArgs),
    /// The smoke demo: an alias of `lfd run smoke` (same flags).
    Demo {
        /// Flags of `lfd run smoke`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Fit and query Bayesian GMMs
    Bgmm(bgmm::BgmmArgs),
    /// Compute and draw the paper's didactic Figs. 1-5 (PNG) and print their numbers.
    Figures(figures::FiguresArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result: Result<()> = match cli.command {
        Command::Doctor => {
            if doctor::run() {
                Ok(())
            } else {
                return ExitCode::FAILURE;
            }
        }
        Command::Run(args) => return exit_code(run_command(args)),
        Command::Eval(args) => return exit_code(eval::run(args)),
        Command::Calibrate(args) => return exit_code(pipeline::calibrate(args)),
        Command::Demos {
            command: pipeline::DemosCommand::Record(args),
        } => return exit_code(pipeline::record(args)),
        Command::Train(args) => return exit_code(pipeline::train(args)),
        Command::Demo { args } => {
            let argv = ["lfd", "run", "smoke"]
                .into_iter()
                .map(String::from)
                .chain(args);
            match Cli::parse_from(argv).command {
                Command::Run(args) => return exit_code(run_command(args)),
                _ => unreachable!("parsed as `lfd run`"),
            }
        }
        Command::Topic { command } => topic::run(command),
        Command::Router(args) => router::run(args),
        Command::Record(args) => record::record(args),
        Command::Replay(args) => record::replay(args),
        Command::View(args) => runtime().and_then(|r| r.block_on(lfd_view::live::run(args))),
        Command::ExportFoxglove(args) => record::export_foxglove(args),
        Command::Bgmm(args) => bgmm::run(args),
        Command::Figures(args) => figures::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // The whole chain of causes on one line, no backtrace: these are user errors.
            eprintln!("lfd: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `lfd run`: this machine's part of a deployment with `--deploy`, else the task's services.
fn run_command(args: run_args::RunArgs) -> Result<ExitCode> {
    if args.deploy.is_some() {
        deploy::run(args)
    } else {
        run::run(args)
    }
}

/// The async runtime of every command that talks to the bus (two worker threads).
pub(crate) fn runtime() -> Result<tokio::runtime::Runtime> {
    use anyhow::Context;
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

fn exit_code(result: Result<ExitCode>) -> ExitCode {
    result.unwrap_or_else(|e| {
        eprintln!("lfd: error: {e:#}");
        ExitCode::FAILURE
    })
}
