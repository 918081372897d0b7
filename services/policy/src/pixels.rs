//! Which pixel state answers a robot state (peg-in-hole), when the cameras and the control
//! loop do not tick together (`deploy/CONTRACT.md`, section 10b, "Pixel states").
//!
//! - **A frame is due** at the state's tick (the newest `sim/clock` says so:
//!   `tick % (camera_period_ns / control_period_ns) == 0`; before any `sim/clock`, every state
//!   on the simulation clock): the state waits, up to the input timeout, for the pixel state
//!   whose two cameras both have `frame_ns` equal to the state's stamp, as in lockstep at the
//!   full camera rate. The frame of that tick was published before the state.
//! - **Otherwise** (a tick between two frames with `lfd-sim --camera-hz` below the control
//!   rate, or real devices without a `sim/clock`): the newest pixel state stamped at or before
//!   the state, with a valid `x_px`, whose older camera frame is at most the maximum age
//!   (`--pixel-max-age-ms`) older than the state. No waiting: the last measurement is held, as
//!   a visual servo at the control rate does between camera frames.
//!
//! A pixel state is complete at a stamp as [`PixelState::complete_at`] says (the one rule, in
//! `lfd_msg`).
//!
//! Stamps are compared only on one clock: a pixel state on another clock than the robot state
//! is not used (and the reason says so).

use lfd_msg::robot::RobotState;
use lfd_msg::sim::SimClock;
use lfd_msg::vision::PixelState;
use std::collections::BTreeMap;

/// Whether the frame of `state`'s tick is due, according to the newest `sim/clock`. Without
/// one: due for a state on the simulation clock (the simulator publishes its clock before the
/// state, so this is only the start-up case), never for another clock (real devices: no frame
/// is ever awaited).
pub fn frame_due(clock: Option<&SimClock>, state: &RobotState) -> bool {
    let Some(c) = clock else {
        return state.header.clock == lfd_msg::ClockKind::Sim;
    };
    if c.camera_period_ns == 0 || c.control_period_ns == 0 {
        return false;
    }
    let every = (c.camera_period_ns as f64 / c.control_period_ns as f64).round() as u64;
    every <= 1 || state.tick.is_multiple_of(every)
}

/// The newest usable pixel state for `state` among `pixels` (keyed by their header stamp),
/// without waiting: stamped at or before the state, on its clock, with `x_px`, and its older
/// camera frame at most `max_age_ns` before the state. `Err` names why none is usable.
pub fn newest_usable<'a>(
    pixels: &'a BTreeMap<u64, PixelState>,
    state: &RobotState,
    max_age_ns: u64,
) -> Result<&'a PixelState, String> {
    let stamp = state.header.stamp_ns;
    let Some((_, p)) = pixels.range(..=stamp).next_back() else {
        return Err(format!(
            "no pixel state stamped at or before the state (tick {}, {stamp} ns)",
            state.tick
        ));
    };
    if p.header.clock != state.header.clock {
        return Err(format!(
            "the newest pixel state is on the {:?} clock and the robot state on the {:?} \
             clock: stamps cannot be compared",
            p.header.clock, state.header.clock
        ));
    }
    if p.x_px.is_none() {
        return Err(format!(
            "the newest pixel state (stamped {} ns) has no x_px (cameras {:?} {:?})",
            p.header.stamp_ns, p.pixels[0].status, p.pixels[1].status
        ));
    }
    let oldest = p.pixels.iter().map(|c| c.frame_ns).min().unwrap_or(0);
    let age = stamp.saturating_sub(oldest);
    if age > max_age_ns {
        return Err(format!(
            "the newest pixel state's older frame is {:.1} ms older than the state (tick {}), \
             more than the maximum age {:.1} ms",
            age as f64 * 1e-6,
            state.tick,
            max_age_ns as f64 * 1e-6
        ));
    }
    Ok(p)
}

/// Forgets the pixel states that can no longer be used: all but the newest at or before
/// `stamp` (the newer ones are kept), and at most 64 in all.
pub fn prune(pixels: &mut BTreeMap<u64, PixelState>, stamp: u64) {
    if let Some(keep) = pixels.range(..=stamp).next_back().map(|(s, _)| *s) {
        pixels.retain(|s, _| *s >= keep);
    }
    while pixels.len() > 64 {
        pixels.pop_first();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lfd_msg::vision::{CameraPixels, PixelStatus};
    use lfd_msg::{ClockKind, Header};

    fn state(tick: u64, stamp: u64) -> RobotState {
        RobotState::at_rest(
            Header::new("sim", tick, stamp, ClockKind::Sim),
            tick,
            lfd_msg::robot::ControlMode::CartesianVelocity,
            [0.0; 7],
            [0.0; 3],
        )
    }

    fn pixels(frames: [u64; 2], valid: bool) -> PixelState {
        let cam = |f: u64| CameraPixels {
            displacement_px: valid.then_some([1.0, 2.0]),
            status: if valid {
                PixelStatus::Fresh
            } else {
                PixelStatus::Invalid
            },
            measured_ns: if valid { f } else { 0 },
            frame_ns: f,
        };
        PixelState {
            header: Header::new("vision", 0, frames[0].max(frames[1]), ClockKind::Sim),
            cameras: ["cam1".into(), "cam2".into()],
            pixels: [cam(frames[0]), cam(frames[1])],
            x_px: valid.then_some([1.0, 2.0, 3.0, 4.0]),
        }
    }

    fn clock(control_ms: u64, camera_ms: u64) -> SimClock {
        SimClock {
            header: Header::new("sim", 0, 0, ClockKind::Sim),
            episode: 1,
            tick: 0,
            episode_time_ns: 0,
            lockstep: true,
            control_period_ns: control_ms * 1_000_000,
            camera_period_ns: camera_ms * 1_000_000,
        }
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn a_frame_is_due_on_camera_ticks_only() {
        let full = clock(20, 20);
        let half = clock(20, 40);
        let none = clock(20, 0);
        for tick in 0..6 {
            let s = state(tick, tick * 20 * MS);
            assert!(frame_due(Some(&full), &s), "full rate, tick {tick}");
            assert_eq!(
                frame_due(Some(&half), &s),
                tick % 2 == 0,
                "half rate, tick {tick}"
            );
            assert!(!frame_due(Some(&none), &s), "no cameras, tick {tick}");
            assert!(
                frame_due(None, &s),
                "no clock yet, simulated state, tick {tick}"
            );
            let mut wall = s.clone();
            wall.header.clock = ClockKind::Wall;
            assert!(
                !frame_due(None, &wall),
                "no clock, real device, tick {tick}"
            );
        }
    }

    #[test]
    fn between_frames_the_newest_fresh_enough_pixel_state_is_used() {
        let mut map = BTreeMap::new();
        for f in [0, 40 * MS, 80 * MS] {
            map.insert(f, pixels([f, f], true));
        }
        // Tick 3 (60 ms): the frame of 40 ms, 20 ms old.
        let got = newest_usable(&map, &state(3, 60 * MS), 100 * MS).unwrap();
        assert_eq!(got.header.stamp_ns, 40 * MS);
        // A frame newer than the state is never used.
        let got = newest_usable(&map, &state(2, 40 * MS), 100 * MS).unwrap();
        assert_eq!(got.header.stamp_ns, 40 * MS);
        // Too old: named with both ages.
        let e = newest_usable(&map, &state(10, 200 * MS), 100 * MS).unwrap_err();
        assert!(e.contains("120.0 ms") && e.contains("100.0 ms"), "{e}");
    }

    #[test]
    fn the_older_camera_sets_the_age_and_invalid_or_other_clock_states_are_refused() {
        let mut map = BTreeMap::new();
        map.insert(50 * MS, pixels([50 * MS, 5 * MS], true));
        let e = newest_usable(&map, &state(3, 60 * MS), 50 * MS).unwrap_err();
        assert!(e.contains("55.0 ms"), "{e}");
        assert!(newest_usable(&map, &state(3, 60 * MS), 60 * MS).is_ok());

        let mut map = BTreeMap::new();
        map.insert(40 * MS, pixels([40 * MS, 40 * MS], false));
        let e = newest_usable(&map, &state(3, 60 * MS), 100 * MS).unwrap_err();
        assert!(e.contains("no x_px"), "{e}");

        let mut map = BTreeMap::new();
        let mut p = pixels([40 * MS, 40 * MS], true);
        p.header.clock = ClockKind::Wall;
        map.insert(40 * MS, p);
        let e = newest_usable(&map, &state(3, 60 * MS), 100 * MS).unwrap_err();
        assert!(e.contains("clock"), "{e}");

        let e = newest_usable(&BTreeMap::new(), &state(3, 60 * MS), 100 * MS).unwrap_err();
        assert!(e.contains("no pixel state"), "{e}");
    }

    #[test]
    fn prune_keeps_the_newest_usable_and_everything_newer() {
        let mut map = BTreeMap::new();
        for f in [0, 40, 80, 120] {
            map.insert(f * MS, pixels([f * MS, f * MS], true));
        }
        prune(&mut map, 90 * MS);
        assert_eq!(
            map.keys().copied().collect::<Vec<_>>(),
            vec![80 * MS, 120 * MS]
        );
        assert!(map[&(80 * MS)].complete_at(80 * MS));
        assert!(!pixels([80 * MS, 60 * MS], true).complete_at(80 * MS));
    }
}
