//! Seeded k-means++ seeding and Lloyd's k-means, used to initialise the mixture models.
//!
//! **Seeding** (Arthur & Vassilvitskii, "k-means++: the advantages of careful seeding", 2007):
//! the first centre is a data point drawn uniformly; every next centre is a data point drawn with
//! probability proportional to `D(x)^2`, its squared distance to the nearest centre chosen so far.
//! If every remaining point coincides with a centre (all `D(x)^2 = 0`), the next centre is drawn
//! uniformly among the points, so duplicated data never fails.
//!
//! **Lloyd iterations** (Bishop, PRML Sec. 9.1): assign each point to its nearest centre, then move
//! each centre to the mean of its points, until no label changes or `max_iter` is reached. A centre
//! that loses all its points is moved to the point that is farthest from its own centre (taken
//! from a cluster that keeps at least one point), as scikit-learn does, so that exactly `k`
//! non-empty clusters come out whenever the data hold at least `k` distinct points.
//!
//! Data are `N x d` matrices, one point per row. All randomness comes from the caller's RNG.

use nalgebra::DMatrix;
use rand::Rng;

use crate::error::{PolicyError, Result};

/// The result of [`kmeans`]: `k x d` centres (one per row) and each data point's cluster label.
#[derive(Clone, Debug, PartialEq)]
pub struct KMeans {
    /// Cluster centres, `k x d`, one per row.
    pub centers: DMatrix<f64>,
    /// `labels[n]` is the index (row of `centers`) of the centre nearest to data row `n`.
    pub labels: Vec<usize>,
}

impl KMeans {
    /// Sum over the points of the squared distance to their centre (the k-means objective).
    pub fn inertia(&self, data: &DMatrix<f64>) -> f64 {
        let d = data.ncols();
        self.labels
            .iter()
            .enumerate()
            .map(|(n, &l)| {
                (0..d)
                    .map(|j| (data[(n, j)] - self.centers[(l, j)]).powi(2))
                    .sum::<f64>()
            })
            .sum()
    }
}

/// Checks `data` and `k`, and copies the data to row-major order for fast per-point access.
fn validate(data: &DMatrix<f64>, k: usize) -> Result<Vec<f64>> {
    let (n, d) = data.shape();
    if k == 0 {
        return Err(PolicyError::InvalidParameter {
            name: "k",
            reason: "the number of clusters must be at least 1".into(),
        });
    }
    if d == 0 {
        return Err(PolicyError::InvalidParameter {
            name: "data",
            reason: "the data have no columns; pass one point per row with at least one column"
                .into(),
        });
    }
    if k > n {
        return Err(PolicyError::NotEnoughData(format!(
            "{n} data points for k = {k} clusters; use at least as many points as clusters \
             or decrease k"
        )));
    }
    let mut rows = Vec::with_capacity(n * d);
    for i in 0..n {
        for j in 0..d {
            let v = data[(i, j)];
            if !v.is_finite() {
                return Err(PolicyError::NonFinite {
                    context: format!("k-means data, row {i}, column {j} (value {v})"),
                });
            }
            rows.push(v);
        }
    }
    Ok(rows)
}

#[inline]
fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Row-major k-means++ seeding on validated data; returns `k * d` centre coordinates.
fn seed_rows<R: Rng + ?Sized>(rows: &[f64], n: usize, d: usize, k: usize, rng: &mut R) -> Vec<f64> {
    let mut centres = Vec::with_capacity(k * d);
    let first = rng.random_range(0..n);
    centres.extend_from_slice(&rows[first * d..(first + 1) * d]);
    let mut nearest: Vec<f64> = (0..n)
        .map(|i| sq_dist(&rows[i * d..(i + 1) * d], &centres[0..d]))
        .collect();
    for c in 1..k {
        let total: f64 = nearest.iter().sum();
        let pick = if total > 0.0 && total.is_finite() {
            let target = rng.random::<f64>() * total;
            let mut acc = 0.0;
            let mut chosen = None;
            for (i, &w) in nearest.iter().enumerate() {
                acc += w;
                if w > 0.0 && acc >= target {
                    chosen = Some(i);
                    break;
                }
            }
            // Rounding can leave `acc` a hair below `target`: take the last point with mass.
            chosen.unwrap_or_else(|| nearest.iter().rposition(|&w| w > 0.0).unwrap_or(0))
        } else {
            rng.random_range(0..n)
        };
        centres.extend_from_slice(&rows[pick * d..(pick + 1) * d]);
        let new_centre = &centres[c * d..(c + 1) * d];
        for (i, near) in nearest.iter_mut().enumerate() {
            let dist = sq_dist(&rows[i * d..(i + 1) * d], new_centre);
            if dist < *near {
                *near = dist;
            }
        }
    }
    centres
}

fn rows_to_matrix(rows: &[f64], nrows: usize, ncols: usize) -> DMatrix<f64> {
    DMatrix::from_row_slice(nrows, ncols, rows)
}

/// k-means++ seeding: `k` rows of `data` (`N x d`, one point per row) chosen with probability
/// proportional to the squared distance to the nearest centre already chosen.
///
/// Errors: `k = 0` ([`PolicyError::InvalidParameter`]), `k > N`
/// ([`PolicyError::NotEnoughData`]), a NaN or infinite entry ([`PolicyError::NonFinite`], naming
/// its row and column).
pub fn kmeans_plus_plus<R: Rng + ?Sized>(
    data: &DMatrix<f64>,
    k: usize,
    rng: &mut R,
) -> Result<DMatrix<f64>> {
    let rows = validate(data, k)?;
    let (n, d) = data.shape();
    Ok(rows_to_matrix(&seed_rows(&rows, n, d, k, rng), k, d))
}

/// Assigns every point to its nearest centre; returns whether any label changed.
fn assign(
    rows: &[f64],
    d: usize,
    centres: &[f64],
    labels: &mut [usize],
    dists: &mut [f64],
) -> bool {
    let k = centres.len() / d;
    let mut changed = false;
    for (i, (label, dist)) in labels.iter_mut().zip(dists.iter_mut()).enumerate() {
        let x = &rows[i * d..(i + 1) * d];
        let mut best = 0;
        let mut best_d = f64::INFINITY;
        for c in 0..k {
            let dc = sq_dist(x, &centres[c * d..(c + 1) * d]);
            if dc < best_d {
                best_d = dc;
                best = c;
            }
        }
        if *label != best {
            *label = best;
            changed = true;
        }
        *dist = best_d;
    }
    changed
}

/// Lloyd's k-means from k-means++ seeds (see the module docs), at most `max_iter` iterations
/// (`max_iter = 0` returns the seeds with their labels).
///
/// Errors as [`kmeans_plus_plus`].
pub fn kmeans<R: Rng + ?Sized>(
    data: &DMatrix<f64>,
    k: usize,
    max_iter: usize,
    rng: &mut R,
) -> Result<KMeans> {
    let rows = validate(data, k)?;
    let (n, d) = data.shape();
    let centres = seed_rows(&rows, n, d, k, rng);
    Ok(lloyd(&rows, n, d, centres, max_iter))
}

/// Lloyd iterations on validated row-major data from the given `k * d` initial centres.
fn lloyd(rows: &[f64], n: usize, d: usize, mut centres: Vec<f64>, max_iter: usize) -> KMeans {
    let k = centres.len() / d;
    let mut labels = vec![usize::MAX; n];
    let mut dists = vec![0.0; n];
    let mut counts = vec![0usize; k];
    let mut sums = vec![0.0; k * d];
    assign(rows, d, &centres, &mut labels, &mut dists);
    for _ in 0..max_iter {
        // Update step: centre = mean of its points.
        counts.iter_mut().for_each(|c| *c = 0);
        sums.iter_mut().for_each(|s| *s = 0.0);
        for (i, &l) in labels.iter().enumerate() {
            counts[l] += 1;
            for j in 0..d {
                sums[l * d + j] += rows[i * d + j];
            }
        }
        for c in 0..k {
            if counts[c] > 0 {
                let inv = 1.0 / counts[c] as f64;
                for j in 0..d {
                    centres[c * d + j] = sums[c * d + j] * inv;
                }
            }
        }
        // Empty clusters: move each to the point farthest from its centre, taken from a
        // cluster that keeps at least one point.
        for c in 0..k {
            if counts[c] > 0 {
                continue;
            }
            let far = (0..n)
                .filter(|&i| counts[labels[i]] > 1)
                .max_by(|&a, &b| dists[a].total_cmp(&dists[b]));
            if let Some(i) = far {
                counts[labels[i]] -= 1;
                counts[c] = 1;
                labels[i] = c;
                dists[i] = 0.0;
                centres[c * d..(c + 1) * d].copy_from_slice(&rows[i * d..(i + 1) * d]);
            }
        }
        if !assign(rows, d, &centres, &mut labels, &mut dists) {
            break;
        }
    }
    KMeans {
        centers: rows_to_matrix(&centres, k, d),
        labels,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Three well-separated blobs of 30 points each around (0,0), (10,0), (0,10).
    fn blobs() -> DMatrix<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let centres = [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0)];
        DMatrix::from_fn(90, 2, |i, j| {
            let c = centres[i / 30];
            let base = if j == 0 { c.0 } else { c.1 };
            base + rng.random_range(-0.5..0.5)
        })
    }

    #[test]
    fn kmeans_finds_separated_blobs() {
        let data = blobs();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let km = kmeans(&data, 3, 100, &mut rng).unwrap();
        assert_eq!(km.centers.shape(), (3, 2));
        // Every blob maps to one label, and the three labels differ.
        let blob_labels: Vec<usize> = (0..3).map(|b| km.labels[b * 30]).collect();
        for (b, &label) in blob_labels.iter().enumerate() {
            assert!(km.labels[b * 30..(b + 1) * 30].iter().all(|&l| l == label));
        }
        let mut sorted = blob_labels.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 3);
        // Centres within 0.2 of the true blob centres.
        let truth = [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0)];
        for (b, &(x, y)) in truth.iter().enumerate() {
            let l = blob_labels[b];
            assert!((km.centers[(l, 0)] - x).abs() < 0.2 && (km.centers[(l, 1)] - y).abs() < 0.2);
        }
        assert!(km.inertia(&data) < 90.0 * 0.5);
    }

    #[test]
    fn seeding_is_reproducible_and_picks_data_rows() {
        let data = blobs();
        let a = kmeans_plus_plus(&data, 3, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
        let b = kmeans_plus_plus(&data, 3, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
        assert_eq!(a, b);
        for c in 0..3 {
            assert!((0..data.nrows()).any(|i| data.row(i) == a.row(c)));
        }
        // With separated blobs, D^2 seeding puts the 3 seeds in 3 different blobs.
        let blob_of = |c: usize| {
            let (x, y) = (a[(c, 0)], a[(c, 1)]);
            if x > 5.0 {
                1
            } else if y > 5.0 {
                2
            } else {
                0
            }
        };
        let mut blobs_hit: Vec<_> = (0..3).map(blob_of).collect();
        blobs_hit.sort_unstable();
        assert_eq!(blobs_hit, vec![0, 1, 2]);
    }

    #[test]
    fn duplicate_points_and_k_equals_n() {
        // Five copies of one point and one other point; k = 2 must give two distinct centres.
        let mut data = DMatrix::from_element(6, 2, 1.0);
        data[(5, 0)] = 4.0;
        let km = kmeans(&data, 2, 50, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
        assert_ne!(km.labels[0], km.labels[5]);
        // All points identical, k = 3 = N: seeding falls back to uniform draws and never fails.
        let same = DMatrix::from_element(3, 2, 2.0);
        let km = kmeans(&same, 3, 10, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
        assert_eq!(km.labels.len(), 3);
        assert!(km.centers.iter().all(|&v| v == 2.0));
        // k = N with distinct points: every point is its own centre, inertia 0.
        let data = DMatrix::from_row_slice(3, 1, &[0.0, 1.0, 5.0]);
        let km = kmeans(&data, 3, 10, &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
        assert_eq!(km.inertia(&data), 0.0);
    }

    #[test]
    fn empty_cluster_is_refilled() {
        // Centre 1 starts far from every point, so it is empty after the first assignment; it
        // must be moved onto the farthest point and end with a non-empty cluster.
        let rows = [0.0, 0.1, 0.2, 10.0, 10.1, 10.2];
        let km = lloyd(&rows, 6, 1, vec![5.0, 100.0], 20);
        let ones = km.labels.iter().filter(|&&l| l == 1).count();
        assert!(ones > 0 && ones < 6, "labels {:?}", km.labels);
        assert_eq!(km.labels[0], km.labels[2]);
        assert_ne!(km.labels[0], km.labels[5]);
        assert!(km.centers[(1, 0)] < 20.0);
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let data = blobs();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert!(matches!(
            kmeans(&data, 0, 10, &mut rng),
            Err(PolicyError::InvalidParameter { name: "k", .. })
        ));
        assert!(matches!(
            kmeans(&data, 91, 10, &mut rng),
            Err(PolicyError::NotEnoughData(_))
        ));
        let mut bad = data.clone();
        bad[(4, 1)] = f64::NAN;
        match kmeans_plus_plus(&bad, 2, &mut rng) {
            Err(PolicyError::NonFinite { context }) => {
                assert!(
                    context.contains("row 4") && context.contains("column 1"),
                    "{context}"
                )
            }
            other => panic!("expected NonFinite, got {other:?}"),
        }
        let empty = DMatrix::<f64>::zeros(0, 2);
        assert!(kmeans(&empty, 1, 10, &mut rng).is_err());
        let no_cols = DMatrix::<f64>::zeros(3, 0);
        assert!(kmeans(&no_cols, 1, 10, &mut rng).is_err());
    }
}
