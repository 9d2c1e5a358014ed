//! `host-sim`: runs the controller against the simulated arm with redundant drives.
//!
//! `host-sim run [SCENARIO.toml] --out DIR` is the main job; see the README.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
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
        } => run(scenario, out, controller, precision, no_plots),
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
    print!("{}", summary.table());
    println!(
        "outputs in {} (total {:.3} s)",
        dir.display(),
        started.elapsed().as_secs_f64()
    );
    ExitCode::SUCCESS
}
