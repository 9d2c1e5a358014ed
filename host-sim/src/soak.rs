//! Long runs with bounded memory: the closed loop of `host-sim run` (the same `sim::closed_loop`,
//! on virtual time), with no trace kept. Per period it folds what a soak must show into running
//! figures (margins, the adaptive estimates' ranges, saturation, command sign flips), and once per
//! window (a simulated minute by default) it writes one row of `soak.csv`, so a drift shows as a
//! trend rather than as one number at the end.
//!
//! The acceptance figures are those of issue 9 (section "A soak"): both errors inside their bounds
//! at every period, lambda_hat inside its projection set, the joint's command clamped in under
//! 0.1 % of periods and its sign flipping with a jump over 5 Nm in under 0.5 %.

use std::io::Write;

use cycle::ControlLaw;
use seam::Duration;
use serde::Serialize;

use crate::law::{AnyLaw, Boxed};
use crate::scenario::{JOINTS, Scenario};
use crate::sim::{closed_loop, cycle_config, period_of, step_periods};
use crate::with_drives;

/// A command sign change counts as chatter when the command also jumps by more than this, Nm.
pub const FLIP_JUMP_NM: f64 = 5.0;
/// Largest fraction of periods a joint's command may be clamped in a soak.
pub const MAX_SATURATED_FRACTION: f64 = 1e-3;
/// Largest fraction of periods with a sign flip over [`FLIP_JUMP_NM`].
pub const MAX_FLIP_FRACTION: f64 = 5e-3;
/// False isolations kept word for word in the result (all are counted).
const FALSE_FLAGS_KEPT: usize = 20;

/// Running figures of one joint (over the whole run or one window).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct JointSoak {
    /// Joint, from 1.
    pub joint: usize,
    /// Periods the plant ran with the law in control.
    pub periods: u64,
    /// Smallest distance of e to its nearer bound, rad (negative: it left them).
    pub min_margin_rad: f64,
    /// Periods with e outside the bounds.
    pub outside_periods: u64,
    /// First physics time e was outside, s.
    pub first_outside_s: Option<f64>,
    /// Largest |e|, rad.
    pub max_abs_e_rad: f64,
    /// Range of lambda_hat.
    pub lambda_hat_min: f64,
    /// Range of lambda_hat.
    pub lambda_hat_max: f64,
    /// Range of h_hat, Nm.
    pub h_hat_min_nm: f64,
    /// Range of h_hat, Nm.
    pub h_hat_max_nm: f64,
    /// Largest |command|, Nm (before the drives' clamp).
    pub max_abs_command_nm: f64,
    /// Periods the cycle clamped the joint's command to a drive's limit.
    pub saturated_periods: u64,
    /// Periods whose command changed sign with a jump over [`FLIP_JUMP_NM`].
    pub sign_flips: u64,
    /// lambda_hat at the end.
    pub final_lambda_hat: f64,
    /// h_hat at the end, Nm.
    pub final_h_hat_nm: f64,
    /// Periods the joint ran on an extrapolated report because no fresh one came (lost or
    /// late frames; the whole run only).
    pub stale_feedback_periods: u64,
}

impl JointSoak {
    fn new(joint: usize) -> Self {
        Self {
            joint,
            periods: 0,
            min_margin_rad: f64::INFINITY,
            outside_periods: 0,
            first_outside_s: None,
            max_abs_e_rad: 0.0,
            lambda_hat_min: f64::INFINITY,
            lambda_hat_max: f64::NEG_INFINITY,
            h_hat_min_nm: f64::INFINITY,
            h_hat_max_nm: f64::NEG_INFINITY,
            max_abs_command_nm: 0.0,
            saturated_periods: 0,
            sign_flips: 0,
            final_lambda_hat: f64::NAN,
            final_h_hat_nm: f64::NAN,
            stale_feedback_periods: 0,
        }
    }

    /// Fraction of periods clamped.
    pub fn saturated_fraction(&self) -> f64 {
        self.saturated_periods as f64 / self.periods.max(1) as f64
    }

    /// Fraction of periods with a chattering sign flip.
    pub fn flip_fraction(&self) -> f64 {
        self.sign_flips as f64 / self.periods.max(1) as f64
    }
}

/// What a soak measured.
#[derive(Clone, Debug, Serialize)]
pub struct SoakResult {
    /// Scenario name.
    pub scenario: String,
    /// RBF nodes of the controller.
    pub nodes: usize,
    /// Controller precision.
    pub precision: String,
    /// Physics time simulated, s.
    pub sim_s: f64,
    /// Wall time, s.
    pub wall_s: f64,
    /// The cycle's latched fault with its physics time, if any.
    pub fault: Option<(f64, String)>,
    /// Per joint, the whole run.
    pub joints: Vec<JointSoak>,
    /// The projection set of lambda_hat the scenario configures, if any.
    pub lambda_range: Option<(f64, f64)>,
    /// Whether a flagged drive's share went to its joint's healthy drives.
    pub reallocate: bool,
    /// Drives flagged by their torque monitors (`cycle::isolation`), each flag once.
    pub flags: u64,
    /// Of them, flags of a drive with no scheduled fault then (from its start to
    /// `sim::FLAG_GRACE_S` after its end): false isolations.
    pub false_flags: u64,
    /// The first of them, "t s: joint i drive j (node n): ...".
    pub false_flag_lines: Vec<String>,
    /// Tests the joint checks ran (`cycle::joint_check`; 0 with the check off).
    pub checks_run: u64,
    /// The largest |t| (standard errors) of their responses: how close a test came to naming a
    /// drive (`[joint_check] t_crit`).
    pub checks_max_abs_t: f64,
    /// Tests that asked for a repeat at once: close calls (`cycle::Again::Close`) ...
    pub checks_close: u64,
    /// ... and namings below `[joint_check] confirm_below_t` left to a second test
    /// (`cycle::Again::Confirm`); a confirmed one is a flag above.
    pub checks_to_confirm: u64,
}

impl SoakResult {
    /// The soak's acceptance figures; `Err` says every one that failed.
    ///
    /// # Errors
    /// A line per failed figure.
    pub fn check(&self) -> Result<(), String> {
        let mut why = Vec::new();
        if let Some((t, f)) = &self.fault {
            why.push(format!("the cycle latched a fault at {t:.3} s: {f}"));
        }
        if self.false_flags > 0 {
            why.push(format!(
                "{} drive(s) flagged with no fault scheduled, the first: {}",
                self.false_flags,
                self.false_flag_lines.first().map_or("", String::as_str)
            ));
        }
        for j in &self.joints {
            if j.outside_periods > 0 {
                why.push(format!(
                    "joint {}: outside its bounds in {} periods (first at {:.3} s, min margin {:.4} rad)",
                    j.joint,
                    j.outside_periods,
                    j.first_outside_s.unwrap_or(f64::NAN),
                    j.min_margin_rad
                ));
            }
            if let Some((lo, hi)) = self.lambda_range
                && !(j.lambda_hat_min >= lo && j.lambda_hat_max <= hi)
            {
                why.push(format!(
                    "joint {}: lambda_hat in [{}, {}], outside its set [{lo}, {hi}]",
                    j.joint, j.lambda_hat_min, j.lambda_hat_max
                ));
            }
            if j.saturated_fraction() >= MAX_SATURATED_FRACTION {
                why.push(format!(
                    "joint {}: clamped in {:.3} % of periods (limit {} %)",
                    j.joint,
                    100.0 * j.saturated_fraction(),
                    100.0 * MAX_SATURATED_FRACTION
                ));
            }
            if j.flip_fraction() >= MAX_FLIP_FRACTION {
                why.push(format!(
                    "joint {}: sign flips over {FLIP_JUMP_NM} Nm in {:.3} % of periods (limit {} %)",
                    j.joint,
                    100.0 * j.flip_fraction(),
                    100.0 * MAX_FLIP_FRACTION
                ));
            }
        }
        if why.is_empty() {
            Ok(())
        } else {
            Err(why.join("\n"))
        }
    }

    /// A terminal table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "soak: {} ({} nodes, {}), {:.0} s simulated in {:.1} s{}\n",
            self.scenario,
            self.nodes,
            self.precision,
            self.sim_s,
            self.wall_s,
            self.fault
                .as_ref()
                .map_or(String::new(), |(t, f)| format!(", FAULT at {t:.3} s: {f}"))
        );
        s += "joint  min margin  max |e|    lambda_hat range   h_hat range (Nm)    max |v|   clamped   flips>5Nm  stale\n";
        for j in &self.joints {
            s += &format!(
                "{:>5}  {:>9.4}  {:>8.4}  [{:>6.3}, {:>7.3}]  [{:>7.3}, {:>7.3}]  {:>8.2}  {:>7.4}%  {:>8.4}%  {:>5}\n",
                j.joint,
                j.min_margin_rad,
                j.max_abs_e_rad,
                j.lambda_hat_min,
                j.lambda_hat_max,
                j.h_hat_min_nm,
                j.h_hat_max_nm,
                j.max_abs_command_nm,
                100.0 * j.saturated_fraction(),
                100.0 * j.flip_fraction(),
                j.stale_feedback_periods
            );
        }
        s += &format!(
            "isolation: {} flag(s), {} with no fault scheduled; re-allocation {}\n",
            self.flags,
            self.false_flags,
            if self.reallocate { "on" } else { "off" }
        );
        for l in &self.false_flag_lines {
            s += &format!("false isolation: {l}\n");
        }
        if self.checks_run > 0 {
            s += &format!(
                "joint checks: {} tests run, the largest response {:.2} standard errors; \
                 repeated at once: close calls {}, namings to be confirmed {}\n",
                self.checks_run, self.checks_max_abs_t, self.checks_close, self.checks_to_confirm
            );
        }
        s
    }
}

/// The header of `soak.csv`: one row per window, per joint the window's figures.
pub fn csv_header() -> String {
    let mut h = String::from("t_end_s");
    for i in 1..=JOINTS {
        for c in [
            "min_margin_rad",
            "max_abs_e_rad",
            "lambda_hat",
            "h_hat_nm",
            "max_abs_command_nm",
            "saturated_periods",
            "sign_flips",
        ] {
            h += &format!(",j{i}_{c}");
        }
    }
    h
}

fn csv_row(t_s: f64, w: &[JointSoak; JOINTS]) -> String {
    let mut r = format!("{t_s:.3}");
    for j in w {
        r += &format!(
            ",{},{},{},{},{},{},{}",
            j.min_margin_rad,
            j.max_abs_e_rad,
            j.final_lambda_hat,
            j.final_h_hat_nm,
            j.max_abs_command_nm,
            j.saturated_periods,
            j.sign_flips
        );
    }
    r
}

/// Runs scenario `s` (its `duration_s`) with `law` and `nodes` RBF nodes, writing one row of
/// `csv` per `window` of physics time; `progress` gets the fraction done about once a second of
/// physics time.
///
/// # Errors
/// The start-up over the bus failed, or writing `csv` failed.
pub fn run(
    s: &Scenario,
    law: AnyLaw,
    nodes: usize,
    window: Duration,
    csv: &mut dyn Write,
    progress: &mut dyn FnMut(f64),
) -> Result<SoakResult, String> {
    let started = std::time::Instant::now();
    let m = s.drives_per_joint();
    let (mut r, precision) = match law {
        AnyLaw::F64(l) => (
            with_drives!(m, run_m::<f64>(s, l, window, csv, progress))?,
            "f64",
        ),
        AnyLaw::F32(l) => (
            with_drives!(m, run_m::<f32>(s, l, window, csv, progress))?,
            "f32",
        ),
    };
    r.nodes = nodes;
    r.precision = precision.into();
    r.wall_s = started.elapsed().as_secs_f64();
    r.lambda_range = s.controller.lambda_range;
    r.reallocate = s.isolation.reallocate;
    Ok(r)
}

fn run_m<S: ctrl::Real, const M: usize>(
    s: &Scenario,
    law: Boxed<S>,
    window: Duration,
    csv: &mut dyn Write,
    progress: &mut dyn FnMut(f64),
) -> Result<SoakResult, String> {
    let io = |e: std::io::Error| format!("soak.csv: {e}");
    let period = period_of(s);
    let steps = s.steps() as u64;
    let mut cl = closed_loop(s, cycle_config::<M>(s), law);
    let mut total: [JointSoak; JOINTS] = core::array::from_fn(|i| JointSoak::new(i + 1));
    let mut win = total;
    let mut last_cmd = [0.0f64; JOINTS];
    let mut rows = 0u64;
    let mut next_window = window;
    let per_second = (1e6 / period.as_micros().max(1) as f64) as u64;
    let (mut flags, mut false_flags, mut false_flag_lines) = (0u64, 0u64, Vec::new());
    let mut checks_run = 0u64;
    let mut checks_max_abs_t = 0.0f64;
    let (mut checks_close, mut checks_to_confirm) = (0u64, 0u64);
    writeln!(csv, "{}", csv_header()).map_err(io)?;
    let stepped = step_periods(s, &mut cl, steps, None, false, None, |cl, p, t_s, _| {
        let Some(row) = &p.row else {
            return Ok(());
        };
        let report = &p.report;
        for c in report.checks.iter().flatten() {
            match *c {
                cycle::CheckEvent::Started { .. } => checks_run += 1,
                cycle::CheckEvent::Finished { t, again, .. } => {
                    checks_max_abs_t = checks_max_abs_t.max(f64::from(t.abs()));
                    match again {
                        cycle::Again::No => {}
                        cycle::Again::Close => checks_close += 1,
                        cycle::Again::Confirm(_) => checks_to_confirm += 1,
                    }
                }
                cycle::CheckEvent::Aborted { .. } => {}
            }
        }
        for (i, j, ev) in crate::sim::events_of(&report.isolation) {
            if !matches!(ev, cycle::IsolationEvent::Flagged(_)) {
                continue;
            }
            flags += 1;
            if !crate::sim::flag_scheduled(s, i, j, t_s) {
                false_flags += 1;
                if false_flag_lines.len() < FALSE_FLAGS_KEPT {
                    false_flag_lines.push(format!(
                        "{t_s:.3} s: {}",
                        crate::sim::isolation_line(s, i, j, &ev)
                    ));
                }
            }
        }
        let margin = row.margin_rad();
        let e = row.e_rad();
        let diag = report.law.map(|_| cl.law.diagnostics());
        for i in 0..JOINTS {
            let cmd = report.command_nm.map_or(0.0, |c| f64::from(c[i]));
            let flip = cmd * last_cmd[i] < 0.0 && (cmd - last_cmd[i]).abs() > FLIP_JUMP_NM;
            last_cmd[i] = cmd;
            for w in [&mut total[i], &mut win[i]] {
                w.periods += 1;
                w.min_margin_rad = w.min_margin_rad.min(margin[i]);
                if margin[i] < 0.0 {
                    w.outside_periods += 1;
                    w.first_outside_s.get_or_insert(t_s);
                }
                w.max_abs_e_rad = w.max_abs_e_rad.max(e[i].abs());
                w.max_abs_command_nm = w.max_abs_command_nm.max(cmd.abs());
                w.saturated_periods += u64::from(report.saturated[i]);
                w.sign_flips += u64::from(flip);
                if let Some(d) = &diag {
                    let (l, h) = (d[i].lambda_hat.to_f64(), d[i].h_hat_nm.to_f64());
                    w.lambda_hat_min = w.lambda_hat_min.min(l);
                    w.lambda_hat_max = w.lambda_hat_max.max(l);
                    w.h_hat_min_nm = w.h_hat_min_nm.min(h);
                    w.h_hat_max_nm = w.h_hat_max_nm.max(h);
                    w.final_lambda_hat = l;
                    w.final_h_hat_nm = h;
                }
            }
        }
        rows += 1;
        let t_end = Duration::from_micros(row.t.as_micros() + period.as_micros());
        if t_end >= next_window || rows == steps {
            writeln!(csv, "{}", csv_row(t_end.as_secs_f64(), &win)).map_err(io)?;
            win = core::array::from_fn(|i| JointSoak::new(i + 1));
            next_window = Duration::from_micros(t_end.as_micros() + window.as_micros());
        }
        if rows.is_multiple_of(per_second) {
            progress(rows as f64 / steps as f64);
        }
        Ok(())
    })?;
    for (t, n) in total.iter_mut().zip(cl.cycle.stale_feedback_periods) {
        t.stale_feedback_periods = u64::from(n);
    }
    Ok(SoakResult {
        scenario: s.name.clone(),
        nodes: 0,
        precision: String::new(),
        sim_s: rows as f64 * s.dt_s(),
        wall_s: 0.0,
        fault: stepped.fault.map(|(t, f)| (t, f.to_string())),
        joints: total.to_vec(),
        lambda_range: None,
        reallocate: false,
        flags,
        false_flags,
        false_flag_lines,
        checks_run,
        checks_max_abs_t,
        checks_close,
        checks_to_confirm,
    })
}
