//! `lfd eval wiping` (paper Sec. V-C and its Fig. 8): imitation alone, the conservative policy
//! alone and their product, from the same seeded starts, with a push in part of the trials.
//!
//! **Trials.** Trial `i` starts from the wiping evaluation start of seed `S + i` and runs the
//! simulator's 20 s episode (lockstep). Every `K`-th trial (`--push-every K`, counted from 1;
//! 0: never) is pushed: as soon as the reset is acknowledged a `push` request is scheduled at
//! [`PUSH_AT_SECS`] of the episode (the request's `at_secs`, so that it lands on the same tick
//! in every run) with [`push_force`] for [`PUSH_SECS`]: [`PUSH_ALONG_NEWTONS`] along the board
//! in a direction drawn from the trial's seed and [`PUSH_UP_NEWTONS`] up, which lifts the tip
//! off the board and throws it off the circle (the arm is force-controlled, so the push is
//! resisted only by what the policy commands).
//!
//! **Measures** (from the robot states of each trial and the board's normal force, the
//! simulator's ground truth on `sim/truth`: the tip's external force would also count a push
//! onto the table beside the board):
//! - the mean normal force and the normal-force error, the mean of `|F_n - F_demo|`, over the
//!   last [`WINDOW_SECS`] of the episode, with `F_demo` the demonstrated normal force
//!   ([`lfd_tasks::demonstrated_normal_force`] of the recorded dataset);
//! - the wiped fraction of the circle (the simulator's `wiped_fraction`: angular bins of the
//!   8 cm circle crossed within 1.5 cm while pressing with at least 3 N) and the simulator's
//!   outcome (success: pressing in at least 90 % of the last 2 s);
//! - the radial error: the mean of `| |x_y - c| - r |` over the last [`WINDOW_SECS`], the tip's
//!   distance to the demonstrated circle (centre `c` [`CIRCLE_CENTRE_XY_METRES`], radius `r`
//!   [`CIRCLE_RADIUS_METRES`]);
//! - recovery (pushed trials): the time from the end of the push until the tip presses with at
//!   least [`PRESSING_NEWTONS`] again for [`RECOVERED_FOR_SECS`] without a break (none if it
//!   never does).
//!
//! Writes `results.json` (one [`WipingSummary`] per combination), `trials.json`, `report.md`
//! and the PNGs: `force.png`, the mean normal force over time of each combination beside the
//! demonstrated force (the paper's Fig. 8), and per combination `wiping_<combo>.png`, every
//! trial's normal force over time and the tip seen from above with the circle.

use super::{
    EvalArgs, Figures, Trial, fraction, mix, report_figures, report_intro, time_axis_end,
    write_atomic,
};
use anyhow::{Result, anyhow};
use lfd_tasks::Combination;
use lfd_tasks::outcome::{WIPING_CRITERIA, WIPING_PRESSING_FRACTION, WIPING_PRESSING_WINDOW_SECS};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// When the push of a pushed trial starts (seconds of the episode).
pub const PUSH_AT_SECS: f64 = 8.0;
/// How long the push lasts (seconds).
pub const PUSH_SECS: f64 = 0.25;
/// The push's force along the board (newtons).
pub const PUSH_ALONG_NEWTONS: f64 = 12.0;
/// The push's force up, off the board (newtons).
pub const PUSH_UP_NEWTONS: f64 = 6.0;
/// The measures' window: the last seconds of the episode.
pub const WINDOW_SECS: f64 = 10.0;
/// The normal force that counts as pressing (newtons): the wiping criteria's threshold
/// ([`lfd_tasks::outcome::WIPING_CRITERIA`], the simulator's).
pub const PRESSING_NEWTONS: f64 = WIPING_CRITERIA.force_threshold_newtons;
/// Pressing this long without a break counts as recovered (seconds).
pub const RECOVERED_FOR_SECS: f64 = 0.5;
/// The demonstrated circle's centre on the board (world x, y; metres): the wiping criteria's
/// (the board's centre; this binary does not link the simulator).
pub const CIRCLE_CENTRE_XY_METRES: [f64; 2] = WIPING_CRITERIA.centre_xy_metres;
/// The demonstrated circle's radius (metres): the wiping criteria's.
pub const CIRCLE_RADIUS_METRES: f64 = WIPING_CRITERIA.radius_metres;

/// The push of the trial with `seed` (world, newtons): [`PUSH_ALONG_NEWTONS`] along the board
/// in a direction drawn from the seed, [`PUSH_UP_NEWTONS`] up.
pub fn push_force(seed: u64) -> [f64; 3] {
    let a = mix(seed ^ 0x000b_0a2d_5eed) as f64 / u64::MAX as f64 * std::f64::consts::TAU;
    [
        PUSH_ALONG_NEWTONS * a.cos(),
        PUSH_ALONG_NEWTONS * a.sin(),
        PUSH_UP_NEWTONS,
    ]
}

/// One combination's wiping summary (the `results.json` entry of `lfd eval wiping`).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct WipingSummary {
    /// Trials run.
    pub trials: u64,
    /// The simulator's successes (pressing in at least 90 % of the last 2 s).
    pub success: u64,
    /// The demonstrated normal force (newtons; null if the dataset has none).
    pub demonstrated_normal_force_newtons: Option<f64>,
    /// Mean over trials of the mean normal force over the last [`WINDOW_SECS`] (newtons).
    pub mean_normal_force_newtons: f64,
    /// Mean over trials of the mean `|F_n - F_demo|` over the last [`WINDOW_SECS`] (newtons;
    /// null without a demonstrated force).
    pub normal_force_error_newtons: Option<f64>,
    /// Mean over trials of the simulator's wiped fraction of the circle.
    pub wiped_fraction: f64,
    /// Mean over trials of the fraction of the last [`WINDOW_SECS`] pressing with at least
    /// [`PRESSING_NEWTONS`].
    pub pressing_fraction: f64,
    /// Mean over trials of the tip's mean distance to the circle over the last
    /// [`WINDOW_SECS`] (metres).
    pub radial_error_metres: f64,
    /// Trials pushed.
    pub pushed: u64,
    /// Pushed trials that pressed again (see the module docs).
    pub recovered: u64,
    /// Mean recovery time of the recovered trials (seconds; null without one).
    pub mean_recovery_secs: Option<f64>,
}

/// What one trial's robot states give (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialMeasures {
    /// Mean normal force over the window (newtons).
    pub mean_normal_force_newtons: f64,
    /// Mean `|F_n - F_demo|` over the window (newtons).
    pub normal_force_error_newtons: Option<f64>,
    /// Fraction of the window pressing.
    pub pressing_fraction: f64,
    /// Mean distance of the tip to the circle over the window (metres).
    pub radial_error_metres: f64,
    /// Pushed trials: seconds from the push's end until pressing again (None: never).
    pub recovery_secs: Option<f64>,
}

/// The measures of `trial` (its robot states), `demo` the demonstrated normal force.
pub fn measures(trial: &Trial, demo: Option<f64>) -> TrialMeasures {
    let end = trial.robot.last().map_or(0.0, |r| r.t_secs);
    let window: Vec<_> = trial
        .robot
        .iter()
        .filter(|r| r.t_secs > end - WINDOW_SECS)
        .collect();
    let n = window.len().max(1) as f64;
    let mean =
        |f: &dyn Fn(&super::RobotSample) -> f64| window.iter().map(|r| f(r)).sum::<f64>() / n;
    let radial = |r: &super::RobotSample| {
        let dx = r.tip_metres[0] - CIRCLE_CENTRE_XY_METRES[0];
        let dy = r.tip_metres[1] - CIRCLE_CENTRE_XY_METRES[1];
        ((dx * dx + dy * dy).sqrt() - CIRCLE_RADIUS_METRES).abs()
    };
    let recovery_secs = trial.pushed_newtons.and_then(|_| {
        let push_end = PUSH_AT_SECS + PUSH_SECS;
        let mut since: Option<f64> = None;
        for r in trial.robot.iter().filter(|r| r.t_secs >= push_end) {
            if r.normal_force_newtons >= PRESSING_NEWTONS {
                let s = *since.get_or_insert(r.t_secs);
                if r.t_secs - s >= RECOVERED_FOR_SECS {
                    return Some(s - push_end);
                }
            } else {
                since = None;
            }
        }
        None
    });
    TrialMeasures {
        mean_normal_force_newtons: mean(&|r| r.normal_force_newtons),
        normal_force_error_newtons: demo.map(|d| mean(&|r| (r.normal_force_newtons - d).abs())),
        pressing_fraction: mean(&|r| {
            f64::from(u8::from(r.normal_force_newtons >= PRESSING_NEWTONS))
        }),
        radial_error_metres: mean(&radial),
        recovery_secs,
    }
}

/// The wiping summaries per combination, in `combos` order.
pub fn summaries(
    combos: &[Combination],
    trials: &[Trial],
    demo: Option<f64>,
) -> Vec<(String, WipingSummary)> {
    combos
        .iter()
        .map(|c| {
            let name = c.to_string();
            let of: Vec<&Trial> = trials.iter().filter(|t| t.combination == name).collect();
            let n = of.len().max(1) as f64;
            let m: Vec<TrialMeasures> = of.iter().map(|t| measures(t, demo)).collect();
            let recoveries: Vec<f64> = m.iter().filter_map(|x| x.recovery_secs).collect();
            let wiped = |t: &Trial| t.metrics.get("wiped_fraction").copied().unwrap_or(0.0);
            let summary = WipingSummary {
                trials: of.len() as u64,
                success: of.iter().filter(|t| t.outcome == "Success").count() as u64,
                demonstrated_normal_force_newtons: demo,
                mean_normal_force_newtons: m
                    .iter()
                    .map(|x| x.mean_normal_force_newtons)
                    .sum::<f64>()
                    / n,
                normal_force_error_newtons: demo.map(|_| {
                    m.iter()
                        .filter_map(|x| x.normal_force_error_newtons)
                        .sum::<f64>()
                        / n
                }),
                wiped_fraction: of.iter().map(|t| wiped(t)).sum::<f64>() / n,
                pressing_fraction: m.iter().map(|x| x.pressing_fraction).sum::<f64>() / n,
                radial_error_metres: m.iter().map(|x| x.radial_error_metres).sum::<f64>() / n,
                pushed: of.iter().filter(|t| t.pushed_newtons.is_some()).count() as u64,
                recovered: recoveries.len() as u64,
                mean_recovery_secs: (!recoveries.is_empty())
                    .then(|| recoveries.iter().sum::<f64>() / recoveries.len() as f64),
            };
            (name, summary)
        })
        .collect()
}

/// Writes the wiping evaluation's files (see the module docs).
pub fn write(
    args: &EvalArgs,
    combos: &[Combination],
    trials: &[Trial],
    wall: Duration,
    demo: Option<f64>,
) -> Result<Vec<PathBuf>> {
    let summaries = summaries(combos, trials, demo);
    let (mut written, mut pngs) =
        super::write_common(args, &summaries, trials, "wiping", |path, name, of| {
            plot_trials(path, name, of, demo)
        })?;
    let fig8 = args.out.join("force.png");
    plot_mean_force(&fig8, combos, trials, demo)?;
    written.push(fig8);
    pngs.insert(
        0,
        (
            "normal force, every combination (Fig. 8)".into(),
            "force.png".into(),
        ),
    );
    let path = args.out.join("report.md");
    write_atomic(
        &path,
        report(args, &summaries, &pngs, wall, trials).as_bytes(),
    )?;
    written.push(path);
    Ok(written)
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.digits$}"))
}

/// The markdown report of `lfd eval wiping`.
pub fn report(
    args: &EvalArgs,
    summaries: &[(String, WipingSummary)],
    pngs: &Figures,
    wall: Duration,
    trials: &[Trial],
) -> String {
    let mut s = String::new();
    s += "# Board wiping through the services (paper Sec. V-C, Fig. 8)\n\n";
    s += &report_intro(
        args,
        "",
        "Lockstep simulation (lfd-sim) and the fused policy (lfd-policy)",
        trials,
        wall,
    );
    let demo = summaries
        .first()
        .and_then(|(_, x)| x.demonstrated_normal_force_newtons);
    let needed_pct = 100.0 * WIPING_PRESSING_FRACTION;
    s += &format!(
        "The demonstrated normal force is {} N (the cyclic demonstration's mean pushing force \
         after its first {} s). Over the last {WINDOW_SECS} s of each 20 s episode: the mean \
         normal force, its mean absolute error from the demonstrated one, the fraction of \
         time pressing with at least {PRESSING_NEWTONS} N and the tip's mean distance to the \
         {:.0} cm circle; the wiped fraction of the circle is the simulator's. Pushed trials: \
         {} ({PUSH_ALONG_NEWTONS} N along the board in a seeded direction and {PUSH_UP_NEWTONS} N up for {PUSH_SECS} s at \
         {PUSH_AT_SECS} s); recovered: pressing again for {RECOVERED_FOR_SECS} s without a \
         break. Success: the simulator's (pressing in at least {needed_pct:.0} % of the last \
         {WIPING_PRESSING_WINDOW_SECS} s), with the \
         95 % Wilson interval.\n\n",
        opt(demo, 2),
        lfd_tasks::DEMONSTRATED_FORCE_AFTER_SECS,
        CIRCLE_RADIUS_METRES * 100.0,
        match args.push_every.unwrap_or(0) {
            0 => "none".to_owned(),
            1 => "every trial".to_owned(),
            2 => "every second trial".to_owned(),
            k => format!("every {k}th trial"),
        },
    );
    s += "| combination | success | normal force (N) | force error (N) | pressing | wiped | radial error (cm) | recovered after a push | recovery (s) |\n";
    s += "|---|---|---|---|---|---|---|---|---|\n";
    for (name, x) in summaries {
        s += &format!(
            "| {name} | {} | {:.2} | {} | {:.2} | {:.2} | {:.1} | {}/{} | {} |\n",
            fraction(x.success, x.trials),
            x.mean_normal_force_newtons,
            opt(x.normal_force_error_newtons, 2),
            x.pressing_fraction,
            x.wiped_fraction,
            x.radial_error_metres * 100.0,
            x.recovered,
            x.pushed,
            opt(x.mean_recovery_secs, 2),
        );
    }
    s += "\nThe paper (real Panda, no table): imitation alone presses but its tangential \
          forces are imprecise and it drifts off the path; the conservative policy alone \
          circles without pressing; the product presses with about the demonstrated force \
          and comes back to the board after strong pushes.\n\n";
    s += "Per-trial outcomes, reasons and the simulator's metrics: `trials.json`; summaries: \
          `results.json`.\n\n";
    s += &report_figures("Normal force and tip paths", pngs);
    s
}

/// Colours of the combinations in `force.png`.
const PALETTE: [plotters::style::RGBColor; 6] = [
    plotters::style::RGBColor(31, 119, 180),
    plotters::style::RGBColor(255, 127, 14),
    plotters::style::RGBColor(44, 160, 44),
    plotters::style::RGBColor(214, 39, 40),
    plotters::style::RGBColor(148, 103, 189),
    plotters::style::RGBColor(140, 86, 75),
];

/// The mean over `trials` of the normal force at each tick (by sample index; the trials of
/// a lockstep run share their ticks).
fn mean_force(trials: &[&Trial]) -> Vec<(f64, f64)> {
    let n = trials.iter().map(|t| t.robot.len()).min().unwrap_or(0);
    (0..n)
        .map(|i| {
            let f = trials
                .iter()
                .map(|t| t.robot[i].normal_force_newtons)
                .sum::<f64>()
                / trials.len() as f64;
            (trials[0].robot[i].t_secs, f)
        })
        .collect()
}

/// The force axis: from the lowest force to 1.2 times the 99th percentile (impacts of a few
/// ticks reach hundreds of newtons and would flatten everything else; they are clipped), at
/// least 1.5 times the demonstrated force.
fn force_range(trials: &[&Trial], demo: Option<f64>) -> std::ops::Range<f64> {
    let mut f: Vec<f64> = trials
        .iter()
        .flat_map(|t| t.robot.iter().map(|r| r.normal_force_newtons))
        .filter(|v| v.is_finite())
        .collect();
    f.sort_by(|a, b| a.total_cmp(b));
    let p99 = f
        .get(((f.len() as f64 - 1.0) * 0.99).round().max(0.0) as usize)
        .copied()
        .unwrap_or(1.0);
    let lo = f.first().copied().unwrap_or(0.0).min(0.0);
    let hi = (1.2 * p99).max(1.5 * demo.unwrap_or(0.0)).max(1.0);
    lo..hi
}

/// `force.png`: per combination the mean normal force over its trials that were not pushed
/// (all of them if every trial was), the demonstrated force dashed.
fn plot_mean_force(
    path: &Path,
    combos: &[Combination],
    trials: &[Trial],
    demo: Option<f64>,
) -> Result<()> {
    use plotters::prelude::*;
    let e = |x: &dyn std::fmt::Display| anyhow!("drawing {}: {x}", path.display());
    lfd_didactic::plot::register_font(Path::new(lfd_didactic::plot::DEFAULT_FONT))
        .map_err(|x| anyhow!("{x}"))?;
    let root = BitMapBackend::new(path, (1100, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let all: Vec<&Trial> = trials.iter().collect();
    let t_max = time_axis_end(&all);
    let mut chart = ChartBuilder::on(&root)
        .margin(20)
        .caption(
            "wiping: mean normal force on the board (trials without a push); dashed: demonstrated",
            ("sans-serif", 20).into_font(),
        )
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, force_range(&all, demo))
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("normal force (N)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|x| e(&x))?;
    if let Some(d) = demo {
        chart
            .draw_series(DashedLineSeries::new(
                [(0.0, d), (t_max, d)],
                8,
                5,
                BLACK.stroke_width(2),
            ))
            .map_err(|x| e(&x))?
            .label(format!("demonstrated ({d:.1} N)"))
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    }
    for (i, c) in combos.iter().enumerate() {
        let name = c.to_string();
        let of: Vec<&Trial> = trials.iter().filter(|t| t.combination == name).collect();
        let unpushed: Vec<&Trial> = of
            .iter()
            .copied()
            .filter(|t| t.pushed_newtons.is_none())
            .collect();
        let used = if unpushed.is_empty() { of } else { unpushed };
        if used.is_empty() {
            continue;
        }
        let colour = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(mean_force(&used), colour.stroke_width(2)))
            .map_err(|x| e(&x))?
            .label(format!("{name} ({} trials)", used.len()))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(|x| e(&x))?;
    root.present()
        .map_err(|x| anyhow!("writing {}: {x}", path.display()))
}

/// `wiping_<combo>.png`: (a) every trial's normal force over time (pushed trials orange, the
/// push shaded), the demonstrated force dashed; (b) the tips seen from above with the circle.
fn plot_trials(path: &Path, combination: &str, trials: &[&Trial], demo: Option<f64>) -> Result<()> {
    use plotters::prelude::*;
    let e = |x: &dyn std::fmt::Display| anyhow!("drawing {}: {x}", path.display());
    lfd_didactic::plot::register_font(Path::new(lfd_didactic::plot::DEFAULT_FONT))
        .map_err(|x| anyhow!("{x}"))?;
    let root = BitMapBackend::new(path, (1500, 650)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let (title, body) = root.split_vertically(60);
    let pushed = trials.iter().filter(|t| t.pushed_newtons.is_some()).count();
    title
        .draw_text(
            &format!(
                "wiping, {combination}: {} trials ({pushed} pushed, orange; the others blue)",
                trials.len()
            ),
            &("sans-serif", 22).into_font().color(&BLACK),
            (20, 20),
        )
        .map_err(|x| e(&x))?;
    let panels = body.split_evenly((1, 2));
    let t_max = time_axis_end(trials);
    let range = force_range(trials, demo);
    let mut a = ChartBuilder::on(&panels[0])
        .margin(20)
        .caption(
            "(a) normal force on the board",
            ("sans-serif", 20).into_font(),
        )
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, range.clone())
        .map_err(|x| e(&x))?;
    a.configure_mesh()
        .x_desc("t (s)")
        .y_desc("normal force (N)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|x| e(&x))?;
    if pushed > 0 {
        a.draw_series(std::iter::once(Rectangle::new(
            [
                (PUSH_AT_SECS, range.start),
                (PUSH_AT_SECS + PUSH_SECS, range.end),
            ],
            RGBColor(255, 200, 150).mix(0.5).filled(),
        )))
        .map_err(|x| e(&x))?;
    }
    if let Some(d) = demo {
        a.draw_series(DashedLineSeries::new(
            [(0.0, d), (t_max, d)],
            8,
            5,
            BLACK.stroke_width(2),
        ))
        .map_err(|x| e(&x))?;
    }
    let c = CIRCLE_CENTRE_XY_METRES;
    let r = CIRCLE_RADIUS_METRES;
    // The tip while it is near the board (within 5 cm of the trial's lowest tip).
    let near: Vec<Vec<(f64, f64)>> = trials
        .iter()
        .map(|t| {
            let low = t
                .robot
                .iter()
                .map(|s| s.tip_metres[2])
                .fold(f64::INFINITY, f64::min);
            t.robot
                .iter()
                .filter(|s| s.tip_metres[2] < low + 0.05)
                .map(|s| (s.tip_metres[0], s.tip_metres[1]))
                .collect()
        })
        .collect();
    let bound = |i: usize, centre: f64| {
        let v = near
            .iter()
            .flatten()
            .map(|p| if i == 0 { p.0 } else { p.1 });
        let (lo, hi) = v.fold((centre - 1.2 * r, centre + 1.2 * r), |(lo, hi), x| {
            (lo.min(x), hi.max(x))
        });
        (lo - 0.01)..(hi + 0.01)
    };
    let mut b = ChartBuilder::on(&panels[1])
        .margin(20)
        .caption(
            "(b) tip from above; grey: the demonstrated circle",
            ("sans-serif", 20).into_font(),
        )
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(bound(0, c[0]), bound(1, c[1]))
        .map_err(|x| e(&x))?;
    b.configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|x| e(&x))?;
    let ring: Vec<(f64, f64)> = (0..=90)
        .map(|i| {
            let a = i as f64 / 90.0 * std::f64::consts::TAU;
            (c[0] + r * a.cos(), c[1] + r * a.sin())
        })
        .collect();
    b.draw_series(LineSeries::new(
        ring,
        RGBColor(150, 150, 150).stroke_width(6),
    ))
    .map_err(|x| e(&x))?;
    for (t, near) in trials.iter().zip(&near) {
        let colour = if t.pushed_newtons.is_some() {
            RGBColor(255, 127, 14)
        } else {
            RGBColor(31, 119, 180)
        };
        a.draw_series(LineSeries::new(
            t.robot.iter().map(|s| (s.t_secs, s.normal_force_newtons)),
            colour.mix(0.7).stroke_width(1),
        ))
        .map_err(|x| e(&x))?;
        b.draw_series(
            near.iter()
                .map(|p| Circle::new(*p, 1, colour.mix(0.6).filled())),
        )
        .map_err(|x| e(&x))?;
    }
    root.present()
        .map_err(|x| anyhow!("writing {}: {x}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::RobotSample;

    fn sample(t: f64, force: f64, xy: [f64; 2]) -> RobotSample {
        RobotSample {
            t_secs: t,
            q_rad: [0.0; 7],
            peak_joint_speed: 0.0,
            tip_metres: [xy[0], xy[1], 0.15],
            command_clamped: false,
            normal_force_newtons: force,
        }
    }

    fn trial(robot: Vec<RobotSample>, pushed: bool) -> Trial {
        Trial {
            combination: "im+cs".into(),
            trial: 0,
            seed: 1,
            moved_to_metres: None,
            moved_at_tick: None,
            pushed_newtons: pushed.then(|| push_force(1)),
            outcome: "Success".into(),
            reason: String::new(),
            ticks: robot.len() as u64,
            time_secs: 20.0,
            metrics: [("wiped_fraction".to_owned(), 0.5)].into_iter().collect(),
            held_pixel_states: 0,
            policy_holds: 0,
            pixels: Vec::new(),
            robot,
        }
    }

    #[test]
    fn measures_of_a_known_trace() {
        // 20 s at 50 Hz on the circle; 10 N throughout except 2 N from the push (8 s) to
        // 9.3 s, then 10 N again.
        let on = [CIRCLE_CENTRE_XY_METRES[0] + CIRCLE_RADIUS_METRES, 0.0];
        let robot: Vec<RobotSample> = (0..=1000)
            .map(|i| {
                let t = i as f64 * 0.02;
                let f = if (PUSH_AT_SECS..9.3).contains(&t) {
                    2.0
                } else {
                    10.0
                };
                sample(t, f, on)
            })
            .collect();
        let m = measures(&trial(robot.clone(), true), Some(8.0));
        assert!((m.mean_normal_force_newtons - 10.0).abs() < 1e-12);
        assert!((m.normal_force_error_newtons.unwrap() - 2.0).abs() < 1e-12);
        assert!((m.pressing_fraction - 1.0).abs() < 1e-12);
        assert!(m.radial_error_metres < 1e-12);
        // Pressing again from 9.3 s (within a sample of 50 Hz).
        let rec = m.recovery_secs.unwrap();
        let expected = 9.3 - (PUSH_AT_SECS + PUSH_SECS);
        assert!((rec - expected).abs() < 0.021, "{rec} vs {expected}");
        // Not pushed: no recovery measured; never pressing again: none.
        assert_eq!(
            measures(&trial(robot.clone(), false), None).recovery_secs,
            None
        );
        let off: Vec<RobotSample> = robot
            .iter()
            .map(|s| {
                sample(
                    s.t_secs,
                    if s.t_secs < PUSH_AT_SECS { 10.0 } else { 0.0 },
                    [0.45, 0.0],
                )
            })
            .collect();
        let m = measures(&trial(off, true), Some(8.0));
        assert_eq!(m.recovery_secs, None);
        assert!((m.radial_error_metres - CIRCLE_RADIUS_METRES).abs() < 1e-12);
        assert!(m.pressing_fraction.abs() < 1e-12);
    }

    #[test]
    fn summaries_average_the_trials() {
        let on = [CIRCLE_CENTRE_XY_METRES[0] + CIRCLE_RADIUS_METRES, 0.0];
        let a = trial(
            (0..=1000)
                .map(|i| sample(i as f64 * 0.02, 10.0, on))
                .collect(),
            false,
        );
        let b = trial(
            (0..=1000)
                .map(|i| sample(i as f64 * 0.02, 4.0, on))
                .collect(),
            true,
        );
        let combos = vec!["im+cs".parse::<Combination>().unwrap()];
        let s = summaries(&combos, &[a, b], Some(10.0));
        let (name, x) = &s[0];
        assert_eq!(name, "im+cs");
        assert_eq!((x.trials, x.success, x.pushed, x.recovered), (2, 2, 1, 1));
        assert!((x.mean_normal_force_newtons - 7.0).abs() < 1e-12);
        assert!((x.normal_force_error_newtons.unwrap() - 3.0).abs() < 1e-12);
        assert!((x.wiped_fraction - 0.5).abs() < 1e-12);
        // Pressing throughout: recovered at the first sample after the push (50 Hz).
        assert!(
            x.mean_recovery_secs
                .is_some_and(|r| (0.0..0.021).contains(&r)),
            "{x:?}"
        );
    }

    #[test]
    fn pushes_are_seeded_and_lift() {
        for seed in 0..50 {
            let f = push_force(seed);
            assert_eq!(f, push_force(seed));
            assert!(((f[0] * f[0] + f[1] * f[1]).sqrt() - PUSH_ALONG_NEWTONS).abs() < 1e-9);
            assert_eq!(f[2], PUSH_UP_NEWTONS);
        }
        assert_ne!(push_force(1), push_force(2));
    }
}
