//! The two seams every layer of the product shares, and nothing else: time and the bus.
//!
//! | module | what |
//! |---|---|
//! | [`time`] | [`Instant`], [`Duration`] (integer microseconds) and the drift-free [`Ticker`]; nothing here reads a clock |
//! | [`frame`] | [`RawFrame`]: a classic CAN frame by value, to and from any `embedded_can::Frame` |
//! | [`bus`] | the [`Bus`] trait (non-blocking receive and send), the `embedded-can` adapter [`CanBus`], and [`Wire`], two fixed frame queues joining two ends in memory |
//!
//! It is the leaf of the dependency graph: the control cycle (`cycle`) and the emulated drives
//! (`drive-emu`) meet here and in the protocol (`canproto`) without knowing each other. The
//! clock and the bus hardware belong to the shells (bxCAN and SysTick on the MCU, SocketCAN and
//! CLOCK_MONOTONIC on Linux); they hand their values across this seam.
//!
//! `no_std`, no `alloc`, no `unsafe`, no panics on input.
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod bus;
pub mod frame;
pub mod time;

pub use bus::{Bus, BusError, CanBus, QueueEnd, Wire};
pub use frame::RawFrame;
pub use time::{Duration, Instant, Ticker};
