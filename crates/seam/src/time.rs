//! Time as values: microseconds since an arbitrary origin chosen by the shell, and a drift-free
//! periodic schedule. Nothing in this crate reads a clock: the shell reads its own (SysTick,
//! CLOCK_MONOTONIC, a virtual clock in tests) and passes the values in.

use core::ops::{Add, AddAssign};

/// A point in time, microseconds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Instant(u64);

/// A span of time, microseconds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Duration(u64);

impl Instant {
    /// The origin.
    pub const ZERO: Self = Self(0);

    /// From microseconds.
    #[inline]
    pub const fn from_micros(us: u64) -> Self {
        Self(us)
    }

    /// Microseconds since the origin.
    #[inline]
    pub const fn as_micros(self) -> u64 {
        self.0
    }

    /// `self - earlier`, or zero if `earlier` is later.
    #[inline]
    pub const fn saturating_since(self, earlier: Self) -> Duration {
        Duration(self.0.saturating_sub(earlier.0))
    }
}

impl Duration {
    /// Zero.
    pub const ZERO: Self = Self(0);

    /// From microseconds.
    #[inline]
    pub const fn from_micros(us: u64) -> Self {
        Self(us)
    }

    /// From milliseconds.
    #[inline]
    pub const fn from_millis(ms: u64) -> Self {
        Self(ms.saturating_mul(1000))
    }

    /// Microseconds.
    #[inline]
    pub const fn as_micros(self) -> u64 {
        self.0
    }

    /// Seconds as `f64`.
    #[inline]
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-6
    }
}

impl Add<Duration> for Instant {
    type Output = Instant;
    #[inline]
    fn add(self, d: Duration) -> Instant {
        Instant(self.0.saturating_add(d.0))
    }
}

impl AddAssign<Duration> for Instant {
    #[inline]
    fn add_assign(&mut self, d: Duration) {
        self.0 = self.0.saturating_add(d.0);
    }
}

/// A drift-free periodic schedule: deadline k is `start + k period` (`next += period`, never
/// "now + period"), so a late period never shifts the ones after it (RTIC's `delay_until`,
/// embassy's `Ticker`, moteus' `old_time += 1000`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Ticker {
    next: Instant,
    period: Duration,
    ticks: u64,
}

impl Ticker {
    /// The first deadline is `start`, then one every `period`.
    #[inline]
    pub const fn new(start: Instant, period: Duration) -> Self {
        Self {
            next: start,
            period,
            ticks: 0,
        }
    }

    /// The next deadline.
    #[inline]
    pub const fn deadline(&self) -> Instant {
        self.next
    }

    /// The period.
    #[inline]
    pub const fn period(&self) -> Duration {
        self.period
    }

    /// Deadlines taken so far (skipped ones included).
    #[inline]
    pub const fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Takes the next deadline and schedules the one after it; returns the deadline taken.
    #[inline]
    pub fn tick(&mut self) -> Instant {
        let due = self.next;
        self.next += self.period;
        self.ticks = self.ticks.saturating_add(1);
        due
    }

    /// Skips the deadlines a whole period or more behind `now` (an overrun longer than a period),
    /// so the loop resumes on its grid instead of running them back to back; returns how many.
    /// The next deadline, at most one period old, is then run late, and its lateness reported.
    #[inline]
    pub fn skip_missed(&mut self, now: Instant) -> u64 {
        let behind = now.saturating_since(self.next).as_micros() / self.period.as_micros().max(1);
        if behind > 0 {
            self.next += Duration::from_micros(behind.saturating_mul(self.period.as_micros()));
            self.ticks = self.ticks.saturating_add(behind);
        }
        behind
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticker_stays_on_its_grid_and_skips_missed_deadlines() {
        let ms = |t: u64| Instant::from_micros(t * 1000);
        let mut t = Ticker::new(ms(10), Duration::from_millis(1));
        assert_eq!((t.tick(), t.tick(), t.deadline()), (ms(10), ms(11), ms(12)));
        // At 14.5 ms the deadlines 12 and 13 are a period or more behind: skipped; 14 runs late.
        assert_eq!(t.skip_missed(Instant::from_micros(14_500)), 2);
        assert_eq!((t.deadline(), t.ticks()), (ms(14), 4));
        assert_eq!(t.skip_missed(Instant::from_micros(14_999)), 0);
    }
}
