//! Helpers for the closed-loop scenario tests in `tests/`: run a scenario (the paper's, or a
//! variant of it) on virtual time and get its trace and summary.
#![allow(clippy::expect_used)] // test helpers: a set-up that fails must stop the test

use host_sim::scenario::{FaultAction, FaultSpec};
use host_sim::{ControllerKind, Precision, RunResult, Scenario, Summary};
use manipulator::FaultKind;

/// A finished run.
#[derive(Debug)]
pub struct Outcome {
    /// The trace and timing.
    pub run: RunResult,
    /// Its figures of merit.
    pub summary: Summary,
}

impl Outcome {
    /// True when every joint stayed strictly inside its bounds at every control period.
    pub fn inside(&self) -> bool {
        self.summary.joints.iter().all(|j| j.inside_bounds)
    }

    /// The smallest margin to the bounds over both joints, rad.
    pub fn min_margin(&self) -> f64 {
        self.summary
            .joints
            .iter()
            .map(|j| j.min_margin_rad)
            .fold(f64::INFINITY, f64::min)
    }

    /// Max |column `col`| of the trace over rows with `from <= t < to` (s).
    pub fn max_abs(&self, col: usize, from: f64, to: f64) -> f64 {
        self.run
            .trace
            .iter_rows()
            .filter(|r| (from..to).contains(&r[0]))
            .fold(0.0, |m, r| m.max(r[col].abs()))
    }
}

/// Runs `s` with `kind` in `precision`.
///
/// # Panics
/// If the scenario cannot be run (a test set-up error).
pub fn run(s: &Scenario, kind: ControllerKind, precision: Precision) -> Outcome {
    let run = host_sim::simulate(s, kind, precision, &mut |_| {}).expect("scenario runs");
    let summary = Summary::new(s, &run);
    Outcome { run, summary }
}

/// A fault as (joint, drive, kind, start_s, end_s), 0-based joint and drive.
pub type Fault = (usize, usize, FaultAction, f64, Option<f64>);

/// A physical (silent) drive fault.
pub fn drive(kind: FaultKind<f64>) -> FaultAction {
    FaultAction::Drive(kind)
}

/// The paper's scenario with its faults replaced by `faults`.
pub fn paper_with_faults(faults: &[Fault]) -> Scenario {
    let mut s = Scenario::paper();
    s.faults = faults
        .iter()
        .map(|&(joint, drive, action, start_s, end_s)| FaultSpec {
            joint,
            drive,
            action,
            start_s,
            end_s,
            hides_torque: false,
        })
        .collect();
    s
}

/// Runs `s` (the paper's controller, in its precision) through the soak runner: running
/// figures only, no trace, so long runs take no memory.
///
/// # Panics
/// If the scenario cannot be run (a test set-up error).
pub fn soak(s: &Scenario) -> host_sim::soak::SoakResult {
    let law = host_sim::build_law(s, ControllerKind::Paper, s.precision).expect("law builds");
    let nodes = match &s.rbf {
        host_sim::scenario::RbfSpec::Grid { levels, .. } => levels.len().pow(8),
        host_sim::scenario::RbfSpec::Centres { centres, .. } => centres.len(),
    };
    let window = seam::Duration::from_micros(60_000_000);
    host_sim::soak::run(s, law, nodes, window, &mut std::io::sink(), &mut |_| {})
        .expect("scenario runs")
}

/// The soak scenario (`scenarios/soak.toml`: the paper's with real drives' sensing) for
/// `duration_s`.
///
/// # Panics
/// If the shipped file does not load.
pub fn soak_scenario(duration_s: f64) -> Scenario {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/soak.toml");
    let mut s = Scenario::load(std::path::Path::new(path)).expect("scenarios/soak.toml loads");
    s.duration_s = duration_s;
    s
}

/// Loads `scenarios/<file>` as a campaign spec and runs all its cases on every core.
///
/// # Panics
/// If the spec does not load or the campaign cannot run (a test set-up error).
pub fn campaign(
    file: &str,
) -> (
    host_sim::campaign::Campaign,
    host_sim::campaign::CampaignResults,
) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios")
        .join(file);
    let c = host_sim::campaign::Campaign::load(&path).expect("spec loads");
    let stop = std::sync::atomic::AtomicBool::new(false);
    let r = host_sim::campaign::run(&c, (1, 1), 0, &stop, &|| {}).expect("campaign runs");
    (c, r)
}
