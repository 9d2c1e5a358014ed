//! The firmware's configuration, written as Rust source from a validated scenario: the firmware's
//! build script reads the scenario file named by `FIRMWARE_SCENARIO`, parses it with
//! [`crate::Scenario::from_toml_str`] (the validation `host-sim` uses), checks what the MCU build
//! can hold, and includes what this module writes. Constants only, so everything lands in flash.
//!
//! Controller values are written as `f64` and cast to `f32` on the chip at start-up by
//! `ctrl::Config::cast`, the same rounding the host's `f32` runs use; the emulated arm of the
//! QEMU board (its parameters, state, drive limits and drive faults) is written directly in `f32`,
//! as `f64 as f32` rounds it.

use std::fmt::Write;

use drive_emu::CanFault;
use manipulator::FaultKind;

use crate::{FaultAction, JOINTS, RbfSpec, Scenario};

/// The most RBF nodes the firmware holds: two joints' weights and S(Z) must fit the 64 KiB RAM
/// budget beside the stack (256 nodes: 3 KiB).
pub const MAX_FIRMWARE_NODES: usize = 256;

/// `x` as an `f64` literal (`{:?}` round-trips and always has a point or an exponent).
fn f(x: f64) -> String {
    format!("{x:?}")
}

/// `x` rounded to `f32`, as an `f32` literal.
fn f32l(x: f64) -> String {
    format!("{:?}", x as f32)
}

fn opt(x: Option<f64>) -> String {
    x.map_or("None".into(), |v| format!("Some({})", f(v)))
}

fn pair(x: Option<(f64, f64)>) -> String {
    x.map_or("None".into(), |(a, b)| {
        format!("Some(({}, {}))", f(a), f(b))
    })
}

fn array<T>(xs: &[T], item: impl Fn(&T) -> String) -> String {
    let items: Vec<String> = xs.iter().map(item).collect();
    format!("[{}]", items.join(", "))
}

/// The Rust source of the firmware's configuration for scenario `s`.
///
/// # Errors
/// What the firmware cannot hold, naming the field: an RBF layout other than a grid of at most
/// [`MAX_FIRMWARE_NODES`] nodes.
pub fn rust_config(s: &Scenario) -> Result<String, String> {
    let RbfSpec::Grid { levels, width } = &s.rbf else {
        return Err(
            "rbf.layout: the firmware is built for the grid layout only (its fused NN pass); \"centres\" runs on the host"
                .into(),
        );
    };
    let nodes = levels.len().pow(4 * JOINTS as u32);
    if nodes > MAX_FIRMWARE_NODES {
        return Err(format!(
            "rbf.levels: {} levels make {nodes} nodes; the firmware holds at most {MAX_FIRMWARE_NODES} (RAM budget 64 KiB)",
            levels.len()
        ));
    }
    let m = s.drives_per_joint();
    let c = &s.controller;
    let b = &s.bus;
    let period_us = (s.dt_s() * 1e6).round() as u64;
    let mut o = String::new();
    let w = &mut o;
    let _ = writeln!(
        w,
        "// Written by the firmware's build script from {:?} (scenario {:?}); do not edit.",
        s.source, s.name
    );
    let _ = writeln!(w, "/// The scenario this firmware was built from.");
    let _ = writeln!(w, "pub const SCENARIO: &str = {:?};", s.name);
    let _ = writeln!(w, "/// The file it came from.");
    let _ = writeln!(w, "pub const SOURCE: &str = {:?};", s.source);
    let _ = writeln!(w, "/// Drives per joint.");
    let _ = writeln!(w, "pub const M: usize = {m};");
    let _ = writeln!(
        w,
        "/// RBF nodes (a grid of {} levels on 8 inputs).",
        levels.len()
    );
    let _ = writeln!(w, "pub const N: usize = {nodes};");
    let _ = writeln!(w, "/// Control period, us.");
    let _ = writeln!(w, "pub const PERIOD_US: u64 = {period_us};");
    let joints = array(&c.joints, |j| {
        let bo = &j.bounds;
        format!(
            "ctrl::JointConfig {{ k1: {}, k2: {}, k3: {}, ka: {}, k4: {}, k5: {}, k6: {}, epsilon: {}, c: {}, h_gain: {}, nn_gain: {}, sigma_mod: {}, lambda_hat0: {}, h_hat0: {}, bounds: ctrl::BoundParams {{ rho0_lo_rad: {}, rho_inf_lo_rad: {}, kb_lo: {}, rho0_hi_rad: {}, rho_inf_hi_rad: {}, kb_hi: {} }} }}",
            f(j.k1),
            f(j.k2),
            f(j.k3),
            f(j.ka),
            f(j.k4),
            f(j.k5),
            f(j.k6),
            f(j.epsilon),
            f(j.c),
            f(j.h_gain),
            f(j.nn_gain),
            f(j.sigma_mod),
            f(j.lambda_hat0),
            f(j.h_hat0),
            f(bo.rho0_lo_rad),
            f(bo.rho_inf_lo_rad),
            f(bo.kb_lo),
            f(bo.rho0_hi_rad),
            f(bo.rho_inf_hi_rad),
            f(bo.kb_hi)
        )
    });
    let _ = writeln!(
        w,
        "/// The controller's configuration (cast to f32 at start-up).\npub const CONTROLLER: ctrl::Config<f64, 2> = ctrl::Config {{ dt_s: {}, k3_form: ctrl::K3Form::{:?}, joints: {joints}, boundary_layer_beta: {}, alpha_dot_e_floor_rad: {}, lambda_step_frac: {}, robust_layer_beta: {}, lambda_range: {}, h_hat_range_nm: {}, leakage_per_s: {}, dead_zone_rad_s: {}, anti_windup: {} }};",
        f(c.dt_s),
        c.k3_form,
        opt(c.boundary_layer_beta),
        f(c.alpha_dot_e_floor_rad),
        opt(c.lambda_step_frac),
        opt(c.robust_layer_beta),
        pair(c.lambda_range),
        pair(c.h_hat_range_nm),
        opt(c.leakage_per_s),
        opt(c.dead_zone_rad_s),
        c.anti_windup
    );
    let _ = writeln!(
        w,
        "/// Grid levels per input and the Gaussian width of the RBF basis.\npub const RBF_LEVELS: [f64; {}] = {};\npub const RBF_WIDTH: f64 = {};",
        levels.len(),
        array(levels, |x| f(*x)),
        f(*width)
    );
    let sins = array(&s.reference.joints, |r| {
        format!(
            "ctrl::Sinusoid {{ amplitude_rad: {}, omega_rad_s: {}, phase_rad: {}, offset_rad: {} }}",
            f(r.amplitude_rad),
            f(r.omega_rad_s),
            f(r.phase_rad),
            f(r.offset_rad)
        )
    });
    let _ = writeln!(
        w,
        "/// The reference q_d(t).\npub const REFERENCE: ctrl::Reference<2> = ctrl::Reference {{ joints: {sins} }};"
    );
    let _ = writeln!(
        w,
        "/// Node id of drive j of joint i.\npub const NODES: [[u8; M]; 2] = {};",
        array(&b.node_ids, |r| array(r, |n| n.to_string()))
    );
    let _ = writeln!(
        w,
        "/// Torque limit of drive j of joint i, Nm: the drives' own, and the cycle's envelope.\npub const DRIVE_LIMITS_NM: [[f32; M]; 2] = {};",
        array(&s.drive_limits_nm, |r| array(r, |x| f32l(*x)))
    );
    let fb = &s.feedback;
    let feedback = array(&[0usize, 1], |i| {
        format!(
            "cycle::FeedbackLimits {{ pos_min_rad: {}, pos_max_rad: {}, max_speed_rad_s: {}, max_jump_rad: {} }}",
            f32l(fb.position_range_rad[*i][0]),
            f32l(fb.position_range_rad[*i][1]),
            f32l(fb.max_speed_rad_s[*i]),
            f32l(fb.max_jump_rad[*i])
        )
    });
    let _ = writeln!(
        w,
        "/// What each joint's encoders can plausibly report.\npub const FEEDBACK: [cycle::FeedbackLimits; 2] = {feedback};"
    );
    let _ = writeln!(
        w,
        "/// Lost feedback and drives that come back.\npub const FEEDBACK_HOLD_US: u64 = {};\npub const ENCODER_LATENCY_US: u64 = {};\npub const RECOVERY: cycle::Recovery = cycle::Recovery {{ max_attempts: {}, settle: seam::Duration::from_millis({}) }};",
        (b.feedback_hold_ms.unwrap_or(b.encoder_max_age_ms) * 1e3).round() as u64,
        b.encoder_latency_us,
        b.recovery_attempts,
        b.recovery_settle_ms
    );
    let fu = &s.funnel;
    let _ = writeln!(
        w,
        "/// What the cycle does when an error leaves its bounds.\npub const FUNNEL: cycle::FunnelPolicy<2> = cycle::FunnelPolicy {{ on_outside: cycle::OnOutside::{:?}, hold: seam::Duration::from_millis({}), hold_kp_nm_rad: {}, hold_kd_nm_s_rad: {} }};",
        fu.on_outside,
        fu.hold_ms,
        array(&fu.hold_kp_nm_rad, |x| f32l(*x)),
        array(&fu.hold_kd_nm_s_rad, |x| f32l(*x))
    );
    let iso = &s.isolation;
    let _ = writeln!(
        w,
        "/// Which drive failed, and re-allocation.\npub const ISOLATION: cycle::IsolationConfig = cycle::IsolationConfig {{ departure_nm: {}, departure_frac: {}, floor_nm: {}, persistence: {}, clear_reports: {}, reallocate: {}, probe_nm: {}, transfer: seam::Duration::from_millis({}), idle_hold: {} }};",
        f32l(iso.departure_nm),
        f32l(iso.departure_frac),
        f32l(iso.floor_nm),
        iso.persistence,
        iso.clear_reports,
        iso.reallocate,
        f32l(iso.probe_nm),
        iso.transfer_ms,
        iso.idle_hold_ms.map_or("None".into(), |h| format!(
            "Some(seam::Duration::from_millis({h}))"
        ))
    );
    let jc = &s.joint_check;
    let p = jc.periods_of(s.dt_s());
    let _ = writeln!(
        w,
        "/// Which drive failed when its reports hide it.\npub const JOINT_CHECK: cycle::JointCheckConfig<{}> = cycle::JointCheckConfig {{ enabled: {}, period_s: {}, trigger_factor: {}, trigger_floor_rad: {}, bucket_periods: {}, excitation_nm: {}, half_periods: {:?}, lag_periods: {}, t_crit: {}, confirm_below_t: {}, min_response_rad_s2: {}, holdoff_periods: {}, retest_periods: {}, clear_tests: {}, self_test_periods: {} }};",
        crate::JOINTS,
        jc.enabled,
        f32l(s.dt_s()),
        f32l(jc.trigger_factor),
        f32l(jc.trigger_floor_rad),
        p.bucket,
        array(&jc.excitation_nm.0, |x| f32l(*x)),
        p.half,
        p.lag,
        f32l(jc.t_crit),
        f32l(jc.confirm_below_t),
        f32l(jc.min_response_rad_s2),
        p.holdoff,
        p.retest,
        jc.clear_tests,
        p.self_test
    );
    let _ = writeln!(
        w,
        "/// The cycle's timing.\npub const ENCODER_MAX_AGE_US: u64 = {};\npub const HEARTBEAT_TIMEOUT_MS: u64 = {};\npub const STARTUP_TIMEOUT_MS: u64 = {};\npub const MAX_LATENESS_US: u64 = {};\npub const HEARTBEAT_MS: u64 = {};",
        (b.encoder_max_age_ms * 1e3).round() as u64,
        b.heartbeat_timeout_ms,
        b.startup_timeout_ms,
        b.max_lateness_us,
        b.heartbeat_ms
    );

    // The emulated world of the QEMU board, in a module only that board compiles (the STM32
    // build links no arm model).
    let _ = writeln!(
        w,
        "/// The emulated drives and arm (the QEMU board runs them on the chip).\n#[cfg(feature = \"qemu\")]\npub mod world {{"
    );
    let _ = writeln!(w, "/// Periods of physics to run.");
    let _ = writeln!(w, "pub const PERIODS: u32 = {};", s.steps());
    let _ = writeln!(
        w,
        "/// The initial error e(0) the controller is checked against.\npub const E0_RAD: [f64; 2] = {};",
        array(&s.e0_rad(), |x| f(*x))
    );
    let a = &s.arm;
    let _ = writeln!(
        w,
        "/// The simulated arm (QEMU board).\npub const ARM: manipulator::TwoLinkArm<f32> = manipulator::TwoLinkArm {{ m1_kg: {}, m2_kg: {}, l1_m: {}, l2_m: {}, lc1_m: {}, lc2_m: {}, j1_kgm2: {}, j2_kgm2: {}, g_m_s2: {}, d11_coupling: {} }};",
        f32l(a.m1_kg),
        f32l(a.m2_kg),
        f32l(a.l1_m),
        f32l(a.l2_m),
        f32l(a.lc1_m),
        f32l(a.lc2_m),
        f32l(a.j1_kgm2),
        f32l(a.j2_kgm2),
        f32l(a.g_m_s2),
        f32l(a.d11_coupling)
    );
    let _ = writeln!(
        w,
        "/// Initial state and RK4 substeps per period (QEMU board).\npub const Q0_RAD: [f32; 2] = {};\npub const Q_DOT0_RAD_S: [f32; 2] = {};\npub const SUBSTEPS: u32 = {};",
        array(&s.q0_rad, |x| f32l(*x)),
        array(&s.q_dot0_rad_s, |x| f32l(*x)),
        s.plant_substeps,
    );
    let window = |start: f64, end: Option<f64>| {
        format!(
            "start_s: {}, end_s: {}",
            f32l(start),
            end.map_or("None".into(), |e| format!("Some({})", f32l(e)))
        )
    };
    let mut drive_faults = Vec::new();
    let mut can_faults = Vec::new();
    for fs in &s.faults {
        match fs.action {
            FaultAction::Drive(k) => {
                let kind = match k {
                    FaultKind::Stuck { torque_nm } => {
                        format!(
                            "manipulator::FaultKind::Stuck {{ torque_nm: {} }}",
                            f32l(torque_nm)
                        )
                    }
                    FaultKind::LossOfEffectiveness { effectiveness } => format!(
                        "manipulator::FaultKind::LossOfEffectiveness {{ effectiveness: {} }}",
                        f32l(effectiveness)
                    ),
                    FaultKind::StuckAtLast => "manipulator::FaultKind::StuckAtLast".into(),
                    FaultKind::Idle => "manipulator::FaultKind::Idle".into(),
                };
                drive_faults.push(format!(
                    "({}, {}, manipulator::FaultWindow {{ kind: {kind}, {} }})",
                    fs.joint,
                    fs.drive,
                    window(fs.start_s, fs.end_s)
                ));
            }
            FaultAction::Bus(_) => {}
        }
        if let Some(cw) = fs.can_window() {
            let fault = match cw.fault {
                CanFault::Reported { error_bits } => {
                    format!("drive_emu::CanFault::Reported {{ error_bits: {error_bits} }}")
                }
                CanFault::Gone => "drive_emu::CanFault::Gone".into(),
                CanFault::HidesTorque => "drive_emu::CanFault::HidesTorque".into(),
            };
            can_faults.push(format!(
                "({}, {}, drive_emu::CanFaultWindow {{ fault: {fault}, start_s: {}, end_s: {} }})",
                fs.joint,
                fs.drive,
                f(fs.start_s),
                opt(fs.end_s)
            ));
        }
    }
    let _ = writeln!(
        w,
        "/// Physical drive faults: (joint, drive, window), 0-based (QEMU board).\npub const DRIVE_FAULTS: &[(usize, usize, manipulator::FaultWindow<f32>)] = &[{}];",
        drive_faults.join(", ")
    );
    let _ = writeln!(
        w,
        "/// Bus-visible drive faults (QEMU board).\npub const CAN_FAULTS: &[(usize, usize, drive_emu::CanFaultWindow)] = &[{}];",
        can_faults.join(", ")
    );
    let encoder_us = (1e6 / b.encoder_hz).round() as u64;
    let _ = writeln!(
        w,
        "/// The emulated drives' timing and the bus faults (QEMU board).\npub const ENCODER_PERIOD_US: u64 = {encoder_us};\npub const TORQUES_MS: u64 = {};\npub const ERROR_MS: u64 = {};\npub const TELEMETRY_MS: [u64; 4] = {:?};\npub const WATCHDOG_MS: u64 = {};\npub const DROP_RATE: f64 = {};\npub const DELAY_RATE: f64 = {};\npub const DELAY_US: u64 = {};\npub const SEED: u64 = {};",
        b.torques_ms,
        b.error_ms,
        b.telemetry_ms().map(|(_, ms)| ms),
        b.watchdog_ms,
        f(b.drop_rate),
        f(b.delay_rate),
        b.delay_us,
        b.seed
    );
    let se = &s.sensing;
    let _ = writeln!(
        w,
        "/// What the emulated drives report and how their torque follows (QEMU board).\npub const SENSING: drive_emu::Sensing = drive_emu::Sensing {{ counts_per_turn: {}, position_noise_rad: {}, velocity_noise_rad_s: {}, latency_periods: {}, torque_bandwidth_hz: {}, seed: {} }};",
        se.counts_per_turn
            .map_or("None".into(), |c| format!("Some({c})")),
        f(se.position_noise_rad),
        f(se.velocity_noise_rad_s),
        se.latency_periods,
        opt(se.torque_bandwidth_hz),
        se.seed
    );
    let _ = writeln!(w, "}}");
    Ok(o)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_scenario_writes_the_paper_constants() {
        let src = rust_config(&Scenario::paper()).unwrap();
        for want in [
            "pub const M: usize = 2;",
            "pub const N: usize = 256;",
            "pub const PERIODS: u32 = 20000;",
            "k3_form: ctrl::K3Form::Corrected",
            "nn_gain: 0.16",
            "boundary_layer_beta: Some(80.0)",
            "pub const NODES: [[u8; M]; 2] = [[1, 2], [3, 4]];",
            "Stuck { torque_nm: -5.0 }",
            "start_s: 5.0, end_s: Some(10.0)",
            "pub const RBF_LEVELS: [f64; 2] = [-1.0, 1.0];",
        ] {
            assert!(src.contains(want), "missing {want:?} in\n{src}");
        }
    }

    /// The joint check's per-joint excitation and halves reach the MCU's constant, one a joint,
    /// from either form of the file.
    #[test]
    fn the_joint_checks_excitation_is_written_per_joint() {
        let check =
            "\n[joint_check]\nenabled = true\nexcitation_nm = [12.0, 2.0]\nhalf_ms = 12.0\n";
        let text = crate::PAPER_TOML.replace("\n[isolation]\n", &format!("{check}\n[isolation]\n"));
        assert_ne!(
            text,
            crate::PAPER_TOML,
            "the paper scenario has an [isolation] table"
        );
        let s = Scenario::from_toml_str(&text, "test").unwrap();
        assert_eq!(s.joint_check.excitation_nm.0, [12.0, 2.0]);
        assert_eq!(s.joint_check.half_ms.0, [12.0, 12.0]);
        let src = rust_config(&s).unwrap();
        for want in [
            "cycle::JointCheckConfig<2> = cycle::JointCheckConfig { enabled: true,",
            "excitation_nm: [12.0, 2.0], half_periods: [12, 12],",
        ] {
            assert!(src.contains(want), "missing {want:?} in\n{src}");
        }
    }

    #[test]
    fn what_the_mcu_cannot_hold_is_refused_naming_the_field() {
        let mut s = Scenario::paper();
        s.rbf = RbfSpec::Grid {
            levels: vec![-1.0, 0.0, 1.0],
            width: 2.0,
        };
        let e = rust_config(&s).unwrap_err();
        assert!(e.starts_with("rbf.levels: 3 levels make 6561 nodes"), "{e}");
        s.rbf = RbfSpec::Centres {
            centres: vec![[0.0; 8]],
            widths: vec![1.0],
        };
        assert!(rust_config(&s).unwrap_err().starts_with("rbf.layout"));
    }
}
