//! What an emulated drive reports beside its torque and encoder: the q-axis current, the DC bus,
//! the powers and the temperatures (Get_Iq, Get_Bus_Voltage_Current, Get_Powers,
//! Get_Temperature), and its version (Get_Version). Not part of the paper: the cycle does not
//! use them, but an operator's tools (odrivetool, ros_odrive) ask a drive for them, and a
//! drive that did not answer would not be the drive the product is wired to.
//!
//! The model is the drive's own arithmetic on what it measures, so that the reports agree with
//! its Get_Torques: the measured current is the torque estimate over the torque constant (for a
//! failure after the current sensor, what the sensor sees, not what the joint gets), the
//! mechanical power is that torque times the joint's speed, the electrical power adds the
//! winding's copper loss (3/2 R Iq^2: ODrive's amplitude-invariant dq frame) and the bus current
//! is it over the bus voltage. Motor and FET temperatures follow their losses through a
//! first-order thermal model each (a steady rise of `thermal_resistance` per watt, reached with
//! `time_constant`), from the ambient temperature at power-up.

use canproto::Version;
use seam::{Duration, Instant};

/// One drive's motor, power stage and supply, at the joint (a gear's ratio included in the
/// torque constant).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotorModel {
    /// Joint torque per ampere of q-axis current, Nm/A.
    pub torque_constant_nm_a: f32,
    /// Phase resistance, ohm.
    pub phase_resistance_ohm: f32,
    /// The power stage's conduction resistance per phase, ohm.
    pub fet_resistance_ohm: f32,
    /// DC bus voltage, V.
    pub bus_voltage_v: f32,
    /// Temperature at power-up and of the surroundings, deg C.
    pub ambient_c: f32,
    /// Motor: steady rise per watt of copper loss (deg C/W) and its time constant.
    pub motor_thermal: (f32, Duration),
    /// FET: steady rise per watt of conduction loss (deg C/W) and its time constant.
    pub fet_thermal: (f32, Duration),
    /// What Get_Version reports.
    pub version: Version,
}

impl MotorModel {
    /// An ODrive S1 (hardware 5.2.0) on firmware 0.6.11 at 48 V, with a motor and gear giving
    /// 4 Nm/A at the joint (50 Nm at 12.5 A), 0.1 ohm per phase, 5 mohm per FET; the motor rises
    /// 2 deg C/W with a 5-minute time constant, the FETs 5 deg C/W in 30 s; 25 deg C ambient.
    /// A drive at 50 Nm loses 23 W in its windings (+47 deg C) and 1.2 W in its FETs.
    pub const DEFAULT: Self = Self {
        torque_constant_nm_a: 4.0,
        phase_resistance_ohm: 0.1,
        fet_resistance_ohm: 0.005,
        bus_voltage_v: 48.0,
        ambient_c: 25.0,
        motor_thermal: (2.0, Duration::from_millis(300_000)),
        fet_thermal: (5.0, Duration::from_millis(30_000)),
        version: Version {
            protocol: 2,
            hw: [5, 2, 0],
            fw: [0, 6, 11],
            fw_unreleased: 0,
        },
    };
}

impl Default for MotorModel {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// What the drive measures at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Electrical {
    /// q-axis current setpoint and measurement, A.
    pub iq_setpoint_a: f32,
    /// Measured, A.
    pub iq_measured_a: f32,
    /// DC bus voltage, V.
    pub bus_voltage_v: f32,
    /// DC bus current, A (negative: regenerating).
    pub bus_current_a: f32,
    /// Drawn from the bus, W.
    pub electrical_w: f32,
    /// At the shaft, W.
    pub mechanical_w: f32,
}

/// The model's state: its two temperatures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Thermal {
    /// Motor winding, deg C.
    pub motor_c: f32,
    /// Power stage, deg C.
    pub fet_c: f32,
    last: Option<Instant>,
}

impl MotorModel {
    /// What the drive measures with `target_nm` asked of its current loop, `estimate_nm` its
    /// torque estimate and `vel_rad_s` the joint's speed.
    pub fn electrical(&self, target_nm: f32, estimate_nm: f32, vel_rad_s: f32) -> Electrical {
        let k = self.torque_constant_nm_a;
        let (iq_setpoint_a, iq_measured_a) = if k > 0.0 {
            (target_nm / k, estimate_nm / k)
        } else {
            (0.0, 0.0)
        };
        let mechanical_w = estimate_nm * vel_rad_s;
        let electrical_w = mechanical_w + self.losses_w(iq_measured_a).0;
        let v = self.bus_voltage_v;
        Electrical {
            iq_setpoint_a,
            iq_measured_a,
            bus_voltage_v: v,
            bus_current_a: if v > 0.0 { electrical_w / v } else { 0.0 },
            electrical_w,
            mechanical_w,
        }
    }

    /// Copper loss in the motor's windings and conduction loss in the FETs at `iq_a`, W.
    fn losses_w(&self, iq_a: f32) -> (f32, f32) {
        let i2 = 1.5 * iq_a * iq_a;
        (self.phase_resistance_ohm * i2, self.fet_resistance_ohm * i2)
    }

    /// At power-up: both at the ambient temperature.
    pub const fn thermal(&self) -> Thermal {
        Thermal {
            motor_c: self.ambient_c,
            fet_c: self.ambient_c,
            last: None,
        }
    }

    /// The temperatures at `now` with `iq_a` flowing since the last update (none before the
    /// first: it only starts the clock). Forward Euler, its step never past the steady state.
    pub fn heat(&self, th: &mut Thermal, now: Instant, iq_a: f32) {
        let dt = th.last.map(|t| now.saturating_since(t));
        th.last = Some(now);
        let Some(dt) = dt else {
            return;
        };
        let dt_s = dt.as_micros() as f32 * 1e-6;
        let (motor_w, fet_w) = self.losses_w(if iq_a.is_finite() { iq_a } else { 0.0 });
        let step = |t: &mut f32, (r_c_w, tau): (f32, Duration), w: f32| {
            let tau_s = tau.as_micros() as f32 * 1e-6;
            let a = if tau_s > 0.0 { dt_s / tau_s } else { 1.0 };
            let a = if a < 1.0 { a } else { 1.0 };
            *t += (self.ambient_c + r_c_w * w - *t) * a;
        };
        step(&mut th.motor_c, self.motor_thermal, motor_w);
        step(&mut th.fet_c, self.fet_thermal, fet_w);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn currents_and_powers_agree_with_the_torque_estimate() {
        let m = MotorModel::DEFAULT;
        // 20 Nm at 2 rad/s: 5 A, 40 W at the shaft, 3.75 W of copper loss.
        let e = m.electrical(24.0, 20.0, 2.0);
        assert_eq!((e.iq_setpoint_a, e.iq_measured_a), (6.0, 5.0));
        assert_eq!(e.mechanical_w, 40.0);
        assert!((e.electrical_w - 43.75).abs() < 1e-4);
        assert!((e.bus_current_a - 43.75 / 48.0).abs() < 1e-6);
        // Braking a joint that moves: power flows back to the bus, less the losses.
        let b = m.electrical(-20.0, -20.0, 2.0);
        assert!((b.electrical_w + 36.25).abs() < 1e-4 && b.bus_current_a < 0.0);
    }

    #[test]
    fn temperatures_rise_to_their_steady_state_with_their_time_constants() {
        let m = MotorModel::DEFAULT;
        let mut th = m.thermal();
        // 12.5 A (50 Nm): 23.4 W in the windings, 1.17 W in the FETs.
        let at = |s: u64| Instant::from_micros(s * 1_000_000);
        m.heat(&mut th, at(0), 12.5);
        assert_eq!((th.motor_c, th.fet_c), (25.0, 25.0));
        for s in 1..=30 {
            m.heat(&mut th, at(s), 12.5);
        }
        // After one FET time constant: 1 - 1/e of the FETs' 5.9 deg C rise (Euler at 1 s steps
        // of a 30 s constant: within 1 %); the motor, 30 s into its 300 s, about a tenth.
        let fet_rise = th.fet_c - 25.0;
        assert!(
            (fet_rise / (5.0 * 1.5 * 0.005 * 156.25) - 0.632).abs() < 0.01,
            "{th:?}"
        );
        let motor_rise = th.motor_c - 25.0;
        assert!(
            (motor_rise / (2.0 * 1.5 * 0.1 * 156.25) - 0.095).abs() < 0.01,
            "{th:?}"
        );
        // With no current they cool back toward the ambient, never below it.
        for s in 31..=3000 {
            m.heat(&mut th, at(s), 0.0);
        }
        assert!(th.motor_c - 25.0 < 0.01 && th.motor_c >= 25.0, "{th:?}");
        assert!(th.fet_c - 25.0 < 1e-3 && th.fet_c >= 25.0, "{th:?}");
    }
}
