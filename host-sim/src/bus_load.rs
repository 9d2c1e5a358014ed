//! The bus load with exact bit stuffing, counted on a thread of its own: the run hands over the
//! frames that crossed the bus in batches, the thread computes each frame's CRC-15 and stuff
//! bits ([`canproto::exact_bits`], about 300 instructions a frame, which the control loop does
//! not pay) and sums them.

use std::io;
use std::sync::mpsc;

use seam::RawFrame;

/// Frames per batch handed to the counting thread.
const BATCH: usize = 4096;

/// The counting thread and the batch being filled.
#[derive(Debug)]
pub struct ExactLoad {
    tx: Option<mpsc::SyncSender<Vec<RawFrame>>>,
    spare: mpsc::Receiver<Vec<RawFrame>>,
    batch: Vec<RawFrame>,
    counter: Option<std::thread::JoinHandle<(u64, u64)>>,
}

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
        let (tx, rx) = mpsc::sync_channel::<Vec<RawFrame>>(4);
        let (back, spare) = mpsc::sync_channel::<Vec<RawFrame>>(4);
        let counter = std::thread::Builder::new()
            .name("bus-exact".into())
            .spawn(move || {
                let (mut frames, mut bits) = (0u64, 0u64);
                for mut batch in rx {
                    frames += batch.len() as u64;
                    bits += batch
                        .iter()
                        .map(|f| u64::from(canproto::exact_bits(f)))
                        .sum::<u64>();
                    batch.clear();
                    let _ = back.try_send(batch);
                }
                (frames, bits)
            })?;
        Ok(Self {
            tx: Some(tx),
            spare,
            batch: Vec::with_capacity(BATCH),
            counter: Some(counter),
        })
    }

    /// Counts one frame.
    pub fn frame(&mut self, f: &RawFrame) {
        self.batch.push(*f);
        if self.batch.len() >= BATCH {
            self.send();
        }
    }

    fn send(&mut self) {
        let next = self
            .spare
            .try_recv()
            .unwrap_or_else(|_| Vec::with_capacity(BATCH));
        let full = std::mem::replace(&mut self.batch, next);
        if let Some(tx) = &self.tx {
            // The thread only stops when the sender is dropped.
            let _ = tx.send(full);
        }
    }

    /// Counts what is queued and returns the totals (None if the thread died).
    pub fn finish(mut self) -> Option<ExactBits> {
        if !self.batch.is_empty() {
            self.send();
        }
        self.tx = None;
        let (frames, bits) = self.counter.take()?.join().ok()?;
        Some(ExactBits { frames, bits })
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
