//! The Python drivers of `deploy/drivers/` and a learned obstacle model, shared by the tests
//! that run external devices (`external.rs`, `deploy.rs`).
#![allow(dead_code)] // each test crate uses its own part

use lfd_tests::temp_dir;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The workspace's root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace")
        .to_path_buf()
}

/// deploy/CONTRACT.md.
pub fn contract() -> String {
    std::fs::read_to_string(repo().join("deploy/CONTRACT.md")).expect("deploy/CONTRACT.md")
}

/// The kinematic robot driver.
pub fn driver_path() -> String {
    repo()
        .join("deploy/drivers/kinematic_robot.py")
        .display()
        .to_string()
}

/// The interpreter of the interoperability venv (`deploy/python-env.sh`).
pub fn python() -> String {
    lfd_tests::interop_python()
}

/// A stage cache with an obstacle dataset and model (robot_sim's scripted demonstrations),
/// made once per test process.
pub fn obstacle_cache() -> &'static PathBuf {
    static CACHE: OnceLock<PathBuf> = OnceLock::new();
    CACHE.get_or_init(|| {
        let dir = temp_dir("external_cache");
        let task = lfd_tasks::Task::Obstacle;
        let (data, _) = robot_sim::demos::obstacle::demonstrations(0).expect("demonstrations");
        data.save(&dir.join("obstacle.dataset")).expect("saving");
        let model = lfd_tasks::train(&[data], &lfd_tasks::Recipe::default_for(task), &mut |_| {})
            .expect("training");
        model.save(&dir.join("obstacle.model")).expect("saving");
        dir
    })
}
