//! Episode starts for evaluation and service episodes, deterministic in a seed.
//!
//! [`start_posture`] gives the arm's start for a scene:
//!
//! - peg-in-hole: [`PostureSampler::peg_in_hole`] (the peg tip and the tube's top visible in
//!   `cam1` and `cam2`, the tip in [`StartRegion::peg_in_hole`]);
//! - obstacle navigation: [`StartRegion::obstacle_far`] (the far side of the pillars);
//! - wiping: a recovery start like the wiping demonstrator's: the tip 5-12 cm above the board,
//!   within 15 cm of its centre (uniform angle and distance), peg pointing down
//!   ([`tip_down_rotation`]), by inverse kinematics from [`Q_HOME_RAD`], not touching anything.
//!
//! [`crate::panda::PandaSim::reset`] uses it when no posture is given.
//!
//! [`demonstration_start_posture`] gives the start of the scripted demonstrator's
//! demonstration number `index` of a dataset (what `lfd-learner record` asks the simulator
//! for), as [`crate::demos`] draws them:
//!
//! - peg-in-hole: every fifth (`index % 5 == 4`) partial, the tip 4.5-7.5 cm above the rim
//!   within 3 cm of its axis; the others in [`StartRegion::peg_in_hole`]; tilt at most 0.02 rad;
//! - obstacle navigation: 0-7 in [`StartRegion::obstacle_far`] ([`crate::demos::obstacle::N_FAR`]),
//!   8 and above in [`StartRegion::obstacle_local`];
//! - wiping: 0 the cyclic start (3-5 cm above the circle's point at angle 0), the others
//!   recoveries ([`wiping_recovery_on_board`]): the odd ones from off the board (as
//!   [`start_posture`]), the even ones from just above the board and off the wiping circle
//!   (the tip 3-8 mm above it, within 15 cm of its centre but at least 2 cm from the circle),
//!   the paper's two kinds of recovery ("how to start/recover when not in contact with the
//!   board or outside of the wiping area"), so that the demonstrations show the way back to
//!   the circle from the board inside and outside it too.
//!
//! Each `(seed, index)` draws from its own ChaCha8 stream (`seed`, stream `index`), so a
//! demonstration's start does not depend on the others'.
//!
//! [`demonstration_receptacle_target`] says where the peg-in-hole receptacle goes at the start
//! of a demonstration: every second one (odd `index`) moves it 3-6 cm from its start (uniform
//! angle and distance), as the evaluation's moving trials do, so that the demonstrations cover
//! the hole positions the policy is evaluated at.

use crate::SimError;
use crate::outcome::WipingCriteria;
use crate::panda::{N_JOINTS, PandaSim, Q_HOME_RAD, ik};
use crate::postures::{PostureSampler, StartRegion, tip_down_rotation};
use crate::scenes::{BOARD_CENTRE_XY_METRES, BOARD_SURFACE_Z_METRES, CARRIER_START_METRES, Scene};
use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::TAU;

/// Draws of a wiping start before [`start_posture`] gives up.
pub const WIPING_START_ATTEMPTS: usize = 100;
/// Wiping starts: the tip's height above the board (metres).
pub const WIPING_START_HEIGHT_METRES: std::ops::Range<f64> = 0.05..0.12;
/// Wiping starts: the largest horizontal distance of the tip from the board's centre (metres).
pub const WIPING_START_RADIUS_METRES: f64 = 0.15;

/// Wiping recoveries from the board: the tip's height above the board (metres).
pub const WIPING_BOARD_START_HEIGHT_METRES: std::ops::Range<f64> = 0.003..0.008;
/// Wiping recoveries from the board: the least distance of the tip from the wiping circle
/// (metres).
pub const WIPING_BOARD_START_CLEARANCE_METRES: f64 = 0.02;

/// Whether the wiping demonstration number `index` (1 and above: a recovery) starts just above
/// the board off the circle (even `index`) rather than off the board (odd `index`; see the
/// module docs).
pub fn wiping_recovery_on_board(index: u32) -> bool {
    index > 0 && index.is_multiple_of(2)
}

/// A wiping recovery start's tip position, drawn from `rng`: uniform angle and distance within
/// [`WIPING_START_RADIUS_METRES`] of the board's centre and a height in
/// [`WIPING_START_HEIGHT_METRES`] above the board; `on_board`: a height in
/// [`WIPING_BOARD_START_HEIGHT_METRES`] and the distance redrawn until the tip is at least
/// [`WIPING_BOARD_START_CLEARANCE_METRES`] off the wiping circle.
pub fn wiping_recovery_tip<R: Rng>(rng: &mut R, on_board: bool) -> Vector3<f64> {
    let [cx, cy] = BOARD_CENTRE_XY_METRES;
    let r = WipingCriteria::default().radius_metres;
    let a = rng.random_range(0.0..TAU);
    let mut d = rng.random_range(0.0..WIPING_START_RADIUS_METRES);
    while on_board && (d - r).abs() < WIPING_BOARD_START_CLEARANCE_METRES {
        d = rng.random_range(0.0..WIPING_START_RADIUS_METRES);
    }
    let heights = if on_board {
        WIPING_BOARD_START_HEIGHT_METRES
    } else {
        WIPING_START_HEIGHT_METRES
    };
    let z = BOARD_SURFACE_Z_METRES + rng.random_range(heights);
    Vector3::new(cx + d * a.cos(), cy + d * a.sin(), z)
}

/// The start posture (radians) of an episode of `scene` for `seed` (see the module docs).
pub fn start_posture(scene: Scene, seed: u64) -> Result<[f64; N_JOINTS], SimError> {
    match scene {
        Scene::PegInHole => Ok(PostureSampler::peg_in_hole(seed)?.sample()?.q_rad),
        Scene::ObstacleNavigation => {
            Ok(PostureSampler::obstacle(StartRegion::obstacle_far(), seed)?
                .sample()?
                .q_rad)
        }
        Scene::Wiping => wiping_start(seed),
        other => Err(SimError::NoArm(other.name())),
    }
}

/// Peg-in-hole demonstrations: the largest tilt of the peg from the vertical at the start (rad).
pub const DEMO_PEG_TILT_MAX_RAD: f64 = 0.02;
/// Wiping: the cyclic demonstration's start height above the board (metres).
pub const CYCLIC_START_HEIGHT_METRES: std::ops::Range<f64> = 0.03..0.05;

/// Peg-in-hole: the nearest and farthest a demonstration moves the receptacle from its start
/// (metres), as the evaluation's moving trials.
pub const DEMO_RECEPTACLE_SHIFT_METRES: std::ops::Range<f64> = 0.03..0.06;

/// Peg-in-hole: where demonstration `index` moves the receptacle's carrier at its start (world
/// x, y, metres; `None`: it stays) for the demonstrations' `seed` (see the module docs);
/// `None` for the other scenes. Deterministic in `(seed, index)`; its own ChaCha8 stream.
pub fn demonstration_receptacle_target(scene: Scene, seed: u64, index: u32) -> Option<[f64; 2]> {
    if scene != Scene::PegInHole || index.is_multiple_of(2) {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream((1 << 32) | u64::from(index));
    let angle = rng.random_range(0.0..std::f64::consts::TAU);
    let dist = rng.random_range(DEMO_RECEPTACLE_SHIFT_METRES);
    Some([
        CARRIER_START_METRES[0] + dist * angle.cos(),
        CARRIER_START_METRES[1] + dist * angle.sin(),
    ])
}

/// The start posture (radians) of the scripted demonstrator's demonstration `index` (from 0)
/// of `scene`, drawn from `seed` (see the module docs); deterministic in `(seed, index)`.
pub fn demonstration_start_posture(
    scene: Scene,
    seed: u64,
    index: u32,
) -> Result<[f64; N_JOINTS], SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(u64::from(index));
    match scene {
        Scene::PegInHole => {
            let sampler = PostureSampler::peg_in_hole(rng.random())?;
            let rim = sampler.rim_metres().expect("peg-in-hole sampler has a rim");
            let mut region = StartRegion::peg_in_hole(rim);
            region.tilt_max_rad = DEMO_PEG_TILT_MAX_RAD;
            if index % 5 == 4 {
                region.centre_metres[2] = rim[2] + 0.06;
                region.half_extent_metres = [0.03, 0.03, 0.015];
            }
            Ok(sampler.with_region(region).sample()?.q_rad)
        }
        Scene::ObstacleNavigation => {
            let region = if (index as usize) < crate::demos::obstacle::N_FAR {
                StartRegion::obstacle_far()
            } else {
                StartRegion::obstacle_local()
            };
            Ok(PostureSampler::obstacle(region, rng.random())?
                .sample()?
                .q_rad)
        }
        Scene::Wiping if index == 0 => {
            let c = WipingCriteria::default();
            let [cx, cy] = c.centre_xy_metres;
            let z = BOARD_SURFACE_Z_METRES + rng.random_range(CYCLIC_START_HEIGHT_METRES);
            let tip = Vector3::new(cx + c.radius_metres, cy, z);
            let target = Isometry3::from_parts(Translation3::from(tip), tip_down_rotation());
            let q = ik::solve(&target, &Q_HOME_RAD).ok_or_else(|| SimError::NoPosture {
                task: "wiping",
                attempts: 1,
                last_reason: format!("no IK solution for the cyclic start {tip:?}"),
            })?;
            let mut sim = PandaSim::new(Scene::Wiping, 0)?;
            sim.set_posture(&q)?;
            match sim.arm_contacts().first() {
                Some(contact) => Err(SimError::NoPosture {
                    task: "wiping",
                    attempts: 1,
                    last_reason: format!(
                        "the cyclic start touches the scene (geoms {:?})",
                        contact.geoms
                    ),
                }),
                None => Ok(q),
            }
        }
        Scene::Wiping => wiping_start_of(rng.random(), wiping_recovery_on_board(index)),
        other => Err(SimError::NoArm(other.name())),
    }
}

fn wiping_start(seed: u64) -> Result<[f64; N_JOINTS], SimError> {
    wiping_start_of(seed, false)
}

/// A wiping recovery start posture ([`wiping_recovery_tip`]), drawn from `seed`.
fn wiping_start_of(seed: u64, on_board: bool) -> Result<[f64; N_JOINTS], SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sim = PandaSim::new(Scene::Wiping, seed)?;
    let mut last_reason = String::new();
    for _ in 0..WIPING_START_ATTEMPTS {
        let tip = wiping_recovery_tip(&mut rng, on_board);
        let target = Isometry3::from_parts(Translation3::from(tip), tip_down_rotation());
        let Some(q) = ik::solve(&target, &Q_HOME_RAD) else {
            last_reason = format!("no IK solution for the tip at {tip:?}");
            continue;
        };
        sim.set_posture(&q)?;
        match sim.arm_contacts().first() {
            Some(c) => last_reason = format!("arm contact between geoms {:?}", c.geoms),
            None => return Ok(q),
        }
    }
    Err(SimError::NoPosture {
        task: "wiping",
        attempts: WIPING_START_ATTEMPTS,
        last_reason,
    })
}
