//! One sampled control period of the paper's controller, joining bounds \[25\]-\[28\], virtual
//! control \[33\]-\[34\], the RBF network \[5\]-\[7\], the control law \[49\] and the adaptive laws \[45\],
//! \[46\], \[50\]; the output is the actuator command v_i = lambda_hat_i tau_hat_i of \[20\].
//!
//! The period is pure: measured q, q_dot, the reference sample and the time in, the command and
//! diagnostics out. The adaptive states are integrated with the configured nominal period, never
//! with a measured interval, so timing jitter never reaches the integrators.

use crate::adapt::{NnStep, h_step, lambda_step};
use crate::law::{LawGains, command, tau_hat};
use crate::virtual_control::virtual_control;
use crate::{Basis, Config, ConfigError, Fault, GridBasis, Real, RefSample};

/// Per-joint diagnostics of one period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointDiag<T> {
    /// Tracking error e = q - q_d, rad.
    pub e_rad: T,
    /// Lower bound xi_1(t), rad.
    pub xi_lo_rad: T,
    /// Upper bound xi_2(t), rad.
    pub xi_hi_rad: T,
    /// theta of \[27\] (below 1 inside the bounds).
    pub theta: T,
    /// Virtual control alpha, rad/s.
    pub alpha_rad_s: T,
    /// Its time derivative alpha_dot (analytic), rad/s^2.
    pub alpha_dot_rad_s2: T,
    /// z = q_dot - alpha, rad/s.
    pub z_rad_s: T,
    /// tau_hat of \[49\], Nm.
    pub tau_hat_nm: T,
    /// NN output f_hat, Nm.
    pub f_hat_nm: T,
    /// h_hat after this period's update, Nm.
    pub h_hat_nm: T,
    /// lambda_hat after this period's update.
    pub lambda_hat: T,
}

impl<T: Real> JointDiag<T> {
    /// All zero: the diagnostics before the first period.
    pub fn zero() -> Self {
        let z = T::zero();
        Self {
            e_rad: z,
            xi_lo_rad: z,
            xi_hi_rad: z,
            theta: z,
            alpha_rad_s: z,
            alpha_dot_rad_s2: z,
            z_rad_s: z,
            tau_hat_nm: z,
            f_hat_nm: z,
            h_hat_nm: z,
            lambda_hat: z,
        }
    }
}

/// The result of one period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Output<T, const J: usize> {
    /// v_i, Nm: the command every drive of joint i receives. Zero while a fault is latched.
    pub command_nm: [T; J],
    /// The latched fault, if any.
    pub fault: Option<Fault>,
    /// Per-joint diagnostics (from the last good period while a fault is latched).
    pub joints: [JointDiag<T>; J],
}

/// An array starting on a 64-byte cache line on the host, whose NN pass streams through the
/// weights and S(Z) with vector loads: without it an f32 step took 1.2 times as long, depending
/// on where the controller happened to live (criterion, alternating runs). Not on the MCU: it
/// has no cache, and the padding cost 190 instructions per cycle in copies and 3.4 KiB of stack.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(not(target_arch = "arm"), repr(align(64)))]
struct CacheLines<A>(A);

/// The controller for `J` joints with an `N`-node RBF network over basis `B`.
///
/// All storage is inline: `size_of::<Controller<f32, 2, 256>>()` is about 3 KiB.
#[derive(Clone, Debug)]
pub struct Controller<T: Real, const J: usize, const N: usize, B: Basis<T, J, N> = GridBasis<T>> {
    cfg: Config<T, J>,
    basis: B,
    lambda_hat: [T; J],
    h_hat: [T; J],
    /// W_hat = w_scale[i] * w[i], joint-major (`w[i]` are joint i's N weights, contiguous for
    /// the fused pass). The sigma-modification decay of \[50\] multiplies every weight by the same
    /// factor each period; keeping that factor apart saves a multiplication per weight.
    w: CacheLines<[[T; N]; J]>,
    w_scale: [T; J],
    s: CacheLines<[T; N]>,
    fault: Option<Fault>,
    last: [JointDiag<T>; J],
}

impl<T: Real, const J: usize, const N: usize, B: Basis<T, J, N>> Controller<T, J, N, B> {
    /// Validates `cfg` and `basis`, and checks that the initial error `e0_rad` lies strictly
    /// inside the bounds at t = 0 (the paper's requirement for prescribed performance).
    ///
    /// # Errors
    /// The first invalid value, named ([`ConfigError`]).
    pub fn new(cfg: Config<T, J>, basis: B, e0_rad: [T; J]) -> Result<Self, ConfigError> {
        cfg.validate()?;
        basis.validate()?;
        for (i, (j, e)) in cfg.joints.iter().zip(e0_rad).enumerate() {
            let b = j.bounds.sample(T::zero());
            if !(e.is_finite() && b.lo < e && e < b.hi) {
                return Err(ConfigError::InitialErrorOutsideBounds {
                    joint: i,
                    e_rad: e.to_f64(),
                    lo_rad: b.lo.to_f64(),
                    hi_rad: b.hi.to_f64(),
                });
            }
        }
        let zero = JointDiag::zero();
        let mut c = Self {
            cfg,
            basis,
            lambda_hat: [T::zero(); J],
            h_hat: [T::zero(); J],
            w: CacheLines([[T::zero(); N]; J]),
            w_scale: [T::one(); J],
            s: CacheLines([T::zero(); N]),
            fault: None,
            last: [zero; J],
        };
        c.reset();
        Ok(c)
    }

    /// Returns every adaptive state to its initial value and clears a latched fault.
    pub fn reset(&mut self) {
        for (i, j) in self.cfg.joints.iter().enumerate() {
            self.lambda_hat[i] = j.lambda_hat0;
            self.h_hat[i] = j.h_hat0;
            self.last[i].lambda_hat = j.lambda_hat0;
            self.last[i].h_hat_nm = j.h_hat0;
        }
        self.w.0 = [[T::zero(); N]; J];
        self.w_scale = [T::one(); J];
        self.fault = None;
    }

    /// The configuration.
    pub fn config(&self) -> &Config<T, J> {
        &self.cfg
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<Fault> {
        self.fault
    }

    /// lambda_hat per joint.
    pub fn lambda_hat(&self) -> [T; J] {
        self.lambda_hat
    }

    /// h_hat per joint, Nm.
    pub fn h_hat(&self) -> [T; J] {
        self.h_hat
    }

    /// The diagnostics of the last good period (what [`Output::joints`] returned).
    pub fn diagnostics(&self) -> &[JointDiag<T>; J] {
        &self.last
    }

    /// |W_hat_i| per joint. Computed on demand, not in `step`: it is a diagnostic, and a pass
    /// over the weights costs about 1,000 instructions on the MCU.
    pub fn w_norm(&self) -> [T; J] {
        core::array::from_fn(|i| {
            // Eight partial sums: independent chains the host's compiler can vectorise (one
            // left-to-right sum is a 256-long chain of dependent additions).
            let mut acc = [T::zero(); 8];
            let mut chunks = self.w.0[i].chunks_exact(8);
            for c in &mut chunks {
                for (a, x) in acc.iter_mut().zip(c) {
                    *a += *x * *x;
                }
            }
            for x in chunks.remainder() {
                acc[0] += *x * *x;
            }
            let sum =
                ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
            self.w_scale[i].abs() * sum.sqrt()
        })
    }

    /// Runs one control period at time `t_s` (seconds since the start of the funnel) with the
    /// measured joint positions `q_rad` and velocities `q_dot_rad_s` and the reference sample.
    ///
    /// Never panics, never allocates. A non-finite input latches [`Fault::NonFiniteInput`]; a
    /// non-finite result latches [`Fault::NonFiniteState`]; either way the command is zero,
    /// lambda_hat and h_hat keep their last finite values and the weights stay finite.
    pub fn step(
        &mut self,
        t_s: T,
        q_rad: &[T; J],
        q_dot_rad_s: &[T; J],
        r: &RefSample<T, J>,
    ) -> Output<T, J> {
        if self.fault.is_none() {
            let finite = |a: &[T; J]| a.iter().all(|x| x.is_finite());
            if !(t_s.is_finite()
                && finite(q_rad)
                && finite(q_dot_rad_s)
                && finite(&r.q_rad)
                && finite(&r.q_dot_rad_s)
                && finite(&r.q_ddot_rad_s2))
            {
                self.fault = Some(Fault::NonFiniteInput);
            }
        }
        if self.fault.is_some() {
            return self.safe_output();
        }

        let cfg = &self.cfg;
        let dt = cfg.dt_s;
        let mut d = self.last;
        let mut zvec = [[T::zero(); J]; 4];
        let mut z = [T::zero(); J];
        let mut zeta = [T::zero(); J];
        for (i, j) in cfg.joints.iter().enumerate() {
            let b = j.bounds.sample(t_s);
            let e = q_rad[i] - r.q_rad[i];
            let e_dot = q_dot_rad_s[i] - r.q_dot_rad_s[i];
            let a = virtual_control(
                &j.alpha_gains(),
                cfg.k3_form,
                cfg.alpha_dot_e_floor_rad,
                e,
                e_dot,
                r.q_dot_rad_s[i],
                r.q_ddot_rad_s2[i],
                &b,
            );
            z[i] = q_dot_rad_s[i] - a.alpha;
            zeta[i] = a.zeta;
            zvec[0][i] = q_rad[i];
            zvec[1][i] = q_dot_rad_s[i];
            zvec[2][i] = a.alpha;
            zvec[3][i] = a.alpha_dot;
            d[i].e_rad = e;
            d[i].xi_lo_rad = b.lo;
            d[i].xi_hi_rad = b.hi;
            d[i].theta = a.theta;
            d[i].alpha_rad_s = a.alpha;
            d[i].alpha_dot_rad_s2 = a.alpha_dot;
            d[i].z_rad_s = z[i];
        }

        // One sweep reads the weights for f_hat and applies [50] to them (z does not depend on
        // f_hat). With z and S finite the new weights are finite too.
        let steps: [NnStep<T>; J] = core::array::from_fn(|i| {
            let j = &cfg.joints[i];
            NnStep::new(self.w_scale[i], z[i], j.nn_gain, j.sigma_mod, dt)
        });
        let raw =
            self.basis
                .weights_pass(&zvec, &mut self.s.0, &mut self.w.0, &steps.map(|st| st.add));
        let mut f_hat = [T::zero(); J];
        for i in 0..J {
            f_hat[i] = steps[i].old_scale * raw[i];
            self.w_scale[i] = steps[i].finish(&mut self.w.0[i]);
        }

        let mut cmd = [T::zero(); J];
        let mut lam = self.lambda_hat;
        let mut h = self.h_hat;
        for (i, j) in cfg.joints.iter().enumerate() {
            let layer_w = cfg
                .boundary_layer_beta
                .map_or(T::zero(), |beta| beta * dt * self.lambda_hat[i]);
            let g = LawGains {
                k4: j.k4,
                k5: j.k5,
                k6: j.k6,
                epsilon: j.epsilon,
            };
            let th = tau_hat(
                &g,
                z[i],
                d[i].e_rad,
                zeta[i],
                self.h_hat[i],
                f_hat[i],
                layer_w,
            );
            cmd[i] = command(self.lambda_hat[i], th);
            d[i].tau_hat_nm = th;
            d[i].f_hat_nm = f_hat[i];
            // Adaptive laws with this period's z and tau_hat (Euler).
            lam[i] = lambda_step(
                lam[i],
                j.c,
                z[i],
                th,
                dt,
                cfg.lambda_step_frac,
                cfg.lambda_range,
            );
            h[i] = h_step(h[i], j.h_gain, z[i], dt);
        }
        if !(cmd
            .iter()
            .chain(&f_hat)
            .chain(&lam)
            .chain(&h)
            .all(|x| x.is_finite()))
        {
            self.fault = Some(Fault::NonFiniteState);
            return self.safe_output();
        }
        self.lambda_hat = lam;
        self.h_hat = h;
        for i in 0..J {
            d[i].lambda_hat = lam[i];
            d[i].h_hat_nm = h[i];
        }
        self.last = d;
        Output {
            command_nm: cmd,
            fault: None,
            joints: d,
        }
    }

    fn safe_output(&self) -> Output<T, J> {
        Output {
            command_nm: [T::zero(); J],
            fault: self.fault,
            joints: self.last,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{AnyBasis, CentresBasis, K3Form, Reference};
    use proptest::prelude::*;

    type Paper<T> = Controller<T, 2, 256>;

    fn paper<T: Real>() -> Paper<T> {
        Controller::new(
            Config::paper(1e-3),
            GridBasis::paper(),
            [T::lit(0.2), T::lit(-0.2)],
        )
        .unwrap()
    }

    #[test]
    fn first_step_matches_a_hand_evaluation() {
        let mut c = paper::<f64>();
        let r = Reference::paper().sample::<f64>(0.0);
        let q = [0.2, 1.8];
        let out = c.step(0.0, &q, &[0.0, 0.0], &r);
        // W_hat(0) = 0 so f_hat = 0; h_hat(0) = 0; xi = +-1 so zeta = 1.
        let delta = (2.0 * 0.92f64 * 0.92 + 0.5).sqrt();
        let alpha1 = 0.3 - 0.4 - 2.0 * 0.008 - delta * 0.2 - 2.0 * 0.2f64.sqrt();
        let z1 = 0.0 - alpha1;
        let th1 = -2.0 * z1 - 0.2 - 2.0 * z1 * z1 * z1 - 2.0 * z1.sqrt();
        assert!((out.joints[0].tau_hat_nm - th1).abs() < 1e-12);
        assert!((out.command_nm[0] - 0.5 * th1).abs() < 1e-12);
        assert_eq!(out.joints[0].f_hat_nm, 0.0);
        // lambda_hat(1) = 0.5 - c z tau_hat dt, within the 10 % clamp here.
        assert!((out.joints[0].lambda_hat - (0.5 - z1 * th1 * 1e-3)).abs() < 1e-12);
        assert!((out.joints[0].h_hat_nm - z1 * 1e-3).abs() < 1e-15);
    }

    #[test]
    fn initial_error_outside_bounds_is_rejected() {
        let err =
            Paper::<f64>::new(Config::paper(1e-3), GridBasis::paper(), [0.2, -1.0]).unwrap_err();
        assert_eq!(
            format!("{err}"),
            "joint 2: initial error -1 rad is outside the prescribed bounds (-1, 1)"
        );
        let bad_grid = GridBasis::new(&[-1.0, 0.0, 1.0], 2.0).unwrap();
        assert!(matches!(
            Paper::<f64>::new(Config::paper(1e-3), bad_grid, [0.0; 2]),
            Err(ConfigError::RbfSize { .. })
        ));
    }

    #[test]
    fn non_finite_input_latches_and_zeroes_the_command() {
        let mut c = paper::<f32>();
        let r = Reference::paper().sample::<f32>(0.0);
        let ok = c.step(0.0, &[0.2, 1.8], &[0.0; 2], &r);
        assert!(ok.fault.is_none() && ok.command_nm[0] != 0.0);
        let bad = c.step(0.001, &[f32::NAN, 1.8], &[0.0; 2], &r);
        assert_eq!(bad.fault, Some(Fault::NonFiniteInput));
        assert_eq!(bad.command_nm, [0.0; 2]);
        // Latched: good input does not clear it.
        let still = c.step(0.002, &[0.2, 1.8], &[0.0; 2], &r);
        assert_eq!(still.fault, Some(Fault::NonFiniteInput));
        assert_eq!(still.command_nm, [0.0; 2]);
        assert!(c.lambda_hat()[0].is_finite());
        c.reset();
        assert!(c.step(0.003, &[0.2, 1.8], &[0.0; 2], &r).fault.is_none());
    }

    #[test]
    fn literal_and_explicit_centre_variants_run() {
        let mut cfg = Config::<f64, 2>::paper(1e-3);
        cfg.k3_form = K3Form::Literal;
        let mut centres = CentresBasis::<f64, 2, 256>::new();
        for k in 0..256usize {
            let mut v = [[0.0; 2]; 4];
            for (d, x) in v.iter_mut().flatten().enumerate() {
                *x = if (k >> (7 - d)) & 1 == 0 { -1.0 } else { 1.0 };
            }
            centres.push(v, 2.0).unwrap();
        }
        let r = Reference::paper().sample::<f64>(0.5);
        let mut grid: Controller<f64, 2, 256, AnyBasis<f64, 2, 256>> =
            Controller::new(cfg, AnyBasis::Grid(GridBasis::paper()), [0.1, 0.1]).unwrap();
        let mut list: Controller<f64, 2, 256, AnyBasis<f64, 2, 256>> =
            Controller::new(cfg, AnyBasis::Centres(centres), [0.1, 0.1]).unwrap();
        for k in 0..50 {
            let t = k as f64 * 1e-3;
            let q = [r.q_rad[0] + 0.05, r.q_rad[1] - 0.05];
            let a = grid.step(t, &q, &[0.1, -0.2], &r);
            let b = list.step(t, &q, &[0.1, -0.2], &r);
            for i in 0..2 {
                assert!((a.command_nm[i] - b.command_nm[i]).abs() < 1e-12);
            }
        }
        assert!(grid.w_norm()[0] > 0.0);
    }

    /// \[50\] integrated directly, W <- (1 - dt Q m) W + dt Q z S(Z), from the step's own z, alpha
    /// and alpha_dot, against the controller's scaled representation: a sigma-modification that
    /// halves the scale every few periods exercises the folding as well.
    #[test]
    fn weights_follow_equation_50_through_scale_folding() {
        let mut cfg = Config::<f64, 2>::paper(1e-3);
        for j in &mut cfg.joints {
            j.nn_gain = 100.0;
            j.sigma_mod = 2.0; // dt Q m = 0.2 per period
        }
        let basis = GridBasis::<f64>::paper();
        let mut c: Controller<f64, 2, 256> = Controller::new(cfg, basis, [0.1, 0.1]).unwrap();
        let reference = Reference::paper();
        let mut w_ref = [[0.0f64; 256]; 2];
        let mut s = [0.0f64; 256];
        for k in 0..40 {
            let t = k as f64 * 1e-3;
            let r = reference.sample::<f64>(t);
            let q = [r.q_rad[0] + 0.05, r.q_rad[1] - 0.04];
            let qd = [0.1 + 0.01 * k as f64, -0.2];
            let out = c.step(t, &q, &qd, &r);
            assert!(out.fault.is_none());
            let d = out.joints;
            let z = [
                [q[0], q[1]],
                [qd[0], qd[1]],
                [d[0].alpha_rad_s, d[1].alpha_rad_s],
                [d[0].alpha_dot_rad_s2, d[1].alpha_dot_rad_s2],
            ];
            Basis::<f64, 2, 256>::eval(&basis, &z, &mut s);
            for i in 0..2 {
                let f: f64 = w_ref[i].iter().zip(&s).map(|(w, s)| w * s).sum();
                assert!(
                    (d[i].f_hat_nm - f).abs() <= 1e-9 * (1.0 + f.abs()),
                    "period {k} joint {i}: f_hat {} vs {f}",
                    d[i].f_hat_nm
                );
                for (w, sk) in w_ref[i].iter_mut().zip(&s) {
                    *w = (1.0 - 1e-3 * 100.0 * 2.0) * *w + 1e-3 * 100.0 * d[i].z_rad_s * sk;
                }
                let norm = w_ref[i].iter().map(|w| w * w).sum::<f64>().sqrt();
                assert!(
                    (c.w_norm()[i] - norm).abs() <= 1e-9 * norm,
                    "period {k} joint {i}: |W| {} vs {norm}",
                    c.w_norm()[i]
                );
            }
        }
        assert!(c.w_norm()[0] > 0.0);
    }

    proptest! {
        /// Any finite input in a wide envelope (errors of 10 rad, far outside the funnel, and
        /// speeds of 50 rad/s, at any time) gives a finite command and no fault.
        #[test]
        fn finite_inputs_in_a_wide_envelope_give_finite_commands(
            t in 0.0f64..1e4,
            q in prop::array::uniform2(-10.0f64..10.0),
            qd in prop::array::uniform2(-50.0f64..50.0),
            steps in 1usize..20,
        ) {
            let mut c64 = paper::<f64>();
            let mut c32 = paper::<f32>();
            let reference = Reference::paper();
            for k in 0..steps {
                let tk = t + k as f64 * 1e-3;
                let out = c64.step(tk, &q, &qd, &reference.sample(tk));
                prop_assert!(out.fault.is_none());
                prop_assert!(out.command_nm.iter().all(|v| v.is_finite()));
                let q32 = q.map(|x| x as f32);
                let out = c32.step(tk as f32, &q32, &qd.map(|x| x as f32), &reference.sample(tk));
                prop_assert!(out.fault.is_none());
                prop_assert!(out.command_nm.iter().all(|v| v.is_finite()));
            }
        }

        /// Inside the funnel, with |e_dot| < 5 rad/s, tau_hat is bounded by the sum of its terms'
        /// bounds: |alpha| < 2, so |z| < 7.6; k4|z| < 15.2, zeta|e| < 12.5 (xi >= 0.08),
        /// k5|z|^3 < 878, k6 sqrt|z| < 5.6, and |h_hat|, |f_hat| < 1 within 40 periods: < 1000 Nm.
        #[test]
        fn commands_inside_the_funnel_are_bounded(
            t in 0.0f64..100.0,
            off in prop::array::uniform2(-0.079f64..0.079),
            dev in prop::array::uniform2(-5.0f64..5.0),
            steps in 1usize..40,
        ) {
            let mut c = paper::<f64>();
            let reference = Reference::paper();
            for k in 0..steps {
                let tk = t + k as f64 * 1e-3;
                let r = reference.sample::<f64>(tk);
                let q = [r.q_rad[0] + off[0], r.q_rad[1] + off[1]];
                let qd = [r.q_dot_rad_s[0] + dev[0], r.q_dot_rad_s[1] + dev[1]];
                let lam = c.lambda_hat();
                let out = c.step(tk, &q, &qd, &r);
                prop_assert!(out.fault.is_none());
                for i in 0..2 {
                    prop_assert!(out.joints[i].tau_hat_nm.abs() < 1000.0, "tau_hat {}", out.joints[i].tau_hat_nm);
                    prop_assert!((out.command_nm[i] - lam[i] * out.joints[i].tau_hat_nm).abs() < 1e-9);
                }
            }
        }

        #[test]
        fn arbitrary_bits_never_panic(bits in prop::array::uniform8(any::<u64>())) {
            let f = bits.map(f64::from_bits);
            let mut c = paper::<f64>();
            let r = RefSample { q_rad: [f[4], f[5]], q_dot_rad_s: [f[6], f[7]], q_ddot_rad_s2: [f[0], f[1]] };
            let out = c.step(f[0], &[f[1], f[2]], &[f[3], f[4]], &r);
            prop_assert!(out.command_nm.iter().all(|v| v.is_finite()));
            let out32 = paper::<f32>().step(f[0] as f32, &[f[1] as f32, f[2] as f32], &[0.0; 2],
                &Reference::paper().sample::<f32>(0.0));
            prop_assert!(out32.command_nm.iter().all(|v| v.is_finite()));
        }
    }
}
