//! The CAN controller's error state, as ISO 11898-1 defines it, from the error counters the
//! controller keeps (bxCAN's ESR: TEC, REC, the warning / passive / bus-off flags and the last
//! error code), sampled in its status-change interrupt and once per period.
//!
//! - **Error active** (TEC and REC below 96), **warning** (either at 96 or more), **error
//!   passive** (either at 128 or more: the node may no longer signal errors with a dominant
//!   flag), **bus-off** (TEC past 255: the node has left the bus, sends nothing, and the drives
//!   hear none of the commands).
//! - Recovery from bus-off is the controller's own: bxCAN's automatic bus-off management (ABOM,
//!   which the board sets) rejoins after 128 occurrences of 11 recessive bits (1.4 ms at
//!   1 Mbit/s on an idle bus). Frames waiting in the [`TxQueue`](crate::TxQueue) then go out,
//!   newest command per id, stops first.
//! - A bus that keeps going off is broken (a short, a missing terminator, a babbling node): after
//!   [`CanHealthConfig::max_bus_off`] bus-offs within [`CanHealthConfig::window`] the monitor
//!   gives up ([`Verdict::GiveUp`]) and the board stops the cycle. A single bus-off longer than
//!   the cycle's feedback hold stops it anyway, with `NoFeedback`.

use seam::{Duration, Instant};

/// bxCAN's last error code (ESR.LEC).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LastError {
    /// No error since the code was last cleared.
    None,
    /// Stuff error (six equal bits in a row).
    Stuff,
    /// Form error (a fixed-form bit field had the wrong level).
    Form,
    /// Acknowledgment error: no node acknowledged (nothing else on the bus, or it is cut).
    Ack,
    /// Bit recessive error: sent recessive, read dominant.
    BitRecessive,
    /// Bit dominant error: sent dominant, read recessive.
    BitDominant,
    /// CRC error.
    Crc,
    /// Set by software (never by the controller).
    Software,
}

impl LastError {
    /// From the 3-bit LEC field.
    #[inline]
    pub const fn from_lec(lec: u8) -> Self {
        match lec & 7 {
            0 => Self::None,
            1 => Self::Stuff,
            2 => Self::Form,
            3 => Self::Ack,
            4 => Self::BitRecessive,
            5 => Self::BitDominant,
            6 => Self::Crc,
            _ => Self::Software,
        }
    }

    /// For the log.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Stuff => "stuff",
            Self::Form => "form",
            Self::Ack => "acknowledgment",
            Self::BitRecessive => "bit recessive",
            Self::BitDominant => "bit dominant",
            Self::Crc => "CRC",
            Self::Software => "software",
        }
    }
}

/// One reading of the controller's error state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ErrorSample {
    /// Transmit error counter.
    pub tec: u8,
    /// Receive error counter.
    pub rec: u8,
    /// Either counter at 96 or more.
    pub warning: bool,
    /// Either counter at 128 or more.
    pub passive: bool,
    /// Bus-off.
    pub bus_off: bool,
    /// The last error code.
    pub last_error: LastError,
}

impl ErrorSample {
    /// bxCAN's ESR register, as read.
    #[inline]
    pub const fn from_bxcan_esr(esr: u32) -> Self {
        Self {
            tec: (esr >> 16) as u8,
            rec: (esr >> 24) as u8,
            warning: esr & 1 != 0,
            passive: esr & 2 != 0,
            bus_off: esr & 4 != 0,
            last_error: LastError::from_lec((esr >> 4) as u8),
        }
    }

    /// The level these flags say.
    #[inline]
    pub const fn level(&self) -> ErrorLevel {
        if self.bus_off {
            ErrorLevel::BusOff
        } else if self.passive {
            ErrorLevel::Passive
        } else if self.warning {
            ErrorLevel::Warning
        } else {
            ErrorLevel::Active
        }
    }
}

/// The fault-confinement state, worst last.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum ErrorLevel {
    /// Both counters below 96.
    Active,
    /// A counter at 96 or more.
    Warning,
    /// A counter at 128 or more.
    Passive,
    /// Off the bus.
    BusOff,
}

impl ErrorLevel {
    /// For the log.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Active => "error active",
            Self::Warning => "error warning",
            Self::Passive => "error passive",
            Self::BusOff => "bus-off",
        }
    }
}

/// When the monitor gives up on the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CanHealthConfig {
    /// Bus-offs (1 to 8) within [`CanHealthConfig::window`] that stop the cycle.
    pub max_bus_off: u8,
    /// The window.
    pub window: Duration,
}

impl CanHealthConfig {
    /// 3 bus-offs within a second: one is a glitch the feedback hold rides through (its 10 ms
    /// are seven ABOM recoveries), three in a second is a bus that cannot be trusted.
    pub const DEFAULT: Self = Self {
        max_bus_off: 3,
        window: Duration::from_millis(1000),
    };
}

/// What the board does after an update.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Carry on.
    Ok,
    /// The level changed: log it (from, to), carry on.
    Changed(ErrorLevel, ErrorLevel),
    /// The bus went off too often: stop the cycle (once; the level change is in it).
    GiveUp(ErrorLevel, ErrorLevel),
}

const RING: usize = 8;

/// The monitor: the present level, what it has seen, and the bus-off flapping limit.
#[derive(Clone, Copy, Debug)]
pub struct CanHealth {
    cfg: CanHealthConfig,
    level: ErrorLevel,
    last: Option<ErrorSample>,
    since: Instant,
    /// Entries into each level above active: warning, passive, bus-off.
    entries: [u32; 3],
    /// Bus-off recoveries (back on the bus after a bus-off).
    recoveries: u32,
    /// Last-error codes seen, by code 1-6.
    errors: [u32; 6],
    /// The longest bus-off so far.
    longest_off: Duration,
    /// Times of the last bus-offs (a ring).
    off_at: [Instant; RING],
    off_next: usize,
    gave_up: bool,
}

impl CanHealth {
    /// Error active at `now`.
    pub const fn new(cfg: CanHealthConfig, now: Instant) -> Self {
        Self {
            cfg,
            level: ErrorLevel::Active,
            last: None,
            since: now,
            entries: [0; 3],
            recoveries: 0,
            errors: [0; 6],
            longest_off: Duration::ZERO,
            off_at: [Instant::ZERO; RING],
            off_next: 0,
            gave_up: false,
        }
    }

    /// Takes a reading at `now`.
    pub fn update(&mut self, now: Instant, s: ErrorSample) -> Verdict {
        let code = s.last_error as usize;
        // A code counts when it appears or changes; bxCAN keeps the last one until cleared.
        if (1..=6).contains(&code) && self.last.is_none_or(|l| l.last_error != s.last_error) {
            self.errors[code - 1] = self.errors[code - 1].wrapping_add(1);
        }
        self.last = Some(s);
        let to = s.level();
        let from = self.level;
        if to == from {
            return Verdict::Ok;
        }
        if from == ErrorLevel::BusOff {
            self.recoveries = self.recoveries.wrapping_add(1);
            let off = now.saturating_since(self.since);
            if off > self.longest_off {
                self.longest_off = off;
            }
        }
        self.level = to;
        self.since = now;
        if to > from {
            self.entries[to as usize - 1] = self.entries[to as usize - 1].wrapping_add(1);
        }
        if to == ErrorLevel::BusOff {
            self.off_at[self.off_next] = now;
            self.off_next = (self.off_next + 1) % RING;
            let n = usize::from(self.cfg.max_bus_off.clamp(1, RING as u8));
            // The n-th most recent bus-off, this one counted.
            let oldest = self.off_at[(self.off_next + RING - n) % RING];
            let enough = self.entries[2] >= n as u32;
            if enough && now.saturating_since(oldest) <= self.cfg.window && !self.gave_up {
                self.gave_up = true;
                return Verdict::GiveUp(from, to);
            }
        }
        Verdict::Changed(from, to)
    }

    /// The present level.
    #[inline]
    pub const fn level(&self) -> ErrorLevel {
        self.level
    }

    /// The last reading.
    #[inline]
    pub const fn last(&self) -> Option<ErrorSample> {
        self.last
    }

    /// Times the bus went off.
    #[inline]
    pub const fn bus_off_events(&self) -> u32 {
        self.entries[2]
    }

    /// Times the controller entered error passive.
    #[inline]
    pub const fn passive_events(&self) -> u32 {
        self.entries[1]
    }

    /// Times a counter reached the warning limit.
    #[inline]
    pub const fn warning_events(&self) -> u32 {
        self.entries[0]
    }

    /// Times the controller came back from bus-off.
    #[inline]
    pub const fn recoveries(&self) -> u32 {
        self.recoveries
    }

    /// The longest bus-off that ended.
    #[inline]
    pub const fn longest_bus_off(&self) -> Duration {
        self.longest_off
    }

    /// Error codes seen: stuff, form, acknowledgment, bit recessive, bit dominant, CRC.
    #[inline]
    pub const fn error_codes(&self) -> [u32; 6] {
        self.errors
    }

    /// The monitor gave up on the bus.
    #[inline]
    pub const fn gave_up(&self) -> bool {
        self.gave_up
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn esr(tec: u8, rec: u8, flags: u32, lec: u32) -> ErrorSample {
        ErrorSample::from_bxcan_esr(u32::from(tec) << 16 | u32::from(rec) << 24 | lec << 4 | flags)
    }

    const ACTIVE: u32 = 0;
    const WARN: u32 = 1;
    const PASSIVE: u32 = 3;
    const OFF: u32 = 7;

    fn ms(t: u64) -> Instant {
        Instant::from_micros(t * 1000)
    }

    #[test]
    fn esr_fields_decode_as_the_reference_manual_lays_them_out() {
        let s = esr(200, 5, PASSIVE, 3);
        assert_eq!(
            (s.tec, s.rec, s.level(), s.last_error),
            (200, 5, ErrorLevel::Passive, LastError::Ack)
        );
        assert_eq!(esr(255, 0, OFF, 4).level(), ErrorLevel::BusOff);
    }

    #[test]
    fn a_bus_off_and_its_recovery_are_seen_counted_and_timed() {
        let mut h = CanHealth::new(CanHealthConfig::DEFAULT, ms(0));
        assert_eq!(h.update(ms(1), esr(0, 0, ACTIVE, 0)), Verdict::Ok);
        // No acknowledgment: the drives' side is cut; TEC climbs through warning and passive.
        assert_eq!(
            h.update(ms(2), esr(96, 0, WARN, 3)),
            Verdict::Changed(ErrorLevel::Active, ErrorLevel::Warning)
        );
        assert_eq!(
            h.update(ms(3), esr(128, 0, PASSIVE, 3)),
            Verdict::Changed(ErrorLevel::Warning, ErrorLevel::Passive)
        );
        assert_eq!(
            h.update(ms(4), esr(255, 0, OFF, 5)),
            Verdict::Changed(ErrorLevel::Passive, ErrorLevel::BusOff)
        );
        assert_eq!(
            h.update(ms(9), esr(0, 0, ACTIVE, 0)),
            Verdict::Changed(ErrorLevel::BusOff, ErrorLevel::Active)
        );
        assert_eq!(
            (
                h.bus_off_events(),
                h.passive_events(),
                h.warning_events(),
                h.recoveries()
            ),
            (1, 1, 1, 1)
        );
        assert_eq!(h.longest_bus_off(), Duration::from_millis(5));
        // The ack error counted once while it stayed the last code, then bit dominant.
        assert_eq!(h.error_codes(), [0, 0, 1, 0, 1, 0]);
        assert!(!h.gave_up());
    }

    #[test]
    fn three_bus_offs_within_a_second_give_up_once_and_spread_ones_do_not() {
        let mut h = CanHealth::new(CanHealthConfig::DEFAULT, ms(0));
        let off_on = |h: &mut CanHealth, t: u64| {
            let v = h.update(ms(t), esr(255, 0, OFF, 0));
            h.update(ms(t + 2), esr(0, 0, ACTIVE, 0));
            v
        };
        // Spread over 1.5 s: two within any second.
        assert!(matches!(off_on(&mut h, 0), Verdict::Changed(..)));
        assert!(matches!(off_on(&mut h, 700), Verdict::Changed(..)));
        assert!(matches!(off_on(&mut h, 1_500), Verdict::Changed(..)));
        assert!(!h.gave_up());
        // A third within a second of the two before it.
        assert!(matches!(off_on(&mut h, 1_900), Verdict::Changed(..)));
        assert_eq!(
            off_on(&mut h, 2_000),
            Verdict::GiveUp(ErrorLevel::Active, ErrorLevel::BusOff)
        );
        assert!(
            matches!(off_on(&mut h, 2_010), Verdict::Changed(..)),
            "gives up once"
        );
        assert_eq!(h.bus_off_events(), 6);
    }
}
