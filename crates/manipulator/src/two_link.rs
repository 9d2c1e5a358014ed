//! The paper's planar 2-link arm (section 4.2), with two corrections (docs/EQUATIONS.md section 6):
//! - C2: D_11 carries the factor 2 on m2 l1 lc2 cos q2 (the printed D lacks it, which breaks the
//!   skew-symmetry of D_dot - 2C that the printed C assumes, E6); `d11_coupling` = 1 gives the
//!   literal form as a variant;
//! - E7: G_1 uses m1 lc1 (printed "m1 lc2").
//!
//! ```text
//! D11 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2) + J1 + J2
//! D12 = D21 = m2 lc2^2 + m2 l1 lc2 cos q2 + J2,   D22 = m2 lc2^2 + J2
//! C   = [[-b q2_dot sin q2, -b (q1_dot + q2_dot) sin q2], [b q1_dot sin q2, 0]],  b = m2 l1 lc2
//! G1  = (m1 lc1 + m2 l1) g cos q1 + m2 lc2 g cos(q1 + q2),   G2 = m2 lc2 g cos(q1 + q2)
//! ```

use crate::dynamics::rk4_sum;
use crate::{Dynamics, Real};

/// Physical parameters of the 2-link arm (a scenario's `[plant]`, feature `serde`).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct TwoLinkArm<T> {
    /// Link 1 mass, kg.
    pub m1_kg: T,
    /// Link 2 mass, kg.
    pub m2_kg: T,
    /// Link 1 length, m.
    pub l1_m: T,
    /// Link 2 length, m (kinematics only).
    pub l2_m: T,
    /// Joint 1 to link 1 centre of mass, m.
    pub lc1_m: T,
    /// Joint 2 to link 2 centre of mass, m.
    pub lc2_m: T,
    /// Link 1 inertia about its centre of mass, kg m^2.
    pub j1_kgm2: T,
    /// Link 2 inertia, kg m^2.
    pub j2_kgm2: T,
    /// Gravity, m/s^2.
    pub g_m_s2: T,
    /// Factor on m2 l1 lc2 cos q2 in D11: 2 (physical, C2) or 1 (as printed).
    pub d11_coupling: T,
}

impl<T: Real> TwoLinkArm<T> {
    /// Section 4.2: m = 2 kg, l = 0.5 m, J = 0.125 kg m^2, lc = 0.25 m (unstated: uniform links,
    /// A7), g = 9.81 (A19), D11 with the factor 2.
    pub fn paper() -> Self {
        Self {
            m1_kg: T::lit(2.0),
            m2_kg: T::lit(2.0),
            l1_m: T::lit(0.5),
            l2_m: T::lit(0.5),
            lc1_m: T::lit(0.25),
            lc2_m: T::lit(0.25),
            j1_kgm2: T::lit(0.125),
            j2_kgm2: T::lit(0.125),
            g_m_s2: T::lit(9.81),
            d11_coupling: T::lit(2.0),
        }
    }

    /// Checks that lengths and masses are positive, inertias and gravity non-negative, and
    /// `d11_coupling` in \[0, 2\].
    ///
    /// # Errors
    /// The first offending field.
    pub fn validate(&self) -> Result<(), crate::PlantError> {
        use crate::error::check;
        for (field, v) in [
            ("m1_kg", self.m1_kg),
            ("m2_kg", self.m2_kg),
            ("l1_m", self.l1_m),
            ("l2_m", self.l2_m),
            ("lc1_m", self.lc1_m),
            ("lc2_m", self.lc2_m),
        ] {
            check(field, v.to_f64(), v > T::zero(), "must be > 0")?;
        }
        for (field, v) in [
            ("j1_kgm2", self.j1_kgm2),
            ("j2_kgm2", self.j2_kgm2),
            ("g_m_s2", self.g_m_s2),
        ] {
            check(field, v.to_f64(), v >= T::zero(), "must be >= 0")?;
        }
        let c = self.d11_coupling;
        check(
            "d11_coupling",
            c.to_f64(),
            c >= T::zero() && c <= T::lit(2.0),
            "must be in [0, 2] (2 is physical)",
        )
    }

    /// The same arm with masses and inertias scaled by `k` (for robustness tests).
    pub fn scaled_mass(mut self, k: T) -> Self {
        self.m1_kg *= k;
        self.m2_kg *= k;
        self.j1_kgm2 *= k;
        self.j2_kgm2 *= k;
        self
    }

    /// Tip position (x, y), m: standard planar forward kinematics (the paper's section 4.1 is
    /// wrong and unused, E1).
    pub fn tip_m(&self, q: &[T; 2]) -> (T, T) {
        let q12 = q[0] + q[1];
        (
            self.l1_m * q[0].cos() + self.l2_m * q12.cos(),
            self.l1_m * q[0].sin() + self.l2_m * q12.sin(),
        )
    }

    #[inline(always)]
    fn coeffs(&self) -> (T, T, T) {
        let b = self.m2_kg * self.l1_m * self.lc2_m;
        let a2 = self.m2_kg * self.lc2_m * self.lc2_m + self.j2_kgm2;
        let a1 = self.m1_kg * self.lc1_m * self.lc1_m
            + self.m2_kg * (self.l1_m * self.l1_m + self.lc2_m * self.lc2_m)
            + self.j1_kgm2
            + self.j2_kgm2;
        (a1, a2, b)
    }

    /// The constant products of the model, computed once per integration step.
    #[inline(always)]
    pub fn terms(&self) -> TwoLinkTerms<T> {
        let (a1, a2, b) = self.coeffs();
        TwoLinkTerms {
            a1,
            a2,
            b,
            d11_b: self.d11_coupling * b,
            g1: (self.m1_kg * self.lc1_m + self.m2_kg * self.l1_m) * self.g_m_s2,
            g2: self.m2_kg * self.lc2_m * self.g_m_s2,
        }
    }

    /// q_ddot from the sines and cosines of q1 and q2 already at hand (the plant's fast path).
    #[inline(always)]
    pub fn accel_trig(&self, s1c1: (T, T), s2c2: (T, T), q_dot: &[T; 2], tau: &[T; 2]) -> [T; 2] {
        self.terms().accel(s1c1, s2c2, q_dot, tau)
    }
}

/// Constant products of [`TwoLinkArm`]'s D, C and G.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TwoLinkTerms<T> {
    a1: T,
    a2: T,
    b: T,
    d11_b: T,
    g1: T,
    g2: T,
}

impl<T: Real> TwoLinkTerms<T> {
    /// q_ddot = D^-1 (tau - C q_dot - G), closed form for 2 x 2, from (sin, cos) of q1 and q2.
    #[inline(always)]
    pub fn accel(
        &self,
        (s1, c1): (T, T),
        (s2, c2): (T, T),
        q_dot: &[T; 2],
        tau: &[T; 2],
    ) -> [T; 2] {
        let d11 = self.d11_b.mul_plus(c2, self.a1);
        let d12 = self.b.mul_plus(c2, self.a2);
        let d22 = self.a2;
        let c12 = c1.mul_plus(c2, -(s1 * s2));
        let bs = self.b * s2;
        let g2 = self.g2 * c12;
        let g1 = self.g1.mul_plus(c1, g2);
        let cq1 = -bs * q_dot[1] * q_dot[0] - bs * (q_dot[0] + q_dot[1]) * q_dot[1];
        let cq2 = bs * q_dot[0] * q_dot[0];
        let r1 = tau[0] - cq1 - g1;
        let r2 = tau[1] - cq2 - g2;
        let inv_det = T::one() / d11.mul_plus(d22, -(d12 * d12));
        [
            d22.mul_plus(r1, -(d12 * r2)) * inv_det,
            d11.mul_plus(r2, -(d12 * r1)) * inv_det,
        ]
    }
}

impl<T: Real> Dynamics<T, 2> for TwoLinkArm<T> {
    fn inertia(&self, q: &[T; 2]) -> [[T; 2]; 2] {
        let (a1, a2, b) = self.coeffs();
        let c2 = q[1].cos();
        let d12 = a2 + b * c2;
        [[a1 + self.d11_coupling * b * c2, d12], [d12, a2]]
    }

    fn coriolis(&self, q: &[T; 2], q_dot: &[T; 2]) -> [[T; 2]; 2] {
        let bs = self.m2_kg * self.l1_m * self.lc2_m * q[1].sin();
        [
            [-bs * q_dot[1], -bs * (q_dot[0] + q_dot[1])],
            [bs * q_dot[0], T::zero()],
        ]
    }

    fn gravity(&self, q: &[T; 2]) -> [T; 2] {
        let c12 = (q[0] + q[1]).cos();
        let g2 = self.m2_kg * self.lc2_m * self.g_m_s2 * c12;
        [
            (self.m1_kg * self.lc1_m + self.m2_kg * self.l1_m) * self.g_m_s2 * q[0].cos() + g2,
            g2,
        ]
    }

    #[inline]
    fn accel(&self, q: &[T; 2], q_dot: &[T; 2], tau: &[T; 2]) -> [T; 2] {
        self.accel_trig(q[0].sin_cos(), q[1].sin_cos(), q_dot, tau)
    }

    /// Closed form: with one joint braked the other's row is a scalar equation (no solver on
    /// the MCU).
    fn accel_held(&self, q: &[T; 2], q_dot: &[T; 2], tau: &[T; 2], held: &[bool; 2]) -> [T; 2] {
        let free = match *held {
            [false, false] => return self.accel(q, q_dot, tau),
            [true, true] => return [T::zero(); 2],
            [true, false] => 1,
            [false, true] => 0,
        };
        let (d, c, g) = (self.inertia(q), self.coriolis(q, q_dot), self.gravity(q));
        let r = tau[free] - c[free][0] * q_dot[0] - c[free][1] * q_dot[1] - g[free];
        let mut a = [T::zero(); 2];
        a[free] = r / d[free][free];
        a
    }

    /// RK4 with one `sin_cos` per joint per step: the stage points differ from q by at most
    /// h * |q_dot| (1e-4 rad at 10 kHz and 1 rad/s), so their sines and cosines are rotations of
    /// the base ones by a small angle, evaluated by a Taylor series exact to rounding. This is
    /// most of the simulator's speed; the result agrees with plain RK4 to ~1e-15.
    fn rk4_step(&self, q: &[T; 2], v: &[T; 2], tau: &[T; 2], h: T) -> ([T; 2], [T; 2]) {
        self.rk4_steps(q, v, tau, h, 1)
    }

    /// The period's substeps with one `sin_cos` per joint per period: the sines and cosines of
    /// each new state are those of the previous one rotated by the step's small increment, and
    /// they are recomputed exactly at the start of every period, so rounding cannot accumulate.
    ///
    /// On the host, below about 10 rad/s, the substeps are arranged for an out-of-order CPU
    /// (`two_link/near.rs`: a shorter chain of dependent operations for more of them); the
    /// Cortex-M4F, whose FPU is in order and whose time is the instruction count, runs the
    /// series form.
    fn rk4_steps(&self, q: &[T; 2], v: &[T; 2], tau: &[T; 2], h: T, n: u32) -> ([T; 2], [T; 2]) {
        #[cfg(not(target_arch = "arm"))]
        {
            near::rk4_steps(&self.terms(), q, v, tau, h, n)
        }
        #[cfg(target_arch = "arm")]
        {
            series_steps(&self.terms(), q, v, tau, h, n)
        }
    }
}

#[cfg(not(target_arch = "arm"))]
mod near;

/// `n` RK4 substeps with the sines and cosines rotated by series ([`series_step`]).
#[cfg(any(target_arch = "arm", test))]
fn series_steps<T: Real>(
    terms: &TwoLinkTerms<T>,
    q: &[T; 2],
    v: &[T; 2],
    tau: &[T; 2],
    h: T,
    n: u32,
) -> ([T; 2], [T; 2]) {
    series_steps_from(terms, [q[0].sin_cos(), q[1].sin_cos()], q, v, tau, h, n)
}

/// [`series_steps`] from a state whose sines and cosines are known (`base`).
#[inline(always)]
fn series_steps_from<T: Real>(
    terms: &TwoLinkTerms<T>,
    mut base: [(T, T); 2],
    q: &[T; 2],
    v: &[T; 2],
    tau: &[T; 2],
    h: T,
    n: u32,
) -> ([T; 2], [T; 2]) {
    let (mut q, mut v) = (*q, *v);
    for _ in 0..n {
        (q, v, base) = match series_step(terms, &base, &q, &v, tau, h) {
            Some(next) => next,
            None => general_step(terms, &base, &q, &v, tau, h),
        };
    }
    (q, v)
}

/// The new (q, q_dot) of one RK4 step and the sines and cosines of the new q.
type Step<T> = ([T; 2], [T; 2], [(T, T); 2]);

/// One RK4 step with every rotation by a series, or `None` if an angle was too large for them
/// (beyond 200 rad/s at h = 1e-4 s; then [`general_step`] does the step again). With `sin_cos`
/// kept out of this path the step has 52 moves to and from the stack instead of 268; that
/// measured no faster on the host (0.644 against 0.655 us a period, within the noise), but the
/// M4F's worst control cycle came out 20 instructions lower (9,975 against 9,995 in the variant
/// scenario, fat LTO's inlining elsewhere), and that budget is the tighter one.
#[inline(always)]
fn series_step<T: Real>(
    terms: &TwoLinkTerms<T>,
    base: &[(T, T); 2],
    q0: &[T; 2],
    v: &[T; 2],
    tau: &[T; 2],
    h: T,
) -> Option<Step<T>> {
    let mut small = true;
    let step = offset_step(terms, base, q0, v, tau, h, |sc, d| {
        let a = d.abs();
        small &= a < T::lit(SERIES_LIMIT);
        turn(
            sc,
            if a < T::lit(SHORT_LIMIT) {
                short_series(d)
            } else {
                series(d)
            },
        )
    });
    small.then_some(step)
}

/// [`series_step`] for any angles: the long series, or `sin_cos` where that does not hold.
#[cold]
#[inline(never)]
fn general_step<T: Real>(
    terms: &TwoLinkTerms<T>,
    base: &[(T, T); 2],
    q0: &[T; 2],
    v: &[T; 2],
    tau: &[T; 2],
    h: T,
) -> Step<T> {
    offset_step(terms, base, q0, v, tau, h, rotate)
}

/// Classical RK4 (as [`crate::dynamics::rk4_step_stages`]) with the stage points' sines and
/// cosines those of the step's start rotated by `rot`. The stage points enter only through
/// their offsets from the start, which are the stage velocities times the stage's fraction of h:
/// taken as such, rather than as (q + s v) - q, they do not carry the rounding of q and are two
/// operations shorter on the chain of dependent operations that sets the step's time. (The stages
/// are written here again rather than through `rk4_step_stages` with offsets passed to them:
/// that form gave byte-identical outputs but moved the M4F's worst control cycle in the variant
/// scenario to 10,005 instructions, over the 10,000 budget, through fat LTO; the combination is
/// the shared [`rk4_sum`].)
#[inline(always)]
fn offset_step<T: Real>(
    terms: &TwoLinkTerms<T>,
    base: &[(T, T); 2],
    q: &[T; 2],
    v: &[T; 2],
    tau: &[T; 2],
    h: T,
    mut rot: impl FnMut((T, T), T) -> (T, T),
) -> Step<T> {
    let half = h * T::lit(0.5);
    let sixth = h / T::lit(6.0);
    let add = |x: &[T; 2], k: &[T; 2], s: T| [k[0].mul_plus(s, x[0]), k[1].mul_plus(s, x[1])];
    let mut at =
        |d: [T; 2], v: &[T; 2]| terms.accel(rot(base[0], d[0]), rot(base[1], d[1]), v, tau);
    let a1 = terms.accel(base[0], base[1], v, tau);
    let v2 = add(v, &a1, half);
    let a2 = at([v[0] * half, v[1] * half], &v2);
    let v3 = add(v, &a2, half);
    let a3 = at([v2[0] * half, v2[1] * half], &v3);
    let v4 = add(v, &a3, h);
    let a4 = at([v3[0] * h, v3[1] * h], &v4);
    let (sq, sv) = (rk4_sum(v, &v2, &v3, &v4), rk4_sum(&a1, &a2, &a3, &a4));
    let next = [rot(base[0], sixth * sq[0]), rot(base[1], sixth * sq[1])];
    (
        [sixth.mul_plus(sq[0], q[0]), sixth.mul_plus(sq[1], q[1])],
        [sixth.mul_plus(sv[0], v[0]), sixth.mul_plus(sv[1], v[1])],
        next,
    )
}

/// Below this |d| (2^-10) [`short_series`] is exact to rounding: the first terms it drops,
/// d^6/720 in cos and d^7/5040 in sin, are below 2e-21 relative.
const SHORT_LIMIT: f64 = 0.000_976_562_5;

/// Below this |d| [`series`] is exact to rounding.
const SERIES_LIMIT: f64 = 0.02;

/// (sin(a + d), cos(a + d)) from (sin a, cos a) and any d.
#[inline(always)]
fn rotate<T: Real>(sc: (T, T), d: T) -> (T, T) {
    if d == T::zero() {
        return sc;
    }
    turn(
        sc,
        if d.abs() < T::lit(SERIES_LIMIT) {
            series(d)
        } else {
            d.sin_cos()
        },
    )
}

/// (sin(a + d), cos(a + d)) from (sin a, cos a) and (sin d, cos d).
#[inline(always)]
fn turn<T: Real>((s, c): (T, T), (sd, cd): (T, T)) -> (T, T) {
    (s.mul_plus(cd, c * sd), c.mul_plus(cd, -(s * sd)))
}

/// (sin d, cos d) for |d| < [`SHORT_LIMIT`], the stage offsets of ordinary motion (10 rad/s at
/// h = 1e-4 s): two multiply-adds deep where [`series`] is four, on the chain of dependent
/// operations that sets the step's time (8 % of `plant_period_10_substeps`).
#[inline(always)]
fn short_series<T: Real>(d: T) -> (T, T) {
    let d2 = d * d;
    let sd = (d * d2).mul_plus(d2.mul_plus(T::lit(1.0 / 120.0), T::lit(-1.0 / 6.0)), d);
    let cd = d2.mul_plus(d2.mul_plus(T::lit(1.0 / 24.0), T::lit(-0.5)), T::one());
    (sd, cd)
}

/// (sin d, cos d) for |d| < [`SERIES_LIMIT`]: truncation below 1e-19 relative (next terms
/// d^9/9!, d^10/10!). In powers of d^2 and d^4 (Estrin) rather than nested: half the depth.
#[inline(always)]
fn series<T: Real>(d: T) -> (T, T) {
    let d2 = d * d;
    let d4 = d2 * d2;
    let one = T::one();
    let sd = d
        * (d2.mul_plus(T::lit(-1.0 / 6.0), one)
            + d4 * d2.mul_plus(T::lit(-1.0 / 5040.0), T::lit(1.0 / 120.0)));
    let cd = d2.mul_plus(T::lit(-0.5), one)
        + d4 * (d2.mul_plus(T::lit(-1.0 / 720.0), T::lit(1.0 / 24.0))
            + d4 * T::lit(1.0 / 40_320.0));
    (sd, cd)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_matrices_by_hand() {
        let a = TwoLinkArm::<f64>::paper();
        // a1 = 2*0.0625 + 2*(0.25 + 0.0625) + 0.25 = 1.0, a2 = 2*0.0625 + 0.125 = 0.25, b = 0.25
        let d = a.inertia(&[0.3, 0.0]);
        assert!((d[0][0] - (1.0 + 0.5)).abs() < 1e-15);
        assert!((d[0][1] - 0.5).abs() < 1e-15 && (d[1][1] - 0.25).abs() < 1e-15);
        let g = a.gravity(&[0.0, 0.0]);
        assert!((g[0] - (1.5 * 9.81 + 0.5 * 9.81)).abs() < 1e-12);
        assert!((g[1] - 0.5 * 9.81).abs() < 1e-12);
    }

    /// Property 1: D_dot - 2C is skew-symmetric with the factor 2 in D11 (and is not without it).
    #[test]
    fn property_1_holds_only_with_correction_c2() {
        for coupling in [2.0, 1.0] {
            let mut a = TwoLinkArm::<f64>::paper();
            a.d11_coupling = coupling;
            let (q, qd) = ([0.4, 1.1], [0.7, -1.3]);
            let h = 1e-6;
            let dp = a.inertia(&[q[0] + h * qd[0], q[1] + h * qd[1]]);
            let dm = a.inertia(&[q[0] - h * qd[0], q[1] - h * qd[1]]);
            let c = a.coriolis(&q, &qd);
            let n = |r: usize, k: usize| (dp[r][k] - dm[r][k]) / (2.0 * h) - 2.0 * c[r][k];
            let skew = (n(0, 0)).abs() + (n(1, 1)).abs() + (n(0, 1) + n(1, 0)).abs();
            if coupling == 2.0 {
                assert!(skew < 1e-8, "{skew}");
            } else {
                assert!(skew > 1e-3, "{skew}");
            }
        }
    }

    /// Both series agree with `sin_cos` to rounding over their ranges, and the short one is
    /// not enough beyond its own (so its limit is where it matters).
    #[test]
    fn the_series_are_exact_to_rounding_within_their_limits() {
        let err = |f: fn(f64) -> (f64, f64), d: f64| {
            let ((s, c), (sx, cx)) = (f(d), d.sin_cos());
            ((s - sx) / d).abs().max((c - cx).abs())
        };
        for k in 1..=4000 {
            let x = f64::from(k) / 4000.0;
            for d in [x * SHORT_LIMIT, -x * SHORT_LIMIT] {
                assert!(err(short_series, d) <= f64::EPSILON, "short {d}");
                assert!(err(series, d) <= f64::EPSILON, "long {d}");
            }
            let d = x * SERIES_LIMIT;
            assert!(err(series, d) <= f64::EPSILON, "long {d}");
        }
        assert!(err(short_series, SERIES_LIMIT) > 1e-14);
    }

    #[test]
    fn rotated_rk4_equals_plain_rk4() {
        let a = TwoLinkArm::<f64>::paper();
        for &(q, v) in &[
            ([0.3, -1.2], [0.8, -2.5]),
            ([2.0, 0.1], [30.0, -40.0]),
            ([0.0, 0.0], [0.0, 0.0]),
        ] {
            let tau = [3.0, -1.0];
            for h in [1e-4, 1e-2] {
                let fast = a.rk4_step(&q, &v, &tau, h);
                let plain =
                    crate::dynamics::rk4_step_with(&q, &v, h, |qs, vs| a.accel(qs, vs, &tau));
                for i in 0..2 {
                    assert!((fast.0[i] - plain.0[i]).abs() < 1e-14, "{fast:?} {plain:?}");
                    assert!((fast.1[i] - plain.1[i]).abs() < 1e-12 * (1.0 + plain.1[i].abs()));
                }
            }
        }
    }

    /// A whole period of substeps with the rotated trigonometry equals plain RK4 steps: in
    /// ordinary motion, through 10 rad/s within the period (the host's form hands over to the
    /// series form there), and at 300 rad/s (beyond the series).
    #[test]
    fn rotated_substeps_equal_plain_rk4_over_a_period() {
        let a = TwoLinkArm::<f64>::paper();
        for (q, v, tau) in [
            ([0.3, -1.2], [2.5, -4.0], [3.0, -1.0]),
            ([0.3, -1.2], [0.0, 9.6], [-60.0, 60.0]),
            ([1.0, 0.5], [300.0, -250.0], [3.0, -1.0]),
        ] {
            let (fq, fv) = a.rk4_steps(&q, &v, &tau, 1e-4, 10);
            let (mut pq, mut pv) = (q, v);
            for _ in 0..10 {
                (pq, pv) =
                    crate::dynamics::rk4_step_with(&pq, &pv, 1e-4, |qs, vs| a.accel(qs, vs, &tau));
            }
            for i in 0..2 {
                assert!(
                    (fq[i] - pq[i]).abs() < 1e-14 * (1.0 + pq[i].abs())
                        && (fv[i] - pv[i]).abs() < 1e-12 * (1.0 + pv[i].abs()),
                    "{fq:?} {pq:?} {fv:?} {pv:?}"
                );
            }
            if v[1] == 9.6 {
                assert!(
                    pv[1] > 9.9,
                    "the case does not cross 2^-10 rad a substep: {pv:?}"
                );
            }
        }
    }

    #[test]
    fn closed_form_accel_equals_the_generic_solve() {
        struct Generic(TwoLinkArm<f64>);
        impl Dynamics<f64, 2> for Generic {
            fn inertia(&self, q: &[f64; 2]) -> [[f64; 2]; 2] {
                self.0.inertia(q)
            }
            fn coriolis(&self, q: &[f64; 2], qd: &[f64; 2]) -> [[f64; 2]; 2] {
                self.0.coriolis(q, qd)
            }
            fn gravity(&self, q: &[f64; 2]) -> [f64; 2] {
                self.0.gravity(q)
            }
        }
        let a = TwoLinkArm::paper().scaled_mass(1.3);
        let (q, qd, tau) = ([0.4, -2.1], [0.7, -1.3], [5.0, -2.0]);
        let fast = a.accel(&q, &qd, &tau);
        let slow = Generic(a).accel(&q, &qd, &tau);
        assert!((fast[0] - slow[0]).abs() < 1e-12 && (fast[1] - slow[1]).abs() < 1e-12);
        // With a joint braked: its q_ddot zero, the other's its row with the braked one fixed.
        let (arm, g) = (TwoLinkArm::<f64>::paper(), Generic(TwoLinkArm::paper()));
        for held in [[true, false], [false, true], [true, true], [false, false]] {
            let qd = [
                if held[0] { 0.0 } else { 0.7 },
                if held[1] { 0.0 } else { -1.3 },
            ];
            let (x, y) = (
                arm.accel_held(&[0.4, 1.1], &qd, &[3.0, -2.0], &held),
                g.accel_held(&[0.4, 1.1], &qd, &[3.0, -2.0], &held),
            );
            for k in 0..2 {
                assert!((x[k] - y[k]).abs() < 1e-12, "{held:?}: {x:?} vs {y:?}");
                if held[k] {
                    assert_eq!(x[k], 0.0);
                }
            }
        }
    }
}
