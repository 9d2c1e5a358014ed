//! What both boards run: the controller of the scenario the firmware was built from (f32, J = 2,
//! an N-node grid) behind the crates' one law adapter (`cycle::PaperLaw`, the same code the host
//! runs), inside the control cycle, driven by a 1 kHz interrupt. Boards differ only in where
//! frames come from and go to, the clock, and the log backend.
//!
//! The configuration is [`config`], written at build time from the scenario file named by
//! `FIRMWARE_SCENARIO` (default `scenarios/paper.toml`) by `build.rs`.

use canproto::NodeId;
use ctrl::{ConfigError, Controller, GridBasis};
use cycle::{CycleConfig, CycleReport, IsolationEvent, PaperLaw};
use seam::Duration;

/// The scenario's configuration, written by `build.rs` (see `scenario::firmware`).
#[allow(clippy::all)] // generated code
pub mod config {
    include!(concat!(env!("OUT_DIR"), "/scenario.rs"));
}

pub use config::M;

/// Control period.
pub const PERIOD: Duration = Duration::from_micros(config::PERIOD_US);
/// Joints.
pub const J: usize = 2;
/// Capacity of each frame queue (interrupt <-> cycle).
pub const QUEUE: usize = 32;

/// The law: the scenario's controller in f32 on the tick clock (no f64 on the MCU).
pub type Law = PaperLaw<f32, J, { config::N }>;

/// The scenario's controller; `e0_rad` is the initial error it is checked against.
///
/// # Errors
/// An invalid configuration (never: `build.rs` validated it with the same constructors).
pub fn law(e0_rad: [f32; J]) -> Result<Law, ConfigError> {
    let basis = GridBasis::new(
        &config::RBF_LEVELS.map(|x| x as f32),
        config::RBF_WIDTH as f32,
    )?;
    Ok(PaperLaw::new(
        Controller::new(config::CONTROLLER.cast::<f32>(), basis, e0_rad)?,
        &config::REFERENCE,
    ))
}

/// The bounds of every joint, in f32 (the QEMU board judges the plant against them).
#[cfg(feature = "qemu")]
pub fn bounds() -> [ctrl::BoundParams<f32>; J] {
    config::CONTROLLER.cast::<f32>().joints.map(|j| j.bounds)
}

fn node(id: u8) -> NodeId {
    NodeId::new(id).unwrap_or_else(|| unreachable!("node ids are validated below 64"))
}

/// The node id of drive j of joint i.
pub fn nodes() -> [[NodeId; M]; J] {
    config::NODES.map(|r| r.map(node))
}

/// The cycle's configuration.
pub fn cycle_config() -> CycleConfig<J, M> {
    CycleConfig {
        nodes: nodes(),
        encoder_max_age: Duration::from_micros(config::ENCODER_MAX_AGE_US),
        heartbeat_timeout: Duration::from_millis(config::HEARTBEAT_TIMEOUT_MS),
        startup_timeout: Duration::from_millis(config::STARTUP_TIMEOUT_MS),
        max_lateness: Duration::from_micros(config::MAX_LATENESS_US),
        retry: Duration::from_millis(config::HEARTBEAT_MS),
        torque_limit_nm: config::DRIVE_LIMITS_NM,
        feedback: config::FEEDBACK,
        funnel: config::FUNNEL,
        feedback_hold: Duration::from_micros(config::FEEDBACK_HOLD_US),
        encoder_latency: Duration::from_micros(config::ENCODER_LATENCY_US),
        recovery: config::RECOVERY,
        isolation: config::ISOLATION,
        joint_check: config::JOINT_CHECK,
    }
}

/// The torque monitors' events of a period, one log line each (after the period's work: the
/// formatting is not part of the control cycle).
pub fn log_isolation<T>(report: &CycleReport<T, J, M>) {
    let nodes = config::NODES;
    for (i, row) in report.isolation.iter().enumerate() {
        for (j, e) in row.iter().enumerate() {
            let (joint, drive, node) = (i + 1, j + 1, nodes[i][j]);
            match e {
                Some(IsolationEvent::Flagged(k @ cycle::FailureKind::Hidden { .. })) => log::warn!(
                    "joint {joint} drive {drive} (node {node}) named by its joint's check: {k}"
                ),
                Some(IsolationEvent::Flagged(k)) => log::warn!(
                    "joint {joint} drive {drive} (node {node}) departs from its commands: {k}"
                ),
                Some(IsolationEvent::Reclassified(k)) => log::warn!(
                    "joint {joint} drive {drive} (node {node}) looks, with more reports, {k}"
                ),
                Some(IsolationEvent::Cleared) => log::info!(
                    "joint {joint} drive {drive} (node {node}) follows its commands again"
                ),
                None => {}
            }
        }
    }
    for (i, c) in report.checks.iter().enumerate() {
        if let Some(c) = c {
            log::info!("joint {} check: {c}", i + 1);
        }
    }
}
