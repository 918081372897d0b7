//! `lfd`: the command line of the Bayesian policy imitation system.
//!
//! It does not link MuJoCo (the simulator lives in the `lfd-sim` service binary), so that
//! `lfd doctor` can run, and say what to do, on a machine where MuJoCo is missing.

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod bgmm;
mod demo;
mod doctor;
mod figures;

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
    /// Run the demo: the simulator renders, this process tracks, publishes and prints.
    Demo(demo::DemoArgs),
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
        Command::Demo(args) => demo::run(args),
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
