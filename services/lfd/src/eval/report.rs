//! What `lfd eval` writes: the counts per combination, `results.json`, `trials.json`, the
//! Markdown report (`report.md`, with Wilson intervals and the paper's rows) and the obstacle
//! summaries; files are written atomically.
//!
//! Not the figures' drawing ([`super::plots`]) nor the running of the trials.

use super::*;

use anyhow::{Context, Result};
use lfd_msg::sim::OutcomeClass;
use lfd_tasks::Combination;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Counts per combination, in `combos` order.
pub fn counts(combos: &[Combination], trials: &[Trial]) -> Vec<(String, Counts)> {
    combos
        .iter()
        .map(|c| {
            let name = c.to_string();
            let mut k = Counts::default();
            for t in trials.iter().filter(|t| t.combination == name) {
                k.add(match t.outcome.as_str() {
                    "Success" => Some(OutcomeClass::Success),
                    "SuccessTouch" => Some(OutcomeClass::SuccessTouch),
                    _ => Some(OutcomeClass::Failure),
                });
            }
            (name, k)
        })
        .collect()
}
pub(super) fn write_outputs(
    args: &EvalArgs,
    combos: &[Combination],
    trials: &[Trial],
    wall: Duration,
    goal: Option<[f64; 4]>,
    demo_force: Option<f64>,
) -> Result<Vec<PathBuf>> {
    match args.experiment {
        Experiment::Obstacle => return write_obstacle(args, combos, trials, wall),
        Experiment::Wiping => return wiping::write(args, combos, trials, wall, demo_force),
        Experiment::PegInHole => {}
    }
    let counts = counts(combos, trials);
    let (mut written, pngs) = write_common(args, &counts, trials, "pixels", |path, name, of| {
        plot_pixels(path, name, of, goal)
    })?;
    let path = args.out.join("report.md");
    write_atomic(&path, report(args, &counts, &pngs, wall, trials).as_bytes())?;
    written.push(path);
    Ok(written)
}
/// `bytes` to `path` atomically (lfd_data's temporary file, fsync and rename).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(lfd_data::codec::write_atomic(path, bytes)?)
}
/// The report's figures: (combination, PNG file name) pairs.
pub(crate) type Figures = Vec<(String, String)>;
/// The files both experiments write: `results.json` (`summaries` by combination),
/// `trials.json`, and one PNG per combination (`{stem}_<combo>.png`, drawn by `plot` from the
/// combination's trials). Returns the paths written and the (combination, PNG file) pairs.
pub(crate) fn write_common<S: Serialize>(
    args: &EvalArgs,
    summaries: &[(String, S)],
    trials: &[Trial],
    stem: &str,
    plot: impl Fn(&Path, &str, &[&Trial]) -> Result<()>,
) -> Result<(Vec<PathBuf>, Figures)> {
    let mut written = Vec::new();
    let results: BTreeMap<&str, &S> = summaries.iter().map(|(n, c)| (n.as_str(), c)).collect();
    let path = args.out.join("results.json");
    write_atomic(&path, &serde_json::to_vec_pretty(&results)?)?;
    written.push(path);
    let path = args.out.join("trials.json");
    write_atomic(&path, &serde_json::to_vec_pretty(trials)?)?;
    written.push(path);
    let mut pngs = Vec::new();
    for (name, _) in summaries {
        let file = format!("{stem}_{}.png", name.replace('+', "_"));
        let path = args.out.join(&file);
        let of: Vec<&Trial> = trials.iter().filter(|t| &t.combination == name).collect();
        plot(&path, name, &of)?;
        pngs.push((name.clone(), file));
        written.push(path);
    }
    Ok((written, pngs))
}
/// The report's first paragraph: the trials, how the services ran, the wall time and rate.
pub(crate) fn report_intro(
    args: &EvalArgs,
    setting: &str,
    services: &str,
    trials: &[Trial],
    wall: Duration,
) -> String {
    let ticks: u64 = trials.iter().map(|t| t.ticks).sum();
    format!(
        "{} per combination from the {setting}{} (the same for every combination){}. \
         {services}, each its own process. The trials took {:.0} s of wall time for {ticks} \
         ticks ({:.0} ticks/s).\n\n",
        if args.trials == 1 {
            "1 trial".to_owned()
        } else {
            format!("{} trials", args.trials)
        },
        if args.trials == 1 {
            format!("start posture of seed {}", args.seed)
        } else {
            format!(
                "start postures of seeds {}-{}",
                args.seed,
                args.seed + args.trials - 1
            )
        },
        match (args.experiment, args.moving_every.unwrap_or(0)) {
            (Experiment::Obstacle | Experiment::Wiping, _) => String::new(),
            (_, 0) => "; the receptacle never moves".to_owned(),
            (_, 1) => "; every trial moves the receptacle 3-6 cm during the approach".to_owned(),
            (_, 2) => {
                "; every second trial moves the receptacle 3-6 cm during the approach".to_owned()
            }
            (_, k) =>
                format!("; every {k}th trial moves the receptacle 3-6 cm during the approach"),
        },
        wall.as_secs_f64(),
        ticks as f64 / wall.as_secs_f64().max(1e-9),
    )
}
/// The report's figure section.
pub(crate) fn report_figures(title: &str, pngs: &[(String, String)]) -> String {
    let mut s = format!("## {title}\n\n");
    for (name, file) in pngs {
        s += &format!("### {name}\n\n![{name}]({file})\n\n");
    }
    s
}
pub(crate) fn fraction(k: u64, n: u64) -> String {
    let (lo, hi) = wilson(k, n);
    format!(
        "{:.2} [{:.2}, {:.2}]",
        if n == 0 { 0.0 } else { k as f64 / n as f64 },
        lo,
        hi
    )
}
/// The markdown report: the settings, the table shaped like Table I with Wilson 95 %
/// intervals and the paper's row beside each, and the PNGs.
pub fn report(
    args: &EvalArgs,
    counts: &[(String, Counts)],
    pngs: &[(String, String)],
    wall: Duration,
    trials: &[Trial],
) -> String {
    let mut s = String::new();
    s += "# Peg-in-hole: the paper's Table I through the services\n\n";
    s += &report_intro(
        args,
        "",
        "Lockstep simulation (lfd-sim), tracking (lfd-vision) and the fused policy (lfd-policy)",
        trials,
        wall,
    );
    s += "Fractions with 95 % Wilson intervals; the paper's values (real Panda, 10 trials \
          each) beside them.\n\n";
    s += "| combination | no touch | touch | failure | success (either) | paper: no touch / touch / failure |\n";
    s += "|---|---|---|---|---|---|\n";
    for (name, c) in counts {
        let paper = PAPER_TABLE_I
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| format!("{:.1} / {:.1} / {:.1}", v[0], v[1], v[2]))
            .unwrap_or_else(|| "-".into());
        s += &format!(
            "| {name} | {} | {} | {} | {} | {paper} |\n",
            fraction(c.success_clean, c.trials),
            fraction(c.success_touch, c.trials),
            fraction(c.failure, c.trials),
            fraction(c.success_clean + c.success_touch, c.trials),
        );
    }
    s += "\nThe failures by what ended them, and the peg tip's distance from the hole's axis \
          when they ended (the simulator's `tip_radial_metres`; median, millimetres): a peg \
          that reached the rim beside the hole pushed the receptacle.\n\n";
    s += "| combination | displaced or tilted | stuck | time limit | tip off the axis (mm) |\n";
    s += "|---|---|---|---|---|\n";
    for (name, _) in counts {
        let failed: Vec<&Trial> = trials
            .iter()
            .filter(|t| &t.combination == name)
            .filter(|t| t.outcome != "Success" && t.outcome != "SuccessTouch")
            .collect();
        let with = |needle: &str| failed.iter().filter(|t| t.reason.contains(needle)).count();
        let timeouts = failed.iter().filter(|t| t.outcome == "Timeout").count();
        let mut radial: Vec<f64> = failed
            .iter()
            .filter_map(|t| t.metrics.get("tip_radial_metres").copied())
            .collect();
        radial.sort_by(|a, b| a.total_cmp(b));
        let median = match radial.len() {
            0 => "-".to_owned(),
            n if n % 2 == 1 => format!("{:.1}", 1e3 * radial[n / 2]),
            n => format!("{:.1}", 0.5e3 * (radial[n / 2 - 1] + radial[n / 2])),
        };
        s += &format!(
            "| {name} | {} | {} | {timeouts} | {median} |\n",
            with("displaced"),
            with("stuck"),
        );
    }
    s += "\nSuccess (either class) with the receptacle standing and moving, and how often the \
          policy acted on a held pixel state (a camera's last good value, not a measurement) or \
          answered `hold` (the safe command), per trial: mean (largest).\n\n";
    s += "| combination | static | moving | held pixel states | policy holds |\n";
    s += "|---|---|---|---|---|\n";
    for (name, _) in counts {
        let of: Vec<&Trial> = trials.iter().filter(|t| &t.combination == name).collect();
        let part = |moving: bool| {
            let p: Vec<&&Trial> = of
                .iter()
                .filter(|t| t.moved_to_metres.is_some() == moving)
                .collect();
            let ok = p
                .iter()
                .filter(|t| t.outcome == "Success" || t.outcome == "SuccessTouch")
                .count();
            fraction(ok as u64, p.len() as u64)
        };
        let per = |f: fn(&Trial) -> u64| {
            let n = of.len().max(1) as f64;
            let max = of.iter().map(|t| f(t)).max().unwrap_or(0);
            format!(
                "{:.1} ({max})",
                of.iter().map(|t| f(t) as f64).sum::<f64>() / n
            )
        };
        s += &format!(
            "| {name} | {} | {} | {} | {} |\n",
            part(false),
            part(true),
            per(|t| t.held_pixel_states),
            per(|t| t.policy_holds),
        );
    }
    s += "\nPer-trial outcomes, reasons and the simulator's metrics: `trials.json`; counts: \
          `results.json`.\n\n";
    s += &report_figures("Trajectories in pixel space", pngs);
    s
}
/// One combination's obstacle summary (the `results.json` entry of `lfd eval obstacle`).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ObstacleSummary {
    /// Trials run.
    pub trials: u64,
    /// The grasp pose reached without a collision.
    pub success: u64,
    /// A collision of the arm (with a pillar, the object, the table or itself).
    pub collision: u64,
    /// The time limit without either.
    pub timeout: u64,
    /// Mean time to the goal over the successes (seconds; null without one).
    pub mean_time_to_goal_secs: Option<f64>,
    /// The largest joint speed of any trial (rad/s).
    pub peak_joint_speed_rad_per_sec: f64,
    /// The median over trials of each trial's largest joint speed (rad/s).
    pub median_peak_joint_speed_rad_per_sec: f64,
    /// The fraction of ticks whose command was clamped to its limit.
    pub command_limited_fraction: f64,
}
/// The obstacle summaries per combination, in `combos` order.
pub fn obstacle_summaries(
    combos: &[Combination],
    trials: &[Trial],
) -> Vec<(String, ObstacleSummary)> {
    combos
        .iter()
        .map(|c| {
            let name = c.to_string();
            let of: Vec<&Trial> = trials.iter().filter(|t| t.combination == name).collect();
            let mut s = ObstacleSummary {
                trials: of.len() as u64,
                ..Default::default()
            };
            let mut times = Vec::new();
            let mut peaks = Vec::new();
            let (mut clamped, mut ticks) = (0usize, 0usize);
            for t in &of {
                match t.outcome.as_str() {
                    "Success" => {
                        s.success += 1;
                        times.push(t.time_secs);
                    }
                    "Failure" => s.collision += 1,
                    _ => s.timeout += 1,
                }
                let peak = t
                    .robot
                    .iter()
                    .fold(0.0, |m: f64, r| m.max(r.peak_joint_speed));
                peaks.push(peak);
                clamped += t.robot.iter().filter(|r| r.command_clamped).count();
                ticks += t.robot.len();
            }
            s.mean_time_to_goal_secs =
                (!times.is_empty()).then(|| times.iter().sum::<f64>() / times.len() as f64);
            s.peak_joint_speed_rad_per_sec = peaks.iter().fold(0.0, |m, v| m.max(*v));
            peaks.sort_by(|a, b| a.total_cmp(b));
            s.median_peak_joint_speed_rad_per_sec = match peaks.len() {
                0 => 0.0,
                n if n % 2 == 1 => peaks[n / 2],
                n => 0.5 * (peaks[n / 2 - 1] + peaks[n / 2]),
            };
            s.command_limited_fraction = if ticks == 0 {
                0.0
            } else {
                clamped as f64 / ticks as f64
            };
            (name, s)
        })
        .collect()
}
pub(super) fn write_obstacle(
    args: &EvalArgs,
    combos: &[Combination],
    trials: &[Trial],
    wall: Duration,
) -> Result<Vec<PathBuf>> {
    let summaries = obstacle_summaries(combos, trials);
    let (mut written, pngs) = write_common(args, &summaries, trials, "joints", plot_obstacle)?;
    let mut s = String::new();
    s += "# Obstacle navigation from far starts through the services\n\n";
    s += &report_intro(
        args,
        "far ",
        "Lockstep simulation (lfd-sim) and the fused policy (lfd-policy)",
        trials,
        wall,
    );
    s += "Fractions with 95 % Wilson intervals. Peak joint speed: the largest over all trials \
          (the median of the trials' largest in brackets). Limited: the fraction of ticks \
          whose command was clamped to the mode's limit (the fused mean beyond it).\n\n";
    s += "| combination | success | collision | time-out | time to goal (s) | peak joint speed (rad/s) | limited |\n";
    s += "|---|---|---|---|---|---|---|\n";
    for (name, c) in &summaries {
        s += &format!(
            "| {name} | {} | {} | {} | {} | {:.2} ({:.2}) | {:.3} |\n",
            fraction(c.success, c.trials),
            fraction(c.collision, c.trials),
            fraction(c.timeout, c.trials),
            c.mean_time_to_goal_secs
                .map(|t| format!("{t:.1}"))
                .unwrap_or_else(|| "-".into()),
            c.peak_joint_speed_rad_per_sec,
            c.median_peak_joint_speed_rad_per_sec,
            c.command_limited_fraction,
        );
    }
    s += "\nPer-trial outcomes and reasons: `trials.json`; summaries: `results.json`.\n\n";
    s += &report_figures("Tip paths, joint trajectories and speed profiles", &pngs);
    let path = args.out.join("report.md");
    write_atomic(&path, s.as_bytes())?;
    written.push(path);
    Ok(written)
}
/// `lfd eval all`'s report: the wall times, then each experiment's report with its headings
/// one level down and its figures' paths into its sub-directory.
pub(super) fn combined_report(
    out: &Path,
    walls: &[(Experiment, Duration)],
    total: Duration,
) -> Result<String> {
    let mut s = String::from(
        "# The paper's three experiments through the services

",
    );
    s += &format!(
        "`lfd eval all`: {:.0} s of wall time in all (with the stages and the services' \
         start-up).

| experiment | wall time (s) | report |\n|---|---|---|\n",
        total.as_secs_f64()
    );
    for (e, wall) in walls {
        s += &format!(
            "| {} | {:.0} | [{}/report.md]({}/report.md) |\n",
            e.name(),
            wall.as_secs_f64(),
            e.name(),
            e.name()
        );
    }
    s.push('\n');
    for (e, _) in walls {
        let path = out.join(e.name()).join("report.md");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        for line in text.lines() {
            let line = if line.starts_with('#') {
                format!("#{line}")
            } else {
                line.replace("](", &format!("]({}/", e.name()))
            };
            s += &line;
            s.push('\n');
        }
        s.push('\n');
    }
    Ok(s)
}
