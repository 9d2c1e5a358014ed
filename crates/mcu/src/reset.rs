//! Why the MCU started, and whether that allows control to start.
//!
//! A drive keeps the last torque it was given (ODrive ships with its own watchdog disabled), so a
//! controller that restarts on its own after a watchdog reset would bring up an arm whose state
//! nobody has looked at: the stop standards (IEC 60204-1 9.2.5.4, ISO 13849-1's restart
//! requirement) want a restart after a fault to be a deliberate act. So only a power-on or the
//! reset pin (an operator) starts control; after any other reset the firmware commands zero torque
//! and Estop to every drive and stays stopped until one of those.

/// The cause of the last reset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResetCause {
    /// Power-on (or power-down) reset.
    PowerOn,
    /// The reset pin (NRST): an operator, or a debugger.
    Pin,
    /// Brown-out: the supply sagged while running.
    Brownout,
    /// Software (SYSRESETREQ).
    Software,
    /// The independent watchdog: the control interrupt stopped feeding it.
    IndependentWatchdog,
    /// The window watchdog.
    WindowWatchdog,
    /// Low-power management (entering standby or stop when it is not allowed).
    LowPower,
    /// None of the flags was set.
    Unknown,
}

impl ResetCause {
    /// From the STM32F4's RCC_CSR (bits 25-31), most specific first: a watchdog reset also
    /// drives NRST low (PINRSTF), and a power-on also sets BORRSTF (RM0090 6.3.21).
    pub const fn from_stm32f4_csr(csr: u32) -> Self {
        const fn bit_of(csr: u32, n: u32) -> bool {
            csr >> n & 1 == 1
        }
        let c = csr;
        if bit_of(c, 30) {
            Self::WindowWatchdog
        } else if bit_of(c, 29) {
            Self::IndependentWatchdog
        } else if bit_of(c, 31) {
            Self::LowPower
        } else if bit_of(c, 28) {
            Self::Software
        } else if bit_of(c, 27) {
            Self::PowerOn
        } else if bit_of(c, 25) {
            Self::Brownout
        } else if bit_of(c, 26) {
            Self::Pin
        } else {
            Self::Unknown
        }
    }

    /// Whether control may start after this reset (power-on or the pin only).
    #[inline]
    pub const fn allows_start(self) -> bool {
        matches!(self, Self::PowerOn | Self::Pin)
    }

    /// For the log.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::PowerOn => "power-on",
            Self::Pin => "reset pin",
            Self::Brownout => "brown-out",
            Self::Software => "software reset",
            Self::IndependentWatchdog => "independent watchdog",
            Self::WindowWatchdog => "window watchdog",
            Self::LowPower => "low-power reset",
            Self::Unknown => "unknown",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_most_specific_flag_wins_and_only_power_on_or_the_pin_starts() {
        const PIN: u32 = 1 << 26;
        const BOR: u32 = 1 << 25;
        const POR: u32 = 1 << 27;
        const IWDG: u32 = 1 << 29;
        // What the reference manual says each reset leaves in RCC_CSR.
        let cases = [
            (POR | BOR | PIN, ResetCause::PowerOn, true),
            (PIN, ResetCause::Pin, true),
            (IWDG | PIN, ResetCause::IndependentWatchdog, false),
            (1 << 30 | PIN, ResetCause::WindowWatchdog, false),
            (1 << 28 | PIN, ResetCause::Software, false),
            (BOR | PIN, ResetCause::Brownout, false),
            (1 << 31 | PIN, ResetCause::LowPower, false),
            (0, ResetCause::Unknown, false),
        ];
        for (csr, cause, start) in cases {
            assert_eq!(ResetCause::from_stm32f4_csr(csr), cause);
            assert_eq!(cause.allows_start(), start, "{}", cause.as_str());
        }
    }
}
