//! LQT and LQR: Riccati and DARE residuals, target reaching, gains along the horizon, the
//! maximum-entropy policy, a brute-force batch least-squares reference, typed errors.

use nalgebra::{DMatrix, DVector};
use policy::PolicyError;
use policy::lqt::{LinearDynamics, Lqr, Lqt, RiccatiIteration, TrackingCost};

/// A 2-D double integrator: state `[px, py, vx, vy]`, command an acceleration.
fn double_integrator(dt_secs: f64, c: Option<DVector<f64>>) -> LinearDynamics {
    let mut a = DMatrix::identity(4, 4);
    a[(0, 2)] = dt_secs;
    a[(1, 3)] = dt_secs;
    let mut b = DMatrix::zeros(4, 2);
    b[(0, 0)] = 0.5 * dt_secs * dt_secs;
    b[(1, 1)] = 0.5 * dt_secs * dt_secs;
    b[(2, 0)] = dt_secs;
    b[(3, 1)] = dt_secs;
    LinearDynamics::new(a, b, c).unwrap()
}

/// A control weight that is not a multiple of the identity.
fn control_weight() -> DMatrix<f64> {
    DMatrix::from_row_slice(2, 2, &[0.2, 0.05, 0.05, 0.1])
}

/// A cost along the whole horizon with moving targets and non-diagonal weights.
fn tracking_cost(horizon: usize) -> TrackingCost {
    let q_t = DMatrix::from_row_slice(
        4,
        4,
        &[
            2.0, 0.3, 0.0, 0.0, //
            0.3, 1.0, 0.0, 0.1, //
            0.0, 0.0, 0.1, 0.0, //
            0.0, 0.1, 0.0, 0.2,
        ],
    );
    let q = (0..=horizon)
        .map(|t| &q_t * (1.0 + 0.1 * t as f64))
        .collect();
    let targets = (0..=horizon)
        .map(|t| {
            let s = t as f64 / horizon as f64;
            DVector::from_vec(vec![s.cos(), s.sin(), -s.sin(), s.cos()])
        })
        .collect();
    TrackingCost::new(q, targets, control_weight()).unwrap()
}

fn riccati_rhs(
    dynamics: &LinearDynamics,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> DMatrix<f64> {
    let (a, b) = (dynamics.a(), dynamics.b());
    let h_inv = (r + b.transpose() * p * b).try_inverse().unwrap();
    q + a.transpose() * p * a - a.transpose() * p * b * h_inv * b.transpose() * p * a
}

/// The optimal open-loop commands `u_0..u_{T-1}` of the same problem written as one
/// least-squares problem in the stacked `U`: `X = Sx x0 + Su U + sc`, minimise
/// `(X - r)' Qbar (X - r) + U' Rbar U`.
fn batch_solution(
    dynamics: &LinearDynamics,
    cost: &TrackingCost,
    x0: &DVector<f64>,
) -> Vec<DVector<f64>> {
    let (a, b, c) = (dynamics.a(), dynamics.b(), dynamics.c());
    let (n, m) = (dynamics.state_dim(), dynamics.control_dim());
    let horizon = cost.horizon();
    let mut sx = DMatrix::zeros(n * (horizon + 1), n);
    let mut su = DMatrix::zeros(n * (horizon + 1), m * horizon);
    let mut sc = DVector::zeros(n * (horizon + 1));
    let mut a_pow = DMatrix::identity(n, n);
    let mut drift = DVector::zeros(n);
    for t in 0..=horizon {
        sx.view_mut((n * t, 0), (n, n)).copy_from(&a_pow);
        sc.rows_mut(n * t, n).copy_from(&drift);
        // x_t depends on u_j, j < t, through A^{t-1-j} B.
        let mut block = b.clone();
        for j in (0..t).rev() {
            su.view_mut((n * t, m * j), (n, m)).copy_from(&block);
            block = a * block;
        }
        a_pow = a * a_pow;
        drift = a * drift + c;
    }
    let mut q_bar = DMatrix::zeros(n * (horizon + 1), n * (horizon + 1));
    let mut r_bar = DVector::zeros(n * (horizon + 1));
    for t in 0..=horizon {
        q_bar
            .view_mut((n * t, n * t), (n, n))
            .copy_from(&cost.state_weights()[t]);
        r_bar.rows_mut(n * t, n).copy_from(&cost.targets()[t]);
    }
    let mut big_r = DMatrix::zeros(m * horizon, m * horizon);
    for t in 0..horizon {
        big_r
            .view_mut((m * t, m * t), (m, m))
            .copy_from(cost.control_weight());
    }
    let lhs = su.transpose() * &q_bar * &su + big_r;
    let rhs = su.transpose() * &q_bar * (r_bar - sx * x0 - sc);
    let u = lhs.cholesky().unwrap().solve(&rhs);
    (0..horizon)
        .map(|t| u.rows(m * t, m).into_owned())
        .collect()
}

fn max_abs_diff(a: &[DVector<f64>], b: &[DVector<f64>]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).amax())
        .fold(0.0, f64::max)
}

#[test]
fn riccati_recursion_residual_is_zero() {
    let dynamics = double_integrator(0.1, Some(DVector::from_vec(vec![0.01, -0.02, 0.1, 0.0])));
    let cost = tracking_cost(40);
    let lqt = Lqt::solve(&dynamics, &cost).unwrap();
    let p = lqt.value_matrices();
    assert_eq!(p.len(), 41);
    assert_eq!(&p[40], &cost.state_weights()[40]);
    for t in 0..40 {
        let rhs = riccati_rhs(
            &dynamics,
            &cost.state_weights()[t],
            cost.control_weight(),
            &p[t + 1],
        );
        let residual = (&p[t] - rhs).amax() / p[t].amax().max(1.0);
        assert!(residual < 1e-9, "Riccati residual {residual:e} at t = {t}");
        assert!(
            (&p[t] - p[t].transpose()).amax() == 0.0,
            "P_{t} not symmetric"
        );
    }
}

#[test]
fn infinite_horizon_p_satisfies_the_dare() {
    let dynamics = double_integrator(0.1, None);
    let q = tracking_cost(1).state_weights()[0].clone();
    let r = control_weight();
    let lqr = Lqr::solve(&dynamics, &q, &r, RiccatiIteration::default()).unwrap();
    let p = lqr.value_matrix();
    let residual = (p - riccati_rhs(&dynamics, &q, &r, p)).amax() / p.amax().max(1.0);
    assert!(
        residual < 1e-9,
        "DARE residual {residual:e} after {} iterations",
        lqr.iterations()
    );
    // The closed loop A - B K is stable.
    let closed = dynamics.a() - dynamics.b() * lqr.gain();
    let radius = closed
        .complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max);
    assert!(radius < 1.0, "spectral radius of A - BK is {radius}");
    // A long finite horizon with the same constant cost converges to the same P at t = 0.
    let horizon = 3000;
    let cost = TrackingCost::new(
        vec![q.clone(); horizon + 1],
        vec![DVector::zeros(4); horizon + 1],
        r.clone(),
    )
    .unwrap();
    let lqt = Lqt::solve(&dynamics, &cost).unwrap();
    let diff = (&lqt.value_matrices()[0] - p).amax() / p.amax();
    assert!(diff < 1e-8, "finite-horizon P_0 vs DARE P: {diff:e}");
    // Its policy is N(-K x, (R + B'PB)^{-1}).
    let x = DVector::from_vec(vec![1.0, -2.0, 0.5, 0.0]);
    let policy = lqr.policy(&x).unwrap();
    assert!((policy.mean() + lqr.gain() * &x).amax() < 1e-12);
    let h = &r + dynamics.b().transpose() * p * dynamics.b();
    assert!((policy.cov() - h.try_inverse().unwrap()).amax() < 1e-9);
}

#[test]
fn final_cost_only_lqt_reaches_its_target() {
    let dynamics = double_integrator(0.05, None);
    let target = DVector::from_vec(vec![1.5, -0.7, 0.0, 0.0]);
    let horizon = 150;
    let cost = TrackingCost::final_only(
        horizon,
        DMatrix::identity(4, 4) * 1e6,
        target.clone(),
        DMatrix::identity(2, 2) * 1e-2,
    )
    .unwrap();
    let lqt = Lqt::solve(&dynamics, &cost).unwrap();
    for x0 in [
        DVector::zeros(4),
        DVector::from_vec(vec![-1.0, 2.0, 0.5, -0.3]),
    ] {
        let policy::lqt::Rollout { states, commands } = lqt.rollout(&x0).unwrap();
        assert_eq!(states.len(), horizon + 1);
        assert_eq!(commands.len(), horizon);
        assert_eq!(states[0], x0);
        let miss = (&states[horizon] - &target).norm();
        assert!(
            miss < 1e-3,
            "final state misses the target by {miss} from {x0}"
        );
        // Halfway it is still travelling (the cost is on the final state only).
        assert!((&states[horizon / 2] - &target).norm() > 0.1);
    }
}

/// `|K_t|` (Frobenius) for `t = 0..T-1` and checks that the precisions `H_t` grow in the
/// Loewner order (`H_t - H_{t-1}` positive semi-definite) over the whole horizon.
fn gain_norms_with_growing_precisions(lqt: &Lqt) -> Vec<f64> {
    let h = lqt.precisions();
    for t in 1..h.len() {
        let min_eig = (&h[t] - &h[t - 1]).symmetric_eigen().eigenvalues.min();
        assert!(
            min_eig > -1e-9,
            "H_{t} - H_{} has eigenvalue {min_eig}",
            t - 1
        );
    }
    let first = h[0].clone().symmetric_eigen().eigenvalues.max();
    let last = h[h.len() - 1].clone().symmetric_eigen().eigenvalues.min();
    assert!(
        last > 10.0 * first,
        "H_(T-1) min eig {last} vs H_0 max eig {first}"
    );
    lqt.gains().iter().map(|k| k.norm()).collect()
}

fn assert_increasing(norms: &[f64], what: &str) {
    for t in 1..norms.len() {
        assert!(
            norms[t] > norms[t - 1],
            "{what}: |K_{t}| = {} <= |K_{}| = {}",
            norms[t],
            t - 1,
            norms[t - 1]
        );
    }
}

#[test]
fn gains_and_precisions_grow_along_a_final_cost_only_horizon() {
    let horizon = 150;
    let target = DVector::from_vec(vec![1.0, 1.0]);
    // The paper's didactic system: a velocity-controlled 2-D point mass, x_{t+1} = x_t + dt u_t.
    let point_mass = LinearDynamics::new(
        DMatrix::identity(2, 2),
        DMatrix::identity(2, 2) * 0.05,
        None,
    )
    .unwrap();
    let cost = TrackingCost::final_only(
        horizon,
        DMatrix::identity(2, 2) * 1e3,
        target,
        control_weight(),
    )
    .unwrap();
    let lqt = Lqt::solve(&point_mass, &cost).unwrap();
    let norms = gain_norms_with_growing_precisions(&lqt);
    assert_increasing(&norms, "point mass");
    assert!(norms[horizon - 1] > 20.0 * norms[0]);

    // A double integrator: the gains grow until the last few steps, where a one-step command
    // acts mostly on the velocity and the position gain falls back (|K_t| peaks near T - 5).
    let dynamics = double_integrator(0.05, None);
    let cost = TrackingCost::final_only(
        horizon,
        DMatrix::identity(4, 4) * 1e3,
        DVector::from_vec(vec![1.0, 1.0, 0.0, 0.0]),
        DMatrix::identity(2, 2) * 1e-1,
    )
    .unwrap();
    let lqt = Lqt::solve(&dynamics, &cost).unwrap();
    let norms = gain_norms_with_growing_precisions(&lqt);
    assert_increasing(&norms[..horizon - 5], "double integrator");
    assert!(norms[horizon - 1] > 20.0 * norms[0]);
}

#[test]
fn policy_is_the_feedback_law_with_covariance_inverse_of_r_plus_bpb() {
    let dynamics = double_integrator(0.1, Some(DVector::from_vec(vec![0.0, 0.0, 0.1, -0.1])));
    let cost = tracking_cost(20);
    let lqt = Lqt::solve(&dynamics, &cost).unwrap();
    let x = DVector::from_vec(vec![0.3, -0.4, 1.0, 0.2]);
    for t in [0, 7, 19] {
        let policy = lqt.policy(t, &x).unwrap();
        let mean = &lqt.offsets()[t] - &lqt.gains()[t] * &x;
        assert!((policy.mean() - &mean).amax() < 1e-12);
        assert_eq!(policy.mean(), &lqt.command(t, &x).unwrap());
        let b = dynamics.b();
        let h = cost.control_weight() + b.transpose() * &lqt.value_matrices()[t + 1] * b;
        let cov = h.clone().try_inverse().unwrap();
        let err = (policy.cov() - &cov).amax() / cov.amax();
        assert!(err < 1e-9, "policy covariance off by {err:e} at t = {t}");
        assert!((&lqt.precisions()[t] - h).amax() < 1e-9);
    }
}

#[test]
fn feedback_rollout_matches_the_batch_least_squares_solution() {
    let x0 = DVector::from_vec(vec![0.5, -1.0, 0.2, 0.3]);
    let drift = DVector::from_vec(vec![0.01, -0.02, 0.05, 0.03]);
    // Cost along the horizon with moving targets and a drift c.
    let dynamics = double_integrator(0.1, Some(drift.clone()));
    let cost = tracking_cost(12);
    let commands = Lqt::solve(&dynamics, &cost)
        .unwrap()
        .rollout(&x0)
        .unwrap()
        .commands;
    let batch = batch_solution(&dynamics, &cost, &x0);
    let diff = max_abs_diff(&commands, &batch);
    assert!(
        diff < 1e-8,
        "tracking: feedback vs batch commands differ by {diff:e}"
    );
    // Final cost only, no drift.
    let dynamics = double_integrator(0.1, None);
    let cost = TrackingCost::final_only(
        10,
        DMatrix::identity(4, 4) * 1e2,
        DVector::from_vec(vec![1.0, 2.0, 0.0, 0.0]),
        control_weight(),
    )
    .unwrap();
    let commands = Lqt::solve(&dynamics, &cost)
        .unwrap()
        .rollout(&x0)
        .unwrap()
        .commands;
    let batch = batch_solution(&dynamics, &cost, &x0);
    let diff = max_abs_diff(&commands, &batch);
    assert!(
        diff < 1e-8,
        "final cost: feedback vs batch commands differ by {diff:e}"
    );
    // The reference is not trivially small, so agreement is informative.
    assert!(batch.iter().any(|u| u.amax() > 1e-2));
}

fn expect_dimension(err: PolicyError, needle: &str) {
    match err {
        PolicyError::DimensionMismatch { ref context, .. } => {
            assert!(context.contains(needle), "{err} does not name {needle}")
        }
        other => panic!("expected a dimension mismatch naming {needle}, got {other:?}"),
    }
}

#[test]
fn bad_dimensions_are_typed_errors() {
    let a = DMatrix::identity(4, 4);
    let b = DMatrix::zeros(4, 2);
    expect_dimension(
        LinearDynamics::new(DMatrix::zeros(4, 3), b.clone(), None).unwrap_err(),
        "A",
    );
    expect_dimension(
        LinearDynamics::new(a.clone(), DMatrix::zeros(3, 2), None).unwrap_err(),
        "B",
    );
    expect_dimension(
        LinearDynamics::new(a.clone(), b.clone(), Some(DVector::zeros(3))).unwrap_err(),
        "c",
    );
    let r = DMatrix::identity(2, 2);
    expect_dimension(
        TrackingCost::new(
            vec![DMatrix::identity(4, 4), DMatrix::identity(3, 3)],
            vec![DVector::zeros(4); 2],
            r.clone(),
        )
        .unwrap_err(),
        "Q_1",
    );
    expect_dimension(
        TrackingCost::new(
            vec![DMatrix::identity(4, 4); 2],
            vec![DVector::zeros(4), DVector::zeros(5)],
            r.clone(),
        )
        .unwrap_err(),
        "r_1",
    );
    expect_dimension(
        TrackingCost::new(
            vec![DMatrix::identity(4, 4); 3],
            vec![DVector::zeros(4); 2],
            r.clone(),
        )
        .unwrap_err(),
        "targets",
    );
    // Cost sizes that do not fit the dynamics.
    let dynamics = double_integrator(0.1, None);
    let small =
        TrackingCost::final_only(5, DMatrix::identity(3, 3), DVector::zeros(3), r.clone()).unwrap();
    expect_dimension(
        Lqt::solve(&dynamics, &small).unwrap_err(),
        "state dimension",
    );
    let wide_r = TrackingCost::final_only(
        5,
        DMatrix::identity(4, 4),
        DVector::zeros(4),
        DMatrix::identity(3, 3),
    )
    .unwrap();
    expect_dimension(Lqt::solve(&dynamics, &wide_r).unwrap_err(), "R");
    expect_dimension(
        Lqr::solve(
            &dynamics,
            &DMatrix::identity(2, 2),
            &r,
            RiccatiIteration::default(),
        )
        .unwrap_err(),
        "Q",
    );
    // States of the wrong size and steps past the horizon.
    let cost =
        TrackingCost::final_only(5, DMatrix::identity(4, 4), DVector::zeros(4), r.clone()).unwrap();
    let lqt = Lqt::solve(&dynamics, &cost).unwrap();
    expect_dimension(lqt.policy(0, &DVector::zeros(3)).unwrap_err(), "state x");
    expect_dimension(lqt.rollout(&DVector::zeros(5)).unwrap_err(), "state x");
    assert!(matches!(
        lqt.command(5, &DVector::zeros(4)),
        Err(PolicyError::InvalidParameter { name: "t", .. })
    ));
}

#[test]
fn bad_values_are_typed_errors() {
    let r = DMatrix::identity(2, 2);
    let mut a = DMatrix::identity(4, 4);
    a[(1, 2)] = f64::NAN;
    assert!(matches!(
        LinearDynamics::new(a, DMatrix::zeros(4, 2), None),
        Err(PolicyError::NonFinite { ref context }) if context.contains("A")
    ));
    let mut target = DVector::zeros(4);
    target[3] = f64::INFINITY;
    assert!(matches!(
        TrackingCost::final_only(5, DMatrix::identity(4, 4), target, r.clone()),
        Err(PolicyError::NonFinite { .. })
    ));
    // R not positive definite.
    for bad_r in [
        DMatrix::zeros(2, 2),
        DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]),
    ] {
        assert!(matches!(
            TrackingCost::final_only(5, DMatrix::identity(4, 4), DVector::zeros(4), bad_r),
            Err(PolicyError::NotPositiveDefinite { .. })
        ));
    }
    // Q indefinite, or not symmetric.
    let mut q = DMatrix::identity(4, 4);
    q[(0, 0)] = -1.0;
    assert!(matches!(
        TrackingCost::final_only(5, q, DVector::zeros(4), r.clone()),
        Err(PolicyError::NotPositiveDefinite { .. })
    ));
    let mut q = DMatrix::identity(4, 4);
    q[(0, 1)] = 0.5;
    assert!(matches!(
        TrackingCost::final_only(5, q, DVector::zeros(4), r.clone()),
        Err(PolicyError::InvalidParameter { .. })
    ));
    assert!(matches!(
        TrackingCost::final_only(0, DMatrix::identity(4, 4), DVector::zeros(4), r.clone()),
        Err(PolicyError::InvalidParameter {
            name: "horizon",
            ..
        })
    ));
    let dynamics = double_integrator(0.1, None);
    let cost =
        TrackingCost::final_only(5, DMatrix::identity(4, 4), DVector::zeros(4), r.clone()).unwrap();
    let mut x = DVector::zeros(4);
    x[0] = f64::NAN;
    assert!(matches!(
        Lqt::solve(&dynamics, &cost).unwrap().policy(0, &x),
        Err(PolicyError::NonFinite { .. })
    ));
}

#[test]
fn lqr_that_cannot_converge_is_an_error() {
    // An unstable mode that no command reaches: (A, B) is not stabilisable.
    let a = DMatrix::from_row_slice(2, 2, &[1.5, 0.0, 0.0, 0.5]);
    let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
    let dynamics = LinearDynamics::new(a, b, None).unwrap();
    let q = DMatrix::identity(2, 2);
    let r = DMatrix::identity(1, 1);
    let few = RiccatiIteration {
        tolerance: 1e-12,
        max_iterations: 50,
    };
    assert!(matches!(
        Lqr::solve(&dynamics, &q, &r, few),
        Err(PolicyError::InvalidParameter {
            name: "max_iterations",
            ..
        })
    ));
    // Left to run, P diverges to infinity.
    assert!(matches!(
        Lqr::solve(&dynamics, &q, &r, RiccatiIteration::default()),
        Err(PolicyError::NonFinite { .. })
    ));
    // A drift is rejected: the LQR regulates to the origin.
    let drifting = double_integrator(0.1, Some(DVector::from_vec(vec![0.0, 0.0, 0.1, 0.0])));
    assert!(matches!(
        Lqr::solve(
            &drifting,
            &DMatrix::identity(4, 4),
            &DMatrix::identity(2, 2),
            RiccatiIteration::default()
        ),
        Err(PolicyError::InvalidParameter { name: "c", .. })
    ));
}
