//! Host shell around the `no_std` crates: scenario files, the closed loop on virtual time, and
//! the outputs (trace CSV, summary JSON, PNG figures).
//!
//! | module | what |
//! |---|---|
//! | [`scenario`] | the `scenario` crate (re-exported): TOML scenario files, validated before anything runs |
//! | [`law`] | the paper's controller (f64/f32), frozen-compensation and PD baselines |
//! | [`sim`] | the closed loop through the protocol: emulated drives -> in-process bus -> control cycle -> drives -> RK4 plant |
//! | [`soak`] | long runs with bounded memory: running figures and one CSV row per window |
//! | [`campaign`] | sweeps of a base scenario, in parallel, sharded and merged; results tables and heat maps |
//! | [`trace`] | the per-period table and its CSV |
//! | [`batched`] | a worker thread fed in batches (the CSV writer, the exact bus-load counter) |
//! | [`bus_load`] | the bus load with exact bit stuffing, counted off the loop |
//! | [`live`] | a live view: Foxglove's WebSocket protocol, served as the run goes |
//! | [`mcap_file`] | the trace and the CAN frames as an MCAP file (Foxglove, PlotJuggler, ros2 bag) |
//! | [`summary`] | figures of merit per joint, `summary.json`, the terminal table |
//! | [`plot`] | PNG figures like the paper's Figures 3-7 |
//! | [`can`] | SocketCAN as the cycle's bus; the lockstep sync / ack frames |
//! | [`hil`] | the drives and the controller over a real CAN interface, real time or lockstep |
//! | [`odrive_setup`] | the odrivetool commands that configure real ODrive 0.6 drives for a scenario |
//! | [`jitter`] | the control loop's timing against cyclictest in the same run |
//! | [`rt`] | absolute-deadline periodic loop, SCHED_FIFO, latency histograms |
//! | [`error`] | [`Error`]: what can go wrong, one kind per exit code |
#![warn(missing_docs)]

pub use ::scenario;

pub mod batched;
pub mod bus_load;
pub mod campaign;
pub mod can;
pub mod error;
pub mod hil;
pub mod jitter;
pub mod law;
pub mod live;
pub mod mcap_file;
pub mod odrive_setup;
pub mod plot;
pub mod rt;
pub mod sim;
pub mod soak;
pub mod summary;
pub mod trace;

use std::fs;
use std::io::BufWriter;
use std::path::Path;

pub use error::Error;
pub use law::ControllerKind;
pub use scenario::{Precision, Scenario, ScenarioError};
pub use sim::RunResult;
pub use summary::Summary;

/// Runs `kind` on `s` (in `precision`) without writing anything.
///
/// # Errors
/// [`Error::Config`] when the controller rejects the scenario's configuration (the message names
/// the field); [`Error::Run`] when the start-up over the bus fails.
pub fn simulate(
    s: &Scenario,
    kind: ControllerKind,
    precision: Precision,
    progress: &mut dyn FnMut(f64),
) -> Result<RunResult, Error> {
    let law = build_law(s, kind, precision)?;
    sim::run(
        s,
        law,
        kind,
        precision,
        progress,
        sim::RunOptions::default(),
    )
}

/// The law `kind` for `s` in `precision`.
///
/// # Errors
/// [`Error::Config`] naming the scenario file and the field.
pub fn build_law(
    s: &Scenario,
    kind: ControllerKind,
    precision: Precision,
) -> Result<law::AnyLaw, Error> {
    law::build(s, kind, precision).map_err(|message| Error::Config {
        file: s.source.clone(),
        message,
    })
}

/// Writes `bytes` to `path` through a temporary name in the same folder and a rename: a reader
/// (or a kill) sees the old file or the new one, never half of one.
///
/// # Errors
/// [`Error::Io`] naming the file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), Error> {
    let tmp = partial(path);
    fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// The temporary name of `path` while it is written: `NAME.partial` (for a PNG,
/// `NAME.partial.png`: the figure backend picks the format from the extension).
pub fn partial(path: &Path) -> std::path::PathBuf {
    let name = path
        .file_name()
        .map_or_else(Default::default, |n| n.to_string_lossy().into_owned());
    match name.strip_suffix(".png") {
        Some(stem) => path.with_file_name(format!("{stem}.partial.png")),
        None => path.with_file_name(format!("{name}.partial")),
    }
}

/// Makes `dir` and checks that a file can be written in it, before any work: an unwritable
/// output is found in a millisecond, not after the simulation.
///
/// # Errors
/// [`Error::Io`] naming the folder.
pub fn prepare_out(dir: &Path) -> Result<(), Error> {
    fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let probe = dir.join(".host-sim-write-test");
    fs::write(&probe, b"").map_err(|e| Error::io(dir, e))?;
    fs::remove_file(&probe).map_err(|e| Error::io(&probe, e))
}

/// Writes `trace.csv` (from the rows in memory), `summary.json` and, if `plots`, the figures into
/// `dir` (created), each through a temporary name.
///
/// # Errors
/// [`Error::Io`] naming the file.
pub fn write_outputs(
    dir: &Path,
    s: &Scenario,
    run: &RunResult,
    summary: &Summary,
    plots: bool,
) -> Result<(), Error> {
    fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let csv = dir.join("trace.csv");
    let tmp = partial(&csv);
    let f = fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    run.trace
        .write_csv(BufWriter::with_capacity(1 << 20, f))
        .map_err(|e| Error::io(&tmp, e))?;
    fs::rename(&tmp, &csv).map_err(|e| Error::io(&csv, e))?;
    write_summary_and_figures(dir, s, run, summary, plots)
}

/// Writes `summary.json` and, if `plots`, the figures (drawn from the rows `run` kept) into
/// `dir`, each through a temporary name.
///
/// # Errors
/// [`Error::Io`] naming the file.
pub fn write_summary_and_figures(
    dir: &Path,
    s: &Scenario,
    run: &RunResult,
    summary: &Summary,
    plots: bool,
) -> Result<(), Error> {
    let js = dir.join("summary.json");
    let text = serde_json::to_string_pretty(summary).map_err(|e| Error::io(&js, e.into()))?;
    write_atomic(&js, (text + "\n").as_bytes())?;
    if plots {
        let label = format!("{:?}, {}", run.controller, summary.precision).to_lowercase();
        plot::write_all(dir, s, run, &label)
            .map_err(|e| Error::io(dir, std::io::Error::other(format!("figures: {e}"))))?;
    }
    Ok(())
}
