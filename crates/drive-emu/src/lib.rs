//! The other end of the bus: emulated ODrive drives (CAN Simple, 0.6 layout) on the simulated arm.
//!
//! | module | what |
//! |---|---|
//! | [`odrive`] | one drive's protocol behaviour: axis state machine, watchdog, heartbeat, cyclic encoder reports, Estop |
//! | [`faults`] | faults a drive shows on the bus (reported error, gone from the bus) and bus faults (dropped, delayed frames) |
//! | [`sensing`] | what a report carries (quantised, noisy, late) and how a drive's torque follows its setpoint |
//! | [`motor`] | what a drive reports beside torque: current, bus, powers, temperatures, version |
//! | [`arm`] | [`EmulatedArm`]: every drive of every joint plus the plant (physical faults from `manipulator`) |
//!
//! A stuck drive on a real bus is usually *silent*: it keeps reporting CLOSED_LOOP with no error
//! while its torque is frozen. That is the physical `Stuck` fault of `manipulator`, which the
//! emulated drive does not reveal. The faults here are the ones a drive does reveal.
//!
//! Time is the caller's `now`; physics time starts at the first arming, and each joint is braked
//! while none of its drives is armed ([`EmulatedArm::brakes`]).
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod arm;
pub mod faults;
pub mod motor;
pub mod odrive;
pub mod sensing;

pub use arm::{ArmConfig, EmulatedArm};
pub use faults::{BusFaults, CanFault, CanFaultWindow, XorShift};
pub use motor::MotorModel;
pub use odrive::{AxisInputs, OdriveConfig, OdriveEmu, Telemetry};
pub use sensing::{Sensing, Sensors};
