//! Tests of the conservative policy (the module's unit tests: they reach its private state).

use super::*;

#[test]
fn discounted_feedforward_equals_the_augmented_state_lqr() {
    // With the offset c as a state, z = (x, 1), A_z = [A c; 0 1], B_z = [B; 0] and
    // Q_z = [Q -Qx*; -x*'Q x*'Qx*]: the discounted LQR of z gives u = -K x - K_1, so the
    // feedforward is -K_1 (the mode 1 of A_z is damped by the discount).
    let density = StudentTMixture {
        weights: vec![0.4, 0.6],
        components: vec![
            crate::StudentT::new(
                5.0,
                DVector::from_vec(vec![0.5, -0.5]),
                DMatrix::identity(2, 2) * 0.2,
            )
            .unwrap(),
            crate::StudentT::new(
                3.0,
                DVector::from_vec(vec![-0.5, 0.2]),
                DMatrix::from_row_slice(2, 2, &[0.3, 0.1, 0.1, 0.2]),
            )
            .unwrap(),
        ],
    };
    let c = DVector::from_vec(vec![0.002, -0.001]);
    let integrator = LinearDynamics::new(
        DMatrix::identity(2, 2),
        DMatrix::identity(2, 2) * 0.05,
        Some(c),
    )
    .unwrap();
    let damped = LinearDynamics::new(
        DMatrix::from_row_slice(2, 2, &[1.0, 0.05, -0.02, 0.97]),
        DMatrix::from_row_slice(2, 1, &[0.0, 0.05]),
        Some(DVector::from_vec(vec![0.01, -0.02])),
    )
    .unwrap();
    for (dynamics, closed_form) in [(integrator, true), (damped, false)] {
        let (n, m) = (dynamics.state_dim(), dynamics.control_dim());
        let r = DMatrix::identity(m, m) * 0.1;
        for gamma in [0.99, 0.9] {
            let mut policy = ConservativePolicy::new(density.clone(), dynamics.clone(), r.clone())
                .unwrap()
                .with_discount(gamma)
                .unwrap();
            assert_eq!(policy.integrator.is_some(), closed_form);
            let x = DVector::from_vec(vec![1.0, 2.0]);
            let (target, q) = policy.quadratic_model(&x).unwrap();
            let mut az = DMatrix::identity(n + 1, n + 1);
            az.view_mut((0, 0), (n, n)).copy_from(dynamics.a());
            az.view_mut((0, n), (n, 1)).copy_from(dynamics.c());
            let mut bz = DMatrix::zeros(n + 1, m);
            bz.view_mut((0, 0), (n, m)).copy_from(dynamics.b());
            let qx = &q * &target;
            let mut qz = DMatrix::zeros(n + 1, n + 1);
            qz.view_mut((0, 0), (n, n)).copy_from(&q);
            qz.view_mut((0, n), (n, 1)).copy_from(&(-&qx));
            qz.view_mut((n, 0), (1, n)).copy_from(&(-qx.transpose()));
            qz[(n, n)] = target.dot(&qx);
            let gz = &bz * r.clone().cholesky().unwrap().solve(&bz.transpose());
            let pz = riccati::solve_dare(&az, &gz, &qz, gamma).unwrap();
            let hz = &r + bz.transpose() * &pz * &bz * gamma;
            let kz = hz
                .clone()
                .cholesky()
                .unwrap()
                .solve(&(bz.transpose() * &pz * &az * gamma));
            let mut xz = DVector::from_element(n + 1, 1.0);
            xz.rows_mut(0, n).copy_from(&x);
            let want = -(&kz * &xz);
            let got = policy.act(0, &x).unwrap();
            assert!(
                (got.mean() - &want).amax() < 1e-8 * want.amax(),
                "gamma {gamma}: {} vs {want}",
                got.mean()
            );
            assert!((got.precision() - &hz).amax() < 1e-9 * hz.amax());
        }
    }
}

#[test]
fn a_mode_the_discount_does_not_damp_is_a_typed_error() {
    // A mode of 1.2 that B does not reach: the policy needs γ < 1 / 1.2²; the error says so.
    let a = DMatrix::from_row_slice(2, 2, &[1.2, 0.0, 0.0, 0.5]);
    let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
    let density = StudentTMixture {
        weights: vec![1.0],
        components: vec![
            crate::StudentT::new(5.0, DVector::zeros(2), DMatrix::identity(2, 2)).unwrap(),
        ],
    };
    let dynamics = LinearDynamics::new(a, b, None).unwrap();
    let r = DMatrix::identity(1, 1);
    let policy = ConservativePolicy::new(density, dynamics, r).unwrap();
    let x = DVector::from_vec(vec![0.1, 0.2]);
    let err = policy
        .clone()
        .with_discount(0.9)
        .unwrap()
        .act(0, &x)
        .unwrap_err();
    assert!(
        matches!(err, PolicyError::InvalidParameter { name: "gamma", .. }),
        "{err}"
    );
    assert!(
        policy
            .clone()
            .with_discount(0.6)
            .unwrap()
            .act(0, &x)
            .is_ok()
    );
}

#[test]
fn integrator_with_an_offset_uses_the_stationary_feedforward() {
    // x' = x + dt u + c: holding any state costs the command -c/dt; the law must match a
    // long-horizon LQT of the same quadratic model.
    let density = StudentTMixture {
        weights: vec![1.0],
        components: vec![
            crate::StudentT::new(
                5.0,
                DVector::from_vec(vec![0.5, -0.5]),
                DMatrix::identity(2, 2) * 0.2,
            )
            .unwrap(),
        ],
    };
    let c = DVector::from_vec(vec![0.002, -0.001]);
    let dynamics = LinearDynamics::new(
        DMatrix::identity(2, 2),
        DMatrix::identity(2, 2) * 0.05,
        Some(c),
    )
    .unwrap();
    let r = DMatrix::identity(2, 2) * 0.1;
    let mut policy = ConservativePolicy::new(density, dynamics.clone(), r.clone()).unwrap();
    assert!(policy.integrator.is_some());
    let x = DVector::from_vec(vec![1.0, 2.0]);
    let (target, q) = policy.quadratic_model(&x).unwrap();
    let horizon = 3000;
    let cost =
        crate::TrackingCost::new(vec![q; horizon + 1], vec![target; horizon + 1], r).unwrap();
    let want = crate::Lqt::solve(&dynamics, &cost)
        .unwrap()
        .policy(0, &x)
        .unwrap();
    let got = policy.act(0, &x).unwrap();
    assert!(
        (got.mean() - want.mean()).amax() < 1e-8 * want.mean().amax(),
        "{} vs {}",
        got.mean(),
        want.mean()
    );
}

fn two_component_density() -> StudentTMixture {
    StudentTMixture {
        weights: vec![0.3, 0.695, 0.005],
        components: vec![
            crate::StudentT::new(
                6.0,
                DVector::from_vec(vec![0.5, -0.5]),
                DMatrix::from_row_slice(2, 2, &[0.2, 0.05, 0.05, 0.1]),
            )
            .unwrap(),
            crate::StudentT::new(
                4.0,
                DVector::from_vec(vec![-0.5, 0.2]),
                DMatrix::from_row_slice(2, 2, &[0.3, 0.1, 0.1, 0.2]),
            )
            .unwrap(),
            crate::StudentT::new(
                0.3,
                DVector::from_vec(vec![5.0, 5.0]),
                DMatrix::identity(2, 2) * 0.01,
            )
            .unwrap(),
        ],
    }
}

/// `x' = x + 0.05 u` in 2-D.
fn integrator_2d() -> LinearDynamics {
    LinearDynamics::new(
        DMatrix::identity(2, 2),
        DMatrix::identity(2, 2) * 0.05,
        None,
    )
    .unwrap()
}

#[test]
fn responsible_cost_is_the_weighted_mean_and_covariance_of_the_heavy_components() {
    let density = two_component_density();
    let dynamics = integrator_2d();
    let policy = ConservativePolicy::new(density.clone(), dynamics, DMatrix::identity(2, 2))
        .unwrap()
        .with_state_cost(StateCost::Responsible {
            min_weight: 0.01,
            marginal_dims: None,
        })
        .unwrap();
    // The third component (weight 0.005 < 0.01) sits on x: it is left out all the same.
    let x = DVector::from_vec(vec![5.0, 5.0]);
    let (target, q) = policy.quadratic_model(&x).unwrap();
    let gauss = |k: usize| {
        let t = &density.components[k];
        let g = crate::Gaussian::new(t.mean().clone(), t.scale().clone()).unwrap();
        density.weights[k].ln() + g.log_pdf(&x)
    };
    let (l0, l1) = (gauss(0), gauss(1));
    let m = l0.max(l1);
    let (r0, r1) = ((l0 - m).exp(), (l1 - m).exp());
    let (r0, r1) = (r0 / (r0 + r1), r1 / (r0 + r1));
    let c = &density.components;
    let want_target = c[0].mean() * r0 + c[1].mean() * r1;
    let want_cov = c[0].scale() * r0 + c[1].scale() * r1;
    assert!(
        (&target - &want_target).norm() < 1e-12,
        "{target} vs {want_target}"
    );
    let cov = q.clone().try_inverse().unwrap();
    assert!((&cov - &want_cov).norm() < 1e-10, "{cov} vs {want_cov}");
    // A min_weight above every component's weight is refused.
    let dynamics = policy.dynamics().clone();
    let e = ConservativePolicy::new(density, dynamics, DMatrix::identity(2, 2))
        .unwrap()
        .with_state_cost(StateCost::Responsible {
            min_weight: 0.8,
            marginal_dims: None,
        })
        .unwrap_err();
    assert!(e.to_string().contains("min_weight"), "{e}");
}

#[test]
fn responsible_cost_on_a_marginal_takes_the_responsibilities_of_the_leading_dimensions() {
    let density = two_component_density();
    let dynamics = integrator_2d();
    let make = |m| {
        ConservativePolicy::new(density.clone(), dynamics.clone(), DMatrix::identity(2, 2))
            .unwrap()
            .with_state_cost(StateCost::Responsible {
                min_weight: 0.01,
                marginal_dims: Some(m),
            })
    };
    let policy = make(1).unwrap();
    // x1 far from both components' second coordinates: on the whole state it would
    // decide; on the marginal of x0 only x0 counts.
    let x = DVector::from_vec(vec![0.1, 40.0]);
    let (target, q) = policy.quadratic_model(&x).unwrap();
    let c = &density.components;
    let gauss = |k: usize| {
        let (mu, var) = (c[k].mean()[0], c[k].scale()[(0, 0)]);
        density.weights[k].ln() - 0.5 * var.ln() - 0.5 * (x[0] - mu) * (x[0] - mu) / var
    };
    let (l0, l1) = (gauss(0), gauss(1));
    let m = l0.max(l1);
    let (r0, r1) = ((l0 - m).exp(), (l1 - m).exp());
    let (r0, r1) = (r0 / (r0 + r1), r1 / (r0 + r1));
    assert!(
        r0 > 0.3 && r1 > 0.3,
        "both components share x0 = 0.1: {r0} {r1}"
    );
    let want_target = c[0].mean() * r0 + c[1].mean() * r1;
    let want_cov = c[0].scale() * r0 + c[1].scale() * r1;
    assert!(
        (&target - &want_target).norm() < 1e-12,
        "{target} vs {want_target}"
    );
    let cov = q.try_inverse().unwrap();
    assert!((&cov - &want_cov).norm() < 1e-10, "{cov} vs {want_cov}");
    // The whole state's marginal is the plain responsible cost.
    let all = ConservativePolicy::new(density.clone(), dynamics.clone(), DMatrix::identity(2, 2))
        .unwrap()
        .with_state_cost(StateCost::Responsible {
            min_weight: 0.01,
            marginal_dims: None,
        })
        .unwrap();
    let y = DVector::from_vec(vec![0.3, -0.1]);
    let (a, qa) = all.quadratic_model(&y).unwrap();
    let (b, qb) = make(2).unwrap().quadratic_model(&y).unwrap();
    assert!((&a - &b).norm() < 1e-12 && (&qa - &qb).norm() < 1e-9 * qa.norm());
    for bad in [0, 3] {
        let e = make(bad).unwrap_err();
        assert!(e.to_string().contains("marginal_dims"), "{e}");
    }
}

#[test]
fn finite_horizon_is_the_first_command_of_the_lqt_with_the_cost_at_every_step() {
    let density = two_component_density();
    let damped = LinearDynamics::new(
        DMatrix::from_row_slice(2, 2, &[1.0, 0.05, -0.02, 0.97]),
        DMatrix::from_row_slice(2, 1, &[0.0, 0.05]),
        Some(DVector::from_vec(vec![0.01, -0.02])),
    )
    .unwrap();
    for dynamics in [damped, integrator_2d()] {
        let m = dynamics.control_dim();
        let r = DMatrix::identity(m, m) * 0.3;
        for cost in [
            StateCost::Majoriser,
            StateCost::Responsible {
                min_weight: 0.01,
                marginal_dims: None,
            },
        ] {
            for steps in [1usize, 10] {
                let mut policy =
                    ConservativePolicy::new(density.clone(), dynamics.clone(), r.clone())
                        .unwrap()
                        .with_state_cost(cost)
                        .unwrap()
                        .with_horizon(steps)
                        .unwrap();
                let x = DVector::from_vec(vec![1.0, -2.0]);
                let (target, q) = policy.quadratic_model(&x).unwrap();
                let lqt = crate::lqt::Lqt::solve(
                    &dynamics,
                    &crate::lqt::TrackingCost::new(
                        vec![q; steps + 1],
                        vec![target; steps + 1],
                        r.clone(),
                    )
                    .unwrap(),
                )
                .unwrap();
                let want = lqt.policy(0, &x).unwrap();
                let got = policy.act(0, &x).unwrap();
                assert!(
                    (got.mean() - want.mean()).norm() < 1e-9 * (1.0 + want.mean().norm()),
                    "{cost:?} {steps}: {} vs {}",
                    got.mean(),
                    want.mean()
                );
                assert!(
                    (got.precision_ref() - want.precision_ref()).norm()
                        < 1e-9 * want.precision_ref().norm()
                );
            }
        }
    }
    let p = ConservativePolicy::new(
        density,
        LinearDynamics::new(DMatrix::identity(2, 2), DMatrix::identity(2, 2), None).unwrap(),
        DMatrix::identity(2, 2),
    )
    .unwrap();
    assert!(p.with_horizon(0).is_err());
}

/// A limit cycle in `[position; velocity]` (2-D): eight Student-t components along the unit
/// circle, each the moments of its arc's states `(cos θ, sin θ, -sin θ, cos θ)` (angular
/// speed 1 rad/s) plus a little noise; double-integrator dynamics.
fn limit_cycle() -> (StudentTMixture, LinearDynamics) {
    let n_k = 8;
    let mut components = Vec::new();
    for k in 0..n_k {
        let centre = 2.0 * std::f64::consts::PI * k as f64 / n_k as f64;
        let half = std::f64::consts::PI / n_k as f64;
        let states: Vec<DVector<f64>> = (0..41)
            .map(|i| {
                let th = centre - half + 2.0 * half * i as f64 / 40.0;
                DVector::from_vec(vec![th.cos(), th.sin(), -th.sin(), th.cos()])
            })
            .collect();
        let mean = states.iter().fold(DVector::zeros(4), |a, x| a + x) / states.len() as f64;
        let cov = states.iter().fold(DMatrix::zeros(4, 4), |a, x| {
            a + (x - &mean) * (x - &mean).transpose()
        }) / states.len() as f64
            + DMatrix::identity(4, 4) * 0.03f64.powi(2);
        components.push(crate::StudentT::new(20.0, mean, cov).unwrap());
    }
    let dt = 0.05;
    let mut a = DMatrix::identity(4, 4);
    let mut b = DMatrix::zeros(4, 2);
    for i in 0..2 {
        a[(i, 2 + i)] = dt;
        b[(i, i)] = 0.5 * dt * dt;
        b[(2 + i, i)] = dt;
    }
    let density = StudentTMixture {
        weights: vec![1.0 / n_k as f64; n_k],
        components,
    };
    (density, LinearDynamics::new(a, b, None).unwrap())
}

/// Runs `policy` for `steps` steps from `x` on `dynamics` with its mean command: the
/// angle travelled (rad, unwrapped) and the mean distance to the unit circle over the
/// second half.
fn run_on_cycle(
    policy: &mut ConservativePolicy,
    dynamics: &LinearDynamics,
    mut x: DVector<f64>,
    steps: usize,
) -> (f64, f64) {
    let (mut angle, mut last) = (0.0, x[1].atan2(x[0]));
    let mut off = Vec::new();
    for t in 0..steps {
        let u = policy.act(0, &x).unwrap().mean().clone();
        x = dynamics.step(&x, &u).unwrap();
        let th = x[1].atan2(x[0]);
        let mut d = th - last;
        if d > std::f64::consts::PI {
            d -= 2.0 * std::f64::consts::PI;
        } else if d < -std::f64::consts::PI {
            d += 2.0 * std::f64::consts::PI;
        }
        angle += d;
        last = th;
        if t >= steps / 2 {
            off.push(((x[0] * x[0] + x[1] * x[1]).sqrt() - 1.0).abs());
        }
    }
    (angle, off.iter().sum::<f64>() / off.len() as f64)
}

#[test]
fn the_cost_along_the_plan_follows_a_limit_cycle_at_its_speed() {
    let (density, dynamics) = limit_cycle();
    let r = DMatrix::identity(2, 2) * 0.1;
    let make = |passes| {
        ConservativePolicy::new(density.clone(), dynamics.clone(), r.clone())
            .unwrap()
            .with_horizon(20)
            .unwrap()
            .with_relinearisation(passes)
            .unwrap()
    };
    // From rest on the circle and from rest outside it, 20 s at the density's 1 rad/s.
    for x0 in [vec![1.0, 0.0, 0.0, 0.0], vec![0.0, -1.6, 0.0, 0.0]] {
        let x0 = DVector::from_vec(x0);
        let (turned, off) = run_on_cycle(&mut make(3), &dynamics, x0.clone(), 400);
        assert!(
            (turned - 20.0).abs() < 2.0 && off < 0.1,
            "along the plan: {turned:.2} rad in 20 s, {off:.3} off the circle"
        );
        // With the cost at the current state only, the plan cannot see the cycle go on:
        // it lags behind it.
        let (lagging, _) = run_on_cycle(&mut make(0), &dynamics, x0, 400);
        assert!(
            lagging < turned - 1.0,
            "the cost at the state: {lagging:.2} rad against {turned:.2}"
        );
    }
}

#[test]
fn the_cost_along_the_plan_of_a_quadratic_cost_is_the_plain_finite_horizon() {
    // One Gaussian-kernel component: the cost is the same at every state, so re-building
    // it along the plan changes nothing.
    let density = two_component_density();
    let dynamics = integrator_2d();
    let make = |passes| {
        ConservativePolicy::new(density.clone(), dynamics.clone(), DMatrix::identity(2, 2))
            .unwrap()
            .with_state_cost(StateCost::Responsible {
                min_weight: 0.5,
                marginal_dims: None,
            })
            .unwrap()
            .with_horizon(10)
            .unwrap()
            .with_relinearisation(passes)
            .unwrap()
    };
    let x = DVector::from_vec(vec![1.0, -2.0]);
    let (a, b) = (make(0).act(0, &x).unwrap(), make(4).act(0, &x).unwrap());
    assert!(
        (a.mean() - b.mean()).norm() < 1e-9,
        "{} vs {}",
        a.mean(),
        b.mean()
    );
    assert!((a.precision_ref() - b.precision_ref()).norm() < 1e-9);
    let e = ConservativePolicy::new(density, dynamics, DMatrix::identity(2, 2))
        .unwrap()
        .with_relinearisation(2)
        .unwrap_err();
    assert!(e.to_string().contains("with_horizon"), "{e}");
}
