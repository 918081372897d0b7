//! One drawing function per figure (layout, series, legends); the helpers are in the parent.

use std::path::Path;

use plotters::prelude::*;

use super::{BLUE, DEMO, GREEN, GREY, ORANGE, PURPLE, Plotter, RED, joint_range};
use crate::error::Result;
use crate::figures::Figures;

const LABELS: (&str, &str) = ("x₁ (position)", "x₂ (position)");

fn grid_ranges(g: &crate::field::Grid) -> ((f64, f64), (f64, f64)) {
    (g.x, g.y)
}

/// Fig. 1: two panels (Bayesian, GMR) with the entropy colour map and one colour bar.
pub(super) fn fig1(path: &Path, figs: &Figures) -> Result<()> {
    let p = Plotter {
        path: path.to_path_buf(),
    };
    let f = &figs.fig1;
    let root = BitMapBackend::new(path, (1560, 800)).into_drawing_area();
    let body = p.frame(
        &root,
        "Fig. 1: Bayesian vs non-Bayesian GMM conditional p(u | x)",
        "Arrows: E[u | x] (length ∝ speed, clipped at 1.2 /s); colour: entropy of the moment-matched p(u | x) \
         (yellow = low = certain); black: demonstrations.",
    )?;
    let (panels, bar) = body.split_horizontally(1440);
    let range = joint_range(&[&f.bayesian, &f.gmr]);
    let (x, y) = grid_ranges(&f.config.grid);
    for (area, field, title) in [
        (
            0,
            &f.bayesian,
            "(a) Bayesian GMM (Dirichlet process), Student-t conditional",
        ),
        (1, &f.gmr, "(b) EM GMM + GMR"),
    ]
    .map(|(i, fl, t)| (panels.split_evenly((1, 2))[i].clone(), fl, t))
    {
        let (plot, legend) = area.split_vertically(680);
        let mut chart = p.chart(&plot, title, x, y, LABELS)?;
        p.heat(&mut chart, field, range)?;
        p.arrows(&mut chart, field, 1.2, RGBColor(255, 255, 255))?;
        p.trajectories(&mut chart, &f.demos, DEMO.stroke_width(3))?;
        p.legend(
            &legend,
            &[
                ("demonstrations", DEMO, false),
                ("E[u | x]", RGBColor(160, 160, 160), false),
            ],
        )?;
    }
    p.colour_bar(&bar, range, "entropy H(p(u | x)) [nat]")?;
    root.present().map_err(|e| p.err(e))
}

/// Fig. 2: (a) sampled reproductions, (b) the moment-matched one, with the obstacle.
pub(super) fn fig2(path: &Path, figs: &Figures) -> Result<()> {
    let p = Plotter {
        path: path.to_path_buf(),
    };
    let f = &figs.fig2;
    let n = &f.numbers;
    let root = BitMapBackend::new(path, (1500, 760)).into_drawing_area();
    let body = p.frame(
        &root,
        "Fig. 2: multimodal policy vs moment matching around an obstacle",
        &format!(
            "(a) {} of {} reproductions sampling p(u | x) at every step pass without collision; \
             (b) the moment-matched mean goes straight and enters the obstacle {:.2} deep.",
            n.sampled_succeeded, n.sampled, n.moment_matched_penetration
        ),
    )?;
    let panels = body.split_evenly((1, 2));
    let (x, y) = ((-2.6, 2.6), (-1.9, 1.9));
    let ob = f.config.demos.obstacle;
    for (i, area) in panels.iter().enumerate() {
        let (plot, legend) = area.split_vertically(620);
        let title = if i == 0 {
            "(a) sampling the multimodal conditional"
        } else {
            "(b) moment-matched (unimodal) policy"
        };
        let mut chart = p.chart(&plot, title, x, y, LABELS)?;
        let disc: Vec<(f64, f64)> = (0..=90)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / 90.0;
                (
                    ob.centre[0] + ob.radius * a.cos(),
                    ob.centre[1] + ob.radius * a.sin(),
                )
            })
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                disc,
                RGBColor(200, 200, 200).filled(),
            )))
            .map_err(|e| p.err(e))?;
        p.trajectories(&mut chart, &f.demos, DEMO.stroke_width(2))?;
        if i == 0 {
            p.trajectories(&mut chart, &f.sampled, BLUE.mix(0.8).stroke_width(2))?;
            p.legend(
                &legend,
                &[
                    ("demonstrations", DEMO, false),
                    ("sampled reproductions", BLUE, false),
                    ("obstacle", RGBColor(200, 200, 200), true),
                ],
            )?;
        } else {
            p.trajectories(
                &mut chart,
                std::slice::from_ref(&f.moment_matched),
                RED.stroke_width(3),
            )?;
            p.legend(
                &legend,
                &[
                    ("demonstrations", DEMO, false),
                    ("moment-matched reproduction", RED, false),
                    ("obstacle", RGBColor(200, 200, 200), true),
                ],
            )?;
        }
    }
    root.present().map_err(|e| p.err(e))
}

/// Fig. 3: three panels, mean ± one standard deviation of each model, with the data.
pub(super) fn fig3(path: &Path, figs: &Figures) -> Result<()> {
    let p = Plotter {
        path: path.to_path_buf(),
    };
    let f = &figs.fig3;
    let root = BitMapBackend::new(path, (1680, 640)).into_drawing_area();
    let body = p.frame(
        &root,
        "Fig. 3: 1-D conditional p(u | x), mean ± 1 std (moment matched)",
        &format!(
            "Std at x = {:.1} over std at the data: Dirichlet process {:.1}x, Dirichlet distribution {:.1}x, \
             GMM {:.2}x; dots: the demonstrations' (x, u).",
            f.numbers.x_far,
            f.numbers.dirichlet_process.ratio(),
            f.numbers.dirichlet_distribution.ratio(),
            f.numbers.gmm.ratio()
        ),
    )?;
    let panels = body.split_evenly((1, 3));
    let colours = [BLUE, RED, ORANGE];
    let titles = [
        "(a) Dirichlet process prior",
        "(b) Dirichlet distribution prior",
        "(c) GMM, no prior",
    ];
    let (x0, x1) = f.config.x_range;
    for (i, area) in panels.iter().enumerate() {
        let (plot, legend) = area.split_vertically(500);
        let c = &f.curves[i];
        let mut chart = p.chart(
            &plot,
            titles[i],
            (x0, x1),
            (-3.0, 3.0),
            ("x (position)", "u (velocity)"),
        )?;
        let band: Vec<(f64, f64)> =
            f.xs.iter()
                .zip(c.mean.iter().zip(&c.std))
                .map(|(&x, (m, s))| (x, (m + s).min(3.0)))
                .chain(
                    f.xs.iter()
                        .zip(c.mean.iter().zip(&c.std))
                        .rev()
                        .map(|(&x, (m, s))| (x, (m - s).max(-3.0))),
                )
                .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                band,
                colours[i].mix(0.25).filled(),
            )))
            .map_err(|e| p.err(e))?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                f.xs.iter()
                    .zip(&c.mean)
                    .map(|(&x, &m)| (x, m))
                    .collect::<Vec<_>>(),
                colours[i].stroke_width(3),
            )))
            .map_err(|e| p.err(e))?;
        chart
            .draw_series(f.demos.iter().flat_map(|d| {
                d.states
                    .iter()
                    .zip(&d.commands)
                    .map(|(x, u)| Circle::new((x[0], u[0]), 2, DEMO.filled()))
            }))
            .map_err(|e| p.err(e))?;
        p.legend(
            &legend,
            &[
                ("data", DEMO, true),
                ("E[u | x]", colours[i], false),
                ("± 1 std", on_white(colours[i], 0.25), false),
            ],
        )?;
    }
    root.present().map_err(|e| p.err(e))
}

/// `c` at opacity `alpha` over white (the legend swatch of a translucent band).
fn on_white(c: RGBColor, alpha: f64) -> RGBColor {
    let b = |v: u8| (255.0 - alpha * (255.0 - v as f64)).round() as u8;
    RGBColor(b(c.0), b(c.1), b(c.2))
}

/// Fig. 4: (a) imitation, (b) LQT at t = 0 and t = T - 1, (c) their product and its rollouts.
pub(super) fn fig4(path: &Path, figs: &Figures) -> Result<()> {
    let p = Plotter {
        path: path.to_path_buf(),
    };
    let f = &figs.fig4;
    let n = &f.numbers;
    let last = f.config.horizon - 1;
    let root = BitMapBackend::new(path, (1860, 760)).into_drawing_area();
    let body = p.frame(
        &root,
        &format!("Fig. 4: imitation x LQT with a final target only (horizon {})", f.config.horizon),
        &format!(
            "LQT precision trace {:.1} (t = 0) -> {:.1} (t = {last}); imitation's share of the product's precision: \
             {:.2} on the data, {:.2} -> {:.2} far from it; rollouts from {} starts end within {:.3} of the target.",
            n.lqt_precision_first,
            n.lqt_precision_last,
            n.imitation_share_data_first,
            n.imitation_share_far_first,
            n.imitation_share_far_last,
            n.n_starts,
            n.product_end_distance_max
        ),
    )?;
    let panels = body.split_evenly((1, 3));
    let (x, y) = grid_ranges(&f.config.grid);
    let t0 = "t = 0";
    let t1 = format!("t = {last}");
    for (i, area) in panels.iter().enumerate() {
        let (plot, legend) = area.split_vertically(620);
        let title = [
            "(a) Bayesian GMM policy",
            "(b) LQT policy (final target)",
            "(c) product of (a) and (b)",
        ][i];
        let mut chart = p.chart(&plot, title, x, y, LABELS)?;
        p.trajectories(&mut chart, &f.demos, DEMO.stroke_width(2))?;
        match i {
            0 => {
                p.arrows(&mut chart, &f.imitation, 1.2, PURPLE)?;
                p.legend(
                    &legend,
                    &[("demonstrations", DEMO, false), ("E[u | x]", PURPLE, false)],
                )?;
            }
            1 => {
                // Late (long, clipped) arrows first, so the short early ones stay visible.
                p.arrows(&mut chart, &f.lqt[1], 1.2, RED)?;
                p.arrows(&mut chart, &f.lqt[0], 1.2, BLUE)?;
                p.legend(
                    &legend,
                    &[
                        ("demonstrations", DEMO, false),
                        (t0, BLUE, false),
                        (&t1, RED, false),
                    ],
                )?;
            }
            _ => {
                p.arrows(&mut chart, &f.product[1], 1.2, RED)?;
                p.arrows(&mut chart, &f.product[0], 1.2, BLUE)?;
                p.trajectories(&mut chart, &f.product_rollouts, GREEN.stroke_width(3))?;
                p.starts(&mut chart, &f.product_rollouts, GREEN)?;
                p.legend(
                    &legend,
                    &[
                        ("demos", DEMO, false),
                        (t0, BLUE, false),
                        (&t1, RED, false),
                        ("rollouts", GREEN, false),
                    ],
                )?;
            }
        }
        chart
            .draw_series(std::iter::once(Cross::new(
                (f.target[0], f.target[1]),
                9,
                BLACK.stroke_width(3),
            )))
            .map_err(|e| p.err(e))?;
    }
    root.present().map_err(|e| p.err(e))
}

/// Fig. 5: imitation, conservative and product policies on the limit cycle.
pub(super) fn fig5(path: &Path, figs: &Figures) -> Result<()> {
    let p = Plotter {
        path: path.to_path_buf(),
    };
    let f = &figs.fig5;
    let n = &f.numbers;
    let root = BitMapBackend::new(path, (1860, 760)).into_drawing_area();
    let body = p.frame(
        &root,
        "Fig. 5: a limit cycle: imitation, conservative policy and their product",
        &format!(
            "Rollouts from {} perturbed starts (dots), {} steps; ending within {} of the cycle: imitation {}, \
             conservative {}, product {} (mean turns {:.1}, {:.1}, {:.1}).",
            n.n_starts,
            f.config.steps,
            f.config.tolerance,
            n.imitation.on_cycle,
            n.conservative.on_cycle,
            n.product.on_cycle,
            n.imitation.turns_mean,
            n.conservative.turns_mean,
            n.product.turns_mean
        ),
    )?;
    let panels = body.split_evenly((1, 3));
    let (x, y) = grid_ranges(&f.config.grid);
    let titles = [
        "(a) Bayesian GMM policy alone",
        "(b) conservative policy",
        "(c) product of (a) and (b)",
    ];
    let colours = [RED, BLUE, GREEN];
    for (i, area) in panels.iter().enumerate() {
        let (plot, legend) = area.split_vertically(620);
        let mut chart = p.chart(&plot, titles[i], x, y, LABELS)?;
        p.arrows(&mut chart, &f.fields[i], 1.6, GREY)?;
        p.trajectories(&mut chart, &f.demos, DEMO.stroke_width(2))?;
        p.trajectories(&mut chart, &f.rollouts[i], colours[i].stroke_width(2))?;
        p.starts(&mut chart, &f.rollouts[i], colours[i])?;
        p.legend(
            &legend,
            &[
                ("demonstrations", DEMO, false),
                ("E[u | x]", GREY, false),
                ("rollouts", colours[i], false),
            ],
        )?;
    }
    root.present().map_err(|e| p.err(e))
}
