//! Each figure's claim as numbers on the figure's own setup (the compute modules, not the
//! PNGs), for several seeds so that a claim does not hold by luck of one draw.

use lfd_didactic::{fig1, fig2, fig3, fig4, fig5};

const SEEDS: [u64; 3] = [7, 11, 23];

/// Fig. 1. The Student-t conditional scale grows with the Mahalanobis distance (factor
/// `(ν + δ)/(ν + d_x)`, eq. mtd_condition_scale), and far away the Dirichlet process' prior
/// component (3 degrees of freedom) takes over: at 1 position unit from every demonstration
/// the entropy must exceed the one at the data by 2 nats (each standard deviation of the 2-D
/// command e = 2.7 times larger). GMR has no such term: far away its entropy is that of its
/// nearest component, so it stays within its range on the data and within 1 nat of its median
/// there (overconfident where it has seen nothing).
#[test]
fn fig1_bayesian_entropy_grows_away_from_the_data_and_gmr_does_not() {
    for seed in SEEDS {
        let n = fig1::compute(&fig1::Fig1Config::with_seed(seed))
            .unwrap()
            .numbers;
        assert!(n.n_far >= 100, "seed {seed}: only {} far points", n.n_far);
        assert!(
            n.bgmm_entropy_far - n.bgmm_entropy_data > 2.0,
            "seed {seed}: BGMM entropy far {} vs data {}",
            n.bgmm_entropy_far,
            n.bgmm_entropy_data
        );
        assert!(
            n.gmr_entropy_far <= n.gmr_entropy_data_max,
            "seed {seed}: GMR entropy far {} above its largest at the data {}",
            n.gmr_entropy_far,
            n.gmr_entropy_data_max
        );
        assert!(
            n.gmr_entropy_far - n.gmr_entropy_data < 1.0,
            "seed {seed}: GMR entropy far {} vs data {}",
            n.gmr_entropy_far,
            n.gmr_entropy_data
        );
    }
}

/// Fig. 2. Sampling the bimodal conditional commits each reproduction to one side: at least
/// 90 % of 20 (18) must pass without touching the obstacle and end within 0.3 of the goal
/// (the demonstrations' start jitter is 0.08, their closest pass 0.5 from the disc), using
/// both sides. The moment-matched policy averages the two modes on the demonstrations' axis of
/// symmetry and must go at least half a radius (0.25) into the disc.
#[test]
fn fig2_sampled_reproductions_pass_and_the_moment_matched_one_collides() {
    for seed in SEEDS {
        let f = fig2::compute(&fig2::Fig2Config::with_seed(seed)).unwrap();
        let n = &f.numbers;
        assert_eq!(n.sampled, 20);
        assert!(
            n.sampled_succeeded * 10 >= n.sampled * 9,
            "seed {seed}: {} of {} succeeded",
            n.sampled_succeeded,
            n.sampled
        );
        assert!(
            n.sampled_above >= 3 && n.sampled - n.sampled_above >= 3,
            "seed {seed}: {} of {} above: one side only",
            n.sampled_above,
            n.sampled
        );
        assert!(
            n.moment_matched_penetration > 0.25,
            "seed {seed}: moment-matched clearance {}",
            n.moment_matched_clearance
        );
    }
}

/// Fig. 3. At 3 position units beyond the largest demonstrated |x|: the Dirichlet process
/// reverts to its prior predictive, whose scale is set by the prior, not by the command noise:
/// its standard deviation must be more than 5 times the one at the data. With the Dirichlet
/// distribution the edge cluster's Student-t scale grows as sqrt((ν + δ)/(ν + 1)): more than
/// 1.5 times. The GMM's is its nearest component's constant one: at most 1.25 times (the
/// moment match at the data adds the spread between overlapping components, not less).
#[test]
fn fig3_bayesian_std_grows_far_from_the_data_and_the_gmm_std_does_not() {
    for seed in SEEDS {
        let n = fig3::compute(&fig3::Fig3Config::with_seed(seed))
            .unwrap()
            .numbers;
        let (dp, dd, gmm) = (
            n.dirichlet_process.ratio(),
            n.dirichlet_distribution.ratio(),
            n.gmm.ratio(),
        );
        assert!(dp > 5.0, "seed {seed}: Dirichlet process far/data {dp}");
        assert!(
            dd > 1.5,
            "seed {seed}: Dirichlet distribution far/data {dd}"
        );
        assert!(gmm < 1.25, "seed {seed}: GMM far/data {gmm}");
        // Far away the Dirichlet-process mean is the prior mean (to 0.05 /s).
        assert!(
            (n.dp_mean_far - n.prior_mean_u).abs() < 0.05,
            "seed {seed}: DP mean far {} vs prior {}",
            n.dp_mean_far,
            n.prior_mean_u
        );
    }
}

/// Fig. 4. The LQT's precision `R + B' P_{t+1} B` never decreases along the horizon and ends
/// above twice its start (at `t = T - 1` it is `R + dt² Σ*⁻¹`: 2 x 6.25 added to a trace of
/// about 10). The product ends within 0.1 of the target (5 target standard deviations) from 8
/// starts 2.2 away, most of them far from the demonstrations.
#[test]
fn fig4_product_reaches_the_target_and_lqt_precision_grows() {
    for seed in SEEDS {
        let n = fig4::compute(&fig4::Fig4Config::with_seed(seed))
            .unwrap()
            .numbers;
        assert!(n.lqt_precision_monotone, "seed {seed}");
        assert!(
            n.lqt_precision_last > 2.0 * n.lqt_precision_first,
            "seed {seed}: {} -> {}",
            n.lqt_precision_first,
            n.lqt_precision_last
        );
        assert_eq!(n.n_starts, 8);
        assert!(
            n.product_end_distance_max < 0.1,
            "seed {seed}: product ends {} from the target",
            n.product_end_distance_max
        );
    }
}

/// Fig. 4 (c), the caption's claim: the product is a time-dependent policy that "applies, at
/// the beginning, the imitation policy in zones of high certainty, and is lightly converging
/// outside; at the end it becomes more strongly converging all over the states". Measured as
/// the imitation's share `tr Λ_imitation / tr Λ_product` of the fused precision: over the
/// demonstrated states at `t = 0` it must exceed 0.9 (the product is the imitation there); at
/// the grid points 1 unit or more from every demonstration it must be at least 0.3 lower (the
/// LQT has a real say); and from `t = 0` to `t = T - 1` it must fall, by 0.1 or more far from
/// the data (the LQT precision doubles while the imitation's stays put).
#[test]
fn fig4_product_follows_imitation_where_certain_and_the_lqt_elsewhere_and_at_the_end() {
    for seed in SEEDS {
        let n = fig4::compute(&fig4::Fig4Config::with_seed(seed))
            .unwrap()
            .numbers;
        assert!(n.n_far >= 50, "seed {seed}: only {} far points", n.n_far);
        assert!(
            n.imitation_share_data_first > 0.9,
            "seed {seed}: imitation share at the data {}",
            n.imitation_share_data_first
        );
        assert!(
            n.imitation_share_far_first < n.imitation_share_data_first - 0.3,
            "seed {seed}: share far {} vs data {}",
            n.imitation_share_far_first,
            n.imitation_share_data_first
        );
        assert!(
            n.imitation_share_far_last < n.imitation_share_far_first - 0.1,
            "seed {seed}: share far t = 0 {} vs t = T - 1 {}",
            n.imitation_share_far_first,
            n.imitation_share_far_last
        );
        assert!(
            n.imitation_share_data_last < n.imitation_share_data_first,
            "seed {seed}: share at the data t = 0 {} vs t = T - 1 {}",
            n.imitation_share_data_first,
            n.imitation_share_data_last
        );
    }
}

/// Fig. 5. From 8 starts 0.7 inside or 0.8 outside the unit cycle, after 300 steps (3.75
/// demonstrated turns): every product rollout ends within 0.25 (a quarter of the radius) of the
/// cycle and turns at least 3 times (80 % of the demonstrated pace); no imitation-only rollout
/// ends within 0.25 (it circles at its perturbed radius, with nothing to bring it back); the
/// conservative policy alone comes back but turns less than half a turn.
#[test]
fn fig5_product_returns_to_the_cycle_and_imitation_alone_does_not() {
    for seed in SEEDS {
        let f = fig5::compute(&fig5::Fig5Config::with_seed(seed)).unwrap();
        let n = &f.numbers;
        assert_eq!(f.config.tolerance, 0.25);
        assert_eq!(n.n_starts, 8);
        assert_eq!(n.product.on_cycle, 8, "seed {seed}: {:?}", n.product);
        assert!(n.product.turns_mean > 3.0, "seed {seed}: {:?}", n.product);
        assert_eq!(n.imitation.on_cycle, 0, "seed {seed}: {:?}", n.imitation);
        assert_eq!(
            n.conservative.on_cycle, 8,
            "seed {seed}: {:?}",
            n.conservative
        );
        assert!(
            n.conservative.turns_mean.abs() < 0.5,
            "seed {seed}: {:?}",
            n.conservative
        );
    }
}
