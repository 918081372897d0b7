//! `Controller::step` timing per task, inside closed-loop episodes against `PandaSim` (so the
//! states are the ones a control loop sees; peg-in-hole includes the re-linearisation and the
//! OC re-solve): `cargo bench -p lfd_tasks --bench step`.

#[path = "../tests/common/mod.rs"]
mod common;

use lfd_tasks::{Controller, Recipe, Task};

fn main() {
    for task in Task::ALL {
        let (model, cal) = common::trained(task, 0, &Recipe::default_for(task));
        let combo = task.default_combination();
        let mut c = Controller::new(&model, cal.as_ref(), &combo).unwrap();
        let mut steps = Vec::new();
        for seed in 3000..3003 {
            steps.extend(common::run_episode(&mut c, seed).step_secs);
        }
        println!(
            "{task} {combo}: {} steps, p50 {:.1} us, p99 {:.1} us, max {:.1} us",
            steps.len(),
            1e6 * common::percentile(&steps, 50.0),
            1e6 * common::percentile(&steps, 99.0),
            1e6 * common::percentile(&steps, 100.0)
        );
    }
}
