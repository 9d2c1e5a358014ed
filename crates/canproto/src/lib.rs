//! The drive protocol: ODrive "CAN Simple" on classic CAN, 11-bit ids `node_id << 5 | cmd_id`,
//! little-endian payloads, ODrive firmware 0.6 layout. It knows nothing of the controller.
//!
//! | module | what |
//! |---|---|
//! | [`frame`] | [`RawFrame`]: a classic CAN frame by value, and its conversion to and from any `embedded_can::Frame` |
//! | [`id`] | [`NodeId`], [`CmdId`], composing and splitting the 11-bit identifier |
//! | [`odrive`] | [`Message`]: every frame in use, `parse` / `emit`; axis states and error bits |
//! | [`protocol`] | [`DriveProtocol`]: the protocol-neutral seam (commands out, events in), so CiA 402 can follow |
//!
//! Bad bytes are values, never panics: [`Message::parse`] returns a [`DecodeError`] for an unknown
//! command, a wrong length, an extended or remote frame. `emit` cannot fail: every message fits
//! in 8 bytes by construction.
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
#![doc(test(attr(deny(unused_must_use))))]

pub mod frame;
pub mod id;
pub mod odrive;
pub mod protocol;

pub use frame::RawFrame;
pub use id::{CmdId, NodeId};
pub use odrive::{AxisState, DecodeError, Message, axis_error};
pub use protocol::{DriveCommand, DriveEvent, DriveProtocol, OdriveCanSimple};
