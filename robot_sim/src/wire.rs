//! robot_sim's state and command types to the wire types of the contract (`lfd_msg`) and
//! back, field for field: the one place the two robot states meet.
//!
//! robot_sim keeps its own [`panda::RobotState`] (simulation time, no header, no per-tick
//! flags, no wire validation) and the wire keeps [`RobotState`] (header, tick, mode, flags);
//! the fields they share are listed once, in `shared_robot_state_fields!`, which writes both
//! directions. Both struct literals are exhaustive, so a field added to either type does not
//! compile until it is converted here. `lfd_msg` is a light dependency (serde, CBOR, schemars;
//! no middleware).

use crate::panda::{self, Command};
use lfd_msg::Header;
use lfd_msg::robot::{ControlMode, RobotState};
use lfd_msg::sim::SceneTruth;

/// The wire mode of a robot_sim command.
pub fn mode_of(command: &Command) -> ControlMode {
    match command {
        Command::Hold => ControlMode::Hold,
        Command::JointVelocity { .. } => ControlMode::JointVelocity,
        Command::CartesianVelocity { .. } => ControlMode::CartesianVelocity,
        Command::CartesianForce { .. } => ControlMode::CartesianForce,
    }
}

/// A wire command (already validated: the mode's length, finite) as a robot_sim command.
pub fn command_of(mode: ControlMode, values: &[f64]) -> Command {
    let arr3 = || [values[0], values[1], values[2]];
    match mode {
        ControlMode::Hold => Command::Hold,
        ControlMode::JointVelocity => {
            let mut dq = [0.0; panda::N_JOINTS];
            dq.copy_from_slice(&values[..panda::N_JOINTS]);
            Command::JointVelocity { dq_rad_per_sec: dq }
        }
        ControlMode::CartesianVelocity => Command::CartesianVelocity {
            v_metres_per_sec: arr3(),
        },
        ControlMode::CartesianForce => Command::CartesianForce {
            force_newtons: arr3(),
        },
    }
}

/// Per-tick flags that are not part of robot_sim's state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TickFlags {
    /// Command clamped during the tick.
    pub command_clamped: bool,
    /// Torque saturated during the tick.
    pub torque_saturated: bool,
    /// A joint at its position limit during the tick.
    pub at_position_limit: bool,
    /// Holding because no valid command arrived in time.
    pub watchdog_hold: bool,
}

/// The fields robot_sim's [`panda::RobotState`] and the wire's [`RobotState`] share (same
/// name, type and meaning): the one list, handed to `$then`.
macro_rules! shared_robot_state_fields {
    ($then:ident) => {
        $then! {
            q_rad,
            dq_rad_per_sec,
            tau_newton_metres,
            ee_pos_metres,
            ee_quat_wxyz,
            ee_vel_metres_per_sec,
            ee_angvel_rad_per_sec,
            ee_force_newtons,
            ee_torque_newton_metres,
        }
    };
}

macro_rules! robot_state_conversions {
    ($($field:ident),+ $(,)?) => {
        /// The names of the fields robot_sim's and the wire's robot states share, in the
        /// wire's order (the others: robot_sim's `time_secs`; the wire's header, tick, mode and
        /// [`TickFlags`]).
        pub const SHARED_ROBOT_STATE_FIELDS: &[&str] = &[$(stringify!($field)),+];

        /// The wire robot state.
        pub fn robot_state(
            header: Header,
            tick: u64,
            command: &Command,
            s: &panda::RobotState,
            flags: TickFlags,
        ) -> RobotState {
            let TickFlags {
                command_clamped,
                torque_saturated,
                at_position_limit,
                watchdog_hold,
            } = flags;
            RobotState {
                header,
                tick,
                mode: mode_of(command),
                $($field: s.$field,)+
                command_clamped,
                torque_saturated,
                at_position_limit,
                watchdog_hold,
            }
        }

        /// A wire robot state as robot_sim's (for controllers that run robot_sim's experts):
        /// its time is the header's stamp.
        pub fn robot_state_of(s: &RobotState) -> panda::RobotState {
            panda::RobotState {
                time_secs: s.header.stamp_ns as f64 * 1e-9,
                $($field: s.$field,)+
            }
        }
    };
}

shared_robot_state_fields!(robot_state_conversions);

/// The wire scene truth.
pub fn scene_truth(
    header: Header,
    scene: &str,
    episode: u64,
    tick: u64,
    t: &panda::SceneTruth,
) -> SceneTruth {
    SceneTruth {
        header,
        scene: scene.to_owned(),
        episode,
        tick,
        arm_collision: t.arm_collision_geoms.is_some(),
        rim_pos_metres: t.rim_pos_metres,
        rim_axis: t.rim_axis,
        receptacle_pos_metres: t.receptacle_pos_metres,
        receptacle_quat_wxyz: t.receptacle_quat_wxyz,
        carrier_pos_metres: t.carrier_pos_metres,
        peg_marker_metres: t.peg_marker_metres,
        tube_top_metres: t.tube_top_metres,
        peg_touches_receptacle: t.peg_touches_receptacle,
        board_normal_force_newtons: t.board_normal_force_newtons,
    }
}

/// A wire scene truth as robot_sim's. The wire carries whether the arm collides, not which
/// geoms: a collision comes back as geoms `[0, 0]`.
pub fn scene_truth_of(t: &SceneTruth) -> panda::SceneTruth {
    panda::SceneTruth {
        time_secs: t.header.stamp_ns as f64 * 1e-9,
        board_normal_force_newtons: t.board_normal_force_newtons,
        receptacle_pos_metres: t.receptacle_pos_metres,
        receptacle_quat_wxyz: t.receptacle_quat_wxyz,
        carrier_pos_metres: t.carrier_pos_metres,
        rim_pos_metres: t.rim_pos_metres,
        rim_axis: t.rim_axis,
        peg_marker_metres: t.peg_marker_metres,
        tube_top_metres: t.tube_top_metres,
        peg_touches_receptacle: t.peg_touches_receptacle,
        arm_collision_geoms: t.arm_collision.then_some([0, 0]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lfd_msg::ClockKind;
    use serde_json::{Map, Value};
    use std::collections::BTreeSet;

    /// Distinct values for every element, so that two fields mixed up cannot pass.
    fn counter() -> impl FnMut() -> f64 {
        let mut n = 0.0;
        move || {
            n += 1.0;
            n * 0.125
        }
    }

    fn sim_state() -> panda::RobotState {
        let mut next = counter();
        let mut a7 = || std::array::from_fn::<f64, 7, _>(|_| next());
        let (q_rad, dq_rad_per_sec, tau_newton_metres) = (a7(), a7(), a7());
        let mut next = counter();
        let mut a3 = || std::array::from_fn::<f64, 3, _>(|_| -next());
        panda::RobotState {
            time_secs: 1.5,
            q_rad,
            dq_rad_per_sec,
            tau_newton_metres,
            ee_pos_metres: a3(),
            ee_quat_wxyz: [0.5, -0.5, 0.5, -0.5],
            ee_vel_metres_per_sec: a3(),
            ee_angvel_rad_per_sec: a3(),
            ee_force_newtons: a3(),
            ee_torque_newton_metres: a3(),
        }
    }

    fn fields<T: serde::Serialize>(value: &T) -> Map<String, Value> {
        match serde_json::to_value(value).expect("serialises") {
            Value::Object(m) => m,
            other => panic!("not a struct: {other}"),
        }
    }

    fn names<'a>(names: impl IntoIterator<Item = &'a str>) -> BTreeSet<String> {
        names.into_iter().map(str::to_owned).collect()
    }

    #[test]
    fn robot_states_convert_field_by_field_both_ways() {
        let sim = sim_state();
        let flags = TickFlags {
            command_clamped: true,
            torque_saturated: false,
            at_position_limit: true,
            watchdog_hold: false,
        };
        let command = Command::CartesianVelocity {
            v_metres_per_sec: [0.1, 0.0, 0.0],
        };
        let header = Header::new("sim", 4, 1_500_000_000, ClockKind::Sim);
        let wire = robot_state(header.clone(), 9, &command, &sim, flags);

        // Every field of either type is a shared one or one of the type's own.
        let (sim_fields, wire_fields) = (fields(&sim), fields(&wire));
        let shared = names(SHARED_ROBOT_STATE_FIELDS.iter().copied());
        let sim_only = names(["time_secs"]);
        let wire_only = names([
            "header",
            "tick",
            "mode",
            "command_clamped",
            "torque_saturated",
            "at_position_limit",
            "watchdog_hold",
        ]);
        let sim_names: BTreeSet<String> = sim_fields.keys().cloned().collect();
        let wire_names: BTreeSet<String> = wire_fields.keys().cloned().collect();
        assert_eq!(sim_names, &shared | &sim_only);
        assert_eq!(wire_names, &shared | &wire_only);
        // Each shared field carries the same value, in both directions.
        let back = robot_state_of(&wire);
        let back_fields = fields(&back);
        for name in &shared {
            assert_eq!(
                wire_fields[name], sim_fields[name],
                "{name}: robot_sim to wire"
            );
            assert_eq!(
                back_fields[name], wire_fields[name],
                "{name}: wire to robot_sim"
            );
        }
        // And the wire's own fields.
        assert_eq!(wire.header, header);
        assert_eq!(wire.tick, 9);
        assert_eq!(wire.mode, ControlMode::CartesianVelocity);
        let TickFlags {
            command_clamped,
            torque_saturated,
            at_position_limit,
            watchdog_hold,
        } = flags;
        assert_eq!(
            (
                wire.command_clamped,
                wire.torque_saturated,
                wire.at_position_limit,
                wire.watchdog_hold
            ),
            (
                command_clamped,
                torque_saturated,
                at_position_limit,
                watchdog_hold
            )
        );
        // Round trips: robot_sim's time is the header's stamp.
        assert_eq!(back, sim);
        let again = robot_state(
            wire.header.clone(),
            wire.tick,
            &command_of(wire.mode, &[0.1, 0.0, 0.0]),
            &back,
            flags,
        );
        assert_eq!(again, wire);
        // The wire state is a valid message and survives the codec.
        let bytes = lfd_msg::encode(&wire).expect("valid");
        assert_eq!(
            lfd_msg::decode::<RobotState>(&bytes).expect("decodes"),
            wire
        );
    }

    #[test]
    fn commands_convert_both_ways_in_every_mode() {
        let commands = [
            Command::Hold,
            Command::JointVelocity {
                dq_rad_per_sec: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7],
            },
            Command::CartesianVelocity {
                v_metres_per_sec: [0.1, -0.2, 0.3],
            },
            Command::CartesianForce {
                force_newtons: [1.0, -2.0, 3.0],
            },
        ];
        for c in commands {
            let mode = mode_of(&c);
            assert_eq!(mode.len(), c.values().len(), "{c:?}");
            assert_eq!(command_of(mode, c.values()), c);
        }
    }

    #[test]
    fn scene_truths_convert_both_ways() {
        let sim = panda::SceneTruth {
            time_secs: 2.25,
            board_normal_force_newtons: Some(3.5),
            receptacle_pos_metres: Some([0.1, 0.2, 0.3]),
            receptacle_quat_wxyz: Some([0.5, 0.5, -0.5, 0.5]),
            carrier_pos_metres: Some([0.4, 0.5, 0.6]),
            rim_pos_metres: Some([0.7, 0.8, 0.9]),
            rim_axis: Some([0.0, 0.6, 0.8]),
            peg_marker_metres: Some([1.1, 1.2, 1.3]),
            tube_top_metres: Some([1.4, 1.5, 1.6]),
            peg_touches_receptacle: Some(true),
            arm_collision_geoms: Some([0, 0]),
        };
        let header = Header::new("sim", 1, 2_250_000_000, ClockKind::Sim);
        let wire = scene_truth(header.clone(), "peg_in_hole", 3, 8, &sim);
        assert_eq!(
            (
                wire.header.clone(),
                wire.scene.as_str(),
                wire.episode,
                wire.tick
            ),
            (header, "peg_in_hole", 3, 8)
        );
        assert!(wire.arm_collision);
        assert_eq!(scene_truth_of(&wire), sim);
        let none = panda::SceneTruth {
            board_normal_force_newtons: None,
            receptacle_pos_metres: None,
            receptacle_quat_wxyz: None,
            carrier_pos_metres: None,
            rim_pos_metres: None,
            rim_axis: None,
            peg_marker_metres: None,
            tube_top_metres: None,
            peg_touches_receptacle: None,
            arm_collision_geoms: None,
            ..sim
        };
        let wire = scene_truth(wire.header, "obstacle", 3, 8, &none);
        assert!(!wire.arm_collision);
        assert_eq!(scene_truth_of(&wire), none);
    }
}
