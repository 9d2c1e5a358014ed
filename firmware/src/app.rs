//! The application both boards run: the paper's controller (f32, J = 2, N = 256 grid) inside the
//! control cycle, driven by a 1 kHz interrupt. Boards differ only in where frames come from and
//! go to, the clock, and the log backend.

use canproto::NodeId;
use ctrl::{Config, ConfigError, Controller, GridBasis, Reference, TickReference};
use cycle::{ControlLaw, CycleConfig, Duration, LawOutput};

/// Control period.
pub const PERIOD: Duration = Duration::from_millis(1);
/// Joints.
pub const J: usize = 2;
/// Drives per joint.
pub const M: usize = 2;
/// Capacity of each frame queue (interrupt <-> cycle).
pub const QUEUE: usize = 32;

/// The paper's controller in f32 following the paper's reference, sampled from integer
/// microseconds (no f64 on the MCU).
pub struct Law {
    controller: Controller<f32, J, 256>,
    reference: TickReference<f32, J>,
}

impl Law {
    /// The paper's controller; `e0_rad` is the initial error it is checked against.
    ///
    /// # Errors
    /// An invalid configuration (never for the built-in one; checked by the host tests).
    pub fn paper(e0_rad: [f32; J]) -> Result<Self, ConfigError> {
        Ok(Self {
            controller: Controller::new(
                Config::paper(PERIOD.as_secs_f64()),
                GridBasis::paper(),
                e0_rad,
            )?,
            reference: Reference::paper().ticked(),
        })
    }

    /// The reference.
    #[cfg(feature = "qemu")]
    pub fn reference(&self) -> &TickReference<f32, J> {
        &self.reference
    }

    /// The controller's bounds configuration, for checks.
    #[cfg(feature = "qemu")]
    pub fn config(&self) -> &Config<f32, J> {
        self.controller.config()
    }
}

impl ControlLaw<J> for Law {
    fn step(&mut self, t: Duration, q: &[f32; J], q_dot: &[f32; J]) -> LawOutput<J> {
        let t_us = t.as_micros();
        let r = self.reference.sample_us(t_us);
        // The bounds only need t to saturate their exponential: f32 seconds are plenty.
        let out = self.controller.step(t_us as f32 * 1e-6, q, q_dot, &r);
        LawOutput {
            command_nm: out.command_nm,
            fault: out.fault,
            h_hat: out.joints.map(|d| d.h_hat_nm),
            lambda_hat: out.joints.map(|d| d.lambda_hat),
            // |W_hat| costs a pass over the weights; the MCU does not spend it every period.
            w_norm: [f32::NAN; J],
        }
    }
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
