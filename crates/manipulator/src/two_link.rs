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
    fn rk4_steps(&self, q: &[T; 2], v: &[T; 2], tau: &[T; 2], h: T, n: u32) -> ([T; 2], [T; 2]) {
        let terms = self.terms();
        let mut base = [q[0].sin_cos(), q[1].sin_cos()];
        let (mut q, mut v) = (*q, *v);
        for _ in 0..n {
            let q0 = q;
            let stage = RotatedStage {
                terms: &terms,
                base: &base,
                q0: &q0,
                tau,
            };
            (q, v) = crate::dynamics::rk4_step_stages(&q0, &v, h, stage);
            base = [rotate(base[0], q[0] - q0[0]), rotate(base[1], q[1] - q0[1])];
        }
        (q, v)
    }
}

/// The stage evaluation of [`TwoLinkArm::rk4_steps`]: the sines and cosines at a stage point are
/// those at the step's start rotated by the stage's offset from it.
struct RotatedStage<'a, T> {
    terms: &'a TwoLinkTerms<T>,
    base: &'a [(T, T); 2],
    q0: &'a [T; 2],
    tau: &'a [T; 2],
}

impl<T: Real> crate::dynamics::StageAccel<T, 2> for RotatedStage<'_, T> {
    #[inline(always)]
    fn at(&mut self, q: &[T; 2], q_dot: &[T; 2]) -> [T; 2] {
        let t1 = rotate(self.base[0], q[0] - self.q0[0]);
        let t2 = rotate(self.base[1], q[1] - self.q0[1]);
        self.terms.accel(t1, t2, q_dot, self.tau)
    }
}

/// (sin(a + d), cos(a + d)) from (sin a, cos a) and a small d.
#[inline(always)]
fn rotate<T: Real>((s, c): (T, T), d: T) -> (T, T) {
    if d == T::zero() {
        return (s, c);
    }
    let (sd, cd) = if d.abs() < T::lit(0.02) {
        // Truncation below 1e-19 relative for |d| < 0.02 (next terms d^9/9!, d^10/10!). In
        // powers of d^2 and d^4 (Estrin) rather than nested: these rotations sit on the RK4
        // stages' chain of dependent operations, and half the depth is most of their latency.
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
    } else {
        d.sin_cos()
    };
    (s.mul_plus(cd, c * sd), c.mul_plus(cd, -(s * sd)))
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

    /// A whole period of substeps with the rotated trigonometry equals plain RK4 steps.
    #[test]
    fn rotated_substeps_equal_plain_rk4_over_a_period() {
        let a = TwoLinkArm::<f64>::paper();
        let (q, v, tau) = ([0.3, -1.2], [2.5, -4.0], [3.0, -1.0]);
        let (fq, fv) = a.rk4_steps(&q, &v, &tau, 1e-4, 10);
        let (mut pq, mut pv) = (q, v);
        for _ in 0..10 {
            (pq, pv) =
                crate::dynamics::rk4_step_with(&pq, &pv, 1e-4, |qs, vs| a.accel(qs, vs, &tau));
        }
        for i in 0..2 {
            assert!(
                (fq[i] - pq[i]).abs() < 1e-14 && (fv[i] - pv[i]).abs() < 1e-12,
                "{fq:?} {pq:?}"
            );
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
