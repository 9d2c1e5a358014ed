//! Timing jitter of the real control cycle on this host, against `cyclictest` (Debian `rt-tests`)
//! measured at the same time, with the same period and priority, as the yardstick of what the
//! kernel allows. These machines are shared and their kernel is not real-time: only a comparison
//! with the yardstick of the same run means anything, never a fixed maximum.
//!
//! Our loop runs the whole period of `host-sim run` in real time: the emulated drives, the
//! in-process bus, the control cycle with the paper's controller, the plant. Wake-up latency is
//! the start of the period minus its deadline; execution time is the period's work.

use std::process::{Command, Stdio};

use seam::{Duration, Instant};

use crate::law::{self, AnyLaw, ControllerKind};
use crate::rt::{self, Histogram, Timing};
use crate::scenario::{Precision, Scenario};
use crate::sim::{closed_loop, cycle_config};

/// The cyclictest yardstick's figures, us.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Yardstick {
    /// Median latency.
    pub p50: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// Maximum.
    pub max: u64,
    /// Samples.
    pub count: u64,
    /// Deadlines it would have missed: for every sample at least one period late, the number of
    /// whole periods it was late by (a host stall of 25 ms costs any 1 kHz task 25 deadlines).
    pub missed_equiv: u64,
}

/// One slice of the interleaved measurement: the p99 wake-up latency of cyclictest's slice and
/// of ours right after it, us.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slice {
    /// Ours.
    pub ours_p99: u64,
    /// cyclictest's, just before.
    pub cyclictest_p99: u64,
    /// Our missed deadlines, as a fraction of the slice's periods.
    pub ours_missed: f64,
    /// cyclictest's missed-deadline equivalent, as a fraction of its samples.
    pub cyclictest_missed: f64,
}

impl Slice {
    /// Our missed deadlines beyond cyclictest's in this slice (the bound: under 1 %).
    pub fn missed_excess(&self) -> f64 {
        self.ours_missed - self.cyclictest_missed
    }

    /// The CI bound on our p99 in this slice: 1.5 x cyclictest's + 50 us.
    pub fn bound_us(&self) -> f64 {
        1.5 * self.cyclictest_p99 as f64 + 50.0
    }

    /// Ours over the bound (<= 1 passes).
    pub fn ratio(&self) -> f64 {
        self.ours_p99 as f64 / self.bound_us()
    }
}

/// The result: ours and cyclictest's.
#[derive(Debug)]
pub struct JitterReport {
    /// Our control loop.
    pub ours: Timing,
    /// cyclictest.
    pub cyclictest: Yardstick,
    /// Slice by slice, in the order they ran.
    pub slices: Vec<Slice>,
    /// What real-time scheduling was granted.
    pub rt: String,
    /// Period, us.
    pub period_us: u64,
}

/// cyclictest's `-h` histogram, with its overflow samples counted at its maximum.
#[derive(Clone, Debug, Default)]
pub struct CyclictestHistogram {
    h: Histogram,
}

impl CyclictestHistogram {
    /// Parses one run's output.
    ///
    /// # Errors
    /// No `# Max Latencies` line (not cyclictest `-h` output).
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut h = Histogram::default();
        let (mut max, mut overflow) = (None, 0);
        for line in text.lines() {
            let l = line.trim();
            if let Some(rest) = l.strip_prefix("# Max Latencies:") {
                max = rest
                    .split_whitespace()
                    .filter_map(|x| x.parse::<u64>().ok())
                    .max();
            } else if let Some(rest) = l.strip_prefix("# Histogram Overflows:") {
                overflow = rest
                    .split_whitespace()
                    .filter_map(|x| x.parse::<u64>().ok())
                    .sum();
            } else if !l.starts_with('#') {
                let mut it = l.split_whitespace();
                if let (Some(us), Some(n)) = (it.next(), it.next())
                    && let (Ok(us), Ok(n)) = (us.parse::<u64>(), n.parse::<u64>())
                    && n > 0
                {
                    h.record_n(us, n);
                }
            }
        }
        let max = max.ok_or("cyclictest output has no '# Max Latencies' line")?;
        // Samples past the histogram's range count as the run's maximum.
        h.record_n(max, overflow);
        Ok(Self { h })
    }

    /// Adds another run's histogram.
    pub fn merge(&mut self, other: &Self) {
        self.h.merge(&other.h);
    }

    /// Quantiles and missed-deadline equivalent; `period_us` converts late samples into missed
    /// deadlines.
    ///
    /// # Errors
    /// No samples.
    pub fn yardstick(&self, period_us: u64) -> Result<Yardstick, String> {
        let count = self.h.count();
        if count == 0 {
            return Err("cyclictest recorded no samples".into());
        }
        let p = period_us.max(1);
        let missed_equiv = self.h.iter().map(|(us, n)| n * (us / p)).sum::<u64>();
        Ok(Yardstick {
            p50: self.h.quantile(0.5),
            p99: self.h.quantile(0.99),
            p999: self.h.quantile(0.999),
            max: self.h.max(),
            count,
            missed_equiv,
        })
    }
}

/// Parses cyclictest's `-h` histogram output into quantiles.
///
/// # Errors
/// Not cyclictest output, or no samples.
pub fn parse_cyclictest(text: &str, period_us: u64) -> Result<Yardstick, String> {
    CyclictestHistogram::parse(text)?.yardstick(period_us)
}

/// Seconds per slice of the interleaved measurement.
pub const SLICE_S: u64 = 1;

/// Runs our loop and cyclictest for `seconds` each at `period_us` and SCHED_FIFO `priority`,
/// interleaved in one-second slices (cyclictest, then ours, and so on): both see the same spells
/// of host noise, neither competes with the other for a CPU, and each pair of slices is one
/// piece of evidence for the check.
///
/// # Errors
/// cyclictest missing or failing.
pub fn measure(seconds: u64, period_us: u64, priority: i32) -> Result<JitterReport, String> {
    let slice = (SLICE_S * 1_000_000 / period_us).max(1);
    let granted = rt::make_realtime(priority);
    let mut s = Scenario::paper();
    s.control_hz = 1e6 / period_us as f64;
    s.controller.dt_s = period_us as f64 * 1e-6;
    let period = Duration::from_micros(period_us);
    // The timing fault would stop the controller at the first late period of this non-real-time
    // kernel and the rest would time an idle cycle; here lateness is measured, not enforced.
    let mut ccfg = cycle_config::<2>(&s);
    ccfg.max_lateness = Duration::from_millis(1000);
    let AnyLaw::F32(law) = law::build(&s, ControllerKind::Paper, Precision::F32)? else {
        return Err("the jitter loop runs the MCU's f32 controller".into());
    };
    let mut cl = closed_loop(&s, ccfg, law);
    let mut ours = Timing::default();
    let mut yard = CyclictestHistogram::default();
    let mut slices = Vec::new();
    // Virtual time of the loop: it stands still while cyclictest has the machine.
    let mut virtual_now = Instant::ZERO;
    for _ in 0..seconds.div_ceil(SLICE_S).max(1) {
        let out = Command::new("cyclictest")
            .args([
                "-q",
                "-m",
                "-p",
                &priority.to_string(),
                "-i",
                &period_us.to_string(),
            ])
            .args(["-l", &slice.to_string(), "-h", "20000", "-t", "1"])
            .stdin(Stdio::null())
            .output()
            .map_err(|e| format!("cannot run cyclictest (Debian package rt-tests): {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "cyclictest failed: {}",
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        let this = CyclictestHistogram::parse(&String::from_utf8_lossy(&out.stdout))?;
        let y = this.yardstick(period_us)?;
        let cyclictest_p99 = y.p99;
        let cyclictest_missed = y.missed_equiv as f64 / (y.count + y.missed_equiv).max(1) as f64;
        yard.merge(&this);

        let start = rt::now();
        let base = virtual_now;
        let mut n = 0u64;
        let t = rt::periodic(period, |wall_now, late| {
            let now = base + wall_now.saturating_since(start);
            virtual_now = now;
            cl.step(now, late, &mut ());
            n += 1;
            n < slice
        });
        slices.push(Slice {
            ours_p99: t.latency.quantile(0.99),
            cyclictest_p99,
            ours_missed: t.missed as f64 / (t.periods + t.missed).max(1) as f64,
            cyclictest_missed,
        });
        ours.merge(&t);
        virtual_now += period;
    }
    let cyclictest = yard.yardstick(period_us)?;
    Ok(JitterReport {
        ours,
        cyclictest,
        slices,
        rt: granted,
        period_us,
    })
}

impl JitterReport {
    /// Missed deadlines as a fraction of the periods.
    pub fn missed_fraction(&self) -> f64 {
        self.ours.missed as f64 / (self.ours.periods + self.ours.missed).max(1) as f64
    }

    /// The deadlines the kernel itself made any task of this period miss in this run
    /// (cyclictest's late samples), as a fraction of the periods.
    pub fn yardstick_missed_fraction(&self) -> f64 {
        self.cyclictest.missed_equiv as f64
            / (self.cyclictest.count + self.cyclictest.missed_equiv).max(1) as f64
    }

    /// The median over slices of our missed deadlines beyond cyclictest's in the same slice
    /// (the bound: under 1 %): a host stall in one slice moves it by one place.
    pub fn median_missed_excess(&self) -> f64 {
        median(self.slices.iter().map(Slice::missed_excess).collect()).unwrap_or(f64::INFINITY)
    }

    /// The bound on missed deadlines over the whole run, reported beside the per-slice one:
    /// 1 % beyond what the yardstick missed in the same run.
    pub fn missed_bound(&self) -> f64 {
        0.01 + self.yardstick_missed_fraction()
    }

    /// The CI bound on our p99 latency over the whole run: 1.5 x cyclictest's p99 + 50 us.
    pub fn p99_bound_us(&self) -> f64 {
        1.5 * self.cyclictest.p99 as f64 + 50.0
    }

    /// The median over slices of our p99 against its bound in the same slice (<= 1 passes):
    /// one slice that met a host stall moves it by one place, a loop that got slower moves
    /// every slice.
    pub fn median_ratio(&self) -> f64 {
        median(self.slices.iter().map(Slice::ratio).collect()).unwrap_or(f64::INFINITY)
    }

    /// Whether the run meets the CI bounds, with the reasons it does not: over the slices, the
    /// median of our p99 within 1.5 x cyclictest's + 50 us of the same slice, and the median of
    /// our missed deadlines under 1 % beyond cyclictest's in the same slice.
    pub fn check(&self) -> Result<(), String> {
        let mut why = Vec::new();
        if self.slices.len() < 5 {
            why.push(format!(
                "{} slices: at least 5 are needed to decide",
                self.slices.len()
            ));
        }
        let m = self.median_ratio();
        if m > 1.0 {
            why.push(format!(
                "the median over {} slices of our p99 against 1.5 x cyclictest's p99 + 50 us in the same slice is {m:.2} (over 1)",
                self.slices.len()
            ));
        }
        let excess = self.median_missed_excess();
        if excess >= 0.01 {
            why.push(format!(
                "the median over {} slices of our missed deadlines beyond cyclictest's in the same slice is {:.2} % (limit 1 %)",
                self.slices.len(),
                excess * 100.0
            ));
        }
        if why.is_empty() {
            Ok(())
        } else {
            Err(why.join("; "))
        }
    }

    /// The side-by-side table.
    pub fn table(&self) -> String {
        let o = &self.ours;
        let c = &self.cyclictest;
        format!(
            "jitter at {} us, {} ({} periods)\n\
             {:<22} {:>8} {:>8} {:>8} {:>8} {:>10}\n\
             {:<22} {:>8} {:>8} {:>8} {:>8} {:>10}\n\
             {:<22} {:>8} {:>8} {:>8} {:>8} {:>10}\n\
             {:<22} {:>8} {:>8} {:>8} {:>8}\n\
             whole run: our p99 {} us, 1.5 x {} + 50 = {:.0} us; missed < 1 % + cyclictest's {:.3} % (ours {:.3} %)\n\
             slices (ours / cyclictest p99, us): {}\n\
             check: median over {} slices of our p99 / (1.5 x cyclictest's + 50 us) = {:.2} (pass <= 1), of our missed deadlines beyond cyclictest's {:.3} % (pass < 1 %); ours / cyclictest's p99, median over slices {:.2}\n",
            self.period_us,
            self.rt,
            o.periods,
            "wake-up latency (us)",
            "p50",
            "p99",
            "p99.9",
            "max",
            "missed",
            "control loop",
            o.latency.quantile(0.5),
            o.latency.quantile(0.99),
            o.latency.quantile(0.999),
            o.latency.max(),
            o.missed,
            "cyclictest",
            c.p50,
            c.p99,
            c.p999,
            c.max,
            c.missed_equiv,
            "cycle time (us)",
            o.exec.quantile(0.5),
            o.exec.quantile(0.99),
            o.exec.quantile(0.999),
            o.exec.max(),
            o.latency.quantile(0.99),
            c.p99,
            self.p99_bound_us(),
            self.yardstick_missed_fraction() * 100.0,
            self.missed_fraction() * 100.0,
            self.slices
                .iter()
                .map(|s| format!("{}/{}", s.ours_p99, s.cyclictest_p99))
                .collect::<Vec<_>>()
                .join(" "),
            self.slices.len(),
            self.median_ratio(),
            self.median_missed_excess() * 100.0,
            self.median_plain_ratio()
        )
    }

    /// The median over slices of our p99 / cyclictest's p99 (the figure the loop is tuned on).
    pub fn median_plain_ratio(&self) -> f64 {
        median(
            self.slices
                .iter()
                .map(|s| s.ours_p99 as f64 / s.cyclictest_p99.max(1) as f64)
                .collect(),
        )
        .unwrap_or(f64::NAN)
    }
}

/// The median (the mean of the middle two of an even count); `None` when empty.
fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The yardstick of the check tests: p99 60 us (so the bound is 140 us), 5 missed in 1,005.
    const YARD: Yardstick = Yardstick {
        p50: 20,
        p99: 60,
        p999: 500,
        max: 9000,
        count: 1000,
        missed_equiv: 5,
    };

    fn report(ours_latency: &[u64], ours_missed: u64, yard: Yardstick) -> JitterReport {
        let mut ours = Timing::default();
        for us in ours_latency {
            ours.latency.record(*us);
        }
        ours.periods = ours_latency.len() as u64;
        ours.missed = ours_missed;
        let slices = vec![
            Slice {
                ours_p99: ours.latency.quantile(0.99),
                cyclictest_p99: yard.p99,
                ours_missed: ours.missed as f64 / (ours.periods + ours.missed).max(1) as f64,
                cyclictest_missed: yard.missed_equiv as f64
                    / (yard.count + yard.missed_equiv) as f64,
            };
            5
        ];
        JitterReport {
            ours,
            cyclictest: yard,
            slices,
            rt: String::new(),
            period_us: 1000,
        }
    }

    /// The decision is the median over slices: one or two slices that met a host stall do not
    /// fail it; a loop slower in most slices does; too few slices cannot decide.
    #[test]
    fn the_p99_check_decides_on_the_median_slice() {
        let yard = YARD;
        let lat = vec![30; 1000];
        let slice = |ours_p99, cyclictest_p99| Slice {
            ours_p99,
            cyclictest_p99,
            ours_missed: 0.0,
            cyclictest_missed: 0.0,
        };
        let mut r = report(&lat, 0, yard);
        // Bound 1.5 x 60 + 50 = 140 us in every slice.
        r.slices = vec![
            slice(120, 60),
            slice(900, 60),
            slice(130, 60),
            slice(5000, 60),
            slice(100, 60),
        ];
        assert!(
            r.check().is_ok(),
            "two stalled slices of five: {}",
            r.median_ratio()
        );
        assert!((r.median_ratio() - 130.0 / 140.0).abs() < 1e-12);
        r.slices = vec![
            slice(150, 60),
            slice(900, 60),
            slice(141, 60),
            slice(130, 60),
            slice(100, 60),
        ];
        let err = r.check().unwrap_err();
        assert!(err.contains("median over 5 slices"), "{err}");
        r.slices.truncate(4);
        assert!(r.check().unwrap_err().contains("4 slices: at least 5"));
        // A stall that made ours miss 30 % of one slice's deadlines (and none elsewhere) does
        // not fail the missed-deadline bound; misses in most slices do.
        let mut r = report(&lat, 0, yard);
        r.slices[2].ours_missed = 0.3;
        assert!(r.check().is_ok(), "{:?}", r.check());
        for s in &mut r.slices[..3] {
            s.ours_missed = 0.02;
        }
        assert!(r.check().unwrap_err().contains("missed deadlines beyond"));
    }

    /// Missed deadlines: under 1 % beyond those the yardstick itself missed.
    #[test]
    fn check_applies_both_bounds_against_the_yardstick() {
        let yard = YARD;
        let lat: Vec<u64> = (0..1000).map(|k| if k < 985 { 30 } else { 130 }).collect();
        assert!(
            report(&lat, 10, yard).check().is_ok(),
            "p99 130 <= 140, 1 % missed < 1.5 %"
        );
        let slow: Vec<u64> = (0..1000).map(|k| if k < 985 { 30 } else { 141 }).collect();
        assert!(
            report(&slow, 0, yard)
                .check()
                .unwrap_err()
                .contains("median over 5 slices")
        );
        let err = report(&lat, 16, yard).check().unwrap_err();
        assert!(err.contains("missed deadlines"), "{err}");
    }

    #[test]
    fn cyclictest_histogram_is_parsed() {
        let text = "# /dev/cpu_dma_latency set to 0us\n000000 000000\n000001 000010\n000002 000080\n000003 000009\n002500 000001\n# Total: 000000100\n# Min Latencies: 00001\n# Avg Latencies: 00002\n# Max Latencies: 02500\n# Histogram Overflows: 00000\n";
        let y = parse_cyclictest(text, 1000).unwrap();
        assert_eq!(
            y,
            Yardstick {
                p50: 2,
                p99: 3,
                // Above 2 ms the histogram resolves 2 us: 2500 reads as its bucket's top, 2501.
                p999: 2501,
                max: 2501,
                count: 100,
                missed_equiv: 2
            }
        );
        assert!(parse_cyclictest("nothing", 1000).is_err());
    }
}
