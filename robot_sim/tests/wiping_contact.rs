//! The peg tip's contact with the board in force mode: a constant commanded push while sliding
//! gives a clean normal force at every 1 ms physics step (see `examples/wiping_contact.rs`).
//!
//! Before the board's compliant contact (`scenes::BOARD_SOLIMP`), the same run lost contact in
//! 51 % (5 N) and 32 % (10 N) of the steps, with a standard deviation of 5.6 N and 7.7 N and peaks
//! of 23 N and 34 N; after it, contact in every step, std about 0.1 N (0.2 N at +x since the
//! force mode compensates the joint damping).

use robot_sim::panda::{Command, PandaSim};
use robot_sim::scenes::{BOARD_FRICTION, BOARD_SURFACE_Z_METRES, Scene, TIMESTEP_SECS};

/// Per-step normal forces (touch sensor, newtons) over 2 s after a 0.5 s transient, pressing
/// with `force` newtons while the tip tracks a 2 cm/s ramp along +x with a PD force plus the
/// friction feed-forward, as the wiping demonstrator does.
fn press_and_slide(seed: u64, force: f64) -> Vec<f64> {
    let mut sim = PandaSim::new(Scene::Wiping, seed).unwrap();
    let touch = sim
        .model()
        .name_to_id(
            robot_sim::mujoco_rs::prelude::MjtObjBase::mjOBJ_SENSOR,
            "board_touch",
        )
        .unwrap();
    let adr = sim.model().sensor_adr()[touch] as usize;
    sim.command(Command::CartesianVelocity {
        v_metres_per_sec: [0.0, 0.0, -0.15],
    })
    .unwrap();
    while sim.robot_state().ee_pos_metres[2] > BOARD_SURFACE_Z_METRES + 0.01 {
        sim.step(0.005).unwrap();
    }
    sim.command(Command::Hold).unwrap();
    sim.step(0.2).unwrap();
    let start = sim.robot_state().ee_pos_metres;
    let speed = 0.02;
    let mut forces = Vec::new();
    for k in 0..2500 {
        let t = k as f64 * TIMESTEP_SECS;
        let obs = sim.robot_state();
        let (p, v) = (obs.ee_pos_metres, obs.ee_vel_metres_per_sec);
        let fx =
            400.0 * (start[0] + speed * t - p[0]) + 40.0 * (speed - v[0]) + BOARD_FRICTION * force;
        let fy = 400.0 * (start[1] - p[1]) - 40.0 * v[1];
        sim.command(Command::CartesianForce {
            force_newtons: [fx, fy, -force],
        })
        .unwrap();
        sim.step(TIMESTEP_SECS).unwrap();
        if k >= 500 {
            let touch = sim.data().sensordata()[adr];
            let contacts = sim.scene_truth().board_normal_force_newtons.unwrap();
            assert!((touch - contacts).abs() < 1e-9, "{touch} vs {contacts}");
            forces.push(touch);
        }
    }
    let slid = sim.robot_state().ee_pos_metres[0] - start[0];
    assert!((slid - 0.05).abs() < 0.01, "slid {slid} m");
    forces
}

#[test]
fn a_constant_push_while_sliding_gives_a_steady_normal_force_every_step() {
    for (seed, force) in [(7, 5.0), (7, 10.0), (3, 10.0)] {
        let f = press_and_slide(seed, force);
        let n = f.len() as f64;
        let in_contact = f.iter().filter(|x| **x > 0.0).count() as f64 / n;
        let mean = f.iter().sum::<f64>() / n;
        let std = (f.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        let max_jump = f
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .fold(0.0, f64::max);
        println!(
            "seed {seed}, {force} N: contact {:.1} %, mean {mean:.2} N, std {std:.3} N, \
             largest step-to-step change {max_jump:.3} N",
            100.0 * in_contact
        );
        // Contact in every step (>= 99 %: the board stays touched while the tip slides).
        assert!(in_contact >= 0.99, "{in_contact}");
        // Mean within 4 % of the command: measured 5.10 N at 5 N (+2.0 %), 10.11 N at 10 N
        // for seeds 7 and 3 (+1.1 %); standing still +1.3 % and +0.9 %. Before the force mode
        // compensated the joint damping and projected its posture term exactly into the null
        // space, sliding cost 0.43 N (4.57 N and 9.57 N).
        assert!((mean - force).abs() < 0.04 * force, "mean {mean} N");
        // Steady: the standard deviation below 5 % of the command (measured 1-2 %), and no
        // jump between two 1 ms steps above 10 % of it (measured up to 5.6 %; before: from 0 to
        // 20 N at each touchdown).
        assert!(std < 0.05 * force, "std {std} N");
        assert!(max_jump < 0.1 * force, "step-to-step jump {max_jump} N");
    }
}
