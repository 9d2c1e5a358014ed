//! The host's real-time loop: absolute deadlines on CLOCK_MONOTONIC (`clock_nanosleep` with
//! TIMER_ABSTIME through rustix, on a drift-free [`Ticker`]), SCHED_FIFO (thread-priority) and
//! `mlockall` (rustix) when permitted, missed periods skipped and counted, and the one histogram
//! type of the host (HdrHistogram) for wake-up latency, execution time and cyclictest's figures.

use hdrhistogram::Histogram as Hdr;
use rustix::mm::{MlockAllFlags, mlockall};
use rustix::thread::clock_nanosleep_absolute;
use rustix::time::{ClockId, Timespec, clock_gettime};
use seam::{Duration, Instant, Ticker};
use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    set_thread_priority_and_policy, thread_native_id,
};

/// A flag SIGINT and SIGTERM set (and do nothing else): the long-running commands look at it
/// once a period and end cleanly (`run` and `campaign` writing what they have, `controller`
/// after its stop frames).
///
/// # Errors
/// The handlers could not be installed.
pub fn stop_on_signals() -> std::io::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))?;
    }
    Ok(stop)
}

/// Microseconds on CLOCK_MONOTONIC.
pub fn now() -> Instant {
    let ts = clock_gettime(ClockId::Monotonic);
    Instant::from_micros(ts.tv_sec as u64 * 1_000_000 + ts.tv_nsec as u64 / 1000)
}

/// Sleeps until `deadline` (absolute, CLOCK_MONOTONIC), resuming after signals.
pub fn sleep_until(deadline: Instant) {
    let us = deadline.as_micros();
    let ts = Timespec {
        tv_sec: (us / 1_000_000) as _,
        tv_nsec: ((us % 1_000_000) * 1000) as _,
    };
    while clock_nanosleep_absolute(ClockId::Monotonic, &ts) == Err(rustix::io::Errno::INTR) {}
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

/// Asks for SCHED_FIFO at `priority` (1 to 99), locks memory and requests zero CPU wake-up
/// latency (`/dev/cpu_dma_latency`); returns what was granted, in words.
pub fn make_realtime(priority: i32) -> String {
    let qos = if hold_cpu_dma_latency_zero() {
        ", cpu_dma_latency 0"
    } else {
        ", cpu_dma_latency not settable"
    };
    let locked = mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE).is_ok();
    let fifo = u8::try_from(priority)
        .ok()
        .and_then(|p| ThreadPriorityValue::try_from(p).ok())
        .is_some_and(|p| {
            set_thread_priority_and_policy(
                thread_native_id(),
                ThreadPriority::Crossplatform(p),
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
            )
            .is_ok()
        });
    let what = match (fifo, locked) {
        (true, true) => format!("SCHED_FIFO priority {priority}, memory locked"),
        (true, false) => format!("SCHED_FIFO priority {priority}; mlockall not permitted (pages may fault)"),
        (false, true) => "SCHED_FIFO not permitted: running at normal priority (expect more jitter); memory locked".into(),
        (false, false) => "SCHED_FIFO and mlockall not permitted: running at normal priority (expect more jitter)".into(),
    };
    what + qos
}

/// Largest value a histogram holds, us (one minute); larger values count as this.
const HIST_MAX_US: u64 = 60_000_000;

/// A histogram of microsecond values (HdrHistogram, three significant digits: exact to 1 us up
/// to 2 ms), the one histogram type of the host.
#[derive(Clone, Debug)]
pub struct Histogram {
    h: Hdr<u64>,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            h: Hdr::new_with_max(HIST_MAX_US, 3)
                .unwrap_or_else(|_| unreachable!("valid constant bounds")),
        }
    }
}

impl Histogram {
    /// Records one value.
    pub fn record(&mut self, us: u64) {
        self.record_n(us, 1);
    }

    /// Records `n` values of `us`.
    pub fn record_n(&mut self, us: u64, n: u64) {
        self.h.saturating_record_n(us.min(HIST_MAX_US), n);
    }

    /// Number of values.
    pub fn count(&self) -> u64 {
        self.h.len()
    }

    /// Largest value, us.
    pub fn max(&self) -> u64 {
        self.h.max()
    }

    /// Adds another histogram's values.
    pub fn merge(&mut self, other: &Self) {
        // Same bounds on both sides: the addition cannot fail.
        let _ = self.h.add(&other.h);
    }

    /// The `p`-quantile (0..1), us.
    pub fn quantile(&self, p: f64) -> u64 {
        self.h.value_at_quantile(p)
    }

    /// (value, count) of every recorded value, ascending (values above 2 ms to within 0.1 %).
    pub fn iter(&self) -> impl Iterator<Item = (u64, u64)> + '_ {
        self.h
            .iter_recorded()
            .map(|v| (v.value_iterated_to(), v.count_at_value()))
    }
}

/// Timing of a periodic run.
#[derive(Clone, Debug, Default)]
pub struct Timing {
    /// Wake-up latency: start of the period minus its deadline, us.
    pub latency: Histogram,
    /// Execution time of the body, us.
    pub exec: Histogram,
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
        let mut h = Histogram::default();
        for us in 1..=100 {
            h.record(us);
        }
        h.record(5000);
        assert_eq!(h.count(), 101);
        assert_eq!(h.quantile(0.5), 51);
        assert_eq!(h.quantile(0.99), 100);
        // Above 2 ms, three significant digits: 5000 us within 0.1 %.
        assert!(
            (5000..=5005).contains(&h.quantile(1.0)),
            "{}",
            h.quantile(1.0)
        );
        assert!((5000..=5005).contains(&h.max()));
        let mut g = Histogram::default();
        g.record_n(7, 3);
        g.merge(&h);
        assert_eq!((g.count(), g.quantile(0.0)), (104, 1));
        assert_eq!(g.iter().next(), Some((1, 1)));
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
