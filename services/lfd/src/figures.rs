//! `lfd figures`: computes the paper's didactic Figs. 1-5 on the 2-D point mass, writes them as
//! PNGs and prints each figure's numbers.
//!
//! ```text
//! lfd figures --out DIR [--seed S] [--font FILE]
//! ```
//!
//! The maths and the drawing are in `lfd_didactic`; this module parses and reports.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use lfd_didactic::figures::{DEFAULT_SEED, Figures};
use lfd_didactic::plot::{DEFAULT_FONT, render};

/// Arguments of `lfd figures`.
#[derive(Debug, Args)]
pub struct FiguresArgs {
    /// Output directory for fig1..fig5 PNGs (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the demonstrations, fits and sampled reproductions (figure i uses S + i - 1).
    #[arg(long, default_value_t = DEFAULT_SEED)]
    seed: u64,
    /// TrueType font for the figure text (Debian package fonts-dejavu-core).
    #[arg(long, default_value = DEFAULT_FONT)]
    font: PathBuf,
}

/// Runs `lfd figures`.
pub fn run(args: FiguresArgs) -> Result<()> {
    let figs = Figures::compute(args.seed)
        .with_context(|| format!("computing the figures (seed {})", args.seed))?;
    let paths = render(&figs, &args.out, &args.font).context("writing the figures")?;
    for (table, path) in figs.tables().iter().zip(&paths) {
        println!("{table}  -> {}\n", path.display());
    }
    Ok(())
}
