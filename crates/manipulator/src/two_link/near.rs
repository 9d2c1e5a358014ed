//! The 2-link arm's RK4 substeps for an out-of-order CPU (the host): the same equations as
//! [`super`] (section 4.2: q_ddot = D^-1 (tau - C q_dot - G), classical RK4), arranged so that
//! the chain of dependent operations through a period is short.
//!
//! A period's substeps are one chain: each stage's acceleration needs the one before. Two
//! things make that chain long in the direct form, and both are moved off it here:
//! - The stage's sines and cosines (and from them D, det D and G). A stage's position offset
//!   from the substep's start depends on the acceleration two stages back, its velocity on the
//!   one just before. So the position-dependent part is evaluated here as polynomials in the
//!   offset, with coefficients set once per substep from its start's sines and cosines, and det D
//!   has its own polynomial, so that the division starts early.
//! - D^-1 applied to the whole right-hand side after the velocity terms are known. With
//!   C q_dot = b sin q2 [-w, v], w = q2_dot (2 q1_dot + q2_dot), v = q1_dot^2, the acceleration is
//!   `p + (b sin q2 / det D) [d22 w + d12 v, -(d12 w + d11 v)]`, where p = D^-1 (tau - G) and the
//!   factor belong to the position: the velocity enters through three multiply-adds.
//!
//! The polynomials are Taylor expansions of degree 5 in the offset d, for |d| below 2^-10 rad
//! per joint (10 rad/s at h = 1e-4 s; q1 + q2 moves by at most twice that): the first dropped
//! term is below 1e-19 relative. A substep with a larger offset, and the rest of its period,
//! are done by the series form.
//!
//! What it measured: more instructions (5.7k a period of the paper run against 4.7k, callgrind),
//! so the plant alone is no faster (`plant_period_tracking` x1.00, 6 alternations), but the
//! paper run in memory took x0.94-x0.96 of the series form's time (criterion medians over 8 and
//! 12 alternations), presumably as the extra work, off the chain, overlaps the control step's.
//!
//! The polynomials are evaluated four to a register ([`Poly4`], `scalar::Quad`: AVX2 on the
//! host): the gravity terms, D11 and D12 in one, det D, b sin q2 and the next start's sin q2 and
//! cos q2 in another, and their coefficients are set the same way. Each lane does the scalar
//! form's operations in its order, so the bits are the same (a test compares every coefficient
//! and value); the plant's instructions fell by a quarter (`rk4_steps` 117.3 M -> 87.0 M in
//! callgrind of the paper run), which it needed, as it issues more than it waits.

use core::ops::Mul;

use super::{SHORT_LIMIT, Step, TwoLinkTerms, series_steps_from};
use crate::Real;
use crate::dynamics::rk4_sum;
use scalar::Quad;

/// An offset and its square and fourth power, shared by the polynomials of one variable (or,
/// in lanes, of four).
#[derive(Clone, Copy)]
struct Powers<X> {
    d: X,
    d2: X,
    d4: X,
}

impl<X: Copy + Mul<Output = X>> Powers<X> {
    #[inline(always)]
    fn of(d: X) -> Self {
        let d2 = d * d;
        Self { d, d2, d4: d2 * d2 }
    }
}

/// A polynomial of degree 5 in an offset d.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Poly<T>([T; 6]);

impl<T: Real> Poly<T> {
    /// `k cos(x + d) + add` from (sin x, cos x).
    #[inline(always)]
    fn cos_of(k: T, (s, c): (T, T), add: T) -> Self {
        let (ks, kc) = (k * s, k * c);
        Self([
            k.mul_plus(c, add),
            -ks,
            kc * T::lit(-0.5),
            ks * T::lit(1.0 / 6.0),
            kc * T::lit(1.0 / 24.0),
            ks * T::lit(-1.0 / 120.0),
        ])
    }

    /// `k sin(x + d)` from (sin x, cos x).
    #[inline(always)]
    fn sin_of(k: T, (s, c): (T, T)) -> Self {
        let (ks, kc) = (k * s, k * c);
        Self([
            ks,
            kc,
            ks * T::lit(-0.5),
            kc * T::lit(-1.0 / 6.0),
            ks * T::lit(1.0 / 24.0),
            kc * T::lit(1.0 / 120.0),
        ])
    }

    /// The same function of 2 d (coefficient k times 2^k: exact).
    #[inline(always)]
    fn of_twice(self) -> Self {
        let mut scale = T::one();
        Self(self.0.map(|p| {
            let out = p * scale;
            scale *= T::lit(2.0);
            out
        }))
    }

    /// The value at `x.d` (Estrin: three multiply-adds deep after d^4).
    #[inline(always)]
    fn at(&self, x: &Powers<T>) -> T {
        let p = &self.0;
        let lo = p[1].mul_plus(x.d, p[0]);
        let mid = p[3].mul_plus(x.d, p[2]);
        let hi = p[5].mul_plus(x.d, p[4]);
        x.d4.mul_plus(hi, x.d2.mul_plus(mid, lo))
    }
}

/// Four lanes of `T` (one AVX register for `f64`).
type Q<T> = <T as Real>::Quad;

/// Four polynomials in lanes, coefficient-major: lane l of `.0[k]` is polynomial l's
/// coefficient of d^k. [`Poly4::at`] is [`Poly::at`] in every lane, the same operations in the
/// same order, so the same bits, in a fifth of the instructions.
#[derive(Clone, Copy)]
struct Poly4<T: Real>([Q<T>; 6]);

impl<T: Real> Poly4<T> {
    /// [`Poly::sin_of`] of `k` in the lanes where `sin`, [`Poly::cos_of`] of `k` and `add` in
    /// the others: the same operations lane by lane (a sine's first coefficient `k s` as
    /// `k s + -0`, which is `k s` exactly; negations as products with -1, exact).
    #[inline(always)]
    fn trig_of(k: [T; 4], sc: [(T, T); 4], add: [T; 4], sin: [bool; 4]) -> Self {
        let pick = |f: fn(bool, (T, T), T) -> T| {
            Q::<T>::new(core::array::from_fn(|l| f(sin[l], sc[l], add[l])))
        };
        // k times what the first coefficient multiplies (x) and the second (y).
        let x = pick(|sin, (s, c), _| if sin { s } else { c });
        let y = pick(|sin, (s, c), _| if sin { c } else { s });
        let add = pick(|sin, _, a| if sin { -T::zero() } else { a });
        let sign = |on_sin: f64| Q::<T>::new(sin.map(|s| T::lit(if s { on_sin } else { -on_sin })));
        let k = Q::<T>::new(k);
        let (kx, ky) = (k * x, k * y);
        let lit = |v: f64| Q::<T>::splat(T::lit(v));
        Self([
            k.mul_plus(x, add),
            ky * sign(1.0),
            kx * lit(-0.5),
            ky * sign(-1.0 / 6.0),
            kx * lit(1.0 / 24.0),
            ky * sign(1.0 / 120.0),
        ])
    }

    /// Lane l at `x.d`'s lane l.
    #[inline(always)]
    fn at(&self, x: &Powers<Q<T>>) -> [T; 4] {
        let p = &self.0;
        let lo = p[1].mul_plus(x.d, p[0]);
        let mid = p[3].mul_plus(x.d, p[2]);
        let hi = p[5].mul_plus(x.d, p[4]);
        x.d4.mul_plus(hi, x.d2.mul_plus(mid, lo)).to_array()
    }
}

/// What [`Near::new`] derives from a substep's start before its polynomials: the sines and
/// cosines of q1 + q2 and of 2 q2, and det D's constants.
struct Angles<T> {
    sc12: (T, T),
    sc22: (T, T),
    bb: T,
    k0: T,
    k1: T,
}

impl<T: Real> Angles<T> {
    #[inline(always)]
    fn of(t: &TwoLinkTerms<T>, base: &[(T, T); 2]) -> Self {
        let [(s1, c1), (s2, c2)] = *base;
        let two = T::lit(2.0);
        // det D = a2 (d11_b c2 + a1) - (b c2 + a2)^2, with c2^2 = (1 + cos 2 q2) / 2.
        let bb = t.b * t.b * T::lit(0.5);
        Self {
            sc12: (s1.mul_plus(c2, c1 * s2), c1.mul_plus(c2, -(s1 * s2))),
            sc22: (two * s2 * c2, (c2 - s2) * (c2 + s2)),
            bb,
            k0: t.a2 * (t.a1 - t.a2) - bb,
            k1: t.a2 * (t.d11_b - two * t.b),
        }
    }
}

/// One substep's polynomials, set from the sines and cosines at its start.
struct Near<T: Real> {
    /// `tau1 - tau2 - g1 cos q1` in the offset of q1, `tau2 - g2 cos(q1 + q2)` in the offset of
    /// q1 + q2, D11 and D12 in the offset of q2.
    by_q: Poly4<T>,
    /// det D, `b sin q2`, sin q2 and cos q2, in the offset of q2 (the last two for the next
    /// substep's start, free in the lanes the stages leave over).
    by_q2: Poly4<T>,
    /// (sin, cos) of q1, for the next substep's start.
    sc1: (Poly<T>, Poly<T>),
}

impl<T: Real> Near<T> {
    #[inline(always)]
    fn new(t: &TwoLinkTerms<T>, base: &[(T, T); 2], tau: &[T; 2]) -> Self {
        let [(s1, c1), (s2, c2)] = *base;
        let one = T::one();
        let Angles {
            sc12,
            sc22,
            bb,
            k0,
            k1,
        } = Angles::of(t, base);
        // det D's coefficients are k1 cos(q2 + d)'s plus those of -bb cos(2 q2 + 2 d): the
        // first in lane 0 of `by_q2`, the second added there (-0 to the others: x + -0 is x,
        // whatever the sign of a zero x).
        let twice = Poly::cos_of(-bb, sc22, T::zero()).of_twice();
        let mut by_q2 = Poly4::trig_of(
            [k1, t.b, one, one],
            [(s2, c2); 4],
            [k0, T::zero(), T::zero(), T::zero()],
            [false, true, true, false],
        );
        for (p, b) in by_q2.0.iter_mut().zip(twice.0) {
            *p = *p + Q::<T>::new([b, -T::zero(), -T::zero(), -T::zero()]);
        }
        Self {
            by_q: Poly4::trig_of(
                [-t.g1, -t.g2, t.d11_b, t.b],
                [(s1, c1), sc12, (s2, c2), (s2, c2)],
                [tau[0] - tau[1], tau[1], t.a1, t.a2],
                [false; 4],
            ),
            by_q2,
            sc1: (
                Poly::sin_of(one, (s1, c1)),
                Poly::cos_of(one, (s1, c1), T::zero()),
            ),
        }
    }

    /// Every polynomial at offsets (d1, d2): [`Near::by_q`]'s lanes and [`Near::by_q2`]'s.
    #[inline(always)]
    fn lanes(&self, d1: T, d2: T) -> ([T; 4], [T; 4]) {
        let x = Powers::of(Q::<T>::new([d1, d1 + d2, d2, d2]));
        let x2 = Powers::of(Q::<T>::splat(d2));
        (self.by_q.at(&x), self.by_q2.at(&x2))
    }

    /// The position-dependent part of the acceleration at offsets (d1, d2), and (sin, cos) of
    /// q2 there.
    #[inline(always)]
    fn stage(&self, a2: T, d1: T, d2: T) -> (Stage<T>, (T, T)) {
        let ([g1, r2, d11, d12], [det, bs, s2, c2]) = self.lanes(d1, d2);
        let r1 = g1 + r2;
        let inv = T::one() / det;
        (
            Stage {
                p: [
                    a2.mul_plus(r1, -(d12 * r2)) * inv,
                    d11.mul_plus(r2, -(d12 * r1)) * inv,
                ],
                bs_inv: bs * inv,
                d11,
                d12,
            },
            (s2, c2),
        )
    }

    /// (sin, cos) of q1 at offset d1.
    #[inline(always)]
    fn sin_cos1(&self, d1: T) -> (T, T) {
        let x = Powers::of(d1);
        (self.sc1.0.at(&x), self.sc1.1.at(&x))
    }
}

/// A stage's position-dependent part: D^-1 (tau - G), b sin q2 / det D, D11 and D12.
#[derive(Clone, Copy)]
struct Stage<T> {
    p: [T; 2],
    bs_inv: T,
    d11: T,
    d12: T,
}

impl<T: Real> Stage<T> {
    /// q_ddot at velocity `v` (`a2` is D22).
    #[inline(always)]
    fn accel(&self, a2: T, v: &[T; 2]) -> [T; 2] {
        let vv = v[0] * v[0];
        let w = v[1] * T::lit(2.0).mul_plus(v[0], v[1]);
        let y1 = a2.mul_plus(w, self.d12 * vv);
        let y2 = self.d12.mul_plus(w, self.d11 * vv);
        [
            self.bs_inv.mul_plus(y1, self.p[0]),
            (-self.bs_inv).mul_plus(y2, self.p[1]),
        ]
    }
}

/// One substep from `first` (its first stage, already evaluated) or `None` if an offset is
/// beyond the polynomials' range. Returns the step and the next substep's first stage (this
/// substep's polynomials at its whole displacement: no wait for the next ones).
#[inline(always)]
fn substep<T: Real>(
    t: &TwoLinkTerms<T>,
    near: &Near<T>,
    first: &Stage<T>,
    q: &[T; 2],
    v: &[T; 2],
    h: T,
) -> Option<(Step<T>, Stage<T>)> {
    let half = h * T::lit(0.5);
    let sixth = h / T::lit(6.0);
    let limit = T::lit(SHORT_LIMIT);
    let mut small = true;
    let mut at = |d: [T; 2]| {
        small &= d[0].abs() < limit && d[1].abs() < limit;
        near.stage(t.a2, d[0], d[1])
    };
    let add = |x: &[T; 2], k: &[T; 2], s: T| [k[0].mul_plus(s, x[0]), k[1].mul_plus(s, x[1])];
    let a1 = first.accel(t.a2, v);
    let v2 = add(v, &a1, half);
    let a2 = at([v[0] * half, v[1] * half]).0.accel(t.a2, &v2);
    let v3 = add(v, &a2, half);
    let a3 = at([v2[0] * half, v2[1] * half]).0.accel(t.a2, &v3);
    let v4 = add(v, &a3, h);
    let a4 = at([v3[0] * h, v3[1] * h]).0.accel(t.a2, &v4);
    let (sq, sv) = (rk4_sum(v, &v2, &v3, &v4), rk4_sum(&a1, &a2, &a3, &a4));
    let d = [sixth * sq[0], sixth * sq[1]];
    let (next, sc2) = at(d);
    small.then(|| {
        (
            (
                [sixth.mul_plus(sq[0], q[0]), sixth.mul_plus(sq[1], q[1])],
                [sixth.mul_plus(sv[0], v[0]), sixth.mul_plus(sv[1], v[1])],
                [near.sin_cos1(d[0]), sc2],
            ),
            next,
        )
    })
}

/// `n` RK4 substeps of `h` from (q, v) with constant `tau`.
pub(super) fn rk4_steps<T: Real>(
    t: &TwoLinkTerms<T>,
    q: &[T; 2],
    v: &[T; 2],
    tau: &[T; 2],
    h: T,
    n: u32,
) -> ([T; 2], [T; 2]) {
    let zero = T::zero();
    let mut base = [q[0].sin_cos_any(), q[1].sin_cos_any()];
    let limit = T::lit(SHORT_LIMIT);
    if v[0].abs() * h >= limit || v[1].abs() * h >= limit {
        // Already too fast for the first substep: no attempt to throw away.
        return series_steps_from(t, base, q, v, tau, h, n);
    }
    let mut near = Near::new(t, &base, tau);
    let mut first = near.stage(t.a2, zero, zero).0;
    let (mut q, mut v) = (*q, *v);
    for done in 0..n {
        let Some(((nq, nv, nb), next)) = substep(t, &near, &first, &q, &v, h) else {
            // Faster than about 10 rad/s: the rest of the period by the series form, which
            // holds to 200 rad/s (and beyond by `sin_cos`).
            return series_steps_from(t, base, &q, &v, tau, h, n - done);
        };
        (q, v, base) = (nq, nv, nb);
        near = Near::new(t, &base, tau);
        first = next;
    }
    (q, v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Dynamics, TwoLinkArm};

    /// The lanes compute what the polynomials one at a time compute, bit for bit: each lane's
    /// coefficients as [`Poly::cos_of`] and [`Poly::sin_of`] make them (det D's as the sum of
    /// its two), evaluated by [`Poly::at`].
    fn lanes_equal_scalars<T: Real>() {
        let lit = T::lit;
        let mut checked = 0;
        for (coupling, mass) in [(2.0, 1.0), (1.0, 1.3), (2.0, 0.4)] {
            let mut arm = TwoLinkArm::<T>::paper().scaled_mass(lit(mass));
            arm.d11_coupling = lit(coupling);
            let t = arm.terms();
            for (q1, q2) in [
                (0.3, -1.2),
                (2.0, 0.1),
                (-3.0, 3.1),
                (0.0, 0.0),
                (-0.0, -1e-9),
                (0.0, -0.0),
            ] {
                let (sc1, sc2) = (lit(q1).sin_cos(), lit(q2).sin_cos());
                let tau = [lit(3.0 * q2), lit(-1.5)];
                let near = Near::new(&t, &[sc1, sc2], &tau);
                // The scalar form from the same derived angles and constants.
                let Angles {
                    sc12,
                    sc22,
                    bb,
                    k0,
                    k1,
                } = Angles::of(&t, &[sc1, sc2]);
                let twice = Poly::cos_of(-bb, sc22, T::zero()).of_twice();
                let mut det = Poly::cos_of(k1, sc2, k0);
                det.0.iter_mut().zip(twice.0).for_each(|(d, b)| *d += b);
                let by_q = [
                    Poly::cos_of(-t.g1, sc1, tau[0] - tau[1]),
                    Poly::cos_of(-t.g2, sc12, tau[1]),
                    Poly::cos_of(t.d11_b, sc2, t.a1),
                    Poly::cos_of(t.b, sc2, t.a2),
                ];
                let by_q2 = [
                    det,
                    Poly::sin_of(t.b, sc2),
                    Poly::sin_of(T::one(), sc2),
                    Poly::cos_of(T::one(), sc2, T::zero()),
                ];
                let coefficients = |p: &Poly4<T>| -> [[u64; 4]; 6] {
                    p.0.map(|c| c.to_array().map(|x| x.to_f64().to_bits()))
                };
                let want = |p: &[Poly<T>; 4]| -> [[u64; 4]; 6] {
                    core::array::from_fn(|k| p.each_ref().map(|p| p.0[k].to_f64().to_bits()))
                };
                assert_eq!(coefficients(&near.by_q), want(&by_q), "q {q1} {q2}");
                assert_eq!(coefficients(&near.by_q2), want(&by_q2), "q {q1} {q2}");
                for k in -8..=8 {
                    let d1 = lit(f64::from(k) / 8.0 * SHORT_LIMIT);
                    let d2 = lit(-0.37 * f64::from(k * k - 16) / 40.0 * SHORT_LIMIT);
                    let (got_q, got_q2) = near.lanes(d1, d2);
                    let at = |p: &Poly<T>, d: T| p.at(&Powers::of(d)).to_f64().to_bits();
                    let bits = |v: [T; 4]| v.map(|x| x.to_f64().to_bits());
                    let want_q = [
                        at(&by_q[0], d1),
                        at(&by_q[1], d1 + d2),
                        at(&by_q[2], d2),
                        at(&by_q[3], d2),
                    ];
                    assert_eq!(bits(got_q), want_q, "q {q1} {q2} d {d1:?} {d2:?}");
                    assert_eq!(bits(got_q2), by_q2.map(|p| at(&p, d2)), "q {q1} {q2}");
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 3 * 6 * 17);
    }

    #[test]
    fn the_lanes_equal_the_scalar_polynomials() {
        lanes_equal_scalars::<f64>();
        lanes_equal_scalars::<f32>();
    }

    /// Every polynomial equals its function to rounding over the offsets it is used for.
    #[test]
    fn the_polynomials_equal_their_functions() {
        for coupling in [2.0, 1.0] {
            let mut arm = TwoLinkArm::<f64>::paper().scaled_mass(1.3);
            arm.d11_coupling = coupling;
            let t = arm.terms();
            let tau = [3.0, -1.5];
            for &(q1, q2) in &[(0.3, -1.2), (2.0, 0.1), (-3.0, 3.1), (0.0, 0.0)] {
                let near = Near::new(&t, &[f64::sin_cos(q1), f64::sin_cos(q2)], &tau);
                for k in -40..=40 {
                    let d = f64::from(k) / 40.0 * SHORT_LIMIT;
                    let (d1, d2) = (d, -0.7 * d);
                    let (s, sc2) = near.stage(t.a2, d1, d2);
                    let (x1, x2) = (q1 + d1, q2 + d2);
                    let direct = arm.accel(&[x1, x2], &[0.0, 0.0], &tau);
                    let det = (t.d11_b * x2.cos() + t.a1) * t.a2 - (t.b * x2.cos() + t.a2).powi(2);
                    let got_det = near.lanes(d1, d2).1[0];
                    assert!((got_det - det).abs() < 4e-16, "det {got_det} {det}");
                    // Both forms round terms of the size of the larger acceleration.
                    let scale = 1.0 + direct[0].abs().max(direct[1].abs());
                    for i in 0..2 {
                        assert!(
                            (s.p[i] - direct[i]).abs() < 8e-15 * scale,
                            "{s:?} {direct:?}"
                        );
                    }
                    assert!((s.bs_inv * det - t.b * x2.sin()).abs() < 4e-16);
                    let sc = [near.sin_cos1(d1), sc2];
                    for (got, x) in sc.iter().zip([x1, x2]) {
                        assert!((got.0 - x.sin()).abs() <= 2.0 * f64::EPSILON);
                        assert!((got.1 - x.cos()).abs() <= 2.0 * f64::EPSILON);
                    }
                }
            }
        }
    }

    impl<T: core::fmt::Debug> core::fmt::Debug for Stage<T> {
        fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
            write!(f, "p {:?} bs/det {:?}", self.p, self.bs_inv)
        }
    }

    /// With velocity the stage's acceleration equals the direct closed form.
    #[test]
    fn the_stage_acceleration_equals_the_closed_form() {
        let arm = TwoLinkArm::<f64>::paper();
        let t = arm.terms();
        let tau = [2.0, 0.5];
        let (q, v): ([f64; 2], [f64; 2]) = ([0.4, 1.1], [0.7, -1.3]);
        let near = Near::new(&t, &[q[0].sin_cos(), q[1].sin_cos()], &tau);
        let (d1, d2) = (3e-4, -5e-4);
        let got = near.stage(t.a2, d1, d2).0.accel(t.a2, &v);
        let want = arm.accel(&[q[0] + d1, q[1] + d2], &v, &tau);
        for i in 0..2 {
            assert!(
                (got[i] - want[i]).abs() < 1e-14 * (1.0 + want[i].abs()),
                "{got:?}"
            );
        }
    }

    /// The substeps agree with the series form the MCU runs.
    #[test]
    fn the_substeps_agree_with_the_series_form() {
        let arm = TwoLinkArm::<f64>::paper();
        let t = arm.terms();
        let tau = [3.0, -1.0];
        for &(q, v) in &[
            ([0.3, -1.2], [0.8, -2.5]),
            ([2.0, 0.1], [9.0, -9.5]),
            ([-2.9, 3.0], [0.0, 0.0]),
        ] {
            let (fq, fv) = rk4_steps(&t, &q, &v, &tau, 1e-4, 10);
            let (sq, sv) = super::super::series_steps(&t, &q, &v, &tau, 1e-4, 10);
            for i in 0..2 {
                assert!((fq[i] - sq[i]).abs() < 1e-14, "{fq:?} {sq:?}");
                assert!((fv[i] - sv[i]).abs() < 1e-12, "{fv:?} {sv:?}");
            }
        }
    }
}
