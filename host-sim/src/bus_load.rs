//! The bus load with exact bit stuffing, counted on a thread of its own: the run hands over the
//! frames that crossed the bus in batches, the thread computes each frame's CRC-15 and stuff
//! bits ([`canproto::exact_bits`]; with the thread's own work about 330 instructions a frame in
//! callgrind, which the control loop does not pay) and sums them.

use std::io;

use seam::RawFrame;

use crate::batched::Batched;

/// Frames per batch handed to the counting thread.
const BATCH: usize = 4096;

/// The counting thread and the batch being filled.
#[derive(Debug)]
pub struct ExactLoad(Batched<RawFrame, ExactBits>);

/// What the thread counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ExactBits {
    /// Frames counted.
    pub frames: u64,
    /// Their bits on the bus, stuff bits and interframe space included.
    pub bits: u64,
}

impl ExactLoad {
    /// Starts the counting thread.
    ///
    /// # Errors
    /// The thread cannot be started.
    pub fn spawn() -> io::Result<Self> {
        Batched::spawn(
            "the bus-load counter",
            "bus-exact",
            BATCH,
            ExactBits::default(),
            |sum: &mut ExactBits, frames: &[RawFrame]| {
                sum.frames += frames.len() as u64;
                sum.bits += frames
                    .iter()
                    .map(|f| u64::from(canproto::exact_bits(f)))
                    .sum::<u64>();
                Ok(())
            },
            Ok,
        )
        .map(Self)
    }

    /// Counts one frame.
    pub fn frame(&mut self, f: &RawFrame) {
        // The counter never fails; a panic in it shows as None from `finish`.
        let _ = self.0.extend(core::slice::from_ref(f));
    }

    /// Counts what is queued and returns the totals (None if the thread died).
    pub fn finish(self) -> Option<ExactBits> {
        self.0.finish().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_every_frame_handed_over() {
        let mut e = ExactLoad::spawn().unwrap();
        let zero = RawFrame::new(0, &[]).unwrap();
        let n = 3 * BATCH as u64 + 17;
        for _ in 0..n {
            e.frame(&zero);
        }
        assert_eq!(
            e.finish(),
            Some(ExactBits {
                frames: n,
                bits: 53 * n
            })
        );
    }
}
