//! `lfd-vision`: see the library's documentation ([`lfd_vision`]).

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = lfd_vision::Cli::parse();
    lfd_service::run_main("lfd-vision", || lfd_vision::run(cli))
}
