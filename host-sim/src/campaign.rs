//! Campaigns: one base scenario swept over the values a control engineer varies (fault kind,
//! drive, stuck torque or effectiveness, start and end, initial error, masses, noise seed, bus
//! loss: any key of the scenario file, by its dotted path), every case run in parallel on every
//! core, each judged (held: both joints inside their bounds, no fault; failed; invalid: the
//! scenario rejects the combination), with `results.csv`, `results.json`, `results.md` and
//! heat maps of the minimum margin. `--shard K/N` runs every N-th case from the K-th, and
//! `campaign merge` joins the shards, so a large sweep spreads over machines with any batch
//! scheduler.
//!
//! A spec file:
//!
//! ```toml
//! name = "stuck-sweep"
//! base = "paper.toml"                # relative to this file; omitted: the built-in paper scenario
//! [[axis]]
//! key = "fault.1.torque_nm"          # [[fault]] number 1 (from 1), its torque_nm
//! values = [-40.0, -20.0, 0.0, 20.0, 40.0]
//! [[axis]]
//! key = "fault.1.start_s"
//! values = [2.0, 5.0, 8.0]
//! [heatmap]                          # optional; default: the first two axes
//! x = "fault.1.start_s"
//! y = "fault.1.torque_nm"
//! [[expect]]                         # optional, any number: asserted verdicts
//! where = { "fault.1.torque_nm" = [-20.0, 0.0, 20.0] }
//! verdict = "held"
//! ```

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::law::ControllerKind;
use crate::scenario::{self, Scenario};
use crate::sim::{self, RunOptions};
use crate::{Error, Summary};

/// Most cases in one campaign (a spec that multiplies out to more is refused before any run).
pub const MAX_CASES: usize = 100_000;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecFile {
    name: String,
    base: Option<String>,
    #[serde(rename = "axis")]
    axes: Vec<Axis>,
    heatmap: Option<HeatmapSpec>,
    #[serde(default, rename = "expect")]
    expects: Vec<Expect>,
}

/// One swept key and its values.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Axis {
    /// Dotted path into the scenario file: `table.key`, `fault.N.key` (the N-th `[[fault]]`,
    /// from 1), `initial.q_rad` (an array value), ...
    pub key: String,
    /// The values, in the order the results list them.
    pub values: Vec<toml::Value>,
}

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
struct HeatmapSpec {
    x: String,
    y: String,
}

/// A verdict the spec expects for the cases it selects.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Expect {
    /// Axis key -> the values selected (a case is selected when every listed key has one of
    /// its values).
    #[serde(rename = "where")]
    pub when: BTreeMap<String, Vec<toml::Value>>,
    /// What every selected case must give.
    pub verdict: Verdict,
}

/// How a case ended.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Both joints inside their bounds at every period, no fault latched.
    Held,
    /// A joint left its bounds or the cycle latched a fault (or the start-up failed).
    Failed,
    /// The scenario rejects this combination of values.
    Invalid,
}

impl Verdict {
    /// As the spec and the results spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Held => "held",
            Self::Failed => "failed",
            Self::Invalid => "invalid",
        }
    }
}

/// A campaign, validated.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Campaign {
    /// Its name.
    pub name: String,
    /// The spec file.
    pub source: String,
    /// The base scenario's text.
    pub base: String,
    /// The axes.
    pub axes: Vec<Axis>,
    /// The heat map's axes (indices into `axes`), if there are two axes to draw.
    pub heatmap: Option<(usize, usize)>,
    /// Expected verdicts.
    pub expects: Vec<Expect>,
}

/// One case's result.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CaseResult {
    /// Case number (0-based; the last axis varies fastest).
    pub case: usize,
    /// The value of each axis, as TOML.
    pub values: Vec<String>,
    /// Verdict.
    pub verdict: Verdict,
    /// Why it failed or is invalid (empty when it held).
    pub reason: String,
    /// Per joint: smallest distance to the nearer bound, rad, up to the period a fault latched
    /// (the case ends there; NaN when invalid).
    #[serde(with = "nan_as_null")]
    pub min_margin_rad: Vec<f64>,
    /// Per joint: largest |e| while a fault is active, rad (NaN without one).
    #[serde(with = "nan_as_null")]
    pub max_abs_e_fault_rad: Vec<f64>,
    /// Per joint: largest |torque| the joint received, Nm.
    #[serde(with = "nan_as_null")]
    pub peak_tau_nm: Vec<f64>,
    /// From the first scheduled fault's start to its drive's first flag, ms (None: not flagged,
    /// or no fault).
    #[serde(default)]
    pub isolation_ms: Option<f64>,
    /// Drives flagged with no fault scheduled on them then (`sim::flag_scheduled`).
    #[serde(default)]
    pub false_flags: u32,
    /// Wall time of the case, s.
    pub wall_s: f64,
}

/// What a campaign run wrote and whether its expectations held.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CampaignResults {
    /// The campaign.
    pub campaign: Campaign,
    /// Total cases of the campaign.
    pub cases: usize,
    /// The shard `(k, n)` these results are (1-based k), `(1, 1)` for all.
    pub shard: (usize, usize),
    /// The results, by case number.
    pub results: Vec<CaseResult>,
    /// A signal stopped the run before every case ran.
    pub interrupted: bool,
}

fn spec_err(source: &str, message: impl Into<String>) -> Error {
    Error::Config {
        file: source.to_string(),
        message: scenario::cut_message(&message.into()),
    }
}

/// The value at `path` in `doc`. A missing top-level table (an optional one, such as
/// `[sensing]`) and a missing last key (an optional key) are made; anything else must exist, so
/// that a misspelt key is named here rather than making every case invalid.
fn slot<'a>(doc: &'a mut toml::Table, path: &str) -> Result<&'a mut toml::Value, String> {
    let parts: Vec<&str> = path.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!("{path:?}: an empty part"));
    }
    let last = parts.len() - 1;
    let mut here = doc
        .entry(parts[0].to_string())
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    for (k, p) in parts.iter().enumerate().skip(1) {
        here = match here {
            toml::Value::Table(t) => {
                if k < last && !t.contains_key(*p) {
                    return Err(format!("{path}: no {p:?} in the base scenario"));
                }
                t.entry((*p).to_string())
                    .or_insert(toml::Value::Boolean(false))
            }
            toml::Value::Array(a) => {
                let n: usize = p
                    .parse()
                    .map_err(|_| format!("{path}: {p:?} must be an element number (from 1)"))?;
                let len = a.len();
                a.get_mut(n.wrapping_sub(1))
                    .ok_or_else(|| format!("{path}: element {n} of {len}"))?
            }
            _ => return Err(format!("{path}: {p:?} is inside a value, not a table")),
        };
    }
    Ok(here)
}

/// Sets `path` in `doc` to `v`; an integer where the base has a float becomes a float (TOML
/// keeps them apart, the scenario's fields are f64).
fn set(doc: &mut toml::Table, path: &str, v: &toml::Value) -> Result<(), String> {
    let s = slot(doc, path)?;
    *s = match (&*s, v) {
        (toml::Value::Float(_), toml::Value::Integer(i)) => toml::Value::Float(*i as f64),
        _ => v.clone(),
    };
    Ok(())
}

impl Campaign {
    /// Reads and checks a spec file: the base scenario loads, every axis key exists in it (or
    /// can be made), the cases are at most [`MAX_CASES`].
    ///
    /// # Errors
    /// [`Error::Config`] naming the spec file and what is wrong.
    pub fn load(path: &Path) -> Result<Self, Error> {
        let source = path.display().to_string();
        let text =
            scenario::read_limited(path, "a campaign spec").map_err(|e| spec_err(&source, e))?;
        let f: SpecFile = toml::from_str(&text).map_err(|e| spec_err(&source, e.to_string()))?;
        let base = match &f.base {
            None => scenario::PAPER_TOML.to_string(),
            Some(b) => {
                let p = path.parent().unwrap_or(Path::new(".")).join(b);
                let name = p.display().to_string();
                let text = scenario::read_limited(&p, "a scenario file").map_err(|message| {
                    Error::Scenario(scenario::ScenarioError {
                        source: name.clone(),
                        message,
                    })
                })?;
                Scenario::from_toml_str(&text, &name)?;
                text
            }
        };
        if f.axes.is_empty() {
            return Err(spec_err(&source, "at least one [[axis]]"));
        }
        let mut cases = 1usize;
        // The base with every axis at its first value: each key must be settable, and one the
        // scenario does not know (which would make every case invalid) is said once, here.
        let mut first: toml::Table =
            toml::from_str(&base).map_err(|e| spec_err(&source, e.to_string()))?;
        for (k, a) in f.axes.iter().enumerate() {
            if a.values.is_empty() {
                return Err(spec_err(
                    &source,
                    format!("axis[{}] {}: no values", k + 1, a.key),
                ));
            }
            if f.axes[..k].iter().any(|b| b.key == a.key) {
                return Err(spec_err(&source, format!("axis {} appears twice", a.key)));
            }
            set(&mut first, &a.key, &a.values[0])
                .map_err(|e| spec_err(&source, format!("axis[{}]: {e}", k + 1)))?;
            cases = cases.saturating_mul(a.values.len());
        }
        if cases > MAX_CASES {
            return Err(spec_err(
                &source,
                format!("{cases} cases; at most {MAX_CASES}"),
            ));
        }
        let text = toml::to_string(&first).map_err(|e| spec_err(&source, e.to_string()))?;
        if let Err(e) = Scenario::from_toml_str(&text, &source)
            && e.message.contains("unknown field")
        {
            return Err(spec_err(
                &source,
                format!("an axis key is not a scenario key: {}", e.message),
            ));
        }
        let index = |key: &str| f.axes.iter().position(|a| a.key == key);
        let heatmap = match &f.heatmap {
            Some(h) => Some((
                index(&h.x).ok_or_else(|| {
                    spec_err(&source, format!("heatmap.x = {:?} is not an axis", h.x))
                })?,
                index(&h.y).ok_or_else(|| {
                    spec_err(&source, format!("heatmap.y = {:?} is not an axis", h.y))
                })?,
            )),
            None if f.axes.len() >= 2 => Some((0, 1)),
            None => None,
        };
        for (k, e) in f.expects.iter().enumerate() {
            if let Some(key) = e.when.keys().find(|key| index(key).is_none()) {
                return Err(spec_err(
                    &source,
                    format!("expect[{}].where: {key:?} is not an axis", k + 1),
                ));
            }
        }
        Ok(Self {
            name: f.name,
            source,
            base,
            axes: f.axes,
            heatmap,
            expects: f.expects,
        })
    }

    /// Number of cases (the product of the axes' lengths).
    pub fn cases(&self) -> usize {
        self.axes.iter().map(|a| a.values.len()).product()
    }

    /// The case numbers of shard `(k, n)` (1-based k): k-1, k-1+n, ...
    pub fn shard_cases(&self, (k, n): (usize, usize)) -> impl Iterator<Item = usize> {
        (k.saturating_sub(1)..self.cases()).step_by(n.max(1))
    }

    /// The value index on each axis of case `n` (the last axis varies fastest).
    pub fn coords(&self, mut n: usize) -> Vec<usize> {
        let mut c = vec![0; self.axes.len()];
        for (k, a) in self.axes.iter().enumerate().rev() {
            c[k] = n % a.values.len();
            n /= a.values.len();
        }
        c
    }

    /// The scenario of case `n`.
    ///
    /// # Errors
    /// The scenario's message when it rejects the combination.
    pub fn scenario(&self, n: usize) -> Result<Scenario, String> {
        let mut doc: toml::Table = toml::from_str(&self.base).map_err(|e| e.to_string())?;
        for (a, i) in self.axes.iter().zip(self.coords(n)) {
            set(&mut doc, &a.key, &a.values[i])?;
        }
        let text = toml::to_string(&doc).map_err(|e| e.to_string())?;
        Scenario::from_toml_str(&text, &format!("{} case {n}", self.name)).map_err(|e| e.message)
    }

    fn selects(&self, e: &Expect, r: &CaseResult) -> bool {
        e.when.iter().all(|(key, vals)| {
            self.axes
                .iter()
                .position(|a| &a.key == key)
                .is_some_and(|k| vals.iter().any(|v| value_text(v) == r.values[k]))
        })
    }
}

fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::Integer(i) => format!("{}", *i as f64),
        toml::Value::Float(f) => format!("{f}"),
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn run_case(c: &Campaign, n: usize, stop: &AtomicBool) -> Option<CaseResult> {
    if stop.load(Ordering::Relaxed) {
        return None;
    }
    let t0 = std::time::Instant::now();
    let values = c
        .coords(n)
        .iter()
        .zip(&c.axes)
        .map(|(i, a)| value_text(&a.values[*i]))
        .collect();
    let nan = vec![f64::NAN; scenario::JOINTS];
    let invalid = |reason: String| CaseResult {
        case: n,
        values: Vec::new(),
        verdict: Verdict::Invalid,
        reason,
        min_margin_rad: nan.clone(),
        max_abs_e_fault_rad: nan.clone(),
        peak_tau_nm: nan.clone(),
        isolation_ms: None,
        false_flags: 0,
        wall_s: 0.0,
    };
    let mut r = match c.scenario(n) {
        Err(why) => invalid(why),
        Ok(s) => {
            let opts = RunOptions {
                keep_rows: Some(1),
                stop: Some(stop),
                end_on_fault: true,
                ..RunOptions::default()
            };
            let ran = crate::build_law(&s, ControllerKind::Paper, s.precision).and_then(|law| {
                sim::run(
                    &s,
                    law,
                    ControllerKind::Paper,
                    s.precision,
                    &mut |_| {},
                    opts,
                )
            });
            match ran {
                Err(Error::Run(why)) => CaseResult {
                    verdict: Verdict::Failed,
                    ..invalid(why)
                },
                Err(e) => invalid(e.to_string()),
                Ok(run) if run.interrupted => return None,
                Ok(run) => {
                    let sum = Summary::new(&s, &run);
                    let mut why: Vec<String> = sum
                        .joints
                        .iter()
                        .filter(|j| !j.inside_bounds)
                        .map(|j| format!("joint {} left its bounds", j.joint))
                        .collect();
                    if let Some(f) = &sum.fault {
                        why.push(format!("fault at {f}"));
                    }
                    let flags = || {
                        run.isolation_events.iter().filter_map(|&(t, i, j, e)| {
                            matches!(e, cycle::IsolationEvent::Flagged(_)).then_some((t, i, j))
                        })
                    };
                    let first = s
                        .faults
                        .iter()
                        .min_by(|a, b| a.start_s.total_cmp(&b.start_s));
                    let isolation_ms = first.and_then(|f| {
                        flags()
                            .find(|&(t, i, j)| (i, j) == (f.joint, f.drive) && t >= f.start_s)
                            .map(|(t, ..)| (t - f.start_s) * 1e3)
                    });
                    let false_flags = flags()
                        .filter(|&(t, i, j)| !sim::flag_scheduled(&s, i, j, t))
                        .count() as u32;
                    CaseResult {
                        case: n,
                        values: Vec::new(),
                        verdict: if why.is_empty() {
                            Verdict::Held
                        } else {
                            Verdict::Failed
                        },
                        reason: why.join("; "),
                        min_margin_rad: sum.joints.iter().map(|j| j.min_margin_rad).collect(),
                        max_abs_e_fault_rad: sum
                            .joints
                            .iter()
                            .map(|j| j.max_abs_e_fault_rad.unwrap_or(f64::NAN))
                            .collect(),
                        peak_tau_nm: sum.joints.iter().map(|j| j.peak_tau_nm).collect(),
                        isolation_ms,
                        false_flags,
                        wall_s: 0.0,
                    }
                }
            }
        }
    };
    r.values = values;
    r.wall_s = t0.elapsed().as_secs_f64();
    Some(r)
}

/// Runs the cases of shard `(k, n)` (1-based k: cases k-1, k-1+n, ...) on `jobs` threads (0:
/// every core), calling `tick` after each case.
///
/// # Errors
/// [`Error::Run`] when the thread pool cannot be made.
pub fn run(
    c: &Campaign,
    shard: (usize, usize),
    jobs: usize,
    stop: &AtomicBool,
    tick: &(dyn Fn() + Sync),
) -> Result<CampaignResults, Error> {
    let cases: Vec<usize> = c.shard_cases(shard).collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| Error::Run(format!("thread pool: {e}")))?;
    let results: Vec<Option<CaseResult>> = pool.install(|| {
        cases
            .par_iter()
            .map(|&i| {
                let r = run_case(c, i, stop);
                tick();
                r
            })
            .collect()
    });
    let interrupted = results.iter().any(Option::is_none);
    Ok(CampaignResults {
        campaign: c.clone(),
        cases: c.cases(),
        shard,
        results: results.into_iter().flatten().collect(),
        interrupted,
    })
}

/// Joins shards of one campaign.
///
/// # Errors
/// [`Error::Config`] when they are of different campaigns, overlap, or leave cases out.
pub fn merge(parts: Vec<CampaignResults>) -> Result<CampaignResults, Error> {
    let Some(first) = parts.first().cloned() else {
        return Err(Error::Config {
            file: "campaign merge".into(),
            message: "no shards given".into(),
        });
    };
    let mut seen = vec![false; first.cases];
    let mut results = Vec::with_capacity(first.cases);
    let mut interrupted = false;
    for p in parts {
        let bad = |m: String| Error::Config {
            file: p.campaign.source.clone(),
            message: m,
        };
        if p.campaign != first.campaign || p.cases != first.cases {
            return Err(bad(format!(
                "shard {}/{} is of another campaign (or another version of it) than {}",
                p.shard.0, p.shard.1, first.campaign.name
            )));
        }
        interrupted |= p.interrupted;
        for r in p.results {
            match seen.get_mut(r.case) {
                Some(s) if !*s => *s = true,
                _ => {
                    return Err(bad(format!(
                        "case {} appears twice or is out of range",
                        r.case
                    )));
                }
            }
            results.push(r);
        }
    }
    if let Some(missing) = seen.iter().position(|s| !s) {
        return Err(Error::Config {
            file: first.campaign.source.clone(),
            message: format!(
                "case {missing} is in no shard ({} of {} cases present)",
                seen.iter().filter(|s| **s).count(),
                first.cases
            ),
        });
    }
    results.sort_by_key(|r| r.case);
    Ok(CampaignResults {
        shard: (1, 1),
        results,
        interrupted,
        ..first
    })
}

impl CampaignResults {
    /// Verdict counts.
    pub fn counts(&self) -> BTreeMap<Verdict, usize> {
        let mut m = BTreeMap::new();
        for r in &self.results {
            *m.entry(r.verdict).or_insert(0) += 1;
        }
        m
    }

    /// The expectations that do not hold: (expectation number from 1, case, verdict).
    pub fn unmet(&self) -> Vec<(usize, usize, Verdict)> {
        let c = &self.campaign;
        let mut out = Vec::new();
        for (k, e) in c.expects.iter().enumerate() {
            for r in self.results.iter().filter(|r| c.selects(e, r)) {
                if r.verdict != e.verdict {
                    out.push((k + 1, r.case, r.verdict));
                }
            }
        }
        out
    }

    /// `results.csv`: one line per case.
    pub fn csv(&self) -> String {
        let mut s = String::from("case");
        for a in &self.campaign.axes {
            let _ = write!(s, ",{}", a.key);
        }
        s += ",verdict";
        for i in 1..=scenario::JOINTS {
            let _ = write!(
                s,
                ",min_margin{i}_rad,max_abs_e_fault{i}_rad,peak_tau{i}_nm"
            );
        }
        s += ",isolation_ms,false_flags,reason\n";
        for r in &self.results {
            let _ = write!(s, "{}", r.case);
            for v in &r.values {
                let _ = write!(s, ",{}", csv_field(v));
            }
            let _ = write!(s, ",{}", r.verdict.as_str());
            for i in 0..scenario::JOINTS {
                let _ = write!(
                    s,
                    ",{},{},{}",
                    r.min_margin_rad[i], r.max_abs_e_fault_rad[i], r.peak_tau_nm[i]
                );
            }
            let iso = r.isolation_ms.map_or(String::new(), |x| x.to_string());
            let _ = writeln!(s, ",{iso},{},{}", r.false_flags, csv_field(&r.reason));
        }
        s
    }

    /// `results.md`: the counts, the expectations, and one row per case.
    pub fn markdown(&self) -> String {
        let c = &self.campaign;
        let mut s = format!("# Campaign {}\n\n{} cases", c.name, self.results.len());
        for (v, n) in self.counts() {
            let _ = write!(s, ", {n} {}", v.as_str());
        }
        s += if self.interrupted {
            " (interrupted)\n\n"
        } else {
            "\n\n"
        };
        if !c.expects.is_empty() {
            let unmet = self.unmet();
            let _ = writeln!(
                s,
                "Expectations: {} of {} hold.\n",
                c.expects.len()
                    - unmet
                        .iter()
                        .map(|u| u.0)
                        .collect::<std::collections::BTreeSet<_>>()
                        .len(),
                c.expects.len()
            );
            for (k, case, v) in &unmet {
                let _ = writeln!(s, "- expectation {k}: case {case} is {}\n", v.as_str());
            }
        }
        s += &self.isolation_markdown();
        s += "| case |";
        for a in &c.axes {
            let _ = write!(s, " {} |", a.key);
        }
        s += " verdict |";
        for i in 1..=scenario::JOINTS {
            let _ = write!(s, " min margin {i} (rad) |");
        }
        s += " reason |\n|---|";
        s += &"---|".repeat(c.axes.len() + 2 + scenario::JOINTS);
        s += "\n";
        for r in &self.results {
            let _ = write!(s, "| {} |", r.case);
            for v in &r.values {
                let _ = write!(s, " {v} |");
            }
            let _ = write!(s, " {} |", r.verdict.as_str());
            for m in &r.min_margin_rad {
                let _ = write!(s, " {m:.4} |");
            }
            let _ = writeln!(s, " {} |", r.reason.replace('|', "/"));
        }
        s
    }

    /// How long the torque monitors took to flag the faulted drive, as a distribution over the
    /// cases with a fault, and the false isolations; empty when no case has a fault.
    fn isolation_markdown(&self) -> String {
        let with_fault: Vec<&CaseResult> = self
            .results
            .iter()
            .filter(|r| {
                r.verdict != Verdict::Invalid && r.max_abs_e_fault_rad.iter().any(|x| x.is_finite())
            })
            .collect();
        if with_fault.is_empty() {
            return String::new();
        }
        let mut ms: Vec<f64> = with_fault.iter().filter_map(|r| r.isolation_ms).collect();
        ms.sort_by(f64::total_cmp);
        let q = |p: f64| ms[((ms.len() - 1) as f64 * p).round() as usize];
        let false_flags: u32 = with_fault.iter().map(|r| r.false_flags).sum();
        let mut s = format!(
            "Isolation: of {} cases with a fault, {} had the faulted drive flagged",
            with_fault.len(),
            ms.len()
        );
        if !ms.is_empty() {
            let _ = write!(
                s,
                ", after the fault's start: min {:.0} ms, median {:.0}, 90 % {:.0}, 99 % {:.0}, max {:.0}",
                q(0.0),
                q(0.5),
                q(0.9),
                q(0.99),
                q(1.0)
            );
        }
        let _ = writeln!(s, "; {false_flags} false isolation(s).\n");
        s
    }

    /// The heat map of joint `i`: cells (x index, y index) -> the worst (smallest) margin over
    /// the other axes, and whether any case there failed.
    pub fn heat(&self, i: usize) -> Option<HeatGrid> {
        let (xa, ya) = self.campaign.heatmap?;
        let axes = &self.campaign.axes;
        let (nx, ny) = (axes[xa].values.len(), axes[ya].values.len());
        let mut cells = vec![vec![HeatCell::default(); nx]; ny];
        for r in &self.results {
            let c = self.campaign.coords(r.case);
            let cell = &mut cells[c[ya]][c[xa]];
            cell.cases += 1;
            match r.verdict {
                Verdict::Invalid => cell.invalid += 1,
                Verdict::Failed => cell.failed += 1,
                Verdict::Held => {}
            }
            let m = r.min_margin_rad[i];
            if m.is_finite() {
                cell.worst_margin_rad = Some(cell.worst_margin_rad.map_or(m, |w: f64| w.min(m)));
            }
        }
        Some(HeatGrid {
            x: axes[xa].key.clone(),
            y: axes[ya].key.clone(),
            xs: axes[xa].values.iter().map(value_text).collect(),
            ys: axes[ya].values.iter().map(value_text).collect(),
            cells,
        })
    }
}

/// JSON has no NaN: a figure that does not exist (an invalid case's margin, the fault error of a
/// run without faults) is written as null and read back as NaN.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        v.iter()
            .map(|x| x.is_finite().then_some(*x))
            .collect::<Vec<_>>()
            .serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<Option<f64>>::deserialize(d)?
            .into_iter()
            .map(|x| x.unwrap_or(f64::NAN))
            .collect())
    }
}

fn csv_field(v: &str) -> String {
    if v.contains([',', '"', '\n']) {
        format!("\"{}\"", v.replace('"', "\"\""))
    } else {
        v.to_string()
    }
}

/// One cell of a heat map.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HeatCell {
    /// Cases in the cell.
    pub cases: usize,
    /// Of them failed.
    pub failed: usize,
    /// Of them invalid.
    pub invalid: usize,
    /// The smallest margin of the joint over them, rad.
    pub worst_margin_rad: Option<f64>,
}

/// A heat map: `cells[y][x]`.
#[derive(Clone, Debug, PartialEq)]
pub struct HeatGrid {
    /// x axis key.
    pub x: String,
    /// y axis key.
    pub y: String,
    /// x values.
    pub xs: Vec<String>,
    /// y values.
    pub ys: Vec<String>,
    /// The cells, row by row (y), then by x.
    pub cells: Vec<Vec<HeatCell>>,
}

/// Writes `results.csv`, `results.json`, `results.md` and, for each joint, `heatmap_joint{i}.png`
/// into `dir`, each through a temporary name.
///
/// # Errors
/// [`Error::Io`] naming the file.
pub fn write(dir: &Path, r: &CampaignResults, plots: bool) -> Result<Vec<PathBuf>, Error> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::new();
    let json = serde_json::to_string_pretty(r).map_err(|e| Error::io(dir, e.into()))?;
    for (name, text) in [
        ("results.csv", r.csv()),
        ("results.json", json + "\n"),
        ("results.md", r.markdown()),
    ] {
        let p = dir.join(name);
        crate::write_atomic(&p, text.as_bytes())?;
        written.push(p);
    }
    if plots {
        for i in 0..scenario::JOINTS {
            if let Some(g) = r.heat(i) {
                let p = dir.join(format!("heatmap_joint{}.png", i + 1));
                let tmp = crate::partial(&p);
                crate::plot::heatmap(
                    &tmp,
                    &format!(
                        "{}: joint {}, worst min margin (rad); X: a case failed",
                        r.campaign.name,
                        i + 1
                    ),
                    &g,
                )
                .map_err(|e| Error::io(&p, std::io::Error::other(format!("figure: {e}"))))?;
                std::fs::rename(&tmp, &p).map_err(|e| Error::io(&p, e))?;
                written.push(p);
            }
        }
    }
    Ok(written)
}

/// Reads `results.json` of a shard's folder.
///
/// # Errors
/// [`Error::Io`] or [`Error::Config`] naming the file.
pub fn read(dir: &Path) -> Result<CampaignResults, Error> {
    let p = dir.join("results.json");
    let text = std::fs::read_to_string(&p).map_err(|e| Error::io(&p, e))?;
    serde_json::from_str(&text).map_err(|e| Error::Config {
        file: p.display().to_string(),
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn campaign(axes: &[(&str, Vec<toml::Value>)]) -> Campaign {
        Campaign {
            name: "t".into(),
            source: "t.toml".into(),
            base: scenario::PAPER_TOML.into(),
            axes: axes
                .iter()
                .map(|(k, v)| Axis {
                    key: (*k).into(),
                    values: v.clone(),
                })
                .collect(),
            heatmap: None,
            expects: Vec::new(),
        }
    }

    #[test]
    fn cases_multiply_out_with_the_last_axis_fastest_and_set_their_keys() {
        use toml::Value::{Float, Integer, String as S};
        let c = campaign(&[
            (
                "fault.1.torque_nm",
                vec![Integer(-30), Float(-10.0), Float(10.0)],
            ),
            ("fault.1.kind", vec![S("stuck".into()), S("idle".into())]),
        ]);
        assert_eq!(c.cases(), 6);
        assert_eq!(
            (c.coords(0), c.coords(1), c.coords(5)),
            (vec![0, 0], vec![0, 1], vec![2, 1])
        );
        let s = c.scenario(0).unwrap();
        assert_eq!(
            s.faults[0].action,
            scenario::FaultAction::Drive(manipulator::FaultKind::Stuck { torque_nm: -30.0 })
        );
        // "idle" takes no torque: the combination is the scenario's to reject.
        let why = c.scenario(1).unwrap_err();
        assert!(why.contains("fault[1].torque_nm does not apply"), "{why}");
    }

    #[test]
    fn bad_paths_are_named() {
        let mut doc: toml::Table = toml::from_str(scenario::PAPER_TOML).unwrap();
        assert!(
            set(&mut doc, "fault.9.torque_nm", &toml::Value::Float(1.0))
                .unwrap_err()
                .contains("element 9 of 2")
        );
        assert!(
            set(&mut doc, "fault.x.torque_nm", &toml::Value::Float(1.0))
                .unwrap_err()
                .contains("element number")
        );
        assert!(
            set(&mut doc, "run.duration_s.x", &toml::Value::Float(1.0))
                .unwrap_err()
                .contains("inside a value")
        );
        set(&mut doc, "sensing.seed", &toml::Value::Integer(3)).unwrap();
        assert_eq!(doc["sensing"]["seed"].as_integer(), Some(3));
    }

    #[test]
    fn shards_merge_back_and_gaps_or_overlaps_are_refused() {
        let c = campaign(&[("fault.1.start_s", vec![toml::Value::Float(1.0)])]);
        let r = |case| CaseResult {
            case,
            values: vec!["1".into()],
            verdict: Verdict::Held,
            reason: String::new(),
            min_margin_rad: vec![0.1, 0.1],
            max_abs_e_fault_rad: vec![0.0, 0.0],
            peak_tau_nm: vec![1.0, 1.0],
            isolation_ms: Some(7.0),
            false_flags: 0,
            wall_s: 0.0,
        };
        let part = |k, cases: Vec<usize>| CampaignResults {
            campaign: c.clone(),
            cases: 3,
            shard: (k, 2),
            results: cases.into_iter().map(r).collect(),
            interrupted: false,
        };
        // Through results.json, as `campaign merge` reads them: exact floats, NaN as null.
        let mut odd = part(2, vec![1]);
        odd.results[0].min_margin_rad = vec![f64::NAN, 0.024182336240025526];
        let text = serde_json::to_string(&odd).unwrap();
        assert!(text.contains("[null,0.024182336240025526]"), "{text}");
        let back: CampaignResults = serde_json::from_str(&text).unwrap();
        assert!(back.results[0].min_margin_rad[0].is_nan());
        assert_eq!(back.results[0].min_margin_rad[1], 0.024182336240025526);
        let m = merge(vec![back, part(1, vec![0, 2])]).unwrap();
        assert_eq!(
            m.results.iter().map(|r| r.case).collect::<Vec<_>>(),
            [0, 1, 2]
        );
        assert!(
            merge(vec![part(1, vec![0, 2])])
                .unwrap_err()
                .to_string()
                .contains("case 1 is in no shard")
        );
        assert!(
            merge(vec![part(1, vec![0, 1]), part(2, vec![1, 2])])
                .unwrap_err()
                .to_string()
                .contains("appears twice")
        );
    }
}
