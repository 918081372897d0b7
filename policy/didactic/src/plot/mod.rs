//! PNG rendering of Figs. 1-5 with `plotters` (bitmap backend, PNG encoder, text through
//! `ab_glyph` from a TrueType file: no fontconfig or freetype). The figure *data* comes from
//! the `fig1`..`fig5` modules; this module only draws it.
//!
//! Each PNG has a title line, a caption line, labelled axes, and legends in strips below the
//! panels (never over the data); colour maps have a colour bar.
//!
//! Text needs a font: [`register_font`] loads one (by default [`DEFAULT_FONT`], DejaVu Sans of
//! the Debian package `fonts-dejavu-core`) into plotters' font table, which is process-wide;
//! the first registration wins.

mod figs;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{FontStyle, RGBColor};

use crate::error::{DidacticError, Result};
use crate::field::FlowField;
use crate::figures::Figures;
use crate::system::Trajectory;

/// DejaVu Sans, from the Debian package `fonts-dejavu-core`.
pub const DEFAULT_FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// The PNG file names, Fig. 1 to Fig. 5.
pub const FILE_NAMES: [&str; 5] = [
    "fig1_bayesian_vs_gmr.png",
    "fig2_multimodal_obstacle.png",
    "fig3_uncertainty_1d.png",
    "fig4_imitation_lqt.png",
    "fig5_limit_cycle.png",
];

static FONT: OnceLock<PathBuf> = OnceLock::new();

/// Registers the TrueType font at `path` as plotters' `sans-serif` (once per process: later
/// calls keep the first font). Errors name the Debian package to install.
pub fn register_font(path: &Path) -> Result<()> {
    if FONT.get().is_some() {
        return Ok(());
    }
    let bytes = std::fs::read(path).map_err(|cause| DidacticError::FontMissing {
        path: path.to_path_buf(),
        cause,
    })?;
    // plotters keeps `&'static` font data in its process-wide table: the bytes live as long as
    // the process, once.
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).map_err(|_| {
        DidacticError::BadFont {
            path: path.to_path_buf(),
        }
    })?;
    let _ = FONT.set(path.to_path_buf());
    Ok(())
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Colours of the figures.
const DEMO: RGBColor = RGBColor(20, 20, 20);
const BLUE: RGBColor = RGBColor(31, 119, 180);
const RED: RGBColor = RGBColor(214, 39, 40);
const ORANGE: RGBColor = RGBColor(230, 150, 20);
const GREEN: RGBColor = RGBColor(44, 160, 44);
const PURPLE: RGBColor = RGBColor(148, 103, 189);
const GREY: RGBColor = RGBColor(120, 120, 120);

/// Reversed viridis: `v = 0` (low entropy, certain) is yellow, `v = 1` dark purple, as in the
/// paper's Fig. 1 ("yellow color is for lower entropy").
fn colour_map(v: f64) -> RGBColor {
    const STOPS: [(u8, u8, u8); 6] = [
        (253, 231, 37),
        (122, 209, 81),
        (34, 168, 132),
        (42, 120, 142),
        (65, 68, 135),
        (68, 1, 84),
    ];
    let v = if v.is_finite() {
        v.clamp(0.0, 1.0)
    } else {
        1.0
    };
    let s = v * (STOPS.len() - 1) as f64;
    let i = (s.floor() as usize).min(STOPS.len() - 2);
    let f = s - i as f64;
    let mix = |a: u8, b: u8| (a as f64 + (b as f64 - a as f64) * f).round() as u8;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

struct Plotter {
    path: PathBuf,
}

impl Plotter {
    fn err(&self, e: impl std::fmt::Display) -> DidacticError {
        DidacticError::Plot {
            path: self.path.clone(),
            reason: e.to_string(),
        }
    }

    /// White background, a title line and a caption line; returns the area below them.
    fn frame<'a>(&self, root: &Area<'a>, title: &str, caption: &str) -> Result<Area<'a>> {
        root.fill(&WHITE).map_err(|e| self.err(e))?;
        let (top, rest) = root.split_vertically(78);
        top.draw_text(
            title,
            &("sans-serif", 26).into_font().color(&BLACK),
            (16, 8),
        )
        .map_err(|e| self.err(e))?;
        top.draw_text(
            caption,
            &("sans-serif", 17).into_font().color(&GREY),
            (16, 46),
        )
        .map_err(|e| self.err(e))?;
        Ok(rest)
    }

    /// A chart with labelled axes over the given ranges.
    fn chart<'a, 'b>(
        &self,
        area: &'a Area<'b>,
        title: &str,
        x: (f64, f64),
        y: (f64, f64),
        labels: (&str, &str),
    ) -> Result<Chart<'a, 'b>> {
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(48)
            .y_label_area_size(60)
            .build_cartesian_2d(x.0..x.1, y.0..y.1)
            .map_err(|e| self.err(e))?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(labels.0)
            .y_desc(labels.1)
            .axis_desc_style(("sans-serif", 18))
            .label_style(("sans-serif", 15))
            .x_labels(7)
            .y_labels(7)
            .draw()
            .map_err(|e| self.err(e))?;
        Ok(chart)
    }

    /// The entropy colour map, one rectangle per grid cell, normalised to `[lo, hi]`.
    fn heat(&self, chart: &mut Chart, field: &FlowField, (lo, hi): (f64, f64)) -> Result<()> {
        let (w, h) = field.grid.cell();
        chart
            .draw_series(field.points.iter().zip(&field.entropy).map(|(p, &e)| {
                Rectangle::new(
                    [
                        (p[0] - 0.5 * w, p[1] - 0.5 * h),
                        (p[0] + 0.5 * w, p[1] + 0.5 * h),
                    ],
                    colour_map((e - lo) / (hi - lo)).filled(),
                )
            }))
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    /// Arrows of `E[u | x]`: length proportional to the speed, clipped at `max_speed` (then
    /// 0.9 cell).
    fn arrows(
        &self,
        chart: &mut Chart,
        field: &FlowField,
        max_speed: f64,
        colour: RGBColor,
    ) -> Result<()> {
        let (w, h) = field.grid.cell();
        let len = 0.9 * w.min(h);
        let mut paths = Vec::with_capacity(3 * field.points.len());
        for (p, m) in field.points.iter().zip(&field.mean) {
            let speed = m[0].hypot(m[1]);
            if speed <= 1e-9 || !speed.is_finite() {
                continue;
            }
            let l = len * (speed / max_speed).min(1.0);
            let (dx, dy) = (m[0] / speed * l, m[1] / speed * l);
            let (x0, y0) = (p[0] - 0.5 * dx, p[1] - 0.5 * dy);
            let (x1, y1) = (p[0] + 0.5 * dx, p[1] + 0.5 * dy);
            paths.push(vec![(x0, y0), (x1, y1)]);
            for s in [1.0, -1.0] {
                // Head: two strokes at ±25° back from the tip, 35 % of the arrow.
                let (c, sn) = (25f64.to_radians().cos(), s * 25f64.to_radians().sin());
                let (bx, by) = (-dx * 0.35, -dy * 0.35);
                paths.push(vec![
                    (x1, y1),
                    (x1 + c * bx - sn * by, y1 + sn * bx + c * by),
                ]);
            }
        }
        chart
            .draw_series(
                paths
                    .into_iter()
                    .map(|p| PathElement::new(p, colour.stroke_width(2))),
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    fn trajectories(
        &self,
        chart: &mut Chart,
        trajs: &[Trajectory],
        style: ShapeStyle,
    ) -> Result<()> {
        chart
            .draw_series(trajs.iter().map(|t| {
                PathElement::new(
                    t.states.iter().map(|s| (s[0], s[1])).collect::<Vec<_>>(),
                    style,
                )
            }))
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    fn starts(&self, chart: &mut Chart, trajs: &[Trajectory], colour: RGBColor) -> Result<()> {
        chart
            .draw_series(
                trajs
                    .iter()
                    .map(|t| Circle::new((t.states[0][0], t.states[0][1]), 5, colour.filled())),
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    /// A legend strip: a short line (or dot) and a label per item, left to right.
    fn legend(&self, area: &Area, items: &[(&str, RGBColor, bool)]) -> Result<()> {
        let font = ("sans-serif", 16).into_font().color(&BLACK);
        let mut x = 70;
        let y = 16;
        for (label, colour, dot) in items {
            if *dot {
                area.draw(&Circle::new((x + 14, y), 5, colour.filled()))
                    .map_err(|e| self.err(e))?;
            } else {
                area.draw(&PathElement::new(
                    vec![(x, y), (x + 28, y)],
                    colour.stroke_width(3),
                ))
                .map_err(|e| self.err(e))?;
            }
            area.draw_text(label, &font, (x + 36, y - 9))
                .map_err(|e| self.err(e))?;
            let (w, _) = area
                .estimate_text_size(label, &font)
                .map_err(|e| self.err(e))?;
            x += 36 + w as i32 + 28;
        }
        Ok(())
    }

    /// A vertical colour bar for `[lo, hi]` with its label.
    fn colour_bar(&self, area: &Area, (lo, hi): (f64, f64), label: &str) -> Result<()> {
        let mut chart = ChartBuilder::on(area)
            .margin_top(40)
            .margin_bottom(60)
            .margin_right(10)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..1.0, lo..hi)
            .map_err(|e| self.err(e))?;
        chart
            .configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .y_desc(label)
            .axis_desc_style(("sans-serif", 16))
            .label_style(("sans-serif", 14))
            .y_labels(8)
            .draw()
            .map_err(|e| self.err(e))?;
        let n = 100;
        chart
            .draw_series((0..n).map(|i| {
                let a = lo + (hi - lo) * i as f64 / n as f64;
                let b = lo + (hi - lo) * (i + 1) as f64 / n as f64;
                Rectangle::new(
                    [(0.0, a), (1.0, b)],
                    colour_map(i as f64 / (n - 1) as f64).filled(),
                )
            }))
            .map_err(|e| self.err(e))?;
        Ok(())
    }
}

fn joint_range(fields: &[&FlowField]) -> (f64, f64) {
    let (lo, hi) = fields
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), f| {
            let (c, d) = f.entropy_range();
            (a.min(c), b.max(d))
        });
    if hi > lo {
        (lo, hi)
    } else {
        (lo - 0.5, lo + 0.5)
    }
}

/// Draws the five figures into `out_dir` (created if needed), with the font at `font`, and
/// returns the PNG paths in figure order.
pub fn render(figs: &Figures, out_dir: &Path, font: &Path) -> Result<Vec<PathBuf>> {
    register_font(font)?;
    std::fs::create_dir_all(out_dir).map_err(|cause| DidacticError::Io {
        path: out_dir.to_path_buf(),
        cause,
    })?;
    let paths: Vec<PathBuf> = FILE_NAMES.iter().map(|f| out_dir.join(f)).collect();
    figs::fig1(&paths[0], figs)?;
    figs::fig2(&paths[1], figs)?;
    figs::fig3(&paths[2], figs)?;
    figs::fig4(&paths[3], figs)?;
    figs::fig5(&paths[4], figs)?;
    Ok(paths)
}
