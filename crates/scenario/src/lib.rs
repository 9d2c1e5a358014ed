//! Scenario files: everything a run needs (duration, rates, initial state, reference, bounds,
//! gains, k3 form, RBF layout, the plant's own parameters, drives and their faults), read from
//! TOML and validated completely before anything is written.
//!
//! Unknown keys and missing keys are errors; so is every value the controller or the plant would
//! reject. Each message names the file and the field. The format is documented in the README.
//!
//! Two users: `host-sim` reads a scenario at run time; the firmware's build script reads one at
//! build time with the same code and has [`firmware::rust_config`] write its configuration, so a
//! gain tuned in a file reaches the MCU through the same validation.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod firmware;

use std::fmt;
use std::path::Path;

use ctrl::{BoundParams, Config, ConfigError, JointConfig, K3Form, Reference, Sinusoid};
use drive_emu::{CanFault, CanFaultWindow};
use manipulator::{FaultKind, FaultWindow, TwoLinkArm};
use serde::Deserialize;

/// The built-in paper scenario (`scenarios/paper.toml`), used when no file is given.
pub const PAPER_TOML: &str = include_str!("../../../scenarios/paper.toml");

/// Number of joints of the simulated arm (the paper's 2-link arm).
pub const JOINTS: usize = 2;
/// Largest number of drives per joint the host simulator is built for.
pub const MAX_DRIVES: usize = 4;
/// Node capacity for explicit RBF centres.
pub const MAX_CENTRES: usize = 256;

/// A scenario file that cannot be used, with the file it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError {
    /// The file (or `<built-in paper>`).
    pub source: String,
    /// What is wrong, naming the field.
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.source, self.message)
    }
}

impl std::error::Error for ScenarioError {}

/// Scalar precision of the controller.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// Double precision (host).
    F64,
    /// Single precision (what the Cortex-M4F runs).
    F32,
}

/// RBF layout as read from the file.
#[derive(Clone, Debug, PartialEq)]
pub enum RbfSpec {
    /// Tensor grid: the same levels on all 8 inputs, one width.
    Grid {
        /// Per-dimension levels.
        levels: Vec<f64>,
        /// Gaussian width sigma.
        width: f64,
    },
    /// Explicit centres (8 coordinates each, laid out as Z) with a width each.
    Centres {
        /// Centres.
        centres: Vec<[f64; 8]>,
        /// Widths.
        widths: Vec<f64>,
    },
}

/// PD-with-gravity-compensation baseline gains.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdGains {
    /// Proportional gain per joint, Nm/rad.
    pub kp_nm_rad: [f64; JOINTS],
    /// Derivative gain per joint, Nm s/rad.
    pub kd_nm_s_rad: [f64; JOINTS],
}

/// What a scheduled fault does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FaultAction {
    /// A physical fault of the drive (stuck, loss, frozen, idle): silent on the bus.
    Drive(FaultKind<f64>),
    /// A fault the drive shows on the bus (reported error, gone from the bus).
    Bus(CanFault),
}

/// One scheduled drive fault (0-based joint and drive), active on `[start_s, end_s)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaultSpec {
    /// Joint, 0-based.
    pub joint: usize,
    /// Drive, 0-based.
    pub drive: usize,
    /// What happens.
    pub action: FaultAction,
    /// Onset, s of physics time.
    pub start_s: f64,
    /// Repair (None: permanent).
    pub end_s: Option<f64>,
}

/// The faults scheduled on drive `drive` of joint `joint` (0-based).
pub fn faults_on(
    faults: &[FaultSpec],
    joint: usize,
    drive: usize,
) -> impl Iterator<Item = &FaultSpec> {
    faults
        .iter()
        .filter(move |f| f.joint == joint && f.drive == drive)
}

impl FaultSpec {
    /// The physical fault window, if this is a physical fault.
    pub fn drive_window(&self) -> Option<FaultWindow<f64>> {
        match self.action {
            FaultAction::Drive(kind) => Some(FaultWindow {
                kind,
                start_s: self.start_s,
                end_s: self.end_s,
            }),
            FaultAction::Bus(_) => None,
        }
    }

    /// The bus-visible fault window, if this is one.
    pub fn can_window(&self) -> Option<CanFaultWindow> {
        match self.action {
            FaultAction::Bus(fault) => Some(CanFaultWindow {
                fault,
                start_s: self.start_s,
                end_s: self.end_s,
            }),
            FaultAction::Drive(_) => None,
        }
    }
}

/// The drives on the bus and the cycle's timing.
#[derive(Clone, Debug, PartialEq)]
pub struct BusSpec {
    /// Node id of drive j of joint i.
    pub node_ids: Vec<Vec<u8>>,
    /// Bit rate, bit/s (for the load figure).
    pub bitrate_bps: u32,
    /// Encoder report rate of each drive, Hz; the drives of a joint take turns.
    pub encoder_hz: f64,
    /// Heartbeat interval, ms.
    pub heartbeat_ms: u64,
    /// Drive watchdog timeout, ms.
    pub watchdog_ms: u64,
    /// Encoder reports older than this are not used by the cycle, ms.
    pub encoder_max_age_ms: f64,
    /// A drive with no heartbeat for this long is silent, ms.
    pub heartbeat_timeout_ms: u64,
    /// Start-up must finish within this, ms.
    pub startup_timeout_ms: u64,
    /// A period starting later than this latches a timing fault, us.
    pub max_lateness_us: u64,
    /// Probability that a frame is lost.
    pub drop_rate: f64,
    /// Probability that a frame is delayed.
    pub delay_rate: f64,
    /// Delay of a delayed frame, us.
    pub delay_us: u64,
    /// Seed of the bus-fault generator.
    pub seed: u64,
}

/// A validated scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Name (for titles and the summary).
    pub name: String,
    /// Where it came from.
    pub source: String,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Control rate, Hz.
    pub control_hz: f64,
    /// RK4 substeps per control period.
    pub plant_substeps: u32,
    /// q(0), rad.
    pub q0_rad: [f64; JOINTS],
    /// q_dot(0), rad/s.
    pub q_dot0_rad_s: [f64; JOINTS],
    /// q_d(t).
    pub reference: Reference<JOINTS>,
    /// Controller configuration (f64; cast to f32 for `precision = "f32"`).
    pub controller: Config<f64, JOINTS>,
    /// Controller precision.
    pub precision: Precision,
    /// RBF layout.
    pub rbf: RbfSpec,
    /// PD baseline gains, if given.
    pub baseline_pd: Option<PdGains>,
    /// The simulated arm.
    pub arm: TwoLinkArm<f64>,
    /// Torque limit of every drive, by joint; every joint has the same number of drives.
    pub drive_limits_nm: Vec<Vec<f64>>,
    /// Scheduled faults.
    pub faults: Vec<FaultSpec>,
    /// The bus.
    pub bus: BusSpec,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    name: String,
    run: RunT,
    initial: InitialT,
    reference: Vec<RefT>,
    controller: ControllerT,
    baseline_pd: Option<PdGains>,
    plant: PlantT,
    bus: BusT,
    #[serde(default)]
    fault: Vec<FaultT>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BusT {
    node_ids: Vec<Vec<u8>>,
    bitrate_bps: u32,
    encoder_hz: f64,
    heartbeat_ms: u64,
    watchdog_ms: u64,
    encoder_max_age_ms: f64,
    heartbeat_timeout_ms: u64,
    startup_timeout_ms: u64,
    max_lateness_us: u64,
    drop_rate: f64,
    delay_rate: f64,
    delay_us: u64,
    seed: u64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RunT {
    duration_s: f64,
    control_hz: f64,
    plant_substeps: u32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct InitialT {
    q_rad: [f64; JOINTS],
    q_dot_rad_s: [f64; JOINTS],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RefT {
    amplitude_rad: f64,
    omega_rad_s: f64,
    phase_rad: f64,
    offset_rad: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, rename_all = "lowercase")]
enum K3T {
    Corrected,
    Literal,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ControllerT {
    precision: Precision,
    k3_form: K3T,
    alpha_dot_e_floor_rad: f64,
    boundary_layer_beta: Option<f64>,
    lambda_step_frac: Option<f64>,
    lambda_min: Option<f64>,
    lambda_max: Option<f64>,
    rbf: RbfT,
    joint: Vec<JointT>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, tag = "layout", rename_all = "lowercase")]
enum RbfT {
    Grid {
        levels: Vec<f64>,
        width: f64,
    },
    Centres {
        centres: Vec<[f64; 8]>,
        widths: Vec<f64>,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JointT {
    k1: f64,
    k2: f64,
    k3: f64,
    ka: f64,
    k4: f64,
    k5: f64,
    k6: f64,
    epsilon: f64,
    c: f64,
    h_gain: f64,
    nn_gain: f64,
    sigma_mod: f64,
    lambda_hat0: f64,
    h_hat0: f64,
    rho0_lo_rad: f64,
    rho_inf_lo_rad: f64,
    kb_lo: f64,
    rho0_hi_rad: f64,
    rho_inf_hi_rad: f64,
    kb_hi: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, tag = "model", rename_all = "snake_case")]
enum PlantT {
    TwoLink {
        m1_kg: f64,
        m2_kg: f64,
        l1_m: f64,
        l2_m: f64,
        lc1_m: f64,
        lc2_m: f64,
        j1_kgm2: f64,
        j2_kgm2: f64,
        g_m_s2: f64,
        d11_coupling: f64,
        joint: Vec<PlantJointT>,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PlantJointT {
    drive_torque_limit_nm: Vec<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FaultT {
    joint: usize,
    drive: usize,
    kind: FaultKindT,
    start_s: f64,
    end_s: Option<f64>,
    torque_nm: Option<f64>,
    effectiveness: Option<f64>,
    error_bits: Option<u32>,
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq, Debug)]
#[serde(rename_all = "lowercase")]
enum FaultKindT {
    Stuck,
    Loss,
    Frozen,
    Idle,
    Reported,
    Gone,
}

impl Scenario {
    /// The built-in paper scenario.
    pub fn paper() -> Self {
        match Self::from_toml_str(PAPER_TOML, "<built-in paper>") {
            Ok(s) => s,
            // The built-in file is checked by a unit test; this cannot happen in a release.
            Err(e) => unreachable!("built-in scenario is invalid: {e}"),
        }
    }

    /// Reads and validates a scenario file.
    ///
    /// # Errors
    /// Unreadable file, TOML syntax, unknown or missing keys, invalid values: all name the file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let source = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            source: source.clone(),
            message: format!("cannot read: {e}"),
        })?;
        Self::from_toml_str(&text, &source)
    }

    /// Parses and validates scenario text; `source` names it in errors.
    ///
    /// # Errors
    /// See [`Scenario::load`].
    pub fn from_toml_str(text: &str, source: &str) -> Result<Self, ScenarioError> {
        let err = |message: String| ScenarioError {
            source: source.to_string(),
            message,
        };
        let f: File =
            toml::from_str(text).map_err(|e| err(e.to_string().trim_end().to_string()))?;
        build(f)
            .map(|s| Scenario {
                source: source.to_string(),
                ..s
            })
            .map_err(err)
    }

    /// Control period, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.control_hz
    }

    /// Number of control periods.
    pub fn steps(&self) -> usize {
        (self.duration_s * self.control_hz).round() as usize
    }

    /// Drives per joint.
    pub fn drives_per_joint(&self) -> usize {
        self.drive_limits_nm.first().map_or(0, Vec::len)
    }

    /// The initial tracking error e(0) = q(0) - q_d(0).
    pub fn e0_rad(&self) -> [f64; JOINTS] {
        let r = self.reference.sample::<f64>(0.0);
        [self.q0_rad[0] - r.q_rad[0], self.q0_rad[1] - r.q_rad[1]]
    }
}

fn positive(name: &str, v: f64) -> Result<(), String> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(format!("{name} = {v} must be > 0"))
    }
}

fn finite(name: &str, v: &[f64]) -> Result<(), String> {
    match v.iter().find(|x| !x.is_finite()) {
        Some(x) => Err(format!("{name} = {x} must be finite")),
        None => Ok(()),
    }
}

/// Maps a controller validation error to the scenario's field names.
pub fn config_error_message(e: &ConfigError) -> String {
    match *e {
        ConfigError::OutOfRange {
            joint: Some(j),
            field,
            value,
            rule,
        } => {
            format!("controller.joint[{}].{field} = {value} {rule}", j + 1)
        }
        ConfigError::OutOfRange {
            joint: None,
            field,
            value,
            rule,
        } => format!("controller.{field} = {value} {rule}"),
        ConfigError::InitialErrorOutsideBounds {
            joint,
            e_rad,
            lo_rad,
            hi_rad,
        } => format!(
            "initial.q_rad[{}]: initial error {e_rad} rad is outside the bounds ({lo_rad}, {hi_rad}) at t = 0",
            joint + 1
        ),
        ConfigError::RbfSize {
            levels,
            dims,
            nodes,
        } => format!(
            "controller.rbf.levels: {levels} levels on {dims} inputs make {levels}^{dims} nodes; this build supports grids of 1, 2 or 3 levels (not {nodes} nodes)"
        ),
    }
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

fn build_bus(b: &BusT, drives: usize, control_period_s: f64) -> Result<BusSpec, String> {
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
    whole_micros("bus.encoder_hz", 1.0 / b.encoder_hz)?;
    positive("bus.encoder_max_age_ms", b.encoder_max_age_ms)?;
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
    Ok(BusSpec {
        node_ids: b.node_ids.clone(),
        bitrate_bps: b.bitrate_bps,
        encoder_hz: b.encoder_hz,
        heartbeat_ms: b.heartbeat_ms,
        watchdog_ms: b.watchdog_ms,
        encoder_max_age_ms: b.encoder_max_age_ms,
        heartbeat_timeout_ms: b.heartbeat_timeout_ms,
        startup_timeout_ms: b.startup_timeout_ms,
        max_lateness_us: b.max_lateness_us,
        drop_rate: b.drop_rate,
        delay_rate: b.delay_rate,
        delay_us: b.delay_us,
        seed: b.seed,
    })
}

fn build(f: File) -> Result<Scenario, String> {
    positive("run.duration_s", f.run.duration_s)?;
    positive("run.control_hz", f.run.control_hz)?;
    whole_micros("run.control_hz", 1.0 / f.run.control_hz)?;
    if f.run.plant_substeps == 0 {
        return Err("run.plant_substeps = 0 must be >= 1".into());
    }
    finite("initial.q_rad", &f.initial.q_rad)?;
    finite("initial.q_dot_rad_s", &f.initial.q_dot_rad_s)?;
    if f.reference.len() != JOINTS {
        return Err(format!(
            "reference: {} entries, the arm has {JOINTS} joints",
            f.reference.len()
        ));
    }
    let mut sin = [Sinusoid {
        amplitude_rad: 0.0,
        omega_rad_s: 0.0,
        phase_rad: 0.0,
        offset_rad: 0.0,
    }; JOINTS];
    for (i, r) in f.reference.iter().enumerate() {
        finite(
            &format!("reference[{}]", i + 1),
            &[r.amplitude_rad, r.omega_rad_s, r.phase_rad, r.offset_rad],
        )?;
        sin[i] = Sinusoid {
            amplitude_rad: r.amplitude_rad,
            omega_rad_s: r.omega_rad_s,
            phase_rad: r.phase_rad,
            offset_rad: r.offset_rad,
        };
    }
    let c = &f.controller;
    if c.joint.len() != JOINTS {
        return Err(format!(
            "controller.joint: {} entries, the arm has {JOINTS} joints",
            c.joint.len()
        ));
    }
    let lambda_range = match (c.lambda_min, c.lambda_max) {
        (None, None) => None,
        (Some(a), Some(b)) => Some((a, b)),
        _ => return Err("controller: lambda_min and lambda_max go together".into()),
    };
    let jc = |j: &JointT| JointConfig {
        k1: j.k1,
        k2: j.k2,
        k3: j.k3,
        ka: j.ka,
        k4: j.k4,
        k5: j.k5,
        k6: j.k6,
        epsilon: j.epsilon,
        c: j.c,
        h_gain: j.h_gain,
        nn_gain: j.nn_gain,
        sigma_mod: j.sigma_mod,
        lambda_hat0: j.lambda_hat0,
        h_hat0: j.h_hat0,
        bounds: BoundParams {
            rho0_lo_rad: j.rho0_lo_rad,
            rho_inf_lo_rad: j.rho_inf_lo_rad,
            kb_lo: j.kb_lo,
            rho0_hi_rad: j.rho0_hi_rad,
            rho_inf_hi_rad: j.rho_inf_hi_rad,
            kb_hi: j.kb_hi,
        },
    };
    let controller = Config {
        dt_s: 1.0 / f.run.control_hz,
        k3_form: match c.k3_form {
            K3T::Corrected => K3Form::Corrected,
            K3T::Literal => K3Form::Literal,
        },
        joints: [jc(&c.joint[0]), jc(&c.joint[1])],
        boundary_layer_beta: c.boundary_layer_beta,
        alpha_dot_e_floor_rad: c.alpha_dot_e_floor_rad,
        lambda_step_frac: c.lambda_step_frac,
        lambda_range,
    };
    controller
        .validate()
        .map_err(|e| config_error_message(&e))?;
    let rbf = match &c.rbf {
        RbfT::Grid { levels, width } => {
            ctrl::GridBasis::new(levels, *width).map_err(|e| config_error_message(&e))?;
            if !(1..=3).contains(&levels.len()) {
                return Err(format!(
                    "controller.rbf.levels: {} levels make {}^8 nodes; this build supports grids of 1, 2 or 3 levels",
                    levels.len(),
                    levels.len()
                ));
            }
            RbfSpec::Grid {
                levels: levels.clone(),
                width: *width,
            }
        }
        RbfT::Centres { centres, widths } => {
            if centres.is_empty() || centres.len() > MAX_CENTRES {
                return Err(format!(
                    "controller.rbf.centres: {} centres, must be 1 to {MAX_CENTRES}",
                    centres.len()
                ));
            }
            if widths.len() != centres.len() {
                return Err(format!(
                    "controller.rbf.widths: {} widths for {} centres",
                    widths.len(),
                    centres.len()
                ));
            }
            for (k, (v, w)) in centres.iter().zip(widths).enumerate() {
                finite(&format!("controller.rbf.centres[{}]", k + 1), v)?;
                positive(&format!("controller.rbf.widths[{}]", k + 1), *w)?;
            }
            RbfSpec::Centres {
                centres: centres.clone(),
                widths: widths.clone(),
            }
        }
    };
    if let Some(pd) = &f.baseline_pd {
        finite("baseline_pd.kp_nm_rad", &pd.kp_nm_rad)?;
        finite("baseline_pd.kd_nm_s_rad", &pd.kd_nm_s_rad)?;
    }
    let PlantT::TwoLink {
        m1_kg,
        m2_kg,
        l1_m,
        l2_m,
        lc1_m,
        lc2_m,
        j1_kgm2,
        j2_kgm2,
        g_m_s2,
        d11_coupling,
        joint,
    } = f.plant;
    for (n, v) in [
        ("plant.m1_kg", m1_kg),
        ("plant.m2_kg", m2_kg),
        ("plant.l1_m", l1_m),
        ("plant.l2_m", l2_m),
        ("plant.lc1_m", lc1_m),
        ("plant.lc2_m", lc2_m),
    ] {
        positive(n, v)?;
    }
    for (n, v) in [
        ("plant.j1_kgm2", j1_kgm2),
        ("plant.j2_kgm2", j2_kgm2),
        ("plant.g_m_s2", g_m_s2),
    ] {
        if !(v >= 0.0 && v.is_finite()) {
            return Err(format!("{n} = {v} must be >= 0"));
        }
    }
    if !(0.0..=2.0).contains(&d11_coupling) {
        return Err(format!(
            "plant.d11_coupling = {d11_coupling} must be in [0, 2] (2 is physical)"
        ));
    }
    let arm = TwoLinkArm {
        m1_kg,
        m2_kg,
        l1_m,
        l2_m,
        lc1_m,
        lc2_m,
        j1_kgm2,
        j2_kgm2,
        g_m_s2,
        d11_coupling,
    };
    if joint.len() != JOINTS {
        return Err(format!(
            "plant.joint: {} entries, the arm has {JOINTS} joints",
            joint.len()
        ));
    }
    let m = joint[0].drive_torque_limit_nm.len();
    for (i, j) in joint.iter().enumerate() {
        let n = j.drive_torque_limit_nm.len();
        if n == 0 || n > MAX_DRIVES {
            return Err(format!(
                "plant.joint[{}].drive_torque_limit_nm: {n} drives, must be 1 to {MAX_DRIVES}",
                i + 1
            ));
        }
        if n != m {
            return Err(format!(
                "plant.joint[{}].drive_torque_limit_nm: {n} drives, but joint 1 has {m}; every joint needs the same count",
                i + 1
            ));
        }
        for (k, l) in j.drive_torque_limit_nm.iter().enumerate() {
            positive(
                &format!("plant.joint[{}].drive_torque_limit_nm[{}]", i + 1, k + 1),
                *l,
            )?;
        }
    }
    let mut faults = Vec::new();
    for (n, ft) in f.fault.iter().enumerate() {
        let at = format!("fault[{}]", n + 1);
        if ft.joint == 0 || ft.joint > JOINTS {
            return Err(format!("{at}.joint = {} must be 1 to {JOINTS}", ft.joint));
        }
        if ft.drive == 0 || ft.drive > m {
            return Err(format!("{at}.drive = {} must be 1 to {m}", ft.drive));
        }
        if !(ft.start_s >= 0.0 && ft.start_s.is_finite()) {
            return Err(format!("{at}.start_s = {} must be >= 0", ft.start_s));
        }
        if let Some(e) = ft.end_s
            && !(e > ft.start_s && e.is_finite())
        {
            return Err(format!("{at}.end_s = {e} must be > start_s"));
        }
        let need = |field: &str, v: Option<f64>| {
            v.ok_or_else(|| format!("{at}.{field} is required for kind = {:?}", ft.kind))
        };
        let extra = |field: &str, v: Option<f64>| match v {
            Some(_) => Err(format!(
                "{at}.{field} does not apply to kind = {:?}",
                ft.kind
            )),
            None => Ok(()),
        };
        let no_bits = || match ft.error_bits {
            Some(_) => Err(format!(
                "{at}.error_bits does not apply to kind = {:?}",
                ft.kind
            )),
            None => Ok(()),
        };
        let action = match ft.kind {
            FaultKindT::Stuck => {
                extra("effectiveness", ft.effectiveness)?;
                no_bits()?;
                let t = need("torque_nm", ft.torque_nm)?;
                finite(&format!("{at}.torque_nm"), &[t])?;
                FaultAction::Drive(FaultKind::Stuck { torque_nm: t })
            }
            FaultKindT::Loss => {
                extra("torque_nm", ft.torque_nm)?;
                no_bits()?;
                let k = need("effectiveness", ft.effectiveness)?;
                if !(0.0..1.0).contains(&k) {
                    return Err(format!("{at}.effectiveness = {k} must be in [0, 1)"));
                }
                FaultAction::Drive(FaultKind::LossOfEffectiveness { effectiveness: k })
            }
            FaultKindT::Frozen | FaultKindT::Idle | FaultKindT::Gone => {
                extra("torque_nm", ft.torque_nm)?;
                extra("effectiveness", ft.effectiveness)?;
                no_bits()?;
                match ft.kind {
                    FaultKindT::Frozen => FaultAction::Drive(FaultKind::StuckAtLast),
                    FaultKindT::Idle => FaultAction::Drive(FaultKind::Idle),
                    _ => FaultAction::Bus(CanFault::Gone),
                }
            }
            FaultKindT::Reported => {
                extra("torque_nm", ft.torque_nm)?;
                extra("effectiveness", ft.effectiveness)?;
                let bits = ft
                    .error_bits
                    .ok_or_else(|| format!("{at}.error_bits is required for kind = Reported"))?;
                if bits == 0 {
                    return Err(format!(
                        "{at}.error_bits = 0 must name at least one error bit"
                    ));
                }
                FaultAction::Bus(CanFault::Reported { error_bits: bits })
            }
        };
        faults.push(FaultSpec {
            joint: ft.joint - 1,
            drive: ft.drive - 1,
            action,
            start_s: ft.start_s,
            end_s: ft.end_s,
        });
    }
    for d in 0..m {
        for i in 0..JOINTS {
            let count = faults_on(&faults, i, d).count();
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
    let bus = build_bus(&f.bus, m, 1.0 / f.run.control_hz)?;
    let s = Scenario {
        name: f.name,
        source: String::new(),
        duration_s: f.run.duration_s,
        control_hz: f.run.control_hz,
        plant_substeps: f.run.plant_substeps,
        q0_rad: f.initial.q_rad,
        q_dot0_rad_s: f.initial.q_dot_rad_s,
        reference: Reference { joints: sin },
        controller,
        precision: c.precision,
        rbf,
        baseline_pd: f.baseline_pd,
        arm,
        drive_limits_nm: joint.into_iter().map(|j| j.drive_torque_limit_nm).collect(),
        faults,
        bus,
    };
    // The initial error must lie inside the funnel; the same check the controller makes.
    for (i, (e, j)) in s.e0_rad().iter().zip(&s.controller.joints).enumerate() {
        let b = j.bounds.sample(0.0);
        if !(b.lo < *e && *e < b.hi) {
            return Err(config_error_message(
                &ConfigError::InitialErrorOutsideBounds {
                    joint: i,
                    e_rad: *e,
                    lo_rad: b.lo,
                    hi_rad: b.hi,
                },
            ));
        }
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_paper_scenario_is_the_papers() {
        let s = Scenario::paper();
        assert_eq!(s.steps(), 20_000);
        assert_eq!(s.drives_per_joint(), 2);
        assert_eq!(s.controller, Config::paper(1e-3));
        assert_eq!(s.reference, Reference::paper());
        assert_eq!(s.arm, TwoLinkArm::paper());
        assert_eq!(s.faults.len(), 2);
        assert_eq!(
            s.faults[0].action,
            FaultAction::Drive(FaultKind::Stuck { torque_nm: -5.0 })
        );
        assert_eq!(s.faults[1].end_s, Some(10.0));
        assert_eq!(s.bus.node_ids, vec![vec![1, 2], vec![3, 4]]);
        let e0 = s.e0_rad();
        assert!((e0[0] - 0.2).abs() < 1e-15 && (e0[1] + 0.2).abs() < 1e-15);
    }
}
