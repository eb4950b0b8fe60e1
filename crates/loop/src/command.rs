//! Between the wire and the laws: a received [`WheelTorqueCommand`] into the [`PlantInput`] a
//! backend takes (or why not), a law's input into the [`CommandKind`] that carries it, and a law's
//! [`Mode`] into the [`ControlMode`] a command reports. Each conversion exists only here.
//!
//! # Why a module of its own
//!
//! The command comes from another process, possibly another build or a buggy client; the plant
//! must never hand a NaN, an unknown discriminant or a torque meant for another model to its
//! backend. Every rejection is a small `Copy` value ([`CommandReject`]) so the RT thread can count
//! it and pass it to the logging thread without formatting anything.

use rtdrive_control::{Mode, PlantInput};
use rtdrive_ipc::{CommandKind, ControlMode, WheelTorqueCommand};

use crate::backend::InputKinds;

/// Why a command was not applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CommandReject {
    /// `u` holds a NaN or an infinity.
    #[error("non-finite input")]
    NonFinite,
    /// `kind` is not a [`CommandKind`].
    #[error("unknown command kind {0}")]
    UnknownKind(u32),
    /// `mode` is not a [`ControlMode`].
    #[error("unknown control mode {0}")]
    UnknownMode(u32),
    /// An input beyond the scenario's `[limits]`: no controller of this run sends it (it
    /// clamps on its last line), so it is refused, not clamped.
    #[error("input beyond the scenario's limits")]
    BeyondLimits,
    /// The backend does not take this kind of input.
    #[error("command kind {0:?} does not fit this plant")]
    KindMismatch(CommandKind),
    /// It answers a state this plant has not published (a controller of another run).
    #[error("answers state {answers_seq}, newer than the last published {published}")]
    FutureState {
        /// The command's `answers_seq`.
        answers_seq: u64,
        /// The newest state published.
        published: u64,
    },
    /// It answers a state of another plant incarnation (the previous plant process).
    #[error("answers plant incarnation {incarnation:08x}, this plant is {ours:08x}")]
    OtherIncarnation {
        /// The command's `incarnation`.
        incarnation: u32,
        /// This plant's.
        ours: u32,
    },
    /// Another than the paired controller sent it (its `origin` is not the plant's pairing).
    #[error("comes from origin {origin:016x}, this plant is paired with {ours:016x}")]
    OtherOrigin {
        /// The command's `origin`.
        origin: u64,
        /// The plant's pairing.
        ours: u64,
    },
}

/// The [`CommandKind`] that carries `input` on the wire.
pub fn command_kind_of(input: &PlantInput) -> CommandKind {
    match input {
        PlantInput::WheelSpeeds { .. } => CommandKind::WheelSpeeds,
        PlantInput::WheelTorques { .. } => CommandKind::WheelTorques,
        PlantInput::ForceMoment { .. } => CommandKind::ForceMoment,
    }
}

/// The [`ControlMode`] a command reports for a law step in `mode`.
pub fn control_mode_of(mode: Mode) -> ControlMode {
    match mode {
        Mode::Regulate => ControlMode::Regulate,
        Mode::Approach => ControlMode::Approach,
        Mode::Track => ControlMode::Track,
    }
}

/// Decodes `cmd` for a backend taking `accepts`; `zero` (the scenario's safe input) stands for
/// [`CommandKind::Zero`].
pub fn to_plant_input(
    cmd: &WheelTorqueCommand,
    accepts: InputKinds,
    zero: PlantInput,
) -> Result<PlantInput, CommandReject> {
    let kind = CommandKind::try_from(cmd.kind).map_err(|e| CommandReject::UnknownKind(e.value))?;
    ControlMode::try_from(cmd.mode).map_err(|e| CommandReject::UnknownMode(e.value))?;
    let [a, b] = cmd.u;
    let input = match kind {
        CommandKind::Zero => return Ok(zero),
        CommandKind::WheelSpeeds => PlantInput::WheelSpeeds { right: a, left: b },
        CommandKind::WheelTorques => PlantInput::WheelTorques { right: a, left: b },
        CommandKind::ForceMoment => PlantInput::ForceMoment {
            force: a,
            moment: b,
        },
    };
    if !accepts.accepts(&input) {
        return Err(CommandReject::KindMismatch(kind));
    }
    if !input.is_finite() {
        return Err(CommandReject::NonFinite);
    }
    Ok(input)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DYNAMIC: InputKinds = InputKinds {
        wheel_speeds: false,
        wheel_torques: true,
        force_moment: true,
    };
    const ZERO: PlantInput = PlantInput::ForceMoment {
        force: 0.0,
        moment: 0.0,
    };

    fn cmd(kind: u32, u: [f64; 2]) -> WheelTorqueCommand {
        WheelTorqueCommand {
            kind,
            u,
            ..Default::default()
        }
    }

    #[test]
    fn decodes_each_kind() {
        assert_eq!(
            to_plant_input(&cmd(2, [1.0, 2.0]), DYNAMIC, ZERO),
            Ok(PlantInput::WheelTorques {
                right: 1.0,
                left: 2.0
            })
        );
        assert_eq!(
            to_plant_input(&cmd(0, [f64::NAN, 5.0]), DYNAMIC, ZERO),
            Ok(ZERO)
        );
        assert_eq!(
            to_plant_input(&cmd(1, [1.0, 2.0]), DYNAMIC, ZERO),
            Err(CommandReject::KindMismatch(CommandKind::WheelSpeeds))
        );
        assert_eq!(
            to_plant_input(&cmd(9, [1.0, 2.0]), DYNAMIC, ZERO),
            Err(CommandReject::UnknownKind(9))
        );
        assert_eq!(
            to_plant_input(&cmd(3, [f64::INFINITY, 2.0]), DYNAMIC, ZERO),
            Err(CommandReject::NonFinite)
        );
        assert_eq!(command_kind_of(&ZERO), CommandKind::ForceMoment);
        assert_eq!(control_mode_of(Mode::Track), ControlMode::Track);
    }
}
