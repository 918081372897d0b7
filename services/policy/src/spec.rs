//! The policy server's launch descriptor: a TOML [`PolicySpec`] with the same fields as the
//! command line, which overrides it ([`Settings::resolve`]).

use lfd_tasks::{Combination, Task};
use serde::{Deserialize, Deserializer};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The default input timeout: how long a state waits for its pixel state (milliseconds).
pub const DEFAULT_INPUT_TIMEOUT_MS: u64 = 1000;

/// The default oldest pixel state used between camera frames (milliseconds): three frames of
/// a 30 Hz camera.
pub const DEFAULT_PIXEL_MAX_AGE_MS: u64 = 100;

/// What to run, as a TOML file (`--spec FILE`). Every field is optional; unknown fields are
/// refused, and errors name the file, the line and the field. Relative model paths are taken
/// from the spec file's folder.
///
/// ```
/// let spec = lfd_policy::PolicySpec::parse(
///     "task = \"peg-in-hole\"\ncombination = \"im+oc\"\nmodel = \"peg_in_hole.model\"\n",
///     std::path::Path::new("demo/policy.toml"),
/// )
/// .unwrap();
/// assert_eq!(spec.task, Some(lfd_tasks::Task::PegInHole));
/// assert_eq!(spec.model.unwrap(), std::path::Path::new("demo/peg_in_hole.model"));
/// let err = lfd_policy::PolicySpec::parse("tsak = \"wiping\"\n", "p.toml".as_ref()).unwrap_err();
/// assert!(err.to_string().contains("line 1") && err.to_string().contains("tsak"), "{err}");
/// ```
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicySpec {
    /// `obstacle`, `peg-in-hole` (or `peg_in_hole`) or `wiping`.
    #[serde(default, deserialize_with = "de_task")]
    pub task: Option<Task>,
    /// The experts fused, e.g. `im+cs+oc` (default: the task's).
    #[serde(default)]
    pub combination: Option<Combination>,
    /// A task model file (`lfd-model-task`).
    #[serde(default)]
    pub model: Option<PathBuf>,
    /// Peg-in-hole: a calibration model file (`lfd-model-calibration`).
    #[serde(default)]
    pub calibration: Option<PathBuf>,
    /// How long a state waits for its inputs (milliseconds).
    #[serde(default)]
    pub input_timeout_ms: Option<u64>,
    /// Peg-in-hole, between camera frames: the oldest pixel state used (milliseconds).
    #[serde(default)]
    pub pixel_max_age_ms: Option<u64>,
}

fn de_task<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Task>, D::Error> {
    let s = String::deserialize(d)?;
    s.parse().map(Some).map_err(serde::de::Error::custom)
}

/// Why a spec or the settings could not be had.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    /// The file could not be read.
    #[error("cannot read the policy spec {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a valid spec (the message names the line and the field).
    #[error("invalid policy spec {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// toml's message, with the line, the column and the field.
        message: String,
    },
    /// The settings do not make a server.
    #[error("{0}")]
    Invalid(String),
}

impl PolicySpec {
    /// Reads and parses `path`.
    pub fn load(path: &Path) -> Result<Self, SpecError> {
        let text = std::fs::read_to_string(path).map_err(|source| SpecError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses `text` read from `path` (used in errors and to resolve relative model paths).
    pub fn parse(text: &str, path: &Path) -> Result<Self, SpecError> {
        let mut spec: PolicySpec = toml::from_str(text).map_err(|e| SpecError::Parse {
            path: path.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        let dir = path.parent().unwrap_or(Path::new(""));
        for p in [&mut spec.model, &mut spec.calibration]
            .into_iter()
            .flatten()
        {
            if p.is_relative() {
                *p = dir.join(&*p);
            }
        }
        Ok(spec)
    }
}

/// What the server runs: the spec with the command line's flags on top, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// The task.
    pub task: Task,
    /// The combination (checked against the task).
    pub combination: Combination,
    /// The task model file to start from, if any.
    pub model: Option<PathBuf>,
    /// The calibration model file to start from, if any (peg-in-hole).
    pub calibration: Option<PathBuf>,
    /// How long a state waits for its inputs.
    pub input_timeout: Duration,
    /// Peg-in-hole, on a tick without a frame due: the oldest pixel state used (its older
    /// camera frame at most this much older than the state).
    pub pixel_max_age: Duration,
}

impl Settings {
    /// `flags` (the command line) over `spec`; errors when no task is given, the combination
    /// has an expert the task lacks, or a calibration is given for a task without one.
    pub fn resolve(spec: PolicySpec, flags: PolicySpec) -> Result<Self, SpecError> {
        let task = flags.task.or(spec.task).ok_or_else(|| {
            SpecError::Invalid(
                "no task: give --task obstacle|peg-in-hole|wiping, or `task` in the --spec file"
                    .into(),
            )
        })?;
        let combination = flags
            .combination
            .or(spec.combination)
            .unwrap_or_else(|| task.default_combination());
        combination
            .check_for(task)
            .map_err(|e| SpecError::Invalid(format!("combination {combination}: {e}")))?;
        let calibration = flags.calibration.or(spec.calibration);
        if calibration.is_some() && task != Task::PegInHole {
            return Err(SpecError::Invalid(format!(
                "a calibration model is only used by peg-in-hole, not by {task}: drop \
                 --calibration (or `calibration` in the spec)"
            )));
        }
        Ok(Settings {
            task,
            combination,
            model: flags.model.or(spec.model),
            calibration,
            input_timeout: Duration::from_millis(
                flags
                    .input_timeout_ms
                    .or(spec.input_timeout_ms)
                    .unwrap_or(DEFAULT_INPUT_TIMEOUT_MS),
            ),
            pixel_max_age: Duration::from_millis(
                flags
                    .pixel_max_age_ms
                    .or(spec.pixel_max_age_ms)
                    .unwrap_or(DEFAULT_PIXEL_MAX_AGE_MS),
            ),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<PolicySpec, SpecError> {
        PolicySpec::parse(text, Path::new("/specs/p.toml"))
    }

    #[test]
    fn a_full_spec_parses_and_paths_are_relative_to_it() {
        let s = parse(
            "task = \"wiping\"\ncombination = \"im\"\nmodel = \"w.model\"\n\
             calibration = \"/abs/c.model\"\ninput_timeout_ms = 250\n",
        )
        .unwrap();
        assert_eq!(s.task, Some(Task::Wiping));
        assert_eq!(s.combination, Some("im".parse().unwrap()));
        assert_eq!(s.model.as_deref(), Some(Path::new("/specs/w.model")));
        assert_eq!(s.calibration.as_deref(), Some(Path::new("/abs/c.model")));
        assert_eq!(s.input_timeout_ms, Some(250));
    }

    #[test]
    fn errors_name_the_file_line_and_field() {
        let e = parse("task = \"obstacle\"\nmodle = \"x\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("/specs/p.toml") && e.contains("line 2") && e.contains("modle"),
            "{e}"
        );
        let e = parse("input_timeout_ms = \"soon\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("line 1") && e.contains("input_timeout_ms"),
            "{e}"
        );
        let e = parse("task = \"juggling\"\n").unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("juggling"), "{e}");
        let e = parse("combination = \"im+xx\"\n").unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("xx"), "{e}");
    }

    #[test]
    fn flags_override_the_spec_and_defaults_fill_in() {
        let spec = parse("task = \"obstacle\"\ninput_timeout_ms = 5\n").unwrap();
        let flags = PolicySpec {
            combination: Some("im+gmr".parse().unwrap()),
            ..Default::default()
        };
        let s = Settings::resolve(spec.clone(), flags).unwrap();
        assert_eq!(s.task, Task::Obstacle);
        assert_eq!(s.combination.to_string(), "im+gmr");
        assert_eq!(s.input_timeout, Duration::from_millis(5));
        let s = Settings::resolve(spec, PolicySpec::default()).unwrap();
        assert_eq!(s.combination, Task::Obstacle.default_combination());
        let peg = PolicySpec {
            task: Some(Task::PegInHole),
            ..Default::default()
        };
        let s = Settings::resolve(PolicySpec::default(), peg).unwrap();
        assert_eq!(s.combination.to_string(), "im+cs+oc");
        assert_eq!(
            s.input_timeout,
            Duration::from_millis(DEFAULT_INPUT_TIMEOUT_MS)
        );
    }

    #[test]
    fn settings_that_make_no_server_are_refused() {
        let e = Settings::resolve(PolicySpec::default(), PolicySpec::default()).unwrap_err();
        assert!(e.to_string().contains("--task"), "{e}");
        let flags = PolicySpec {
            task: Some(Task::Wiping),
            combination: Some("im+oc".parse().unwrap()),
            ..Default::default()
        };
        let e = Settings::resolve(PolicySpec::default(), flags).unwrap_err();
        assert!(e.to_string().contains("oc"), "{e}");
        let flags = PolicySpec {
            task: Some(Task::Obstacle),
            calibration: Some("c.model".into()),
            ..Default::default()
        };
        assert!(Settings::resolve(PolicySpec::default(), flags).is_err());
    }
}
