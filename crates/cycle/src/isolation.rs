//! Which drive failed, from the drives' own feedback: each Get_Torques report (Torque_Target,
//! Torque_Estimate) of a drive in control is a residual, the estimate's departure from the
//! target. A drive whose departure passes its threshold for `persistence` reports in a row is
//! flagged, with the kind of failure it looks like and its estimated stuck torque or
//! effectiveness; the flag clears after `clear_reports` reports in a row within the threshold.
//!
//! This goes beyond the paper, whose compensation (\[15\]-\[16\], lambda_hat and h_hat) absorbs a
//! fault without knowing which drive has it. The kinds are the paper's stuck actuator (\[13\]) and
//! the emulator's physical faults: idle (0 Nm), frozen (holding the torque of the fault's onset),
//! stuck (any other constant), loss of effectiveness (a fraction of the command, \[14\] with
//! 0 < sigma < 1). The monitor needs no arm model; it trusts the drive's estimate, which ODrive
//! computes from its measured current and torque constant.
//!
//! The departure is measured from the range of setpoints the drive may still be following (its
//! newest, the report's target, and the cycle's commands over the drive's response time, from
//! the cycle): a healthy drive slewing after its command, through its current loop and a torque
//! frame lost or late, is not departing. It counts when beyond `min(departure_nm,
//! departure_frac * |target|)`, never below `floor_nm` (the estimate's own resolution).

use seam::Duration;

/// Thresholds and persistence of the monitor, and what the cycle does with a flagged drive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IsolationConfig {
    /// A departure of this many Nm is a failure whatever the command.
    pub departure_nm: f32,
    /// A departure of this fraction of the command is a failure whatever its size.
    pub departure_frac: f32,
    /// No departure below this is a failure, Nm: the estimate's resolution and noise.
    pub floor_nm: f32,
    /// Reports in a row beyond the threshold before the drive is flagged (at least 1).
    pub persistence: u8,
    /// Reports in a row within the threshold before a flag clears (at least 1).
    pub clear_reports: u8,
    /// Move a flagged drive's share onto the joint's healthy drives ([`crate::allocation`]);
    /// false: report only, the paper's compensation alone.
    pub reallocate: bool,
    /// The constant torque a flagged drive is commanded while isolated, Nm: a repaired drive
    /// follows it and clears, an idle or stuck one does not.
    pub probe_nm: f32,
    /// How long a drive entering the share (cleared, or back after a recovery) takes to reach
    /// its full weight.
    pub transfer: Duration,
    /// Re-allocating, what a flagged drive gets: None, the probe; Some(hold), IDLE
    /// (Set_Axis_State), and after `hold` a trial: the recovery path re-arms it (each trial one
    /// of its `Recovery::max_attempts`, with their backoff), and once settled it re-enters the
    /// share with its monitor reset, flagged and idled again if it still departs.
    pub idle_hold: Option<Duration>,
}

impl IsolationConfig {
    /// 2 Nm or 10 % of the command, a 0.1 Nm floor (ODrive's current sensing resolves about
    /// that much torque on a small motor), flagged on the first report beyond and cleared
    /// after ten within (150 ms at the paper scenario's 15 ms report interval); report only.
    /// When re-allocating: a 0.5 Nm probe (five times the floor), a 50 ms transfer.
    pub const DEFAULT: Self = Self {
        departure_nm: 2.0,
        departure_frac: 0.1,
        floor_nm: 0.1,
        persistence: 1,
        clear_reports: 10,
        reallocate: false,
        probe_nm: 0.5,
        transfer: Duration::from_millis(50),
        idle_hold: None,
    };

    /// The departure that counts as a failure for a `target_nm` command.
    pub fn threshold_nm(&self, target_nm: f32) -> f32 {
        // By comparison: `f32::min` and `max` are calls on the M4F.
        let frac = self.departure_frac * target_nm.abs();
        let t = if frac < self.departure_nm {
            frac
        } else {
            self.departure_nm
        };
        if t > self.floor_nm { t } else { self.floor_nm }
    }
}

/// What a flagged drive looks like from its reports.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FailureKind {
    /// Delivers about 0 Nm whatever it is commanded.
    Idle,
    /// Holds the torque it delivered before the departure began.
    Frozen {
        /// That torque, Nm.
        torque_nm: f32,
    },
    /// Delivers a constant torque whatever it is commanded.
    Stuck {
        /// That torque, Nm.
        torque_nm: f32,
    },
    /// Delivers a fraction of its command.
    Loss {
        /// The fraction (0 to 1).
        effectiveness: f32,
    },
    /// Reports that it follows its commands but does not deliver its part of a zero-sum
    /// excitation ([`crate::joint_check`]): a failure its own estimate hides.
    Hidden {
        /// The joint's response to the excitation, rad/s^2 (0 for a healthy pair).
        response_rad_s2: f32,
    },
}

impl FailureKind {
    /// Whether a drive of this kind would have reported `estimate_nm` for `target_nm`, within
    /// `floor_nm`.
    pub fn explains(&self, target_nm: f32, estimate_nm: f32, floor_nm: f32) -> bool {
        let expected = match *self {
            Self::Idle => 0.0,
            Self::Frozen { torque_nm } | Self::Stuck { torque_nm } => torque_nm,
            Self::Loss { effectiveness } => effectiveness * target_nm,
            // Its reports say nothing of it.
            Self::Hidden { .. } => return false,
        };
        (estimate_nm - expected).abs() < floor_nm
    }
}

impl core::fmt::Display for FailureKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::Idle => f.write_str("idle (0 Nm whatever its command)"),
            Self::Frozen { torque_nm } | Self::Stuck { torque_nm } => {
                f.write_str(if matches!(self, Self::Frozen { .. }) {
                    "frozen at "
                } else {
                    "stuck at "
                })?;
                write_fixed(f, torque_nm, 100)?;
                f.write_str(" Nm")
            }
            Self::Loss { effectiveness } => {
                f.write_str("loss of effectiveness (")?;
                write_fixed(f, effectiveness * 100.0, 1)?;
                f.write_str(" % of its command)")
            }
            Self::Hidden { response_rad_s2 } => {
                f.write_str("misses its part of a zero-sum excitation (joint response ")?;
                write_fixed(f, response_rad_s2, 100)?;
                f.write_str(" rad/s^2)")
            }
        }
    }
}

/// `x` rounded to `1 / scale` (1, 10 or 100) with that many decimals, by integer arithmetic:
/// float formatting is 20 KB of the MCU's flash, and the firmware links none.
pub(crate) fn write_fixed(
    f: &mut core::fmt::Formatter<'_>,
    x: f32,
    scale: u32,
) -> core::fmt::Result {
    if x.is_nan() {
        return f.write_str("NaN");
    }
    if x.is_infinite() {
        return f.write_str(if x < 0.0 { "-inf" } else { "inf" });
    }
    // Saturating: a torque beyond i64's range in hundredths is no torque a drive reports.
    let c = (x * scale as f32 + if x < 0.0 { -0.5 } else { 0.5 }) as i64;
    let a = c.unsigned_abs();
    let sign = if c < 0 { "-" } else { "" };
    let s = u64::from(scale);
    match scale {
        1 => write!(f, "{sign}{a}"),
        10 => write!(f, "{sign}{}.{}", a / s, a % s),
        _ => write!(f, "{sign}{}.{:02}", a / s, a % s),
    }
}

/// What a report changed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum IsolationEvent {
    /// The drive departs from its commands: flagged, looking like this.
    Flagged(FailureKind),
    /// Flagged still; with more reports it looks like this instead.
    Reclassified(FailureKind),
    /// Follows its commands again.
    Cleared,
}

/// Reports kept for the classification.
const SAMPLES: usize = 4;

/// One drive's monitor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorqueMonitor {
    /// The estimate of the last report within the threshold, Nm.
    last_healthy_nm: f32,
    /// Reports in a row beyond the threshold (up to the persistence) or, flagged, within it.
    run: u8,
    flagged: Option<FailureKind>,
    /// (target, estimate) of the reports since the departure began, the oldest first.
    samples: [(f32, f32); SAMPLES],
    n: usize,
}

impl Default for TorqueMonitor {
    fn default() -> Self {
        Self::new()
    }
}

impl TorqueMonitor {
    /// A drive with no report yet.
    pub const fn new() -> Self {
        Self {
            last_healthy_nm: 0.0,
            run: 0,
            flagged: None,
            samples: [(0.0, 0.0); SAMPLES],
            n: 0,
        }
    }

    /// What the drive looks like now, if flagged.
    pub fn flagged(&self) -> Option<FailureKind> {
        self.flagged
    }

    /// One Get_Torques report of the drive while it is in control; `(lo_nm, hi_nm)` is the
    /// range its joint's commands covered over the drive's response time. Non-finite values are
    /// not a report (the cycle drops them before).
    pub fn report(
        &mut self,
        cfg: &IsolationConfig,
        target_nm: f32,
        estimate_nm: f32,
        (lo_nm, hi_nm): (f32, f32),
    ) -> Option<IsolationEvent> {
        if !(target_nm.is_finite()
            && estimate_nm.is_finite()
            && lo_nm.is_finite()
            && hi_nm.is_finite())
        {
            return None;
        }
        let lo = if target_nm < lo_nm { target_nm } else { lo_nm };
        let hi = if target_nm > hi_nm { target_nm } else { hi_nm };
        let departure_nm = if estimate_nm < lo {
            lo - estimate_nm
        } else {
            estimate_nm - hi
        };
        let beyond = departure_nm > cfg.threshold_nm(target_nm);
        match (self.flagged, beyond) {
            (None, false) => {
                self.last_healthy_nm = estimate_nm;
                self.run = 0;
                self.n = 0;
                None
            }
            (None, true) => {
                self.push(target_nm, estimate_nm);
                self.run = self.run.saturating_add(1);
                if self.run < cfg.persistence.max(1) {
                    return None;
                }
                let kind = self.classify(cfg);
                self.flagged = Some(kind);
                self.run = 0;
                Some(IsolationEvent::Flagged(kind))
            }
            (Some(was), true) => {
                self.run = 0;
                self.push(target_nm, estimate_nm);
                // Named again only when the report contradicts the name: the classification is
                // the longest part of a period on the MCU.
                if was.explains(target_nm, estimate_nm, cfg.floor_nm) {
                    return None;
                }
                let kind = self.classify(cfg);
                self.flagged = Some(kind);
                (core::mem::discriminant(&kind) != core::mem::discriminant(&was))
                    .then_some(IsolationEvent::Reclassified(kind))
            }
            (Some(_), false) => {
                self.run = self.run.saturating_add(1);
                if self.run < cfg.clear_reports.max(1) {
                    return None;
                }
                *self = Self {
                    last_healthy_nm: estimate_nm,
                    ..Self::new()
                };
                Some(IsolationEvent::Cleared)
            }
        }
    }

    fn push(&mut self, target_nm: f32, estimate_nm: f32) {
        if self.n == SAMPLES {
            self.samples.copy_within(1.., 0);
            self.n -= 1;
        }
        self.samples[self.n] = (target_nm, estimate_nm);
        self.n += 1;
    }

    /// The kind the reports since the departure look like: with commands that varied, a line
    /// estimate = a + b target through them (b about 0: a constant, stuck or frozen; a about 0
    /// and 0 < b < 1: loss); with one report, or commands that did not vary, the closest kind
    /// the last report admits.
    fn classify(&self, cfg: &IsolationConfig) -> FailureKind {
        let s = &self.samples[..self.n];
        let k = s.len() as f32;
        let (mt, me) = s
            .iter()
            .fold((0.0, 0.0), |(t, e), (ti, ei)| (t + ti / k, e + ei / k));
        let floor = cfg.floor_nm;
        if me.abs() < floor && s.iter().all(|(_, e)| e.abs() < floor) {
            return FailureKind::Idle;
        }
        let stt: f32 = s.iter().map(|(t, _)| (t - mt) * (t - mt)).sum();
        let constant = |torque_nm: f32| {
            if (torque_nm - self.last_healthy_nm).abs() < floor {
                FailureKind::Frozen { torque_nm }
            } else {
                FailureKind::Stuck { torque_nm }
            }
        };
        // The commands spread over at least the floor: the slope is measured.
        if s.len() >= 2 && stt / k >= floor * floor {
            let ste: f32 = s.iter().map(|(t, e)| (t - mt) * (e - me)).sum();
            let b = ste / stt;
            let a = me - b * mt;
            if b.abs() < 0.1 {
                return constant(me);
            }
            if a.abs() < floor && b > 0.0 && b < 1.0 {
                return FailureKind::Loss { effectiveness: b };
            }
        }
        let (t, e) = s[s.len() - 1];
        if (e - self.last_healthy_nm).abs() < floor {
            FailureKind::Frozen { torque_nm: e }
        } else if t.abs() > floor && e * t > 0.0 && e.abs() < t.abs() {
            FailureKind::Loss {
                effectiveness: e / t,
            }
        } else {
            constant(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CFG: IsolationConfig = IsolationConfig::DEFAULT;

    /// Healthy reports along `targets` (estimate = target), then `fault` applied to the rest;
    /// the events, with the index of the report that raised each.
    fn run(
        targets: &[f32],
        from: usize,
        fault: impl Fn(f32) -> f32,
    ) -> Vec<(usize, IsolationEvent)> {
        let mut m = TorqueMonitor::new();
        let mut prev = targets[0];
        let mut out = Vec::new();
        for (k, &t) in targets.iter().enumerate() {
            let e = if k >= from { fault(t) } else { t };
            if let Some(ev) = m.report(&CFG, t, e, (prev.min(t), prev.max(t))) {
                out.push((k, ev));
            }
            prev = t;
        }
        out
    }

    fn ramp(n: usize, from_nm: f32, step_nm: f32) -> Vec<f32> {
        (0..n).map(|k| from_nm + step_nm * k as f32).collect()
    }

    #[test]
    fn kinds_print_with_their_torque_to_the_hundredth() {
        let p = |k: FailureKind| k.to_string();
        assert_eq!(
            p(FailureKind::Stuck { torque_nm: -5.0 }),
            "stuck at -5.00 Nm"
        );
        assert_eq!(
            p(FailureKind::Frozen { torque_nm: 3.996 }),
            "frozen at 4.00 Nm"
        );
        assert_eq!(
            p(FailureKind::Stuck { torque_nm: -0.004 }),
            "stuck at 0.00 Nm"
        );
        assert_eq!(
            p(FailureKind::Stuck { torque_nm: 12.345 }),
            "stuck at 12.35 Nm"
        );
        assert_eq!(
            p(FailureKind::Loss { effectiveness: 0.3 }),
            "loss of effectiveness (30 % of its command)"
        );
        assert_eq!(
            p(FailureKind::Stuck {
                torque_nm: f32::NAN
            }),
            "stuck at NaN Nm"
        );
    }

    #[test]
    fn the_threshold_is_2_nm_or_10_percent_above_the_floor() {
        assert_eq!(CFG.threshold_nm(30.0), 2.0);
        assert_eq!(CFG.threshold_nm(-10.0), 1.0);
        assert_eq!(CFG.threshold_nm(0.5), 0.1);
        // Departures count from the range of recent setpoints, not from the newest alone.
        let mut m = TorqueMonitor::new();
        assert_eq!(m.report(&CFG, 10.0, 7.5, (7.0, 10.0)), None);
        assert_eq!(
            m.report(&CFG, 10.0, 5.9, (7.0, 10.0)),
            Some(IsolationEvent::Flagged(FailureKind::Loss {
                effectiveness: 5.9 / 10.0
            }))
        );
    }

    #[test]
    fn each_kind_is_flagged_on_its_first_report_and_named() {
        let t = ramp(12, 8.0, 0.3);
        let first = |ev: &[(usize, IsolationEvent)]| ev.first().copied();
        assert_eq!(
            first(&run(&t, 5, |_| 0.0)),
            Some((5, IsolationEvent::Flagged(FailureKind::Idle)))
        );
        assert_eq!(
            first(&run(&t, 5, |_| -5.0)),
            Some((
                5,
                IsolationEvent::Flagged(FailureKind::Stuck { torque_nm: -5.0 })
            ))
        );
        // Frozen at the torque of the report before the fault (8 + 4 x 0.3 Nm).
        let held = t[4];
        // On a slowly moving command a frozen drive departs slowly: flagged at the first report
        // beyond 10 % of the command plus the slew (10.7 Nm asked, 9.2 delivered).
        assert_eq!(
            first(&run(&t, 5, |_| held)),
            Some((
                9,
                IsolationEvent::Flagged(FailureKind::Frozen { torque_nm: held })
            ))
        );
        // A steep one moves the threshold by its slew too: 18.5 Nm asked, 14 delivered.
        let steep = ramp(12, 8.0, 1.5);
        let held = steep[4];
        assert_eq!(
            first(&run(&steep, 5, |_| held)),
            Some((
                7,
                IsolationEvent::Flagged(FailureKind::Frozen { torque_nm: held })
            ))
        );
        let ev = run(&t, 5, |c| 0.4 * c);
        let Some((5, IsolationEvent::Flagged(FailureKind::Loss { effectiveness }))) = first(&ev)
        else {
            panic!("{ev:?}");
        };
        assert!((effectiveness - 0.4).abs() < 1e-5, "{effectiveness}");
    }

    /// A stuck drive whose first report happens to look like a loss (same sign, smaller) is
    /// reclassified once the commands have moved enough to show the estimate does not follow.
    #[test]
    fn more_reports_correct_the_first_guess() {
        let t = ramp(12, 8.0, 1.0);
        let ev = run(&t, 3, |_| 3.0);
        assert_eq!(
            ev[0],
            (
                3,
                IsolationEvent::Flagged(FailureKind::Loss {
                    effectiveness: 3.0 / 11.0
                })
            )
        );
        assert_eq!(
            ev[1],
            (
                4,
                IsolationEvent::Reclassified(FailureKind::Stuck { torque_nm: 3.0 })
            )
        );
        assert_eq!(ev.len(), 2, "{ev:?}");
    }

    #[test]
    fn a_healthy_drive_is_never_flagged_and_a_repaired_one_clears() {
        // Healthy under a fast command (the repair spike: 36 Nm in a few periods), within the
        // slew allowance and under a lag of one period.
        let spike: Vec<f32> = (0..40).map(|k| 36.0 * (k as f32 * 0.2).sin()).collect();
        let mut m = TorqueMonitor::new();
        let mut prev = spike[0];
        for &t in &spike {
            assert_eq!(
                m.report(&CFG, t, prev, (prev.min(t), prev.max(t))),
                None,
                "{t}"
            );
            prev = t;
        }
        // Stuck for 5 reports, then following again: cleared after 10 within.
        let t = ramp(30, 5.0, 0.1);
        let ev = run(&t, 5, |c| if c < 5.95 { -5.0 } else { c });
        assert_eq!(
            ev[0].1,
            IsolationEvent::Flagged(FailureKind::Stuck { torque_nm: -5.0 })
        );
        assert_eq!(ev.last(), Some(&(19, IsolationEvent::Cleared)), "{ev:?}");
    }

    #[test]
    fn persistence_waits_for_reports_in_a_row_and_nan_is_not_a_report() {
        let cfg = IsolationConfig {
            persistence: 2,
            ..CFG
        };
        let mut m = TorqueMonitor::new();
        assert_eq!(m.report(&cfg, 10.0, 0.0, (10.0, 10.0)), None);
        assert_eq!(m.report(&cfg, 10.0, f32::NAN, (10.0, 10.0)), None);
        assert_eq!(
            m.report(&cfg, 10.0, 10.0, (10.0, 10.0)),
            None,
            "a good report resets the run"
        );
        assert_eq!(m.report(&cfg, 10.0, 0.0, (10.0, 10.0)), None);
        assert_eq!(
            m.report(&cfg, 10.0, 0.0, (10.0, 10.0)),
            Some(IsolationEvent::Flagged(FailureKind::Idle))
        );
        assert_eq!(m.flagged(), Some(FailureKind::Idle));
    }
}
