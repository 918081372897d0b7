//! `lfd-view`: the live view as a service binary (what `lfd run --view` starts); see the crate
//! docs of [`lfd_view`]. `lfd view` runs the same in the command line.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "lfd-view",
    version,
    about = "Serves the bus to the Foxglove app: cameras, detections, arm, scene, policy uncertainty"
)]
struct Cli {
    #[command(flatten)]
    view: lfd_view::live::ViewArgs,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    lfd_service::run_main("lfd-view", || lfd_view::live::run(cli.view))
}
