//! The learning stages' cache: where it is ([`cache_dir`]) and the names of a task's files in
//! it ([`StageFiles`]).
//!
//! Not the stages that write them ([`crate::pipeline`]), nor the checks of what they hold.

use anyhow::{Result, anyhow};
use std::path::{Path, PathBuf};

/// The stage files of one task in a cache directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StageFiles {
    /// The directory.
    pub dir: PathBuf,
    /// `calibration.model` (peg-in-hole's camera model).
    pub calibration: PathBuf,
    /// `{task}.dataset`: the recorded demonstrations.
    pub dataset: PathBuf,
    /// `{task}.model`: the trained task model.
    pub model: PathBuf,
}

impl StageFiles {
    /// The files of `task` in `dir`.
    pub fn new(dir: &Path, task: lfd_tasks::Task) -> Self {
        StageFiles {
            dir: dir.to_path_buf(),
            calibration: dir.join("calibration.model"),
            dataset: dir.join(format!("{}.dataset", task.name())),
            model: dir.join(format!("{}.model", task.name())),
        }
    }
}

/// The cache directory: `explicit`, else `$LFD_CACHE_DIR`, else `$XDG_CACHE_HOME/lfd/pipeline`,
/// else `$HOME/.cache/lfd/pipeline` (empty variables count as unset).
pub fn cache_dir(explicit: Option<PathBuf>) -> Result<PathBuf> {
    let var = |name: &str| std::env::var_os(name).filter(|v| !v.is_empty());
    if let Some(d) = explicit {
        return Ok(d);
    }
    if let Some(d) = var("LFD_CACHE_DIR") {
        return Ok(PathBuf::from(d));
    }
    if let Some(d) = var("XDG_CACHE_HOME") {
        return Ok(PathBuf::from(d).join("lfd").join("pipeline"));
    }
    match var("HOME") {
        Some(h) => Ok(PathBuf::from(h).join(".cache").join("lfd").join("pipeline")),
        None => Err(anyhow!(
            "no cache directory: set LFD_CACHE_DIR (or XDG_CACHE_HOME or HOME), or pass --cache"
        )),
    }
}
