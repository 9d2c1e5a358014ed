//! The scenario file's layout and its one validation. Tables that are configuration types of the
//! crates deserialise onto those types directly (`[initial]` is a `manipulator::PlantState`,
//! `[[reference]]` a `ctrl::Reference`, `[controller]` a `ctrl::Config`, `[plant]` a
//! `manipulator::TwoLinkArm`, `[bus]` this crate's [`BusSpec`], `[rbf]` its [`RbfSpec`]), and
//! their values are checked by those types' own constructors and `validate` methods; only what
//! belongs to the run itself (duration, rates, the initial state, the shape of the drive lists,
//! fault indices, the `[bus]` table) is checked here. Every message names the field as it is
//! spelled in the file.

use ctrl::{CentresBasis, Config, GridBasis, Reference};
use drive_emu::{CanFault, CanFaultWindow, Sensing};
use manipulator::{Drive, FaultKind, FaultWindow, PlantError, PlantState, TwoLinkArm};
use serde::Deserialize;

use crate::{
    BusSpec, FaultAction, FaultSpec, FeedbackSpec, FunnelSpec, IsolationSpec, JOINTS,
    JointCheckSpec, MAX_CENTRES, MAX_DRIVES, PdGains, PerJoint, Precision, RbfSpec, Scenario,
    config_error_message, limits,
};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct File {
    name: String,
    run: Run,
    initial: PlantState<f64, JOINTS>,
    reference: Reference<JOINTS>,
    controller: Config<f64, JOINTS>,
    rbf: RbfSpec,
    baseline_pd: Option<PdGains>,
    plant: Plant,
    drives: Drives,
    bus: BusSpec,
    feedback: FeedbackSpec,
    #[serde(default)]
    sensing: Option<SensingFile>,
    funnel: Option<FunnelSpec>,
    #[serde(default)]
    isolation: IsolationSpec,
    #[serde(default)]
    joint_check: JointCheckSpec,
    #[serde(default)]
    fault: Vec<Fault>,
}

/// `[sensing]`: every key optional, the paper's exact sensing where absent.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SensingFile {
    counts_per_turn: Option<u32>,
    #[serde(default)]
    position_noise_rad: f64,
    #[serde(default)]
    velocity_noise_rad_s: f64,
    #[serde(default)]
    latency_periods: usize,
    torque_bandwidth_hz: Option<f64>,
    #[serde(default = "one")]
    seed: u64,
}

fn one() -> u64 {
    1
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Run {
    duration_s: f64,
    control_hz: f64,
    plant_substeps: u32,
    precision: Precision,
}

#[derive(Deserialize)]
#[serde(tag = "model", rename_all = "snake_case")]
enum Plant {
    TwoLink(TwoLinkArm<f64>),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Drives {
    torque_limit_nm: Vec<Vec<f64>>,
}

/// A fault as written: its kind, and the one value that kind takes.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Fault {
    joint: usize,
    drive: usize,
    kind: Kind,
    start_s: f64,
    end_s: Option<f64>,
    torque_nm: Option<f64>,
    effectiveness: Option<f64>,
    error_bits: Option<u32>,
    estimate: Option<Estimate>,
}

/// What a faulty drive's Torque_Estimate reports.
#[derive(Deserialize, Clone, Copy, PartialEq, Eq, Debug)]
#[serde(rename_all = "lowercase")]
enum Estimate {
    /// What it delivers (ODrive computes it from the measured current).
    Delivered,
    /// Its command, as if it followed it: a failure after the current sensor.
    Command,
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq, Debug)]
#[serde(rename_all = "lowercase")]
enum Kind {
    Stuck,
    Loss,
    Frozen,
    Idle,
    Reported,
    Gone,
}

/// Arrays whose length the types fix. Deserialising `[T; N]` reads N elements and ignores the
/// rest, so a third joint's value would be dropped without a word: the lengths are checked on
/// the parsed document first.
pub(crate) fn check_lengths(doc: &toml::Table) -> Result<(), String> {
    let fixed: [(&str, &str, usize); 13] = [
        ("initial", "q_rad", JOINTS),
        ("initial", "q_dot_rad_s", JOINTS),
        ("controller", "joint", JOINTS),
        ("controller", "lambda_range", 2),
        ("controller", "h_hat_range_nm", 2),
        ("baseline_pd", "kp_nm_rad", JOINTS),
        ("baseline_pd", "kd_nm_s_rad", JOINTS),
        ("feedback", "position_range_rad", JOINTS),
        ("feedback", "max_speed_rad_s", JOINTS),
        ("feedback", "max_jump_rad", JOINTS),
        ("funnel", "hold_kp_nm_rad", JOINTS),
        ("funnel", "hold_kd_nm_s_rad", JOINTS),
        ("", "reference", JOINTS),
    ];
    let len = |table: &str, key: &str| {
        let t = if table.is_empty() {
            Some(doc)
        } else {
            doc.get(table).and_then(toml::Value::as_table)
        };
        t.and_then(|t| t.get(key))
            .and_then(toml::Value::as_array)
            .map(Vec::len)
    };
    for (table, key, want) in fixed {
        if let Some(n) = len(table, key)
            && n != want
        {
            let name = if table.is_empty() {
                key.to_string()
            } else {
                format!("{table}.{key}")
            };
            return Err(format!("{name}: {n} entries, must be {want}"));
        }
    }
    let centres = doc
        .get("rbf")
        .and_then(|r| r.get("centres"))
        .and_then(toml::Value::as_array);
    for (k, c) in centres.into_iter().flatten().enumerate() {
        if let Some(n) = c.as_array().map(Vec::len)
            && n != 8
        {
            return Err(format!(
                "rbf.centres[{}]: {n} coordinates, must be 8 (laid out as Z = [q, q_dot, alpha, alpha_dot])",
                k + 1
            ));
        }
    }
    Ok(())
}

/// A number for a message: plain where it is short, with an exponent where plain would be long
/// (`{}` prints 1e300 with 301 digits).
fn num(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 || (1e-4..1e15).contains(&a) || !a.is_finite() {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

fn positive(name: &str, v: f64) -> Result<(), String> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(format!("{name} = {} must be > 0", num(v)))
    }
}

fn finite(name: &str, v: &[f64]) -> Result<(), String> {
    match v.iter().find(|x| !x.is_finite()) {
        Some(x) => Err(format!("{name} = {x} must be finite")),
        None => Ok(()),
    }
}

fn plant_error(table: &str, e: PlantError) -> String {
    format!("{table}.{e}")
}

fn whole_micros(name: &str, period_s: f64) -> Result<u64, String> {
    let us = period_s * 1e6;
    if (us - us.round()).abs() > 1e-6 || us.round() < 1.0 {
        return Err(format!(
            "{name} must give a period of a whole number of microseconds (got {us} us)"
        ));
    }
    Ok(us.round() as u64)
}

fn check_rbf(rbf: &RbfSpec) -> Result<(), String> {
    let msg = |e: ctrl::ConfigError| config_error_message(&e);
    match rbf {
        RbfSpec::Grid { levels, width } => {
            GridBasis::new(levels, *width).map_err(msg)?;
            if !(1..=3).contains(&levels.len()) {
                return Err(format!(
                    "rbf.levels: {} levels make {}^8 nodes; this build supports grids of 1, 2 or 3 levels",
                    levels.len(),
                    levels.len()
                ));
            }
        }
        RbfSpec::Centres { centres, widths } => {
            if widths.len() != centres.len() {
                return Err(format!(
                    "rbf.widths: {} widths for {} centres",
                    widths.len(),
                    centres.len()
                ));
            }
            let mut basis = Box::new(CentresBasis::<f64, JOINTS, MAX_CENTRES>::new());
            for (k, (v, w)) in centres.iter().zip(widths).enumerate() {
                let z = [[v[0], v[1]], [v[2], v[3]], [v[4], v[5]], [v[6], v[7]]];
                basis
                    .push(z, *w)
                    .map_err(|e| format!("rbf centre {}: {}", k + 1, msg(e)))?;
            }
            ctrl::Basis::<f64, JOINTS, MAX_CENTRES>::validate(&*basis).map_err(msg)?;
        }
    }
    Ok(())
}

fn check_bus(b: &BusSpec, drives: usize, control_period_s: f64) -> Result<(), String> {
    if b.node_ids.len() != JOINTS || b.node_ids.iter().any(|r| r.len() != drives) {
        return Err(format!(
            "bus.node_ids: must list {drives} node ids for each of the {JOINTS} joints"
        ));
    }
    let mut seen = [false; 64];
    for id in b.node_ids.iter().flatten() {
        let slot = seen
            .get_mut(usize::from(*id))
            .ok_or_else(|| format!("bus.node_ids: {id} is not a node id (0 to 63)"))?;
        if *slot {
            return Err(format!("bus.node_ids: node {id} appears twice"));
        }
        *slot = true;
    }
    positive("bus.encoder_hz", b.encoder_hz)?;
    if b.encoder_hz > limits::MAX_ENCODER_HZ {
        return Err(format!(
            "bus.encoder_hz = {} must be <= {}",
            b.encoder_hz,
            limits::MAX_ENCODER_HZ
        ));
    }
    whole_micros("bus.encoder_hz", 1.0 / b.encoder_hz)?;
    positive("bus.encoder_max_age_ms", b.encoder_max_age_ms)?;
    if b.encoder_max_age_ms > 1000.0 {
        return Err(format!(
            "bus.encoder_max_age_ms = {} must be <= 1000",
            b.encoder_max_age_ms
        ));
    }
    let (lo, hi) = limits::BITRATE_BPS;
    if !(lo..=hi).contains(&b.bitrate_bps) {
        return Err(format!(
            "bus.bitrate_bps = {} must be {lo} to {hi} (classic CAN)",
            b.bitrate_bps
        ));
    }
    for (n, v, max, unit) in [
        ("bus.heartbeat_ms", b.heartbeat_ms, limits::MAX_BUS_MS, "ms"),
        ("bus.watchdog_ms", b.watchdog_ms, limits::MAX_BUS_MS, "ms"),
        ("bus.torques_ms", b.torques_ms, limits::MAX_BUS_MS, "ms"),
        ("bus.error_ms", b.error_ms, limits::MAX_BUS_MS, "ms"),
        ("bus.iq_ms", b.iq_ms, limits::MAX_BUS_MS, "ms"),
        (
            "bus.temperature_ms",
            b.temperature_ms,
            limits::MAX_BUS_MS,
            "ms",
        ),
        (
            "bus.bus_voltage_ms",
            b.bus_voltage_ms,
            limits::MAX_BUS_MS,
            "ms",
        ),
        ("bus.powers_ms", b.powers_ms, limits::MAX_BUS_MS, "ms"),
        (
            "bus.heartbeat_timeout_ms",
            b.heartbeat_timeout_ms,
            limits::MAX_BUS_MS,
            "ms",
        ),
        (
            "bus.startup_timeout_ms",
            b.startup_timeout_ms,
            limits::MAX_BUS_MS,
            "ms",
        ),
        (
            "bus.max_lateness_us",
            b.max_lateness_us,
            limits::MAX_BUS_US,
            "us",
        ),
        ("bus.delay_us", b.delay_us, limits::MAX_BUS_US, "us"),
    ] {
        if v > max {
            return Err(format!("{n} = {v} must be <= {max} {unit}"));
        }
    }
    if let Some(h) = b.feedback_hold_ms
        && !(h.is_finite() && h >= b.encoder_max_age_ms && h <= 1000.0)
    {
        return Err(format!(
            "bus.feedback_hold_ms = {h} must be in [bus.encoder_max_age_ms = {}, 1000]",
            b.encoder_max_age_ms
        ));
    }
    if b.encoder_latency_us as f64 >= b.encoder_max_age_ms * 1e3 {
        return Err(format!(
            "bus.encoder_latency_us = {} must be < bus.encoder_max_age_ms = {} (no report would ever be fresh)",
            b.encoder_latency_us, b.encoder_max_age_ms
        ));
    }
    if b.recovery_settle_ms > 60_000 {
        return Err(format!(
            "bus.recovery_settle_ms = {} must be <= 60000",
            b.recovery_settle_ms
        ));
    }
    for (n, v) in [
        ("bus.bitrate_bps", u64::from(b.bitrate_bps)),
        ("bus.heartbeat_ms", b.heartbeat_ms),
        ("bus.watchdog_ms", b.watchdog_ms),
        ("bus.heartbeat_timeout_ms", b.heartbeat_timeout_ms),
        ("bus.startup_timeout_ms", b.startup_timeout_ms),
    ] {
        if v == 0 {
            return Err(format!("{n} = 0 must be > 0"));
        }
    }
    if b.heartbeat_timeout_ms <= b.heartbeat_ms {
        return Err(format!(
            "bus.heartbeat_timeout_ms = {} must be > bus.heartbeat_ms = {} (a drive would look silent between heartbeats)",
            b.heartbeat_timeout_ms, b.heartbeat_ms
        ));
    }
    if b.watchdog_ms <= b.heartbeat_ms {
        return Err(format!(
            "bus.watchdog_ms = {} must be > bus.heartbeat_ms = {}: start-up waits one heartbeat for closed loop before commands flow",
            b.watchdog_ms, b.heartbeat_ms
        ));
    }
    if b.encoder_max_age_ms * 1e-3 < control_period_s {
        return Err(format!(
            "bus.encoder_max_age_ms = {} is shorter than one control period",
            b.encoder_max_age_ms
        ));
    }
    for (n, v) in [
        ("bus.drop_rate", b.drop_rate),
        ("bus.delay_rate", b.delay_rate),
    ] {
        if !(0.0..1.0).contains(&v) {
            return Err(format!("{n} = {v} must be in [0, 1)"));
        }
    }
    Ok(())
}

fn check_feedback(f: &FeedbackSpec) -> Result<(), String> {
    for i in 0..JOINTS {
        let [lo, hi] = f.position_range_rad[i];
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(format!(
                "feedback.position_range_rad[{}] = [{lo}, {hi}] must be finite with min < max",
                i + 1
            ));
        }
        positive(
            &format!("feedback.max_speed_rad_s[{}]", i + 1),
            f.max_speed_rad_s[i],
        )?;
        let j = f.max_jump_rad[i];
        if !(j >= 0.0 && j.is_finite()) {
            return Err(format!(
                "feedback.max_jump_rad[{}] = {j} must be >= 0",
                i + 1
            ));
        }
    }
    Ok(())
}

fn check_drives(d: &Drives) -> Result<usize, String> {
    if d.torque_limit_nm.len() != JOINTS {
        return Err(format!(
            "drives.torque_limit_nm: {} lists, the arm has {JOINTS} joints",
            d.torque_limit_nm.len()
        ));
    }
    let m = d.torque_limit_nm[0].len();
    for (i, limits) in d.torque_limit_nm.iter().enumerate() {
        let n = limits.len();
        if n == 0 || n > MAX_DRIVES {
            return Err(format!(
                "drives.torque_limit_nm[{}]: {n} drives, must be 1 to {MAX_DRIVES}",
                i + 1
            ));
        }
        if n != m {
            return Err(format!(
                "drives.torque_limit_nm[{}]: {n} drives, but joint 1 has {m}; every joint needs the same count",
                i + 1
            ));
        }
        for (k, l) in limits.iter().enumerate() {
            if Drive::new(*l).is_none() {
                return Err(format!(
                    "drives.torque_limit_nm[{}][{}] = {l} must be > 0",
                    i + 1,
                    k + 1
                ));
            }
        }
    }
    Ok(m)
}

fn fault(n: usize, ft: &Fault, drives: usize) -> Result<FaultSpec, String> {
    let at = format!("fault[{}]", n + 1);
    if ft.joint == 0 || ft.joint > JOINTS {
        return Err(format!("{at}.joint = {} must be 1 to {JOINTS}", ft.joint));
    }
    if ft.drive == 0 || ft.drive > drives {
        return Err(format!("{at}.drive = {} must be 1 to {drives}", ft.drive));
    }
    // Exactly the value its kind takes.
    let wants = match ft.kind {
        Kind::Stuck => "torque_nm",
        Kind::Loss => "effectiveness",
        Kind::Reported => "error_bits",
        Kind::Frozen | Kind::Idle | Kind::Gone => "",
    };
    for (field, given) in [
        ("torque_nm", ft.torque_nm.is_some()),
        ("effectiveness", ft.effectiveness.is_some()),
        ("error_bits", ft.error_bits.is_some()),
    ] {
        if given && field != wants {
            return Err(format!(
                "{at}.{field} does not apply to kind = {:?}",
                ft.kind
            ));
        }
        if !given && field == wants {
            return Err(format!("{at}.{field} is required for kind = {:?}", ft.kind));
        }
    }
    if ft.estimate.is_some() && matches!(ft.kind, Kind::Reported | Kind::Gone) {
        return Err(format!(
            "{at}.estimate does not apply to kind = {:?}: only a physical fault (stuck, loss, frozen, idle) can hide from it",
            ft.kind
        ));
    }
    let kind = |k| FaultAction::Drive(k);
    let action = match ft.kind {
        Kind::Stuck => kind(FaultKind::Stuck {
            torque_nm: ft.torque_nm.unwrap_or_default(),
        }),
        Kind::Loss => kind(FaultKind::LossOfEffectiveness {
            effectiveness: ft.effectiveness.unwrap_or_default(),
        }),
        Kind::Frozen => kind(FaultKind::StuckAtLast),
        Kind::Idle => kind(FaultKind::Idle),
        Kind::Gone => FaultAction::Bus(CanFault::Gone),
        Kind::Reported => FaultAction::Bus(CanFault::Reported {
            error_bits: ft.error_bits.unwrap_or_default(),
        }),
    };
    match action {
        FaultAction::Drive(kind) => FaultWindow {
            kind,
            start_s: ft.start_s,
            end_s: ft.end_s,
        }
        .validate(),
        FaultAction::Bus(fault) => CanFaultWindow {
            fault,
            start_s: ft.start_s,
            end_s: ft.end_s,
        }
        .validate(),
    }
    .map_err(|e| plant_error(&at, e))?;
    Ok(FaultSpec {
        joint: ft.joint - 1,
        drive: ft.drive - 1,
        action,
        start_s: ft.start_s,
        end_s: ft.end_s,
        hides_torque: ft.estimate == Some(Estimate::Command),
    })
}

/// The name names the default output folder (`out/<name>`): a plain file name, so that no
/// scenario writes outside `out/`.
fn check_name(name: &str) -> Result<(), String> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.');
    let ok = !name.is_empty()
        && name.chars().count() <= limits::MAX_NAME_CHARS
        && name.chars().all(ok_char)
        && !name.starts_with(['.', '-']);
    if ok {
        Ok(())
    } else {
        let shown: String = name.chars().take(limits::MAX_NAME_CHARS).collect();
        Err(format!(
            "name = {shown:?}{} must be 1 to {} of A-Z a-z 0-9 _ - . not starting with . or - (it names the output folder)",
            if shown.len() < name.len() {
                " (cut)"
            } else {
                ""
            },
            limits::MAX_NAME_CHARS
        ))
    }
}

fn check_run(r: &Run) -> Result<(), String> {
    positive("run.duration_s", r.duration_s)?;
    positive("run.control_hz", r.control_hz)?;
    if r.control_hz > limits::MAX_CONTROL_HZ {
        return Err(format!(
            "run.control_hz = {} must be <= {}",
            num(r.control_hz),
            limits::MAX_CONTROL_HZ
        ));
    }
    whole_micros("run.control_hz", 1.0 / r.control_hz)?;
    if r.duration_s > limits::MAX_DURATION_S {
        return Err(format!(
            "run.duration_s = {} must be <= {} (24 h)",
            num(r.duration_s),
            limits::MAX_DURATION_S
        ));
    }
    if (r.duration_s * r.control_hz).round() < 1.0 {
        return Err(format!(
            "run.duration_s = {} is shorter than one control period ({} s at run.control_hz = {})",
            num(r.duration_s),
            1.0 / r.control_hz,
            r.control_hz
        ));
    }
    if !(1..=limits::MAX_PLANT_SUBSTEPS).contains(&r.plant_substeps) {
        return Err(format!(
            "run.plant_substeps = {} must be 1 to {}",
            r.plant_substeps,
            limits::MAX_PLANT_SUBSTEPS
        ));
    }
    if r.control_hz * f64::from(r.plant_substeps) > limits::MAX_PLANT_HZ {
        return Err(format!(
            "run.control_hz x run.plant_substeps = {} Hz of plant steps must be <= {}",
            r.control_hz * f64::from(r.plant_substeps),
            limits::MAX_PLANT_HZ
        ));
    }
    Ok(())
}

impl File {
    /// Validates the file and turns it into a scenario.
    pub(crate) fn build(self) -> Result<Scenario, String> {
        check_name(&self.name)?;
        let r = &self.run;
        check_run(r)?;
        finite("initial.q_rad", &self.initial.q_rad)?;
        finite("initial.q_dot_rad_s", &self.initial.q_dot_rad_s)?;
        self.reference
            .validate()
            .map_err(|e| config_error_message(&e))?;
        let mut controller = self.controller;
        controller.dt_s = 1.0 / r.control_hz;
        controller
            .validate()
            .map_err(|e| config_error_message(&e))?;
        check_rbf(&self.rbf)?;
        if let Some(pd) = &self.baseline_pd {
            finite("baseline_pd.kp_nm_rad", &pd.kp_nm_rad)?;
            finite("baseline_pd.kd_nm_s_rad", &pd.kd_nm_s_rad)?;
        }
        let Plant::TwoLink(arm) = self.plant;
        arm.validate().map_err(|e| plant_error("plant", e))?;
        let m = check_drives(&self.drives)?;
        let faults = self
            .fault
            .iter()
            .enumerate()
            .map(|(n, f)| fault(n, f, m))
            .collect::<Result<Vec<_>, _>>()?;
        for i in 0..JOINTS {
            for d in 0..m {
                let count = crate::faults_on(&faults, i, d).count();
                if count > manipulator::MAX_FAULTS_PER_DRIVE {
                    return Err(format!(
                        "fault: {count} faults on joint {} drive {}, at most {} per drive",
                        i + 1,
                        d + 1,
                        manipulator::MAX_FAULTS_PER_DRIVE
                    ));
                }
            }
        }
        check_bus(&self.bus, m, controller.dt_s)?;
        check_feedback(&self.feedback)?;
        let sensing = self.sensing.map_or(Sensing::IDEAL, |f| Sensing {
            counts_per_turn: f.counts_per_turn,
            position_noise_rad: f.position_noise_rad,
            velocity_noise_rad_s: f.velocity_noise_rad_s,
            latency_periods: f.latency_periods,
            torque_bandwidth_hz: f.torque_bandwidth_hz,
            seed: f.seed,
        });
        sensing
            .validate()
            .map_err(|(field, rule)| format!("sensing.{field} {rule}"))?;
        let funnel = self.funnel.unwrap_or(FunnelSpec::STOP_AT_ONCE);
        for (name, gains) in [
            ("funnel.hold_kp_nm_rad", &funnel.hold_kp_nm_rad),
            ("funnel.hold_kd_nm_s_rad", &funnel.hold_kd_nm_s_rad),
        ] {
            for (i, g) in gains.iter().enumerate() {
                if !(g.is_finite() && *g >= 0.0) {
                    return Err(format!("{name}[{}] = {g} must be finite and >= 0", i + 1));
                }
            }
        }
        if funnel.hold_ms > 60_000 {
            return Err(format!(
                "funnel.hold_ms = {} must be <= 60000 (a controlled stop, not a mode)",
                funnel.hold_ms
            ));
        }
        check_isolation(&self.isolation, &self.drives.torque_limit_nm)?;
        check_joint_check(
            &self.joint_check,
            &self.drives.torque_limit_nm,
            1.0 / r.control_hz,
        )?;
        let s = Scenario {
            name: self.name,
            source: String::new(),
            duration_s: r.duration_s,
            control_hz: r.control_hz,
            plant_substeps: r.plant_substeps,
            q0_rad: self.initial.q_rad,
            q_dot0_rad_s: self.initial.q_dot_rad_s,
            reference: self.reference,
            controller,
            precision: r.precision,
            rbf: self.rbf,
            baseline_pd: self.baseline_pd,
            arm,
            drive_limits_nm: self.drives.torque_limit_nm,
            faults,
            bus: self.bus,
            feedback: self.feedback,
            sensing,
            funnel,
            isolation: self.isolation,
            joint_check: self.joint_check,
        };
        // The same check the controller makes when it is built.
        controller
            .check_initial_error(&s.e0_rad())
            .map_err(|e| config_error_message(&e))?;
        Ok(s)
    }
}

impl Scenario {
    /// Checks `[joint_check]` again, as when the file was read: after `enabled` was switched on
    /// (`host-sim --joint-check on`), its keys must make a test at this control rate.
    ///
    /// # Errors
    /// The first key that does not.
    pub fn check_joint_check(&self) -> Result<(), String> {
        check_joint_check(&self.joint_check, &self.drive_limits_nm, self.dt_s())
    }
}

/// `[joint_check]`, when enabled: a trigger above the baseline, an excitation every drive can carry, halves
/// long enough for the fit, a lag within one, counts that fit the cycle's.
fn check_joint_check(c: &JointCheckSpec, limits_nm: &[Vec<f64>], dt_s: f64) -> Result<(), String> {
    // Off, its keys are not used: the defaults' 6 ms halves are no halves at 50 Hz.
    if !c.enabled {
        return Ok(());
    }
    let p = c.periods_of(dt_s);
    let within = |name: &str, v: f64, lo: f64, hi: f64| {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(())
        } else {
            Err(format!("joint_check.{name} = {v} must be {lo} to {hi}"))
        }
    };
    within("trigger_factor", c.trigger_factor, 1.0, 100.0)?;
    within("trigger_floor_rad", c.trigger_floor_rad, 0.0, 1.0)?;
    within("t_crit", c.t_crit, 1.0, 1000.0)?;
    within("confirm_below_t", c.confirm_below_t, 0.0, 1000.0)?;
    within("min_response_rad_s2", c.min_response_rad_s2, 0.0, 1e6)?;
    for (name, ms) in [
        ("baseline_ms", c.baseline_ms),
        ("lag_ms", c.lag_ms),
        ("holdoff_ms", c.holdoff_ms),
        ("retest_ms", c.retest_ms),
        ("self_test_ms", c.self_test_ms),
    ] {
        within(name, ms, 0.0, 3.6e6)?;
    }
    // Per joint: the message names the joint when the joints' values differ.
    let on = |v: &PerJoint, i: usize| {
        if v.uniform() {
            String::new()
        } else {
            format!(" on joint {}", i + 1)
        }
    };
    let smallest = limits_nm
        .iter()
        .flatten()
        .fold(f64::INFINITY, |m, l| m.min(*l));
    for (i, &d) in c.excitation_nm.0.iter().enumerate() {
        if !(d > 0.0 && d <= smallest) {
            return Err(format!(
                "joint_check.excitation_nm = {}{} must be > 0 and within every drive's torque limit ({smallest} Nm)",
                c.excitation_nm,
                on(&c.excitation_nm, i)
            ));
        }
    }
    // At most 100: the fit's design is built at start-up (in soft float on the MCU, some 100
    // multiply-adds a sample of the test's 8 halves), and over a longer test the arm's own
    // motion is no longer a quartic.
    for (i, (&ms, &half)) in c.half_ms.0.iter().zip(&p.half).enumerate() {
        if !(ms.is_finite() && (3..=100).contains(&half)) {
            return Err(format!(
                "joint_check.half_ms = {} is {half} control periods{}: must be 3 to 100 (the fit needs 3 or more; longer, the arm's motion is no quartic)",
                c.half_ms,
                on(&c.half_ms, i)
            ));
        }
        if p.lag >= half {
            return Err(format!(
                "joint_check.lag_ms = {} must be below half_ms ({})",
                c.lag_ms, c.half_ms
            ));
        }
    }
    if !(1..=u64::from(u16::MAX)).contains(&p.bucket) {
        return Err(format!(
            "joint_check.baseline_ms = {} must span 16 to 1048560 control periods",
            c.baseline_ms
        ));
    }
    if c.clear_tests == 0 {
        return Err("joint_check.clear_tests = 0 must be >= 1".into());
    }
    Ok(())
}

/// `[isolation]`: thresholds that can flag, a probe an idle drive cannot follow and every drive
/// can, a transfer that ends.
fn check_isolation(iso: &IsolationSpec, limits_nm: &[Vec<f64>]) -> Result<(), String> {
    let positive = |name: &str, v: f64, max: f64| {
        if v > 0.0 && v <= max {
            Ok(())
        } else {
            Err(format!("isolation.{name} = {v} must be > 0 and <= {max}"))
        }
    };
    positive("departure_nm", iso.departure_nm, 1000.0)?;
    positive("departure_frac", iso.departure_frac, 1.0)?;
    if !(iso.floor_nm >= 0.0 && iso.floor_nm <= iso.departure_nm) {
        return Err(format!(
            "isolation.floor_nm = {} must be >= 0 and <= departure_nm ({})",
            iso.floor_nm, iso.departure_nm
        ));
    }
    for (name, n) in [
        ("persistence", iso.persistence),
        ("clear_reports", iso.clear_reports),
    ] {
        if n == 0 {
            return Err(format!("isolation.{name} = 0 must be >= 1"));
        }
    }
    let smallest = limits_nm
        .iter()
        .flatten()
        .fold(f64::INFINITY, |m, l| m.min(*l));
    if !(iso.probe_nm.abs() > iso.floor_nm && iso.probe_nm.abs() <= smallest) {
        return Err(format!(
            "isolation.probe_nm = {} must be above floor_nm ({}) and within every drive's torque limit ({smallest} Nm): an idle drive must fail to follow it",
            iso.probe_nm, iso.floor_nm
        ));
    }
    if iso.idle_hold_ms.is_some_and(|h| h > 600_000) {
        return Err(format!(
            "isolation.idle_hold_ms = {} must be <= 600000",
            iso.idle_hold_ms.unwrap_or_default()
        ));
    }
    if iso.transfer_ms > 10_000 {
        return Err(format!(
            "isolation.transfer_ms = {} must be <= 10000",
            iso.transfer_ms
        ));
    }
    Ok(())
}
