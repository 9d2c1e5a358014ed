//! The one adapter from the controllers to the cycle, the same on the MCU and on the host.
//!
//! The cycle hands a law the time since control started as integer microseconds and the measured
//! q, q_dot in `f32` (what CAN Simple carries); the law answers with its command and diagnostics
//! in its own scalar, so an `f64` run keeps `f64` adaptive states. Time has one path: the
//! reference is a [`TickReference`] sampled from those microseconds (64-bit fixed-point phase)
//! and the bounds are sampled at `T::secs_from_micros`, on the host as on the MCU
//! (docs/EQUATIONS.md, D).
//!
//! | law | what |
//! |---|---|
//! | [`PaperLaw`] | the paper's controller ([`ctrl::Controller`]); with `c = 0` and `h_gain = 0` it is the frozen-compensation baseline |
//! | [`PdLaw`] | PD with gravity compensation from a [`GravityModel`] (in simulation: the true arm), split evenly over the drives |
//!
//! [`Funnel`] samples the reference and the prescribed bounds \[25\] on the same clock, for anyone
//! who judges a run against them.

use ctrl::{
    Basis, BoundParams, BoundSample, Controller, Fault, GridBasis, JointDiag, Real, RefSample,
    Reference, TickReference,
};
use seam::Duration;

/// What a law returns each period, in its own scalar `T`. Its diagnostics stay in the law
/// ([`ControlLaw::diagnostics`]): the cycle does not copy them every period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LawOutput<T, const J: usize> {
    /// Command to every drive of joint i, Nm (zero while a fault is latched).
    pub command_nm: [T; J],
    /// A fault latched by the law.
    pub fault: Option<Fault>,
    /// The first joint whose error is not strictly inside its prescribed bounds this period
    /// (theta >= 1, or not a number), if any.
    pub outside: Option<usize>,
    /// Each joint's tracking error e = q - q_d this period, rad (\[22\]; NaN when the law has
    /// none): the joint check's trigger ([`crate::joint_check`]).
    pub error_rad: [f32; J],
}

/// The first joint of `joints` whose error is not strictly inside its bounds.
pub fn first_outside<T: Real, const J: usize>(joints: &[JointDiag<T>; J]) -> Option<usize> {
    joints
        .iter()
        .position(|d| !d.theta.is_finite() || d.theta >= T::one())
}

/// A control law the cycle can drive: measured q, q_dot in, commands out.
pub trait ControlLaw<const J: usize> {
    /// The scalar it computes in (`f32` on the MCU, `f32` or `f64` on the host).
    type Scalar: Real;

    /// One period at `t` since control started, with the measured joint positions and velocities.
    fn step(
        &mut self,
        t: Duration,
        q_rad: &[f32; J],
        q_dot_rad_s: &[f32; J],
    ) -> LawOutput<Self::Scalar, J>;

    /// Per-joint diagnostics of the last period that ran (e, bounds, z, tau_hat, f_hat, h_hat,
    /// lambda_hat, ...), in the law's own scalar.
    fn diagnostics(&self) -> [JointDiag<Self::Scalar>; J];

    /// |W_hat_i| per joint: a pass over the weights, so a diagnostic asked for on demand, never
    /// by the cycle. NaN for a law without a network.
    fn w_norm(&self) -> [Self::Scalar; J] {
        [Self::Scalar::lit(f64::NAN); J]
    }

    /// The command limit of each joint, Nm (the smallest of its drives' limits), which the cycle
    /// gives the law once, when control starts: a law with integrators uses it against windup
    /// (R4 of docs/EQUATIONS.md). The default ignores it.
    fn set_command_limits(&mut self, limits_nm: [f32; J]) {
        let _ = limits_nm;
    }

    /// Re-initialises joint `joint`'s funnel around its present error, when the cycle's policy
    /// for an error outside the bounds says so. Returns false when the law cannot (the default):
    /// the cycle then stops.
    fn reinit_funnel(&mut self, joint: usize) -> bool {
        let _ = joint;
        false
    }
}

/// The reference and the prescribed bounds, sampled on the tick clock.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Funnel<T, const J: usize> {
    reference: TickReference<T, J>,
    bounds: [BoundParams<T>; J],
}

impl<T: Real, const J: usize> Funnel<T, J> {
    /// The funnel of `reference` with per-joint `bounds`.
    pub fn new(reference: &Reference<J>, bounds: [BoundParams<T>; J]) -> Self {
        Self {
            reference: reference.ticked(),
            bounds,
        }
    }

    /// q_d and its derivatives at `t`.
    #[inline]
    pub fn reference(&self, t: Duration) -> RefSample<T, J> {
        self.reference.sample_us(t.as_micros())
    }

    /// The bounds of every joint at `t`.
    #[inline]
    pub fn bounds(&self, t: Duration) -> [BoundSample<T>; J] {
        let t_s = T::secs_from_micros(t.as_micros());
        self.bounds.map(|b| b.sample(t_s))
    }
}

/// The paper's controller following its reference on the tick clock.
#[derive(Clone, Debug)]
pub struct PaperLaw<T: Real, const J: usize, const N: usize, B: Basis<T, J, N> = GridBasis<T>> {
    controller: Controller<T, J, N, B>,
    reference: TickReference<T, J>,
}

impl<T: Real, const J: usize, const N: usize, B: Basis<T, J, N>> PaperLaw<T, J, N, B> {
    /// `controller` tracking `reference`.
    pub fn new(controller: Controller<T, J, N, B>, reference: &Reference<J>) -> Self {
        Self {
            controller,
            reference: reference.ticked(),
        }
    }

    /// The controller.
    pub fn controller(&self) -> &Controller<T, J, N, B> {
        &self.controller
    }
}

impl<T: Real, const J: usize, const N: usize, B: Basis<T, J, N>> ControlLaw<J>
    for PaperLaw<T, J, N, B>
{
    type Scalar = T;

    fn set_command_limits(&mut self, limits_nm: [f32; J]) {
        self.controller
            .set_command_limits(limits_nm.map(T::exact_from_f32));
    }

    fn reinit_funnel(&mut self, joint: usize) -> bool {
        self.controller.reinit_funnel(joint)
    }

    #[inline]
    fn step(&mut self, t: Duration, q: &[f32; J], q_dot: &[f32; J]) -> LawOutput<T, J> {
        let t_us = t.as_micros();
        let r = self.reference.sample_us(t_us);
        let out = self.controller.step(
            T::secs_from_micros(t_us),
            &q.map(T::exact_from_f32),
            &q_dot.map(T::exact_from_f32),
            &r,
        );
        LawOutput {
            command_nm: out.command_nm,
            fault: out.fault,
            outside: if out.fault.is_none() {
                first_outside(&out.joints)
            } else {
                None
            },
            error_rad: core::array::from_fn(|i| out.joints[i].e_rad.round_to_f32()),
        }
    }

    fn diagnostics(&self) -> [JointDiag<T>; J] {
        *self.controller.diagnostics()
    }

    fn w_norm(&self) -> [T; J] {
        self.controller.w_norm()
    }
}

/// Gravity torques G(q) of an arm model, Nm.
pub trait GravityModel<const J: usize> {
    /// G(q).
    fn gravity_nm(&self, q_rad: &[f64; J]) -> [f64; J];
}

/// PD with gravity compensation, `v_i = (G_i(q) - kp_i e_i - kd_i e_dot_i) / drives`, in `f64`:
/// the baseline a controller with a perfect model of gravity achieves. Its diagnostics report
/// e and the prescribed bounds, like the paper's, and `lambda_hat = 1 / drives`.
#[derive(Clone, Debug)]
pub struct PdLaw<G, const J: usize> {
    gravity: G,
    kp_nm_rad: [f64; J],
    kd_nm_s_rad: [f64; J],
    drives: f64,
    funnel: Funnel<f64, J>,
    last: [JointDiag<f64>; J],
}

impl<G: GravityModel<J>, const J: usize> PdLaw<G, J> {
    /// PD gains per joint, `drives` drives per joint (at least one), tracking the funnel.
    pub fn new(
        gravity: G,
        kp_nm_rad: [f64; J],
        kd_nm_s_rad: [f64; J],
        drives: usize,
        funnel: Funnel<f64, J>,
    ) -> Self {
        Self {
            gravity,
            kp_nm_rad,
            kd_nm_s_rad,
            drives: drives.max(1) as f64,
            funnel,
            last: [JointDiag::zero(); J],
        }
    }
}

impl<G: GravityModel<J>, const J: usize> ControlLaw<J> for PdLaw<G, J> {
    type Scalar = f64;

    fn step(&mut self, t: Duration, q: &[f32; J], q_dot: &[f32; J]) -> LawOutput<f64, J> {
        let r = self.funnel.reference(t);
        let b = self.funnel.bounds(t);
        let q = q.map(f64::from);
        let g = self.gravity.gravity_nm(&q);
        let mut out = LawOutput {
            command_nm: [0.0; J],
            fault: None,
            outside: None,
            error_rad: [0.0; J],
        };
        for i in 0..J {
            let e = q[i] - r.q_rad[i];
            let e_dot = f64::from(q_dot[i]) - r.q_dot_rad_s[i];
            let tau = g[i] - self.kp_nm_rad[i] * e - self.kd_nm_s_rad[i] * e_dot;
            out.command_nm[i] = tau / self.drives;
            let d = &mut self.last[i];
            d.e_rad = e;
            out.error_rad[i] = e as f32;
            d.xi_lo_rad = b[i].lo;
            d.xi_hi_rad = b[i].hi;
            d.theta = b[i].theta(e);
            d.tau_hat_nm = tau;
            d.lambda_hat = 1.0 / self.drives;
        }
        out.outside = first_outside(&self.last);
        out
    }

    fn diagnostics(&self) -> [JointDiag<f64>; J] {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ctrl::Config;

    struct Flat;

    impl GravityModel<2> for Flat {
        fn gravity_nm(&self, _q: &[f64; 2]) -> [f64; 2] {
            [1.0, 2.0]
        }
    }

    #[test]
    fn the_paper_law_is_the_controller_on_the_tick_clock() {
        let reference = Reference::paper();
        let make = || {
            Controller::<f64, 2, 256>::new(Config::paper(1e-3), GridBasis::paper(), [0.2, -0.2])
                .unwrap()
        };
        let mut law = PaperLaw::new(make(), &reference);
        let mut direct = make();
        let ticks = reference.ticked::<f64>();
        for k in 0..5u64 {
            let t = Duration::from_micros(k * 1000);
            let (q, qd) = ([0.2f32, 1.8], [0.01f32, -0.02]);
            let a = law.step(t, &q, &qd);
            let b = direct.step(
                k as f64 * 1e-3,
                &q.map(f64::from),
                &qd.map(f64::from),
                &ticks.sample_us(k * 1000),
            );
            assert_eq!(a.command_nm, b.command_nm);
            assert_eq!(law.diagnostics(), b.joints);
        }
        assert_eq!(law.w_norm(), direct.w_norm());
    }

    #[test]
    fn pd_splits_over_the_drives_and_reports_against_the_funnel() {
        let reference = Reference::paper();
        let funnel = Funnel::new(&reference, [BoundParams::paper(); 2]);
        let mut pd = PdLaw::new(Flat, [100.0, 50.0], [10.0, 5.0], 2, funnel);
        // q = q_d(0) + [0.1, 0], q_dot = q_d_dot(0).
        let out = pd.step(Duration::ZERO, &[0.1, 2.0], &[0.3, 0.0]);
        assert!((out.command_nm[0] - (1.0 - 10.0) / 2.0).abs() < 1e-6);
        assert!((out.command_nm[1] - 2.0 / 2.0).abs() < 1e-6);
        let d = pd.diagnostics()[0];
        assert!((d.e_rad - 0.1).abs() < 1e-7);
        assert_eq!((d.xi_lo_rad, d.xi_hi_rad), (-1.0, 1.0));
        assert!(pd.w_norm()[0].is_nan());
    }
}
