//! `host-sim odrive-setup`: the odrivetool (Python) commands that configure each real ODrive 0.6
//! for a scenario, so the drives on the bench are what the control cycle was configured for:
//! node id, CAN Simple at the scenario's bit rate, torque control with passthrough input, the
//! cyclic messages at the scenario's rates (heartbeat, encoder, torques, error; the others off
//! to keep the bus for the cycle), the torque limit of the scenario's `[drives]`, the current limit when
//! the motor's torque constant is given, the watchdog on with the scenario's timeout, and the
//! mechanical brake when the GPIO wired to it is given.
//!
//! Property names are those of ODrive firmware 0.6 (one axis per ODrive: Pro, S1, Micro).

use std::fmt::Write as _;

use crate::Scenario;

/// What the scenario does not say about the bench.
#[derive(Clone, Copy, Debug, Default)]
pub struct Bench {
    /// The motors' torque constant, Nm/A: with it the current limit matches the torque limit.
    pub torque_constant_nm_a: Option<f64>,
    /// The ODrive GPIO wired to each axis's mechanical brake.
    pub brake_gpio: Option<u8>,
}

/// One odrivetool assignment.
fn set(o: &mut String, key: &str, value: String) {
    let _ = writeln!(o, "odrv.{key} = {value}");
}

/// The commands, one block per drive, or what in the scenario cannot be set on an ODrive.
///
/// # Errors
/// The scenario's encoder rate is not a whole number of milliseconds per report (ODrive's
/// `encoder_msg_rate_ms` is an integer), or the torque constant is not positive and finite.
pub fn commands(s: &Scenario, bench: Bench) -> Result<String, String> {
    let per_ms = 1000.0 / s.bus.encoder_hz;
    let encoder_ms = per_ms.round();
    if !(encoder_ms >= 1.0 && (per_ms - encoder_ms).abs() < 1e-9) {
        return Err(format!(
            "bus.encoder_hz = {}: one report every {per_ms:.3} ms, but ODrive's \
             encoder_msg_rate_ms is a whole number of ms (e.g. 500 Hz: 2 ms, 1000 Hz: 1 ms)",
            s.bus.encoder_hz
        ));
    }
    if let Some(k) = bench.torque_constant_nm_a
        && !(k > 0.0 && k.is_finite())
    {
        return Err(format!("--torque-constant-nm-a {k}: must be > 0"));
    }
    let drives = s.drives_per_joint();
    let mut o = String::new();
    let _ = writeln!(
        o,
        "# host-sim odrive-setup: scenario \"{}\", {} drives, CAN Simple at {} bit/s.",
        s.name,
        s.bus.node_ids.iter().map(Vec::len).sum::<usize>(),
        s.bus.bitrate_bps
    );
    o.push_str(
        "# Paste each block into odrivetool with that drive alone on USB (`odrv = odrv0` first),\n\
         # then power-cycle it. The cycle sends joint torques as Set_Input_Torque: the torque at\n\
         # each drive's output must be its joint's (direct drive), or the scenario's torque\n\
         # limits and gains scaled to the gear.\n",
    );
    for (i, nodes) in s.bus.node_ids.iter().enumerate() {
        for (j, node) in nodes.iter().enumerate().take(drives) {
            let limit = s
                .drive_limits_nm
                .get(i)
                .and_then(|l| l.get(j))
                .copied()
                .unwrap_or(0.0);
            let _ = writeln!(o, "\n## joint {} drive {}: node {node}", i + 1, j + 1);
            set(&mut o, "can.config.protocol", "Protocol.SIMPLE".into());
            set(
                &mut o,
                "can.config.baud_rate",
                s.bus.bitrate_bps.to_string(),
            );
            set(&mut o, "axis0.config.can.node_id", node.to_string());
            set(
                &mut o,
                "axis0.config.can.heartbeat_msg_rate_ms",
                s.bus.heartbeat_ms.to_string(),
            );
            set(
                &mut o,
                "axis0.config.can.encoder_msg_rate_ms",
                format!("{encoder_ms:.0}"),
            );
            // The cycle uses Get_Torques and Get_Error; the rest only as the scenario asks (an
            // operator's tools), off by default so the bus carries what the cycle needs.
            let b = &s.bus;
            let used = [("torques", b.torques_ms), ("error", b.error_ms)];
            for (name, ms) in used.into_iter().chain(b.telemetry_ms()) {
                set(
                    &mut o,
                    &format!("axis0.config.can.{name}_msg_rate_ms"),
                    ms.to_string(),
                );
            }
            // Read once by a tool that wants it, on request.
            set(&mut o, "axis0.config.can.version_msg_rate_ms", "0".into());
            set(
                &mut o,
                "axis0.controller.config.control_mode",
                "ControlMode.TORQUE_CONTROL".into(),
            );
            set(
                &mut o,
                "axis0.controller.config.input_mode",
                "InputMode.PASSTHROUGH".into(),
            );
            set(
                &mut o,
                "axis0.config.torque_soft_min",
                format!("{:?}", -limit),
            );
            set(&mut o, "axis0.config.torque_soft_max", format!("{limit:?}"));
            match bench.torque_constant_nm_a {
                Some(k) => set(
                    &mut o,
                    "axis0.config.motor.current_soft_max",
                    format!("{:?}", limit / k),
                ),
                None => {
                    let _ = writeln!(
                        o,
                        "# current limit: pass --torque-constant-nm-a K (the motor's Kt) to set \
                         axis0.config.motor.current_soft_max = {limit:?} / K"
                    );
                }
            }
            set(&mut o, "axis0.config.enable_watchdog", "True".into());
            set(
                &mut o,
                "axis0.config.watchdog_timeout",
                format!("{:?}", s.bus.watchdog_ms as f64 / 1000.0),
            );
            match bench.brake_gpio {
                Some(g) => {
                    // The brake engages when the axis disarms (IDLE, an error, the watchdog) and
                    // releases when it arms.
                    let _ = writeln!(o, "odrv.config.gpio{g}_mode = GpioMode.MECH_BRAKE");
                    set(
                        &mut o,
                        "axis0.mechanical_brake.config.gpio_num",
                        g.to_string(),
                    );
                    set(
                        &mut o,
                        "axis0.mechanical_brake.config.is_active_low",
                        "True".into(),
                    );
                }
                None => {
                    let _ = writeln!(
                        o,
                        "# brake: pass --brake-gpio N for the GPIO wired to the axis's mechanical \
                         brake (without one, a joint under gravity falls when its drive disarms)"
                    );
                }
            }
            o.push_str("odrv.save_configuration()\n");
        }
    }
    Ok(o)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_scenario_gives_one_block_per_drive_with_its_values() {
        let s = Scenario::paper();
        let o = commands(
            &s,
            Bench {
                torque_constant_nm_a: Some(4.0),
                brake_gpio: Some(7),
            },
        )
        .unwrap();
        let blocks: Vec<&str> = o.split("\n## ").skip(1).collect();
        assert_eq!(blocks.len(), 4);
        for (k, b) in blocks.iter().enumerate() {
            let node = k + 1;
            assert!(
                b.contains(&format!("odrv.axis0.config.can.node_id = {node}\n")),
                "{b}"
            );
            for line in [
                "odrv.can.config.baud_rate = 1000000",
                "odrv.axis0.config.can.heartbeat_msg_rate_ms = 100",
                "odrv.axis0.config.can.encoder_msg_rate_ms = 2",
                "odrv.axis0.config.can.torques_msg_rate_ms = 15",
                "odrv.axis0.config.can.error_msg_rate_ms = 0",
                "odrv.axis0.config.can.iq_msg_rate_ms = 0",
                "odrv.axis0.controller.config.control_mode = ControlMode.TORQUE_CONTROL",
                "odrv.axis0.controller.config.input_mode = InputMode.PASSTHROUGH",
                "odrv.axis0.config.torque_soft_min = -50.0",
                "odrv.axis0.config.torque_soft_max = 50.0",
                "odrv.axis0.config.motor.current_soft_max = 12.5",
                "odrv.axis0.config.enable_watchdog = True",
                "odrv.axis0.config.watchdog_timeout = 0.2",
                "odrv.config.gpio7_mode = GpioMode.MECH_BRAKE",
                "odrv.axis0.mechanical_brake.config.gpio_num = 7",
                "odrv.save_configuration()",
            ] {
                assert!(
                    b.contains(&format!("{line}\n")),
                    "block {k}: no {line:?} in\n{b}"
                );
            }
        }
    }

    #[test]
    fn what_an_odrive_cannot_take_is_refused_and_what_is_missing_is_said() {
        let mut s = Scenario::paper();
        let plain = commands(&s, Bench::default()).unwrap();
        assert!(plain.contains("# current limit: pass --torque-constant-nm-a"));
        assert!(plain.contains("# brake: pass --brake-gpio N"));
        assert!(!plain.contains("odrv.axis0.config.motor.current_soft_max"));
        s.bus.encoder_hz = 400.0;
        let e = commands(&s, Bench::default()).unwrap_err();
        assert!(e.contains("2.500 ms"), "{e}");
        s.bus.encoder_hz = 500.0;
        let e = commands(
            &s,
            Bench {
                torque_constant_nm_a: Some(0.0),
                brake_gpio: None,
            },
        )
        .unwrap_err();
        assert!(e.contains("must be > 0"), "{e}");
    }
}
