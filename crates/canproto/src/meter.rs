//! A meter of the load frames put on the bus, by CAN Simple command id, from the frames really
//! sent, with worst-case bit stuffing.

use crate::RawFrame;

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
    #[inline]
    pub fn count(&mut self, f: &RawFrame) {
        // Wrapping, not saturating: 64 bits of a 1 Mbit/s bus last 580,000 years, and the
        // saturation's compare costs each frame a few instructions on the MCU.
        if let Some(c) = self.frames_by_cmd.get_mut(usize::from(f.id() & 0x1F)) {
            *c = c.wrapping_add(1);
        }
        self.bits = self.bits.wrapping_add(u64::from(f.worst_case_bits()));
    }

    /// Total frames counted.
    #[inline]
    pub fn frames(&self) -> u64 {
        self.frames_by_cmd.iter().sum()
    }

    /// Worst-case load in percent of `bitrate` over `elapsed_s`.
    #[inline]
    pub fn load_percent(&self, bitrate: u32, elapsed_s: f64) -> f64 {
        if elapsed_s <= 0.0 || bitrate == 0 {
            return 0.0;
        }
        self.bits as f64 / (f64::from(bitrate) * elapsed_s) * 100.0
    }
}
