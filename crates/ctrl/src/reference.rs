//! The desired trajectory q_d(t) with its analytic first and second derivatives.
//!
//! Section 4.2 of the paper uses `q_d = [sin(0.3 t), 2 cos(0.3 t)]` (docs/EQUATIONS.md A2). Each joint
//! here is `offset + amplitude * sin(omega t + phase)`. The phase is formed and wrapped to
//! [0, 2 pi) in `f64` before it is converted to the controller's scalar, because `f32(t) * omega`
//! loses the reference after hours of operation (docs/EQUATIONS.md, D).

use crate::Real;

const TAU: f64 = core::f64::consts::TAU;

/// `offset + amplitude * sin(omega t + phase)` for one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct Sinusoid {
    /// Amplitude, rad.
    pub amplitude_rad: f64,
    /// Angular frequency, rad/s.
    pub omega_rad_s: f64,
    /// Phase at t = 0, rad.
    pub phase_rad: f64,
    /// Constant offset, rad.
    pub offset_rad: f64,
}

/// q_d and its derivatives at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefSample<T, const J: usize> {
    /// q_d, rad.
    pub q_rad: [T; J],
    /// q_d_dot, rad/s.
    pub q_dot_rad_s: [T; J],
    /// q_d_ddot, rad/s^2.
    pub q_ddot_rad_s2: [T; J],
}

/// One sinusoid per joint (a scenario's `[[reference]]` list, feature `serde`).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize))]
#[cfg_attr(
    feature = "serde",
    serde(
        transparent,
        bound(deserialize = "[Sinusoid; J]: serde::Deserialize<'de>")
    )
)]
pub struct Reference<const J: usize> {
    /// The joints' sinusoids.
    pub joints: [Sinusoid; J],
}

impl Reference<2> {
    /// The paper's reference `[sin(0.3 t), 2 cos(0.3 t)]`.
    pub const fn paper() -> Self {
        Self {
            joints: [
                Sinusoid {
                    amplitude_rad: 1.0,
                    omega_rad_s: 0.3,
                    phase_rad: 0.0,
                    offset_rad: 0.0,
                },
                Sinusoid {
                    amplitude_rad: 2.0,
                    omega_rad_s: 0.3,
                    phase_rad: core::f64::consts::FRAC_PI_2,
                    offset_rad: 0.0,
                },
            ],
        }
    }
}

impl<const J: usize> Reference<J> {
    /// Checks that every value is finite.
    ///
    /// # Errors
    /// [`crate::ConfigError::OutOfRange`] naming the joint and the field (`reference.<field>`).
    pub fn validate(&self) -> Result<(), crate::ConfigError> {
        for (i, s) in self.joints.iter().enumerate() {
            for (field, value) in [
                ("reference.amplitude_rad", s.amplitude_rad),
                ("reference.omega_rad_s", s.omega_rad_s),
                ("reference.phase_rad", s.phase_rad),
                ("reference.offset_rad", s.offset_rad),
            ] {
                if !value.is_finite() {
                    return Err(crate::ConfigError::OutOfRange {
                        joint: Some(i),
                        field,
                        value,
                        rule: "must be finite",
                    });
                }
            }
        }
        Ok(())
    }

    /// Samples the reference at `t_s` in the scalar `T`.
    pub fn sample<T: Real>(&self, t_s: f64) -> RefSample<T, J> {
        let mut r = RefSample {
            q_rad: [T::zero(); J],
            q_dot_rad_s: [T::zero(); J],
            q_ddot_rad_s2: [T::zero(); J],
        };
        for (i, s) in self.joints.iter().enumerate() {
            let x = s.omega_rad_s * t_s + s.phase_rad;
            // A multiplication by 1 / 2pi, not a division: f64 is emulated on the MCU.
            let phase = x - TAU * libm::floor(x * (1.0 / TAU));
            let (sn, cs) = T::lit(phase).sin_cos_2pi();
            let (a, w) = (T::lit(s.amplitude_rad), T::lit(s.omega_rad_s));
            r.q_rad[i] = T::lit(s.offset_rad) + a * sn;
            r.q_dot_rad_s[i] = a * w * cs;
            r.q_ddot_rad_s2[i] = -a * w * w * sn;
        }
        r
    }
}

/// The reference prepared for a periodic loop, on the MCU and the host alike: sampled from
/// integer microseconds, with the phase kept in 64-bit fixed point (one turn = 2^64): it wraps
/// exactly, and the only drift is the rounding of the rate to 2^-64 turn per microsecond, under
/// 1e-5 rad a year. It needs no floating-point division and no `f64` (emulated on a Cortex-M4F):
/// each sample costs one 64-bit multiplication, a conversion and the `f32` sine / cosine.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickReference<T, const J: usize> {
    turns_per_us: [u64; J],
    phase0: [u64; J],
    offset_rad: [T; J],
    amp_rad: [T; J],
    amp_w: [T; J],
    amp_w2: [T; J],
}

impl<const J: usize> Reference<J> {
    /// This reference prepared for [`TickReference::sample_us`].
    pub fn ticked<T: Real>(&self) -> TickReference<T, J> {
        let turn = 18_446_744_073_709_551_616.0; // 2^64
        let fixed = |turns: f64| {
            let f = turns - libm::floor(turns);
            libm::round(f * turn) as u64
        };
        TickReference {
            turns_per_us: self.joints.map(|s| fixed(s.omega_rad_s / TAU * 1e-6)),
            phase0: self.joints.map(|s| fixed(s.phase_rad / TAU)),
            offset_rad: self.joints.map(|s| T::lit(s.offset_rad)),
            amp_rad: self.joints.map(|s| T::lit(s.amplitude_rad)),
            amp_w: self.joints.map(|s| T::lit(s.amplitude_rad * s.omega_rad_s)),
            amp_w2: self
                .joints
                .map(|s| T::lit(s.amplitude_rad * s.omega_rad_s * s.omega_rad_s)),
        }
    }
}

impl<T: Real, const J: usize> TickReference<T, J> {
    /// Samples at `t_us` microseconds.
    pub fn sample_us(&self, t_us: u64) -> RefSample<T, J> {
        let mut r = RefSample {
            q_rad: [T::zero(); J],
            q_dot_rad_s: [T::zero(); J],
            q_ddot_rad_s2: [T::zero(); J],
        };
        for i in 0..J {
            let turns = t_us
                .wrapping_mul(self.turns_per_us[i])
                .wrapping_add(self.phase0[i]);
            let (sn, cs) = T::turns_to_rad(turns).sin_cos_2pi();
            r.q_rad[i] = self.offset_rad[i] + self.amp_rad[i] * sn;
            r.q_dot_rad_s[i] = self.amp_w[i] * cs;
            r.q_ddot_rad_s2[i] = -self.amp_w2[i] * sn;
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_reference_and_derivatives() {
        let r = Reference::paper();
        for &t in &[0.0, 1.3, 17.9] {
            let s: RefSample<f64, 2> = r.sample(t);
            assert!((s.q_rad[0] - (0.3 * t).sin()).abs() < 1e-12);
            assert!((s.q_rad[1] - 2.0 * (0.3 * t).cos()).abs() < 1e-12);
            assert!((s.q_dot_rad_s[1] + 0.6 * (0.3 * t).sin()).abs() < 1e-12);
            assert!((s.q_ddot_rad_s2[0] + 0.09 * (0.3 * t).sin()).abs() < 1e-12);
        }
    }

    #[test]
    fn f32_sin_cos_polynomial_is_accurate_to_f32_rounding() {
        for k in 0..100_000 {
            let x = k as f64 * (core::f64::consts::TAU / 100_000.0);
            let (s, c) = (x as f32).sin_cos_2pi();
            let xr = f64::from(x as f32);
            assert!((f64::from(s) - xr.sin()).abs() < 2.5e-7, "sin {x}");
            assert!((f64::from(c) - xr.cos()).abs() < 2.5e-7, "cos {x}");
        }
        assert_eq!(
            7.0f32.sin_cos_2pi(),
            nalgebra::ComplexField::sin_cos(7.0f32)
        );
    }

    #[test]
    fn ticked_reference_matches_and_stays_exact_for_years() {
        let r = Reference::paper();
        let t32: TickReference<f32, 2> = r.ticked();
        let t64: TickReference<f64, 2> = r.ticked();
        for &t_us in &[
            0u64,
            1_000,
            1_234_000,
            17_999_000,
            36_000_000_000,
            31_536_000_000_000,
        ] {
            let t = t_us as f64 * 1e-6;
            // Rate rounded to 2^-65 turn/us: after a year (3.2e13 us) 8.5e-7 turn x 2 pi x
            // amplitude 2 = 1.1e-5 rad; within 10 h the f32 phase (3.7e-7 rad x 2) dominates,
            // and f64 (53 phase bits) is limited by the rate: 9.8e-10 turn x 2 pi x 2 = 1.2e-8.
            let year = t_us > 100_000_000_000;
            let tol = if year { 3e-5 } else { 2e-6 };
            let tol64 = if year { 3e-5 } else { 2e-8 };
            let exact = [(0.3 * t).sin(), 2.0 * (0.3 * t).cos()];
            let a = t32.sample_us(t_us);
            let b = t64.sample_us(t_us);
            for i in 0..2 {
                // 24-bit phase: 2 pi / 2^24 = 3.7e-7 rad, times the amplitude 2.
                assert!(
                    (f64::from(a.q_rad[i]) - exact[i]).abs() < tol,
                    "f32 t={t} joint {i}"
                );
                assert!((b.q_rad[i] - exact[i]).abs() < tol64, "f64 t={t} joint {i}");
            }
            assert!((f64::from(a.q_ddot_rad_s2[0]) + 0.09 * (0.3 * t).sin()).abs() < 1e-6);
        }
    }

    #[test]
    fn f32_reference_stays_accurate_after_ten_hours() {
        let r = Reference::paper();
        let t = 36_000.123;
        let s: RefSample<f32, 2> = r.sample(t);
        assert!((s.q_rad[0] as f64 - (0.3 * t).sin()).abs() < 1e-6);
    }
}
