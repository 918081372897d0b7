//! Per-step (1 ms) normal force of the peg tip on the board in the wiping scene.
//!
//! `cargo run --release -p robot_sim --example wiping_contact [SEED [DIRECTION_DEG]]`: lowers the
//! tip onto the board, then presses with a constant commanded normal force (5 N and 10 N) while
//! sliding slowly (a PD force on the tangential position tracking a 2 cm/s ramp in the direction
//! `DIRECTION_DEG` from +x, default 0, plus the feed-forward `0.3 F` against the board's friction),
//! and reports, after a 0.5 s transient, over 2 s of physics steps: the fraction of steps with no
//! tip-board contact, mean and standard deviation of the touch sensor and of the sum of the
//! contacts' normal forces, the mean step-to-step change, the mean number of contacts, and the
//! range of the tip's height.

use robot_sim::mujoco_rs::prelude::MjtObjBase;
use robot_sim::panda::{Command, PandaSim};
use robot_sim::scenes::{BOARD_SURFACE_Z_METRES, Scene, TIMESTEP_SECS};

struct Stats {
    mean: f64,
    std: f64,
    mean_abs_diff: f64,
}

fn stats(v: &[f64]) -> Stats {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    let mean_abs_diff = v.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / (n - 1.0);
    Stats {
        mean,
        std: var.sqrt(),
        mean_abs_diff,
    }
}

fn main() {
    let mut args = std::env::args().skip(1);
    let seed = args.next().and_then(|s| s.parse().ok()).unwrap_or(7);
    let direction_rad = args
        .next()
        .and_then(|s| s.parse::<f64>().ok())
        .unwrap_or(0.0)
        .to_radians();
    for force in [5.0, 10.0] {
        let mut sim = PandaSim::new(Scene::Wiping, seed).unwrap();
        let touch = sim
            .model()
            .name_to_id(MjtObjBase::mjOBJ_SENSOR, "board_touch")
            .unwrap();
        let adr = sim.model().sensor_adr()[touch] as usize;
        // Lower the tip to 1 cm above the board.
        sim.command(Command::CartesianVelocity {
            v_metres_per_sec: [0.0, 0.0, -0.15],
        })
        .unwrap();
        for _ in 0..400 {
            if sim.robot_state().ee_pos_metres[2] < BOARD_SURFACE_Z_METRES + 0.01 {
                break;
            }
            sim.step(0.005).unwrap();
        }
        sim.command(Command::Hold).unwrap();
        sim.step(0.2).unwrap();
        let start = sim.robot_state().ee_pos_metres;
        let speed = 0.02;
        let transient_steps = 500;
        let steps = 2500;
        let (mut touch_f, mut contact_f, mut ncon, mut z) = (vec![], vec![], vec![], vec![]);
        for k in 0..steps {
            let t = k as f64 * TIMESTEP_SECS;
            let obs = sim.robot_state();
            let p = obs.ee_pos_metres;
            let v = obs.ee_vel_metres_per_sec;
            let (dy, dx) = direction_rad.sin_cos();
            let mut f = [0.0; 2];
            for (i, d) in [dx, dy].into_iter().enumerate() {
                let r = start[i] + d * speed * t;
                f[i] = 400.0 * (r - p[i]) + 40.0 * (d * speed - v[i]) + 0.3 * force * d;
            }
            let [fx, fy] = f;
            sim.command(Command::CartesianForce {
                force_newtons: [fx, fy, -force],
            })
            .unwrap();
            sim.step(TIMESTEP_SECS).unwrap();
            if k >= transient_steps {
                let truth = sim.scene_truth();
                touch_f.push(sim.data().sensordata()[adr]);
                contact_f.push(truth.board_normal_force_newtons.unwrap());
                let board = robot_sim::scenes::geom_id(sim.model(), "board").unwrap();
                ncon.push(
                    sim.arm_contacts()
                        .iter()
                        .filter(|c| c.geoms.contains(&board))
                        .count() as f64,
                );
                z.push(obs.ee_pos_metres[2]);
            }
        }
        let zero = contact_f.iter().filter(|f| **f <= 1e-9).count() as f64 / contact_f.len() as f64;
        let no_contact = ncon.iter().filter(|n| **n == 0.0).count() as f64 / ncon.len() as f64;
        let ts = stats(&touch_f);
        let cs = stats(&contact_f);
        let zmin = z.iter().copied().fold(f64::MAX, f64::min);
        let zmax = z.iter().copied().fold(f64::MIN, f64::max);
        println!(
            "command {force:4.1} N: steps {}, no contact {:5.1} %, zero force {:5.1} %, \
             contacts/step {:.2}\n  touch sensor mean {:6.2} N std {:6.2} N |step diff| {:6.2} N\n  \
             contact sum  mean {:6.2} N std {:6.2} N |step diff| {:6.2} N, max {:.1} N\n  \
             tip z - surface in [{:.2}, {:.2}] mm, slid {:.1} mm",
            contact_f.len(),
            100.0 * no_contact,
            100.0 * zero,
            stats(&ncon).mean,
            ts.mean,
            ts.std,
            ts.mean_abs_diff,
            cs.mean,
            cs.std,
            cs.mean_abs_diff,
            contact_f.iter().copied().fold(f64::MIN, f64::max),
            1e3 * (zmin - BOARD_SURFACE_Z_METRES),
            1e3 * (zmax - BOARD_SURFACE_Z_METRES),
            {
                let end = sim.robot_state().ee_pos_metres;
                1e3 * ((end[0] - start[0]) * direction_rad.cos()
                    + (end[1] - start[1]) * direction_rad.sin())
            },
        );
    }
}
