//! One sampled control period of the paper's controller, joining bounds \[25\]-\[28\], virtual
//! control \[33\]-\[34\], the RBF network \[5\]-\[7\], the control law \[49\] and the adaptive laws \[45\],
//! \[46\], \[50\]; the output is the actuator command v_i = lambda_hat_i tau_hat_i of \[20\].
//!
//! The period is pure: measured q, q_dot, the reference sample and the time in, the command and
//! diagnostics out. The adaptive states are integrated with the configured nominal period, never
//! with a measured interval, so timing jitter never reaches the integrators.

use crate::adapt::{Guard, NnStep, deepens, h_step, lambda_step};
use crate::law::{LawGains, command, tau_hat};
use crate::virtual_control::virtual_control;
use crate::{Basis, BoundParams, Config, ConfigError, Fault, GridBasis, Real, RefSample};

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

/// A re-initialised funnel starts at this many times the present |error|: the error then sits
/// at theta = 1/2 of it.
pub const REINIT_SPAN: f64 = 2.0;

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
    /// |W_hat_i| after the last pass, where the pass summed the squares on the way (the host's
    /// materialised pass); `None` before the first pass, after a reset, and on the MCU.
    w_norm_last: Option<[T; J]>,
    s: CacheLines<[T; N]>,
    fault: Option<Fault>,
    last: [JointDiag<T>; J],
    /// The funnel of each joint: the configured bounds, or those of its last re-initialisation
    /// ([`Controller::reinit_funnel`]), sampled at `t_s - funnel_t0_s`.
    funnel: [BoundParams<T>; J],
    funnel_t0_s: [T; J],
    /// The time of the last period, s.
    last_t_s: T,
    /// R1-R3 resolved once from the configuration, per joint (`Guard::saturated` is set each
    /// period).
    guards: [Guard<T>; J],
    /// R3: the dead-zone on z, rad/s (0: none).
    dead_zone_rad_s: T,
    /// F4: beta_r * T (0: none).
    robust_layer: T,
    /// R4: the smallest drive limit of each joint, Nm (infinite: not known or R4 off).
    command_limit_nm: [T; J],
    /// R4: the direction joint i's command was clamped in last period (+1, -1, 0).
    saturated: [T; J],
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
        cfg.check_initial_error(&e0_rad)?;
        let zero = JointDiag::zero();
        let mut c = Self {
            cfg,
            basis,
            lambda_hat: [T::zero(); J],
            h_hat: [T::zero(); J],
            w: CacheLines([[T::zero(); N]; J]),
            w_scale: [T::one(); J],
            w_norm_last: None,
            s: CacheLines([T::zero(); N]),
            fault: None,
            last: [zero; J],
            funnel: cfg.joints.map(|j| j.bounds),
            funnel_t0_s: [T::zero(); J],
            last_t_s: T::zero(),
            guards: core::array::from_fn(|i| {
                let none = Guard::none();
                Guard {
                    step_frac: cfg.lambda_step_frac,
                    lambda_range: cfg.lambda_range.unwrap_or(none.lambda_range),
                    h_range_nm: cfg.h_hat_range_nm.unwrap_or(none.h_range_nm),
                    leak_per_s: cfg.leakage_per_s.unwrap_or(T::zero()),
                    lambda_home: cfg.joints[i].lambda_hat0,
                    h_home_nm: cfg.joints[i].h_hat0,
                    saturated: T::zero(),
                }
            }),
            dead_zone_rad_s: cfg.dead_zone_rad_s.unwrap_or(T::zero()),
            robust_layer: cfg.robust_layer_beta.map_or(T::zero(), |b| b * cfg.dt_s),
            command_limit_nm: [T::lit(f64::INFINITY); J],
            saturated: [T::zero(); J],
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
        self.w_norm_last = None;
        self.saturated = [T::zero(); J];
        self.funnel = self.cfg.joints.map(|j| j.bounds);
        self.funnel_t0_s = [T::zero(); J];
        self.fault = None;
    }

    /// Re-initialises joint `i`'s funnel around its present error (the last period's): from the
    /// last period's time on, both bounds start at `REINIT_SPAN` times |e| (at least twice
    /// rho_inf) and shrink back to the configured rho_inf at the configured rates. Beyond the
    /// paper: a recovery when the error has left its bounds, which the prescribed performance no
    /// longer covers. Returns false (nothing changed) for a joint that does not exist or an error
    /// that is not finite.
    pub fn reinit_funnel(&mut self, i: usize) -> bool {
        let (Some(f), Some(d)) = (self.funnel.get_mut(i), self.last.get(i)) else {
            return false;
        };
        let e = d.e_rad.abs();
        if !e.is_finite() {
            return false;
        }
        let span = T::lit(REINIT_SPAN);
        let two = T::lit(2.0);
        f.rho0_lo_rad = (span * e).max_cmp(two * f.rho_inf_lo_rad);
        f.rho0_hi_rad = (span * e).max_cmp(two * f.rho_inf_hi_rad);
        self.funnel_t0_s[i] = self.last_t_s;
        true
    }

    /// Tells R4 (`Config::anti_windup`) the command limit of each joint, Nm: the smallest limit
    /// of its drives, since every drive gets the same command and the first to clamp changes what
    /// the joint receives. Non-finite or non-positive limits switch R4 off for that joint.
    pub fn set_command_limits(&mut self, limits_nm: [T; J]) {
        if self.cfg.anti_windup {
            self.command_limit_nm = limits_nm.map(|l| {
                if l > T::zero() && l.is_finite() {
                    l
                } else {
                    T::lit(f64::INFINITY)
                }
            });
        }
    }

    /// The direction R4 sees `cmd` clamped in for joint `i`: +1, -1, or 0.
    #[inline]
    fn saturation(&self, i: usize, cmd: T) -> T {
        if cmd.abs() < self.command_limit_nm[i] {
            T::zero()
        } else if cmd > T::zero() {
            T::one()
        } else {
            -T::one()
        }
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

    /// |W_hat_i| per joint: from the last pass where it summed the squares (the host), else
    /// computed here ([`Controller::w_norm_swept`]; a diagnostic the MCU's step does not pay
    /// for, about 1,000 instructions a sweep there).
    pub fn w_norm(&self) -> [T; J] {
        self.w_norm_last.unwrap_or_else(|| self.w_norm_swept())
    }

    /// |W_hat_i| per joint by a sweep over the weights.
    pub fn w_norm_swept(&self) -> [T; J] {
        core::array::from_fn(|i| {
            // Partial sums in lanes: independent chains the host vectorises (one left-to-right
            // sum is a 256-long chain of dependent additions). Chunks of a compile-time length
            // and a reduction in vector order ((0 + 2) + (1 + 3)); an eight-lane version with
            // neighbours paired made the compiler shuffle every chunk, 3x the instructions.
            let (chunks, rest) = self.w.0[i].as_chunks::<4>();
            let mut acc = [T::zero(); 4];
            for c in chunks {
                for k in 0..4 {
                    acc[k] += c[k] * c[k];
                }
            }
            let tail = rest.iter().fold(T::zero(), |a, x| a + *x * *x);
            let sum = ((acc[0] + acc[2]) + (acc[1] + acc[3])) + tail;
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
        // The diagnostics are written in place, field by field (a local array cleared and copied
        // out cost 130 instructions a period on the M4F, for J = 2). Until the second loop below,
        // `self.last` holds last period's f_hat, which R4 reads; a NonFiniteState fault leaves
        // this period's e, bounds, z, tau_hat and f_hat beside last period's lambda_hat and h_hat.
        let mut zvec = [[T::zero(); J]; 4];
        let mut z = [T::zero(); J];
        let mut zeta = [T::zero(); J];
        self.last_t_s = t_s;
        for (i, j) in cfg.joints.iter().enumerate() {
            let b = self.funnel[i].sample(t_s - self.funnel_t0_s[i]);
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
            let d = &mut self.last[i];
            d.e_rad = e;
            d.xi_lo_rad = b.lo;
            d.xi_hi_rad = b.hi;
            d.theta = a.theta;
            d.alpha_rad_s = a.alpha;
            d.alpha_dot_rad_s2 = a.alpha_dot;
            d.z_rad_s = z[i];
        }

        // One sweep reads the weights for f_hat and applies [50] to them (z does not depend on
        // f_hat). With z and S finite the new weights are finite too.
        // R3: the adaptive laws see z less its dead-zone (a continuous soft threshold: 0 inside,
        // z -+ dz outside, so adaptation does not switch on and off at the edge); the control law
        // keeps z.
        let dz = self.dead_zone_rad_s;
        let za: [T; J] = core::array::from_fn(|i| z[i] - z[i].clamp_cmp(-dz, dz));
        let steps: [NnStep<T>; J] = core::array::from_fn(|i| {
            let j = &cfg.joints[i];
            let mut st = NnStep::new(self.w_scale[i], za[i], j.nn_gain, j.sigma_mod, dt);
            // R4 on [50]: the update adds `add * S` (S >= 0), so |f_hat| grows when `add` has
            // f_hat's sign; the robust term -f_hat^2 z / .. pushes v towards -sign(z). v is not
            // known before the pass computes f_hat, so this uses last period's clamp and f_hat.
            let grows = st.add * self.last[i].f_hat_nm >= T::zero();
            if grows && deepens(-za[i], self.saturated[i]) {
                st.add = T::zero();
            }
            st
        });
        let pass =
            self.basis
                .weights_pass(&zvec, &mut self.s.0, &mut self.w.0, &steps.map(|st| st.add));
        let mut f_hat = [T::zero(); J];
        for i in 0..J {
            f_hat[i] = steps[i].old_scale * pass.dot[i];
            self.w_scale[i] = steps[i].finish(&mut self.w.0[i]);
        }
        // |W_hat| = |scale| |w|, the same before and after `finish` folds the scale in.
        self.w_norm_last = pass
            .w_sq
            .map(|sq| core::array::from_fn(|i| steps[i].new_scale.abs() * sq[i].sqrt()));

        let mut cmd = [T::zero(); J];
        let mut lam = self.lambda_hat;
        let mut h = self.h_hat;
        let mut sat = [T::zero(); J];
        for (i, j) in cfg.joints.iter().enumerate() {
            let layer_w = cfg
                .boundary_layer_beta
                .map_or(T::zero(), |beta| beta * dt * self.lambda_hat[i]);
            // F4: the robust term's slope at z = 0, lambda_hat f_hat^2 / epsilon, bounded by
            // 1 / (beta_r T) through a wider epsilon.
            let epsilon = j
                .epsilon
                .max_cmp(self.robust_layer * self.lambda_hat[i] * f_hat[i] * f_hat[i]);
            let g = LawGains {
                k4: j.k4,
                k5: j.k5,
                k6: j.k6,
                epsilon,
            };
            let th = tau_hat(
                &g,
                z[i],
                self.last[i].e_rad,
                zeta[i],
                self.h_hat[i],
                f_hat[i],
                layer_w,
            );
            cmd[i] = command(self.lambda_hat[i], th);
            self.last[i].tau_hat_nm = th;
            self.last[i].f_hat_nm = f_hat[i];
            let guard = Guard {
                saturated: self.saturation(i, cmd[i]),
                ..self.guards[i]
            };
            // Adaptive laws with this period's z and tau_hat (Euler).
            lam[i] = lambda_step(lam[i], j.c, za[i], th, dt, &guard);
            h[i] = h_step(h[i], j.h_gain, za[i], dt, self.lambda_hat[i], &guard);
            sat[i] = guard.saturated;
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
        self.saturated = sat;
        for i in 0..J {
            self.last[i].lambda_hat = lam[i];
            self.last[i].h_hat_nm = h[i];
        }
        Output {
            command_nm: cmd,
            fault: None,
            joints: self.last,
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
mod tests;
