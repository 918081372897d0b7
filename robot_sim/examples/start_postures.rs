//! Prints the obstacle scene's start postures of a range of seeds as the rows of the table in
//! `deploy/CONTRACT.md`, section 14: each number the shortest decimal that parses back to the
//! same `f64` (Rust's `{}` of an `f64`), so a driver gets the simulator's postures exactly.
//!
//! ```text
//! cargo run --release -p robot_sim --example start_postures -- 1 30
//! ```

use robot_sim::episodes::start_posture;
use robot_sim::scenes::Scene;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .map(|a| a.parse())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("give the first and the last seed: {e}"))?;
    let [first, last] = args[..] else {
        return Err("give the first and the last seed, e.g. `1 30`".into());
    };
    for seed in first..=last {
        let q = start_posture(Scene::ObstacleNavigation, seed)?;
        let row: Vec<String> = q.iter().map(|v| format!("{v}")).collect();
        println!("| {seed} | {} |", row.join(", "));
    }
    Ok(())
}
