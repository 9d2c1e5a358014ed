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

mod file;
pub mod firmware;

use std::fmt;
use std::path::Path;

use ctrl::{Config, ConfigError, Reference};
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

/// What a run can hold: the bounds every scenario is checked against before anything runs or is
/// allocated (the README's scenario table states them).
pub mod limits {
    /// Longest simulated time, s (24 h; the soaks run 8 h).
    pub const MAX_DURATION_S: f64 = 86_400.0;
    /// Highest control rate, Hz (a 50 us period).
    pub const MAX_CONTROL_HZ: f64 = 20_000.0;
    /// Most RK4 plant steps per control period.
    pub const MAX_PLANT_SUBSTEPS: u32 = 1_000;
    /// Highest plant rate, Hz (control rate x substeps).
    pub const MAX_PLANT_HZ: f64 = 1_000_000.0;
    /// Largest scenario file, bytes (the shipped ones are 5-7 KB).
    pub const MAX_FILE_BYTES: u64 = 1 << 20;
    /// Longest scenario name (it names the default output folder).
    pub const MAX_NAME_CHARS: usize = 64;
    /// Longest time key of `[bus]` and `[funnel]`, ms (10 minutes).
    pub const MAX_BUS_MS: u64 = 600_000;
    /// Longest `[bus]` time key in microseconds (1 s).
    pub const MAX_BUS_US: u64 = 1_000_000;
    /// Highest encoder report rate, Hz.
    pub const MAX_ENCODER_HZ: f64 = 20_000.0;
    /// Bit rate range, bit/s (classic CAN).
    pub const BITRATE_BPS: (u32, u32) = (10_000, 1_000_000);
    /// Longest message quoted back from a file (a 100 MB value is not echoed whole).
    pub const MAX_MESSAGE_CHARS: usize = 300;
}

/// The text of a file of at most [`limits::MAX_FILE_BYTES`] (`what`: "a scenario file", "a
/// campaign spec"), its size checked before the read: a huge file is a mistake, and is not read.
///
/// # Errors
/// The message: unreadable, or too large.
pub fn read_limited(path: &Path, what: &str) -> Result<String, String> {
    let len = std::fs::metadata(path)
        .map_err(|e| format!("cannot read: {e}"))?
        .len();
    if len > limits::MAX_FILE_BYTES {
        return Err(format!(
            "{len} bytes; {what} is at most {} bytes",
            limits::MAX_FILE_BYTES
        ));
    }
    std::fs::read_to_string(path).map_err(|e| format!("cannot read: {e}"))
}

/// `message` cut to [`limits::MAX_MESSAGE_CHARS`] characters, saying how much was left out.
pub fn cut_message(message: &str) -> String {
    let max = limits::MAX_MESSAGE_CHARS;
    match message.char_indices().nth(max) {
        None => message.to_string(),
        Some((end, _)) => format!(
            "{} ... ({} more bytes)",
            &message[..end],
            message.len() - end
        ),
    }
}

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

/// The RBF layout, the `[rbf]` table.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, tag = "layout", rename_all = "lowercase")]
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
    /// A physical fault whose drive's Torque_Estimate reports its command, not what it delivers
    /// (`estimate = "command"`).
    pub hides_torque: bool,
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

    /// The bus-visible fault window, if this is one, or the window in which a physical fault's
    /// drive hides it from its estimate.
    pub fn can_window(&self) -> Option<CanFaultWindow> {
        let fault = match self.action {
            FaultAction::Bus(fault) => fault,
            FaultAction::Drive(_) if self.hides_torque => CanFault::HidesTorque,
            FaultAction::Drive(_) => return None,
        };
        Some(CanFaultWindow {
            fault,
            start_s: self.start_s,
            end_s: self.end_s,
        })
    }
}

/// What each joint's encoders can plausibly report, the `[feedback]` table (one entry per
/// joint in each list); the cycle drops and counts reports outside it.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeedbackSpec {
    /// `[min, max]` position of each joint, rad.
    pub position_range_rad: [[f64; 2]; JOINTS],
    /// Top speed of each joint, rad/s.
    pub max_speed_rad_s: [f64; JOINTS],
    /// Slack on the position step between two reports of a drive, beyond what the top speed
    /// allows, rad.
    pub max_jump_rad: [f64; JOINTS],
}

/// What the cycle does when a joint's error leaves its bounds, the `[funnel]` table.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FunnelSpec {
    /// `"stop"` (controlled stop), `"reinit"` (re-initialise that joint's funnel) or `"continue"`
    /// (count and go on: for comparing controllers).
    pub on_outside: OnOutsideSpec,
    /// How long the controlled stop holds before zero torque and Estop, ms.
    pub hold_ms: u64,
    /// Hold stiffness of each drive of joint i, Nm/rad.
    pub hold_kp_nm_rad: [f64; JOINTS],
    /// Hold damping of each drive of joint i, Nm s/rad.
    pub hold_kd_nm_s_rad: [f64; JOINTS],
}

/// `[funnel] on_outside`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnOutsideSpec {
    /// Controlled stop.
    Stop,
    /// Re-initialise the funnel.
    Reinit,
    /// Count and go on.
    Continue,
}

impl FunnelSpec {
    /// Without a `[funnel]` table: stop at once (no hold: a hold needs gains for the arm).
    pub const STOP_AT_ONCE: Self = Self {
        on_outside: OnOutsideSpec::Stop,
        hold_ms: 0,
        hold_kp_nm_rad: [0.0; JOINTS],
        hold_kd_nm_s_rad: [0.0; JOINTS],
    };
}

/// Which drive failed and what the cycle does with it, the `[isolation]` table (the cycle's
/// `IsolationConfig`); every key optional, the cycle's defaults where absent: report only.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IsolationSpec {
    /// A departure of a drive's torque estimate from its commands of this many Nm is a failure.
    pub departure_nm: f64,
    /// So is one of this fraction of the command (0 to 1).
    pub departure_frac: f64,
    /// No departure below this is a failure, Nm (the estimate's resolution).
    pub floor_nm: f64,
    /// Reports in a row beyond the threshold before a drive is flagged.
    pub persistence: u8,
    /// Reports in a row within it before the flag clears.
    pub clear_reports: u8,
    /// Move a flagged drive's share onto its joint's healthy drives (false: report only, the
    /// paper's compensation alone). `host-sim --isolation on|off` overrides it.
    pub reallocate: bool,
    /// The torque an isolated drive is commanded, Nm (above the floor, within every limit).
    pub probe_nm: f64,
    /// How long a drive entering the share takes to reach its full weight, ms.
    pub transfer_ms: u64,
    /// Re-allocating, a flagged drive is sent IDLE instead of the probe, and re-armed for a
    /// trial after this hold, ms (absent: the probe).
    pub idle_hold_ms: Option<u64>,
}

/// A value of each joint: in a file, one number for every joint (`1.0`) or a list of one per
/// joint (`[12.0, 2.0]`); a list of another length is an error, not cut or padded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PerJoint(pub [f64; JOINTS]);

impl PerJoint {
    /// The same value on every joint.
    pub fn uniform(&self) -> bool {
        self.0.iter().all(|v| v.to_bits() == self.0[0].to_bits())
    }
}

impl fmt::Display for PerJoint {
    /// As a file would write it: one number if every joint has it, else the list.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.uniform() {
            return write!(f, "{}", self.0[0]);
        }
        f.write_str("[")?;
        for (i, v) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{v}")?;
        }
        f.write_str("]")
    }
}

impl<'de> Deserialize<'de> for PerJoint {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = PerJoint;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "a number, or a list of {JOINTS} numbers (one per joint)")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<PerJoint, E> {
                Ok(PerJoint([v; JOINTS]))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<PerJoint, E> {
                Ok(PerJoint([v as f64; JOINTS]))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<PerJoint, E> {
                Ok(PerJoint([v as f64; JOINTS]))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<PerJoint, A::Error> {
                let mut out = [0.0; JOINTS];
                let mut n = 0;
                while let Some(v) = seq.next_element::<f64>()? {
                    if n < JOINTS {
                        out[n] = v;
                    }
                    n += 1;
                }
                if n == JOINTS {
                    Ok(PerJoint(out))
                } else {
                    Err(serde::de::Error::invalid_length(n, &self))
                }
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// The joint check, the `[joint_check]` table (the cycle's `JointCheckConfig`, its times in ms of
/// the control period's clock): a joint whose tracking error jumps gets a zero-sum excitation
/// across its drives, which names a drive that does not deliver what it reports. Every key
/// optional; off where absent.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JointCheckSpec {
    /// Trigger and test (false: the drives' estimates alone). `host-sim --joint-check on|off`
    /// overrides it.
    pub enabled: bool,
    /// A test starts when |e| passes this times its largest over `baseline_ms` before the last
    /// sixteenth of it (> 1) ...
    pub trigger_factor: f64,
    /// ... and this, rad.
    pub trigger_floor_rad: f64,
    /// The span of the trigger's baseline, ms (at least sixteen periods).
    pub baseline_ms: f64,
    /// d: what each drive of the tested pair gets, + and -, on top of its command, Nm; one
    /// value for every joint or one per joint.
    pub excitation_nm: PerJoint,
    /// One of the test's eight halves, ms (at least three periods); one value for every joint
    /// or one per joint.
    pub half_ms: PerJoint,
    /// From a command to its effect in the velocity feedback, ms (below a half).
    pub lag_ms: f64,
    /// The response names a drive beyond this many standard errors ...
    pub t_crit: f64,
    /// ... at once from this many on; below, if a second test run at once points at the same
    /// drive (0: always at once; for a bus that loses or delays command frames).
    pub confirm_below_t: f64,
    /// ... and beyond this, rad/s^2.
    pub min_response_rad_s2: f64,
    /// After a test, how long before its joint can trigger again, ms.
    pub holdoff_ms: f64,
    /// How long an isolated drive waits for its next test, ms.
    pub retest_ms: f64,
    /// Passed tests in a row that re-admit it.
    pub clear_tests: u8,
    /// A joint untested this long is tested without a trigger, ms (0: never).
    pub self_test_ms: f64,
}

impl Default for JointCheckSpec {
    /// The cycle's `JointCheckConfig::DEFAULT` at 1 kHz.
    fn default() -> Self {
        Self {
            enabled: false,
            trigger_factor: 1.5,
            trigger_floor_rad: 0.002,
            baseline_ms: 1000.0,
            excitation_nm: PerJoint([1.0; JOINTS]),
            half_ms: PerJoint([6.0; JOINTS]),
            lag_ms: 1.0,
            t_crit: 10.0,
            confirm_below_t: 0.0,
            min_response_rad_s2: 0.1,
            holdoff_ms: 500.0,
            retest_ms: 1000.0,
            clear_tests: 2,
            self_test_ms: 0.0,
        }
    }
}

/// `[joint_check]`'s times in control periods, as the cycle counts them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct JointCheckPeriods {
    /// One bucket of the baseline (`baseline_ms` over the cycle's 16 buckets).
    pub bucket: u64,
    /// One half of each joint's excitation.
    pub half: [u64; JOINTS],
    /// From a command to its effect in the velocity feedback.
    pub lag: u64,
    /// Between tests of a joint.
    pub holdoff: u64,
    /// Between tests of an isolated drive.
    pub retest: u64,
    /// A joint untested this long is tested (0: never).
    pub self_test: u64,
}

impl JointCheckSpec {
    /// The buckets of the cycle's baseline (`cycle::joint_check`).
    pub const BUCKETS: u64 = 16;

    /// `ms` in control periods of `dt_s`, rounded.
    pub fn periods(ms: f64, dt_s: f64) -> u64 {
        (ms * 1e-3 / dt_s).round().max(0.0) as u64
    }

    /// Every time of the table in control periods of `dt_s`: the one conversion, for the host's
    /// configuration, the firmware's and the checks of the file.
    pub fn periods_of(&self, dt_s: f64) -> JointCheckPeriods {
        let p = |ms: f64| Self::periods(ms, dt_s);
        JointCheckPeriods {
            bucket: p(self.baseline_ms) / Self::BUCKETS,
            half: self.half_ms.0.map(p),
            lag: p(self.lag_ms),
            holdoff: p(self.holdoff_ms),
            retest: p(self.retest_ms),
            self_test: p(self.self_test_ms),
        }
    }
}

impl Default for IsolationSpec {
    /// The cycle's `IsolationConfig::DEFAULT`.
    fn default() -> Self {
        Self {
            departure_nm: 2.0,
            departure_frac: 0.1,
            floor_nm: 0.1,
            persistence: 1,
            clear_reports: 10,
            reallocate: false,
            probe_nm: 0.5,
            transfer_ms: 50,
            idle_hold_ms: None,
        }
    }
}

impl BusSpec {
    /// The reports the cycle does not use, as ODrive names their rates
    /// (`axis0.config.can.{name}_msg_rate_ms`) with their intervals, ms (0: off): Get_Iq,
    /// Get_Temperature, Get_Bus_Voltage_Current, Get_Powers, in that order.
    pub fn telemetry_ms(&self) -> [(&'static str, u64); 4] {
        [
            ("iq", self.iq_ms),
            ("temperature", self.temperature_ms),
            ("bus_voltage", self.bus_voltage_ms),
            ("powers", self.powers_ms),
        ]
    }
}

/// The drives on the bus and the cycle's timing, the `[bus]` table.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusSpec {
    /// Node id of drive j of joint i.
    pub node_ids: Vec<Vec<u8>>,
    /// Bit rate, bit/s (for the load figure).
    pub bitrate_bps: u32,
    /// Encoder report rate of each drive, Hz; the drives of a joint take turns.
    pub encoder_hz: f64,
    /// Heartbeat interval, ms.
    pub heartbeat_ms: u64,
    /// Get_Torques interval of each drive, ms (`torques_msg_rate_ms`; default 0: off, as on
    /// ODrive); the drives take turns.
    #[serde(default)]
    pub torques_ms: u64,
    /// Get_Error interval of each drive, ms (`error_msg_rate_ms`; default 0: off).
    #[serde(default)]
    pub error_ms: u64,
    /// Get_Iq interval of each drive, ms (`iq_msg_rate_ms`; default 0: off). This and the
    /// three below are not used by the cycle: what an operator's tools would see on the bus.
    #[serde(default)]
    pub iq_ms: u64,
    /// Get_Temperature interval, ms (`temperature_msg_rate_ms`; default 0: off).
    #[serde(default)]
    pub temperature_ms: u64,
    /// Get_Bus_Voltage_Current interval, ms (`bus_voltage_msg_rate_ms`; default 0: off).
    #[serde(default)]
    pub bus_voltage_ms: u64,
    /// Get_Powers interval, ms (`powers_msg_rate_ms`; default 0: off).
    #[serde(default)]
    pub powers_ms: u64,
    /// Drive watchdog timeout, ms.
    pub watchdog_ms: u64,
    /// Encoder reports older than this are not used by the cycle, ms.
    pub encoder_max_age_ms: f64,
    /// With no fresh report (lost frames) a joint runs on its last accepted one, extrapolated,
    /// up to this age before the cycle stops with NoFeedback, ms (>= `encoder_max_age_ms`;
    /// default: `encoder_max_age_ms`, no hold).
    #[serde(default)]
    pub feedback_hold_ms: Option<f64>,
    /// How old a drive's measurement is when its report goes on the bus, us (default 0): counted
    /// in the age of every report the cycle judges.
    #[serde(default)]
    pub encoder_latency_us: u64,
    /// Recovery requests sent to a drive that left control and is back on the bus, one set
    /// per heartbeat interval (default 0: never).
    #[serde(default)]
    pub recovery_attempts: u8,
    /// How long a drive that came back must be healthy before it is used again, ms (default
    /// 500).
    #[serde(default = "default_settle_ms")]
    pub recovery_settle_ms: u64,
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

fn default_settle_ms() -> u64 {
    500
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
    /// Plausible feedback.
    pub feedback: FeedbackSpec,
    /// What the drives' reports carry and how their torque follows the setpoint (`[sensing]`;
    /// exact and instantaneous when absent).
    pub sensing: drive_emu::Sensing,
    /// What the cycle does when an error leaves its bounds (`[funnel]`).
    pub funnel: FunnelSpec,
    /// Which drive failed, and re-allocation (`[isolation]`).
    pub isolation: IsolationSpec,
    /// Which drive failed when its reports hide it (`[joint_check]`).
    pub joint_check: JointCheckSpec,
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
        let text = read_limited(path, "a scenario file").map_err(|message| ScenarioError {
            source: source.clone(),
            message,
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
            message: cut_message(&message),
        };
        let table: toml::Table =
            toml::from_str(text).map_err(|e| err(e.to_string().trim_end().to_string()))?;
        file::check_lengths(&table).map_err(err)?;
        let f: file::File =
            toml::from_str(text).map_err(|e| err(e.to_string().trim_end().to_string()))?;
        f.build()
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

/// Maps a controller validation error to the scenario's field names.
pub fn config_error_message(e: &ConfigError) -> String {
    match *e {
        ConfigError::OutOfRange {
            joint: Some(j),
            field,
            value,
            rule,
        } => match field.strip_prefix("reference.") {
            Some(f) => format!("reference[{}].{f} = {value} {rule}", j + 1),
            None => format!("controller.joint[{}].{field} = {value} {rule}", j + 1),
        },
        ConfigError::OutOfRange {
            joint: None,
            field,
            value,
            rule,
        } if field.starts_with("rbf.") => format!("{field} = {value} {rule}"),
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
            "rbf.levels: {levels} levels on {dims} inputs make {levels}^{dims} nodes; this build supports grids of 1, 2 or 3 levels (not {nodes} nodes)"
        ),
    }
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
