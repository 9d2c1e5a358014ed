//! The control cycle: one period of the product, the same code on the MCU and on the host.
//!
//! ```text
//! tick (now, lateness) -> drain received frames -> per-drive state (feedback age, axis state,
//!   error bits, heartbeat age) -> q, q_dot of each joint from its freshest healthy drive
//!   -> law.step(t, q, q_dot) -> Set_Input_Torque v_i to every drive of joint i ([15])
//! ```
//!
//! It joins the controller ([`ctrl`]) and the drive protocol ([`canproto`]), which know nothing of
//! each other, and knows nothing of the clock or the bus hardware: the shell passes `now` and how
//! late the period started, and a [`Bus`] (bxCAN on the MCU, SocketCAN on Linux, an in-memory
//! [`seam::Wire`] in the closed loop and the tests).
//!
//! | module | what |
//! |---|---|
//! | [`law`] | the one adapter from the controllers to the cycle: [`ControlLaw`], [`PaperLaw`], [`PdLaw`], [`Funnel`] |
//! | [`drives`] | per-drive feedback state and health |
//! | [`isolation`] | which drive failed, from its Get_Torques reports: [`TorqueMonitor`] |
//! | [`joint_check`] | which drive failed when its reports hide it: a joint-level trigger and a zero-sum excitation |
//! | [`allocation`] | a joint's torque over the drives that follow their commands |
//! | [`control`] | the [`Cycle`] state machine: start-up, running, safe stop |
//!
//! Time ([`Instant`], [`Duration`]) and the bus ([`Bus`]) are `seam`'s.
//!
//! Safety behaviour: a drive that reports errors or goes silent is flagged and its feedback is
//! not used; when a joint has no fresh feedback left, the controller latches a fault, or a period
//! starts too late, the cycle commands zero torque, sends Estop to every drive and stays stopped.
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod allocation;
pub mod control;
pub mod drives;
pub mod isolation;
pub mod joint_check;
pub mod law;

pub use control::{
    Cycle, CycleConfig, CycleFault, CycleReport, FunnelPolicy, OnOutside, Phase, Recovery,
};
pub use drives::{DriveHealth, DriveState, FeedbackLimits};
pub use isolation::{FailureKind, IsolationConfig, IsolationEvent, TorqueMonitor};
pub use joint_check::{AbortReason, Again, CheckEvent, JointCheckConfig, JointChecks};
pub use law::{ControlLaw, Funnel, GravityModel, LawOutput, PaperLaw, PdLaw};
pub use seam::{Bus, Duration, Instant};
