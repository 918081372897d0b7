//! The evaluation's verdict and the simulator service's agree on recorded episodes.
//!
//! Each episode runs in `robot_sim` directly (no services), one control tick at a time, judged
//! while it runs by the simulator service's judge (`lfd_sim::episode::Judge`, what `lfd-sim`
//! publishes on `sim/episode`), and recorded tick by tick as an evaluator receives it (the
//! robot state and the scene truth of each tick, through their serialised form). The recording
//! is then judged afterwards from `lfd_tasks::outcome` alone (what `lfd eval` links, without
//! the simulator): both verdicts must be the same, and every task has a success and a failure
//! among its episodes.

use lfd_msg::sim::OutcomeClass;
use lfd_sim::episode::{Judge, Verdict};
use lfd_tasks::outcome::{
    ObstacleCriteria, PegInHoleCriteria, PegInHoleState, VerdictClass, WIPING_CRITERIA,
    WipingSample, obstacle_verdict,
};
use robot_sim::demos::SAMPLE_PERIOD_SECS;
use robot_sim::experts::TaskExpert;
use robot_sim::outcome::{GraspPose, ObstacleMonitor, ObstacleState};
use robot_sim::panda::{Command, PandaSim, RobotState, SceneTruth};
use robot_sim::scenes::Scene;

/// Who drives an episode.
#[derive(Debug, Clone, Copy)]
enum Driver {
    /// The scripted expert of the scene.
    Expert,
    /// Nothing: the arm holds its start posture (wiping: no force, it floats).
    Idle,
}

/// One tick as an evaluator receives it (serialised and parsed back, as over the bus).
#[derive(Debug, Clone)]
struct Tick {
    episode_secs: f64,
    robot: RobotState,
    truth: SceneTruth,
    peg: Option<PegInHoleState>,
}

fn received(sim: &PandaSim, start_secs: f64) -> Tick {
    let robot: RobotState =
        serde_json::from_str(&serde_json::to_string(&sim.robot_state()).unwrap()).unwrap();
    let truth: SceneTruth =
        serde_json::from_str(&serde_json::to_string(&sim.scene_truth()).unwrap()).unwrap();
    let peg: Option<PegInHoleState> = sim
        .peg_in_hole_state()
        .map(|p| serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap());
    Tick {
        episode_secs: robot.time_secs - start_secs,
        robot,
        truth,
        peg,
    }
}

/// Runs one episode of `scene` from the start of `seed`, judged by the simulator's judge with
/// `time_limit_secs`: its verdict and the recorded ticks (the start's first).
fn run(scene: Scene, seed: u64, driver: Driver, time_limit_secs: f64) -> (Verdict, Vec<Tick>) {
    let mut sim = PandaSim::new(scene, 0).unwrap();
    sim.reset(seed, None).unwrap();
    let start_secs = sim.robot_state().time_secs;
    let mut ticks = vec![received(&sim, start_secs)];
    let mut expert = match driver {
        Driver::Expert => {
            Some(TaskExpert::plan(scene, seed, &ticks[0].robot, &ticks[0].truth).unwrap())
        }
        Driver::Idle => None,
    };
    let mut judge = Judge::new(&sim, time_limit_secs).expect("a task scene");
    let max_ticks = (time_limit_secs / SAMPLE_PERIOD_SECS).ceil() as usize + 10;
    for k in 0..max_ticks {
        let last = ticks.last().unwrap();
        let command = match &mut expert {
            Some(e) => e.command(k as f64 * SAMPLE_PERIOD_SECS, &last.robot, &last.truth),
            None if scene == Scene::Wiping => Command::CartesianForce {
                force_newtons: [0.0; 3],
            },
            None => Command::Hold,
        };
        sim.command(command).unwrap();
        sim.step(SAMPLE_PERIOD_SECS).unwrap();
        let tick = received(&sim, start_secs);
        let episode_secs = tick.episode_secs;
        ticks.push(tick);
        if let Some(v) = judge.update(&sim, episode_secs, time_limit_secs) {
            return (v, ticks);
        }
    }
    panic!("{scene:?} seed {seed}: undecided after {max_ticks} ticks of {time_limit_secs} s");
}

/// The evaluation's verdict of a recorded episode, from `lfd_tasks::outcome` and the recording
/// alone.
fn judged_from_recording(
    scene: Scene,
    ticks: &[Tick],
    time_limit_secs: f64,
) -> Option<lfd_tasks::outcome::Verdict> {
    match scene {
        Scene::PegInHole => {
            let criteria = PegInHoleCriteria {
                timeout_secs: time_limit_secs,
                ..PegInHoleCriteria::default()
            };
            let states: Vec<PegInHoleState> = ticks.iter().map(|t| t.peg.unwrap()).collect();
            lfd_tasks::outcome::peg::judge_trace(criteria, &states)
        }
        Scene::Wiping => {
            // What `lfd eval wiping` records of each tick: the tip and the board's force.
            let samples: Vec<WipingSample> = ticks[1..]
                .iter()
                .map(|t| WipingSample {
                    episode_secs: t.episode_secs,
                    tip_metres: t.robot.ee_pos_metres,
                    normal_force_newtons: t.truth.board_normal_force_newtons.unwrap_or(0.0),
                })
                .collect();
            lfd_tasks::outcome::wiping::judge_trace(WIPING_CRITERIA, time_limit_secs, &samples)
        }
        Scene::ObstacleNavigation => {
            let criteria = ObstacleCriteria {
                timeout_secs: time_limit_secs,
                ..ObstacleCriteria::default()
            };
            let state = |t: &Tick| ObstacleState::from_state(&t.robot, &t.truth);
            let mut m = ObstacleMonitor::new(criteria, GraspPose::default(), &state(&ticks[0]));
            ticks[1..].iter().find_map(|t| {
                obstacle_verdict(m.update(&state(t)), time_limit_secs, || "collision".into())
            })
        }
        Scene::Smoke => None,
    }
}

fn class_of(c: VerdictClass) -> OutcomeClass {
    match c {
        VerdictClass::Success => OutcomeClass::Success,
        VerdictClass::SuccessTouch => OutcomeClass::SuccessTouch,
        VerdictClass::Failure => OutcomeClass::Failure,
        VerdictClass::Timeout => OutcomeClass::Timeout,
    }
}

fn is_success(c: OutcomeClass) -> bool {
    matches!(c, OutcomeClass::Success | OutcomeClass::SuccessTouch)
}

/// Runs the episodes, checks that both verdicts agree on each and returns the simulator's
/// classes.
fn agree(scene: Scene, episodes: &[(u64, Driver, f64)]) -> Vec<OutcomeClass> {
    episodes
        .iter()
        .map(|&(seed, driver, limit)| {
            let (sim, ticks) = run(scene, seed, driver, limit);
            let eval = judged_from_recording(scene, &ticks, limit).unwrap_or_else(|| {
                panic!("{scene:?} seed {seed} {driver:?}: the recording is undecided ({sim:?})")
            });
            println!(
                "{scene:?} seed {seed} {driver:?}: simulator {:?} ({}), evaluation {:?} ({}), \
                 {} ticks",
                sim.class,
                sim.reason,
                eval.class,
                eval.reason,
                ticks.len() - 1
            );
            assert_eq!(
                class_of(eval.class),
                sim.class,
                "{scene:?} seed {seed} {driver:?}: simulator `{}`, evaluation `{}`",
                sim.reason,
                eval.reason
            );
            if sim.class != OutcomeClass::Failure || scene != Scene::ObstacleNavigation {
                // (An obstacle collision's reason names the geoms from the model.)
                assert_eq!(eval.reason, sim.reason, "{scene:?} seed {seed} {driver:?}");
            }
            sim.class
        })
        .collect()
}

fn both_outcomes(scene: Scene, classes: &[OutcomeClass]) {
    assert!(
        classes.iter().any(|c| is_success(*c)),
        "{scene:?}: no success among {classes:?}"
    );
    assert!(
        classes.iter().any(|c| !is_success(*c)),
        "{scene:?}: no failure among {classes:?}"
    );
}

#[test]
fn peg_in_hole_verdicts_agree() {
    let classes = agree(
        Scene::PegInHole,
        &[
            (1, Driver::Expert, 10.0),
            (2, Driver::Expert, 10.0),
            (1, Driver::Idle, 1.0),
        ],
    );
    both_outcomes(Scene::PegInHole, &classes);
    assert_eq!(classes[2], OutcomeClass::Timeout);
}

#[test]
fn wiping_verdicts_agree() {
    // The expert from a recovery start presses on the circle to the end of its plan; idle, the
    // tip floats above the board.
    let mut sim = PandaSim::new(Scene::Wiping, 0).unwrap();
    sim.reset(5, None).unwrap();
    let plan = TaskExpert::plan(Scene::Wiping, 5, &sim.robot_state(), &sim.scene_truth())
        .unwrap()
        .duration_secs();
    let limit = (plan / SAMPLE_PERIOD_SECS).floor() * SAMPLE_PERIOD_SECS;
    let classes = agree(
        Scene::Wiping,
        &[(5, Driver::Expert, limit), (5, Driver::Idle, 3.0)],
    );
    assert_eq!(classes, [OutcomeClass::Success, OutcomeClass::Failure]);
}

#[test]
fn obstacle_verdicts_agree() {
    let classes = agree(
        Scene::ObstacleNavigation,
        &[(1, Driver::Expert, 30.0), (1, Driver::Idle, 1.0)],
    );
    both_outcomes(Scene::ObstacleNavigation, &classes);
    assert_eq!(classes[1], OutcomeClass::Timeout);
}
