//! The protocol-neutral seam between the control cycle and a drive protocol: the cycle speaks
//! [`DriveCommand`]s and hears [`DriveEvent`]s in SI units; a [`DriveProtocol`] turns them into
//! frames. ODrive CAN Simple ([`OdriveCanSimple`]) is the one implemented; CiA 402 cyclic
//! synchronous torque can follow behind the same trait.

use core::f32::consts::TAU;

use crate::odrive::{CONTROL_MODE_TORQUE, INPUT_MODE_PASSTHROUGH};
use crate::{AxisState, DecodeError, Message, NodeId, RawFrame};

/// What the cycle asks of a drive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DriveCommand {
    /// Torque setpoint at the joint, Nm.
    Torque(f32),
    /// Enter torque control with the setpoint passed through.
    TorqueMode,
    /// Enter closed-loop control.
    Enable,
    /// Go idle (0 Nm).
    Disable,
    /// Emergency stop.
    Estop,
    /// Clear latched errors.
    ClearErrors,
}

/// What a drive reports, in joint units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DriveEvent {
    /// Status: error bits and whether the axis is in closed-loop control.
    Status {
        /// Protocol-specific error bits (0 = none).
        error_bits: u32,
        /// The axis is in closed-loop control.
        closed_loop: bool,
    },
    /// Joint position and velocity from the drive's encoder.
    Encoder {
        /// rad.
        pos_rad: f32,
        /// rad/s.
        vel_rad_s: f32,
    },
    /// The drive's errors in detail (a Get_Error report).
    Errors {
        /// Protocol-specific bits active now.
        active: u32,
        /// The bits that disarmed the drive last.
        disarm_reason: u32,
    },
    /// Torque the drive reports, Nm.
    Torque {
        /// Setpoint, Nm.
        target_nm: f32,
        /// Estimate, Nm.
        estimate_nm: f32,
    },
    /// A drive's report the cycle does not act on (version, current, temperatures, bus voltage
    /// and current, powers: what an operator's tools ask for).
    Telemetry,
    /// A frame addressed by the host to a drive (seen on a shared bus); not feedback.
    HostCommand,
}

/// A drive protocol: how commands and feedback travel as frames.
pub trait DriveProtocol {
    /// Encodes `cmd` for drive `node`.
    fn encode(&self, node: NodeId, cmd: DriveCommand) -> RawFrame;
    /// Decodes a received frame into the node it concerns and the event.
    ///
    /// # Errors
    /// The frame is not a valid message of this protocol.
    fn decode(&self, frame: &RawFrame) -> Result<(NodeId, DriveEvent), DecodeError>;
}

/// ODrive CAN Simple with the joint-to-motor ratio `rad_per_turn` (2 pi for a direct drive; a
/// gearbox of ratio r gives 2 pi / r) and the torque scaled at the joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdriveCanSimple {
    /// Joint radians per motor turn.
    pub rad_per_turn: f32,
}

impl Default for OdriveCanSimple {
    fn default() -> Self {
        Self { rad_per_turn: TAU }
    }
}

impl DriveProtocol for OdriveCanSimple {
    fn encode(&self, node: NodeId, cmd: DriveCommand) -> RawFrame {
        let m = match cmd {
            // Every period's command: its frame built inline, the match over the kinds folded.
            DriveCommand::Torque(t) => {
                return Message::SetInputTorque { torque_nm: t }.emit_inline(node);
            }
            DriveCommand::TorqueMode => Message::SetControllerMode {
                control_mode: CONTROL_MODE_TORQUE,
                input_mode: INPUT_MODE_PASSTHROUGH,
            },
            DriveCommand::Enable => Message::SetAxisState {
                state: AxisState::ClosedLoopControl,
            },
            DriveCommand::Disable => Message::SetAxisState {
                state: AxisState::Idle,
            },
            DriveCommand::Estop => Message::Estop,
            DriveCommand::ClearErrors => Message::ClearErrors { identify: false },
        };
        m.emit(node)
    }

    fn decode(&self, frame: &RawFrame) -> Result<(NodeId, DriveEvent), DecodeError> {
        let (node, m) = match Message::parse(frame) {
            Ok(x) => x,
            // A request for a drive's message (another host polling it) is not feedback.
            Err(DecodeError::RemoteRequest { .. })
                if let Some((node, _)) = Message::request(frame) =>
            {
                return Ok((node, DriveEvent::HostCommand));
            }
            Err(e) => return Err(e),
        };
        let e = match m {
            Message::Heartbeat {
                axis_error,
                axis_state,
                ..
            } => DriveEvent::Status {
                error_bits: axis_error,
                closed_loop: axis_state == AxisState::ClosedLoopControl,
            },
            Message::EncoderEstimates {
                pos_turns,
                vel_turns_s,
            } => DriveEvent::Encoder {
                pos_rad: pos_turns * self.rad_per_turn,
                vel_rad_s: vel_turns_s * self.rad_per_turn,
            },
            Message::Error {
                active_errors,
                disarm_reason,
            } => DriveEvent::Errors {
                active: active_errors,
                disarm_reason,
            },
            Message::Torques {
                target_nm,
                estimate_nm,
            } => DriveEvent::Torque {
                target_nm,
                estimate_nm,
            },
            Message::Version(_)
            | Message::Iq { .. }
            | Message::Temperature { .. }
            | Message::BusVoltageCurrent { .. }
            | Message::Powers { .. } => DriveEvent::Telemetry,
            Message::Estop
            | Message::SetAxisState { .. }
            | Message::SetControllerMode { .. }
            | Message::SetInputTorque { .. }
            | Message::ClearErrors { .. } => DriveEvent::HostCommand,
        };
        Ok((node, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The torque command, built on its own path: Set_Input_Torque (0x00E) from the node,
        /// four bytes of the f32 as given (any bit pattern), nothing after them.
        #[test]
        fn a_torque_command_is_set_input_torque_with_its_bits(node in 0u8..=0x3F, bits: u32) {
            let n = NodeId::new(node).unwrap();
            let f = OdriveCanSimple::default().encode(n, DriveCommand::Torque(f32::from_bits(bits)));
            prop_assert_eq!(f.id(), u16::from(node) << 5 | 0x00E);
            prop_assert_eq!(f.data(), &bits.to_le_bytes()[..]);
            prop_assert!(!f.is_remote());
            match Message::parse(&f) {
                Ok((m, Message::SetInputTorque { torque_nm })) => {
                    prop_assert_eq!(m, n);
                    prop_assert_eq!(torque_nm.to_bits(), bits);
                }
                other => prop_assert!(false, "{:?}", other),
            }
        }
    }

    #[test]
    fn commands_map_to_can_simple_frames_and_feedback_to_joint_units() {
        let p = OdriveCanSimple::default();
        let n = NodeId::new(4).unwrap();
        assert_eq!(
            Message::parse(&p.encode(n, DriveCommand::Torque(2.5))),
            Ok((n, Message::SetInputTorque { torque_nm: 2.5 }))
        );
        assert_eq!(
            Message::parse(&p.encode(n, DriveCommand::Enable)),
            Ok((
                n,
                Message::SetAxisState {
                    state: AxisState::ClosedLoopControl
                }
            ))
        );
        let enc = Message::EncoderEstimates {
            pos_turns: 0.25,
            vel_turns_s: -1.0,
        }
        .emit(n);
        match p.decode(&enc) {
            Ok((m, DriveEvent::Encoder { pos_rad, vel_rad_s })) => {
                assert_eq!(m, n);
                assert!((pos_rad - TAU / 4.0).abs() < 1e-6 && (vel_rad_s + TAU).abs() < 1e-6);
            }
            other => panic!("{other:?}"),
        }
        let hb = Message::Heartbeat {
            axis_error: 0,
            axis_state: AxisState::ClosedLoopControl,
            procedure_result: 0,
            trajectory_done: false,
        }
        .emit(n);
        assert_eq!(
            p.decode(&hb),
            Ok((
                n,
                DriveEvent::Status {
                    error_bits: 0,
                    closed_loop: true
                }
            ))
        );
    }
}
