//! Policies and their fusion (paper Sec. IV): product-of-experts identities, the imitation /
//! conservative product near and far from the data, the optimal-control policy's convergence
//! and growing precision (Fig. 4b), the conservative policy's quadratic model against finite
//! differences of `-log p(x)`, the LQR feedforward against a long-horizon LQT, and typed errors.

use nalgebra::{DMatrix, DVector};
use policy::bgmm::{BayesianGmm, BgmmParams};
use policy::gmm::GmmParams;
use policy::policies::{
    ConservativePolicy, GmrPolicy, ImitationPolicy, LqrPolicy, LqtPolicy, MixturePolicy, Policy,
    ProductPolicy, fuse, fuse_mixtures, optimal_control_policy,
};
use policy::{
    Gaussian, GaussianMixture, LinearDynamics, Lqr, Lqt, PolicyError, RiccatiIteration, StudentT,
    StudentTMixture, TrackingCost,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DT_SECS: f64 = 0.01;

fn v(x: &[f64]) -> DVector<f64> {
    DVector::from_column_slice(x)
}

fn random_spd(d: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
    let a = DMatrix::from_fn(d, d, |_, _| rng.random_range(-1.0..1.0));
    &a * a.transpose() + DMatrix::identity(d, d) * 0.3
}

fn random_gaussian(d: usize, rng: &mut ChaCha8Rng) -> Gaussian {
    let mean = DVector::from_fn(d, |_, _| rng.random_range(-2.0..2.0));
    Gaussian::new(mean, random_spd(d, rng)).unwrap()
}

fn max_abs(m: &DMatrix<f64>) -> f64 {
    m.amax()
}

/// Demonstrations of the paper's 2-D point mass: states on the upper half of the unit circle,
/// commands the tangent velocity (counter-clockwise, 0.5 per second) with a little noise.
/// Columns: x0, x1, u0, u1.
fn arc_demonstrations(n: usize, seed: u64) -> DMatrix<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut data = DMatrix::zeros(n, 4);
    for i in 0..n {
        let th = std::f64::consts::PI * i as f64 / (n - 1) as f64;
        let noise = |rng: &mut ChaCha8Rng, s: f64| rng.random_range(-s..s);
        data[(i, 0)] = th.cos() + noise(&mut rng, 0.03);
        data[(i, 1)] = th.sin() + noise(&mut rng, 0.03);
        data[(i, 2)] = -0.5 * th.sin() + noise(&mut rng, 0.02);
        data[(i, 3)] = 0.5 * th.cos() + noise(&mut rng, 0.02);
    }
    data
}

fn arc_bgmm() -> BayesianGmm {
    BgmmParams::new(8)
        .max_iter(300)
        .check()
        .unwrap()
        .fit(&arc_demonstrations(400, 7))
        .unwrap()
}

/// `x_{t+1} = x_t + dt u_t` in `d` dimensions.
fn point_mass(d: usize) -> LinearDynamics {
    LinearDynamics::new(
        DMatrix::identity(d, d),
        DMatrix::identity(d, d) * DT_SECS,
        None,
    )
    .unwrap()
}

/// A 1-D double integrator (position, velocity), one command (acceleration).
fn double_integrator(c: Option<DVector<f64>>) -> LinearDynamics {
    let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.005, 0.1]);
    LinearDynamics::new(a, b, c).unwrap()
}

// ---------------------------------------------------------------------------------------------
// Fusion identities (eq. pog).

#[test]
fn fused_precision_is_the_sum_of_the_experts_precisions() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let experts: Vec<Gaussian> = (0..3).map(|_| random_gaussian(4, &mut rng)).collect();
    let fused = fuse(&experts).unwrap();
    let sum = experts
        .iter()
        .fold(DMatrix::zeros(4, 4), |acc, g| acc + g.precision());
    let err = max_abs(&(fused.precision() - &sum));
    assert!(err < 1e-10 * max_abs(&sum), "precision error {err:e}");
}

#[test]
fn fused_mean_is_the_precision_weighted_mean() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let experts: Vec<Gaussian> = (0..3).map(|_| random_gaussian(4, &mut rng)).collect();
    let fused = fuse(&experts).unwrap();
    let sum = experts
        .iter()
        .fold(DMatrix::zeros(4, 4), |acc, g| acc + g.precision());
    let eta = experts
        .iter()
        .fold(DVector::zeros(4), |acc, g| acc + g.precision() * g.mean());
    let want = sum.lu().solve(&eta).unwrap();
    assert!(
        (fused.mean() - &want).amax() < 1e-10 * want.amax().max(1.0),
        "fused mean {} vs precision-weighted {}",
        fused.mean(),
        want
    );
}

#[test]
fn fusion_is_order_independent() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let e: Vec<Gaussian> = (0..3).map(|_| random_gaussian(3, &mut rng)).collect();
    let a = fuse(&[e[0].clone(), e[1].clone(), e[2].clone()]).unwrap();
    let b = fuse(&[e[2].clone(), e[0].clone(), e[1].clone()]).unwrap();
    assert!((a.mean() - b.mean()).amax() < 1e-12 * a.mean().amax().max(1.0));
    assert!(max_abs(&(a.precision() - b.precision())) < 1e-12 * max_abs(&a.precision()));
}

#[test]
fn product_with_an_identical_gaussian_halves_the_covariance() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let g = random_gaussian(5, &mut rng);
    let p = fuse(&[g.clone(), g.clone()]).unwrap();
    let err = max_abs(&(p.cov() - g.cov() * 0.5));
    assert!(err < 1e-10 * max_abs(g.cov()), "covariance error {err:e}");
    assert!((p.mean() - g.mean()).amax() < 1e-12 * g.mean().amax().max(1.0));
}

#[test]
fn fuse_mixtures_equals_gaussian_mixture_product() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mix = |k: usize, rng: &mut ChaCha8Rng| {
        let w = (0..k).map(|_| rng.random_range(0.1..1.0)).collect();
        let c = (0..k).map(|_| random_gaussian(3, rng)).collect();
        GaussianMixture::new(w, c).unwrap()
    };
    let (a, b, c) = (mix(3, &mut rng), mix(2, &mut rng), mix(4, &mut rng));
    let fused = fuse_mixtures(&[a.clone(), b.clone(), c.clone()]).unwrap();
    let want = a.product(&b).unwrap().product(&c).unwrap();
    assert_eq!(fused.len(), 3 * 2 * 4);
    for (i, (f, w)) in fused.components().iter().zip(want.components()).enumerate() {
        assert!(
            (fused.weights()[i] - want.weights()[i]).abs() < 1e-12,
            "weight {i}"
        );
        assert!((f.mean() - w.mean()).amax() < 1e-12, "mean {i}");
        assert!(
            max_abs(&(f.precision() - w.precision())) < 1e-10,
            "precision {i}"
        );
    }
    // A Gaussian is a one-component mixture: the mixture-level product of single components is
    // the Gaussian product.
    let (g1, g2) = (random_gaussian(3, &mut rng), random_gaussian(3, &mut rng));
    let single = fuse_mixtures(&[
        GaussianMixture::single(g1.clone()),
        GaussianMixture::single(g2.clone()),
    ])
    .unwrap();
    let pog = fuse(&[g1, g2]).unwrap();
    assert_eq!(single.len(), 1);
    assert!((single.components()[0].mean() - pog.mean()).amax() < 1e-12);
}

// ---------------------------------------------------------------------------------------------
// Imitation.

#[test]
fn imitation_policy_equals_the_conditional_moment_match() {
    let model = arc_bgmm();
    let mut policy = ImitationPolicy::new(&model, &[0, 1]).unwrap();
    assert_eq!((policy.state_dim(), policy.command_dim()), (2, 2));
    let conditioner = model.conditioner(&[0, 1]).unwrap();
    for x in [[0.7, 0.7], [-1.0, 0.1], [3.0, -2.0]] {
        let got = policy.act(17, &v(&x)).unwrap();
        let want = conditioner.condition(&x).unwrap().moment_match().unwrap();
        assert!((got.mean() - want.mean()).amax() < 1e-14, "mean at {x:?}");
        assert!(max_abs(&(got.cov() - want.cov())) < 1e-14, "cov at {x:?}");
    }
    // Near the data the imitation follows the demonstrated tangent velocity.
    let th: f64 = 1.0;
    let near = policy.act(0, &v(&[th.cos(), th.sin()])).unwrap();
    let tangent = v(&[-0.5 * th.sin(), 0.5 * th.cos()]);
    assert!(
        (near.mean() - &tangent).norm() < 0.05,
        "imitation mean {} vs demonstrated {}",
        near.mean(),
        tangent
    );
}

#[test]
fn act_mixture_weights_sum_to_one() {
    let model = arc_bgmm();
    let data = arc_demonstrations(400, 7);
    let gmm = GmmParams::new(6).check().unwrap().fit(&data).unwrap();
    let mut imitation = ImitationPolicy::new(&model, &[0, 1]).unwrap();
    let mut gmr = GmrPolicy::new(&gmm, &[0, 1]).unwrap();
    for x in [[0.7, 0.7], [-1.0, 0.1], [30.0, -20.0]] {
        let m = imitation.act_mixture(0, &v(&x)).unwrap();
        let sum: f64 = m.weights().iter().sum();
        assert!(
            (sum - 1.0).abs() < 1e-12,
            "BGMM mixture weights sum to {sum}"
        );
        assert_eq!(m.dim(), 2);
        let m = gmr.act_mixture(0, &v(&x)).unwrap();
        let sum: f64 = m.weights().iter().sum();
        assert!(
            (sum - 1.0).abs() < 1e-12,
            "GMR mixture weights sum to {sum}"
        );
        // The GMR act is the moment match of its mixture.
        let g = gmr.act(0, &v(&x)).unwrap();
        assert!((g.mean() - m.moment_match().mean()).amax() < 1e-12);
    }
}

#[test]
fn bayesian_imitation_loses_precision_far_from_the_data_and_gmr_does_not() {
    let model = arc_bgmm();
    let gmm = GmmParams::new(6)
        .check()
        .unwrap()
        .fit(&arc_demonstrations(400, 7))
        .unwrap();
    let mut imitation = ImitationPolicy::new(&model, &[0, 1]).unwrap();
    let mut gmr = GmrPolicy::new(&gmm, &[0, 1]).unwrap();
    let near = v(&[0.0, 1.0]);
    let far = v(&[40.0, -30.0]);
    let largest_precision = |g: &Gaussian| g.precision().symmetric_eigen().eigenvalues.max();
    let (bn, bf) = (
        largest_precision(&imitation.act(0, &near).unwrap()),
        largest_precision(&imitation.act(0, &far).unwrap()),
    );
    let (gn, gf) = (
        largest_precision(&gmr.act(0, &near).unwrap()),
        largest_precision(&gmr.act(0, &far).unwrap()),
    );
    assert!(bf < 1e-2 * bn, "BGMM precision near {bn}, far {bf}");
    assert!(gf > 0.1 * gn, "GMR precision near {gn}, far {gf}");
}

// ---------------------------------------------------------------------------------------------
// Optimal control.

#[test]
fn lqt_policy_keeps_the_last_law_beyond_the_horizon() {
    let target = Gaussian::new(v(&[1.0, 0.0]), DMatrix::identity(2, 2) * 1e-4).unwrap();
    let mut policy = optimal_control_policy(
        &double_integrator(None),
        &target,
        30,
        DMatrix::identity(1, 1) * 1e-2,
    )
    .unwrap();
    let x = v(&[0.3, -0.2]);
    let last = policy.act(29, &x).unwrap();
    let want = policy.lqt().policy(29, &x).unwrap();
    assert!((last.mean() - want.mean()).amax() < 1e-14);
    for t in [30, 31, 1000] {
        let g = policy.act(t, &x).unwrap();
        assert!((g.mean() - last.mean()).amax() < 1e-14, "mean at t = {t}");
        assert!(
            max_abs(&(g.precision() - last.precision())) < 1e-14,
            "precision at t = {t}"
        );
    }
    // And within the horizon it is the LQT's own law, which differs from the last one.
    let early = policy.act(0, &x).unwrap();
    assert!((early.mean() - policy.lqt().policy(0, &x).unwrap().mean()).amax() < 1e-14);
    assert!((early.mean() - last.mean()).amax() > 1e-6);
}

#[test]
fn optimal_control_policy_reaches_its_target_mean_with_precision_growing_along_time() {
    let dynamics = double_integrator(None);
    let target = Gaussian::new(v(&[1.0, 0.0]), DMatrix::identity(2, 2) * 1e-6).unwrap();
    let horizon = 150;
    let mut policy =
        optimal_control_policy(&dynamics, &target, horizon, DMatrix::identity(1, 1) * 1e-2)
            .unwrap();
    // Roll the mean command out from rest at the origin.
    let mut x = v(&[0.0, 0.0]);
    let mut precisions = Vec::new();
    for t in 0..horizon {
        let g = policy.act(t, &x).unwrap();
        precisions.push(g.precision()[(0, 0)]);
        x = dynamics.step(&x, g.mean()).unwrap();
    }
    assert!(
        (&x - target.mean()).norm() < 1e-3,
        "final state {x} vs target {}",
        target.mean()
    );
    for t in 1..horizon {
        assert!(
            precisions[t] >= precisions[t - 1],
            "precision decreases from t = {} ({}) to t = {t} ({})",
            t - 1,
            precisions[t - 1],
            precisions[t]
        );
    }
    assert!(precisions[horizon - 1] > 100.0 * precisions[0]);
    // The cost is the negative log-likelihood of the target: Q_T is its precision.
    let q_t = policy.lqt().value_matrices()[horizon].clone();
    assert!(max_abs(&(q_t - target.precision())) < 1e-6 * max_abs(&target.precision()));
}

#[test]
fn lqr_policy_tracks_an_equilibrium_target_as_minus_k_x_minus_target() {
    let dynamics = point_mass(2);
    let lqr = Lqr::solve(
        &dynamics,
        &DMatrix::identity(2, 2),
        &(DMatrix::identity(2, 2) * 1e-3),
        RiccatiIteration::default(),
    )
    .unwrap();
    let target = v(&[0.4, -1.2]);
    let k = lqr.gain().clone();
    let mut policy = LqrPolicy::new(lqr, target.clone()).unwrap();
    let x = v(&[2.0, 1.0]);
    let g = policy.act(123, &x).unwrap();
    let want = -(&k * (&x - &target));
    assert!(
        (g.mean() - &want).amax() < 1e-9 * want.amax(),
        "{} vs {want}",
        g.mean()
    );
    // Closed loop converges to the target.
    let mut s = x;
    for _ in 0..5000 {
        let u = policy.act(0, &s).unwrap().mean().clone();
        s = dynamics.step(&s, &u).unwrap();
    }
    assert!((&s - &target).norm() < 1e-6, "settles at {s}");
}

#[test]
fn lqr_feedforward_is_the_long_horizon_lqt_feedforward_for_a_non_equilibrium_target() {
    // A position of 1 with a velocity of 0.5 cannot be held: the stationary law trades the
    // two, exactly as the LQT does far from the end of a long horizon.
    let dynamics = double_integrator(None);
    let q = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.3]);
    let r = DMatrix::identity(1, 1) * 0.1;
    let target = v(&[1.0, 0.5]);
    let lqr = Lqr::solve(&dynamics, &q, &r, RiccatiIteration::default()).unwrap();
    let mut policy = LqrPolicy::new(lqr, target.clone()).unwrap();
    let horizon = 3000;
    let cost = TrackingCost::new(
        vec![q.clone(); horizon + 1],
        vec![target.clone(); horizon + 1],
        r,
    )
    .unwrap();
    let lqt = Lqt::solve(&dynamics, &cost).unwrap();
    let x = v(&[-0.3, 0.2]);
    let got = policy.act(0, &x).unwrap();
    let want = lqt.policy(0, &x).unwrap();
    assert!(
        (got.mean() - want.mean()).amax() < 1e-8,
        "LQR {} vs LQT {}",
        got.mean(),
        want.mean()
    );
    assert!(max_abs(&(got.precision() - want.precision())) < 1e-8 * max_abs(&want.precision()));
    // It is not the naive -K (x - x*) here.
    let naive = -(policy.lqr().gain() * (&x - &target));
    assert!((got.mean() - naive).amax() > 1e-3);
}

// ---------------------------------------------------------------------------------------------
// Conservative policy.

/// `-log p(x)` of a Student-t mixture.
fn neg_log_density(p: &StudentTMixture, x: &DVector<f64>) -> f64 {
    -p.log_pdf(x)
}

/// Central finite-difference gradient of `-log p`.
fn fd_gradient(p: &StudentTMixture, x: &DVector<f64>) -> DVector<f64> {
    DVector::from_fn(x.len(), |i, _| {
        let h = 1e-5 * x[i].abs().max(1.0);
        let (mut a, mut b) = (x.clone(), x.clone());
        a[i] += h;
        b[i] -= h;
        (neg_log_density(p, &a) - neg_log_density(p, &b)) / (2.0 * h)
    })
}

#[test]
fn quadratic_model_gradient_equals_the_finite_difference_gradient_of_minus_log_p() {
    let model = arc_bgmm();
    let policy = ConservativePolicy::from_bgmm(
        &model,
        &[0, 1],
        point_mass(2),
        DMatrix::identity(2, 2) * 1e-2,
    )
    .unwrap();
    for x in [
        [0.2, 0.5],
        [1.3, 0.4],
        [-2.0, -1.0],
        [0.0, 1.05],
        [8.0, 5.0],
    ] {
        let x = v(&x);
        let (target, q) = policy.quadratic_model(&x).unwrap();
        let model_gradient = &q * (&x - &target);
        let fd = fd_gradient(policy.state_density(), &x);
        let err = (&model_gradient - &fd).norm();
        assert!(
            err <= 1e-6 * fd.norm(),
            "at {x}: model gradient {model_gradient} vs finite differences {fd} \
             (relative {:e})",
            err / fd.norm()
        );
        // The curvature is positive definite.
        assert!(q.clone().cholesky().is_some());
    }
    // With the prior component, the density is the BGMM's predictive marginalised on the
    // state; without it (the default), the fitted components' marginals with their weights
    // renormalised.
    let with_prior = ConservativePolicy::from_bgmm_with_prior(
        &model,
        &[0, 1],
        point_mass(2),
        DMatrix::identity(2, 2) * 1e-2,
    )
    .unwrap();
    let cond = model.conditioner(&[0, 1]).unwrap();
    let predictive = model.posterior_predictive().unwrap();
    let k = model.n_components();
    assert_eq!(
        predictive.components.len(),
        k + 1,
        "a Dirichlet process model"
    );
    for x in [[0.3, 0.8], [8.0, 5.0]] {
        let x = v(&x);
        let log_px = cond.condition(x.as_slice()).unwrap().log_px();
        assert!((with_prior.state_density().log_pdf(&x) - log_px).abs() < 1e-10);
        let total: f64 = predictive.weights[..k].iter().sum();
        let fitted: f64 = (0..k)
            .map(|i| {
                let t = predictive.components[i].marginal(&[0, 1]).unwrap();
                predictive.weights[i] / total * t.log_pdf(&x).exp()
            })
            .sum();
        let got = policy.state_density().log_pdf(&x);
        assert!(
            (got - fitted.ln()).abs() < 1e-9,
            "at {x}: {got} vs {}",
            fitted.ln()
        );
    }
}

#[test]
fn far_from_the_data_the_conservative_target_is_a_fitted_component_not_the_prior_mean() {
    // Small priors, as the tasks' recipes use: narrow components, a broad heavy-tailed prior.
    let data = arc_demonstrations(400, 7);
    let model = BgmmParams::new(8)
        .kappa0(0.01)
        .nu0(data.ncols() as f64 + 2.0)
        .cov_prior(policy::bgmm::CovPrior::Isotropic(1e-3))
        .max_iter(300)
        .check()
        .unwrap()
        .fit(&data)
        .unwrap();
    let r = DMatrix::identity(2, 2) * 1e-2;
    let fitted = ConservativePolicy::from_bgmm(&model, &[0, 1], point_mass(2), r.clone()).unwrap();
    let with_prior =
        ConservativePolicy::from_bgmm_with_prior(&model, &[0, 1], point_mass(2), r).unwrap();
    let prior_mean = v(&model.mean_prior().as_slice()[..2]);
    let means: Vec<DVector<f64>> = model
        .means()
        .iter()
        .map(|m| v(&m.as_slice()[..2]))
        .collect();
    let nearest_mean = |t: &DVector<f64>| {
        means
            .iter()
            .map(|m| (m - t).norm())
            .fold(f64::INFINITY, f64::min)
    };
    // 30 data standard deviations away: the prior component's heavy tails own the density.
    let x = v(&[30.0, 20.0]);
    let (t_prior, _) = with_prior.quadratic_model(&x).unwrap();
    assert!(
        (&t_prior - &prior_mean).norm() < 1e-3,
        "with the prior component the target {t_prior} is the prior mean {prior_mean}"
    );
    let (t_fitted, _) = fitted.quadratic_model(&x).unwrap();
    let span = means
        .iter()
        .map(|m| (m - &means[0]).norm())
        .fold(0.0, f64::max);
    assert!(
        nearest_mean(&t_fitted) < 0.5 * span.max(1e-3),
        "without it the target {t_fitted} lies among the fitted means"
    );
    assert!(
        (&t_fitted - &prior_mean).norm() > 0.1 * span,
        "{t_fitted} vs the prior mean {prior_mean}"
    );
}

#[test]
fn conservative_command_points_down_the_gradient_far_from_the_data() {
    let model = arc_bgmm();
    let mut policy = ConservativePolicy::from_bgmm(
        &model,
        &[0, 1],
        point_mass(2),
        DMatrix::identity(2, 2) * 1e-2,
    )
    .unwrap();
    for x in [[50.0, 20.0], [-30.0, -60.0], [1e3, -2e3], [0.0, 4e4]] {
        let x = v(&x);
        let g = fd_gradient(policy.state_density(), &x);
        let u = policy.act(0, &x).unwrap().mean().clone();
        assert!(u.iter().all(|c| c.is_finite()), "command {u} at {x}");
        assert!(
            u.dot(&(-&g)) > 0.0,
            "command {u} does not descend at {x} (g = {g})"
        );
    }
}

#[test]
fn conservative_command_is_minus_the_gradient_for_isotropic_components() {
    // Two isotropic Student-t components: Q is a multiple of I, so -K (x - x*) ∝ -g.
    let density = StudentTMixture {
        weights: vec![0.3, 0.7],
        components: vec![
            StudentT::new(4.0, v(&[1.0, 0.0]), DMatrix::identity(2, 2) * 0.1).unwrap(),
            StudentT::new(6.0, v(&[-1.0, 0.5]), DMatrix::identity(2, 2) * 0.3).unwrap(),
        ],
    };
    let mut policy =
        ConservativePolicy::new(density, point_mass(2), DMatrix::identity(2, 2) * 1e-2).unwrap();
    let mut gen_rng = ChaCha8Rng::seed_from_u64(9);
    for _ in 0..20 {
        // About 1000 standard deviations away, in a random direction.
        let angle: f64 = gen_rng.random_range(0.0..std::f64::consts::TAU);
        let x = v(&[300.0 * angle.cos(), 300.0 * angle.sin()]);
        let g = fd_gradient(policy.state_density(), &x);
        let u = policy.act(0, &x).unwrap().mean().clone();
        let cos = u.dot(&(-&g)) / (u.norm() * g.norm());
        assert!(cos > 1.0 - 1e-9, "cos(u, -g) = {cos} at {x}");
    }
}

#[test]
fn conservative_policy_is_the_long_horizon_lqt_of_its_quadratic_model_with_an_offset() {
    // A 2-D damped system with a drift c: the conservative policy's law must be the stationary
    // LQT law for the quadratic model's Q and x* at the current state.
    let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.05, -0.02, 0.97]);
    let b = DMatrix::from_row_slice(2, 1, &[0.0, 0.05]);
    let c = v(&[0.01, -0.02]);
    let dynamics = LinearDynamics::new(a, b, Some(c)).unwrap();
    let model = arc_bgmm();
    let r = DMatrix::identity(1, 1) * 0.5;
    let mut policy =
        ConservativePolicy::from_bgmm(&model, &[0, 1], dynamics.clone(), r.clone()).unwrap();
    let x = v(&[2.0, -1.0]);
    let (target, q) = policy.quadratic_model(&x).unwrap();
    let horizon = 4000;
    let cost = TrackingCost::new(vec![q; horizon + 1], vec![target; horizon + 1], r).unwrap();
    let want = Lqt::solve(&dynamics, &cost).unwrap().policy(0, &x).unwrap();
    let got = policy.act(0, &x).unwrap();
    assert!(
        (got.mean() - want.mean()).amax() < 1e-7 * want.mean().amax().max(1.0),
        "conservative {} vs LQT {}",
        got.mean(),
        want.mean()
    );
    assert!(max_abs(&(got.precision() - want.precision())) < 1e-8 * max_abs(&want.precision()));
}

#[test]
fn conservative_riccati_solution_matches_lqr_iteration() {
    // Same P as the crate's Riccati iteration, through the policy's precision R + B'PB.
    let density = StudentTMixture {
        weights: vec![1.0],
        components: vec![
            StudentT::new(
                5.0,
                v(&[0.0, 0.0]),
                DMatrix::from_row_slice(2, 2, &[0.5, 0.1, 0.1, 0.2]),
            )
            .unwrap(),
        ],
    };
    let dynamics = double_integrator(None);
    let r = DMatrix::identity(1, 1) * 0.1;
    let mut policy = ConservativePolicy::new(density, dynamics.clone(), r.clone()).unwrap();
    let x = v(&[0.4, -0.3]);
    let (_, q) = policy.quadratic_model(&x).unwrap();
    let lqr = Lqr::solve(&dynamics, &q, &r, RiccatiIteration::default()).unwrap();
    let got = policy.act(0, &x).unwrap();
    let err = max_abs(&(got.precision() - lqr.precision()));
    assert!(
        err < 1e-9 * max_abs(lqr.precision()),
        "precision error {err:e}"
    );
    // A single component centred at the origin: x* = 0, the command is -K x.
    let want = -(lqr.gain() * &x);
    assert!(
        (got.mean() - &want).amax() < 1e-9 * want.amax(),
        "{} vs {want}",
        got.mean()
    );
}

// ---------------------------------------------------------------------------------------------
// Discounted conservative policy with a tall B (pixel-space peg-in-hole: x in R^4, u in R^3).

/// A fixed pixel-like Jacobian, 4 x 3 of rank 3.
fn pixel_jacobian() -> DMatrix<f64> {
    DMatrix::from_row_slice(
        4,
        3,
        &[1.0, 0.2, 0.0, 0.1, 0.9, 0.3, 0.8, 0.0, 0.5, 0.0, 0.7, -0.4],
    )
}

/// `x = x0 + J z + noise`: 4-D states near the 3-D subspace `x0 + range(J)` (the image of the
/// reachable configurations), `z` on a helix, the noise 0.01 across the subspace.
fn pixel_demonstrations(n: usize, seed: u64) -> DMatrix<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let j = pixel_jacobian();
    let x0 = v(&[2.0, -1.0, 0.5, 1.0]);
    let mut data = DMatrix::zeros(n, 4);
    for i in 0..n {
        let s = std::f64::consts::PI * i as f64 / (n - 1) as f64;
        let mut noise = |a: f64| rng.random_range(-a..a);
        let z = v(&[
            s.cos() + noise(0.03),
            s.sin() + noise(0.03),
            0.5 * s + noise(0.03),
        ]);
        let x = &x0 + &j * z + DVector::from_fn(4, |_, _| noise(0.01));
        data.set_row(i, &x.transpose());
    }
    data
}

/// `x_{t+1} = x_t + dt J u_t` with dt = 0.02 s.
fn pixel_dynamics() -> LinearDynamics {
    LinearDynamics::new(DMatrix::identity(4, 4), pixel_jacobian() * 0.02, None).unwrap()
}

/// The policy's mean command applied to `x <- x + B u` for `steps` steps; `-log p` at every
/// state, the last state and the last command.
fn closed_loop(
    policy: &mut ConservativePolicy,
    x0: &DVector<f64>,
    steps: usize,
) -> (Vec<f64>, DVector<f64>, DVector<f64>) {
    let mut x = x0.clone();
    let mut f = vec![neg_log_density(policy.state_density(), &x)];
    let mut u = DVector::zeros(policy.command_dim());
    for _ in 0..steps {
        let g = policy.act(0, &x).unwrap();
        u = g.mean().clone();
        assert!(
            u.iter().chain(g.precision().iter()).all(|c| c.is_finite()),
            "command {u} at {x}"
        );
        x = policy.dynamics().step(&x, &u).unwrap();
        f.push(neg_log_density(policy.state_density(), &x));
    }
    (f, x, u)
}

#[test]
fn discounted_conservative_policy_with_a_tall_b_brings_the_state_back_to_the_data() {
    let data = pixel_demonstrations(300, 21);
    let model = BgmmParams::new(6)
        .max_iter(300)
        .check()
        .unwrap()
        .fit(&data)
        .unwrap();
    let mut policy = ConservativePolicy::from_bgmm(
        &model,
        &[0, 1, 2, 3],
        pixel_dynamics(),
        DMatrix::identity(3, 3) * 1e-3,
    )
    .unwrap()
    .with_discount(0.98)
    .unwrap();
    assert_eq!(policy.discount(), 0.98);
    let density = policy.state_density().clone();
    let on_data: Vec<f64> = (0..data.nrows())
        .map(|i| neg_log_density(&density, &data.row(i).transpose()))
        .collect();
    // The least likely demonstrated state.
    let least_likely = on_data.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // The data's principal directions: three wide ones (the subspace) and a thin one (across).
    let mean = data.row_mean().transpose();
    let centred = DMatrix::from_fn(data.nrows(), 4, |i, j| data[(i, j)] - mean[j]);
    let cov = centred.tr_mul(&centred) / (data.nrows() - 1) as f64;
    let eig = cov.symmetric_eigen();
    let mut starts = vec![("on the data", data.row(17).transpose())];
    for i in 0..4 {
        let sd = eig.eigenvalues[i].sqrt();
        let dir = eig.eigenvectors.column(i).into_owned();
        for sign in [1.0, -1.0] {
            starts.push(("50 sd away", &mean + &dir * (sign * 50.0 * sd)));
        }
    }
    // The uncontrollable direction: the left null space of B (B' n = 0).
    let b = policy.dynamics().b().clone();
    let null = (&b * &b.transpose()).symmetric_eigen();
    let (imin, _) = null.eigenvalues.argmin();
    let across = null.eigenvectors.column(imin).into_owned();
    for (what, x0) in starts {
        let (f, x, u) = closed_loop(&mut policy, &x0, 400);
        for (t, w) in f.windows(2).enumerate() {
            assert!(
                w[1] <= w[0] + 1e-9 * w[0].abs().max(1.0),
                "{what} ({x0}): -log p rises at step {t}: {} -> {}",
                w[0],
                w[1]
            );
        }
        // The part of the state B cannot move stays where it was.
        assert!((across.dot(&x) - across.dot(&x0)).abs() < 1e-9 * x0.norm().max(1.0));
        let offset = across.dot(&(&x0 - &mean)).abs();
        if offset < 0.05 {
            // Within the subspace: back among the data, at rest.
            assert!(
                *f.last().unwrap() <= least_likely,
                "{what} ({x0}): -log p {} after 400 steps, the least likely demonstration's \
                 {least_likely}",
                f.last().unwrap()
            );
        } else {
            // Off the subspace along the direction B cannot move: as close as it can get.
            assert!(f.last().unwrap() < &f[0], "{what} ({x0}): no progress");
        }
        assert!(u.norm() < 1e-3, "{what} ({x0}): still moving, command {u}");
    }
}

#[test]
fn conservative_policy_with_a_tall_b_and_no_discount_says_to_use_a_discount() {
    let model = BgmmParams::new(4)
        .check()
        .unwrap()
        .fit(&pixel_demonstrations(200, 22))
        .unwrap();
    let mut policy = ConservativePolicy::from_bgmm(
        &model,
        &[0, 1, 2, 3],
        pixel_dynamics(),
        DMatrix::identity(3, 3) * 1e-3,
    )
    .unwrap();
    let x = v(&[2.0, -1.0, 0.5, 1.0]);
    let err = policy.act(0, &x).unwrap_err().to_string();
    assert!(
        err.contains("not stabilisable") && err.contains("with_discount"),
        "{err}"
    );
    let mut policy = policy.with_discount(0.99).unwrap();
    assert!(policy.act(0, &x).is_ok());
}

#[test]
fn a_discount_outside_0_1_is_a_typed_error() {
    let density = StudentTMixture {
        weights: vec![1.0],
        components: vec![StudentT::new(5.0, v(&[0.0, 0.0]), DMatrix::identity(2, 2)).unwrap()],
    };
    let policy =
        ConservativePolicy::new(density, point_mass(2), DMatrix::identity(2, 2) * 1e-2).unwrap();
    assert_eq!(policy.discount(), 1.0);
    for gamma in [0.0, -0.5, 1.0 + 1e-12, f64::NAN, f64::INFINITY] {
        let err = policy.clone().with_discount(gamma).unwrap_err();
        assert!(
            matches!(err, PolicyError::InvalidParameter { name: "gamma", .. }),
            "gamma = {gamma}: {err}"
        );
    }
    for gamma in [1e-3, 0.5, 0.98, 1.0] {
        assert_eq!(
            policy.clone().with_discount(gamma).unwrap().discount(),
            gamma
        );
    }
}

#[test]
fn set_dynamics_gives_the_policy_built_with_the_new_dynamics() {
    let model = BgmmParams::new(4)
        .check()
        .unwrap()
        .fit(&pixel_demonstrations(200, 23))
        .unwrap();
    let r = DMatrix::identity(3, 3) * 1e-3;
    let build = |dynamics: LinearDynamics| {
        ConservativePolicy::from_bgmm(&model, &[0, 1, 2, 3], dynamics, r.clone())
            .unwrap()
            .with_discount(0.98)
            .unwrap()
    };
    let mut policy = build(pixel_dynamics());
    let x = v(&[2.5, -0.5, 1.0, 1.2]);
    // B = dt J(x) re-linearised at each step (tall, doubling), an A != I with an offset
    // (doubling and the stationary feedforward), then back to a tall B.
    let mut rng = ChaCha8Rng::seed_from_u64(24);
    let perturbed =
        |rng: &mut ChaCha8Rng| pixel_jacobian().map(|j| j + rng.random_range(-0.05..0.05)) * 0.02;
    let mut a = DMatrix::identity(4, 4);
    a[(0, 1)] = 0.01;
    let coupled =
        LinearDynamics::new(a, perturbed(&mut rng), Some(v(&[0.0, 0.001, 0.0, 0.0]))).unwrap();
    for dynamics in [
        LinearDynamics::new(DMatrix::identity(4, 4), perturbed(&mut rng), None).unwrap(),
        coupled,
        LinearDynamics::new(DMatrix::identity(4, 4), perturbed(&mut rng), None).unwrap(),
    ] {
        policy.set_dynamics(dynamics.clone()).unwrap();
        assert_eq!(policy.dynamics(), &dynamics);
        let got = policy.act(0, &x).unwrap();
        let want = build(dynamics).act(0, &x).unwrap();
        assert_eq!(got.mean(), want.mean());
        assert_eq!(got.precision(), want.precision());
    }
    // Square B (u in R^4): dimension mismatch, the policy unchanged.
    let before = policy.dynamics().clone();
    let square = LinearDynamics::new(
        DMatrix::identity(4, 4),
        DMatrix::identity(4, 4) * 0.02,
        None,
    )
    .unwrap();
    let err = policy.set_dynamics(square).unwrap_err();
    assert!(
        matches!(err, PolicyError::DimensionMismatch { .. }),
        "{err}"
    );
    assert_eq!(policy.dynamics(), &before);
    let wide = LinearDynamics::new(DMatrix::identity(2, 2), DMatrix::identity(2, 3), None).unwrap();
    assert!(policy.set_dynamics(wide).is_err());
}

// ---------------------------------------------------------------------------------------------
// Fusion of imitation and conservative policies (paper Fig. 5c).

#[test]
fn product_follows_imitation_near_the_data_and_the_conservative_policy_far_away() {
    let model = arc_bgmm();
    let imitation = ImitationPolicy::new(&model, &[0, 1]).unwrap();
    // R about the inverse variance of the demonstrated commands (0.02 to 0.13): the
    // conservative policy's precision R + B'PB is then on the commands' scale.
    let conservative = ConservativePolicy::from_bgmm(
        &model,
        &[0, 1],
        point_mass(2),
        DMatrix::identity(2, 2) * 10.0,
    )
    .unwrap();
    let mut product = ProductPolicy::new(vec![
        Box::new(imitation.clone()),
        Box::new(conservative.clone()),
    ])
    .unwrap();
    assert_eq!((product.state_dim(), product.command_dim()), (2, 2));

    // Near the data: the imitation's precision dominates.
    for th in [0.5f64, 1.5, 2.5] {
        let x = v(&[th.cos(), th.sin()]);
        let (fused, each) = product.act_experts(0, &x).unwrap();
        assert_eq!(each.len(), 2);
        let imit = &each[0];
        assert!(
            (fused.mean() - imit.mean()).norm() < 0.05 * imit.mean().norm(),
            "near the data at {x}: fused {} vs imitation {}",
            fused.mean(),
            imit.mean()
        );
    }
    // Far from the data: the imitation's precision vanishes (as 1/|x|^2) and the conservative
    // policy takes over. The imitation's mean keeps extrapolating linearly (the prior
    // component's regression), so its pull on the product decays as 1/|x|: about 6 % of the
    // conservative command at 4000 data standard deviations, under 1 % beyond 40000.
    for direction in [[0.6, -0.4], [-1.0, 0.5], [0.7, 0.7]] {
        let mut deviations = Vec::new();
        for distance in [3e4, 3e5] {
            let x = v(&direction) * distance;
            let (fused, each) = product.act_experts(0, &x).unwrap();
            let (imit, cons) = (&each[0], &each[1]);
            let imit_max = imit.precision().symmetric_eigen().eigenvalues.max();
            let cons_min = cons.precision().symmetric_eigen().eigenvalues.min();
            assert!(
                imit_max < 1e-5 * cons_min,
                "precisions {imit_max} vs {cons_min} at {x}"
            );
            let deviation = (fused.mean() - cons.mean()).norm() / cons.mean().norm();
            assert!(
                deviation < 0.02,
                "far from the data at {x}: fused {} vs conservative {} (imitation {})",
                fused.mean(),
                cons.mean(),
                imit.mean()
            );
            // And Policy::act is the fused Gaussian.
            let g = product.act(0, &x).unwrap();
            assert!((g.mean() - fused.mean()).amax() < 1e-12);
            deviations.push(deviation);
        }
        assert!(
            deviations[1] < 0.2 * deviations[0],
            "the imitation's pull does not fade along {direction:?}: {deviations:?}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Typed errors.

#[test]
fn bad_dimensions_and_nan_states_are_typed_errors() {
    let model = arc_bgmm();
    let target = Gaussian::new(v(&[1.0, 0.0]), DMatrix::identity(2, 2)).unwrap();
    let mut policies: Vec<Box<dyn Policy>> = vec![
        Box::new(ImitationPolicy::new(&model, &[0, 1]).unwrap()),
        Box::new(
            GmrPolicy::new(
                &GmmParams::new(3)
                    .check()
                    .unwrap()
                    .fit(&arc_demonstrations(200, 3))
                    .unwrap(),
                &[0, 1],
            )
            .unwrap(),
        ),
        Box::new(
            optimal_control_policy(&point_mass(2), &target, 10, DMatrix::identity(2, 2)).unwrap(),
        ),
        Box::new(
            LqrPolicy::new(
                Lqr::solve(
                    &point_mass(2),
                    &DMatrix::identity(2, 2),
                    &DMatrix::identity(2, 2),
                    RiccatiIteration::default(),
                )
                .unwrap(),
                v(&[0.0, 0.0]),
            )
            .unwrap(),
        ),
        Box::new(
            ConservativePolicy::from_bgmm(&model, &[0, 1], point_mass(2), DMatrix::identity(2, 2))
                .unwrap(),
        ),
    ];
    let product = ProductPolicy::new(vec![Box::new(
        ImitationPolicy::new(&model, &[0, 1]).unwrap(),
    )])
    .unwrap();
    policies.push(Box::new(product));
    for p in &mut policies {
        match p.act(0, &v(&[1.0, 2.0, 3.0])) {
            Err(PolicyError::DimensionMismatch {
                expected: 2,
                got: 3,
                ..
            }) => {}
            other => panic!("{p:?}: wrong state length gave {other:?}"),
        }
        match p.act(0, &v(&[1.0, f64::NAN])) {
            Err(PolicyError::NonFinite { context }) => {
                assert!(context.contains("entry 1"), "{context}")
            }
            other => panic!("{p:?}: NaN state gave {other:?}"),
        }
        match p.act(0, &v(&[f64::INFINITY, 0.0])) {
            Err(PolicyError::NonFinite { .. }) => {}
            other => panic!("{p:?}: infinite state gave {other:?}"),
        }
    }
    let mut imitation = ImitationPolicy::new(&model, &[0, 1]).unwrap();
    assert!(matches!(
        imitation.act_mixture(0, &v(&[1.0])),
        Err(PolicyError::DimensionMismatch { .. })
    ));
    // Constructors.
    assert!(matches!(
        ImitationPolicy::new(&model, &[0, 1, 2, 3]),
        Err(PolicyError::InvalidParameter { .. })
    ));
    assert!(matches!(
        optimal_control_policy(&point_mass(3), &target, 10, DMatrix::identity(3, 3)),
        Err(PolicyError::DimensionMismatch {
            expected: 3,
            got: 2,
            ..
        })
    ));
    assert!(matches!(
        optimal_control_policy(&point_mass(2), &target, 10, DMatrix::identity(3, 3)),
        Err(PolicyError::DimensionMismatch { .. })
    ));
    assert!(matches!(
        optimal_control_policy(&point_mass(2), &target, 0, DMatrix::identity(2, 2)),
        Err(PolicyError::InvalidParameter {
            name: "horizon",
            ..
        })
    ));
    assert!(matches!(
        ConservativePolicy::from_bgmm(&model, &[0, 1], point_mass(3), DMatrix::identity(3, 3)),
        Err(PolicyError::DimensionMismatch { .. })
    ));
    assert!(matches!(
        ConservativePolicy::from_bgmm(&model, &[0, 1], point_mass(2), DMatrix::identity(3, 3)),
        Err(PolicyError::DimensionMismatch { .. })
    ));
    assert!(matches!(
        ConservativePolicy::from_bgmm(&model, &[0, 1], point_mass(2), -DMatrix::identity(2, 2)),
        Err(PolicyError::NotPositiveDefinite { .. })
    ));
    assert!(matches!(
        ConservativePolicy::new(
            StudentTMixture {
                weights: vec![],
                components: vec![]
            },
            point_mass(2),
            DMatrix::identity(2, 2)
        ),
        Err(PolicyError::InvalidParameter {
            name: "state_density",
            ..
        })
    ));
    let lqr = Lqr::solve(
        &point_mass(2),
        &DMatrix::identity(2, 2),
        &DMatrix::identity(2, 2),
        RiccatiIteration::default(),
    )
    .unwrap();
    assert!(matches!(
        LqrPolicy::new(lqr.clone(), v(&[0.0])),
        Err(PolicyError::DimensionMismatch { .. })
    ));
    assert!(matches!(
        LqrPolicy::new(lqr, v(&[0.0, f64::NAN])),
        Err(PolicyError::NonFinite { .. })
    ));
}

#[test]
fn zero_experts_and_mismatched_expert_dimensions_are_typed_errors() {
    match ProductPolicy::new(vec![]) {
        Err(PolicyError::InvalidParameter {
            name: "experts", ..
        }) => {}
        other => panic!("no expert gave {other:?}"),
    }
    let target = Gaussian::new(v(&[1.0, 0.0]), DMatrix::identity(2, 2)).unwrap();
    let two = || optimal_control_policy(&point_mass(2), &target, 10, DMatrix::identity(2, 2));
    // Same command dimension, different state dimension.
    // A 5-step final-cost LQT on x' = x + B u (state and command sizes from B's shape).
    let lqt_with = |b: DMatrix<f64>| {
        let (n, m) = b.shape();
        let dynamics = LinearDynamics::new(DMatrix::identity(n, n), b, None).unwrap();
        let cost = TrackingCost::final_only(
            5,
            DMatrix::identity(n, n),
            DVector::zeros(n),
            DMatrix::identity(m, m),
        )
        .unwrap();
        LqtPolicy::new(Lqt::solve(&dynamics, &cost).unwrap())
    };
    let three_state = lqt_with(DMatrix::from_row_slice(
        3,
        2,
        &[1.0, 0.0, 0.0, 1.0, 0.0, 0.0],
    ));
    match ProductPolicy::new(vec![Box::new(two().unwrap()), Box::new(three_state)]) {
        Err(PolicyError::DimensionMismatch {
            expected: 2,
            got: 3,
            context,
        }) => assert!(context.contains("state dimension of expert 1"), "{context}"),
        other => panic!("mismatched state dims gave {other:?}"),
    }
    // Same state dimension, different command dimension.
    let one_command = lqt_with(DMatrix::from_row_slice(2, 1, &[1.0, 1.0]));
    match ProductPolicy::new(vec![Box::new(two().unwrap()), Box::new(one_command)]) {
        Err(PolicyError::DimensionMismatch {
            expected: 2,
            got: 1,
            context,
        }) => assert!(
            context.contains("command dimension of expert 1"),
            "{context}"
        ),
        other => panic!("mismatched command dims gave {other:?}"),
    }
    // Gaussian and mixture fusion.
    assert!(matches!(
        fuse(&[]),
        Err(PolicyError::InvalidParameter {
            name: "experts",
            ..
        })
    ));
    assert!(matches!(
        fuse_mixtures(&[]),
        Err(PolicyError::InvalidParameter {
            name: "experts",
            ..
        })
    ));
    let g2 = Gaussian::new(v(&[0.0, 0.0]), DMatrix::identity(2, 2)).unwrap();
    let g3 = Gaussian::new(v(&[0.0; 3]), DMatrix::identity(3, 3)).unwrap();
    assert!(matches!(
        fuse(&[g2.clone(), g3.clone()]),
        Err(PolicyError::DimensionMismatch { .. })
    ));
    assert!(matches!(
        fuse_mixtures(&[GaussianMixture::single(g2), GaussianMixture::single(g3)]),
        Err(PolicyError::DimensionMismatch {
            expected: 2,
            got: 3,
            ..
        })
    ));
}

#[test]
fn every_policy_is_send() {
    fn assert_send<T: Send>() {}
    assert_send::<ImitationPolicy>();
    assert_send::<GmrPolicy>();
    assert_send::<LqtPolicy>();
    assert_send::<LqrPolicy>();
    assert_send::<ConservativePolicy>();
    assert_send::<ProductPolicy>();
    assert_send::<Box<dyn Policy>>();
    assert_send::<Box<dyn MixturePolicy>>();
}

#[test]
fn imitation_policy_reusing_its_workspace_equals_a_fresh_conditional() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for d in [2, 7] {
        let data = DMatrix::from_fn(400, 2 * d, |i, j| {
            let th = i as f64 * 0.05 + j as f64;
            th.sin() + 0.05 * rng.random_range(-1.0..1.0)
        });
        let model = BgmmParams::new(6)
            .max_iter(50)
            .check()
            .unwrap()
            .fit(&data)
            .unwrap();
        let dims: Vec<usize> = (0..d).collect();
        let mut policy = ImitationPolicy::new(&model, &dims).unwrap();
        let cond = model.conditioner(&dims).unwrap();
        for reach in [0.0, 1.0, 30.0, 1000.0] {
            for _ in 0..4 {
                let x = DVector::from_fn(d, |_, _| reach * rng.random_range(-1.0..1.0));
                let got = policy.act(0, &x).unwrap();
                let want = cond
                    .condition(x.as_slice())
                    .unwrap()
                    .moment_match()
                    .unwrap();
                assert_eq!(got.mean(), want.mean());
                assert_eq!(got.cov(), want.cov());
            }
        }
        // A failed call leaves the policy usable.
        assert!(policy.act(0, &DVector::from_element(d, f64::NAN)).is_err());
        let x = DVector::from_element(d, 0.3);
        let want = cond
            .condition(x.as_slice())
            .unwrap()
            .moment_match()
            .unwrap();
        assert_eq!(policy.act(0, &x).unwrap().mean(), want.mean());
    }
}

#[test]
fn conservative_policy_reusing_its_buffers_is_a_pure_function_of_the_state() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let d = 7;
    let data = DMatrix::from_fn(400, d, |i, j| {
        (i as f64 * 0.05 + j as f64).sin() + 0.05 * rng.random_range(-1.0..1.0)
    });
    let model = BgmmParams::new(6)
        .max_iter(50)
        .check()
        .unwrap()
        .fit(&data)
        .unwrap();
    let dims: Vec<usize> = (0..d).collect();
    let r = DMatrix::identity(d, d) * 0.1;
    for a in [
        DMatrix::identity(d, d),
        DMatrix::identity(d, d)
            + DMatrix::from_fn(d, d, |i, j| if i + 1 == j { 1e-3 } else { 0.0 }),
    ] {
        let dynamics = LinearDynamics::new(a, DMatrix::identity(d, d) * 0.001, None).unwrap();
        let mut policy = ConservativePolicy::from_bgmm(&model, &dims, dynamics, r.clone()).unwrap();
        let states: Vec<DVector<f64>> = [0.0, 1.0, 50.0]
            .iter()
            .map(|reach| DVector::from_fn(d, |_, _| reach * rng.random_range(-1.0..1.0)))
            .collect();
        let first: Vec<_> = states.iter().map(|x| policy.act(0, x).unwrap()).collect();
        assert!(policy.act(0, &DVector::from_element(d, f64::NAN)).is_err());
        let mut fresh = policy.clone();
        for (x, want) in states.iter().zip(&first).rev() {
            for got in [policy.act(0, x).unwrap(), fresh.act(0, x).unwrap()] {
                assert_eq!(got.mean(), want.mean());
                assert_eq!(got.precision_ref(), want.precision_ref());
            }
        }
    }
}
