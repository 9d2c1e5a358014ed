//! The drive protocol: ODrive "CAN Simple" on classic CAN, 11-bit ids `node_id << 5 | cmd_id`,
//! little-endian payloads, ODrive firmware 0.6 layout. It knows nothing of the controller.
//!
//! | module | what |
//! |---|---|
//! | [`id`] | [`NodeId`], [`CmdId`], composing and splitting the 11-bit identifier |
//! | [`odrive`] | [`Message`]: every frame in use, `parse` / `emit`; axis states and error bits |
//! | [`protocol`] | [`DriveProtocol`]: the protocol-neutral seam (commands out, events in), so CiA 402 can follow |
//! | [`meter`] | [`BusMeter`]: frames by command id and the worst-case bits they occupy |
//! | [`stuffing`] | [`exact_bits`]: the bits a frame really occupies (CRC-15 and its stuff bits) |
//!
//! Frames are `seam`'s [`RawFrame`] (re-exported here): the codec works on values, never on a bus.
//!
//! Bad bytes are values, never panics: [`Message::parse`] returns a [`DecodeError`] for an unknown
//! command or a wrong length (extended and remote frames never become a [`RawFrame`]). `emit`
//! cannot fail: every message fits in 8 bytes by construction.
//!
//! ```
//! use canproto::{Message, NodeId, RawFrame};
//!
//! let node = NodeId::new(3).unwrap();
//! let frame = Message::SetInputTorque { torque_nm: -1.5 }.emit(node);
//! assert_eq!(frame.id(), 3 << 5 | 0x00E);
//! assert_eq!(Message::parse(&frame), Ok((node, Message::SetInputTorque { torque_nm: -1.5 })));
//! ```
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]
#![forbid(unsafe_code)]
#![doc(test(attr(deny(unused_must_use))))]

pub mod id;
pub mod meter;
pub mod odrive;
pub mod protocol;
pub mod stuffing;

pub use id::{CmdId, NodeId};
pub use meter::BusMeter;
pub use odrive::{AxisState, DecodeError, Message, Version, axis_error, procedure_result};
pub use protocol::{DriveCommand, DriveEvent, DriveProtocol, OdriveCanSimple};
pub use seam::RawFrame;
pub use stuffing::exact_bits;
