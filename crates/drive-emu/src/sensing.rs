//! Sensing and actuation as real drives give them: what each emulated drive reports is not the
//! plant's exact state, and what it delivers is not its setpoint at once.
//!
//! - **Quantisation**: the position is counted in whole encoder counts (`counts_per_turn`).
//! - **Noise**: independent, seeded, zero-mean noise on each drive's position and velocity
//!   (Irwin-Hall: the sum of 12 uniforms minus 6, unit variance, bounded at 6 sigma, no
//!   transcendental functions on a no_std target).
//! - **Latency**: a report carries the state measured `latency_periods` control periods before
//!   it is sent (0 to [`MAX_LATENCY_PERIODS`]).
//! - **Torque response**: each drive's torque follows its setpoint as a first-order lag of
//!   bandwidth `torque_bandwidth_hz`; the torque held over a period is the lag's exact mean over
//!   it (zero-order-hold setpoint), so the energy the plant receives is the lag's.
//!
//! None of this is in the paper, which assumes exact states and instantaneous torque.

use heapless::Deque;
use manipulator::{PlantState, Real};

use crate::XorShift;

/// Longest measurement latency, periods.
pub const MAX_LATENCY_PERIODS: usize = 4;

/// How the drives sense and actuate. [`Sensing::IDEAL`] is the paper's assumption.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sensing {
    /// Encoder counts per turn (None: continuous).
    pub counts_per_turn: Option<u32>,
    /// Standard deviation of the position noise, rad.
    pub position_noise_rad: f64,
    /// Standard deviation of the velocity noise, rad/s.
    pub velocity_noise_rad_s: f64,
    /// Age of the state a report carries, control periods.
    pub latency_periods: usize,
    /// Bandwidth of the drive's torque response, Hz (None: instantaneous).
    pub torque_bandwidth_hz: Option<f64>,
    /// Seed of the noise.
    pub seed: u64,
}

impl Sensing {
    /// Exact, instantaneous, no delay.
    pub const IDEAL: Self = Self {
        counts_per_turn: None,
        position_noise_rad: 0.0,
        velocity_noise_rad_s: 0.0,
        latency_periods: 0,
        torque_bandwidth_hz: None,
        seed: 1,
    };

    /// Checks every value; `Err` names the field and the rule.
    ///
    /// # Errors
    /// `(field, rule)` of the first bad value.
    pub fn validate(&self) -> Result<(), (&'static str, &'static str)> {
        if self.counts_per_turn == Some(0) {
            return Err(("counts_per_turn", "must be >= 1"));
        }
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        if !ok(self.position_noise_rad) {
            return Err(("position_noise_rad", "must be finite and >= 0"));
        }
        if !ok(self.velocity_noise_rad_s) {
            return Err(("velocity_noise_rad_s", "must be finite and >= 0"));
        }
        if self.latency_periods > MAX_LATENCY_PERIODS {
            return Err(("latency_periods", "must be <= 4"));
        }
        if let Some(b) = self.torque_bandwidth_hz
            && !(b.is_finite() && b > 0.0)
        {
            return Err(("torque_bandwidth_hz", "must be finite and > 0"));
        }
        Ok(())
    }
}

/// One unit-variance sample, bounded to +-6.
fn unit_noise(rng: &mut XorShift) -> f64 {
    let mut s = 0.0;
    for _ in 0..12 {
        s += rng.next_unit();
    }
    s - 6.0
}

/// The sensing state of the arm: noise generator, past states, each drive's delivered torque.
#[derive(Clone, Debug)]
pub struct Sensors<T, const J: usize, const M: usize> {
    cfg: Sensing,
    rng: XorShift,
    /// The states at the starts of the last periods, newest last.
    history: Deque<PlantState<T, J>, { MAX_LATENCY_PERIODS + 1 }>,
    /// Each drive's delivered torque at the end of the last period, Nm.
    torque_nm: [[T; M]; J],
    /// For the period T it was computed for: exp(-2 pi f_bw T) and the mean factor
    /// (1 - that) / (2 pi f_bw T).
    lag: Option<(T, T, T)>,
}

impl<T: Real, const J: usize, const M: usize> Sensors<T, J, M> {
    /// Sensors as in `cfg` (validated).
    pub fn new(cfg: Sensing) -> Self {
        Self {
            cfg,
            rng: XorShift::new(cfg.seed),
            history: Deque::new(),
            torque_nm: [[T::zero(); M]; J],
            lag: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &Sensing {
        &self.cfg
    }

    /// Records the state at the start of a period and returns the one a report sent now carries.
    pub fn measure(&mut self, now: &PlantState<T, J>) -> PlantState<T, J> {
        if self.history.is_full() {
            self.history.pop_front();
        }
        let _ = self.history.push_back(*now);
        let back = self.cfg.latency_periods.min(self.history.len() - 1);
        let k = self.history.len() - 1 - back;
        self.history.iter().nth(k).copied().unwrap_or(*now)
    }

    /// What drive `j` of joint `i` reports for the joint state `s` (quantised, noisy).
    pub fn report(&mut self, s: &PlantState<T, J>, i: usize) -> (f64, f64) {
        let mut q = s.q_rad[i].to_f64();
        let mut qd = s.q_dot_rad_s[i].to_f64();
        if self.cfg.position_noise_rad > 0.0 {
            q += self.cfg.position_noise_rad * unit_noise(&mut self.rng);
        }
        if self.cfg.velocity_noise_rad_s > 0.0 {
            qd += self.cfg.velocity_noise_rad_s * unit_noise(&mut self.rng);
        }
        if let Some(cpt) = self.cfg.counts_per_turn {
            let per_count = 2.0 * core::f64::consts::PI / f64::from(cpt);
            q = round(q / per_count) * per_count;
        }
        (q, qd)
    }

    /// The torques the drives hold over the next period of `dt_s` for their setpoints `cmd_nm`.
    pub fn actuate(&mut self, cmd_nm: &[[T; M]; J], dt_s: T) -> [[T; M]; J] {
        let Some(f) = self.cfg.torque_bandwidth_hz else {
            self.torque_nm = *cmd_nm;
            return *cmd_nm;
        };
        let (a, mean) = match self.lag {
            Some((t, a, m)) if t == dt_s => (a, m),
            _ => {
                let x = T::lit(2.0 * core::f64::consts::PI * f) * dt_s;
                let a = (-x).exp_nonpos();
                let m = (T::one() - a) / x;
                self.lag = Some((dt_s, a, m));
                (a, m)
            }
        };
        core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                let (c, t0) = (cmd_nm[i][j], self.torque_nm[i][j]);
                self.torque_nm[i][j] = c + (t0 - c) * a;
                c + (t0 - c) * mean
            })
        })
    }
}

/// Round half away from zero without std.
fn round(x: f64) -> f64 {
    let t = x as i64 as f64;
    let f = x - t;
    if f >= 0.5 {
        t + 1.0
    } else if f <= -0.5 {
        t - 1.0
    } else {
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(q: f64) -> PlantState<f64, 1> {
        PlantState {
            q_rad: [q],
            q_dot_rad_s: [0.5],
        }
    }

    #[test]
    fn ideal_sensing_is_exact() {
        let mut s = Sensors::<f64, 1, 2>::new(Sensing::IDEAL);
        let m = s.measure(&state(0.123456789));
        assert_eq!(s.report(&m, 0), (0.123456789, 0.5));
        assert_eq!(s.actuate(&[[3.0, -1.0]], 1e-3), [[3.0, -1.0]]);
    }

    #[test]
    fn quantisation_latency_and_noise() {
        let cfg = Sensing {
            counts_per_turn: Some(4096),
            latency_periods: 1,
            ..Sensing::IDEAL
        };
        let mut s = Sensors::<f64, 1, 1>::new(cfg);
        let per = 2.0 * core::f64::consts::PI / 4096.0;
        // The first report has no older state: it carries the present one.
        let m = s.measure(&state(10.4 * per));
        assert_eq!(s.report(&m, 0).0, 10.0 * per);
        let m = s.measure(&state(20.6 * per));
        assert_eq!(s.report(&m, 0).0, 10.0 * per, "one period old");
        let m = s.measure(&state(-3.5 * per));
        assert_eq!(s.report(&m, 0).0, 21.0 * per);
        // Noise: zero mean and the asked-for deviation, within sampling error (n = 20000).
        let cfg = Sensing {
            position_noise_rad: 1e-3,
            velocity_noise_rad_s: 0.0,
            ..Sensing::IDEAL
        };
        let mut s = Sensors::<f64, 1, 1>::new(cfg);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| s.report(&state(0.0), 0).0).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!(mean.abs() < 3e-5, "{mean}");
        assert!((sd / 1e-3 - 1.0).abs() < 0.03, "{sd}");
        assert!(xs.iter().all(|x| x.abs() <= 6e-3));
    }

    #[test]
    fn torque_lag_is_first_order_with_the_exact_mean() {
        // 100 Hz at 1 kHz: after 1/(2 pi 100) s = 1.59 periods a step reaches 1 - 1/e.
        let cfg = Sensing {
            torque_bandwidth_hz: Some(100.0),
            ..Sensing::IDEAL
        };
        let mut s = Sensors::<f64, 1, 1>::new(cfg);
        let x = 2.0 * core::f64::consts::PI * 100.0 * 1e-3;
        let first = s.actuate(&[[10.0]], 1e-3)[0][0];
        assert!((first - 10.0 * (1.0 - (1.0 - (-x).exp()) / x)).abs() < 1e-12);
        let mut end = 0.0;
        for _ in 0..1000 {
            end = s.actuate(&[[10.0]], 1e-3)[0][0];
        }
        assert!((end - 10.0).abs() < 1e-9, "settles on the setpoint");
        let bad = Sensing {
            torque_bandwidth_hz: Some(0.0),
            ..Sensing::IDEAL
        };
        assert_eq!(
            bad.validate(),
            Err(("torque_bandwidth_hz", "must be finite and > 0"))
        );
    }
}
