//! `lfd-learner`: see the crate docs of [`lfd_learner`].

use clap::Parser;
use lfd_learner::Cli;

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    lfd_service::run_main("lfd-learner", || lfd_learner::run(cli))
}
