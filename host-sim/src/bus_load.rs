//! The bus load with exact bit stuffing: each frame's CRC-15 and stuff bits
//! ([`canproto::exact_bits`], about 330 instructions a frame in callgrind), summed. `host-sim
//! run` counts on the trace writer's thread ([`crate::trace::CsvStream::frames`]), so the control
//! loop does not pay for it and two cores carry two busy threads, not three.

use seam::RawFrame;

/// What was counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ExactBits {
    /// Frames counted.
    pub frames: u64,
    /// Their bits on the bus, stuff bits and interframe space included.
    pub bits: u64,
}

impl ExactBits {
    /// Adds `frames`.
    pub fn count(&mut self, frames: &[RawFrame]) {
        self.frames += frames.len() as u64;
        self.bits += frames
            .iter()
            .map(|f| u64::from(canproto::exact_bits(f)))
            .sum::<u64>();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_frames_and_their_bits() {
        let mut e = ExactBits::default();
        let zero = RawFrame::new(0, &[]).unwrap();
        e.count(&[zero; 5]);
        e.count(&[]);
        assert_eq!(
            e,
            ExactBits {
                frames: 5,
                bits: 53 * 5
            }
        );
    }
}
