//! Demonstrators: dataset shapes, success of every demonstration, determinism.

use robot_sim::demos::{self, Dataset, DemoSummary, PixelSource, SAMPLE_PERIOD_SECS};
use robot_sim::panda::ee_pose;
use robot_sim::scenes::GRASP_TARGET_METRES;

fn check_shape(d: &Dataset, n_demos: usize, dx: usize, du: usize) {
    assert_eq!(d.demos.len(), n_demos);
    assert_eq!(d.state_names.len(), dx);
    assert_eq!(d.command_names.len(), du);
    assert_eq!(d.sample_period_secs, SAMPLE_PERIOD_SECS);
    for demo in &d.demos {
        assert_eq!(demo.x.len(), demo.t_secs.len());
        assert_eq!(demo.u.len(), demo.t_secs.len());
        assert!(
            demo.x
                .iter()
                .all(|r| r.len() == dx && r.iter().all(|v| v.is_finite()))
        );
        assert!(
            demo.u
                .iter()
                .all(|r| r.len() == du && r.iter().all(|v| v.is_finite()))
        );
    }
    let rows = d.to_rows();
    assert_eq!(
        rows.len(),
        d.demos.iter().map(|m| m.t_secs.len()).sum::<usize>()
    );
    assert!(rows.iter().all(|r| r.len() == dx + du));
}

fn report(name: &str, d: &Dataset, s: &[DemoSummary]) {
    println!(
        "{name}: {} demos, {:.1} s",
        d.demos.len(),
        d.total_duration_secs()
    );
    for (i, x) in s.iter().enumerate() {
        println!(
            "  {i}: seed {} attempts {} {}",
            x.seed, x.attempts, x.detail
        );
    }
}

#[test]
fn peg_in_hole_demonstrations_insert_with_the_paper_sizes() {
    let (d, s) = demos::peg::demonstrations(1).unwrap();
    report("peg", &d, &s);
    check_shape(&d, 19, 4, 3);
    assert_eq!(d.pixel_source, Some(PixelSource::ProjectedGroundTruth));
    for demo in &d.demos {
        assert!(
            (demo.duration_secs() - 3.5).abs() <= 0.32,
            "{}",
            demo.duration_secs()
        );
        // The peg ends below the rim in both images.
        let last = demo.x.last().unwrap();
        assert!(last[1] > 0.0 && last[3] > 0.0, "{last:?}");
    }
    assert!((d.total_duration_secs() - 19.0 * 3.5).abs() < 0.1 * 19.0 * 3.5);
    assert!(
        s.iter().map(|x| x.attempts).sum::<usize>() <= 19 + 3,
        "{s:?}"
    );
    let (again, _) = demos::peg::demonstrations_n(1, 2).unwrap();
    assert_eq!(again.demos[..], d.demos[..2]);
}

#[test]
fn obstacle_demonstrations_reach_the_target_without_collision() {
    let (d, s) = demos::obstacle::demonstrations(1).unwrap();
    report("obstacle", &d, &s);
    check_shape(&d, 13, 7, 7);
    assert!(
        (d.total_duration_secs() - 115.0).abs() < 10.0,
        "{}",
        d.total_duration_secs()
    );
    for (i, demo) in d.demos.iter().enumerate() {
        let first = demo.x.first().unwrap();
        let start_tip = ee_pose(&first[..].try_into().unwrap()).translation.vector;
        let q_last = demo.x.last().unwrap();
        let tip = ee_pose(&q_last[..].try_into().unwrap()).translation.vector;
        let target = nalgebra::Vector3::from(GRASP_TARGET_METRES);
        assert!((tip - target).norm() < 0.015, "demo {i}: {tip:?}");
        if i < 8 {
            assert!(
                start_tip.y > 0.2,
                "far start on the other side: {start_tip:?}"
            );
        } else {
            assert!(
                (start_tip - target).norm() < 0.25,
                "local start: {start_tip:?}"
            );
        }
    }
    assert!(
        s.iter().map(|x| x.attempts).sum::<usize>() <= 13 + 4,
        "{s:?}"
    );
    let (again, _) = demos::obstacle::demonstrations_n(1, 1, 1).unwrap();
    assert_eq!(again.demos[0], d.demos[0]);
    assert_eq!(again.demos[1], d.demos[8]);
}

#[test]
fn wiping_demonstrations_press_on_the_board() {
    let (d, s) = demos::wiping::demonstrations(1).unwrap();
    report("wiping", &d, &s);
    check_shape(&d, 8, 6, 3);
    assert!(
        (d.total_duration_secs() - 68.0).abs() < 7.0,
        "{}",
        d.total_duration_secs()
    );
    for demo in &d.demos {
        // Ends on the board's surface, pushing down.
        let last = demo.x.last().unwrap();
        assert!((last[2] - robot_sim::scenes::BOARD_SURFACE_Z_METRES).abs() < 0.005);
        assert!(demo.u.last().unwrap()[2] < -7.0);
    }
    assert!(
        s.iter().map(|x| x.attempts).sum::<usize>() <= 8 + 2,
        "{s:?}"
    );
    let (again, _) = demos::wiping::demonstrations_n(1, 1).unwrap();
    assert_eq!(again.demos[..], d.demos[..2]);
}

#[test]
fn pixel_jacobian_motion_is_ten_seconds_in_view() {
    let d = demos::peg::jacobian_motion(5).unwrap();
    check_shape(&d, 1, 7, 3);
    assert!((d.total_duration_secs() - 10.0).abs() < 1e-9);
    let demo = &d.demos[0];
    let (lo, hi) = demo.x.iter().fold((f64::MAX, f64::MIN), |(lo, hi), r| {
        (lo.min(r[0]), hi.max(r[0]))
    });
    assert!(hi - lo > 0.01, "the tip moves ({lo}..{hi})");
    for r in &demo.x {
        assert!(
            r[3..]
                .chunks(2)
                .all(|p| (0.0..320.0).contains(&p[0]) && (0.0..240.0).contains(&p[1]))
        );
    }
    assert_eq!(demos::peg::jacobian_motion(5).unwrap(), d);
}
