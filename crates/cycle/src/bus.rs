//! The bus seam: non-blocking receive and send of classic CAN frames, an adapter for any
//! `embedded_can::nb::Can` (SocketCAN, bxCAN), and a meter of the load the frames put on the bus.

use canproto::RawFrame;

/// Why a frame could not be sent.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BusError {
    /// Transmit queue full: the frame was not sent this period.
    Full,
    /// The interface is down or failed.
    Down,
}

impl core::fmt::Display for BusError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::Full => "CAN transmit queue full",
            Self::Down => "CAN interface down",
        })
    }
}

impl core::error::Error for BusError {}

/// A CAN bus as the cycle sees it.
pub trait Bus {
    /// The next received frame, if one is waiting (never blocks).
    fn try_recv(&mut self) -> Option<RawFrame>;
    /// Queues `frame` for transmission (never blocks).
    ///
    /// # Errors
    /// [`BusError`] when the frame could not be queued.
    fn try_send(&mut self, frame: &RawFrame) -> Result<(), BusError>;
}

/// Any non-blocking `embedded_can` controller as a [`Bus`]. Extended and remote frames are not
/// part of the protocol and are skipped; receive errors count in `rx_errors`.
#[derive(Debug)]
pub struct CanBus<C> {
    /// The controller.
    pub can: C,
    /// Receive errors seen (overruns, bus errors).
    pub rx_errors: u32,
    /// Frames skipped for being extended or remote.
    pub skipped: u32,
}

impl<C> CanBus<C> {
    /// Wraps `can`.
    pub fn new(can: C) -> Self {
        Self {
            can,
            rx_errors: 0,
            skipped: 0,
        }
    }
}

impl<C: embedded_can::nb::Can> Bus for CanBus<C> {
    fn try_recv(&mut self) -> Option<RawFrame> {
        loop {
            match self.can.receive() {
                Ok(f) => match RawFrame::from_frame(&f) {
                    Some(r) => return Some(r),
                    None => self.skipped = self.skipped.wrapping_add(1),
                },
                Err(nb::Error::WouldBlock) => return None,
                Err(nb::Error::Other(_)) => {
                    self.rx_errors = self.rx_errors.wrapping_add(1);
                    return None;
                }
            }
        }
    }

    fn try_send(&mut self, frame: &RawFrame) -> Result<(), BusError> {
        let f: C::Frame = frame.to_frame().ok_or(BusError::Down)?;
        match self.can.transmit(&f) {
            Ok(_) => Ok(()),
            Err(nb::Error::WouldBlock) => Err(BusError::Full),
            Err(nb::Error::Other(_)) => Err(BusError::Down),
        }
    }
}

/// Counts frames by command id and the worst-case bits they occupy (bit stuffing included), so
/// the load can be computed from the frames really sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BusMeter {
    /// Frames per CAN Simple command id (0-31).
    pub frames_by_cmd: [u64; 32],
    /// Worst-case bits of all counted frames.
    pub bits: u64,
}

impl BusMeter {
    /// Counts one frame.
    pub fn count(&mut self, f: &RawFrame) {
        if let Some(c) = self.frames_by_cmd.get_mut(usize::from(f.id() & 0x1F)) {
            *c = c.saturating_add(1);
        }
        self.bits = self.bits.saturating_add(u64::from(f.worst_case_bits()));
    }

    /// Total frames counted.
    pub fn frames(&self) -> u64 {
        self.frames_by_cmd.iter().sum()
    }

    /// Worst-case load in percent of `bitrate` over `elapsed_s`.
    pub fn load_percent(&self, bitrate: u32, elapsed_s: f64) -> f64 {
        if elapsed_s <= 0.0 || bitrate == 0 {
            return 0.0;
        }
        self.bits as f64 / (f64::from(bitrate) * elapsed_s) * 100.0
    }
}
