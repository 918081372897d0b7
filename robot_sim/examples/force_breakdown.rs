//! Where the pushed force goes: each torque term of the force mode, mapped to a peg-tip wrench.
//!
//! `cargo run --release -p robot_sim --example force_breakdown [SEED [DIRECTION_DEG [SPEED]]]`:
//! the press-and-slide run of `wiping_contact` (5 N and 10 N, default 2 cm/s along +x). Each
//! step it recomputes the force law's terms from the MuJoCo state (gains copied from
//! `panda/sim.rs`; the row `ctrl-sum` is the motor torque minus their sum and must be zero), and
//! MuJoCo's joint damping, constraint and inertial forces, and prints their means over the last
//! 2 s mapped to the tip by the dynamically consistent inverse `Lambda J M^-1` and by the
//! pseudo-inverse of `J^T` (force x y z; `M` the moment). Quasi-statically
//! `J^T F + posture + (D dq comp) - (D dq) + constraint = M qacc` in z.
use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, UnitQuaternion, Vector3};
use robot_sim::mujoco_rs::prelude::MjtObjBase;
use robot_sim::panda::{Command, PandaSim};
use robot_sim::scenes::{BOARD_SURFACE_Z_METRES, Scene, TIMESTEP_SECS};

type V7 = SVector<f64, 7>;
type M7 = SMatrix<f64, 7, 7>;
type J6 = SMatrix<f64, 6, 7>;

fn main() {
    let mut args = std::env::args().skip(1);
    let seed = args.next().and_then(|s| s.parse().ok()).unwrap_or(7u64);
    let dir = args
        .next()
        .and_then(|s| s.parse::<f64>().ok())
        .unwrap_or(0.0)
        .to_radians();
    let speed = args
        .next()
        .and_then(|s| s.parse::<f64>().ok())
        .unwrap_or(0.02);
    let names = [
        "Jp^T F",
        "Jp^T(-Dx v)",
        "Jr^T rot",
        "bias",
        "N posture(K)",
        "N posture(D)",
        "+D dq comp",
        "ctrl-sum",
        "-qfrc_damper->(+D dq)",
        "constraint",
        "M qacc",
    ];
    for force in [5.0, 10.0] {
        let mut sim = PandaSim::new(Scene::Wiping, seed).unwrap();
        let site = sim
            .model()
            .name_to_id(MjtObjBase::mjOBJ_SITE, "ee")
            .unwrap();
        let nv = sim.model().ffi().nv as usize;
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
        let mut q0 = V7::zeros();
        let mut rot_ref = UnitQuaternion::identity();
        let mut acc_dc = vec![SVector::<f64, 6>::zeros(); names.len()];
        let mut acc_pi = vec![SVector::<f64, 6>::zeros(); names.len()];
        let mut acc_joint = vec![V7::zeros(); names.len()];
        let mut normal = 0.0;
        let mut n = 0.0;
        let mut dq_mean = V7::zeros();
        for k in 0..2500 {
            let t = k as f64 * TIMESTEP_SECS;
            let obs = sim.robot_state();
            let (p, v) = (obs.ee_pos_metres, obs.ee_vel_metres_per_sec);
            let (dy, dx) = dir.sin_cos();
            let mut f = [0.0; 2];
            for (i, d) in [dx, dy].into_iter().enumerate() {
                let r = start[i] + d * speed * t;
                f[i] = 400.0 * (r - p[i]) + 40.0 * (d * speed - v[i]) + 0.3 * force * d;
            }
            let fcmd = Vector3::new(f[0], f[1], -force);
            let data = sim.data();
            let q = V7::from_column_slice(&data.qpos()[..7]);
            let dq = V7::from_column_slice(&data.qvel()[..7]);
            let xm = data.site_xmat()[site];
            let rot = Matrix3::from_row_slice(&xm);
            let cur = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rot));
            if k == 0 {
                q0 = q;
                rot_ref = cur;
            }
            let (jp, jr) = data.jac_site(true, true, site);
            let jac = J6::from_fn(|r, c| {
                if r < 3 {
                    jp[r * nv + c]
                } else {
                    jr[(r - 3) * nv + c]
                }
            });
            let mut full = vec![0.0; nv * nv];
            data.full_m(&mut full).unwrap();
            let m = M7::from_fn(|r, c| full[r * nv + c]);
            let bias = V7::from_column_slice(&data.qfrc_bias()[..7]);
            let jpm = jac.fixed_rows::<3>(0).into_owned();
            let jrm = jac.fixed_rows::<3>(3).into_owned();
            let vv = jpm * dq;
            let w = jrm * dq;
            let err = (rot_ref * cur.inverse()).scaled_axis();
            let svd = jac.transpose().svd(true, false);
            let u = svd.u.unwrap();
            let mut null = M7::identity();
            for (i, sv) in svd.singular_values.iter().enumerate() {
                if *sv > 1e-6 {
                    null -= u.column(i) * u.column(i).transpose();
                }
            }
            let damping = V7::from(robot_sim::panda::mjcf::JOINT_DAMPING);
            let terms = [
                jpm.transpose() * fcmd,
                jpm.transpose() * (-vv * 10.0),
                jrm.transpose() * (err * 30.0 - w * 2.0),
                bias,
                null * ((q0 - q) * 5.0),
                null * (-dq * 1.0),
                damping.component_mul(&dq),
            ];
            let sum: V7 = terms.iter().sum();
            let damper = V7::from_column_slice(&data.qfrc_damper()[..7]);
            let constraint = V7::from_column_slice(&data.qfrc_constraint()[..7]);
            let qacc = V7::from_column_slice(&data.qacc()[..7]);
            let minv = m.try_inverse().unwrap();
            let lambda = (jac * minv * jac.transpose()).try_inverse().unwrap();
            let dc = lambda * jac * minv; // Jbar^T
            let pinv = (jac * jac.transpose()).try_inverse().unwrap() * jac; // (J^T)^+
            sim.command(Command::CartesianForce {
                force_newtons: fcmd.into(),
            })
            .unwrap();
            sim.step(TIMESTEP_SECS).unwrap();
            if k >= 500 {
                let ctrl = V7::from_column_slice(&sim.data().ctrl()[..7]);
                let mut all: Vec<V7> = terms.to_vec();
                all.push(ctrl - sum);
                all.push(-damper);
                all.push(constraint);
                all.push(m * qacc);
                for (i, tau) in all.iter().enumerate() {
                    acc_dc[i] += dc * tau;
                    acc_pi[i] += pinv * tau;
                    acc_joint[i] += tau;
                }
                dq_mean += dq;
                normal += sim.scene_truth().board_normal_force_newtons.unwrap();
                n += 1.0;
            }
        }
        println!(
            "command {force} N dir {:.0} deg: mean normal {:.3} N, dq mean {:?}",
            dir.to_degrees(),
            normal / n,
            (dq_mean / n)
                .as_slice()
                .iter()
                .map(|x| format!("{x:.4}"))
                .collect::<Vec<_>>()
        );
        println!(
            "  {:<22} {:>30}   {:>30}",
            "term", "dyn-consistent F (x y z)", "pinv(J^T) F (x y z)"
        );
        for (i, name) in names.iter().enumerate() {
            let a = acc_dc[i] / n;
            let b = acc_pi[i] / n;
            println!(
                "  {name:<22} {:9.4} {:9.4} {:9.4}   {:9.4} {:9.4} {:9.4}   | M {:8.4} {:8.4} {:8.4}",
                a[0], a[1], a[2], b[0], b[1], b[2], a[3], a[4], a[5]
            );
        }
    }
}
