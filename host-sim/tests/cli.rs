//! The `host-sim run` command as a user meets it: outputs, exit codes, and scenario errors that
//! name the file and the field and write nothing.
#![allow(clippy::unwrap_used)] // test helpers: a failed set-up must stop the test

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_host-sim"))
}

/// A test's own folder under the system's temporary one: removed when the test passes, kept
/// (for a look) when it fails.
struct TmpDir(PathBuf);

impl std::ops::Deref for TmpDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TmpDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

fn tmp(name: &str) -> TmpDir {
    let d = std::env::temp_dir().join(format!("host-sim-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    TmpDir(d)
}

const PAPER: &str = include_str!("../../scenarios/paper.toml");

fn run_with(toml: &str, name: &str) -> (std::process::Output, PathBuf, PathBuf, TmpDir) {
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
    (o, file, out, dir)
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
    assert!(header.ends_with(
        "drive1_1_nm,drive1_2_nm,drive2_1_nm,drive2_2_nm,cmd1_1_nm,cmd1_2_nm,cmd2_1_nm,cmd2_2_nm,flag1_1,flag1_2,flag2_1,flag2_2"
    ));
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
    // The exact-stuffing load of the frames sent: below the worst case, above the frames
    // without a single stuff bit (4 x 79 + 2 x 111 bits of torque and encoder frames a ms:
    // 53.8 %), and printed beside it.
    let worst = summary["bus"]["load_percent"].as_f64().unwrap();
    let exact = summary["bus"]["exact_load_percent"].as_f64().unwrap();
    assert!(
        exact > 53.8 && exact < worst,
        "exact {exact} %, worst {worst} %"
    );
    assert!(
        stdout.contains(&format!("({exact:.1} % with exact stuffing)")),
        "{stdout}"
    );
    for f in host_sim::plot::FIGURES {
        let bytes = std::fs::read(out.join(f)).unwrap();
        assert!(
            bytes.starts_with(b"\x89PNG") && bytes.len() > 20_000,
            "{f}: {} bytes",
            bytes.len()
        );
    }
    // Without figures the run keeps no rows in memory; the file and the summary are the same.
    let bare = dir.join("bare");
    let o = bin()
        .args(["run", "--no-plots", "--out"])
        .arg(&bare)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(std::fs::read(bare.join("trace.csv")).unwrap() == csv.as_bytes());
    let mut bare_summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(bare.join("summary.json")).unwrap()).unwrap();
    bare_summary["wall_s"] = summary["wall_s"].clone();
    assert_eq!(bare_summary, summary);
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
    let (o, file, out, _dir) = run_with(toml, name);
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
        (
            "probe",
            PAPER.replace("probe_nm = 0.5", "probe_nm = 0.05"),
            "isolation.probe_nm = 0.05 must be above floor_nm (0.1)",
        ),
        (
            "probe-limit",
            PAPER.replace("probe_nm = 0.5", "probe_nm = 60.0"),
            "within every drive's torque limit (50 Nm)",
        ),
        (
            "clear",
            PAPER.replace("clear_reports = 10", "clear_reports = 0"),
            "isolation.clear_reports = 0 must be >= 1",
        ),
        (
            "frac",
            PAPER.replace("departure_frac = 0.1", "departure_frac = 1.5"),
            "isolation.departure_frac = 1.5 must be > 0 and <= 1",
        ),
        (
            "isolation-key",
            PAPER.replace("transfer_ms = 50", "transfer_ms = 50\nramp_ms = 3"),
            "unknown field `ramp_ms`",
        ),
        (
            "idle-hold",
            PAPER.replace(
                "transfer_ms = 50",
                "transfer_ms = 50\nidle_hold_ms = 700000",
            ),
            "isolation.idle_hold_ms = 700000 must be <= 600000",
        ),
        (
            "estimate-bus",
            PAPER.replacen(
                "kind = \"stuck\"\nstart_s = 5.0\nend_s = 10.0\ntorque_nm = -5.0",
                "kind = \"gone\"\nstart_s = 5.0\nend_s = 10.0\nestimate = \"command\"",
                1,
            ),
            "fault[1].estimate does not apply to kind = Gone",
        ),
        (
            "check-half",
            PAPER.replace(
                "transfer_ms = 50",
                "transfer_ms = 50\n\n[joint_check]\nenabled = true\nhalf_ms = 2.0",
            ),
            "joint_check.half_ms = 2 is 2 control periods: must be 3 to 100",
        ),
        (
            "check-half-long",
            PAPER.replace(
                "transfer_ms = 50",
                "transfer_ms = 50\n\n[joint_check]\nenabled = true\nhalf_ms = 101.0",
            ),
            "joint_check.half_ms = 101 is 101 control periods: must be 3 to 100",
        ),
        (
            "check-excitation",
            PAPER.replace(
                "transfer_ms = 50",
                "transfer_ms = 50\n\n[joint_check]\nenabled = true\nexcitation_nm = 80.0",
            ),
            "joint_check.excitation_nm = 80 must be > 0 and within every drive's torque limit (50 Nm)",
        ),
        (
            "check-excitation-joint",
            PAPER.replace(
                "transfer_ms = 50",
                "transfer_ms = 50\n\n[joint_check]\nenabled = true\nexcitation_nm = [12.0, 60.0]",
            ),
            "joint_check.excitation_nm = [12, 60] on joint 2 must be > 0 and within every drive's torque limit (50 Nm)",
        ),
        (
            "check-half-joint",
            PAPER.replace(
                "transfer_ms = 50",
                "transfer_ms = 50\n\n[joint_check]\nenabled = true\nhalf_ms = [2.0, 12.0]",
            ),
            "joint_check.half_ms = [2, 12] is 2 control periods on joint 1: must be 3 to 100",
        ),
        (
            "check-excitation-list",
            PAPER.replace(
                "transfer_ms = 50",
                "transfer_ms = 50\n\n[joint_check]\nenabled = true\nexcitation_nm = [1.0, 2.0, 3.0]",
            ),
            "invalid length 3, expected a number, or a list of 2 numbers (one per joint)",
        ),
        (
            "check-confirm",
            PAPER.replace(
                "transfer_ms = 50",
                "transfer_ms = 50\n\n[joint_check]\nenabled = true\nconfirm_below_t = -1.0",
            ),
            "joint_check.confirm_below_t = -1 must be 0 to 1000",
        ),
    ];
    for (name, toml, msg) in cases {
        assert_rejected(&toml, name, &[msg]);
    }
}

/// What can run is checked before anything runs or is allocated: each of these once panicked,
/// aborted, hung, or wrote outside `out/`.
#[test]
fn values_beyond_what_can_run_are_rejected_before_any_work() {
    let run = |key: &str, v: &str| {
        let line = match key {
            "duration_s" => "duration_s = 20.0",
            "control_hz" => "control_hz = 1000.0",
            "plant_substeps" => "plant_substeps = 10",
            _ => unreachable!(),
        };
        assert!(PAPER.contains(line));
        PAPER.replace(line, &format!("{key} = {v}"))
    };
    let cases = [
        (
            "tiny",
            run("duration_s", "1e-9"),
            "run.duration_s = 1e-9 is shorter than one control period",
        ),
        (
            "zero-periods",
            run("duration_s", "0.0004"),
            "run.duration_s = 0.0004 is shorter than one control period (0.001 s",
        ),
        (
            "huge",
            run("duration_s", "1e300"),
            "run.duration_s = 1e300 must be <= 86400",
        ),
        (
            "day-plus",
            run("duration_s", "1e5"),
            "run.duration_s = 100000 must be <= 86400",
        ),
        (
            "substeps",
            run("plant_substeps", "1000000000"),
            "run.plant_substeps = 1000000000 must be 1 to 1000",
        ),
        (
            "megahertz",
            run("control_hz", "1e6"),
            "run.control_hz = 1000000 must be <= 20000",
        ),
        (
            "plant-rate",
            run("control_hz", "10000.0").replace("plant_substeps = 10", "plant_substeps = 200"),
            "2000000 Hz of plant steps must be <= 1000000",
        ),
        (
            "not-whole-us",
            run("control_hz", "3000.0"),
            "run.control_hz must give a period of a whole number of microseconds",
        ),
        (
            "dotdot",
            PAPER.replace("name = \"paper\"", "name = \"../../x\""),
            "name = \"../../x\" must be 1 to 64 of",
        ),
        (
            "absolute",
            PAPER.replace("name = \"paper\"", "name = \"/tmp/x\""),
            "name = \"/tmp/x\" must be",
        ),
        (
            "heartbeat",
            PAPER.replace("heartbeat_ms = 100", "heartbeat_ms = 100000000000000"),
            "bus.heartbeat_ms = 100000000000000 must be <= 600000 ms",
        ),
        (
            "bitrate",
            PAPER.replace("bitrate_bps = 1000000", "bitrate_bps = 8000000"),
            "bus.bitrate_bps = 8000000 must be 10000 to 1000000",
        ),
        (
            "kp-long",
            PAPER.replace("kp_nm_rad = [", "kp_nm_rad = [1.0, "),
            "baseline_pd.kp_nm_rad: 3 entries, must be 2",
        ),
    ];
    for (name, toml, msg) in cases {
        assert_rejected(&toml, name, &[msg]);
    }
}

/// A long value is not echoed whole: the message is cut, and a huge file is refused by its size
/// before it is read.
#[test]
fn long_values_are_cut_in_messages_and_huge_files_refused_unread() {
    let long = "x".repeat(200_000);
    let (o, ..) = run_with(
        &PAPER.replace("name = \"paper\"", &format!("name = \"{long}\"")),
        "longname",
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.len() < 1_000, "{} bytes of message", err.len());
    assert!(err.contains("(cut) must be 1 to 64"), "{err}");
    // A syntax error on a long line: the parser quotes the line; the message is cut.
    let (o, ..) = run_with(&format!("name = \"{long}\n{PAPER}"), "longline");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        err.len() < 1_000 && err.contains("more bytes)"),
        "{} bytes: {}",
        err.len(),
        &err[..err.len().min(400)]
    );
    let (o, ..) = run_with(&format!("{PAPER}\n# {}\n", "y".repeat(2 << 20)), "hugefile");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        err.contains("bytes; a scenario file is at most 1048576 bytes"),
        "{err}"
    );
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

/// Only the final names are left: every output went through a temporary one.
fn no_partial_files(dir: &Path) {
    for e in std::fs::read_dir(dir).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(
            !name.contains("partial"),
            "{name} left in {}",
            dir.display()
        );
    }
}

/// SIGINT ends a long run at the end of a period: the trace is whole lines, the summary says
/// `"interrupted": true` and covers exactly the periods written, and the exit code is 130.
#[test]
fn a_signal_ends_the_run_with_its_outputs_written_and_exit_130() {
    let dir = tmp("sigint");
    let file = dir.join("long.toml");
    std::fs::write(
        &file,
        PAPER.replace("duration_s = 20.0", "duration_s = 3600.0"),
    )
    .unwrap();
    let out = dir.join("out");
    let child = bin()
        .args(["run", "--no-plots", "--out"])
        .arg(&out)
        .arg(&file)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Until the run is under way (the trace file exists and has rows).
    let partial = out.join("trace.csv.partial");
    let t0 = std::time::Instant::now();
    while std::fs::metadata(&partial).map_or(true, |m| m.len() < 4 << 20) {
        assert!(t0.elapsed().as_secs() < 60, "the run did not start writing");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let kill = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{err}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["interrupted"], true);
    let steps = summary["steps"].as_u64().unwrap();
    assert!(steps > 0 && steps < 3_600_000, "{steps} periods");
    let csv = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    assert!(csv.ends_with('\n'));
    let width = csv.lines().next().unwrap().split(',').count();
    assert!(
        csv.lines().all(|l| l.split(',').count() == width),
        "a cut line"
    );
    assert_eq!(csv.lines().count() as u64, steps + 1);
    no_partial_files(&out);
}

/// `--trace-every N` writes every N-th period; the summary still sees them all.
#[test]
fn trace_every_decimates_the_file_not_the_summary() {
    let dir = tmp("every");
    let o = bin()
        .args(["run", "--no-plots", "--trace-every", "10", "--out"])
        .arg(dir.join("o"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(dir.join("o/trace.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2_000);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("o/summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["steps"], 20_000);
    assert_eq!(summary["interrupted"], false);
    no_partial_files(&dir.join("o"));
    let o = bin()
        .args(["run", "--no-plots", "--trace-every", "0", "--out"])
        .arg(dir.join("z"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "--trace-every 0 is refused");
}

/// An unwritable output is found before the simulation: a 24-hour scenario exits 3 at once.
#[test]
fn an_unwritable_output_is_found_before_any_simulation() {
    let dir = tmp("unwritable-early");
    let file = dir.join("day.toml");
    std::fs::write(
        &file,
        PAPER.replace("duration_s = 20.0", "duration_s = 86400.0"),
    )
    .unwrap();
    std::fs::write(dir.join("a-file"), "").unwrap();
    let t0 = std::time::Instant::now();
    let o = bin()
        .args(["run", "--no-plots", "--out"])
        .arg(dir.join("a-file/out"))
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(3));
    // The simulation alone would take minutes.
    assert!(t0.elapsed().as_secs() < 20, "{:?}", t0.elapsed());
}

/// A campaign runs its cases, judges them against its expectations (exit 0 when they hold,
/// 1 when one does not), and two shards merged give the whole campaign's results.
#[test]
fn a_campaign_judges_its_cases_and_its_shards_merge_to_the_same_results() {
    let dir = tmp("campaign");
    std::fs::write(
        dir.join("paper.toml"),
        PAPER.replace("duration_s = 20.0", "duration_s = 8.0"),
    )
    .unwrap();
    let spec = |verdict_at_0: &str| {
        format!(
            "name = \"small\"\nbase = \"paper.toml\"\n\
             [[axis]]\nkey = \"fault.1.torque_nm\"\nvalues = [-45.0, 0.0]\n\
             [[axis]]\nkey = \"fault.1.drive\"\nvalues = [1, 2]\n\
             [[expect]]\nwhere = {{ \"fault.1.torque_nm\" = [0.0] }}\nverdict = \"{verdict_at_0}\"\n\
             [[expect]]\nwhere = {{ \"fault.1.torque_nm\" = [-45.0] }}\nverdict = \"failed\"\n"
        )
    };
    std::fs::write(dir.join("ok.toml"), spec("held")).unwrap();
    std::fs::write(dir.join("wrong.toml"), spec("failed")).unwrap();
    let campaign = |args: &[&str]| bin().arg("campaign").args(args).output().unwrap();
    let p = |name: &str| dir.join(name).display().to_string();
    let o = campaign(&[&p("ok.toml"), "--out", &p("all")]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        out.contains("2 held, 2 failed") && out.contains("every expectation holds (2)"),
        "{out}"
    );
    for f in [
        "results.csv",
        "results.json",
        "results.md",
        "heatmap_joint1.png",
    ] {
        assert!(dir.join("all").join(f).exists(), "{f}");
    }
    let o = campaign(&[&p("wrong.toml"), "--no-plots", "--out", &p("wrong")]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("expectation 1 does not hold: case 2 is Held"),
        "{err}"
    );
    for k in ["1/2", "2/2"] {
        let o = campaign(&[
            &p("ok.toml"),
            "--no-plots",
            "--shard",
            k,
            "--out",
            &p(&k.replace('/', "-")),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let o = campaign(&[
        "merge",
        "--no-plots",
        "--out",
        &p("merged"),
        &p("1-2"),
        &p("2-2"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let read = |d: &str| std::fs::read_to_string(dir.join(d).join("results.csv")).unwrap();
    assert_eq!(read("all"), read("merged"));
    // One shard alone is not the campaign.
    let o = campaign(&["merge", "--out", &p("half"), &p("1-2")]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("is in no shard"));
    // A key the scenario does not have is the spec's error, named.
    std::fs::write(
        dir.join("typo.toml"),
        spec("held").replace("fault.1.drive", "fault.1.drvie"),
    )
    .unwrap();
    let o = campaign(&[&p("typo.toml"), "--out", &p("typo")]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("unknown field `drvie`"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `run --foxglove` serves Foxglove's WebSocket protocol: a client that asks for the subprotocol
/// gets serverInfo and the channels, subscribes, and receives the run as it goes (at real time)
/// as MessageData frames; the server closes when the run ends.
#[test]
fn the_live_view_serves_a_foxglove_client_the_run_as_it_goes() {
    use std::io::BufRead;
    use tungstenite::Message;
    use tungstenite::client::IntoClientRequest;
    let dir = tmp("live");
    let file = dir.join("short.toml");
    std::fs::write(
        &file,
        PAPER.replace("duration_s = 20.0", "duration_s = 1.0"),
    )
    .unwrap();
    let mut child = bin()
        .args([
            "run",
            "--no-plots",
            "--foxglove",
            "127.0.0.1:0",
            "--foxglove-wait-s",
            "60",
            "--out",
        ])
        .arg(dir.join("o"))
        .arg(&file)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    while !line.starts_with("foxglove: ws://") {
        line.clear();
        assert!(err.read_line(&mut line).unwrap() > 0, "no address printed");
    }
    let url = line.split_whitespace().nth(1).unwrap().to_string();
    let mut req = url.into_client_request().unwrap();
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.websocket.v1".parse().unwrap(),
    );
    let (mut ws, resp) = tungstenite::connect(req).unwrap();
    assert_eq!(
        resp.headers()["Sec-WebSocket-Protocol"],
        "foxglove.websocket.v1"
    );
    let mut text = || -> serde_json::Value {
        match ws.read().unwrap() {
            Message::Text(t) => serde_json::from_str(t.as_str()).unwrap(),
            other => panic!("expected text, got {other:?}"),
        }
    };
    let info = text();
    assert_eq!(info["op"], "serverInfo");
    let adv = text();
    assert_eq!(adv["op"], "advertise");
    let topics: Vec<&str> = adv["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["topic"].as_str().unwrap())
        .collect();
    assert_eq!(topics, ["/trace", "/can", "/health", "/cycle"]);
    for c in adv["channels"].as_array().unwrap() {
        assert_eq!(
            (c["encoding"].as_str(), c["schemaEncoding"].as_str()),
            (Some("json"), Some("jsonschema"))
        );
        serde_json::from_str::<serde_json::Value>(c["schema"].as_str().unwrap()).unwrap();
    }
    let sub = serde_json::json!({"op": "subscribe", "subscriptions": [
        {"id": 10, "channelId": 1}, {"id": 11, "channelId": 2}, {"id": 12, "channelId": 3}]});
    ws.send(Message::text(sub.to_string())).unwrap();
    let t0 = std::time::Instant::now();
    let (mut counts, mut last_ts) = ([0usize; 3], 0u64);
    let mut health = Vec::new();
    loop {
        match ws.read() {
            Ok(Message::Binary(b)) => {
                assert_eq!(b[0], 1, "MessageData");
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
                let ts = u64::from_le_bytes(b[5..13].try_into().unwrap());
                let m: serde_json::Value = serde_json::from_slice(&b[13..]).unwrap();
                match sub {
                    10 => {
                        assert!(ts >= last_ts, "trace times go back");
                        last_ts = ts;
                        for k in [
                            "e1_rad",
                            "xi_lo1_rad",
                            "xi_hi1_rad",
                            "tau_cmd2_nm",
                            "drive1_2_nm",
                            "lambda_hat2",
                        ] {
                            assert!(m[k].is_number() || m[k].is_null(), "{k} in {m}");
                        }
                        counts[0] += 1;
                    }
                    11 => {
                        assert!(m["id"].is_u64() && m["data"].is_array());
                        counts[1] += 1;
                    }
                    12 => {
                        health.push(m["health"].as_str().unwrap().to_string());
                        counts[2] += 1;
                    }
                    other => panic!("subscription {other}"),
                }
            }
            Ok(Message::Close(_)) | Err(_) => break,
            Ok(_) => {}
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    assert!(child.wait().unwrap().success());
    // 1 s of physics at 1 kHz, at real time; every period 4 torque commands and the reports.
    assert_eq!(counts[0], 1000, "{counts:?}");
    assert!(counts[1] >= 5000, "{counts:?}");
    assert!(
        health.iter().filter(|h| *h == "Ok").count() >= 4,
        "{health:?}"
    );
    assert!(wall > 0.9, "paced at real time: {wall} s");
}

/// `odrive-setup` prints a block per drive for the scenario, and refuses (exit 2, naming the
/// field) an encoder rate an ODrive cannot be set to.
#[test]
fn odrive_setup_prints_a_block_per_drive_and_refuses_what_an_odrive_cannot_take() {
    let o = bin().args(["odrive-setup"]).output().unwrap();
    assert_eq!(o.status.code(), Some(0));
    let text = String::from_utf8(o.stdout).unwrap();
    assert_eq!(text.matches("odrv.save_configuration()").count(), 4);
    assert!(text.contains("odrv.axis0.config.can.node_id = 4\n"));
    let dir = tmp("odrive-setup");
    let file = dir.join("s.toml");
    std::fs::write(
        &file,
        PAPER.replace("encoder_hz = 500.0", "encoder_hz = 400.0"),
    )
    .unwrap();
    let o = bin().args(["odrive-setup"]).arg(&file).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bus.encoder_hz = 400") && err.contains("whole number of ms"),
        "{err}"
    );
}

/// A scenario whose frames no real bus could carry says so (the emulated bus has no
/// arbitration): the paper's at 2 kHz with one report per joint per period is 130 % worst case.
#[test]
fn a_bus_over_capacity_is_said() {
    let toml = PAPER
        .replace("duration_s = 20.0", "duration_s = 0.5")
        .replace("control_hz = 1000.0", "control_hz = 2000.0")
        .replace("plant_substeps = 10 ", "plant_substeps = 5 ")
        .replace("encoder_hz = 500.0", "encoder_hz = 1000.0")
        .replace("encoder_max_age_ms = 3.0", "encoder_max_age_ms = 1.5");
    let (o, _, _, _dir) = run_with(&toml, "overload");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("bus: OVER CAPACITY"), "{text}");
    let (o, _, _, _dir) = run_with(
        &PAPER.replace("duration_s = 20.0", "duration_s = 0.5"),
        "load",
    );
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("% worst-case load")
            && !text.contains("OVER CAPACITY")
            && !text.contains("above 70"),
        "{text}"
    );
}

/// The loop delay each scenario survives, as the README states it: every frame held `delay_us`
/// in both directions (`delay_rate` 0.999: a frame in a thousand goes through at once).
fn inside_with_delay(toml: &str, delay_us: u32, name: &str) -> (bool, bool) {
    let delayed = toml
        .replace("delay_rate = 0.0 ", "delay_rate = 0.999 ")
        .replace("delay_us = 0\n", &format!("delay_us = {delay_us}\n"));
    assert_ne!(delayed, toml, "{name}: the [bus] delay keys moved");
    let (_, _, out, _dir) = run_with(&delayed, name);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let inside = |j: usize| summary["joints"][j]["inside_bounds"] == true;
    (inside(0), inside(1))
}

/// The VM's ODrive peer stage runs `scenarios/peer.toml` through a loop 20-40 ms late: held
/// 35 ms each way it stays inside its bounds, 45 ms leaves them (so the margin is real). The
/// paper's own scenario does not survive 4 ms.
#[test]
fn the_peer_scenario_survives_the_vms_delay_and_the_paper_scenario_does_not() {
    const PEER: &str = include_str!("../../scenarios/peer.toml");
    assert_eq!(inside_with_delay(PEER, 35_000, "peer35"), (true, true));
    assert_ne!(inside_with_delay(PEER, 45_000, "peer45"), (true, true));
    assert_eq!(inside_with_delay(PAPER, 3_000, "paper3"), (true, true));
    assert_ne!(inside_with_delay(PAPER, 4_000, "paper4"), (true, true));
}

/// `--isolation on|off` overrides the scenario's `[isolation] reallocate`, and the table and
/// summary say which ran; the paper scenario's own is off (the paper's compensation alone).
#[test]
fn the_isolation_switch_is_said_in_the_table_and_the_summary() {
    let dir = tmp("isolation");
    for (arg, on) in [(None, false), (Some("on"), true), (Some("off"), false)] {
        let out = dir.join(arg.unwrap_or("default"));
        let mut c = bin();
        c.args(["run", "--no-plots", "--out"]).arg(&out);
        if let Some(a) = arg {
            c.args(["--isolation", a]);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{o:?}");
        let table = String::from_utf8(o.stdout).unwrap();
        let said = if on {
            "re-allocation: on"
        } else {
            "re-allocation: off"
        };
        assert!(table.contains(said), "{table}");
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(s["reallocate"], on);
        // The same drives named either way.
        assert_eq!(s["isolation_events"].as_array().unwrap().len(), 4, "{s}");
    }
    let o = bin()
        .args(["run", "--isolation", "maybe"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

/// `--joint-check on` checks `[joint_check]` as the file's own `enabled = true` would: at the
/// peer scenario's 50 Hz the default 6 ms halves are no halves, and the run is refused.
#[test]
fn the_joint_check_switched_on_is_checked_like_the_file() {
    const PEER: &str = include_str!("../../scenarios/peer.toml");
    let dir = tmp("check-on");
    let file = dir.join("peer.toml");
    std::fs::write(&file, PEER).unwrap();
    let out = dir.join("out");
    let o = bin()
        .args(["run", "--joint-check", "on", "--no-plots", "--out"])
        .arg(&out)
        .arg(&file)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("joint_check.half_ms = 6 is 0 control periods"),
        "{err}"
    );
    assert!(!out.exists());
    // Off (the file's own setting) the same scenario runs.
    let o = bin()
        .args(["run", "--no-plots", "--out"])
        .arg(&out)
        .arg(&file)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}
