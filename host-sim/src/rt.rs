//! The host's real-time loop: absolute deadlines on CLOCK_MONOTONIC (`clock_nanosleep` with
//! TIMER_ABSTIME, so the schedule never drifts), SCHED_FIFO and `mlockall` when permitted, missed
//! periods skipped and counted, and fixed-size histograms of wake-up latency and execution time.
#![allow(unsafe_code)] // three libc calls, each with its SAFETY note

use seam::{Duration, Instant, Ticker};

/// Microseconds on CLOCK_MONOTONIC.
pub fn now() -> Instant {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    Instant::from_micros(ts.tv_sec as u64 * 1_000_000 + ts.tv_nsec as u64 / 1000)
}

/// Sleeps until `deadline` (absolute, CLOCK_MONOTONIC), resuming after signals.
pub fn sleep_until(deadline: Instant) {
    let us = deadline.as_micros();
    let ts = libc::timespec {
        tv_sec: (us / 1_000_000) as libc::time_t,
        tv_nsec: ((us % 1_000_000) * 1000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

/// Held open for the life of the process: a PM QoS request for zero CPU wake-up latency (the
/// kernel keeps the CPUs out of deep idle states while it is open), as cyclictest does.
static DMA_LATENCY: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();

fn hold_cpu_dma_latency_zero() -> bool {
    use std::io::Write;
    if DMA_LATENCY.get().is_some() {
        return true;
    }
    let Ok(mut f) = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
    else {
        return false;
    };
    if f.write_all(&0i32.to_ne_bytes()).is_err() {
        return false;
    }
    DMA_LATENCY.set(f).is_ok()
}

/// Asks for SCHED_FIFO at `priority`, locks memory and requests zero CPU wake-up latency
/// (`/dev/cpu_dma_latency`); returns what was granted, in words.
pub fn make_realtime(priority: i32) -> String {
    let qos = if hold_cpu_dma_latency_zero() {
        ", cpu_dma_latency 0"
    } else {
        ", cpu_dma_latency not settable"
    };
    // SAFETY: plain syscalls with valid arguments; failure is reported through the return value.
    let locked = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0;
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is valid for the call; pid 0 is the calling thread.
    let fifo = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0;
    let what = match (fifo, locked) {
        (true, true) => format!("SCHED_FIFO priority {priority}, memory locked"),
        (true, false) => format!("SCHED_FIFO priority {priority}; mlockall not permitted (pages may fault)"),
        (false, true) => "SCHED_FIFO not permitted: running at normal priority (expect more jitter); memory locked".into(),
        (false, false) => "SCHED_FIFO and mlockall not permitted: running at normal priority (expect more jitter)".into(),
    };
    what + qos
}

/// A histogram of microsecond values in 1 us buckets up to `N - 1` us, plus an overflow bucket
/// that keeps the largest value seen.
#[derive(Clone, Debug)]
pub struct Histogram<const N: usize> {
    buckets: Box<[u64; N]>,
    overflow: u64,
    max_us: u64,
    count: u64,
}

impl<const N: usize> Default for Histogram<N> {
    fn default() -> Self {
        Self {
            buckets: Box::new([0; N]),
            overflow: 0,
            max_us: 0,
            count: 0,
        }
    }
}

impl<const N: usize> Histogram<N> {
    /// Records one value.
    pub fn record(&mut self, us: u64) {
        self.count += 1;
        self.max_us = self.max_us.max(us);
        match self.buckets.get_mut(us as usize) {
            Some(b) => *b += 1,
            None => self.overflow += 1,
        }
    }

    /// Number of values.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Largest value, us.
    pub fn max(&self) -> u64 {
        self.max_us
    }

    /// Adds another histogram's values.
    pub fn merge(&mut self, other: &Self) {
        for (a, b) in self.buckets.iter_mut().zip(other.buckets.iter()) {
            *a += b;
        }
        self.overflow += other.overflow;
        self.max_us = self.max_us.max(other.max_us);
        self.count += other.count;
    }

    /// The `p`-quantile (0..1), us; values in the overflow bucket count as the maximum.
    pub fn quantile(&self, p: f64) -> u64 {
        let target = ((self.count as f64) * p).ceil().max(1.0) as u64;
        let mut acc = 0;
        for (us, n) in self.buckets.iter().enumerate() {
            acc += n;
            if acc >= target {
                return us as u64;
            }
        }
        self.max_us
    }
}

/// Timing of a periodic run.
#[derive(Clone, Debug, Default)]
pub struct Timing {
    /// Wake-up latency: start of the period minus its deadline, us.
    pub latency: Histogram<20_000>,
    /// Execution time of the body, us.
    pub exec: Histogram<20_000>,
    /// Periods whose deadline had passed before the previous one finished: skipped.
    pub missed: u64,
    /// Periods run.
    pub periods: u64,
}

impl Timing {
    /// Adds another run's timing.
    pub fn merge(&mut self, other: &Self) {
        self.latency.merge(&other.latency);
        self.exec.merge(&other.exec);
        self.missed += other.missed;
        self.periods += other.periods;
    }
}

/// Runs `body(now, lateness)` every `period` from now on absolute deadlines until it returns
/// false. When a period overruns its successors' deadlines, those periods are skipped (counted in
/// `missed`) rather than run back to back, and the loop resumes on the original grid; the first
/// period after the gap gets its lateness measured from the earliest deadline it missed, so an
/// overrun reaches the cycle's timing check.
pub fn periodic(period: Duration, mut body: impl FnMut(Instant, Duration) -> bool) -> Timing {
    let mut t = Timing::default();
    let mut ticker = Ticker::new(now() + period, period);
    let mut owed: Option<Instant> = None;
    loop {
        let next = ticker.tick();
        sleep_until(next);
        let start = now();
        t.latency.record(start.saturating_since(next).as_micros());
        let late = start.saturating_since(owed.take().unwrap_or(next));
        let go = body(start, late);
        t.exec.record(now().saturating_since(start).as_micros());
        t.periods += 1;
        if !go {
            return t;
        }
        let due = ticker.deadline();
        let behind = ticker.skip_missed(now());
        if behind > 0 {
            owed = Some(due);
            t.missed += behind;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_quantiles() {
        let mut h = Histogram::<200>::default();
        for us in 1..=100 {
            h.record(us);
        }
        h.record(5000);
        assert_eq!(h.count(), 101);
        assert_eq!(h.quantile(0.5), 51);
        assert_eq!(h.quantile(0.99), 100);
        assert_eq!(h.quantile(1.0), 5000);
        assert_eq!(h.max(), 5000);
    }

    /// A body that overruns by more than two periods skips those periods instead of bursting,
    /// and the next period is told how late it is against the first deadline it missed.
    #[test]
    fn overruns_are_skipped_counted_and_reported_as_lateness() {
        let mut k = 0;
        let mut late_after = Duration::ZERO;
        let t = periodic(Duration::from_millis(2), |_, late| {
            k += 1;
            if k == 4 {
                late_after = late;
            }
            if k == 3 {
                std::thread::sleep(std::time::Duration::from_millis(7));
            }
            k < 10
        });
        assert_eq!(t.periods, 10);
        assert!(t.missed >= 2, "missed {}", t.missed);
        assert!(
            late_after >= Duration::from_millis(4),
            "lateness after the overrun {late_after:?}"
        );
    }
}
