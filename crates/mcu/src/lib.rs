//! The firmware's board-independent supervision, between the registers and the control cycle.
//! The boards (`firmware/src/board/`) read their registers and hand the values here; everything
//! that decides is in this crate, so it is tested on the host and run on the target alike.
//!
//! | module | what | on the STM32F405 | on QEMU mps2-an386 |
//! |---|---|---|---|
//! | [`clock`] | [`PeriodClock`]: the period's deadline and its true lateness from a free-running 32-bit counter; an overrun of several periods is seen as what it is | DWT CYCCNT, 168 MHz | CMSDK TIMER0, 25 MHz |
//! | [`tx_queue`] | [`TxQueue`]: frames waiting for a mailbox; stop frames first, commands superseded by newer ones | CAN1 TX interrupt | - |
//! | [`can_health`] | [`CanHealth`]: error active / warning / passive / bus-off from the error counters, counted, with the bus-off flapping limit | CAN1 SCE interrupt, ESR | an injected bus-off |
//! | [`reset`] | [`ResetCause`]: why the MCU started, and whether that allows control to start | RCC_CSR | a marker in uninitialised RAM |
//!
//! These are not in the paper: they are what keeps the paper's law honest on a real MCU (its
//! period, eq. \[49\]'s command reaching the drives, and the stop when either fails).
//!
//! `no_std`, no `alloc`, no `unsafe`, no panics on input.
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod can_health;
pub mod clock;
pub mod reset;
pub mod tx_queue;

pub use can_health::{CanHealth, CanHealthConfig, ErrorLevel, ErrorSample, LastError, Verdict};
pub use clock::{FreeRunning, PeriodClock, Tick};
pub use reset::ResetCause;
pub use tx_queue::TxQueue;
