//! The actual control law \[49\] and the actuator command of \[15\], \[20\].
//!
//! ```text
//! tau_hat = -k4 z - h_hat - zeta e - f_hat^2 z / sqrt(f_hat^2 z^2 + epsilon^2) - k5 z^3 - k6 sig^(1/2)(z)
//! v       = lambda_hat * tau_hat      (sent identically to every drive of the joint, [15])
//! ```
//! Only f_hat^2 enters: the network acts as an adaptive robust gain on a smoothed sign(z), not
//! as a feedforward that cancels the dynamics (docs/EQUATIONS.md, note under \[50\]).
//!
//! F1 (sampled-data fix, docs/EQUATIONS.md, D): sig^(1/2)(z) has unbounded gain at z = 0, which
//! a sampled loop cannot follow; inside |z| < w^2 it is replaced by the line z / w, continuous at
//! the edge, with w = beta * T * lambda_hat so the added loop gain is bounded whatever the period
//! and lambda_hat are.

use crate::{Real, sig_half};

/// Gains of \[49\] for one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LawGains<T> {
    /// k4 > 1/2.
    pub k4: T,
    /// k5 > 1/2.
    pub k5: T,
    /// k6 > 0.
    pub k6: T,
    /// epsilon > 0.
    pub epsilon: T,
}

/// sig^(1/2)(z), linearised inside |z| < w^2 when `w > 0` (F1).
#[inline]
pub fn sig_half_layered<T: Real>(z: T, w: T) -> T {
    if w > T::zero() && z.abs() < w * w {
        z / w
    } else {
        sig_half(z)
    }
}

/// tau_hat of \[49\] for one joint. `layer_w` is the F1 width (0 for the paper's law).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn tau_hat<T: Real>(g: &LawGains<T>, z: T, e: T, zeta: T, h_hat: T, f_hat: T, layer_w: T) -> T {
    let f2 = f_hat * f_hat;
    let robust = f2 * z / (f2 * z * z + g.epsilon * g.epsilon).root();
    -g.k4 * z - h_hat - zeta * e - robust - g.k5 * z * z * z - g.k6 * sig_half_layered(z, layer_w)
}

/// The command v_i = lambda_hat_i tau_hat_i of \[20\], the same for every drive of joint i \[15\].
#[inline]
pub fn command<T: Real>(lambda_hat: T, tau_hat: T) -> T {
    lambda_hat * tau_hat
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: LawGains<f64> = LawGains {
        k4: 2.0,
        k5: 2.0,
        k6: 2.0,
        epsilon: 0.01,
    };

    #[test]
    fn tau_hat_matches_hand_computation() {
        let (z, e, zeta, h, f) = (0.25, 0.1, 4.0, 0.3, 1.5);
        let robust = 2.25 * z / (2.25 * z * z + 1e-4f64).sqrt();
        let expect = -2.0 * z - h - zeta * e - robust - 2.0 * z * z * z - 2.0 * z.sqrt();
        assert!((tau_hat(&G, z, e, zeta, h, f, 0.0) - expect).abs() < 1e-14);
        // Only f_hat^2 matters.
        assert_eq!(
            tau_hat(&G, z, e, zeta, h, f, 0.0),
            tau_hat(&G, z, e, zeta, h, -f, 0.0)
        );
        assert_eq!(command(0.5, 3.0), 1.5);
    }

    #[test]
    fn boundary_layer_is_continuous_and_linear_inside() {
        let w = 0.04f64; // beta 80 * T 1e-3 * lambda_hat 0.5
        let edge: f64 = w * w;
        assert!((sig_half_layered(edge * (1.0 - 1e-12), w) - sig_half(edge)).abs() < 1e-12);
        assert_eq!(sig_half_layered(edge / 2.0, w), edge / 2.0 / w);
        assert_eq!(sig_half_layered(-0.09, w), -0.3);
        assert_eq!(sig_half_layered(0.0009, 0.0), 0.03);
    }
}
