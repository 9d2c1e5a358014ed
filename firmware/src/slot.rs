//! A static's "not yet initialised" with an all-zero representation.
//!
//! In an `Option<T>`, the compiler may encode `None` in a niche of `T` (an enum or bool field)
//! with a non-zero byte; the static then needs an initial image, and the whole of it (5 KB of
//! control state on the STM32, 10 KB on QEMU) moves from .bss to .data, that is into flash.
//! An explicit zero tag keeps it in .bss.

/// Nothing yet, or the value.
#[repr(u8)]
#[allow(clippy::large_enum_variant)] // one static per board, built once in place
pub enum Slot<T> {
    /// Not yet initialised (tag 0).
    Empty = 0,
    /// Initialised.
    Full(T),
}

impl<T> Slot<T> {
    /// The value, if initialised.
    pub fn as_mut(&mut self) -> Option<&mut T> {
        match self {
            Self::Full(s) => Some(s),
            Self::Empty => None,
        }
    }

    /// The value, if initialised.
    #[allow(dead_code)] // the STM32 board only writes
    pub fn as_ref(&self) -> Option<&T> {
        match self {
            Self::Full(s) => Some(s),
            Self::Empty => None,
        }
    }
}
