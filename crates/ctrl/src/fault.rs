//! Faults the controller latches. They travel over CAN in later layers, so the codes are
//! explicit and never reused; 32+ are hard faults that force a zero command.

use core::fmt;

/// A latched controller fault. Cleared only by [`crate::Controller::reset`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Fault {
    /// A measurement, reference sample or time given to `step` was NaN or infinite.
    NonFiniteInput = 32,
    /// The controller's own state or output became non-finite (numerical blow-up).
    NonFiniteState = 33,
}

impl Fault {
    /// The wire code of this fault.
    pub const fn code(self) -> u8 {
        self as u8
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NonFiniteInput => f.write_str("non-finite input to the controller"),
            Self::NonFiniteState => f.write_str("controller state became non-finite"),
        }
    }
}

impl core::error::Error for Fault {}
