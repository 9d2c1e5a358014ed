//! Faults visible on the bus, and a seeded bus-fault injector.

use seam::Duration;

/// A fault a drive reveals on the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CanFault {
    /// The drive reports `error_bits` in its heartbeat and drops to IDLE (0 Nm).
    Reported {
        /// Error bits (`canproto::axis_error`).
        error_bits: u32,
    },
    /// The drive leaves the bus: it sends nothing and hears nothing, so its watchdog expires and
    /// it goes IDLE.
    Gone,
    /// The drive's Torque_Estimate reports its command as a healthy drive's current loop would
    /// follow it, whatever it delivers: a failure after its current sensor (a broken winding, a
    /// slipping gear) or a spoofed report, beside a physical fault of the same window.
    HidesTorque,
}

/// A bus-visible fault active on `[start_s, end_s)` of physics time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CanFaultWindow {
    /// The fault.
    pub fault: CanFault,
    /// Onset, s.
    pub start_s: f64,
    /// Repair, s (None: never).
    pub end_s: Option<f64>,
}

impl CanFaultWindow {
    /// Checks the window: `start_s >= 0`, `end_s > start_s`, both finite, and at least one
    /// error bit for a reported fault.
    ///
    /// # Errors
    /// The first offending field.
    pub fn validate(&self) -> Result<(), manipulator::PlantError> {
        let err = |field, value, rule| Err(manipulator::PlantError { field, value, rule });
        if !(self.start_s >= 0.0 && self.start_s.is_finite()) {
            return err("start_s", self.start_s, "must be >= 0");
        }
        if let Some(e) = self.end_s
            && !(e > self.start_s && e.is_finite())
        {
            return err("end_s", e, "must be > start_s");
        }
        if self.fault == (CanFault::Reported { error_bits: 0 }) {
            return err("error_bits", 0.0, "must name at least one error bit");
        }
        Ok(())
    }

    /// Active at `t_s`?
    pub fn active_at(&self, t_s: f64) -> bool {
        t_s >= self.start_s && self.end_s.is_none_or(|e| t_s < e)
    }
}

/// xorshift64*: small, seeded, deterministic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct XorShift(u64);

impl XorShift {
    /// Seeded generator (seed 0 is replaced by a fixed non-zero value).
    pub const fn new(seed: u64) -> Self {
        Self(if seed == 0 {
            0x9E37_79B9_7F4A_7C15
        } else {
            seed
        })
    }

    /// Next value in [0, 1).
    pub fn next_unit(&mut self) -> f64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        (x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Dropped and delayed frames at given rates, seeded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BusFaults {
    /// Probability that a frame is lost, 0..1.
    pub drop_rate: f64,
    /// Probability that a frame is delayed, 0..1.
    pub delay_rate: f64,
    /// How long a delayed frame is held.
    pub delay: Duration,
    /// The generator.
    pub rng: XorShift,
}

impl BusFaults {
    /// Decides the fate of one frame: None = dropped, Some(d) = delivered after d.
    pub fn fate(&mut self) -> Option<Duration> {
        if self.drop_rate > 0.0 && self.rng.next_unit() < self.drop_rate {
            return None;
        }
        if self.delay_rate > 0.0 && self.rng.next_unit() < self.delay_rate {
            return Some(self.delay);
        }
        Some(Duration::ZERO)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_rates_are_close_to_what_was_asked() {
        let mut f = BusFaults {
            drop_rate: 0.1,
            delay_rate: 0.2,
            delay: Duration::from_micros(1500),
            rng: XorShift::new(7),
        };
        let (mut dropped, mut delayed) = (0, 0);
        for _ in 0..100_000 {
            match f.fate() {
                None => dropped += 1,
                Some(d) if d > Duration::ZERO => delayed += 1,
                Some(_) => {}
            }
        }
        assert!((9_500..10_500).contains(&dropped), "{dropped}");
        // Delays are drawn among the frames not dropped: 0.2 * 0.9.
        assert!((17_300..18_700).contains(&delayed), "{delayed}");
        let mut a = XorShift::new(3);
        let mut b = XorShift::new(3);
        assert_eq!(a.next_unit(), b.next_unit());
    }
}
