//! The codec against the project's DBC through cantools, an independent implementation: every
//! message encoded here is decoded and re-encoded by cantools (same signals, same bytes), and
//! what cantools encodes is decoded here.
//!
//! Needs python3 with cantools, so plain `cargo test` leaves it out (`#[ignore]`); the README's
//! test command installs cantools and runs it with `--ignored`. Missing tools fail the test.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::Command;

use canproto::{AxisState, Message, NodeId, RawFrame, Version, axis_error};

fn signals(m: &Message) -> (&'static str, String) {
    let f = |x: f32| f64::from(x);
    match *m {
        Message::Heartbeat {
            axis_error,
            axis_state,
            procedure_result,
            trajectory_done,
        } => (
            "Heartbeat",
            format!(
                "Axis_Error={axis_error} Axis_State={} Procedure_Result={procedure_result} Trajectory_Done_Flag={}",
                axis_state.as_raw(),
                u8::from(trajectory_done)
            ),
        ),
        Message::Estop => ("Estop", String::new()),
        Message::Error {
            active_errors,
            disarm_reason,
        } => (
            "Get_Error",
            format!("Active_Errors={active_errors} Disarm_Reason={disarm_reason}"),
        ),
        Message::SetAxisState { state } => (
            "Set_Axis_State",
            format!("Axis_Requested_State={}", state.as_raw()),
        ),
        Message::EncoderEstimates {
            pos_turns,
            vel_turns_s,
        } => (
            "Get_Encoder_Estimates",
            format!(
                "Pos_Estimate={:?} Vel_Estimate={:?}",
                f(pos_turns),
                f(vel_turns_s)
            ),
        ),
        Message::SetControllerMode {
            control_mode,
            input_mode,
        } => (
            "Set_Controller_Mode",
            format!("Control_Mode={control_mode} Input_Mode={input_mode}"),
        ),
        Message::SetInputTorque { torque_nm } => (
            "Set_Input_Torque",
            format!("Input_Torque={:?}", f(torque_nm)),
        ),
        Message::ClearErrors { identify } => {
            ("Clear_Errors", format!("Identify={}", u8::from(identify)))
        }
        Message::Torques {
            target_nm,
            estimate_nm,
        } => (
            "Get_Torques",
            format!(
                "Torque_Target={:?} Torque_Estimate={:?}",
                f(target_nm),
                f(estimate_nm)
            ),
        ),
        Message::Version(v) => (
            "Get_Version",
            format!(
                "Protocol_Version={} Hw_Version_Major={} Hw_Version_Minor={} Hw_Version_Variant={} \
                 Fw_Version_Major={} Fw_Version_Minor={} Fw_Version_Revision={} Fw_Version_Unreleased={}",
                v.protocol, v.hw[0], v.hw[1], v.hw[2], v.fw[0], v.fw[1], v.fw[2], v.fw_unreleased
            ),
        ),
        Message::Iq {
            setpoint_a,
            measured_a,
        } => (
            "Get_Iq",
            format!(
                "Iq_Setpoint={:?} Iq_Measured={:?}",
                f(setpoint_a),
                f(measured_a)
            ),
        ),
        Message::Temperature { fet_c, motor_c } => (
            "Get_Temperature",
            format!(
                "FET_Temperature={:?} Motor_Temperature={:?}",
                f(fet_c),
                f(motor_c)
            ),
        ),
        Message::BusVoltageCurrent {
            voltage_v,
            current_a,
        } => (
            "Get_Bus_Voltage_Current",
            format!(
                "Bus_Voltage={:?} Bus_Current={:?}",
                f(voltage_v),
                f(current_a)
            ),
        ),
        Message::Powers {
            electrical_w,
            mechanical_w,
        } => (
            "Get_Powers",
            format!(
                "Electrical_Power={:?} Mechanical_Power={:?}",
                f(electrical_w),
                f(mechanical_w)
            ),
        ),
    }
}

#[test]
#[ignore = "needs python3 with cantools; run by scripts/test-all.sh"]
fn dbc_round_trip_with_cantools() {
    let messages = [
        Message::Heartbeat {
            axis_error: 0,
            axis_state: AxisState::ClosedLoopControl,
            procedure_result: 0,
            trajectory_done: false,
        },
        Message::Heartbeat {
            axis_error: axis_error::WATCHDOG_TIMER_EXPIRED | axis_error::DRV_FAULT,
            axis_state: AxisState::Idle,
            procedure_result: 3,
            trajectory_done: true,
        },
        Message::Estop,
        Message::SetAxisState {
            state: AxisState::ClosedLoopControl,
        },
        Message::SetAxisState {
            state: AxisState::Idle,
        },
        Message::EncoderEstimates {
            pos_turns: 0.273_1,
            vel_turns_s: -0.047_746_48,
        },
        Message::EncoderEstimates {
            pos_turns: -1.0e-7,
            vel_turns_s: 3.0e4,
        },
        Message::SetControllerMode {
            control_mode: 1,
            input_mode: 1,
        },
        Message::SetInputTorque { torque_nm: -5.0 },
        Message::SetInputTorque {
            torque_nm: 21.444_157,
        },
        Message::ClearErrors { identify: false },
        Message::ClearErrors { identify: true },
        Message::Torques {
            target_nm: 1.25,
            estimate_nm: -2.0,
        },
        Message::Error {
            active_errors: axis_error::DRV_FAULT | axis_error::MOTOR_OVER_TEMP,
            disarm_reason: axis_error::WATCHDOG_TIMER_EXPIRED,
        },
        Message::Error {
            active_errors: 0,
            disarm_reason: u32::MAX,
        },
        Message::Version(Version {
            protocol: 2,
            hw: [5, 2, 0],
            fw: [0, 6, 11],
            fw_unreleased: 1,
        }),
        Message::Iq {
            setpoint_a: 6.25,
            measured_a: -0.031_25,
        },
        Message::Temperature {
            fet_c: 41.5,
            motor_c: 87.125,
        },
        Message::BusVoltageCurrent {
            voltage_v: 48.0,
            current_a: -1.75,
        },
        Message::Powers {
            electrical_w: 43.75,
            mechanical_w: -12.5,
        },
    ];
    let mut text = String::new();
    let mut sent = Vec::new();
    for (k, m) in messages.iter().enumerate() {
        let node = NodeId::new((k % 64) as u8 * 5 % 64).unwrap();
        let f = m.emit(node);
        let (name, sig) = signals(m);
        let hex: String = f.data().iter().map(|b| format!("{b:02x}")).collect();
        writeln!(
            text,
            "{:03x} {} {name} {sig}",
            f.id(),
            if hex.is_empty() { "-".into() } else { hex }
        )
        .unwrap();
        sent.push((node, *m));
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let vectors = std::env::temp_dir().join(format!("canproto-vectors-{}.txt", std::process::id()));
    std::fs::write(&vectors, &text).unwrap();
    let out = Command::new("python3")
        .arg(root.join("../../scripts/dbc_check.py"))
        .arg(root.join("odrive-cansimple-0.6.dbc"))
        .arg("vectors")
        .arg(&vectors)
        .output()
        .expect("python3 must be installed (scripts/test-all.sh installs cantools)");
    let _ = std::fs::remove_file(&vectors);
    assert!(
        out.status.success(),
        "cantools disagrees:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The reverse: cantools' bytes decoded by the Rust codec.
    let lines: Vec<String> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    assert_eq!(lines.len(), sent.len());
    for (line, (node, m)) in lines.iter().zip(&sent) {
        let (id, data) = line.split_once(' ').unwrap();
        let data: Vec<u8> = if data == "-" {
            Vec::new()
        } else {
            (0..data.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&data[i..i + 2], 16).unwrap())
                .collect()
        };
        let f = RawFrame::new(u16::from_str_radix(id, 16).unwrap(), &data).unwrap();
        assert_eq!(Message::parse(&f), Ok((*node, *m)), "cantools frame {line}");
    }
}
