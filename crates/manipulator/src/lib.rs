//! The arm the controller drives: rigid-body dynamics, redundant drives with their faults, and a
//! fixed-step RK4 plant. This is the simulated world, not the controller: the controller reads
//! nothing from here but the measured q and q_dot.
//!
//! | module | what | paper |
//! |---|---|---|
//! | [`dynamics`] | `D(q) q_ddot + C(q, q_dot) q_dot + G(q) = tau` for J joints | \[1\], \[10\] |
//! | [`two_link`] | the paper's 2-link arm (section 4.2, corrections C2 and E7) | section 4.2 |
//! | [`fault`] | drive fault models: stuck (TLOE), loss of effectiveness, frozen, idle | \[12\]-\[14\] |
//! | [`drive`] | one drive: torque limit, scheduled faults, the torque it really delivers | \[11\], \[14\] |
//! | [`plant`] | J joints x M drives, joint torque = sum of drive torques, RK4 | \[11\], \[16\], \[19\] |
//! | [`error`] | [`PlantError`]: the field, value and rule of a rejected parameter or fault window | - |
//!
//! `no_std`, no `alloc`, generic over the scalar (`f32` on the MCU, `f64` on the host).
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod drive;
pub mod dynamics;
pub mod error;
pub mod fault;
pub mod plant;
pub mod two_link;

pub use drive::{Drive, MAX_FAULTS_PER_DRIVE};
pub use dynamics::Dynamics;
pub use error::PlantError;
pub use fault::{FaultKind, FaultWindow};
pub use plant::{Plant, PlantState, StepTorques};
pub use two_link::{TwoLinkArm, TwoLinkTerms};

/// The scalar the plant runs on (`f32` on the MCU, `f64` on the host): the workspace's one
/// scalar trait.
pub use scalar::Real;
