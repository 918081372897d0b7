//! Policies benchmark: the LQT solve and one control step of the conservative policy fused with
//! the imitation policy (paper Sec. IV), as a service would run them at 1 kHz.
//!
//! `cargo bench -p policy --bench policies`
//!
//! Cases:
//! - LQT backward recursion over a 150-step horizon, 4-D state, 3-D command (target <= 1 ms);
//! - one control step of `ProductPolicy[imitation, conservative]` (BGMM with K = 25 fitted on
//!   synthetic demonstrations; conservative quadratic model + DARE + feedforward; moment-matched
//!   imitation; product of the two Gaussians), for the paper's 2-D point mass
//!   (`x_{t+1} = x_t + dt u`, dt = 0.01 s) and a 7-joint velocity-controlled arm (x, u 7-D,
//!   dt = 1 ms) (target <= 20 us), with its parts timed alone;
//! - for comparison, the Riccati iteration the conservative policy does not use: from `P = Q`
//!   ([`Lqr::solve`]) and warm-started from the previous control step's `P` (iterations shown).
//!
//! The states cycle over demonstrated states and states up to 5 data standard deviations away.

use std::hint::black_box;

use nalgebra::{DMatrix, DVector};
use policy::bgmm::{BayesianGmm, BgmmParams};
use policy::policies::{ConservativePolicy, ImitationPolicy, Policy, ProductPolicy, fuse};
use policy::{LinearDynamics, Lqr, Lqt, RiccatiIteration, TrackingCost};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[allow(dead_code)]
mod common;
use common::{control_step_setup, demonstrations, median_us};

struct Case {
    name: String,
    model: BayesianGmm,
    dynamics: LinearDynamics,
    control_cost: DMatrix<f64>,
    states: Vec<DVector<f64>>,
}

fn case(d: usize, dt_secs: f64, rng: &mut ChaCha8Rng) -> Case {
    let data = demonstrations(d, rng);
    let model = BgmmParams::new(25)
        .max_iter(200)
        .check()
        .expect("valid parameters")
        .fit(&data)
        .expect("fit");
    let (control_cost, dynamics, states) = control_step_setup(&data, d, dt_secs, rng);
    Case {
        name: format!("{d}-D (x {d}-D, u {d}-D, dt {dt_secs} s)"),
        model,
        dynamics,
        control_cost,
        states,
    }
}

/// Riccati iteration from `p` to a relative change of 1e-12: `(P, iterations)`.
fn riccati_from(
    dynamics: &LinearDynamics,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    mut p: DMatrix<f64>,
) -> (DMatrix<f64>, usize) {
    let (a, b) = (dynamics.a(), dynamics.b());
    for k in 1..1_000_000 {
        let h = r + b.transpose() * &p * b;
        let bt_p_a = b.transpose() * &p * a;
        let chol = h.cholesky().expect("R + B'PB positive definite");
        let next = q + a.transpose() * &p * a - bt_p_a.transpose() * chol.solve(&bt_p_a);
        let change = (&next - &p).amax();
        p = next;
        if change <= 1e-12 * p.amax() {
            return (p, k);
        }
    }
    (p, usize::MAX)
}

fn lqt_case() -> (LinearDynamics, TrackingCost) {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let dt = 0.01;
    let a = DMatrix::identity(4, 4) + DMatrix::from_fn(4, 4, |_, _| rng.random_range(-dt..dt));
    let b = DMatrix::from_fn(4, 3, |_, _| rng.random_range(-dt..dt));
    let dynamics = LinearDynamics::new(a, b, None).expect("dynamics");
    let cost = TrackingCost::final_only(
        150,
        DMatrix::identity(4, 4) * 1e4,
        DVector::from_vec(vec![1.0, -0.5, 0.3, 0.0]),
        DMatrix::identity(3, 3) * 1e-2,
    )
    .expect("cost");
    (dynamics, cost)
}

fn main() {
    let mut rows: Vec<(String, f64, Option<f64>)> = Vec::new();

    let (dynamics, cost) = lqt_case();
    rows.push((
        "LQT solve, T=150, x 4-D, u 3-D".into(),
        median_us(|| {
            black_box(Lqt::solve(black_box(&dynamics), black_box(&cost)).unwrap());
        }),
        Some(1000.0),
    ));

    let mut rng = ChaCha8Rng::seed_from_u64(2019);
    let mut notes = Vec::new();
    for (d, dt) in [(2, 0.01), (7, 0.001)] {
        let c = case(d, dt, &mut rng);
        let state_dims: Vec<usize> = (0..d).collect();
        let imitation = ImitationPolicy::new(&c.model, &state_dims).expect("imitation");
        let conservative = ConservativePolicy::from_bgmm(
            &c.model,
            &state_dims,
            c.dynamics.clone(),
            c.control_cost.clone(),
        )
        .expect("conservative");
        let mut product = ProductPolicy::new(vec![
            Box::new(imitation.clone()),
            Box::new(conservative.clone()),
        ])
        .expect("product");
        let n_states = c.states.len();
        let mut i = 0;
        let mut next = || {
            i = (i + 1) % n_states;
            &c.states[i]
        };
        rows.push((
            format!("imitation + conservative step, {}", c.name),
            median_us(|| {
                black_box(product.act(0, black_box(next())).unwrap());
            }),
            Some(20.0),
        ));
        let (mut imit, mut cons) = (imitation.clone(), conservative.clone());

        rows.push((
            "  of which: imitation act (moment match)".into(),
            median_us(|| {
                black_box(imit.act(0, black_box(next())).unwrap());
            }),
            None,
        ));
        rows.push((
            "  of which: conservative act (model + DARE + law)".into(),
            median_us(|| {
                black_box(cons.act(0, black_box(next())).unwrap());
            }),
            None,
        ));
        rows.push((
            "  of which: quadratic model".into(),
            median_us(|| {
                black_box(conservative.quadratic_model(black_box(next())).unwrap());
            }),
            None,
        ));
        let (a, b) = (
            imit.act(0, &c.states[0]).unwrap(),
            cons.act(0, &c.states[0]).unwrap(),
        );
        rows.push((
            "  of which: fusion of the two Gaussians".into(),
            median_us(|| {
                black_box(fuse(black_box(&[a.clone(), b.clone()])).unwrap().mean());
            }),
            None,
        ));

        // The same step with non-integrator dynamics (A = I + a small coupling), which the
        // doubling solves instead of the closed form.
        let coupled = LinearDynamics::new(
            DMatrix::identity(d, d)
                + DMatrix::from_fn(d, d, |i, j| if i + 1 == j { 1e-3 } else { 0.0 }),
            c.dynamics.b().clone(),
            None,
        )
        .expect("dynamics");
        let mut general =
            ConservativePolicy::from_bgmm(&c.model, &state_dims, coupled, c.control_cost.clone())
                .expect("conservative");
        rows.push((
            "  conservative act, A != I (doubling instead of closed form)".into(),
            median_us(|| {
                black_box(general.act(0, black_box(next())).unwrap());
            }),
            None,
        ));

        // The Riccati iteration, from Q and warm-started from the previous step's P, at a
        // demonstrated state and one control step later.
        let x0 = c.states[0].clone();
        let u0 = product.act(0, &x0).unwrap().mean().clone();
        let x1 = c.dynamics.step(&x0, &u0).unwrap();
        let (_, q0) = conservative.quadratic_model(&x0).unwrap();
        let (_, q1) = conservative.quadratic_model(&x1).unwrap();
        let r = &c.control_cost;
        let cold = Lqr::solve(&c.dynamics, &q1, r, RiccatiIteration::default()).unwrap();
        let (p0, _) = riccati_from(&c.dynamics, &q0, r, q0.clone());
        let (_, warm_iterations) = riccati_from(&c.dynamics, &q1, r, p0.clone());
        rows.push((
            format!(
                "  (not used) Riccati iteration from Q, {} it",
                cold.iterations()
            ),
            median_us(|| {
                black_box(
                    Lqr::solve(&c.dynamics, black_box(&q1), r, RiccatiIteration::default())
                        .unwrap(),
                );
            }),
            None,
        ));
        rows.push((
            format!("  (not used) Riccati warm-started, {warm_iterations} it"),
            median_us(|| {
                black_box(riccati_from(&c.dynamics, black_box(&q1), r, p0.clone()));
            }),
            None,
        ));
        notes.push(format!(
            "{}: BGMM K = 25 fitted on {} x {} synthetic demonstrations, R = inverse variance \
             of the demonstrated commands",
            c.name,
            8 * 250,
            2 * d
        ));
    }

    println!();
    println!("{:<62} {:>12} {:>9}", "case", "median", "target");
    for (name, us, target) in &rows {
        let target = target.map_or("-".to_string(), |t| format!("{t:.0} us"));
        println!("{name:<62} {us:>9.2} us {target:>9}");
    }
    println!();
    for n in notes {
        println!("{n}");
    }
}
