//! CAN Simple identifiers: `id = node_id << 5 | cmd_id`, node ids 0-63, command ids 0-31.

/// A drive's node id, 0 to 63.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(u8);

impl NodeId {
    /// The node id `raw`, or None above 63.
    pub const fn new(raw: u8) -> Option<Self> {
        if raw < 64 { Some(Self(raw)) } else { None }
    }

    /// The raw value.
    pub const fn as_raw(self) -> u8 {
        self.0
    }
}

/// The command ids of CAN Simple that this product uses, or answers as an emulated drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum CmdId {
    /// Drive -> host, on request or every `version_msg_rate_ms`: protocol, hardware and
    /// firmware versions.
    GetVersion = 0x00,
    /// Drive -> host, every 100 ms by default: axis error, axis state.
    Heartbeat = 0x01,
    /// Host -> drive: emergency stop (no data).
    Estop = 0x02,
    /// Drive -> host, cyclic when `error_msg_rate_ms` is set: active errors, disarm reason.
    GetError = 0x03,
    /// Host -> drive: requested axis state.
    SetAxisState = 0x07,
    /// Drive -> host, cyclic: position (turns) and velocity (turns/s).
    GetEncoderEstimates = 0x09,
    /// Host -> drive: control mode and input mode.
    SetControllerMode = 0x0B,
    /// Host -> drive: torque setpoint, Nm.
    SetInputTorque = 0x0E,
    /// Drive -> host, on request or every `iq_msg_rate_ms`: q-axis current setpoint and
    /// measurement, A.
    GetIq = 0x14,
    /// Drive -> host, on request or every `temperature_msg_rate_ms`: FET and motor
    /// temperatures, deg C.
    GetTemperature = 0x15,
    /// Drive -> host, on request or every `bus_voltage_msg_rate_ms`: DC bus voltage and current.
    GetBusVoltageCurrent = 0x17,
    /// Host -> drive: clear latched errors.
    ClearErrors = 0x18,
    /// Drive -> host: torque target and estimate, Nm.
    GetTorques = 0x1C,
    /// Drive -> host, on request or every `powers_msg_rate_ms`: electrical and mechanical
    /// power, W.
    GetPowers = 0x1D,
}

impl CmdId {
    /// The command with id `raw` (0-31), if this product uses it.
    pub const fn from_raw(raw: u8) -> Option<Self> {
        Some(match raw {
            0x00 => Self::GetVersion,
            0x01 => Self::Heartbeat,
            0x02 => Self::Estop,
            0x03 => Self::GetError,
            0x07 => Self::SetAxisState,
            0x09 => Self::GetEncoderEstimates,
            0x0B => Self::SetControllerMode,
            0x0E => Self::SetInputTorque,
            0x14 => Self::GetIq,
            0x15 => Self::GetTemperature,
            0x17 => Self::GetBusVoltageCurrent,
            0x18 => Self::ClearErrors,
            0x1C => Self::GetTorques,
            0x1D => Self::GetPowers,
            _ => return None,
        })
    }

    /// The 11-bit frame id for this command to or from `node`.
    pub const fn frame_id(self, node: NodeId) -> u16 {
        (node.0 as u16) << 5 | self as u16
    }
}

/// Splits an 11-bit id into (node id, raw command id).
pub const fn split(id: u16) -> (NodeId, u8) {
    (NodeId(((id >> 5) & 0x3F) as u8), (id & 0x1F) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_compose_and_split() {
        let n = NodeId::new(5).unwrap();
        assert_eq!(CmdId::SetInputTorque.frame_id(n), 0xAE);
        assert_eq!(split(0xAE), (n, 0x0E));
        assert_eq!(split(0x7FF), (NodeId::new(63).unwrap(), 31));
        assert!(NodeId::new(64).is_none());
        for raw in 0..32 {
            if let Some(c) = CmdId::from_raw(raw) {
                assert_eq!(c as u8, raw);
            }
        }
    }
}
