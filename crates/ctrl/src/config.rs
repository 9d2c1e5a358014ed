//! Controller configuration and its validation.
//!
//! Gains are per joint, named as in the paper (section 4.2 values in [`Config::paper`]).
//! Everything is checked once, in [`Config::validate`]; the control period never re-checks.
//! Where the paper is silent, the defaults follow docs/EQUATIONS.md (A10, A12, A14, section D).

use core::fmt;

use crate::virtual_control::AlphaGains;
use crate::{BoundParams, Real};

/// Which k3 term of \[33\] to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "lowercase"))]
pub enum K3Form {
    /// `-k3 sqrt(|xi*|) sig^(1/2)(e)`: the tight AM-GM bound of \[36\]-\[37\] (correction C1). The
    /// paper's proof is unchanged and alpha is continuous at e = 0.
    Corrected,
    /// `-+k3 sqrt(e^2/2 + xi*^2/2)` as printed: discontinuous at e = 0 (erratum E5); kept for
    /// comparison.
    Literal,
}

/// Gains and initial estimates of one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct JointConfig<T> {
    /// k1 > 0 of \[33\], 1/s.
    pub k1: T,
    /// k2 > 0 of \[33\].
    pub k2: T,
    /// k3 > 0 of \[33\].
    pub k3: T,
    /// k_a > 0 of \[34\].
    pub ka: T,
    /// k4 > 1/2 of \[49\].
    pub k4: T,
    /// k5 > 1/2 of \[49\].
    pub k5: T,
    /// k6 > 0 of \[49\].
    pub k6: T,
    /// Smoothing constant epsilon > 0 of \[49\].
    pub epsilon: T,
    /// Adaptation gain c >= 0 of \[45\] (0 freezes lambda_hat).
    pub c: T,
    /// Gain of \[46\] on h_hat, >= 0 (the paper's unit gain; 0 freezes h_hat).
    pub h_gain: T,
    /// NN learning rate Q_i >= 0 of \[50\] (Q_i = q I).
    pub nn_gain: T,
    /// sigma-modification constant m_i >= 0 of \[50\].
    pub sigma_mod: T,
    /// lambda_hat(0) > 0 (1 / number of drives is the healthy value).
    pub lambda_hat0: T,
    /// h_hat(0), Nm.
    pub h_hat0: T,
    /// The prescribed bounds of \[25\].
    pub bounds: BoundParams<T>,
}

/// The whole controller configuration for `J` joints. Read from a scenario's `[controller]`
/// table (feature `serde`), where the joints are `[[controller.joint]]` and the period comes from
/// the run's control rate.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize))]
#[cfg_attr(
    feature = "serde",
    serde(
        deny_unknown_fields,
        bound(
            deserialize = "T: serde::Deserialize<'de> + Default, [JointConfig<T>; J]: serde::Deserialize<'de>"
        )
    )
)]
pub struct Config<T, const J: usize> {
    /// Nominal control period, s: the adaptive laws are integrated with it (forward Euler).
    #[cfg_attr(feature = "serde", serde(skip))]
    pub dt_s: T,
    /// k3 term of \[33\].
    pub k3_form: K3Form,
    /// Per-joint gains.
    #[cfg_attr(feature = "serde", serde(rename = "joint"))]
    pub joints: [JointConfig<T>; J],
    /// F1: boundary layer on sig^(1/2)(z) of width `beta * dt * lambda_hat` (None: the paper's
    /// law unchanged, which chatters when sampled).
    #[cfg_attr(feature = "serde", serde(default))]
    pub boundary_layer_beta: Option<T>,
    /// F2: floor on |e| inside alpha_dot's corrected k3 term, rad (> 0).
    pub alpha_dot_e_floor_rad: T,
    /// F3: largest change of lambda_hat in one period, as a fraction of lambda_hat (None: no
    /// clamp).
    #[cfg_attr(feature = "serde", serde(default))]
    pub lambda_step_frac: Option<T>,
    /// F4: boundary layer on the robust term of \[49\]: epsilon is widened to at least
    /// `beta_r * dt * lambda_hat * f_hat^2`, so that term's gain at z = 0 stays below
    /// 1 / (beta_r dt) (None: the paper's epsilon alone).
    #[cfg_attr(feature = "serde", serde(default))]
    pub robust_layer_beta: Option<T>,
    /// R1: projection of lambda_hat onto \[min, max\] (the paper has none, E12).
    #[cfg_attr(feature = "serde", serde(default))]
    pub lambda_range: Option<(T, T)>,
    /// R1: projection of h_hat onto \[min, max\], Nm.
    #[cfg_attr(feature = "serde", serde(default))]
    pub h_hat_range_nm: Option<(T, T)>,
    /// R2: leakage (sigma-modification) of lambda_hat and h_hat towards their initial values,
    /// 1/s (None: none).
    #[cfg_attr(feature = "serde", serde(default))]
    pub leakage_per_s: Option<T>,
    /// R3: dead-zone on z, rad/s: lambda_hat, h_hat and W_hat adapt on z less it (0 while
    /// |z| <= dead-zone; None: none).
    #[cfg_attr(feature = "serde", serde(default))]
    pub dead_zone_rad_s: Option<T>,
    /// R4: conditional integration: while the command is at a drive's limit
    /// ([`crate::Controller::set_command_limits`]), no estimate integrates in the direction that
    /// deepens the saturation.
    #[cfg_attr(feature = "serde", serde(default))]
    pub anti_windup: bool,
}

impl<T: Real> JointConfig<T> {
    /// Section 4.2 of the paper for joint `i` (0-based; Q_1 = 0.16, Q_2 = 0.3), with the choices
    /// of docs/EQUATIONS.md section 6 for what it leaves out.
    pub fn paper(i: usize) -> Self {
        let two = T::lit(2.0);
        Self {
            k1: two,
            k2: two,
            k3: two,
            ka: T::lit(0.5),
            k4: two,
            k5: two,
            k6: two,
            epsilon: T::lit(0.01),
            c: T::one(),
            h_gain: T::one(),
            nn_gain: if i == 0 { T::lit(0.16) } else { T::lit(0.3) },
            sigma_mod: T::lit(0.01),
            lambda_hat0: T::lit(0.5),
            h_hat0: T::zero(),
            bounds: BoundParams::paper(),
        }
    }

    pub(crate) fn alpha_gains(&self) -> AlphaGains<T> {
        AlphaGains {
            k1: self.k1,
            k2: self.k2,
            k3: self.k3,
            ka: self.ka,
        }
    }
}

impl<T: Real> Config<T, 2> {
    /// The paper's two-joint controller at period `dt_s`, with the sampled-data options F1-F4 and
    /// the guards R1, R2 and R4 on as in `scenarios/paper.toml` (R3 needs a noise figure: off).
    pub fn paper(dt_s: f64) -> Self {
        Self {
            dt_s: T::lit(dt_s),
            k3_form: K3Form::Corrected,
            joints: [JointConfig::paper(0), JointConfig::paper(1)],
            boundary_layer_beta: Some(T::lit(80.0)),
            alpha_dot_e_floor_rad: T::lit(1e-4),
            lambda_step_frac: Some(T::lit(0.1)),
            robust_layer_beta: Some(T::lit(80.0)),
            lambda_range: Some((T::lit(0.1), T::lit(6.0))),
            h_hat_range_nm: Some((T::lit(-10.0), T::lit(10.0))),
            leakage_per_s: Some(T::lit(1e-3)),
            dead_zone_rad_s: None,
            anti_windup: true,
        }
    }
}

impl<T: Real> JointConfig<T> {
    /// The same gains in another scalar type.
    pub fn cast<U: Real>(&self) -> JointConfig<U> {
        let c = |x: T| U::lit(x.to_f64());
        let b = &self.bounds;
        JointConfig {
            k1: c(self.k1),
            k2: c(self.k2),
            k3: c(self.k3),
            ka: c(self.ka),
            k4: c(self.k4),
            k5: c(self.k5),
            k6: c(self.k6),
            epsilon: c(self.epsilon),
            c: c(self.c),
            h_gain: c(self.h_gain),
            nn_gain: c(self.nn_gain),
            sigma_mod: c(self.sigma_mod),
            lambda_hat0: c(self.lambda_hat0),
            h_hat0: c(self.h_hat0),
            bounds: BoundParams {
                rho0_lo_rad: c(b.rho0_lo_rad),
                rho_inf_lo_rad: c(b.rho_inf_lo_rad),
                kb_lo: c(b.kb_lo),
                rho0_hi_rad: c(b.rho0_hi_rad),
                rho_inf_hi_rad: c(b.rho_inf_hi_rad),
                kb_hi: c(b.kb_hi),
            },
        }
    }
}

impl<T: Real, const J: usize> Config<T, J> {
    /// The same configuration in another scalar type (the host builds it in `f64` and runs the
    /// MCU's `f32` from it).
    pub fn cast<U: Real>(&self) -> Config<U, J> {
        let c = |x: T| U::lit(x.to_f64());
        Config {
            dt_s: c(self.dt_s),
            k3_form: self.k3_form,
            joints: self.joints.map(|j| j.cast()),
            boundary_layer_beta: self.boundary_layer_beta.map(c),
            alpha_dot_e_floor_rad: c(self.alpha_dot_e_floor_rad),
            lambda_step_frac: self.lambda_step_frac.map(c),
            robust_layer_beta: self.robust_layer_beta.map(c),
            lambda_range: self.lambda_range.map(|(a, b)| (c(a), c(b))),
            h_hat_range_nm: self.h_hat_range_nm.map(|(a, b)| (c(a), c(b))),
            leakage_per_s: self.leakage_per_s.map(c),
            dead_zone_rad_s: self.dead_zone_rad_s.map(c),
            anti_windup: self.anti_windup,
        }
    }
}

/// What is wrong with a configuration. Joint numbers in messages count from 1, as in the paper.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ConfigError {
    /// `field` (of `joint`, when per joint) has `value`, which breaks `rule`.
    OutOfRange {
        /// 0-based joint, or None for a global field.
        joint: Option<usize>,
        /// The field's name, as in the scenario file.
        field: &'static str,
        /// The offending value.
        value: f64,
        /// What it must satisfy, e.g. "must be > 0.5".
        rule: &'static str,
    },
    /// The initial error of `joint` lies outside its bounds at t = 0.
    InitialErrorOutsideBounds {
        /// 0-based joint.
        joint: usize,
        /// e(0), rad.
        e_rad: f64,
        /// xi_1(0), rad.
        lo_rad: f64,
        /// xi_2(0), rad.
        hi_rad: f64,
    },
    /// A grid of `levels` per dimension over `dims` dimensions does not give `nodes` nodes.
    RbfSize {
        /// Levels per dimension.
        levels: usize,
        /// Input dimensions (4 J).
        dims: usize,
        /// The compiled node count N.
        nodes: usize,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::OutOfRange {
                joint: Some(j),
                field,
                value,
                rule,
            } => {
                write!(f, "joint {}: {field} = {value} {rule}", j + 1)
            }
            Self::OutOfRange {
                joint: None,
                field,
                value,
                rule,
            } => write!(f, "{field} = {value} {rule}"),
            Self::InitialErrorOutsideBounds {
                joint,
                e_rad,
                lo_rad,
                hi_rad,
            } => write!(
                f,
                "joint {}: initial error {e_rad} rad is outside the prescribed bounds ({lo_rad}, {hi_rad})",
                joint + 1
            ),
            Self::RbfSize {
                levels,
                dims,
                nodes,
            } => write!(
                f,
                "rbf: {levels} levels on {dims} inputs make {levels}^{dims} nodes, but this build has {nodes}"
            ),
        }
    }
}

impl core::error::Error for ConfigError {}

fn check<T: Real>(
    joint: Option<usize>,
    field: &'static str,
    v: T,
    ok: bool,
    rule: &'static str,
) -> Result<(), ConfigError> {
    if ok && v.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            joint,
            field,
            value: v.to_f64(),
            rule,
        })
    }
}

impl<T: Real, const J: usize> Config<T, J> {
    /// Checks every value against the conditions of the paper (k4, k5 > 1/2 for \[55\], all bound
    /// constants positive with rho_inf < rho_0, ...).
    ///
    /// # Errors
    /// The first offending value, named.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let zero = T::zero();
        let half = T::lit(0.5);
        check(None, "dt_s", self.dt_s, self.dt_s > zero, "must be > 0")?;
        check(
            None,
            "alpha_dot_e_floor_rad",
            self.alpha_dot_e_floor_rad,
            self.alpha_dot_e_floor_rad > zero,
            "must be > 0",
        )?;
        if let Some(b) = self.boundary_layer_beta {
            check(None, "boundary_layer_beta", b, b > zero, "must be > 0")?;
        }
        if let Some(b) = self.robust_layer_beta {
            check(None, "robust_layer_beta", b, b > zero, "must be > 0")?;
        }
        if let Some(fr) = self.lambda_step_frac {
            check(None, "lambda_step_frac", fr, fr > zero, "must be > 0")?;
        }
        if let Some((lo, hi)) = self.lambda_range {
            check(None, "lambda_range[1]", lo, lo > zero, "must be > 0")?;
            check(
                None,
                "lambda_range[2]",
                hi,
                hi > lo,
                "must be > lambda_range[1]",
            )?;
        }
        if let Some((lo, hi)) = self.h_hat_range_nm {
            check(None, "h_hat_range_nm[1]", lo, true, "must be finite")?;
            check(
                None,
                "h_hat_range_nm[2]",
                hi,
                hi > lo,
                "must be > h_hat_range_nm[1]",
            )?;
        }
        if let Some(l) = self.leakage_per_s {
            check(None, "leakage_per_s", l, l >= zero, "must be >= 0")?;
            // Euler with a decay rate beyond 1/dt would overshoot home every period.
            check(
                None,
                "leakage_per_s",
                l,
                l * self.dt_s < T::one(),
                "must be < the control rate",
            )?;
        }
        if let Some(d) = self.dead_zone_rad_s {
            check(None, "dead_zone_rad_s", d, d >= zero, "must be >= 0")?;
        }
        for (i, j) in self.joints.iter().enumerate() {
            let inside = |x: T, r: Option<(T, T)>| r.is_none_or(|(lo, hi)| lo <= x && x <= hi);
            if !inside(j.lambda_hat0, self.lambda_range) {
                check(
                    Some(i),
                    "lambda_hat0",
                    j.lambda_hat0,
                    false,
                    "must lie inside lambda_range",
                )?;
            }
            if !inside(j.h_hat0, self.h_hat_range_nm) {
                check(
                    Some(i),
                    "h_hat0",
                    j.h_hat0,
                    false,
                    "must lie inside h_hat_range_nm",
                )?;
            }
            let i = Some(i);
            check(i, "k1", j.k1, j.k1 > zero, "must be > 0")?;
            check(i, "k2", j.k2, j.k2 > zero, "must be > 0")?;
            check(i, "k3", j.k3, j.k3 > zero, "must be > 0")?;
            check(i, "ka", j.ka, j.ka > zero, "must be > 0")?;
            check(i, "k4", j.k4, j.k4 > half, "must be > 0.5")?;
            check(i, "k5", j.k5, j.k5 > half, "must be > 0.5")?;
            check(i, "k6", j.k6, j.k6 > zero, "must be > 0")?;
            check(i, "epsilon", j.epsilon, j.epsilon > zero, "must be > 0")?;
            check(i, "c", j.c, j.c >= zero, "must be >= 0")?;
            check(i, "h_gain", j.h_gain, j.h_gain >= zero, "must be >= 0")?;
            check(i, "nn_gain", j.nn_gain, j.nn_gain >= zero, "must be >= 0")?;
            check(
                i,
                "sigma_mod",
                j.sigma_mod,
                j.sigma_mod >= zero,
                "must be >= 0",
            )?;
            check(
                i,
                "lambda_hat0",
                j.lambda_hat0,
                j.lambda_hat0 > zero,
                "must be > 0",
            )?;
            check(i, "h_hat0", j.h_hat0, true, "must be finite")?;
            let b = &j.bounds;
            check(
                i,
                "bounds.rho_inf_lo_rad",
                b.rho_inf_lo_rad,
                b.rho_inf_lo_rad > zero,
                "must be > 0",
            )?;
            check(
                i,
                "bounds.rho0_lo_rad",
                b.rho0_lo_rad,
                b.rho0_lo_rad > b.rho_inf_lo_rad,
                "must be > bounds.rho_inf_lo_rad",
            )?;
            check(i, "bounds.kb_lo", b.kb_lo, b.kb_lo > zero, "must be > 0")?;
            check(
                i,
                "bounds.rho_inf_hi_rad",
                b.rho_inf_hi_rad,
                b.rho_inf_hi_rad > zero,
                "must be > 0",
            )?;
            check(
                i,
                "bounds.rho0_hi_rad",
                b.rho0_hi_rad,
                b.rho0_hi_rad > b.rho_inf_hi_rad,
                "must be > bounds.rho_inf_hi_rad",
            )?;
            check(i, "bounds.kb_hi", b.kb_hi, b.kb_hi > zero, "must be > 0")?;
        }
        Ok(())
    }
}

impl<T: Real, const J: usize> Config<T, J> {
    /// Checks that the initial error `e0_rad` lies strictly inside the bounds at t = 0, the
    /// paper's requirement for prescribed performance.
    ///
    /// # Errors
    /// [`ConfigError::InitialErrorOutsideBounds`] for the first joint outside.
    pub fn check_initial_error(&self, e0_rad: &[T; J]) -> Result<(), ConfigError> {
        for (i, (j, e)) in self.joints.iter().zip(e0_rad).enumerate() {
            let b = j.bounds.sample(T::zero());
            if !(e.is_finite() && b.lo < *e && *e < b.hi) {
                return Err(ConfigError::InitialErrorOutsideBounds {
                    joint: i,
                    e_rad: e.to_f64(),
                    lo_rad: b.lo.to_f64(),
                    hi_rad: b.hi.to_f64(),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cast_round_trips_through_f32() {
        let c = Config::<f64, 2>::paper(1e-3);
        let back: Config<f64, 2> = c.cast::<f32>().cast();
        assert_eq!(back.joints[1].nn_gain, 0.3f32 as f64);
        assert_eq!(back.joints[0].k4, 2.0);
        assert_eq!(back.k3_form, c.k3_form);
    }

    #[test]
    fn paper_config_is_valid() {
        Config::<f64, 2>::paper(1e-3).validate().unwrap();
        Config::<f32, 2>::paper(1e-3).validate().unwrap();
    }

    #[test]
    fn bad_values_are_named() {
        type Case = (&'static str, fn(&mut Config<f64, 2>), &'static str);
        let cases: [Case; 6] = [
            (
                "k4",
                |c| c.joints[1].k4 = 0.5,
                "joint 2: k4 = 0.5 must be > 0.5",
            ),
            (
                "k1",
                |c| c.joints[0].k1 = -1.0,
                "joint 1: k1 = -1 must be > 0",
            ),
            (
                "rho0",
                |c| c.joints[0].bounds.rho0_hi_rad = 0.05,
                "joint 1: bounds.rho0_hi_rad = 0.05 must be > bounds.rho_inf_hi_rad",
            ),
            ("dt", |c| c.dt_s = 0.0, "dt_s = 0 must be > 0"),
            (
                "nan",
                |c| c.joints[0].epsilon = f64::NAN,
                "joint 1: epsilon = NaN must be > 0",
            ),
            (
                "range",
                |c| c.lambda_range = Some((2.0, 1.0)),
                "lambda_range[2] = 1 must be > lambda_range[1]",
            ),
        ];
        for (name, mutate, msg) in cases {
            let mut c = Config::<f64, 2>::paper(1e-3);
            mutate(&mut c);
            let err = c.validate().unwrap_err();
            assert_eq!(format!("{err}"), msg, "case {name}");
        }
    }
}
