//! The figures of `lfd eval` (plotters, PNG): the peg-in-hole pixel trajectories in both
//! cameras and the obstacle runs (the tip from above with the pillars, the joint angles, the
//! speed profile).
//!
//! Only drawing: the numbers come from the trials ([`super::Trial`]).

use super::*;

use anyhow::{Result, anyhow};
use std::path::Path;

/// One PNG: the trials' pixel-state trajectories in camera 1 (`du1, dv1`) and camera 2
/// (`du2, dv2`), coloured by outcome, each from a dot; a cross at the demonstrations' mean
/// final state (`goal`, the optimal-control expert's target).
pub(super) fn plot_pixels(
    path: &Path,
    combination: &str,
    trials: &[&Trial],
    goal: Option<[f64; 4]>,
) -> Result<()> {
    use plotters::prelude::*;
    lfd_didactic::plot::register_font(Path::new(lfd_didactic::plot::DEFAULT_FONT))
        .map_err(|e| anyhow!("{e}"))?;
    let root = BitMapBackend::new(path, (1400, 700)).into_drawing_area();
    root.fill(&WHITE)
        .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
    let (title, body) = root.split_vertically(60);
    let (clean, touch, fail) = trials
        .iter()
        .fold((0, 0, 0), |a, t| match t.outcome.as_str() {
            "Success" => (a.0 + 1, a.1, a.2),
            "SuccessTouch" => (a.0, a.1 + 1, a.2),
            _ => (a.0, a.1, a.2 + 1),
        });
    title
        .draw_text(
            &format!(
                "peg-in-hole, {combination}: {} trials, {clean} clean (green), {touch} touch \
                 (orange), {fail} failure (red); x: demonstrations' mean final state",
                trials.len()
            ),
            &("sans-serif", 22).into_font().color(&BLACK),
            (20, 20),
        )
        .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
    let panels = body.split_evenly((1, 2));
    for (cam, panel) in panels.iter().enumerate() {
        let mut pts: Vec<(f64, f64)> = trials
            .iter()
            .flat_map(|t| t.pixels.iter().map(|x| (x[2 * cam], x[2 * cam + 1])))
            .collect();
        if let Some(g) = goal {
            pts.push((g[2 * cam], g[2 * cam + 1]));
        }
        let span = |f: fn(&(f64, f64)) -> f64| {
            let (lo, hi) = pts
                .iter()
                .map(f)
                .fold((0.0f64, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
            let pad = ((hi - lo) * 0.05).max(1.0);
            (lo - pad)..(hi + pad)
        };
        let mut chart = ChartBuilder::on(panel)
            .margin(20)
            .caption(
                format!("camera {}", cam + 1),
                ("sans-serif", 20).into_font(),
            )
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(span(|p| p.0), span(|p| p.1))
            .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
        chart
            .configure_mesh()
            .x_desc(format!("du{} (px, peg - hole)", cam + 1))
            .y_desc(format!("dv{} (px)", cam + 1))
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
        for t in trials {
            let colour = outcome_colour(&t.outcome);
            let line: Vec<(f64, f64)> = t
                .pixels
                .iter()
                .map(|x| (x[2 * cam], x[2 * cam + 1]))
                .collect();
            chart
                .draw_series(LineSeries::new(
                    line.iter().copied(),
                    colour.stroke_width(2),
                ))
                .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
            if let Some(first) = line.first() {
                chart
                    .draw_series(std::iter::once(Circle::new(*first, 4, colour.filled())))
                    .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
            }
        }
        if let Some(g) = goal {
            chart
                .draw_series(std::iter::once(Cross::new(
                    (g[2 * cam], g[2 * cam + 1]),
                    8,
                    BLACK.stroke_width(2),
                )))
                .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
        }
    }
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))
}
/// The end of a plot's time axis for `trials`: their last robot state's time, at least 1 s.
pub(crate) fn time_axis_end(trials: &[&Trial]) -> f64 {
    trials
        .iter()
        .flat_map(|t| t.robot.last().map(|r| r.t_secs))
        .fold(1.0, f64::max)
}
/// The obstacle scene's pillars (world x, y and radius, metres) and the grasp target (x, y):
/// robot_sim's obstacle scene (`robot_sim::scenes`), which this binary does not link.
pub(super) const PILLARS: [(f64, f64, f64); 2] = [(0.42, 0.02, 0.035), (0.62, -0.1, 0.035)];
pub(super) const GRASP_XY: (f64, f64) = (0.45, -0.3);
pub(super) fn outcome_colour(outcome: &str) -> plotters::style::RGBColor {
    match outcome {
        "Success" => plotters::style::RGBColor(44, 160, 44),
        "SuccessTouch" => plotters::style::RGBColor(230, 150, 20),
        _ => plotters::style::RGBColor(214, 39, 40),
    }
}
/// One PNG: (a) the tip's path seen from above with the pillars and the grasp target,
/// (b) the seven joint angles over time, (c) the largest joint speed over time; every trial
/// coloured by outcome (green reached, red collided or timed out).
pub(super) fn plot_obstacle(path: &Path, combination: &str, trials: &[&Trial]) -> Result<()> {
    use plotters::prelude::*;
    let e = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", path.display());
    lfd_didactic::plot::register_font(Path::new(lfd_didactic::plot::DEFAULT_FONT))
        .map_err(|x| anyhow!("{x}"))?;
    let root = BitMapBackend::new(path, (1800, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let (title, body) = root.split_vertically(60);
    let ok = trials.iter().filter(|t| t.outcome == "Success").count();
    title
        .draw_text(
            &format!(
                "obstacle, {combination}: {} trials, {ok} reached (green), {} failed (red)",
                trials.len(),
                trials.len() - ok
            ),
            &("sans-serif", 22).into_font().color(&BLACK),
            (20, 20),
        )
        .map_err(|x| e(&x))?;
    let panels = body.split_evenly((1, 3));
    let t_max = time_axis_end(trials);
    // (a) tip from above: the tips, the pillars and the target in view.
    let bounds = {
        let mut xs: Vec<f64> = vec![GRASP_XY.0];
        let mut ys: Vec<f64> = vec![GRASP_XY.1];
        for (x, y, r) in PILLARS {
            xs.extend([x - r, x + r]);
            ys.extend([y - r, y + r]);
        }
        for t in trials {
            xs.extend(t.robot.iter().map(|r| r.tip_metres[0]));
            ys.extend(t.robot.iter().map(|r| r.tip_metres[1]));
        }
        let range = |v: &[f64]| {
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (lo - 0.05)..(hi + 0.05)
        };
        (range(&xs), range(&ys))
    };
    let mut a = ChartBuilder::on(&panels[0])
        .margin(20)
        .caption("(a) tip from above", ("sans-serif", 20).into_font())
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(bounds.0, bounds.1)
        .map_err(|x| e(&x))?;
    a.configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|x| e(&x))?;
    for (x, y, r) in PILLARS {
        let ring: Vec<(f64, f64)> = (0..=40)
            .map(|i| {
                let a = i as f64 / 40.0 * std::f64::consts::TAU;
                (x + r * a.cos(), y + r * a.sin())
            })
            .collect();
        a.draw_series(std::iter::once(Polygon::new(
            ring,
            RGBColor(120, 120, 120).filled(),
        )))
        .map_err(|x| e(&x))?;
    }
    a.draw_series(std::iter::once(Cross::new(
        GRASP_XY,
        8,
        BLACK.stroke_width(2),
    )))
    .map_err(|x| e(&x))?;
    // (b) joints, (c) speed.
    let q_range = trials
        .iter()
        .flat_map(|t| t.robot.iter().flat_map(|r| r.q_rad))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    let q_range = if q_range.0.is_finite() {
        (q_range.0 - 0.1)..(q_range.1 + 0.1)
    } else {
        -3.0..3.0
    };
    let mut b = ChartBuilder::on(&panels[1])
        .margin(20)
        .caption("(b) joint angles", ("sans-serif", 20).into_font())
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, q_range)
        .map_err(|x| e(&x))?;
    b.configure_mesh()
        .x_desc("t (s)")
        .y_desc("q (rad)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|x| e(&x))?;
    let v_max = trials
        .iter()
        .flat_map(|t| t.robot.iter().map(|r| r.peak_joint_speed))
        .fold(0.1, f64::max)
        * 1.1;
    let mut c = ChartBuilder::on(&panels[2])
        .margin(20)
        .caption("(c) largest joint speed", ("sans-serif", 20).into_font())
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, 0.0..v_max)
        .map_err(|x| e(&x))?;
    c.configure_mesh()
        .x_desc("t (s)")
        .y_desc("max |dq| (rad/s)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|x| e(&x))?;
    for t in trials {
        let colour = outcome_colour(&t.outcome);
        let tip: Vec<(f64, f64)> = t
            .robot
            .iter()
            .map(|r| (r.tip_metres[0], r.tip_metres[1]))
            .collect();
        a.draw_series(LineSeries::new(tip.iter().copied(), colour.stroke_width(2)))
            .map_err(|x| e(&x))?;
        if let Some(first) = tip.first() {
            a.draw_series(std::iter::once(Circle::new(*first, 4, colour.filled())))
                .map_err(|x| e(&x))?;
        }
        for j in 0..7 {
            b.draw_series(LineSeries::new(
                t.robot.iter().map(|r| (r.t_secs, r.q_rad[j])),
                colour.mix(0.6).stroke_width(1),
            ))
            .map_err(|x| e(&x))?;
        }
        c.draw_series(LineSeries::new(
            t.robot.iter().map(|r| (r.t_secs, r.peak_joint_speed)),
            colour.stroke_width(1),
        ))
        .map_err(|x| e(&x))?;
    }
    root.present()
        .map_err(|x| anyhow!("writing {}: {x}", path.display()))
}
