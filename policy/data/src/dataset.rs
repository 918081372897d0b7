//! Demonstration datasets: [`Dataset`], [`Demo`], [`PixelSource`].

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::codec::{FileKind, decode_file, encode_file, read_file, write_atomic};
use crate::error::DataError;

/// The sampling period of every dataset the project records (50 Hz), and of
/// [`Dataset::new`].
pub const DEFAULT_SAMPLE_PERIOD_SECS: f64 = 0.02;

/// Where pixel coordinates in a dataset come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PixelSource {
    /// Ground-truth 3-D points projected with the simulator's camera model (no image, no
    /// tracker): a stand-in until the vision tracker provides the pixels.
    ProjectedGroundTruth,
    /// Pixels measured by the red/blue blob tracker (the `vision` crate) on frames, rendered
    /// by the simulator or grabbed from a camera, as recorded through the vision service: they
    /// carry the tracker's noise, latency and dropouts.
    Tracker,
}

/// One demonstration: states and commands sampled together.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Demo {
    /// Sample times from the start of the demonstration (seconds).
    pub t_secs: Vec<f64>,
    /// States, one row per sample.
    pub x: Vec<Vec<f64>>,
    /// Commands, one row per sample (applied after the state was read).
    pub u: Vec<Vec<f64>>,
}

impl Demo {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t_secs.len()
    }

    /// Whether the demonstration has no samples.
    pub fn is_empty(&self) -> bool {
        self.t_secs.is_empty()
    }

    /// Duration covered at [`DEFAULT_SAMPLE_PERIOD_SECS`] (samples times the period, seconds);
    /// [`Dataset::total_duration_secs`] uses the dataset's own period.
    pub fn duration_secs(&self) -> f64 {
        self.duration_secs_at(DEFAULT_SAMPLE_PERIOD_SECS)
    }

    /// Duration covered at `sample_period_secs` (samples times the period, seconds).
    pub fn duration_secs_at(&self, sample_period_secs: f64) -> f64 {
        self.t_secs.len() as f64 * sample_period_secs
    }

    /// Appends one sample: the time, the state read, the command applied.
    pub fn push(&mut self, t_secs: f64, x: Vec<f64>, u: Vec<f64>) {
        self.t_secs.push(t_secs);
        self.x.push(x);
        self.u.push(u);
    }
}

/// A set of demonstrations of one task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    /// Task name.
    pub name: String,
    /// Sampling period (seconds).
    pub sample_period_secs: f64,
    /// Where pixel states come from, for datasets with pixels.
    pub pixel_source: Option<PixelSource>,
    /// Names (with units) of the state's components.
    pub state_names: Vec<String>,
    /// Names (with units) of the command's components.
    pub command_names: Vec<String>,
    /// The demonstrations.
    pub demos: Vec<Demo>,
}

impl Dataset {
    /// An empty dataset sampled at [`DEFAULT_SAMPLE_PERIOD_SECS`], with the names (and units)
    /// of the state's components `x` and of the command's `u`; set
    /// [`Dataset::sample_period_secs`] for another period.
    pub fn new(name: &str, pixel_source: Option<PixelSource>, x: &[&str], u: &[&str]) -> Self {
        Dataset {
            name: name.to_owned(),
            sample_period_secs: DEFAULT_SAMPLE_PERIOD_SECS,
            pixel_source,
            state_names: x.iter().map(|s| (*s).to_owned()).collect(),
            command_names: u.iter().map(|s| (*s).to_owned()).collect(),
            demos: Vec::new(),
        }
    }

    /// Total duration of all demonstrations (seconds).
    pub fn total_duration_secs(&self) -> f64 {
        self.demos
            .iter()
            .map(|d| d.duration_secs_at(self.sample_period_secs))
            .sum()
    }

    /// All samples as an `N x (dx + du)` matrix of rows `[x, u]`, for fitting a joint density.
    pub fn to_rows(&self) -> Vec<Vec<f64>> {
        self.demos
            .iter()
            .flat_map(|d| {
                d.x.iter().zip(&d.u).map(|(x, u)| {
                    let mut row = x.clone();
                    row.extend_from_slice(u);
                    row
                })
            })
            .collect()
    }

    /// Checks the invariants every saved or loaded dataset keeps: a positive, finite sample
    /// period; in every demo, as many times as state rows as command rows; every state row as
    /// wide as [`Dataset::state_names`], every command row as wide as
    /// [`Dataset::command_names`]; every number finite. `name` (the file) is used in the
    /// error, which names the demo and sample.
    pub fn validate(&self, name: &str) -> Result<(), DataError> {
        let err = |location: String, reason: String| DataError::InvalidDataset {
            name: name.to_owned(),
            location,
            reason,
        };
        let p = self.sample_period_secs;
        if !(p.is_finite() && p > 0.0) {
            return Err(err(
                String::new(),
                format!("the sample period is {p} s; it must be positive and finite"),
            ));
        }
        let (dx, du) = (self.state_names.len(), self.command_names.len());
        for (i, d) in self.demos.iter().enumerate() {
            let (nt, nx, nu) = (d.t_secs.len(), d.x.len(), d.u.len());
            if nt != nx || nt != nu {
                return Err(err(
                    format!("demo {i}: "),
                    format!(
                        "{nt} times, {nx} states and {nu} commands; every sample needs one of \
                         each"
                    ),
                ));
            }
            for (s, ((t, x), u)) in d.t_secs.iter().zip(&d.x).zip(&d.u).enumerate() {
                let at = || format!("demo {i}, sample {s}: ");
                if !t.is_finite() {
                    return Err(err(at(), format!("the time is {t}; times must be finite")));
                }
                for (row, width, what, names) in [
                    (x, dx, "state", &self.state_names),
                    (u, du, "command", &self.command_names),
                ] {
                    if row.len() != width {
                        return Err(err(
                            at(),
                            format!(
                                "the {what} has {} components but the dataset declares {width} \
                                 ({names:?})",
                                row.len()
                            ),
                        ));
                    }
                    if let Some((c, v)) = row.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                        return Err(err(
                            at(),
                            format!(
                                "{what} component {c} ({}) is {v}; every value must be finite",
                                names[c]
                            ),
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// The dataset as an lfd file ([`FileKind::Dataset`]), after [`Dataset::validate`].
    pub fn to_bytes(&self) -> Result<Vec<u8>, DataError> {
        self.validate("dataset")?;
        Ok(encode_file(FileKind::Dataset, self))
    }

    /// Decodes and validates [`Dataset::to_bytes`]'s output; `name` is used in the errors.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self, DataError> {
        let d: Dataset = decode_file(FileKind::Dataset, bytes, name)?;
        d.validate(name)?;
        Ok(d)
    }

    /// Validates the dataset and writes it to `path` atomically: an invalid dataset or a
    /// failed write leaves any previous file unchanged.
    pub fn save(&self, path: &Path) -> Result<(), DataError> {
        self.validate(&path.display().to_string())?;
        write_atomic(path, &encode_file(FileKind::Dataset, self))
    }

    /// Reads, decodes and validates a dataset written by [`Dataset::save`].
    pub fn load(path: &Path) -> Result<Self, DataError> {
        Self::from_bytes(&read_file(path)?, &path.display().to_string())
    }

    /// The dataset as JSON (for inspection; files are written with [`Dataset::save`]).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a dataset serialises to JSON")
    }

    /// Parses [`Dataset::to_json`]'s output (not validated: see [`Dataset::validate`]).
    pub fn from_json(text: &str) -> Result<Self, DataError> {
        serde_json::from_str(text).map_err(|e| DataError::Corrupt {
            name: "dataset JSON".into(),
            detail: e.to_string(),
        })
    }
}
