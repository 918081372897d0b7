//! Parsing, files and controller guards (no simulator episodes).

mod common;

use lfd_tasks::{
    CalibrationModel, Combination, Controller, ExpertKind, Observation, Recipe, Task, TaskError,
    TaskModel,
};

#[test]
fn tasks_parse_and_display_round_trip() {
    for t in Task::ALL {
        assert_eq!(t.to_string().parse::<Task>().unwrap(), t);
    }
    assert_eq!("peg-in-hole".parse::<Task>().unwrap(), Task::PegInHole);
    let e = "pegs".parse::<Task>().unwrap_err();
    assert!(e.to_string().contains("unknown task `pegs`"), "{e}");
}

#[test]
fn the_task_state_is_one_definition_with_its_column_names() {
    let o = Observation {
        t_secs: 0.0,
        q_rad: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7],
        ee_pos_metres: [1.0, 2.0, 3.0],
        ee_vel_metres_per_sec: [4.0, 5.0, 6.0],
        pixels: Some([7.0, 8.0, 9.0, 10.0]),
    };
    assert_eq!(Task::Obstacle.state_of(&o).unwrap(), o.q_rad.to_vec());
    assert_eq!(
        Task::PegInHole.state_of(&o).unwrap(),
        vec![7.0, 8.0, 9.0, 10.0]
    );
    assert_eq!(
        Task::Wiping.state_of(&o).unwrap(),
        vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    );
    let no_pixels = Observation { pixels: None, ..o };
    assert_eq!(Task::PegInHole.state_of(&no_pixels), None);
    assert_eq!(Task::Wiping.state_columns()[2], "z_metres");
    assert_eq!(Task::Wiping.state_columns()[3], "vx_metres_per_sec");
    for t in Task::ALL {
        assert_eq!(t.state_columns().len(), t.state_dim(), "{t}");
        assert_eq!(t.command_columns().len(), t.command_dim(), "{t}");
        let d = t.empty_dataset(None);
        assert_eq!(d.name, t.name());
        assert_eq!(d.state_names, t.state_columns(), "{t}");
        assert_eq!(d.command_names, t.command_columns(), "{t}");
        // The simulator's demonstrators and the controller build the same state.
        let demos = common::demonstrations(t, 0);
        assert_eq!(demos.state_names, t.state_columns(), "{t}");
        assert_eq!(demos.command_names, t.command_columns(), "{t}");
    }
}

#[test]
fn combinations_parse_and_display_round_trip() {
    for s in ["im", "im+oc", "im+cs", "im+cs+oc", "oc", "gmr", "cs+im"] {
        let c: Combination = s.parse().unwrap();
        assert_eq!(c.to_string(), s);
    }
    for t in Task::ALL {
        let c = t.default_combination();
        assert_eq!(c.to_string().parse::<Combination>().unwrap(), c);
        c.check_for(t).unwrap();
    }
    let e = "im+xx".parse::<Combination>().unwrap_err();
    assert!(e.to_string().contains("unknown expert `xx`"), "{e}");
    let e = "im+im".parse::<Combination>().unwrap_err();
    assert!(e.to_string().contains("named twice"), "{e}");
    assert!("".parse::<Combination>().is_err());
    let e = "im+oc"
        .parse::<Combination>()
        .unwrap()
        .check_for(Task::Obstacle)
        .unwrap_err();
    assert!(e.to_string().contains("not available for obstacle"), "{e}");
}

fn peg_models() -> (TaskModel, CalibrationModel) {
    let (m, c) = common::trained(Task::PegInHole, 0, &Recipe::default_for(Task::PegInHole));
    (m, c.unwrap())
}

#[test]
fn models_round_trip_through_files_and_bad_files_name_the_file() {
    let (model, calibration) = peg_models();
    let dir = std::env::temp_dir().join(format!("lfd-tasks-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("peg.lfd");
    model.save(&path).unwrap();
    let back = TaskModel::load(&path).unwrap();
    assert_eq!(back.to_bytes().unwrap(), model.to_bytes().unwrap());
    let cpath = dir.join("cal.lfd");
    calibration.save(&cpath).unwrap();
    let cback = CalibrationModel::load(&cpath).unwrap();
    assert_eq!(cback.to_bytes().unwrap(), calibration.to_bytes().unwrap());

    // Wrong kind: a calibration is not a task model.
    let e = TaskModel::load(&cpath).unwrap_err();
    assert!(e.to_string().contains("cal.lfd"), "{e}");
    assert!(
        matches!(e, TaskError::File(lfd_data::DataError::WrongFormat { .. })),
        "{e:?}"
    );
    // Truncated.
    let bytes = model.to_bytes().unwrap();
    let cut = dir.join("cut.lfd");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = TaskModel::load(&cut).unwrap_err();
    assert!(e.to_string().contains("cut.lfd"), "{e}");
    // Corrupt: one flipped byte in the payload.
    let mut bad = bytes.clone();
    let i = bad.len() - 10;
    bad[i] ^= 0x55;
    let e = TaskModel::from_bytes(&bad, "flipped.lfd").unwrap_err();
    assert!(e.to_string().contains("flipped.lfd"), "{e}");
    // Missing.
    let e = TaskModel::load(&dir.join("none.lfd")).unwrap_err();
    assert!(e.to_string().contains("none.lfd"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn obs(pixels: Option<[f64; 4]>) -> Observation {
    Observation {
        t_secs: 0.0,
        q_rad: [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8],
        ee_pos_metres: [0.5, 0.0, 0.2],
        ee_vel_metres_per_sec: [0.0; 3],
        pixels,
    }
}

#[test]
fn controller_errors_on_missing_pixels_and_non_finite_states_and_never_returns_nan() {
    let (model, calibration) = peg_models();
    let e = Controller::new(&model, None, &Task::PegInHole.default_combination()).unwrap_err();
    assert!(e.to_string().contains("calibration"), "{e}");
    let combo: Combination = "im+cs+oc".parse().unwrap();
    let mut c = Controller::new(&model, Some(&calibration), &combo).unwrap();
    assert!(c.step(&obs(None)).is_err());
    assert!(c.step(&obs(Some([f64::NAN, 0.0, 0.0, 0.0]))).is_err());
    let mut o = obs(Some([1.0, 2.0, 3.0, 4.0]));
    o.ee_pos_metres[1] = f64::INFINITY;
    assert!(c.step(&o).is_err());
    assert!(c.set_combination(&"gmr".parse().unwrap()).is_err());
    assert!(
        c.set_precision_scale(ExpertKind::Conservative, 0.0)
            .is_err()
    );
    // Near, far and absurd states: a finite answer or an error, never NaN.
    for scale in [0.0, 1.0, 10.0, 100.0, 1e4, 1e8] {
        for combo in ["im", "im+oc", "im+cs", "im+cs+oc", "oc"] {
            c.set_combination(&combo.parse().unwrap()).unwrap();
            let p = [scale, -0.5 * scale, 0.3 * scale, scale];
            if let Ok(s) = c.step(&obs(Some(p))) {
                assert!(
                    s.fused.mean().iter().all(|v| v.is_finite()),
                    "{combo} at {scale}"
                );
                assert_eq!(s.experts.len(), combo.split('+').count());
            }
        }
    }
    // The other tasks: wrong-task experts are refused.
    let (om, _) = common::trained(Task::Obstacle, 0, &Recipe::default_for(Task::Obstacle));
    assert!(Controller::new(&om, None, &"im+oc".parse().unwrap()).is_err());
    let mut oc = Controller::new(&om, None, &"im+cs".parse().unwrap()).unwrap();
    let mut o = obs(None);
    let s = oc.step(&o).unwrap();
    assert_eq!(s.fused.dim(), 7);
    o.q_rad[3] = f64::NAN;
    assert!(oc.step(&o).is_err());
}

#[test]
fn a_controller_joining_an_episode_goes_on_with_the_episodes_time() {
    // The OC expert's law depends on the steps left to its horizon: a server restarted in the
    // middle of an episode must go on at the episode's time, not start its horizon again.
    let (model, calibration) = peg_models();
    let combo: Combination = "oc".parse().unwrap();
    let new = || Controller::new(&model, Some(&calibration), &combo).unwrap();
    let at = |t_secs: f64| Observation {
        t_secs,
        ..obs(Some([180.0, 140.0, 200.0, 150.0]))
    };
    let mid = (model.horizon_steps / 2) as f64 * model.dt_secs;
    let mut from_start = new();
    let first = from_start.step(&at(0.0)).unwrap();
    let later = from_start.step(&at(mid)).unwrap();
    let gap = (first.fused.mean() - later.fused.mean()).norm();
    assert!(gap > 1e-6, "the OC command depends on the time ({gap})");

    let mut joined = new();
    joined.join_episode();
    let s = joined.step(&at(mid)).unwrap();
    assert_eq!(s.fused.mean(), later.fused.mean());
    assert_eq!(s.fused.precision(), later.fused.precision());

    // After reset, the first step is the episode's start, whatever its time.
    let mut reset = new();
    reset.reset();
    let s = reset.step(&at(mid)).unwrap();
    assert_eq!(s.fused.mean(), first.fused.mean());
}

/// A cached model is what training would make today only with the same recipe (fit seed
/// included) and model code version: what `lfd run` checks before it reuses a model.
#[test]
fn a_model_is_made_with_its_recipe_and_code_version_only() {
    let task = Task::Obstacle;
    let recipe = Recipe::default_for(task);
    let (model, _) = common::trained(task, 0, &recipe);
    assert_eq!(model.code_version, lfd_tasks::MODEL_CODE_VERSION);
    model.made_with(&recipe).unwrap();
    model.made_with(&recipe.clone().with_seed(1)).unwrap();
    let e = model.made_with(&recipe.clone().with_seed(2)).unwrap_err();
    assert!(e.contains("another recipe"), "{e}");
    let mut other = recipe.clone();
    other.imitation.command_prior_scale = 1.0;
    assert_ne!(other.fingerprint(), recipe.fingerprint());
    assert!(model.made_with(&other).is_err());
    let mut old = model.clone();
    old.code_version = 0;
    let e = old.made_with(&recipe).unwrap_err();
    assert!(e.contains("model code version 0"), "{e}");
    // The fingerprint is stable for equal recipes.
    assert_eq!(
        recipe.fingerprint(),
        Recipe::default_for(task).fingerprint()
    );
}
