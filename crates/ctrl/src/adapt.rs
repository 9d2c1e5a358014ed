//! Adaptive laws \[45\], \[46\], \[50\], integrated once per control period (forward Euler with the
//! nominal period; docs/EQUATIONS.md, D found higher-order schemes change nothing measurable),
//! and the guards beyond the paper that keep them bounded (docs/EQUATIONS.md, R1-R4).
//!
//! ```text
//! lambda_hat_dot = -c z tau_hat                [45]   (fault-compensating gain, 1/d_i ideally)
//! h_hat_dot      = h_gain z                    [46]   (stuck-torque estimate; paper: h_gain = 1)
//! W_hat_dot      = Q (z S(Z) - m W_hat)        [50]   (sigma-modification)
//! ```
//! The paper gives lambda_hat neither a bound nor a projection (E12) and with \[45\] it only grows.
//! F3 clamps one period's change to a fraction of lambda_hat (a violent start otherwise raises it
//! by ~4 in one tick). The guards: R1 projection of lambda_hat and h_hat onto configured
//! intervals, R2 leakage (sigma-modification) of both towards their initial values, R3 a dead-zone
//! on z (inside it the laws see z = 0), R4 conditional integration while the command is at a
//! drive's limit ([`deepens`]).

use crate::Real;

/// The guards on one joint's lambda_hat and h_hat laws in one period. An absent option is a
/// neutral value (an infinite range, zero leakage), so the period does not branch on options.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Guard<T> {
    /// F3: largest change per period as a fraction of |lambda_hat|.
    pub step_frac: Option<T>,
    /// R1: projection set of lambda_hat (infinite: none).
    pub lambda_range: (T, T),
    /// R1: projection set of h_hat, Nm (infinite: none).
    pub h_range_nm: (T, T),
    /// R2: leakage rate sigma, 1/s (0: none), towards `lambda_home` and `h_home_nm`.
    pub leak_per_s: T,
    /// R2: lambda_hat(0).
    pub lambda_home: T,
    /// R2: h_hat(0), Nm.
    pub h_home_nm: T,
    /// R4: the direction the command is clamped in this period: +1 at the upper limit, -1 at the
    /// lower, 0 not clamped (or anti-windup off).
    pub saturated: T,
}

impl<T: Real> Guard<T> {
    /// No guard at all: the paper's laws.
    pub fn none() -> Self {
        let all = (T::lit(f64::NEG_INFINITY), T::lit(f64::INFINITY));
        Self {
            step_frac: None,
            lambda_range: all,
            h_range_nm: all,
            leak_per_s: T::zero(),
            lambda_home: T::zero(),
            h_home_nm: T::zero(),
            saturated: T::zero(),
        }
    }
}

/// R4: whether a change `dv` of the command deepens a saturation in direction `saturated`
/// (+1, -1, or 0 for none). A change away from the limit is always allowed: the integrator may
/// unwind.
#[inline]
pub fn deepens<T: Real>(dv: T, saturated: T) -> bool {
    dv * saturated > T::zero()
}

/// Clamps `x` into `range` (R1).
#[inline]
pub fn project<T: Real>(x: T, range: (T, T)) -> T {
    x.clamp_cmp(range.0, range.1)
}

/// One Euler step of \[45\] with z the adaptation signal (after the R3 dead-zone), then R2
/// leakage, the F3 clamp, R4 and the R1 projection.
#[inline]
pub fn lambda_step<T: Real>(lambda_hat: T, c: T, z: T, tau_hat: T, dt_s: T, g: &Guard<T>) -> T {
    let mut d = (-c * z * tau_hat - g.leak_per_s * (lambda_hat - g.lambda_home)) * dt_s;
    if let Some(fr) = g.step_frac {
        let lim = fr * lambda_hat.abs();
        d = d.clamp_cmp(-lim, lim);
    }
    // v = lambda_hat tau_hat: the change d moves v by d tau_hat.
    if deepens(d * tau_hat, g.saturated) {
        d = T::zero();
    }
    project(lambda_hat + d, g.lambda_range)
}

/// One Euler step of \[46\] with R2, R4 (v moves by -lambda_hat dh, as tau_hat holds -h_hat) and
/// R1.
#[inline]
pub fn h_step<T: Real>(h_hat: T, gain: T, z: T, dt_s: T, lambda_hat: T, g: &Guard<T>) -> T {
    let mut d = (gain * z - g.leak_per_s * (h_hat - g.h_home_nm)) * dt_s;
    if deepens(-lambda_hat * d, g.saturated) {
        d = T::zero();
    }
    project(h_hat + d, g.h_range_nm)
}

/// `f = w . s` with the weights as they are, then `w += a s`: the inner loop of the NN pass,
/// one sweep over the weights. Four partial sums break the floating-point dependency chain
/// (deterministic, but not bit-identical to a left-to-right sum).
#[inline]
pub fn dot_and_add<T: Real>(w: &mut [T], s: &[T], a: T) -> T {
    let mut f = [T::zero(); 4];
    let mut wc = w.chunks_exact_mut(4);
    let mut sc = s.chunks_exact(4);
    for (wk, sk) in (&mut wc).zip(&mut sc) {
        for l in 0..4 {
            f[l] += wk[l] * sk[l];
            wk[l] += a * sk[l];
        }
    }
    for (wk, sk) in wc.into_remainder().iter_mut().zip(sc.remainder()) {
        f[0] += *wk * *sk;
        *wk += a * *sk;
    }
    (f[0] + f[1]) + (f[2] + f[3])
}

/// [`dot_and_add`] that also returns `|w|^2` of the updated weights: on the host the trace
/// reads |W_hat| every period, and summing the squares while each weight is in a register
/// costs a multiplication and an addition instead of a second sweep over the weights.
#[inline]
pub fn dot_add_square<T: Real>(w: &mut [T], s: &[T], a: T) -> (T, T) {
    let mut f = [T::zero(); 4];
    let mut q = [T::zero(); 4];
    // Chunks of a compile-time length: no per-element bounds checks in the loop.
    let (wc, wr) = w.as_chunks_mut::<4>();
    let (sc, sr) = s.as_chunks::<4>();
    for (wk, sk) in wc.iter_mut().zip(sc) {
        for l in 0..4 {
            f[l] += wk[l] * sk[l];
            wk[l] += a * sk[l];
            q[l] += wk[l] * wk[l];
        }
    }
    for (wk, sk) in wr.iter_mut().zip(sr) {
        f[0] += *wk * *sk;
        *wk += a * *sk;
        q[0] += *wk * *wk;
    }
    fold_lanes(f, q)
}

/// The four partial sums of [`dot_add_square`] folded into its two results, in its order: any
/// sweep that is to give the same bits (`GridBasis::weights_pass_swept`) folds through this.
#[inline(always)]
pub fn fold_lanes<T: Real>(f: [T; 4], q: [T; 4]) -> (T, T) {
    ((f[0] + f[1]) + (f[2] + f[3]), (q[0] + q[2]) + (q[1] + q[3]))
}

/// The weights of one joint as `W_hat = scale * w`, stepped by \[50\]:
/// `W_hat <- b W_hat + a S` with `b = 1 - dt Q m`, `a = dt Q z`.
///
/// The decay b then only changes the scale (`scale' = b scale`, `w' = w + (a / scale') S`), one
/// multiplication per weight fewer; when the scale has decayed below 1/2 it is folded back into
/// the weights (a rare extra pass), so `w` never grows large.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NnStep<T> {
    /// The scale before the step: f_hat = old_scale * (w . S).
    pub old_scale: T,
    /// The scale after it.
    pub new_scale: T,
    /// What to add per unit of S to the stored weights: a / new_scale.
    pub add: T,
}

impl<T: Real> NnStep<T> {
    /// The step for a joint whose weights have `scale`, with error `z`.
    #[inline]
    pub fn new(scale: T, z: T, nn_gain: T, sigma_mod: T, dt_s: T) -> Self {
        let new_scale = scale * (T::one() - nn_gain * sigma_mod * dt_s);
        Self {
            old_scale: scale,
            new_scale,
            add: nn_gain * z * dt_s / new_scale,
        }
    }

    /// Folds a small scale back into the weights; returns the scale to keep.
    #[inline]
    pub fn finish(&self, w: &mut [T]) -> T {
        if self.new_scale < T::lit(0.5) {
            w.iter_mut().for_each(|x| *x *= self.new_scale);
            T::one()
        } else {
            self.new_scale
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One joint's NN pass with a materialised basis, composed as the controller composes it:
    /// returns f_hat_i = W_hat_i^T S(Z) (\[48\], with the weights as they were) and performs one
    /// Euler step of \[50\].
    fn nn_pass<T: Real, const N: usize>(
        w: &mut [T; N],
        scale: &mut T,
        s: &[T; N],
        z: T,
        nn_gain: T,
        sigma_mod: T,
        dt_s: T,
    ) -> T {
        let step = NnStep::new(*scale, z, nn_gain, sigma_mod, dt_s);
        let f = dot_and_add(w, s, step.add);
        *scale = step.finish(w);
        step.old_scale * f
    }

    #[test]
    fn lambda_law_sign_and_clamp() {
        let none = Guard::<f64>::none();
        // z tau_hat < 0 (the usual case: tau_hat opposes z) makes lambda_hat grow.
        assert!((lambda_step(0.5f64, 1.0, 0.2, -3.0, 1e-3, &none) - (0.5 + 0.6e-3)).abs() < 1e-15);
        // F3: at most 10 % of lambda_hat per step.
        let f3 = Guard {
            step_frac: Some(0.1),
            ..none
        };
        assert_eq!(lambda_step(0.5, 1.0, 10.0, -1000.0, 1e-3, &f3), 0.55);
        assert_eq!(lambda_step(0.5, 1.0, 10.0, 1000.0, 1e-3, &f3), 0.45);
        // R1: projection.
        let g1 = Guard {
            lambda_range: (0.4, 2.0),
            ..none
        };
        assert_eq!(lambda_step(0.5, 1.0, 10.0, 1000.0, 1e-3, &g1), 0.4);
        // R2: with z = 0 the leakage alone pulls lambda_hat home: d = -sigma (lambda - home) dt.
        let g2 = Guard {
            leak_per_s: 0.01,
            lambda_home: 0.5,
            ..none
        };
        assert!(
            (lambda_step(2.5, 1.0, 0.0, -3.0, 1e-3, &g2) - (2.5 - 0.01 * 2.0 * 1e-3)).abs() < 1e-15
        );
    }

    #[test]
    fn anti_windup_blocks_only_the_deepening_direction() {
        let none = Guard::<f64>::none();
        let up = Guard {
            saturated: 1.0,
            ..none
        };
        let down = Guard {
            saturated: -1.0,
            ..none
        };
        // tau_hat > 0, v > 0 at its upper limit: lambda_hat may not grow, but may shrink.
        assert_eq!(lambda_step(1.0, 1.0, -0.2, 3.0, 1e-3, &up), 1.0);
        assert!(lambda_step(1.0, 1.0, 0.2, 3.0, 1e-3, &up) < 1.0);
        // At the lower limit the same growth moves v away from it: allowed.
        assert!(lambda_step(1.0, 1.0, -0.2, 3.0, 1e-3, &down) > 1.0);
        // h_hat enters tau_hat with a minus sign: at the upper limit it may not fall.
        assert_eq!(h_step(0.3, 1.0, -0.5, 1e-3, 1.0, &up), 0.3);
        assert!(h_step(0.3, 1.0, 0.5, 1e-3, 1.0, &up) > 0.3);
        assert!(h_step(0.3, 1.0, -0.5, 1e-3, 1.0, &down) < 0.3);
        // R1 on h_hat.
        let g1 = Guard {
            h_range_nm: (-1.0, 1.0),
            ..none
        };
        assert_eq!(h_step(0.9995, 1.0, 2.0, 1e-3, 1.0, &g1), 1.0);
    }

    #[test]
    fn h_and_nn_laws() {
        let none = Guard::<f64>::none();
        assert!((h_step(1.0f64, 1.0, 0.5, 1e-3, 1.0, &none) - 1.0005).abs() < 1e-15);
        // Six nodes: exercises both the 4-wide chunks and the remainder.
        let s = [0.5f64, 1.0, 0.25, 0.0, 0.8, 0.1];
        let w0 = [1.0f64, -0.5, 0.2, 0.3, -0.1, 2.0];
        let mut w = w0;
        let (z, q, m, dt) = (2.0, 0.16, 0.01, 1e-3);
        let mut scale = 1.0;
        let f = nn_pass(&mut w, &mut scale, &s, z, q, m, dt);
        let f_expect: f64 = w0.iter().zip(&s).map(|(a, b)| a * b).sum();
        assert!(
            (f - f_expect).abs() < 1e-15,
            "f_hat uses the weights before the update"
        );
        for k in 0..6 {
            // W_hat += dt Q (z s - m W_hat)
            let expect = w0[k] + dt * q * (z * s[k] - m * w0[k]);
            assert!((scale * w[k] - expect).abs() < 1e-15);
        }
        // With a strong decay the scale is folded back into the weights now and then; the
        // product stays W_hat of the plain law.
        let (mut w2, mut sc2, mut reference) = (w0, 1.0, w0);
        for _ in 0..50 {
            nn_pass(&mut w2, &mut sc2, &s, z, q, 100.0, 0.05);
            for k in 0..6 {
                reference[k] += 0.05 * q * (z * s[k] - 100.0 * reference[k]);
            }
        }
        assert!((0.5..=1.0).contains(&sc2), "{sc2}");
        for k in 0..6 {
            assert!((sc2 * w2[k] - reference[k]).abs() < 1e-12 * (1.0 + reference[k].abs()));
        }
    }
}
