//! The `host-sim run` command as a user meets it: outputs, exit codes, and scenario errors that
//! name the file and the field and write nothing.
#![allow(clippy::unwrap_used)] // test helpers: a failed set-up must stop the test

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_host-sim"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("host-sim-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const PAPER: &str = include_str!("../../scenarios/paper.toml");

fn run_with(toml: &str, name: &str) -> (std::process::Output, PathBuf, PathBuf) {
    let dir = tmp(name);
    let file = dir.join("scenario.toml");
    std::fs::write(&file, toml).unwrap();
    let out = dir.join("out");
    let o = bin()
        .args(["run"])
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .arg("--no-plots")
        .output()
        .unwrap();
    (o, file, out)
}

#[test]
fn paper_run_writes_trace_summary_and_figures() {
    let dir = tmp("paper");
    let out = dir.join("paper");
    let o = bin().args(["run", "--out"]).arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("inside"), "{stdout}");
    let csv = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("t_s,q1_rad,qd1_rad,e1_rad,xi_lo1_rad,xi_hi1_rad,tau_cmd1_nm,tau_joint1_nm,h_hat1,lambda_hat1,w_norm1,q2_rad"));
    assert!(header.ends_with("drive1_1_nm,drive1_2_nm,drive2_1_nm,drive2_2_nm"));
    assert_eq!(lines.count(), 20_000);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    for j in summary["joints"].as_array().unwrap() {
        assert_eq!(j["inside_bounds"], true);
        for key in [
            "min_margin_rad",
            "settle_time_s",
            "max_abs_e_fault_rad",
            "rms_e_rad",
            "peak_tau_nm",
        ] {
            assert!(j[key].is_number(), "{key}");
        }
    }
    assert!(summary["sim_s"].as_f64().unwrap() == 20.0 && summary["wall_s"].is_number());
    for f in host_sim::plot::FIGURES {
        let bytes = std::fs::read(out.join(f)).unwrap();
        assert!(
            bytes.starts_with(b"\x89PNG") && bytes.len() > 20_000,
            "{f}: {} bytes",
            bytes.len()
        );
    }
}

/// The baselines run; `frozen` leaves the funnel on the paper's fault, so its run exits 1 (and
/// says which joint), with its outputs written all the same; `pd` holds it and exits 0.
#[test]
fn baselines_run_from_the_command_line() {
    for (c, code) in [("frozen", 1), ("pd", 0)] {
        let dir = tmp(c);
        let o = bin()
            .args(["run", "--no-plots", "--controller", c, "--out"])
            .arg(dir.join("o"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(code), "{c}: {err}");
        if code == 1 {
            assert!(err.contains("joint 1 left its bounds"), "{err}");
        }
        assert!(dir.join("o/summary.json").exists());
    }
}

fn assert_rejected(toml: &str, name: &str, expect: &[&str]) {
    let (o, file, out) = run_with(toml, name);
    assert_eq!(o.status.code(), Some(2), "{name}: exit code");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&file.display().to_string()),
        "{name}: file not named: {err}"
    );
    for e in expect {
        assert!(err.contains(e), "{name}: expected {e:?} in {err}");
    }
    assert!(
        !Path::new(&out).exists(),
        "{name}: output written despite the error"
    );
}

#[test]
fn unknown_keys_are_rejected() {
    let t = PAPER.replace("k6 = 2.0\n", "k6 = 2.0\nk7 = 1.0\n");
    assert_rejected(&t, "unknown", &["unknown field `k7`"]);
}

#[test]
fn missing_keys_are_rejected() {
    let t = PAPER.replace("control_hz = 1000.0\n", "");
    assert_rejected(&t, "missing", &["missing field `control_hz`"]);
}

#[test]
fn invalid_values_are_rejected_with_the_field_named() {
    let cases = [
        (
            "k4",
            PAPER.replacen("k4 = 2.0", "k4 = 0.4", 1),
            "controller.joint[1].k4 = 0.4 must be > 0.5",
        ),
        (
            "rho",
            PAPER.replacen("rho_inf_hi_rad = 0.08", "rho_inf_hi_rad = 1.5", 1),
            "controller.joint[1].bounds.rho0_hi_rad = 1 must be > bounds.rho_inf_hi_rad",
        ),
        (
            "e0",
            PAPER.replace("q_rad = [0.2, 1.8]", "q_rad = [0.2, 0.5]"),
            "initial.q_rad[2]: initial error",
        ),
        (
            "drive",
            PAPER.replacen("drive = 2", "drive = 3", 1),
            "fault[1].drive = 3 must be 1 to 2",
        ),
        (
            "kind",
            PAPER.replacen("kind = \"stuck\"", "kind = \"wobbly\"", 1),
            "unknown variant `wobbly`",
        ),
        (
            "torque",
            PAPER.replacen("torque_nm = -5.0", "", 1),
            "fault[1].torque_nm is required",
        ),
        (
            "extra",
            PAPER.replace("q_rad = [0.2, 1.8]", "q_rad = [0.2, 1.8, 0.0]"),
            "initial.q_rad: 3 entries, must be 2",
        ),
        (
            "bounds",
            PAPER.replacen("kb_hi = 1.0", "kb_hi = 1.0\nkb_x = 1.0", 1),
            "unknown field `kb_x`",
        ),
        (
            "hz",
            PAPER.replace("control_hz = 1000.0", "control_hz = -1.0"),
            "run.control_hz = -1 must be > 0",
        ),
        (
            "grid",
            PAPER.replace("levels = [-1.0, 1.0]", "levels = [-1.0, 0.0, 0.5, 1.0]"),
            "rbf.levels",
        ),
    ];
    for (name, toml, msg) in cases {
        assert_rejected(&toml, name, &[msg]);
    }
}

#[test]
fn a_missing_file_is_an_error_naming_it() {
    let o = bin()
        .args([
            "run",
            "/nonexistent/scenario.toml",
            "--out",
            "/tmp/never-written",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/scenario.toml: cannot read"));
}

/// An output folder that cannot be made (its parent is a file) is an I/O error: exit code 3,
/// naming the path.
#[test]
fn an_unwritable_output_is_exit_code_3_naming_the_path() {
    let dir = tmp("unwritable");
    let file = dir.join("a-file");
    std::fs::write(&file, "").unwrap();
    let out = file.join("out");
    let o = bin()
        .args(["run", "--no-plots", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(3));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(&*out.to_string_lossy()), "{err}");
}
