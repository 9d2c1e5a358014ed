//! The virtual control alpha of \[33\]-\[34\] and its analytic time derivative.
//!
//! For the active bound xi* (xi_2 when e >= 0, xi_1 when e < 0):
//! ```text
//! alpha     = qd_dot - k1 e - k2 e^3/xi*^2 - delta e + K3(e, xi*)
//! delta     = sqrt((xi_1_dot/xi_1)^2 + (xi_2_dot/xi_2)^2 + ka)                        [34]
//! K3        = -k3 sqrt(|xi*|) sig^(1/2)(e)                (corrected, C1: continuous at e = 0)
//! K3        = s k3 sqrt((e^2 + xi*^2)/2),  s = -1 if e >= 0 else +1     (literal [33], E5)
//! ```
//! alpha depends only on (t, e), so alpha_dot is exact: partial derivatives through the bounds
//! and the reference, plus d alpha/de times the measured e_dot. A filtered numerical derivative
//! would add lag and, for the literal form, turn its jump at e = 0 into a spike in the NN input.
//!
//! The corrected term's derivative has an integrable |e|^(-1/2) singularity at e = 0; |e| is
//! floored there (F2). The floor touches alpha_dot only, never alpha or z.

use crate::config::K3Form;
use crate::{BoundSample, Real, sig_half};

/// The gains of \[33\]-\[34\] for one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlphaGains<T> {
    /// k1 > 0, 1/s.
    pub k1: T,
    /// k2 > 0, 1/s.
    pub k2: T,
    /// k3 > 0.
    pub k3: T,
    /// k_a > 0 inside delta \[34\], 1/s^2.
    pub ka: T,
}

/// alpha, its derivative, and the by-products the control law needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alpha<T> {
    /// Virtual control alpha \[33\], rad/s.
    pub alpha: T,
    /// d alpha / dt, rad/s^2 (an input of the RBF network, Z of \[43\]).
    pub alpha_dot: T,
    /// theta of \[27\].
    pub theta: T,
    /// zeta of \[40\]: 1 / xi*^2.
    pub zeta: T,
}

/// Evaluates \[33\]-\[34\] and alpha_dot for one joint.
///
/// `e = q - q_d`, `e_dot = q_dot - q_d_dot` (both measured), `qd_dot`, `qd_ddot` from the
/// reference; `e_floor` is the floor on |e| in the corrected K3 derivative (F2).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn virtual_control<T: Real>(
    g: &AlphaGains<T>,
    form: K3Form,
    e_floor: T,
    e: T,
    e_dot: T,
    qd_dot: T,
    qd_ddot: T,
    b: &BoundSample<T>,
) -> Alpha<T> {
    let two = T::lit(2.0);
    let half = T::lit(0.5);

    let r_lo = b.lo_dot / b.lo;
    let r_hi = b.hi_dot / b.hi;
    let r_lo_dot = (b.lo_ddot * b.lo - b.lo_dot * b.lo_dot) / (b.lo * b.lo);
    let r_hi_dot = (b.hi_ddot * b.hi - b.hi_dot * b.hi_dot) / (b.hi * b.hi);
    let delta = (r_lo * r_lo + r_hi * r_hi + g.ka).root();
    let delta_dot = (r_lo * r_lo_dot + r_hi * r_hi_dot) / delta;

    let positive = e >= T::zero();
    let (xi, xi_dot) = if positive {
        (b.hi, b.hi_dot)
    } else {
        (b.lo, b.lo_dot)
    };
    let inv_xi = T::one() / xi;
    let inv_xi2 = inv_xi * inv_xi;
    let e2 = e * e;
    let e3 = e2 * e;

    let (k3_term, k3_dot) = match form {
        K3Form::Corrected => {
            // |xi*| and its derivative: xi_2 > 0, xi_1 < 0.
            let (abs_xi, abs_xi_dot) = if positive {
                (xi, xi_dot)
            } else {
                (-xi, -xi_dot)
            };
            let sqrt_xi = abs_xi.root();
            let sig = sig_half(e);
            let sqrt_abs_e = e.abs().max_cmp(e_floor).root();
            (
                -g.k3 * sqrt_xi * sig,
                -g.k3 * (sqrt_xi * e_dot / (two * sqrt_abs_e) + sig * abs_xi_dot / (two * sqrt_xi)),
            )
        }
        K3Form::Literal => {
            let s = if positive { -T::one() } else { T::one() };
            let root = ((e2 + xi * xi) * half).root();
            (
                s * g.k3 * root,
                s * g.k3 * (e * e_dot + xi * xi_dot) / (two * root),
            )
        }
    };

    let alpha = qd_dot - g.k1 * e - g.k2 * e3 * inv_xi2 - delta * e + k3_term;
    let alpha_dot = qd_ddot
        - g.k1 * e_dot
        - g.k2 * (T::lit(3.0) * e2 * e_dot * inv_xi2 - two * e3 * xi_dot * inv_xi2 * inv_xi)
        - delta_dot * e
        - delta * e_dot
        + k3_dot;

    Alpha {
        alpha,
        alpha_dot,
        theta: e * inv_xi,
        zeta: inv_xi2,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BoundParams;

    const G: AlphaGains<f64> = AlphaGains {
        k1: 2.0,
        k2: 2.0,
        k3: 2.0,
        ka: 0.5,
    };

    fn alpha_at(form: K3Form, t: f64, e: f64, e_dot: f64) -> Alpha<f64> {
        let b = BoundParams::<f64>::paper().sample(t);
        // Reference q_d = sin(0.3 t): qd_dot = 0.3 cos, qd_ddot = -0.09 sin.
        virtual_control(
            &G,
            form,
            1e-12,
            e,
            e_dot,
            0.3 * (0.3 * t).cos(),
            -0.09 * (0.3 * t).sin(),
            &b,
        )
    }

    #[test]
    fn corrected_alpha_matches_hand_computation_at_t0() {
        // t = 0: xi = +-1, xi_dot = -+0.92, delta = sqrt(0.92^2 + 0.92^2 + 0.5).
        let delta = (2.0 * 0.92f64 * 0.92 + 0.5).sqrt();
        let e = 0.2;
        let a = alpha_at(K3Form::Corrected, 0.0, e, 0.0);
        let expect = 0.3 - 2.0 * e - 2.0 * e * e * e - delta * e - 2.0 * 1.0 * e.sqrt();
        assert!(
            (a.alpha - expect).abs() < 1e-14,
            "{} vs {}",
            a.alpha,
            expect
        );
        assert_eq!(a.theta, 0.2);
        assert_eq!(a.zeta, 1.0);
        // Negative error: xi_1 = -1, K3 = -k3 * 1 * (-sqrt(0.2)).
        let a = alpha_at(K3Form::Corrected, 0.0, -e, 0.0);
        let expect = 0.3 + 2.0 * e + 2.0 * e * e * e + delta * e + 2.0 * e.sqrt();
        assert!((a.alpha - expect).abs() < 1e-14);
        assert!((a.theta - 0.2).abs() < 1e-15);
    }

    #[test]
    fn literal_alpha_matches_hand_computation_and_jumps_at_zero() {
        let a_pos = alpha_at(K3Form::Literal, 0.0, 0.0, 0.0);
        let a_neg = alpha_at(K3Form::Literal, 0.0, -1e-300, 0.0);
        // K3 = -+ k3 sqrt(xi^2 / 2) = -+ sqrt(2) at e = 0 with |xi| = 1: a jump of 2 sqrt(2).
        assert!((a_pos.alpha - (0.3 - 2f64.sqrt())).abs() < 1e-14);
        assert!((a_neg.alpha - a_pos.alpha - 2.0 * 2f64.sqrt()).abs() < 1e-12);
        // The corrected form is continuous there.
        let c_pos = alpha_at(K3Form::Corrected, 0.0, 0.0, 0.0);
        let c_neg = alpha_at(K3Form::Corrected, 0.0, -1e-300, 0.0);
        assert!((c_pos.alpha - c_neg.alpha).abs() < 1e-140);
    }

    /// alpha_dot must be the total derivative of alpha along a trajectory e(t).
    #[test]
    fn alpha_dot_is_the_time_derivative_of_alpha() {
        for form in [K3Form::Corrected, K3Form::Literal] {
            for &(t0, e0, e_dot) in &[(0.3, 0.15, -0.4), (1.7, -0.05, 0.2), (4.0, 0.03, 0.01)] {
                let h = 1e-6;
                let a_p = alpha_at(form, t0 + h, e0 + e_dot * h, e_dot).alpha;
                let a_m = alpha_at(form, t0 - h, e0 - e_dot * h, e_dot).alpha;
                let numeric = (a_p - a_m) / (2.0 * h);
                let analytic = alpha_at(form, t0, e0, e_dot).alpha_dot;
                assert!(
                    (numeric - analytic).abs() < 1e-6 * (1.0 + analytic.abs()),
                    "{form:?} t={t0} e={e0}: numeric {numeric} analytic {analytic}"
                );
            }
        }
    }

    #[test]
    fn e_floor_bounds_the_corrected_derivative_at_zero() {
        let b = BoundParams::<f64>::paper().sample(1.0);
        let a = virtual_control(&G, K3Form::Corrected, 1e-4, 0.0, 1.0, 0.0, 0.0, &b);
        assert!(a.alpha_dot.is_finite());
        // -k3 sqrt(xi) e_dot / (2 sqrt(1e-4)) dominates: about -100 sqrt(xi).
        assert!(
            a.alpha_dot < -50.0 && a.alpha_dot > -200.0,
            "{}",
            a.alpha_dot
        );
    }
}
