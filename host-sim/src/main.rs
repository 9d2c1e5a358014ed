//! `host-sim`: runs the controller against the simulated arm with redundant drives.
//!
//! `host-sim run [SCENARIO.toml] --out DIR` is the main job; `drives` and `controller` are the
//! two ends over a CAN interface; `jitter` measures the loop's timing. See the README.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};

/// Writes to stdout, ignoring a closed pipe (`host-sim run | head` must not panic).
macro_rules! out {
    ($($t:tt)*) => {{
        let _ = write!(std::io::stdout(), $($t)*);
    }};
}

/// `out!` with a newline.
macro_rules! outln {
    ($($t:tt)*) => {{
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}
use host_sim::can::SocketBus;
use host_sim::hil::{self, Mode};
use host_sim::{ControllerKind, Precision, Scenario, Summary};

#[derive(Parser)]
#[command(
    name = "host-sim",
    version,
    about = "Fault-tolerant adaptive neural control of a manipulator, on the host"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a scenario end to end and write trace.csv, summary.json and the figures.
    Run {
        /// Scenario file (default: the paper's, built in; also shipped as scenarios/paper.toml).
        scenario: Option<PathBuf>,
        /// Output directory (default: out/<scenario name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Controller closing the loop.
        #[arg(long, value_enum, default_value_t = ControllerKind::Paper)]
        controller: ControllerKind,
        /// Override the scenario's controller precision.
        #[arg(long, value_enum)]
        precision: Option<Precision>,
        /// Skip the PNG figures.
        #[arg(long)]
        no_plots: bool,
        /// Run the drives and the controller as two threads over this CAN interface (e.g. vcan0)
        /// instead of the in-process bus.
        #[arg(long)]
        can: Option<String>,
        /// Timing over a CAN interface.
        #[arg(long, value_enum, default_value_t = Mode::Realtime)]
        mode: Mode,
    },
    /// Emulate the scenario's drives and arm on a CAN interface (the other end: `controller`).
    Drives {
        /// Scenario file (default: the paper's).
        scenario: Option<PathBuf>,
        /// CAN interface, e.g. vcan0 or can0.
        #[arg(long)]
        can: String,
        /// Timing: real time, or lockstep with `controller --mode lockstep`.
        #[arg(long, value_enum, default_value_t = Mode::Realtime)]
        mode: Mode,
        /// Output directory for trace.csv, summary.json and figures (default: out/<name>-drives).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Skip the PNG figures.
        #[arg(long)]
        no_plots: bool,
    },
    /// Run the control cycle on a CAN interface against real or emulated drives.
    Controller {
        /// Scenario file (default: the paper's).
        scenario: Option<PathBuf>,
        /// CAN interface, e.g. vcan0 or can0.
        #[arg(long)]
        can: String,
        /// Timing: real time (absolute deadlines, SCHED_FIFO when permitted), or lockstep.
        #[arg(long, value_enum, default_value_t = Mode::Realtime)]
        mode: Mode,
        /// Controller closing the loop.
        #[arg(long, value_enum, default_value_t = ControllerKind::Paper)]
        controller: ControllerKind,
        /// Override the scenario's controller precision.
        #[arg(long, value_enum)]
        precision: Option<Precision>,
        /// SCHED_FIFO priority in real-time mode.
        #[arg(long, default_value_t = 80)]
        priority: i32,
    },
    /// Measure the control loop's timing jitter against cyclictest in the same run.
    Jitter {
        /// How long, s.
        #[arg(long, default_value_t = 10)]
        seconds: u64,
        /// Period, us.
        #[arg(long, default_value_t = 1000)]
        period_us: u64,
        /// SCHED_FIFO priority of both loops.
        #[arg(long, default_value_t = 80)]
        priority: i32,
        /// Exit with 1 unless our p99 latency <= 1.5 x cyclictest's + 50 us and < 1 % missed.
        #[arg(long)]
        check: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Run {
            scenario,
            out,
            controller,
            precision,
            no_plots,
            can,
            mode,
        } => match can {
            None => run(scenario, out, controller, precision, no_plots),
            Some(iface) => run_can(scenario, out, controller, precision, no_plots, &iface, mode),
        },
        Cmd::Drives {
            scenario,
            can,
            mode,
            out,
            no_plots,
        } => drives(scenario, &can, mode, out, no_plots),
        Cmd::Controller {
            scenario,
            can,
            mode,
            controller,
            precision,
            priority,
        } => controller_cmd(scenario, &can, mode, controller, precision, priority),
        Cmd::Jitter {
            seconds,
            period_us,
            priority,
            check,
        } => jitter(seconds, period_us, priority, check),
    }
}

fn load(scenario: &Option<PathBuf>) -> Result<Scenario, ExitCode> {
    match scenario {
        Some(p) => Scenario::load(p),
        None => Ok(Scenario::paper()),
    }
    .map_err(|e| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    })
}

/// The scenario and its control law; errors are printed and become exit code 2.
fn load_with_law(
    scenario: &Option<PathBuf>,
    kind: ControllerKind,
    precision: Option<Precision>,
) -> Result<(Scenario, host_sim::law::AnyLaw), ExitCode> {
    let s = load(scenario)?;
    let law = host_sim::law::build(&s, kind, precision.unwrap_or(s.precision)).map_err(|e| {
        eprintln!("error: {}: {e}", s.source);
        ExitCode::from(2)
    })?;
    Ok((s, law))
}

fn open(iface: &str) -> Result<SocketBus, ExitCode> {
    SocketBus::open(iface).map_err(|e| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    })
}

fn finish(dir: &std::path::Path, s: &Scenario, run: &host_sim::RunResult, plots: bool) -> ExitCode {
    let summary = Summary::new(s, run);
    if let Err(e) = host_sim::write_outputs(dir, s, run, &summary, plots) {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    out!("{}", summary.table());
    outln!("outputs in {}", dir.display());
    ExitCode::SUCCESS
}

fn drives(
    scenario: Option<PathBuf>,
    iface: &str,
    mode: Mode,
    out: Option<PathBuf>,
    no_plots: bool,
) -> ExitCode {
    let s = match load(&scenario) {
        Ok(s) => s,
        Err(c) => return c,
    };
    let bus = match open(iface) {
        Ok(b) => b,
        Err(c) => return c,
    };
    let dir = out.unwrap_or_else(|| PathBuf::from("out").join(format!("{}-drives", s.name)));
    eprintln!(
        "drives: {} x {} emulated ODrives on {iface}, {mode:?}",
        host_sim::scenario::JOINTS,
        s.drives_per_joint()
    );
    match hil::run_drives(&s, bus, mode) {
        Ok(run) => finish(&dir, &s, &run, !no_plots),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn controller_cmd(
    scenario: Option<PathBuf>,
    iface: &str,
    mode: Mode,
    kind: ControllerKind,
    precision: Option<Precision>,
    priority: i32,
) -> ExitCode {
    let (s, law) = match load_with_law(&scenario, kind, precision) {
        Ok(x) => x,
        Err(c) => return c,
    };
    let bus = match open(iface) {
        Ok(b) => b,
        Err(c) => return c,
    };
    if mode == Mode::Realtime {
        eprintln!("controller: {}", host_sim::rt::make_realtime(priority));
    }
    match hil::run_controller(&s, bus, mode, law) {
        Ok(r) => {
            out!("{}", r.report());
            if r.fault.is_some() {
                ExitCode::FAILURE
            } else {
                ExitCode::SUCCESS
            }
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run_can(
    scenario: Option<PathBuf>,
    out: Option<PathBuf>,
    kind: ControllerKind,
    precision: Option<Precision>,
    no_plots: bool,
    iface: &str,
    mode: Mode,
) -> ExitCode {
    let (s, law) = match load_with_law(&scenario, kind, precision) {
        Ok(x) => x,
        Err(c) => return c,
    };
    let (dbus, cbus) = match (open(iface), open(iface)) {
        (Ok(a), Ok(b)) => (a, b),
        (Err(c), _) | (_, Err(c)) => return c,
    };
    let dir = out.unwrap_or_else(|| PathBuf::from("out").join(format!("{}-can", s.name)));
    let s2 = s.clone();
    let drives = std::thread::spawn(move || hil::run_drives(&s2, dbus, mode));
    let ctl = hil::run_controller(&s, cbus, mode, law);
    let run = drives
        .join()
        .unwrap_or_else(|_| Err("the drives thread panicked".into()));
    match (ctl, run) {
        (Ok(c), Ok(run)) => {
            out!("{}", c.report());
            let code = finish(&dir, &s, &run, !no_plots);
            if c.fault.is_some() {
                ExitCode::FAILURE
            } else {
                code
            }
        }
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn jitter(seconds: u64, period_us: u64, priority: i32, check: bool) -> ExitCode {
    match host_sim::jitter::measure(seconds, period_us, priority) {
        Ok(r) => {
            out!("{}", r.table());
            match (check, r.check()) {
                (true, Err(why)) => {
                    eprintln!("jitter check FAILED: {why}");
                    ExitCode::FAILURE
                }
                (true, Ok(())) => {
                    outln!("jitter check passed");
                    ExitCode::SUCCESS
                }
                (false, _) => ExitCode::SUCCESS,
            }
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(
    scenario: Option<PathBuf>,
    out: Option<PathBuf>,
    controller: ControllerKind,
    precision: Option<Precision>,
    no_plots: bool,
) -> ExitCode {
    let s = match &scenario {
        Some(p) => Scenario::load(p),
        None => Ok(Scenario::paper()),
    };
    let s = match s {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let precision = precision.unwrap_or(s.precision);
    let dir = out.unwrap_or_else(|| PathBuf::from("out").join(&s.name));

    let started = Instant::now();
    let tty = std::io::stderr().is_terminal();
    let mut shown = false;
    let mut progress = |frac: f64| {
        if tty && (shown || started.elapsed().as_secs_f64() > 1.0) {
            shown = true;
            let width = 40;
            let done = (frac * width as f64).round() as usize;
            eprint!(
                "\r[{}{}] {:>3.0}%",
                "#".repeat(done),
                " ".repeat(width - done.min(width)),
                frac * 100.0
            );
            let _ = std::io::stderr().flush();
        }
    };
    let run = match host_sim::simulate(&s, controller, precision, &mut progress) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {}: {e}", s.source);
            return ExitCode::from(2);
        }
    };
    if shown {
        eprintln!();
    }
    let summary = Summary::new(&s, &run);
    if let Err(e) = host_sim::write_outputs(&dir, &s, &run, &summary, !no_plots) {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    out!("{}", summary.table());
    outln!(
        "outputs in {} (total {:.3} s)",
        dir.display(),
        started.elapsed().as_secs_f64()
    );
    ExitCode::SUCCESS
}
