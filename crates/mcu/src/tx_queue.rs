//! Frames waiting for a CAN transmit mailbox.
//!
//! Two rules, both from what the frames mean (ODrive CAN Simple: one id is one command to one
//! node, and its newest value is the only one that matters):
//!
//! - **A newer frame supersedes a queued one with the same id** in place: after a bus-off or a
//!   burst of errors, the drives get the newest torque, never a backlog of stale ones, and the
//!   queue holds at most one frame per id (4 drives x the few commands the cycle sends).
//! - **Stop frames go first.** The first stop frame ([`TxQueue::push_stop`], the cycle's zero
//!   torque and Estop) empties the queue of everything queued before it, asks the board to abort
//!   what sits in the mailboxes ([`TxQueue::take_abort`]), and from then on the queue takes
//!   nothing but stop frames. A stop can never wait behind torque frames, and no command can
//!   follow it, whatever the shell or a bug sends.

use heapless::Deque;
use seam::{BusError, RawFrame};

/// The transmit queue of `N` frames.
#[derive(Debug)]
pub struct TxQueue<const N: usize> {
    frames: Deque<RawFrame, N>,
    stopping: bool,
    abort_due: bool,
    superseded: u32,
    flushed: u32,
    refused: u32,
    full: u32,
}

impl<const N: usize> Default for TxQueue<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> TxQueue<N> {
    /// Empty, not stopping.
    #[inline]
    pub const fn new() -> Self {
        Self {
            frames: Deque::new(),
            stopping: false,
            abort_due: false,
            superseded: 0,
            flushed: 0,
            refused: 0,
            full: 0,
        }
    }

    fn put(&mut self, f: &RawFrame) -> Result<(), BusError> {
        if let Some(q) = self.frames.iter_mut().find(|q| q.id() == f.id()) {
            *q = *f;
            self.superseded = self.superseded.wrapping_add(1);
            return Ok(());
        }
        self.frames.push_back(*f).map_err(|_| {
            self.full = self.full.wrapping_add(1);
            BusError::Full
        })
    }

    /// Queues a command frame.
    ///
    /// # Errors
    /// [`BusError::Stopped`] once a stop frame was queued; [`BusError::Full`] with `N` distinct
    /// ids waiting.
    pub fn push(&mut self, f: &RawFrame) -> Result<(), BusError> {
        if self.stopping {
            self.refused = self.refused.wrapping_add(1);
            return Err(BusError::Stopped);
        }
        self.put(f)
    }

    /// Queues a stop frame ahead of everything: the first one drops every queued command and
    /// asks for the mailboxes to be aborted.
    ///
    /// # Errors
    /// [`BusError::Full`] only with more than `N` distinct stop frames waiting.
    pub fn push_stop(&mut self, f: &RawFrame) -> Result<(), BusError> {
        if !self.stopping {
            self.stopping = true;
            self.abort_due = true;
            self.flushed = self.flushed.wrapping_add(self.frames.len() as u32);
            self.frames.clear();
        }
        self.put(f)
    }

    /// The next frame to put in a mailbox, still queued (see [`TxQueue::pop`]).
    #[inline]
    pub fn front(&self) -> Option<&RawFrame> {
        self.frames.front()
    }

    /// Takes the next frame once a mailbox has accepted it.
    #[inline]
    pub fn pop(&mut self) -> Option<RawFrame> {
        self.frames.pop_front()
    }

    /// Puts back a frame a mailbox gave up (bxCAN replaces a pending frame of lower priority
    /// when all three are full): it goes out next, unless the queue has stopped since and it is
    /// not a stop frame (the mailboxes hold stop frames only after [`TxQueue::take_abort`]).
    pub fn requeue(&mut self, f: &RawFrame, was_stop: bool) {
        if self.stopping && !was_stop {
            self.flushed = self.flushed.wrapping_add(1);
        } else if self.frames.iter().all(|q| q.id() != f.id())
            && self.frames.push_front(*f).is_err()
        {
            self.full = self.full.wrapping_add(1);
        }
    }

    /// True once, after the first stop frame: the board aborts the frames in its mailboxes
    /// (commands queued before the stop).
    #[inline]
    pub fn take_abort(&mut self) -> bool {
        core::mem::take(&mut self.abort_due)
    }

    /// A stop frame was queued: only stop frames from now on.
    #[inline]
    pub const fn is_stopping(&self) -> bool {
        self.stopping
    }

    /// Frames waiting.
    #[inline]
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Nothing waiting.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Frames replaced in place by a newer one with the same id.
    #[inline]
    pub const fn superseded(&self) -> u32 {
        self.superseded
    }

    /// Commands dropped because a stop came first (queued before it, or given back by a
    /// mailbox after it).
    #[inline]
    pub const fn flushed(&self) -> u32 {
        self.flushed
    }

    /// Commands refused after a stop.
    #[inline]
    pub const fn refused(&self) -> u32 {
        self.refused
    }

    /// Frames refused for want of room.
    #[inline]
    pub const fn full(&self) -> u32 {
        self.full
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16, b: u8) -> RawFrame {
        RawFrame::new(id, &[b, 0, 0, 0]).unwrap_or_else(|| unreachable!())
    }

    #[test]
    fn a_newer_command_supersedes_the_queued_one_in_place() {
        let mut q = TxQueue::<4>::new();
        q.push(&frame(0x2E, 1)).unwrap();
        q.push(&frame(0x4E, 1)).unwrap();
        // Bus-off: nothing drains for 3 periods; the queue still holds one frame per id, the
        // newest, in the order the ids first came.
        for b in 2..5 {
            q.push(&frame(0x2E, b)).unwrap();
            q.push(&frame(0x4E, b)).unwrap();
        }
        assert_eq!((q.len(), q.superseded()), (2, 6));
        assert_eq!(q.pop(), Some(frame(0x2E, 4)));
        assert_eq!(q.pop(), Some(frame(0x4E, 4)));
    }

    #[test]
    fn stop_frames_go_first_even_in_a_full_queue_and_nothing_follows_them() {
        let mut q = TxQueue::<4>::new();
        for id in [0x2E, 0x4E, 0x6E, 0x8E] {
            q.push(&frame(id, 7)).unwrap();
        }
        assert_eq!(q.push(&frame(0xAE, 7)), Err(BusError::Full));
        // The stop: zero torque and Estop to two nodes.
        for f in [
            frame(0x2E, 0),
            frame(0x4E, 0),
            frame(0x22, 0),
            frame(0x42, 0),
        ] {
            q.push_stop(&f).unwrap();
        }
        assert!(q.take_abort(), "the board is asked to abort its mailboxes");
        assert!(!q.take_abort(), "once");
        assert_eq!(q.flushed(), 4);
        assert_eq!(q.push(&frame(0x2E, 9)), Err(BusError::Stopped));
        // A command a mailbox gives back after the stop is dropped; a stop frame is kept.
        q.requeue(&frame(0x6E, 7), false);
        let out: Vec<_> = core::iter::from_fn(|| q.pop()).collect();
        assert_eq!(
            out,
            [
                frame(0x2E, 0),
                frame(0x4E, 0),
                frame(0x22, 0),
                frame(0x42, 0)
            ]
        );
        q.requeue(&frame(0x22, 0), true);
        assert_eq!(q.pop(), Some(frame(0x22, 0)));
        assert_eq!((q.refused(), q.flushed(), q.full()), (1, 5, 1));
    }

    #[test]
    fn a_frame_given_back_by_a_mailbox_goes_out_next() {
        let mut q = TxQueue::<4>::new();
        q.push(&frame(0x4E, 1)).unwrap();
        q.requeue(&frame(0x2E, 1), false);
        assert_eq!(q.pop(), Some(frame(0x2E, 1)));
        // Not twice: a newer frame of that id is already queued.
        q.push(&frame(0x6E, 2)).unwrap();
        q.requeue(&frame(0x6E, 1), false);
        assert_eq!(
            (q.pop(), q.pop(), q.pop()),
            (Some(frame(0x4E, 1)), Some(frame(0x6E, 2)), None)
        );
    }
}
