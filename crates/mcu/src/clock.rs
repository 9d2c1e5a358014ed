//! Time from a free-running counter, and the control period's lateness measured against it.
//!
//! A timer interrupt says that a period is due, not when it was due: reading the lateness from the
//! interrupt's own timer (which restarts every period) sees it modulo one period, so an overrun
//! of 2.5 periods reads as half a period. [`PeriodClock`] instead extends a free-running 32-bit
//! counter (DWT CYCCNT wraps every 25.6 s at 168 MHz) to 64 bits and compares it with the
//! drift-free schedule of [`seam::Ticker`]: the lateness it reports is the time since the oldest
//! deadline not yet served, however many periods that is.

use seam::{Duration, Instant, Ticker};

/// A wrapping 32-bit up-counter extended to 64 bits.
///
/// Read it at least once per wrap (25.6 s at 168 MHz; the control period is 1 ms and the
/// watchdog resets the MCU long before a wrap could be missed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FreeRunning {
    ticks_per_us: u32,
    last_raw: u32,
    ticks: u64,
}

impl FreeRunning {
    /// A counter of `ticks_per_us` ticks per microsecond (at least 1), read as `raw` at time zero.
    #[inline]
    pub const fn new(ticks_per_us: u32, raw: u32) -> Self {
        Self {
            ticks_per_us: if ticks_per_us == 0 { 1 } else { ticks_per_us },
            last_raw: raw,
            ticks: 0,
        }
    }

    /// Time since the first reading, given the counter's present value.
    #[inline]
    pub fn now(&mut self, raw: u32) -> Instant {
        self.ticks = self
            .ticks
            .wrapping_add(u64::from(raw.wrapping_sub(self.last_raw)));
        self.last_raw = raw;
        Instant::from_micros(self.ticks / u64::from(self.ticks_per_us))
    }
}

/// What one control interrupt is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tick {
    /// The deadline this period serves (the cycle's `now`).
    pub deadline: Instant,
    /// When the interrupt ran.
    pub now: Instant,
    /// How late: the time since the oldest deadline not yet served (a period or more after an
    /// overrun).
    pub lateness: Duration,
    /// Deadlines skipped because they were a whole period or more behind (0 normally).
    pub missed: u64,
}

/// The control period's schedule against a [`FreeRunning`] counter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PeriodClock {
    counter: FreeRunning,
    ticker: Ticker,
    overruns: u64,
    missed: u64,
}

impl PeriodClock {
    /// The first deadline at `first`, one every `period`, timed by `counter`.
    #[inline]
    pub const fn new(counter: FreeRunning, first: Instant, period: Duration) -> Self {
        Self {
            counter,
            ticker: Ticker::new(first, period),
            overruns: 0,
            missed: 0,
        }
    }

    /// Called at the start of each control interrupt with the counter's value: the deadline to
    /// serve and how late it is. Deadlines a period or more behind are skipped (the loop resumes
    /// on its grid instead of running them back to back) and counted.
    pub fn tick(&mut self, raw: u32) -> Tick {
        let now = self.counter.now(raw);
        let lateness = now.saturating_since(self.ticker.deadline());
        let missed = self.ticker.skip_missed(now);
        if missed > 0 {
            self.overruns = self.overruns.saturating_add(1);
            self.missed = self.missed.saturating_add(missed);
        }
        Tick {
            deadline: self.ticker.tick(),
            now,
            lateness,
            missed,
        }
    }

    /// The time now, given the counter's value, without taking a deadline (for other
    /// interrupts: the CAN status change).
    #[inline]
    pub fn now(&mut self, raw: u32) -> Instant {
        self.counter.now(raw)
    }

    /// Overruns so far: interrupts that found one or more whole periods missed.
    #[inline]
    pub const fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Deadlines skipped so far.
    #[inline]
    pub const fn missed(&self) -> u64 {
        self.missed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_counter_extends_across_wraps() {
        // 168 ticks per us; start 1,000 ticks before the wrap.
        let start = u32::MAX - 999;
        let mut c = FreeRunning::new(168, start);
        assert_eq!(c.now(start), Instant::ZERO);
        // 26 s in steps of 1 ms crosses the 32-bit wrap (25.56 s at 168 MHz) once.
        let mut raw = start;
        for _ in 0..26_000 {
            raw = raw.wrapping_add(168_000);
            c.now(raw);
        }
        assert_eq!(c.now(raw), Instant::from_micros(26_000_000));
        assert!(raw < start, "the raw counter wrapped");
    }

    #[test]
    fn an_overrun_of_several_periods_is_reported_in_full() {
        let tpu = 25;
        let period = Duration::from_millis(1);
        let mut clock = PeriodClock::new(
            FreeRunning::new(tpu, 0),
            Instant::from_micros(1_000),
            period,
        );
        let at = |us: u32| us * tpu;
        // On time, and 20 us late.
        let t = clock.tick(at(1_000));
        assert_eq!(
            (t.deadline, t.lateness, t.missed),
            (Instant::from_micros(1_000), Duration::ZERO, 0)
        );
        let t = clock.tick(at(2_020));
        assert_eq!((t.lateness, t.missed), (Duration::from_micros(20), 0));
        // The period due at 3 ms ran until 5.5 ms: the next interrupt, at 5.5 ms, is 2.5 ms
        // late, not 0.5 ms (what the period timer alone would say); deadlines 3 and 4 ms are
        // skipped and 5 ms is served.
        let t = clock.tick(at(5_500));
        assert_eq!(t.lateness, Duration::from_micros(2_500));
        assert_eq!((t.deadline, t.missed), (Instant::from_micros(5_000), 2));
        // Back on the grid.
        let t = clock.tick(at(6_003));
        assert_eq!(
            (t.deadline, t.lateness, t.missed),
            (Instant::from_micros(6_000), Duration::from_micros(3), 0)
        );
        assert_eq!((clock.overruns(), clock.missed()), (1, 2));
    }

    #[test]
    fn early_interrupts_are_not_late() {
        let mut clock = PeriodClock::new(
            FreeRunning::new(1, 0),
            Instant::from_micros(1_000),
            Duration::from_millis(1),
        );
        let t = clock.tick(990);
        assert_eq!((t.lateness, t.missed), (Duration::ZERO, 0));
    }
}
