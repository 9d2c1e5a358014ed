//! The ODrive CAN Simple messages in use or answered (firmware 0.6 layout), with a codec:
//! `parse` checks the id and the exact length before reading any field, so no accessor can panic;
//! `emit` writes a frame of the exact length.
//!
//! | id | message | payload (little-endian) |
//! |---|---|---|
//! | 0x000 | Get_Version | u8 protocol, u8 hw major, minor, variant, u8 fw major, minor, revision, unreleased |
//! | 0x001 | Heartbeat | u32 axis_error, u8 axis_state, u8 procedure_result, u8 trajectory_done, u8 reserved |
//! | 0x002 | Estop | none |
//! | 0x003 | Get_Error | u32 active errors, u32 disarm reason |
//! | 0x007 | Set_Axis_State | u32 requested state |
//! | 0x009 | Get_Encoder_Estimates | f32 pos (turns), f32 vel (turns/s) |
//! | 0x00B | Set_Controller_Mode | u32 control mode, u32 input mode |
//! | 0x00E | Set_Input_Torque | f32 torque (Nm) |
//! | 0x014 | Get_Iq | f32 Iq setpoint, f32 Iq measured (A) |
//! | 0x015 | Get_Temperature | f32 FET, f32 motor temperature (deg C) |
//! | 0x017 | Get_Bus_Voltage_Current | f32 bus voltage (V), f32 bus current (A) |
//! | 0x018 | Clear_Errors | u8 identify |
//! | 0x01C | Get_Torques | f32 torque target, f32 torque estimate (Nm) |
//! | 0x01D | Get_Powers | f32 electrical power, f32 mechanical power (W) |
//!
//! The cycle uses the heartbeat, the encoder estimates, Get_Error and Get_Torques; the other
//! Get_* messages are what an emulated drive answers (an operator's tools ask for them).
//!
//! The 0.5 firmware's heartbeat has the axis state as a u32 at byte 4; 0.6 splits those bytes
//! into state, procedure result and trajectory-done flag. Decoding a 0.6 heartbeat with the 0.5
//! DBC gives the same state for states below 256 with the other two bytes zero.

use core::fmt;

use crate::RawFrame;
use crate::id::{CmdId, NodeId, split};

/// Axis states (ODrive `AxisState`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum AxisState {
    /// 0.
    Undefined,
    /// 1: PWM off, 0 Nm.
    Idle,
    /// 8: closed-loop control.
    ClosedLoopControl,
    /// Any other raw value (calibration states and future ones).
    Other(u8),
}

impl AxisState {
    /// From the raw byte.
    pub const fn from_raw(raw: u8) -> Self {
        match raw {
            0 => Self::Undefined,
            1 => Self::Idle,
            8 => Self::ClosedLoopControl,
            r => Self::Other(r),
        }
    }

    /// The raw value.
    pub const fn as_raw(self) -> u8 {
        match self {
            Self::Undefined => 0,
            Self::Idle => 1,
            Self::ClosedLoopControl => 8,
            Self::Other(r) => r,
        }
    }
}

/// Error bits of the 0.6 heartbeat's axis error word (ODrive `ODriveError`), those this product
/// reports or emulates.
pub mod axis_error {
    /// DRV (gate driver) fault.
    pub const DRV_FAULT: u32 = 0x0000_0020;
    /// DC bus over current.
    pub const DC_BUS_OVER_CURRENT: u32 = 0x0000_0400;
    /// Current limit violated.
    pub const CURRENT_LIMIT_VIOLATION: u32 = 0x0000_1000;
    /// Motor over temperature.
    pub const MOTOR_OVER_TEMP: u32 = 0x0000_2000;
    /// No command within the watchdog timeout: the axis went IDLE.
    pub const WATCHDOG_TIMER_EXPIRED: u32 = 0x0100_0000;
    /// An Estop was received.
    pub const ESTOP_REQUESTED: u32 = 0x0200_0000;
}

/// Control mode value for torque control in Set_Controller_Mode.
pub const CONTROL_MODE_TORQUE: u32 = 1;
/// Input mode value for passthrough in Set_Controller_Mode.
pub const INPUT_MODE_PASSTHROUGH: u32 = 1;

/// Procedure results of the 0.6 heartbeat (ODrive `ProcedureResult`), those the emulated drive
/// reports.
pub mod procedure_result {
    /// The last procedure finished (and the value after power-up).
    pub const SUCCESS: u8 = 0;
    /// A procedure is running; closed-loop control counts as one while it lasts.
    pub const BUSY: u8 = 1;
    /// Ended by a request (IDLE asked for during closed-loop control).
    pub const CANCELLED: u8 = 2;
    /// Ended by a disarm (an error): `disarm_reason` says which.
    pub const DISARMED: u8 = 3;
}

/// One CAN Simple message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Message {
    /// Drive status, cyclic.
    Heartbeat {
        /// Active error bits ([`axis_error`]).
        axis_error: u32,
        /// Current axis state.
        axis_state: AxisState,
        /// Result of the last procedure.
        procedure_result: u8,
        /// Trajectory done flag.
        trajectory_done: bool,
    },
    /// Emergency stop.
    Estop,
    /// The axis' errors: those active now, and what disarmed it last (kept until
    /// Clear_Errors). The heartbeat's Axis_Error is the two or-ed together.
    Error {
        /// Active error bits ([`axis_error`]).
        active_errors: u32,
        /// The bits that disarmed the axis last.
        disarm_reason: u32,
    },
    /// Request an axis state.
    SetAxisState {
        /// Requested state.
        state: AxisState,
    },
    /// Position and velocity estimates.
    EncoderEstimates {
        /// Position, turns.
        pos_turns: f32,
        /// Velocity, turns/s.
        vel_turns_s: f32,
    },
    /// Control and input modes.
    SetControllerMode {
        /// Control mode ([`CONTROL_MODE_TORQUE`] = 1).
        control_mode: u32,
        /// Input mode ([`INPUT_MODE_PASSTHROUGH`] = 1).
        input_mode: u32,
    },
    /// Torque setpoint.
    SetInputTorque {
        /// Torque, Nm.
        torque_nm: f32,
    },
    /// Clear errors.
    ClearErrors {
        /// Blink the LED (identify).
        identify: bool,
    },
    /// Torque target and estimate.
    Torques {
        /// Target, Nm.
        target_nm: f32,
        /// Estimate, Nm.
        estimate_nm: f32,
    },
    /// Protocol, hardware and firmware versions.
    Version(Version),
    /// The q-axis (torque-producing) current.
    Iq {
        /// What the current controller is asked for, A.
        setpoint_a: f32,
        /// What it measures, A.
        measured_a: f32,
    },
    /// Temperatures.
    Temperature {
        /// The inverter's power stage, deg C.
        fet_c: f32,
        /// The motor's thermistor, deg C (NaN on ODrive with none configured).
        motor_c: f32,
    },
    /// The DC bus.
    BusVoltageCurrent {
        /// Voltage, V.
        voltage_v: f32,
        /// Current drawn (negative: regenerating), A.
        current_a: f32,
    },
    /// Powers.
    Powers {
        /// Drawn from the bus (negative: regenerating), W.
        electrical_w: f32,
        /// Delivered at the shaft, torque times speed, W.
        mechanical_w: f32,
    },
}

/// A Get_Version payload: one byte each, in wire order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Version {
    /// CAN Simple protocol version (2 on firmware 0.6).
    pub protocol: u8,
    /// Hardware major, minor, variant.
    pub hw: [u8; 3],
    /// Firmware major, minor, revision.
    pub fw: [u8; 3],
    /// 1 for a firmware build that was not released.
    pub fw_unreleased: u8,
}

/// Why a frame is not a valid message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// The command id is not one this product uses.
    UnknownCommand {
        /// Raw command id (0-31).
        cmd: u8,
    },
    /// The payload length is wrong for the command.
    BadLength {
        /// The command.
        cmd: CmdId,
        /// Expected length.
        expected: u8,
        /// Actual length.
        got: u8,
    },
    /// A remote request (RTR) for a command: no message, a request for one
    /// ([`Message::request`]).
    RemoteRequest {
        /// Raw command id (0-31).
        cmd: u8,
    },
    /// A field holds a value the message cannot carry (a requested axis state over 255).
    BadValue {
        /// The command.
        cmd: CmdId,
        /// The raw value.
        value: u32,
    },
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::UnknownCommand { cmd } => write!(f, "unknown CAN Simple command 0x{cmd:02X}"),
            Self::RemoteRequest { cmd } => {
                write!(f, "remote request for CAN Simple command 0x{cmd:02X}")
            }
            Self::BadLength { cmd, expected, got } => {
                write!(f, "{cmd:?}: {got} data bytes, expected {expected}")?;
                if Message::accepts_len(cmd, 8) && expected != 8 {
                    write!(f, " or 8")?;
                }
                Ok(())
            }
            Self::BadValue { cmd, value } => write!(f, "{cmd:?}: value {value} out of range"),
        }
    }
}

impl core::error::Error for DecodeError {}

fn u32_at(d: &[u8], at: usize) -> u32 {
    let mut b = [0u8; 4];
    if let Some(s) = d.get(at..at + 4) {
        b.copy_from_slice(s);
    }
    u32::from_le_bytes(b)
}

fn f32_at(d: &[u8], at: usize) -> f32 {
    f32::from_bits(u32_at(d, at))
}

fn byte(d: &[u8], at: usize) -> u8 {
    d.get(at).copied().unwrap_or(0)
}

impl Message {
    /// The command id of this message.
    pub const fn cmd(&self) -> CmdId {
        match self {
            Self::Heartbeat { .. } => CmdId::Heartbeat,
            Self::Estop => CmdId::Estop,
            Self::Error { .. } => CmdId::GetError,
            Self::SetAxisState { .. } => CmdId::SetAxisState,
            Self::EncoderEstimates { .. } => CmdId::GetEncoderEstimates,
            Self::SetControllerMode { .. } => CmdId::SetControllerMode,
            Self::SetInputTorque { .. } => CmdId::SetInputTorque,
            Self::ClearErrors { .. } => CmdId::ClearErrors,
            Self::Torques { .. } => CmdId::GetTorques,
            Self::Version(_) => CmdId::GetVersion,
            Self::Iq { .. } => CmdId::GetIq,
            Self::Temperature { .. } => CmdId::GetTemperature,
            Self::BusVoltageCurrent { .. } => CmdId::GetBusVoltageCurrent,
            Self::Powers { .. } => CmdId::GetPowers,
        }
    }

    /// Payload length of each command as this product sends it.
    ///
    /// Set_Axis_State and Set_Input_Torque go out as 4 bytes, the length ODrive's own Python CAN
    /// example sends and firmware 0.6 takes; ODrive's DBC (and its Arduino and ros2_control
    /// drivers) give them 8, the last 4 unused. Four torque frames a period of 4 instead of 8
    /// bytes are 160 kbit/s less: a worst-case bus load of 69.0 % instead of 84.9 % at 1 kHz (Get_Torques every 15 ms included; measured).
    /// Both lengths are taken on receipt ([`Message::accepts_len`]).
    pub const fn len_of(cmd: CmdId) -> u8 {
        match cmd {
            CmdId::Heartbeat
            | CmdId::GetError
            | CmdId::GetEncoderEstimates
            | CmdId::SetControllerMode
            | CmdId::GetTorques
            | CmdId::GetVersion
            | CmdId::GetIq
            | CmdId::GetTemperature
            | CmdId::GetBusVoltageCurrent
            | CmdId::GetPowers => 8,
            CmdId::SetAxisState | CmdId::SetInputTorque => 4,
            CmdId::ClearErrors => 1,
            CmdId::Estop => 0,
        }
    }

    /// Whether a payload of `len` bytes is a valid `cmd`: its own length, and for Set_Axis_State
    /// and Set_Input_Torque also ODrive's 8-byte form.
    pub const fn accepts_len(cmd: CmdId, len: usize) -> bool {
        len == Self::len_of(cmd) as usize
            || (len == 8 && matches!(cmd, CmdId::SetAxisState | CmdId::SetInputTorque))
    }

    /// Decodes a frame into the node it concerns and the message.
    ///
    /// # Errors
    /// [`DecodeError`] for a command this product does not use or a payload of the wrong length.
    pub fn parse(frame: &RawFrame) -> Result<(NodeId, Self), DecodeError> {
        let (node, raw) = split(frame.id());
        if frame.is_remote() {
            return Err(DecodeError::RemoteRequest { cmd: raw });
        }
        let cmd = CmdId::from_raw(raw).ok_or(DecodeError::UnknownCommand { cmd: raw })?;
        let d = frame.data();
        if !Self::accepts_len(cmd, d.len()) {
            return Err(DecodeError::BadLength {
                cmd,
                expected: Self::len_of(cmd),
                got: d.len() as u8,
            });
        }
        let m = match cmd {
            CmdId::Heartbeat => Self::Heartbeat {
                axis_error: u32_at(d, 0),
                axis_state: AxisState::from_raw(byte(d, 4)),
                procedure_result: byte(d, 5),
                // One bit (48|1 in ODrive's DBC); the rest of the byte is reserved.
                trajectory_done: byte(d, 6) & 1 != 0,
            },
            CmdId::Estop => Self::Estop,
            CmdId::GetError => Self::Error {
                active_errors: u32_at(d, 0),
                disarm_reason: u32_at(d, 4),
            },
            CmdId::SetAxisState => {
                // A u32 on the wire: a value over 255 is no state (not its low byte).
                let value = u32_at(d, 0);
                let Ok(raw) = u8::try_from(value) else {
                    return Err(DecodeError::BadValue { cmd, value });
                };
                Self::SetAxisState {
                    state: AxisState::from_raw(raw),
                }
            }
            CmdId::GetEncoderEstimates => Self::EncoderEstimates {
                pos_turns: f32_at(d, 0),
                vel_turns_s: f32_at(d, 4),
            },
            CmdId::SetControllerMode => Self::SetControllerMode {
                control_mode: u32_at(d, 0),
                input_mode: u32_at(d, 4),
            },
            CmdId::SetInputTorque => Self::SetInputTorque {
                torque_nm: f32_at(d, 0),
            },
            CmdId::ClearErrors => Self::ClearErrors {
                identify: byte(d, 0) != 0,
            },
            CmdId::GetTorques => Self::Torques {
                target_nm: f32_at(d, 0),
                estimate_nm: f32_at(d, 4),
            },
            CmdId::GetVersion => Self::Version(Version {
                protocol: byte(d, 0),
                hw: [byte(d, 1), byte(d, 2), byte(d, 3)],
                fw: [byte(d, 4), byte(d, 5), byte(d, 6)],
                fw_unreleased: byte(d, 7),
            }),
            CmdId::GetIq => Self::Iq {
                setpoint_a: f32_at(d, 0),
                measured_a: f32_at(d, 4),
            },
            CmdId::GetTemperature => Self::Temperature {
                fet_c: f32_at(d, 0),
                motor_c: f32_at(d, 4),
            },
            CmdId::GetBusVoltageCurrent => Self::BusVoltageCurrent {
                voltage_v: f32_at(d, 0),
                current_a: f32_at(d, 4),
            },
            CmdId::GetPowers => Self::Powers {
                electrical_w: f32_at(d, 0),
                mechanical_w: f32_at(d, 4),
            },
        };
        Ok((node, m))
    }

    /// A remote request (RTR) as the node it asks and the command it asks for, if the frame is
    /// one for a command this product knows.
    pub fn request(frame: &RawFrame) -> Option<(NodeId, CmdId)> {
        let (node, raw) = split(frame.id());
        frame
            .is_remote()
            .then_some(())
            .and_then(|()| CmdId::from_raw(raw))
            .map(|c| (node, c))
    }

    /// The remote request (RTR) for `cmd` of `node`, with its message's length code.
    pub fn request_frame(node: NodeId, cmd: CmdId) -> RawFrame {
        RawFrame::remote_request(cmd.frame_id(node), Self::len_of(cmd))
            .unwrap_or_else(|| unreachable!("ids at most 0x7FF, lengths at most 8"))
    }

    /// Encodes this message to or from `node`.
    pub fn emit(&self, node: NodeId) -> RawFrame {
        self.emit_inline(node)
    }

    /// [`Message::emit`] inlined: where the message's kind is known at the call, its match
    /// folds away (the torque command every period: no call and no jump table a frame).
    #[inline(always)]
    pub(crate) fn emit_inline(&self, node: NodeId) -> RawFrame {
        let mut d = [0u8; 8];
        let mut put = |at: usize, bytes: [u8; 4]| {
            if let Some(s) = d.get_mut(at..at + 4) {
                s.copy_from_slice(&bytes);
            }
        };
        match *self {
            Self::Heartbeat {
                axis_error,
                axis_state,
                procedure_result,
                trajectory_done,
            } => {
                put(0, axis_error.to_le_bytes());
                put(
                    4,
                    [
                        axis_state.as_raw(),
                        procedure_result,
                        u8::from(trajectory_done),
                        0,
                    ],
                );
            }
            Self::Estop => {}
            Self::Error {
                active_errors,
                disarm_reason,
            } => {
                put(0, active_errors.to_le_bytes());
                put(4, disarm_reason.to_le_bytes());
            }
            Self::SetAxisState { state } => put(0, u32::from(state.as_raw()).to_le_bytes()),
            Self::EncoderEstimates {
                pos_turns,
                vel_turns_s,
            } => {
                put(0, pos_turns.to_le_bytes());
                put(4, vel_turns_s.to_le_bytes());
            }
            Self::SetControllerMode {
                control_mode,
                input_mode,
            } => {
                put(0, control_mode.to_le_bytes());
                put(4, input_mode.to_le_bytes());
            }
            Self::SetInputTorque { torque_nm } => put(0, torque_nm.to_le_bytes()),
            Self::ClearErrors { identify } => d[0] = u8::from(identify),
            Self::Torques {
                target_nm: a,
                estimate_nm: b,
            }
            | Self::Iq {
                setpoint_a: a,
                measured_a: b,
            }
            | Self::Temperature {
                fet_c: a,
                motor_c: b,
            }
            | Self::BusVoltageCurrent {
                voltage_v: a,
                current_a: b,
            }
            | Self::Powers {
                electrical_w: a,
                mechanical_w: b,
            } => {
                put(0, a.to_le_bytes());
                put(4, b.to_le_bytes());
            }
            Self::Version(v) => {
                let [h0, h1, h2] = v.hw;
                let [f0, f1, f2] = v.fw;
                d = [v.protocol, h0, h1, h2, f0, f1, f2, v.fw_unreleased];
            }
        }
        let cmd = self.cmd();
        // Lengths are at most 8 and ids at most 0x7FF by construction.
        RawFrame::from_array(cmd.frame_id(node), d, Self::len_of(cmd))
            .unwrap_or_else(|| unreachable!())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    /// A remote request is no message: `parse` says so, `request` names the node and command,
    /// and the protocol sees another host's request, not feedback.
    #[test]
    fn remote_requests() {
        let f = Message::request_frame(node(3), CmdId::GetEncoderEstimates);
        assert_eq!((f.id(), f.len(), f.is_remote()), (3 << 5 | 0x09, 8, true));
        assert_eq!(
            Message::parse(&f),
            Err(DecodeError::RemoteRequest { cmd: 0x09 })
        );
        assert_eq!(
            Message::request(&f),
            Some((node(3), CmdId::GetEncoderEstimates))
        );
        // A data frame is no request; a request for an unknown command is none either.
        let data = Message::Estop.emit(node(3));
        assert_eq!(Message::request(&data), None);
        let unknown = RawFrame::remote_request(3 << 5 | 0x1F, 0).unwrap();
        assert_eq!(Message::request(&unknown), None);
        use crate::{DriveEvent, DriveProtocol, OdriveCanSimple};
        assert_eq!(
            OdriveCanSimple::default().decode(&f),
            Ok((node(3), DriveEvent::HostCommand))
        );
    }

    /// Literal byte fixtures, checked against ODrive's own DBC layout.
    #[test]
    fn byte_fixtures() {
        let cases: [(Message, u16, &[u8]); 9] = [
            (
                Message::Error {
                    active_errors: axis_error::DRV_FAULT,
                    disarm_reason: axis_error::WATCHDOG_TIMER_EXPIRED,
                },
                0x023,
                &[0x20, 0, 0, 0, 0, 0, 0, 0x01],
            ),
            (
                Message::SetInputTorque { torque_nm: 1.0 },
                0x02E,
                &[0x00, 0x00, 0x80, 0x3F],
            ),
            (
                Message::EncoderEstimates {
                    pos_turns: -0.5,
                    vel_turns_s: 2.0,
                },
                0x029,
                &[0x00, 0x00, 0x00, 0xBF, 0x00, 0x00, 0x00, 0x40],
            ),
            (
                Message::Heartbeat {
                    axis_error: axis_error::WATCHDOG_TIMER_EXPIRED,
                    axis_state: AxisState::Idle,
                    procedure_result: 0,
                    trajectory_done: true,
                },
                0x021,
                &[0, 0, 0, 0x01, 1, 0, 1, 0],
            ),
            (Message::Estop, 0x022, &[]),
            (
                Message::SetAxisState {
                    state: AxisState::ClosedLoopControl,
                },
                0x027,
                &[8, 0, 0, 0],
            ),
            (
                Message::SetControllerMode {
                    control_mode: 1,
                    input_mode: 1,
                },
                0x02B,
                &[1, 0, 0, 0, 1, 0, 0, 0],
            ),
            (Message::ClearErrors { identify: false }, 0x038, &[0]),
            (
                Message::Torques {
                    target_nm: 0.0,
                    estimate_nm: -2.0,
                },
                0x03C,
                &[0, 0, 0, 0, 0, 0, 0, 0xC0],
            ),
        ];
        for (m, id, bytes) in cases {
            let f = m.emit(node(1));
            assert_eq!((f.id(), f.data()), (id, bytes), "{m:?}");
            assert_eq!(Message::parse(&f), Ok((node(1), m)));
        }
    }

    #[test]
    fn wrong_lengths_and_unknown_commands_are_errors() {
        let f = RawFrame::new(CmdId::SetInputTorque.frame_id(node(2)), &[0, 0, 0]).unwrap();
        assert_eq!(
            Message::parse(&f),
            Err(DecodeError::BadLength {
                cmd: CmdId::SetInputTorque,
                expected: 4,
                got: 3
            })
        );
        let f = RawFrame::new(2 << 5 | 0x0C, &[0; 8]).unwrap();
        assert_eq!(
            Message::parse(&f),
            Err(DecodeError::UnknownCommand { cmd: 0x0C })
        );
        assert_eq!(
            format!("{}", DecodeError::UnknownCommand { cmd: 0x0C }),
            "unknown CAN Simple command 0x0C"
        );
    }

    /// ODrive's 8-byte forms of Set_Axis_State and Set_Input_Torque (its DBC, Arduino and
    /// ros2_control drivers send them) mean what the 4-byte ones do; 5 to 7 bytes do not.
    #[test]
    fn odrive_eight_byte_forms_are_taken() {
        let mut torque = [0u8; 8];
        torque[..4].copy_from_slice(&(-12.5f32).to_le_bytes());
        torque[4..].copy_from_slice(&[0xAA; 4]);
        let f = RawFrame::new(CmdId::SetInputTorque.frame_id(node(3)), &torque).unwrap();
        assert_eq!(
            Message::parse(&f),
            Ok((node(3), Message::SetInputTorque { torque_nm: -12.5 }))
        );
        let f = RawFrame::new(
            CmdId::SetAxisState.frame_id(node(3)),
            &[8, 0, 0, 0, 0, 0, 0, 0],
        )
        .unwrap();
        assert_eq!(
            Message::parse(&f),
            Ok((
                node(3),
                Message::SetAxisState {
                    state: AxisState::ClosedLoopControl
                }
            ))
        );
        let f = RawFrame::new(CmdId::SetInputTorque.frame_id(node(3)), &torque[..6]).unwrap();
        let e = Message::parse(&f).unwrap_err();
        assert_eq!(
            e.to_string(),
            "SetInputTorque: 6 data bytes, expected 4 or 8"
        );
        // 0x108 is no state, not CLOSED_LOOP_CONTROL by its low byte.
        let f = RawFrame::new(CmdId::SetAxisState.frame_id(node(3)), &[8, 1, 0, 0]).unwrap();
        assert_eq!(
            Message::parse(&f),
            Err(DecodeError::BadValue {
                cmd: CmdId::SetAxisState,
                value: 0x108
            })
        );
        // Trajectory_Done is bit 48 alone.
        let hb = RawFrame::new(
            CmdId::Heartbeat.frame_id(node(3)),
            &[0, 0, 0, 0, 8, 0, 0xFE, 0],
        )
        .unwrap();
        assert!(matches!(
            Message::parse(&hb),
            Ok((
                _,
                Message::Heartbeat {
                    trajectory_done: false,
                    ..
                }
            ))
        ));
    }

    fn any_message() -> impl Strategy<Value = Message> {
        let f = any::<u32>().prop_map(f32::from_bits);
        prop_oneof![
            (any::<u32>(), any::<u8>(), any::<u8>(), any::<bool>()).prop_map(|(e, s, p, t)| {
                Message::Heartbeat {
                    axis_error: e,
                    axis_state: AxisState::from_raw(s),
                    procedure_result: p,
                    trajectory_done: t,
                }
            }),
            Just(Message::Estop),
            (any::<u32>(), any::<u32>()).prop_map(|(a, d)| Message::Error {
                active_errors: a,
                disarm_reason: d
            }),
            any::<u8>().prop_map(|s| Message::SetAxisState {
                state: AxisState::from_raw(s)
            }),
            (f.clone(), f.clone()).prop_map(|(p, v)| Message::EncoderEstimates {
                pos_turns: p,
                vel_turns_s: v
            }),
            (any::<u32>(), any::<u32>()).prop_map(|(c, i)| Message::SetControllerMode {
                control_mode: c,
                input_mode: i
            }),
            f.clone()
                .prop_map(|t| Message::SetInputTorque { torque_nm: t }),
            any::<bool>().prop_map(|i| Message::ClearErrors { identify: i }),
            (f.clone(), f.clone()).prop_map(|(a, b)| Message::Torques {
                target_nm: a,
                estimate_nm: b
            }),
            any::<[u8; 8]>().prop_map(|b| Message::Version(Version {
                protocol: b[0],
                hw: [b[1], b[2], b[3]],
                fw: [b[4], b[5], b[6]],
                fw_unreleased: b[7],
            })),
            (f.clone(), f.clone()).prop_map(|(a, b)| Message::Iq {
                setpoint_a: a,
                measured_a: b
            }),
            (f.clone(), f.clone()).prop_map(|(a, b)| Message::Temperature {
                fet_c: a,
                motor_c: b
            }),
            (f.clone(), f.clone()).prop_map(|(a, b)| Message::BusVoltageCurrent {
                voltage_v: a,
                current_a: b
            }),
            (f.clone(), f).prop_map(|(a, b)| Message::Powers {
                electrical_w: a,
                mechanical_w: b
            }),
        ]
    }

    /// Compares through the bytes so NaN payloads count as equal when their bits are.
    fn same(a: &Message, b: &Message, n: NodeId) -> bool {
        a.emit(n) == b.emit(n)
    }

    proptest! {
        #[test]
        fn parse_emit_round_trips(m in any_message(), n in 0u8..64) {
            let f = m.emit(node(n));
            let (back_node, back) = Message::parse(&f).unwrap();
            prop_assert_eq!(back_node, node(n));
            prop_assert!(same(&m, &back, node(n)), "{:?} -> {:?}", m, back);
        }

        #[test]
        fn decoding_arbitrary_bytes_never_panics(id in 0u16..0x800, data in prop::collection::vec(any::<u8>(), 0..=8)) {
            let f = RawFrame::new(id, &data).unwrap();
            if let Ok((n, m)) = Message::parse(&f) {
                // Whatever decodes re-encodes to the same id, at the length this product sends
                // (ODrive's 8-byte forms come back as 4), and means the same.
                let back = m.emit(n);
                prop_assert_eq!(back.id(), f.id());
                prop_assert_eq!(back.len(), usize::from(Message::len_of(m.cmd())));
                prop_assert!(Message::accepts_len(m.cmd(), f.len()));
                let (_, again) = Message::parse(&back).unwrap();
                prop_assert!(same(&m, &again, n));
            }
        }
    }
}
