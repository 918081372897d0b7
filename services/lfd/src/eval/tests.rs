//! Unit tests of `lfd eval`'s arguments and arithmetic: the Wilson intervals, the time-left estimate, the receptacle targets, the policy lists.

use super::*;

#[test]
fn wilson_matches_reference_values() {
    // Reference: Wilson (1927) score interval, z = 1.96 (e.g. statsmodels
    // proportion_confint(method="wilson")).
    let (lo, hi) = wilson(8, 10);
    assert!(
        (lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3,
        "{lo} {hi}"
    );
    let (lo, hi) = wilson(0, 10);
    assert!(lo.abs() < 1e-12 && (hi - 0.2775).abs() < 1e-3, "{lo} {hi}");
    let (lo, hi) = wilson(30, 30);
    assert!(
        (lo - 0.8865).abs() < 1e-3 && (hi - 1.0).abs() < 1e-12,
        "{lo} {hi}"
    );
    assert_eq!(wilson(0, 0), (0.0, 1.0));
}

#[test]
fn progress_estimates_the_time_left_per_experiment() {
    let mut p = Progress::new(&[(Experiment::PegInHole, 4), (Experiment::Obstacle, 10)]);
    // Before any trial: the priors.
    let prior = 4.0 * Experiment::PegInHole.prior_trial_secs()
        + 10.0 * Experiment::Obstacle.prior_trial_secs();
    assert!((p.secs_left() - prior).abs() < 1e-9);
    assert!(
        p.label().starts_with("[--------------------] 0/14 trials"),
        "{}",
        p.label()
    );
    p.done(Experiment::PegInHole, Duration::from_secs(10));
    p.done(Experiment::PegInHole, Duration::from_secs(20));
    // Peg-in-hole at its measured 15 s per trial, obstacle still at its prior.
    let left = 2.0 * 15.0 + 10.0 * Experiment::Obstacle.prior_trial_secs();
    assert!((p.secs_left() - left).abs() < 1e-9, "{}", p.secs_left());
    assert_eq!(p.counts(), (2, 14));
    assert!(
        p.label()
            .starts_with("[##------------------] 2/14 trials, about "),
        "{}",
        p.label()
    );
}

#[test]
fn receptacle_targets_are_3_to_6_cm_away_and_seeded() {
    for seed in 0..200 {
        let t = receptacle_target(seed);
        let d = ((t[0] - CARRIER_START_METRES[0]).powi(2)
            + (t[1] - CARRIER_START_METRES[1]).powi(2))
        .sqrt();
        assert!(
            (0.03 - 1e-12..=0.06 + 1e-12).contains(&d),
            "seed {seed}: {d}"
        );
        assert_eq!(t, receptacle_target(seed));
    }
    assert_ne!(receptacle_target(1), receptacle_target(2));
}

#[test]
fn policies_are_checked_for_the_task() {
    let peg = lfd_tasks::Task::PegInHole;
    let ok = parse_policies(&["im".into(), "im+cs+oc".into()], peg).unwrap();
    assert_eq!(ok.len(), 2);
    let e = parse_policies(&["im+gmr".into()], peg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("im+gmr"), "{e}");
    let obstacle = lfd_tasks::Task::Obstacle;
    assert!(parse_policies(&["gmr".into(), "im+cs".into()], obstacle).is_ok());
    let e = parse_policies(&["im+oc".into()], obstacle)
        .unwrap_err()
        .to_string();
    assert!(e.contains("im+oc"), "{e}");
    let e = parse_policies(&["im".into(), "im".into()], peg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("twice"), "{e}");
}
