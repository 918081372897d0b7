//! `lfd`: the command line of the Bayesian policy imitation system.
//!
//! It does not link MuJoCo (the simulator lives in the `lfd-sim` service binary), so that
//! `lfd doctor` can run, and say what to do, on a machine where MuJoCo is missing.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod bgmm;
mod demo;
mod doctor;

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
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Doctor => {
            if !doctor::run() {
                std::process::exit(1);
            }
            Ok(())
        }
        Command::Demo(args) => demo::run(args),
        Command::Bgmm(args) => bgmm::run(args),
    }
}
