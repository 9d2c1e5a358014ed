//! The figures of merit of a run, per joint, computed from the trace (f64 truth: the plant's q
//! and the bounds of the scenario, whatever precision the controller ran in).

use std::collections::BTreeMap;

use canproto::CmdId;
use serde::Serialize;

use crate::sim::BusStats;

use crate::scenario::Scenario;
use crate::sim::RunResult;
use crate::trace::{JointCols, Trace};

/// Per-joint figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointSummary {
    /// Joint number, from 1.
    pub joint: usize,
    /// xi_lo < e < xi_hi at every sample.
    pub inside_bounds: bool,
    /// Smallest distance from e to the nearer bound, rad (negative if it left).
    pub min_margin_rad: f64,
    /// Time after which e stays inside (-rho_inf_lo, rho_inf_hi); None if it does not settle.
    pub settle_time_s: Option<f64>,
    /// Largest |e| while any fault is active; None without faults.
    pub max_abs_e_fault_rad: Option<f64>,
    /// RMS of e after settling; None if it does not settle.
    pub rms_e_rad: Option<f64>,
    /// Largest |torque| the joint received, Nm.
    pub peak_tau_nm: f64,
    /// Largest |command| sent to its drives, Nm.
    pub peak_tau_cmd_nm: f64,
    /// lambda_hat at the end.
    pub final_lambda_hat: f64,
    /// h_hat at the end, Nm.
    pub final_h_hat: f64,
    /// Periods in which its command exceeded a drive's limit and the cycle clamped it.
    pub saturated_periods: u32,
    /// Encoder reports of its drives the cycle dropped as implausible.
    pub implausible_reports: u32,
    /// Re-initialisations of its funnel by the cycle (`[funnel] on_outside = "reinit"`).
    pub funnel_reinits: u32,
}

/// Bus figures of the run (both directions, worst-case bit stuffing; exact stuffing where the
/// run counted it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BusSummary {
    /// Bit rate the load is computed against, bit/s.
    pub bitrate_bps: u32,
    /// Worst-case bus load, % of the bit rate, over the whole run.
    pub load_percent: f64,
    /// The load of the frames as they were, with their actual stuff bits, % of the bit rate
    /// (null where not counted: the HIL commands).
    pub exact_load_percent: Option<f64>,
    /// Frames per second by message name.
    pub frames_per_s: BTreeMap<String, f64>,
    /// Frames lost to the drop fault.
    pub dropped: u32,
    /// Frames delayed by the delay fault.
    pub delayed: u32,
    /// Frames the cycle could not decode.
    pub rejected: u32,
    /// Valid frames from unknown nodes.
    pub unknown_node: u32,
}

impl BusSummary {
    fn new(bitrate_bps: u32, b: &BusStats) -> Self {
        let mut frames_per_s = BTreeMap::new();
        for (cmd, (a, c)) in b
            .drives_tx
            .frames_by_cmd
            .iter()
            .zip(&b.cycle_tx.frames_by_cmd)
            .enumerate()
        {
            let n = a + c;
            if n > 0 {
                let name = CmdId::from_raw(cmd as u8)
                    .map_or_else(|| format!("cmd_0x{cmd:02x}"), |c| format!("{c:?}"));
                frames_per_s.insert(name, n as f64 / b.elapsed_s.max(1e-9));
            }
        }
        let mut all = b.drives_tx;
        all.bits += b.cycle_tx.bits;
        BusSummary {
            bitrate_bps,
            load_percent: all.load_percent(bitrate_bps, b.elapsed_s),
            exact_load_percent: b
                .exact
                .map(|e| e.bits as f64 / (f64::from(bitrate_bps) * b.elapsed_s).max(1e-9) * 100.0),
            frames_per_s,
            dropped: b.dropped,
            delayed: b.delayed,
            rejected: b.rejected,
            unknown_node: b.unknown_node,
        }
    }
}

/// The whole summary (`summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Controller.
    pub controller: crate::law::ControllerKind,
    /// "f64" or "f32".
    pub precision: String,
    /// Control rate, Hz.
    pub control_hz: f64,
    /// Plant integration rate, Hz.
    pub plant_hz: f64,
    /// Control periods run (of physics time).
    pub steps: usize,
    /// The run was stopped by SIGINT or SIGTERM at the end of a period: the figures cover the
    /// periods up to there.
    pub interrupted: bool,
    /// Fault latched by the control cycle (controller faults included), if any:
    /// "physics time s: message".
    pub fault: Option<String>,
    /// Virtual time from power-up until control started (start-up over the bus), s.
    pub startup_s: Option<f64>,
    /// Bus figures.
    pub bus: BusSummary,
    /// Drive health changes the cycle saw, after start-up: "t s: joint i drive j (node n): health".
    pub drive_events: Vec<String>,
    /// A flagged drive's share moved onto its joint's healthy drives (`[isolation] reallocate`,
    /// `--isolation on`); false: report only, the paper's compensation alone.
    pub reallocate: bool,
    /// What the torque monitors found (`cycle::isolation`): "t s: joint i drive j (node n): ...".
    pub isolation_events: Vec<String>,
    /// The joint checks' tests (`cycle::joint_check`): "t s: joint i: ...", the first
    /// [`CHECK_LINES`], then every later test that named a drive or was aborted
    /// ([`listed_checks`]).
    pub check_events: Vec<String>,
    /// How many tests the joint checks ran.
    pub checks_run: usize,
    /// Per joint.
    pub joints: Vec<JointSummary>,
    /// Simulated seconds.
    pub sim_s: f64,
    /// Wall seconds of the simulation loop.
    pub wall_s: f64,
}

/// One joint's figures, accumulated row by row (a run of hours is never held in memory).
#[derive(Debug, Clone)]
struct JointAcc {
    cols: JointCols,
    band: (f64, f64),
    inside: bool,
    min_margin: f64,
    max_fault: Option<f64>,
    peak: f64,
    peak_cmd: f64,
    /// The row before was outside the settled band (true before the first row).
    unsettled: bool,
    settle_t: Option<f64>,
    /// Sum of e^2 and rows since `settle_t`.
    sum_e2: f64,
    n: u64,
    last_lambda: f64,
    last_h: f64,
}

/// The figures of merit of a run, fed one trace row at a time: the same numbers whether the rows
/// are kept (`host_sim::simulate`) or streamed to a file (`host-sim run`).
#[derive(Debug, Clone)]
pub struct Figures {
    windows: Vec<(f64, f64)>,
    joints: Vec<JointAcc>,
    rows: usize,
}

impl Figures {
    /// Nothing seen yet, for scenario `s` and rows laid out as `layout`'s.
    pub fn new(s: &Scenario, layout: &Trace) -> Self {
        let windows = s
            .faults
            .iter()
            .map(|f| (f.start_s, f.end_s.unwrap_or(f64::INFINITY)))
            .collect();
        let joints = (0..layout.joints())
            .map(|i| {
                let b = &s.controller.joints[i].bounds;
                JointAcc {
                    cols: layout.joint(i),
                    band: (-b.rho_inf_lo_rad, b.rho_inf_hi_rad),
                    inside: true,
                    min_margin: f64::INFINITY,
                    max_fault: None,
                    peak: 0.0,
                    peak_cmd: 0.0,
                    unsettled: true,
                    settle_t: None,
                    sum_e2: 0.0,
                    n: 0,
                    last_lambda: f64::NAN,
                    last_h: f64::NAN,
                }
            })
            .collect();
        Self {
            windows,
            joints,
            rows: 0,
        }
    }

    /// Takes one trace row.
    pub fn push(&mut self, r: &[f64]) {
        let t = r[0];
        let in_fault = self.windows.iter().any(|(a, b)| t >= *a && t < *b);
        for j in &mut self.joints {
            let c = j.cols;
            let (e, lo, hi) = (r[c.e()], r[c.lo()], r[c.hi()]);
            let margin = (hi - e).min(e - lo);
            j.inside &= margin > 0.0;
            j.min_margin = j.min_margin.min(margin);
            if e > j.band.0 && e < j.band.1 {
                if j.unsettled {
                    j.unsettled = false;
                    j.settle_t = Some(t);
                    (j.sum_e2, j.n) = (0.0, 0);
                }
                j.sum_e2 += e.powi(2);
                j.n += 1;
            } else {
                j.unsettled = true;
                j.settle_t = None;
            }
            if in_fault {
                j.max_fault = Some(j.max_fault.unwrap_or(0.0).max(e.abs()));
            }
            j.peak = j.peak.max(r[c.joint()].abs());
            j.peak_cmd = j.peak_cmd.max(r[c.cmd()].abs());
            j.last_lambda = r[c.lambda_hat()];
            j.last_h = r[c.h_hat()];
        }
        self.rows += 1;
    }

    /// Rows seen.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Per joint, with the cycle's counters of `run`.
    fn joints(&self, run: &RunResult) -> Vec<JointSummary> {
        self.joints
            .iter()
            .enumerate()
            .map(|(i, j)| JointSummary {
                joint: i + 1,
                inside_bounds: j.inside && j.min_margin.is_finite(),
                min_margin_rad: j.min_margin,
                settle_time_s: j.settle_t,
                max_abs_e_fault_rad: j.max_fault,
                rms_e_rad: j.settle_t.map(|_| (j.sum_e2 / j.n.max(1) as f64).sqrt()),
                peak_tau_nm: j.peak,
                peak_tau_cmd_nm: j.peak_cmd,
                final_lambda_hat: j.last_lambda,
                final_h_hat: j.last_h,
                saturated_periods: run.saturated_periods[i],
                implausible_reports: run.implausible_reports[i],
                funnel_reinits: run.funnel_reinits[i],
            })
            .collect()
    }
}

impl Summary {
    /// Computes the summary of `run` on scenario `s`.
    pub fn new(s: &Scenario, run: &RunResult) -> Self {
        let joints = run.figures.joints(run);
        Summary {
            scenario: s.name.clone(),
            controller: run.controller,
            precision: match run.precision {
                crate::scenario::Precision::F64 => "f64".into(),
                crate::scenario::Precision::F32 => "f32".into(),
            },
            control_hz: s.control_hz,
            plant_hz: s.control_hz * f64::from(s.plant_substeps),
            steps: run.figures.rows(),
            interrupted: run.interrupted,
            fault: run.fault.map(|(t, f)| format!("{t}: {f}")),
            startup_s: run.startup_s,
            bus: BusSummary::new(s.bus.bitrate_bps, &run.bus),
            drive_events: run
                .health_events
                .iter()
                .filter(|(t, ..)| *t > 0.0)
                .map(|(t, i, j, h)| {
                    let node = s
                        .bus
                        .node_ids
                        .get(*i)
                        .and_then(|r| r.get(*j))
                        .copied()
                        .unwrap_or(0);
                    format!(
                        "{t:.3} s: joint {} drive {} (node {node}): {h:?}",
                        i + 1,
                        j + 1
                    )
                })
                .collect(),
            reallocate: s.isolation.reallocate,
            isolation_events: run
                .isolation_events
                .iter()
                .map(|(t, i, j, e)| {
                    format!("{t:.3} s: {}", crate::sim::isolation_line(s, *i, *j, e))
                })
                .collect(),
            check_events: listed_checks(&run.check_events),
            checks_run: run
                .check_events
                .iter()
                .filter(|(_, _, c)| matches!(c, cycle::CheckEvent::Started { .. }))
                .count(),
            joints,
            sim_s: run.sim_s,
            wall_s: run.wall_s,
        }
    }

    /// A short fixed-width table for the terminal.
    pub fn table(&self) -> String {
        let opt = |v: Option<f64>, unit: &str| {
            v.map_or("never".to_string(), |x| format!("{x:.4} {unit}"))
        };
        let speed = self.sim_s / self.wall_s.max(1e-9);
        // A lockstep run over a VM goes slower than real time: 0.16x, not "0x".
        let digits = if speed >= 10.0 { 0 } else { 2 };
        let mut out = format!(
            "scenario {} | controller {:?} ({}) | {:.1} s simulated in {:.3} s ({speed:.digits$}x real time){}\n",
            self.scenario,
            self.controller,
            self.precision,
            self.sim_s,
            self.wall_s,
            if self.interrupted {
                " | INTERRUPTED"
            } else {
                ""
            }
        );
        out += "joint  inside  min margin     settle        max|e| fault   rms e after settle  peak tau\n";
        for j in &self.joints {
            out += &format!(
                "{:<6} {:<7} {:<14} {:<13} {:<15} {:<19} {:.2} Nm\n",
                j.joint,
                if j.inside_bounds { "yes" } else { "NO" },
                format!("{:.4} rad", j.min_margin_rad),
                opt(j.settle_time_s, "s"),
                j.max_abs_e_fault_rad
                    .map_or("-".to_string(), |x| format!("{x:.2e} rad")),
                j.rms_e_rad
                    .map_or("-".to_string(), |x| format!("{x:.2e} rad")),
                j.peak_tau_nm
            );
        }
        let exact = self.bus.exact_load_percent.map_or(String::new(), |x| {
            format!(" ({x:.1} % with exact stuffing)")
        });
        out += &format!(
            "bus: {:.1} % worst-case load{exact} of {} kbit/s, {} frames dropped, {} rejected; start-up {:.3} s\n",
            self.bus.load_percent,
            self.bus.bitrate_bps / 1000,
            self.bus.dropped,
            self.bus.rejected,
            self.startup_s.unwrap_or(f64::NAN)
        );
        // The emulated bus carries every frame without arbitration; a real one cannot.
        if self.bus.load_percent > 100.0 {
            out += "bus: OVER CAPACITY: no real bus carries this worst case, frames would be \
                    delayed and lost (the emulated bus does not model it); fewer or shorter \
                    messages, a higher bit rate, or a bus per joint\n";
        } else if self.bus.load_percent > 70.0 {
            out += "bus: above 70 % worst case: the lowest-priority frames may wait several \
                    frame times\n";
        }
        for e in &self.drive_events {
            out += &format!("drive: {e}\n");
        }
        out += reallocation_line(self.reallocate);
        for e in &self.isolation_events {
            out += &format!("isolation: {e}\n");
        }
        for e in &self.check_events {
            out += &format!("check: {e}\n");
        }
        if self.checks_run > 0 {
            out += &format!("check: {} tests run\n", self.checks_run);
        }
        if let Some(f) = &self.fault {
            out += &format!("fault latched at t = {f}\n");
        }
        out
    }
}

/// Joint-check events the summary lists whatever they say (a long run's are counted).
pub const CHECK_LINES: usize = 40;

/// Lines of later tests that named a drive, came close or were aborted the summary lists on top
/// (a run whose check names a drive at every retest for hours is counted beyond them).
pub const NOTABLE_CHECK_LINES: usize = 400;

/// The joint-check lines of the run's table and `summary.json`: the first [`CHECK_LINES`]
/// events, then, of the tests after them, those that named a drive, came close (and were
/// repeated) or were aborted, each with
/// the line that started it (a maintenance engineer reads why a drive was isolated at 17 s, not
/// only that the first second's tests named nobody), at most [`NOTABLE_CHECK_LINES`] more.
pub fn listed_checks(events: &[(f64, usize, cycle::CheckEvent)]) -> Vec<String> {
    use cycle::CheckEvent;
    let line = |(t, i, c): &(f64, usize, CheckEvent)| format!("{t:.3} s: joint {}: {c}", i + 1);
    let mut out: Vec<String> = events.iter().take(CHECK_LINES).map(line).collect();
    let mut started: Vec<Option<&(f64, usize, CheckEvent)>> = Vec::new();
    let mut more = 0;
    for e in events.iter().skip(CHECK_LINES) {
        let joint = e.1;
        if started.len() <= joint {
            started.resize(joint + 1, None);
        }
        let notable = match e.2 {
            CheckEvent::Started { .. } => {
                started[joint] = Some(e);
                continue;
            }
            CheckEvent::Finished { named, again, .. } => {
                named.is_some() || again != cycle::Again::No
            }
            CheckEvent::Aborted { .. } => true,
        };
        let opening = started[joint].take();
        if notable && more + 2 <= NOTABLE_CHECK_LINES {
            out.extend(opening.map(line));
            out.push(line(e));
            more += 1 + usize::from(opening.is_some());
        }
    }
    out
}

/// The line saying whether re-allocation ran (the run's table, `host-sim controller`'s report).
pub fn reallocation_line(on: bool) -> &'static str {
    if on {
        "re-allocation: on (a flagged drive's share goes to its joint's healthy drives)\n"
    } else {
        "re-allocation: off (flagged drives are reported; the paper's compensation alone)\n"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cycle::CheckEvent;

    /// Past the first lines, only the tests that named a drive, came close or were aborted are
    /// listed, each with its start; the others are left to the count.
    #[test]
    fn later_check_lines_are_the_tests_that_named_a_drive_came_close_or_were_aborted() {
        let start = CheckEvent::Started {
            plus: 0,
            minus: 1,
            error_rad: 0.01,
        };
        let quiet = CheckEvent::Finished {
            response_rad_s2: 0.0,
            t: 0.5,
            named: None,
            again: cycle::Again::No,
        };
        let close = CheckEvent::Finished {
            response_rad_s2: 0.9,
            t: 6.0,
            named: None,
            again: cycle::Again::Close,
        };
        let named = CheckEvent::Finished {
            response_rad_s2: -1.2,
            t: -40.0,
            named: Some(0),
            again: cycle::Again::No,
        };
        let mut ev = Vec::new();
        for k in 0..100 {
            let t = f64::from(k);
            ev.push((t, k as usize % 2, start));
            let end = match k {
                70 => named,
                75 => close,
                80 => CheckEvent::Aborted {
                    drive: 1,
                    why: cycle::AbortReason::NoRoom,
                },
                _ => quiet,
            };
            ev.push((t + 0.05, k as usize % 2, end));
        }
        let listed = listed_checks(&ev);
        assert_eq!(listed.len(), CHECK_LINES + 6, "{listed:#?}");
        assert!(listed[CHECK_LINES].starts_with("70.000 s: joint 1: excites"));
        assert!(listed[CHECK_LINES + 1].contains("drive 1 misses its part"));
        assert!(listed[CHECK_LINES + 2].starts_with("75.000 s: joint 2: excites"));
        assert!(
            listed[CHECK_LINES + 3]
                .ends_with("6.0 standard errors: names no drive, close: tested again"),
            "{}",
            listed[CHECK_LINES + 3]
        );
        assert!(listed[CHECK_LINES + 5].starts_with("80.050 s: joint 1: aborted"));
    }
}
