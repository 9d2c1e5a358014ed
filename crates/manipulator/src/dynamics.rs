//! Rigid-body manipulator dynamics \[1\]: `D(q) q_ddot + C(q, q_dot) q_dot + G(q) = tau`.

use nalgebra::{SMatrix, SVector};

use crate::Real;

/// The dynamics of a J-joint arm. Implementors give D, C and G; [`Dynamics::accel`] solves for
/// q_ddot and may be overridden with a closed form when the arm is small (the plant calls it four
/// times per RK4 substep, so it is the simulator's hot path).
pub trait Dynamics<T: Real, const J: usize> {
    /// Inertia matrix D(q), symmetric positive definite, kg m^2.
    fn inertia(&self, q: &[T; J]) -> [[T; J]; J];
    /// Coriolis/centripetal matrix C(q, q_dot), with D_dot - 2C skew-symmetric (Property 1).
    fn coriolis(&self, q: &[T; J], q_dot: &[T; J]) -> [[T; J]; J];
    /// Gravity torques G(q), Nm.
    fn gravity(&self, q: &[T; J]) -> [T; J];

    /// q_ddot = D^-1 (tau - C q_dot - G). Returns zeros if D is singular (never for a physical
    /// arm): the plant then coasts rather than panicking.
    fn accel(&self, q: &[T; J], q_dot: &[T; J], tau: &[T; J]) -> [T; J] {
        self.accel_held(q, q_dot, tau, &[false; J])
    }

    /// q_ddot with the joints marked in `held` braked: their q_dot is zero (the caller's state)
    /// and so is their q_ddot; the free joints follow their rows of D q_ddot = tau - C q_dot - G.
    /// Zeros if D is singular, as [`Dynamics::accel`].
    fn accel_held(&self, q: &[T; J], q_dot: &[T; J], tau: &[T; J], held: &[bool; J]) -> [T; J] {
        // The held joints' rows and columns of D replaced by the identity, their right-hand
        // side by zero: the solve leaves them at rest and the others as if they were fixed.
        let dq = self.inertia(q);
        let d = SMatrix::<T, J, J>::from_fn(|r, c| match (held[r] || held[c], r == c) {
            (false, _) => dq[r][c],
            (true, true) => T::one(),
            (true, false) => T::zero(),
        });
        let cm = self.coriolis(q, q_dot);
        let g = self.gravity(q);
        let rhs = SVector::<T, J>::from_fn(|r, _| {
            if held[r] {
                return T::zero();
            }
            let mut cq = T::zero();
            for (c, qd) in q_dot.iter().enumerate() {
                cq += cm[r][c] * *qd;
            }
            tau[r] - cq - g[r]
        });
        match d.cholesky() {
            Some(ch) => {
                let x = ch.solve(&rhs);
                core::array::from_fn(|i| x[i])
            }
            None => [T::zero(); J],
        }
    }

    /// One classical RK4 step of length `h` with the torque `tau` held constant; returns the new
    /// (q, q_dot). Arms whose `accel` is dominated by trigonometry override it (see
    /// [`crate::TwoLinkArm`]).
    fn rk4_step(&self, q: &[T; J], v: &[T; J], tau: &[T; J], h: T) -> ([T; J], [T; J]) {
        rk4_step_with(q, v, h, |q, v| self.accel(q, v, tau))
    }

    /// `n` RK4 steps of length `h` with `tau` held (one control period of the plant). Arms may
    /// carry state across the steps (see [`crate::TwoLinkArm`]).
    fn rk4_steps(&self, q: &[T; J], v: &[T; J], tau: &[T; J], h: T, n: u32) -> ([T; J], [T; J]) {
        let (mut q, mut v) = (*q, *v);
        for _ in 0..n {
            (q, v) = self.rk4_step(&q, &v, tau, h);
        }
        (q, v)
    }
}

/// What an RK4 step evaluates at each of its four stage points: `q_ddot` at (q, q_dot).
///
/// Closures are one; an arm's own stage type (see [`crate::TwoLinkArm`]) can mark its
/// evaluation `#[inline(always)]`, which a closure cannot on stable Rust: called four times per
/// step, a closure body of any size stays an out-of-line call with its arrays passed through
/// memory.
pub trait StageAccel<T, const J: usize> {
    /// q_ddot at the stage point (q, q_dot).
    fn at(&mut self, q: &[T; J], q_dot: &[T; J]) -> [T; J];
}

impl<T, const J: usize, F: FnMut(&[T; J], &[T; J]) -> [T; J]> StageAccel<T, J> for F {
    #[inline(always)]
    fn at(&mut self, q: &[T; J], q_dot: &[T; J]) -> [T; J] {
        self(q, q_dot)
    }
}

/// Classical RK4 for `q_ddot = accel(q, q_dot)` over one step `h`.
#[inline(always)]
pub fn rk4_step_with<T: Real, const J: usize>(
    q: &[T; J],
    v: &[T; J],
    h: T,
    accel: impl FnMut(&[T; J], &[T; J]) -> [T; J],
) -> ([T; J], [T; J]) {
    rk4_step_stages(q, v, h, accel)
}

/// RK4's weighted sum of four stage values, `k1 + 2 (k2 + k3) + k4` per component (the step
/// adds h / 6 times it), one multiply-add each: the one combination of the three RK4 forms
/// ([`rk4_step_stages`] and the 2-link arm's two).
#[inline(always)]
pub(crate) fn rk4_sum<T: Real, const J: usize>(
    k1: &[T; J],
    k2: &[T; J],
    k3: &[T; J],
    k4: &[T; J],
) -> [T; J] {
    core::array::from_fn(|i| T::lit(2.0).mul_plus(k2[i] + k3[i], k1[i] + k4[i]))
}

/// [`rk4_step_with`] for any [`StageAccel`], its multiply-adds fused where the target has FMA
/// ([`Real::mul_plus`]: the stages are a chain of them, each on the one before).
#[inline(always)]
pub fn rk4_step_stages<T: Real, const J: usize>(
    q: &[T; J],
    v: &[T; J],
    h: T,
    mut accel: impl StageAccel<T, J>,
) -> ([T; J], [T; J]) {
    let half = h * T::lit(0.5);
    let sixth = h / T::lit(6.0);
    let add = |x: &[T; J], k: &[T; J], s: T| -> [T; J] {
        core::array::from_fn(|i| k[i].mul_plus(s, x[i]))
    };
    let a1 = accel.at(q, v);
    let (q2, v2) = (add(q, v, half), add(v, &a1, half));
    let a2 = accel.at(&q2, &v2);
    let (q3, v3) = (add(q, &v2, half), add(v, &a2, half));
    let a3 = accel.at(&q3, &v3);
    let (q4, v4) = (add(q, &v3, h), add(v, &a3, h));
    let a4 = accel.at(&q4, &v4);
    let (sq, sv) = (rk4_sum(v, &v2, &v3, &v4), rk4_sum(&a1, &a2, &a3, &a4));
    (
        core::array::from_fn(|i| sixth.mul_plus(sq[i], q[i])),
        core::array::from_fn(|i| sixth.mul_plus(sv[i], v[i])),
    )
}
