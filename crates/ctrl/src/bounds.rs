//! Prescribed performance bounds and the error transformation, equations \[25\]-\[28\].
//!
//! ```text
//! xi_1(t) = -(rho_0,1 - rho_inf,1) exp(-kb_1 t) - rho_inf,1        (lower bound, always < 0)
//! xi_2(t) =  (rho_0,2 - rho_inf,2) exp(-kb_2 t) + rho_inf,2        (upper bound, always > 0)
//! theta   = e / xi_2  if e >= 0,   e / xi_1  if e < 0              ([26]-[28]; in [0, 1) inside)
//! ```
//! The paper writes the decay rate as `k_ji`, which clashes with the gains of \[33\]; here it is `kb`
//! (docs/EQUATIONS.md, A3 for the sign of xi_1).

use crate::Real;

/// The six constants of one joint's funnel \[25\]. All are positive and `rho_inf < rho_0`
/// (checked by [`crate::Config::validate`]).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct BoundParams<T> {
    /// |xi_1(0)|, rad.
    pub rho0_lo_rad: T,
    /// |xi_1(inf)|, rad.
    pub rho_inf_lo_rad: T,
    /// Decay rate of the lower bound, 1/s.
    pub kb_lo: T,
    /// xi_2(0), rad.
    pub rho0_hi_rad: T,
    /// xi_2(inf), rad.
    pub rho_inf_hi_rad: T,
    /// Decay rate of the upper bound, 1/s.
    pub kb_hi: T,
}

/// Both bounds and their first two time derivatives at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoundSample<T> {
    /// xi_1(t) < 0, rad.
    pub lo: T,
    /// d xi_1 / dt, rad/s.
    pub lo_dot: T,
    /// d^2 xi_1 / dt^2, rad/s^2.
    pub lo_ddot: T,
    /// xi_2(t) > 0, rad.
    pub hi: T,
    /// d xi_2 / dt, rad/s.
    pub hi_dot: T,
    /// d^2 xi_2 / dt^2, rad/s^2.
    pub hi_ddot: T,
}

impl<T: Real> BoundParams<T> {
    /// Section 4.2 of the paper: `xi = +-(0.92 e^-t + 0.08)` (rho_0 = 1, rho_inf = 0.08, kb = 1).
    pub fn paper() -> Self {
        Self {
            rho0_lo_rad: T::one(),
            rho_inf_lo_rad: T::lit(0.08),
            kb_lo: T::one(),
            rho0_hi_rad: T::one(),
            rho_inf_hi_rad: T::lit(0.08),
            kb_hi: T::one(),
        }
    }

    /// Samples the bounds at `t_s`. Times before zero are treated as zero (the funnel starts at
    /// its widest); for large `t_s` the exponential saturates at zero, so long runs in `f32` are
    /// safe.
    #[inline]
    pub fn sample(&self, t_s: T) -> BoundSample<T> {
        let t = t_s.max_cmp(T::zero());
        let a_lo = (self.rho0_lo_rad - self.rho_inf_lo_rad) * (-self.kb_lo * t).exp_nonpos();
        let a_hi = if self.kb_hi == self.kb_lo {
            (self.rho0_hi_rad - self.rho_inf_hi_rad) / (self.rho0_lo_rad - self.rho_inf_lo_rad)
                * a_lo
        } else {
            (self.rho0_hi_rad - self.rho_inf_hi_rad) * (-self.kb_hi * t).exp_nonpos()
        };
        BoundSample {
            lo: -a_lo - self.rho_inf_lo_rad,
            lo_dot: self.kb_lo * a_lo,
            lo_ddot: -self.kb_lo * self.kb_lo * a_lo,
            hi: a_hi + self.rho_inf_hi_rad,
            hi_dot: -self.kb_hi * a_hi,
            hi_ddot: self.kb_hi * self.kb_hi * a_hi,
        }
    }
}

impl<T: Real> BoundSample<T> {
    /// The active bound xi* and its derivative for error `e` (\[27\]-\[28\]: H = 1 when e >= 0).
    #[inline]
    pub fn active(&self, e: T) -> (T, T) {
        if e >= T::zero() {
            (self.hi, self.hi_dot)
        } else {
            (self.lo, self.lo_dot)
        }
    }

    /// theta of \[27\]: `e / xi*`, non-negative, below one exactly when `lo < e < hi`.
    #[inline]
    pub fn theta(&self, e: T) -> T {
        e / self.active(e).0
    }

    /// Signed distance from `e` to the nearer bound, rad (negative when outside).
    #[inline]
    pub fn margin(&self, e: T) -> T {
        (self.hi - e).min_cmp(e - self.lo)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_bounds_match_hand_values() {
        let b = BoundParams::<f64>::paper();
        let s0 = b.sample(0.0);
        assert_eq!(s0.hi, 1.0);
        assert_eq!(s0.lo, -1.0);
        assert!((s0.hi_dot + 0.92).abs() < 1e-15);
        assert!((s0.lo_dot - 0.92).abs() < 1e-15);
        let s2 = b.sample(2.0);
        let a = 0.92 * (-2.0f64).exp();
        assert!((s2.hi - (a + 0.08)).abs() < 1e-15);
        assert!((s2.lo + (a + 0.08)).abs() < 1e-15);
        assert!((s2.hi_ddot - a).abs() < 1e-15);
        assert!((s2.lo_ddot + a).abs() < 1e-15);
    }

    #[test]
    fn bounds_saturate_for_long_runs_in_f32() {
        let b = BoundParams::<f32>::paper();
        let s = b.sample(3.6e6);
        assert_eq!(s.hi, 0.08);
        assert_eq!(s.lo, -0.08);
        assert_eq!(s.hi_dot, 0.0);
        assert!(b.sample(-5.0).hi == 1.0);
    }

    #[test]
    fn distinct_decay_rates_use_their_own_exponential() {
        let b = BoundParams {
            rho0_lo_rad: 0.5,
            rho_inf_lo_rad: 0.1,
            kb_lo: 2.0,
            rho0_hi_rad: 1.0,
            rho_inf_hi_rad: 0.05,
            kb_hi: 0.5,
        };
        let s = b.sample(1.0);
        assert!((s.lo - (-0.4 * (-2.0f64).exp() - 0.1)).abs() < 1e-15);
        assert!((s.hi - (0.95 * (-0.5f64).exp() + 0.05)).abs() < 1e-15);
    }

    #[test]
    fn theta_is_below_one_exactly_inside() {
        let s = BoundParams::<f64>::paper().sample(0.0);
        assert_eq!(s.theta(0.5), 0.5);
        assert_eq!(s.theta(-0.25), 0.25);
        assert_eq!(s.theta(0.0), 0.0);
        assert!(s.theta(1.5) > 1.0);
        assert!(s.margin(0.9) > 0.0 && s.margin(-1.1) < 0.0);
    }
}
