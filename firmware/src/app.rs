//! What both boards run: the paper's controller (f32, J = 2, N = 256 grid) behind the crates'
//! one law adapter (`cycle::PaperLaw`, the same code the host runs), inside the control cycle,
//! driven by a 1 kHz interrupt. Boards differ only in where frames come from and go to, the
//! clock, and the log backend.

use canproto::NodeId;
use ctrl::{Config, ConfigError, Controller, GridBasis, Reference};
use cycle::{CycleConfig, PaperLaw};
use seam::Duration;

/// Control period.
pub const PERIOD: Duration = Duration::from_millis(1);
/// Joints.
pub const J: usize = 2;
/// Drives per joint.
pub const M: usize = 2;
/// Capacity of each frame queue (interrupt <-> cycle).
pub const QUEUE: usize = 32;

/// The law: the paper's controller in f32 on the tick clock (no f64 on the MCU).
pub type Law = PaperLaw<f32, J, 256>;

/// The paper's controller; `e0_rad` is the initial error it is checked against.
///
/// # Errors
/// An invalid configuration (never for the built-in one; checked by the host tests).
pub fn law(e0_rad: [f32; J]) -> Result<Law, ConfigError> {
    Ok(PaperLaw::new(
        Controller::new(
            Config::paper(PERIOD.as_secs_f64()),
            GridBasis::paper(),
            e0_rad,
        )?,
        &Reference::paper(),
    ))
}

/// The node ids of the drives (joint i, drive j), as in `scenarios/paper.toml`.
pub const NODES: [[u8; M]; J] = [[1, 2], [3, 4]];

fn node(id: u8) -> NodeId {
    NodeId::new(id).unwrap_or_else(|| unreachable!("ids below 64"))
}

/// The cycle's timing, as in `scenarios/paper.toml`.
pub fn cycle_config() -> CycleConfig<J, M> {
    CycleConfig {
        nodes: NODES.map(|r| r.map(node)),
        encoder_max_age: Duration::from_millis(3),
        heartbeat_timeout: Duration::from_millis(350),
        startup_timeout: Duration::from_millis(1000),
        max_lateness: Duration::from_micros(500),
        retry: Duration::from_millis(100),
    }
}
