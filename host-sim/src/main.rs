//! `host-sim`: runs the controller against the simulated arm with redundant drives.
//!
//! `host-sim run [SCENARIO.toml] --out DIR` is the main job; `drives` and `controller` are the
//! two ends over a CAN interface; `jitter` measures the loop's timing. See the README.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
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
use host_sim::{ControllerKind, Error, Precision, Scenario, Summary};

/// `--precision`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum PrecisionArg {
    /// Double precision (host).
    F64,
    /// Single precision (what the Cortex-M4F runs).
    F32,
}

impl From<PrecisionArg> for Precision {
    fn from(p: PrecisionArg) -> Self {
        match p {
            PrecisionArg::F64 => Precision::F64,
            PrecisionArg::F32 => Precision::F32,
        }
    }
}

/// `--isolation`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Switch {
    /// A flagged drive's share moves onto its joint's healthy drives.
    On,
    /// Report only: the paper's compensation alone.
    Off,
}

const JOINT_CHECK_HELP: &str = "The joint check (a joint whose error jumps gets a zero-sum excitation across its drives, which names a drive that hides its failure from its own estimate); overrides the scenario's [joint_check] enabled";

const ISOLATION_HELP: &str = "Re-allocation of a flagged drive's share onto its joint's healthy drives (off: report only, the paper's compensation alone); overrides the scenario's [isolation] reallocate";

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
        precision: Option<PrecisionArg>,
        #[arg(long, value_enum, help = ISOLATION_HELP)]
        isolation: Option<Switch>,
        #[arg(long, value_enum, help = JOINT_CHECK_HELP)]
        joint_check: Option<Switch>,
        /// Skip the PNG figures.
        #[arg(long)]
        no_plots: bool,
        /// Write every N-th period to trace.csv (and trace.mcap); the summary still sees every
        /// period.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
        trace_every: u64,
        /// Also write trace.mcap: the trace and every CAN frame, zstd-compressed (Foxglove,
        /// PlotJuggler, ros2 bag).
        #[arg(long)]
        mcap: bool,
        /// Serve a live view on this address (Foxglove's WebSocket protocol, e.g.
        /// 127.0.0.1:8765): the run waits for a subscriber, then goes at real time.
        #[arg(long)]
        foxglove: Option<String>,
        /// With --foxglove: how long to wait for a subscriber before running anyway, s.
        #[arg(long, default_value_t = 30)]
        foxglove_wait_s: u64,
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
        /// Serve a live view on this address (Foxglove's WebSocket protocol): the trace rows
        /// and the frames the drives receive.
        #[arg(long)]
        foxglove: Option<String>,
        /// With --foxglove: how long to wait for a subscriber before starting, s.
        #[arg(long, default_value_t = 30)]
        foxglove_wait_s: u64,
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
        precision: Option<PrecisionArg>,
        #[arg(long, value_enum, help = ISOLATION_HELP)]
        isolation: Option<Switch>,
        #[arg(long, value_enum, help = JOINT_CHECK_HELP)]
        joint_check: Option<Switch>,
        /// SCHED_FIFO priority in real-time mode.
        #[arg(long, default_value_t = 80)]
        priority: i32,
        /// Serve a live view on this address (Foxglove's WebSocket protocol): each period of
        /// the cycle (phase, commands, feedback, lambda_hat) and drive health.
        #[arg(long)]
        foxglove: Option<String>,
        /// With --foxglove: how long to wait for a subscriber before starting, s.
        #[arg(long, default_value_t = 30)]
        foxglove_wait_s: u64,
    },
    /// Run a scenario for hours with bounded memory: running figures, one CSV row per window, and
    /// the soak's acceptance check (exit 1 when it fails).
    Soak {
        /// Scenario file (default: the paper's).
        scenario: Option<PathBuf>,
        /// Simulated duration, s (default: the scenario's).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Replace the scenario's RBF grid levels (e.g. `-1,0,1` for the 6561-node network).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        grid_levels: Option<Vec<f64>>,
        /// Override the scenario's controller precision.
        #[arg(long, value_enum)]
        precision: Option<PrecisionArg>,
        #[arg(long, value_enum, help = ISOLATION_HELP)]
        isolation: Option<Switch>,
        #[arg(long, value_enum, help = JOINT_CHECK_HELP)]
        joint_check: Option<Switch>,
        /// One row of soak.csv per this much physics time, s.
        #[arg(long, default_value_t = 60.0)]
        window_s: f64,
        /// Output directory for soak.csv and soak.json (default: out/<name>-soak).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Sweep a base scenario over the axes of a campaign spec, every case in parallel: results.csv,
    /// results.json, results.md and heat maps; exit 1 when an expected verdict does not hold.
    #[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
    Campaign {
        #[command(subcommand)]
        merge: Option<CampaignCmd>,
        /// Campaign spec file (see the README).
        #[arg(required = true)]
        spec: Option<PathBuf>,
        /// Output directory (default: out/campaign-<name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Run one slice, K/N: cases K-1, K-1+N, ... (join the slices with `campaign merge`).
        #[arg(long, value_parser = parse_shard)]
        shard: Option<(usize, usize)>,
        /// Worker threads (0: every core).
        #[arg(long, default_value_t = 0)]
        jobs: usize,
        /// Skip the heat maps.
        #[arg(long)]
        no_plots: bool,
    },
    /// Print the odrivetool (Python) commands that configure each real ODrive 0.6 for the
    /// scenario: node id, bit rate, torque control, message rates, limits, watchdog, brake.
    OdriveSetup {
        /// Scenario file (default: the paper's).
        scenario: Option<PathBuf>,
        /// The motors' torque constant, Nm/A: sets the current limit to match the torque limit.
        #[arg(long)]
        torque_constant_nm_a: Option<f64>,
        /// The ODrive GPIO wired to each axis's mechanical brake.
        #[arg(long)]
        brake_gpio: Option<u8>,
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
        /// Exit with 1 unless the median over the one-second slices of our p99 latency is within
        /// 1.5 x cyclictest's + 50 us of the same slice, and missed deadlines are < 1 % beyond
        /// cyclictest's.
        #[arg(long)]
        check: bool,
    },
}

#[derive(Subcommand)]
enum CampaignCmd {
    /// Join the results of a campaign's shards (each folder's results.json) into one.
    Merge {
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// The shards' output folders.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        /// Skip the heat maps.
        #[arg(long)]
        no_plots: bool,
    },
}

fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let bad = || format!("{s:?}: a shard is K/N with 1 <= K <= N, e.g. 2/4");
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (k.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?);
    if k == 0 || k > n {
        return Err(bad());
    }
    Ok((k, n))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let done = match cli.cmd {
        Cmd::Run {
            scenario,
            out,
            controller,
            precision,
            isolation,
            joint_check,
            no_plots,
            trace_every,
            mcap,
            foxglove,
            foxglove_wait_s,
            can,
            mode,
        } => match can {
            None => run(
                (scenario, isolation, joint_check),
                out,
                controller,
                precision,
                RunOutputs {
                    plots: !no_plots,
                    trace_every,
                    mcap,
                    foxglove,
                    foxglove_wait_s,
                },
            ),
            Some(iface) => run_can(
                (scenario, isolation, joint_check),
                out,
                controller,
                precision,
                no_plots,
                &iface,
                mode,
            ),
        },
        Cmd::Drives {
            scenario,
            can,
            mode,
            out,
            no_plots,
            foxglove,
            foxglove_wait_s,
        } => drives(
            scenario,
            &can,
            mode,
            out,
            no_plots,
            foxglove.map(|a| (a, foxglove_wait_s)),
        ),
        Cmd::Controller {
            scenario,
            can,
            mode,
            controller,
            precision,
            isolation,
            joint_check,
            priority,
            foxglove,
            foxglove_wait_s,
        } => controller_cmd(
            (scenario, isolation, joint_check),
            &can,
            mode,
            controller,
            precision,
            priority,
            foxglove.map(|a| (a, foxglove_wait_s)),
        ),
        Cmd::Soak {
            scenario,
            duration_s,
            grid_levels,
            precision,
            isolation,
            joint_check,
            window_s,
            out,
        } => soak(
            (scenario, isolation, joint_check),
            duration_s,
            grid_levels,
            precision,
            window_s,
            out,
        ),
        Cmd::Jitter {
            seconds,
            period_us,
            priority,
            check,
        } => jitter(seconds, period_us, priority, check),
        Cmd::OdriveSetup {
            scenario,
            torque_constant_nm_a,
            brake_gpio,
        } => odrive_setup(
            scenario,
            host_sim::odrive_setup::Bench {
                torque_constant_nm_a,
                brake_gpio,
            },
        ),
        Cmd::Campaign {
            merge:
                Some(CampaignCmd::Merge {
                    out,
                    shards,
                    no_plots,
                }),
            ..
        } => campaign_merge(&out, &shards, !no_plots),
        Cmd::Campaign {
            merge: None,
            spec,
            out,
            shard,
            jobs,
            no_plots,
        } => campaign(spec, out, shard.unwrap_or((1, 1)), jobs, !no_plots),
    };
    match done {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

/// How the control cycle's run ends: 130 when a signal stopped it, 1 when a fault latched, else 0.
fn outcome(r: &hil::ControllerRun) -> ExitCode {
    if r.interrupted {
        ExitCode::from(130)
    } else if r.fault.is_some() {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

fn odrive_setup(
    scenario: Option<PathBuf>,
    bench: host_sim::odrive_setup::Bench,
) -> Result<ExitCode, Error> {
    let s = load(&scenario)?;
    let text = host_sim::odrive_setup::commands(&s, bench).map_err(|message| Error::Config {
        file: s.source.clone(),
        message,
    })?;
    out!("{text}");
    Ok(ExitCode::SUCCESS)
}

fn load(scenario: &Option<PathBuf>) -> Result<Scenario, Error> {
    Ok(match scenario {
        Some(p) => Scenario::load(p)?,
        None => Scenario::paper(),
    })
}

/// A scenario file (or the paper's) and the `--isolation` and `--joint-check` overrides.
type Source = (Option<PathBuf>, Option<Switch>, Option<Switch>);

fn load_source((scenario, isolation, joint_check): &Source) -> Result<Scenario, Error> {
    let mut s = load(scenario)?;
    if let Some(x) = isolation {
        s.isolation.reallocate = *x == Switch::On;
    }
    if let Some(x) = joint_check {
        s.joint_check.enabled = *x == Switch::On;
        s.check_joint_check().map_err(|message| Error::Config {
            file: scenario
                .as_ref()
                .map_or("<built-in paper>".into(), |p| p.display().to_string()),
            message,
        })?;
    }
    Ok(s)
}

fn finish(
    dir: &Path,
    s: &Scenario,
    run: &host_sim::RunResult,
    plots: bool,
) -> Result<ExitCode, Error> {
    let summary = Summary::new(s, run);
    host_sim::write_outputs(dir, s, run, &summary, plots)?;
    out!("{}", summary.table());
    outln!("outputs in {}", dir.display());
    Ok(held(&summary))
}

/// 0 when every joint stayed inside its bounds and no fault latched; else 1, saying why on
/// stderr (the outputs are written either way).
fn held(summary: &Summary) -> ExitCode {
    let mut ok = true;
    for j in summary.joints.iter().filter(|j| !j.inside_bounds) {
        eprintln!(
            "joint {} left its bounds (min margin {:.4} rad)",
            j.joint, j.min_margin_rad
        );
        ok = false;
    }
    if let Some(f) = &summary.fault {
        eprintln!("the control cycle latched a fault: {f}");
        ok = false;
    }
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

fn drives(
    scenario: Option<PathBuf>,
    iface: &str,
    mode: Mode,
    out: Option<PathBuf>,
    no_plots: bool,
    foxglove: Option<(String, u64)>,
) -> Result<ExitCode, Error> {
    let s = load(&scenario)?;
    let bus = SocketBus::open(iface)?;
    let mut live = live_view(&s, "drives", foxglove)?;
    let dir = out.unwrap_or_else(|| PathBuf::from("out").join(format!("{}-drives", s.name)));
    eprintln!(
        "drives: {} x {} emulated ODrives on {iface}, {mode:?}",
        host_sim::scenario::JOINTS,
        s.drives_per_joint()
    );
    let run = hil::run_drives(&s, bus, mode, live.as_mut()).map_err(Error::Run)?;
    if let Some(l) = live {
        l.close();
    }
    finish(&dir, &s, &run, !no_plots)
}

fn controller_cmd(
    scenario: Source,
    iface: &str,
    mode: Mode,
    kind: ControllerKind,
    precision: Option<PrecisionArg>,
    priority: i32,
    foxglove: Option<(String, u64)>,
) -> Result<ExitCode, Error> {
    let s = load_source(&scenario)?;
    let law = host_sim::build_law(&s, kind, precision.map_or(s.precision, Precision::from))?;
    let bus = SocketBus::open(iface)?;
    let mut live = live_view(&s, "controller", foxglove)?;
    if mode == Mode::Realtime {
        eprintln!("controller: {}", host_sim::rt::make_realtime(priority));
    }
    let r = hil::run_controller(&s, bus, mode, law, live.as_mut()).map_err(Error::Run)?;
    if let Some(l) = live {
        l.close();
    }
    out!("{}", r.report());
    Ok(outcome(&r))
}

fn run_can(
    scenario: Source,
    out: Option<PathBuf>,
    kind: ControllerKind,
    precision: Option<PrecisionArg>,
    no_plots: bool,
    iface: &str,
    mode: Mode,
) -> Result<ExitCode, Error> {
    let s = load_source(&scenario)?;
    let law = host_sim::build_law(&s, kind, precision.map_or(s.precision, Precision::from))?;
    let (dbus, cbus) = (SocketBus::open(iface)?, SocketBus::open(iface)?);
    let dir = out.unwrap_or_else(|| PathBuf::from("out").join(format!("{}-can", s.name)));
    let s2 = s.clone();
    let drives = std::thread::spawn(move || hil::run_drives(&s2, dbus, mode, None));
    let ctl = hil::run_controller(&s, cbus, mode, law, None);
    let run = drives
        .join()
        .unwrap_or_else(|_| Err("the drives thread panicked".into()));
    let (c, run) = (ctl.map_err(Error::Run)?, run.map_err(Error::Run)?);
    out!("{}", c.report());
    let held = finish(&dir, &s, &run, !no_plots)?;
    Ok(if held == ExitCode::SUCCESS {
        outcome(&c)
    } else {
        held
    })
}

fn soak(
    scenario: Source,
    duration_s: Option<f64>,
    grid_levels: Option<Vec<f64>>,
    precision: Option<PrecisionArg>,
    window_s: f64,
    out: Option<PathBuf>,
) -> Result<ExitCode, Error> {
    let mut s = load_source(&scenario)?;
    let bad = |message: String| Error::Config {
        file: s.source.clone(),
        message,
    };
    if let Some(d) = duration_s {
        if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
            return Err(bad(format!("--duration-s {d} must be in (0, 86400]")));
        }
        s.duration_s = d;
    }
    if !(window_s.is_finite() && window_s >= s.dt_s()) {
        return Err(bad(format!(
            "--window-s {window_s} must be at least one period"
        )));
    }
    if let Some(levels) = grid_levels {
        match &mut s.rbf {
            host_sim::scenario::RbfSpec::Grid { levels: l, .. } => *l = levels,
            host_sim::scenario::RbfSpec::Centres { .. } => {
                return Err(bad("--grid-levels needs an [rbf] grid layout".into()));
            }
        }
    }
    let nodes = match &s.rbf {
        host_sim::scenario::RbfSpec::Grid { levels, .. } => levels.len().pow(8),
        host_sim::scenario::RbfSpec::Centres { centres, .. } => centres.len(),
    };
    let precision = precision.map_or(s.precision, Precision::from);
    let law = host_sim::build_law(&s, ControllerKind::Paper, precision)?;
    let dir = out.unwrap_or_else(|| PathBuf::from("out").join(format!("{}-soak", s.name)));
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let csv_path = dir.join("soak.csv");
    let f = std::fs::File::create(&csv_path).map_err(|e| Error::io(&csv_path, e))?;
    let mut csv = std::io::BufWriter::new(f);
    let tty = std::io::stderr().is_terminal();
    let mut progress = |frac: f64| {
        if tty {
            eprint!("\r{:>5.1}%", frac * 100.0);
            let _ = std::io::stderr().flush();
        }
    };
    let window = seam::Duration::from_micros((window_s * 1e6).round() as u64);
    let r =
        host_sim::soak::run(&s, law, nodes, window, &mut csv, &mut progress).map_err(Error::Run)?;
    if tty {
        eprintln!();
    }
    csv.flush().map_err(|e| Error::io(&csv_path, e))?;
    let js = dir.join("soak.json");
    let text = serde_json::to_string_pretty(&r).map_err(|e| Error::io(&js, e.into()))?;
    std::fs::write(&js, text + "\n").map_err(|e| Error::io(&js, e))?;
    out!("{}", r.table());
    outln!("outputs in {}", dir.display());
    Ok(match r.check() {
        Ok(()) => {
            outln!("soak check passed");
            ExitCode::SUCCESS
        }
        Err(why) => {
            eprintln!("soak check FAILED:\n{why}");
            ExitCode::FAILURE
        }
    })
}

/// The live view of `drives` or `controller` (real time or lockstep: not paced).
fn live_view(
    s: &Scenario,
    what: &str,
    foxglove: Option<(String, u64)>,
) -> Result<Option<host_sim::live::LiveView>, Error> {
    let Some((addr, wait_s)) = foxglove else {
        return Ok(None);
    };
    let layout = host_sim::trace::Trace::new(host_sim::scenario::JOINTS, s.drives_per_joint(), 0);
    host_sim::live::LiveView::serve(
        &addr,
        &format!("host-sim {what} {}", s.name),
        layout.names(),
        false,
        wait_s,
    )
    .map(Some)
}

/// [`host_sim::rt::stop_on_signals`], as this shell's error.
fn stop_on_signals() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>, Error> {
    host_sim::rt::stop_on_signals()
        .map_err(|e| Error::Run(format!("installing the signal handler: {e}")))
}

/// 0 when every expected verdict holds, 1 when one does not, 130 when a signal cut the run.
fn campaign_outcome(dir: &Path, r: &host_sim::campaign::CampaignResults) -> ExitCode {
    let counts = r.counts();
    let shown: Vec<String> = counts
        .iter()
        .map(|(v, n)| format!("{n} {}", v.as_str()))
        .collect();
    outln!(
        "campaign {}: {} of {} cases (shard {}/{}): {}; outputs in {}",
        r.campaign.name,
        r.results.len(),
        r.cases,
        r.shard.0,
        r.shard.1,
        shown.join(", "),
        dir.display()
    );
    if r.interrupted {
        eprintln!("interrupted: the outputs hold the cases that ran");
        return ExitCode::from(130);
    }
    let unmet = r.unmet();
    for (k, case, v) in &unmet {
        eprintln!("expectation {k} does not hold: case {case} is {v:?}");
    }
    if unmet.is_empty() {
        if !r.campaign.expects.is_empty() {
            outln!("every expectation holds ({})", r.campaign.expects.len());
        }
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

fn campaign(
    spec: Option<PathBuf>,
    out: Option<PathBuf>,
    shard: (usize, usize),
    jobs: usize,
    plots: bool,
) -> Result<ExitCode, Error> {
    let Some(spec) = spec else {
        return Err(Error::Run("campaign needs a spec file".into()));
    };
    let c = host_sim::campaign::Campaign::load(&spec)?;
    let dir = out.unwrap_or_else(|| PathBuf::from("out").join(format!("campaign-{}", c.name)));
    host_sim::prepare_out(&dir)?;
    let stop = stop_on_signals()?;
    let mine = c.shard_cases(shard).count() as u64;
    let bar = if std::io::stderr().is_terminal() {
        indicatif::ProgressBar::new(mine)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} cases, {elapsed} (eta {eta})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let r = host_sim::campaign::run(&c, shard, jobs, &stop, &|| bar.inc(1))?;
    bar.finish_and_clear();
    host_sim::campaign::write(&dir, &r, plots)?;
    outln!(
        "{} cases in {:.1} s on {} threads",
        r.results.len(),
        started.elapsed().as_secs_f64(),
        if jobs == 0 {
            rayon::current_num_threads()
        } else {
            jobs
        }
    );
    Ok(campaign_outcome(&dir, &r))
}

fn campaign_merge(out: &Path, shards: &[PathBuf], plots: bool) -> Result<ExitCode, Error> {
    let parts = shards
        .iter()
        .map(|d| host_sim::campaign::read(d))
        .collect::<Result<Vec<_>, _>>()?;
    let r = host_sim::campaign::merge(parts)?;
    host_sim::prepare_out(out)?;
    host_sim::campaign::write(out, &r, plots)?;
    Ok(campaign_outcome(out, &r))
}

fn jitter(seconds: u64, period_us: u64, priority: i32, check: bool) -> Result<ExitCode, Error> {
    let r = host_sim::jitter::measure(seconds, period_us, priority).map_err(Error::Run)?;
    out!("{}", r.table());
    if check {
        r.check()
            .map_err(|why| Error::Run(format!("jitter check FAILED: {why}")))?;
        outln!("jitter check passed");
    }
    Ok(ExitCode::SUCCESS)
}

/// `trace.csv` as the run goes: rows through a 1 MB buffer into `trace.csv.partial`, renamed
/// when the run ends (also when a signal ends it).
struct CsvSink {
    path: PathBuf,
    csv: host_sim::trace::CsvStream,
}

/// What `run` writes and serves, from the command line.
struct RunOutputs {
    plots: bool,
    trace_every: u64,
    mcap: bool,
    foxglove: Option<String>,
    foxglove_wait_s: u64,
}

/// What `run` streams to: the CSV always, the MCAP file with `--mcap`, the live view with
/// `--foxglove`.
struct Outputs {
    csv: CsvSink,
    mcap: Option<host_sim::mcap_file::McapSink>,
    live: Option<host_sim::live::LiveView>,
}

impl host_sim::sim::RunSink for Outputs {
    fn row(&mut self, now: seam::Instant, cells: &[f64]) -> Result<(), Error> {
        self.csv
            .csv
            .row(cells)
            .map_err(|e| Error::io(&self.csv.path, e))?;
        if let Some(l) = self.live.as_mut() {
            l.row(now, cells);
        }
        match self.mcap.as_mut() {
            Some(m) => m.row(now, cells),
            None => Ok(()),
        }
    }

    fn wants_frames(&self) -> bool {
        // The exact-stuffing load counts every frame.
        true
    }

    fn frames(&mut self, now: seam::Instant, from_drives: bool, frames: &[seam::RawFrame]) {
        // Counted on the CSV writer's thread; should it have stopped, the next row says why.
        let _ = self.csv.csv.frames(frames);
        if let Some(m) = self.mcap.as_mut() {
            frames.iter().for_each(|f| m.frame(now, from_drives, f));
        }
        if let Some(l) = self.live.as_mut() {
            frames.iter().for_each(|f| l.frame(now, from_drives, f));
        }
    }

    fn health(&mut self, now: seam::Instant, joint: usize, drive: usize, h: cycle::DriveHealth) {
        if let Some(l) = self.live.as_mut() {
            l.health(now, joint, drive, h);
        }
    }
}

fn run(
    scenario: Source,
    out: Option<PathBuf>,
    controller: ControllerKind,
    precision: Option<PrecisionArg>,
    o: RunOutputs,
) -> Result<ExitCode, Error> {
    let RunOutputs {
        plots,
        trace_every,
        mcap,
        foxglove,
        foxglove_wait_s,
    } = o;
    let s = load_source(&scenario)?;
    let precision = precision.map_or(s.precision, Precision::from);
    // The name is a plain file name (the scenario checks it): out/<name> stays under out/.
    let dir = out.unwrap_or_else(|| PathBuf::from("out").join(&s.name));
    let law = host_sim::build_law(&s, controller, precision)?;
    host_sim::prepare_out(&dir)?;
    let csv_path = dir.join("trace.csv");
    let tmp = host_sim::partial(&csv_path);
    let file = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    let layout = host_sim::trace::Trace::new(host_sim::scenario::JOINTS, s.drives_per_joint(), 0);
    let sink_every = usize::try_from(trace_every).unwrap_or(usize::MAX);
    let (keep_rows, writer_keeps) = host_sim::trace::figure_rows(s.steps(), sink_every, plots);
    let csv = CsvSink {
        csv: host_sim::trace::CsvStream::spawn(
            std::io::BufWriter::with_capacity(1 << 20, file),
            &layout,
            writer_keeps,
            Some(s.steps().div_ceil(sink_every)),
        )
        .map_err(|e| Error::io(&tmp, e))?,
        path: tmp.clone(),
    };
    let mcap_path = dir.join("trace.mcap");
    let mcap_tmp = host_sim::partial(&mcap_path);
    let mcap = if mcap {
        let meta = std::collections::BTreeMap::from([
            ("scenario".to_string(), s.name.clone()),
            (
                "controller".to_string(),
                format!("{controller:?}").to_lowercase(),
            ),
            (
                "precision".to_string(),
                format!("{precision:?}").to_lowercase(),
            ),
        ]);
        Some(host_sim::mcap_file::McapSink::create(
            &mcap_tmp,
            layout.names(),
            &meta,
        )?)
    } else {
        None
    };
    let live = match &foxglove {
        None => None,
        Some(addr) => Some(host_sim::live::LiveView::serve(
            addr,
            &format!("host-sim run {}", s.name),
            layout.names(),
            true,
            foxglove_wait_s,
        )?),
    };
    let mut sink = Outputs { csv, mcap, live };
    // SIGINT and SIGTERM only set a flag; the loop ends at the end of the period it is in.
    let stop = stop_on_signals()?;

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
    let opts = host_sim::sim::RunOptions {
        sink: Some(&mut sink),
        sink_every,
        keep_rows: Some(keep_rows),
        stop: Some(&stop),
        end_on_fault: false,
    };
    let mut run = host_sim::sim::run(&s, law, controller, precision, &mut progress, opts)?;
    if shown {
        eprintln!();
    }
    let streamed = sink.csv.csv.finish().map_err(|e| Error::io(&tmp, e))?;
    run.bus.exact = Some(streamed.bits);
    if writer_keeps.is_some() {
        run.trace = streamed.kept;
    }
    std::fs::rename(&tmp, &csv_path).map_err(|e| Error::io(&csv_path, e))?;
    if let Some(l) = sink.live.take() {
        l.close();
    }
    if let Some(m) = sink.mcap {
        let (rows, frames) = m.finish()?;
        std::fs::rename(&mcap_tmp, &mcap_path).map_err(|e| Error::io(&mcap_path, e))?;
        eprintln!(
            "trace.mcap: {rows} trace rows, {frames} CAN frames ({:.1} MB)",
            std::fs::metadata(&mcap_path).map_or(0.0, |m| m.len() as f64 / 1e6)
        );
    }
    let summary = Summary::new(&s, &run);
    host_sim::write_summary_and_figures(&dir, &s, &run, &summary, plots)?;
    out!("{}", summary.table());
    outln!(
        "outputs in {} (total {:.3} s)",
        dir.display(),
        started.elapsed().as_secs_f64()
    );
    if run.interrupted {
        eprintln!(
            "interrupted after {} periods: the outputs cover them",
            summary.steps
        );
        return Ok(ExitCode::from(130));
    }
    Ok(held(&summary))
}
