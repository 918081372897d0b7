//! Flow fields on a regular grid: the quantities the figures draw (the expected command
//! `E[u | x]` as arrows, the entropy of `p(u | x)` as a colour map) and the distances from
//! grid points to the demonstrated states.

use policy::nalgebra::DVector;

use crate::error::{Result, invalid};
use crate::system::Trajectory;

/// A regular `nx x ny` grid over `[x_min, x_max] x [y_min, y_max]` (cell centres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    /// Abscissa range.
    pub x: (f64, f64),
    /// Ordinate range.
    pub y: (f64, f64),
    /// Number of columns.
    pub nx: usize,
    /// Number of rows.
    pub ny: usize,
}

impl Grid {
    /// Checks the grid (at least 2 x 2 cells, increasing ranges).
    pub fn check(&self) -> Result<()> {
        let increasing = |(a, b): (f64, f64)| a < b && a.is_finite() && b.is_finite();
        if self.nx < 2 || self.ny < 2 || !increasing(self.x) || !increasing(self.y) {
            return invalid("grid", "need at least 2 x 2 cells and increasing ranges");
        }
        Ok(())
    }

    /// Cell width and height.
    pub fn cell(&self) -> (f64, f64) {
        (
            (self.x.1 - self.x.0) / self.nx as f64,
            (self.y.1 - self.y.0) / self.ny as f64,
        )
    }

    /// The cell centres, row by row (`i + nx j` for column `i`, row `j`).
    pub fn points(&self) -> Vec<[f64; 2]> {
        let (w, h) = self.cell();
        (0..self.ny)
            .flat_map(|j| {
                (0..self.nx).map(move |i| {
                    [
                        self.x.0 + (i as f64 + 0.5) * w,
                        self.y.0 + (j as f64 + 0.5) * h,
                    ]
                })
            })
            .collect()
    }
}

/// A policy's summary on a grid: `E[u | x]` and the entropy of `p(u | x)` per cell centre.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowField {
    /// The grid.
    pub grid: Grid,
    /// The cell centres (see [`Grid::points`]).
    pub points: Vec<[f64; 2]>,
    /// `E[u | x]` per point.
    pub mean: Vec<[f64; 2]>,
    /// The entropy (nats) of the (moment-matched) `p(u | x)` per point.
    pub entropy: Vec<f64>,
}

impl FlowField {
    /// Evaluates `f(x) = (E[u | x], H(p(u | x)))` at every cell centre.
    pub fn evaluate<F>(grid: Grid, mut f: F) -> Result<Self>
    where
        F: FnMut(&DVector<f64>) -> Result<([f64; 2], f64)>,
    {
        grid.check()?;
        let points = grid.points();
        let mut mean = Vec::with_capacity(points.len());
        let mut entropy = Vec::with_capacity(points.len());
        for p in &points {
            let (m, h) = f(&DVector::from_column_slice(p))?;
            mean.push(m);
            entropy.push(h);
        }
        Ok(Self {
            grid,
            points,
            mean,
            entropy,
        })
    }

    /// The entropy range `(min, max)`.
    pub fn entropy_range(&self) -> (f64, f64) {
        self.entropy
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &h| {
                (a.min(h), b.max(h))
            })
    }
}

/// The distance from `p` to the nearest demonstrated state.
pub fn distance_to_demos(p: &[f64], demos: &[Trajectory]) -> f64 {
    demos
        .iter()
        .flat_map(|d| d.states.iter())
        .map(|s| {
            s.iter()
                .zip(p)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

/// The median of a non-empty slice (NaN for an empty one).
pub fn median(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_points_are_cell_centres() {
        let g = Grid {
            x: (0.0, 2.0),
            y: (-1.0, 1.0),
            nx: 2,
            ny: 4,
        };
        let p = g.points();
        assert_eq!(p.len(), 8);
        assert_eq!(p[0], [0.5, -0.75]);
        assert_eq!(p[7], [1.5, 0.75]);
        assert_eq!(median(&[3.0, 1.0, 2.0, 10.0]), 2.5);
    }
}
