//! The bus seam: non-blocking receive and send of classic CAN frames, an adapter for any
//! `embedded_can::nb::Can` (SocketCAN, bxCAN), and [`Wire`]: two fixed queues that join two ends
//! in memory (the emulated drives and the control cycle on one machine: the host's closed loop,
//! the QEMU firmware, the tests).

use heapless::Deque;

use crate::RawFrame;

/// Why a frame could not be sent.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BusError {
    /// Transmit queue full: the frame was not sent this period.
    Full,
    /// The interface is down or failed.
    Down,
    /// The end has sent a stop and takes nothing but stop frames ([`Bus::try_send_stop`]).
    Stopped,
}

impl core::fmt::Display for BusError {
    #[inline]
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::Full => "CAN transmit queue full",
            Self::Down => "CAN interface down",
            Self::Stopped => "stopped: only stop frames are sent",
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
    /// Queues a frame of the stop (zero torque, Estop). A bus with a transmit queue sends it
    /// before anything queued and drops the commands it supersedes (the firmware's
    /// `mcu::TxQueue`); the default is [`Bus::try_send`].
    ///
    /// # Errors
    /// [`BusError`] when the frame could not be queued.
    #[inline]
    fn try_send_stop(&mut self, frame: &RawFrame) -> Result<(), BusError> {
        self.try_send(frame)
    }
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
    #[inline]
    pub fn new(can: C) -> Self {
        Self {
            can,
            rx_errors: 0,
            skipped: 0,
        }
    }
}

impl<C: embedded_can::nb::Can> CanBus<C> {
    /// The next received frame that `keep` makes something of; frames it refuses count in
    /// `skipped`, a receive error in `rx_errors`. [`Bus::try_recv`] keeps the protocol's frames;
    /// a shell with frames of its own beside them (host-sim's lockstep) passes its own `keep`.
    #[inline]
    pub fn receive_with<T>(&mut self, mut keep: impl FnMut(&C::Frame) -> Option<T>) -> Option<T> {
        loop {
            match self.can.receive() {
                Ok(f) => match keep(&f) {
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

    /// Queues a frame of the controller's own type.
    ///
    /// # Errors
    /// [`BusError::Full`] when the controller cannot take it now, [`BusError::Down`] otherwise.
    #[inline]
    pub fn transmit(&mut self, f: &C::Frame) -> Result<(), BusError> {
        match self.can.transmit(f) {
            Ok(_) => Ok(()),
            Err(nb::Error::WouldBlock) => Err(BusError::Full),
            Err(nb::Error::Other(_)) => Err(BusError::Down),
        }
    }
}

impl<C: embedded_can::nb::Can> Bus for CanBus<C> {
    #[inline]
    fn try_recv(&mut self) -> Option<RawFrame> {
        self.receive_with(RawFrame::from_frame)
    }

    #[inline]
    fn try_send(&mut self, frame: &RawFrame) -> Result<(), BusError> {
        let f: C::Frame = frame.to_frame().ok_or(BusError::Down)?;
        self.transmit(&f)
    }
}

/// Two fixed frame queues joining end A and end B in memory: what A sends, B receives, and the
/// reverse. A full queue refuses the frame ([`BusError::Full`]), as a full CAN transmit queue does.
#[derive(Clone, Debug, Default)]
pub struct Wire<const N: usize> {
    a_to_b: Deque<RawFrame, N>,
    b_to_a: Deque<RawFrame, N>,
}

/// One end of a [`Wire`], as a [`Bus`].
#[derive(Debug)]
pub struct QueueEnd<'a, const N: usize> {
    rx: &'a mut Deque<RawFrame, N>,
    tx: &'a mut Deque<RawFrame, N>,
}

impl<const N: usize> Wire<N> {
    /// Both queues empty.
    #[inline]
    pub const fn new() -> Self {
        Self {
            a_to_b: Deque::new(),
            b_to_a: Deque::new(),
        }
    }

    /// End A.
    #[inline]
    pub fn a(&mut self) -> QueueEnd<'_, N> {
        QueueEnd {
            rx: &mut self.b_to_a,
            tx: &mut self.a_to_b,
        }
    }

    /// End B.
    #[inline]
    pub fn b(&mut self) -> QueueEnd<'_, N> {
        QueueEnd {
            rx: &mut self.a_to_b,
            tx: &mut self.b_to_a,
        }
    }

    /// Frames waiting for end B.
    #[inline]
    pub fn pending_for_b(&self) -> usize {
        self.a_to_b.len()
    }

    /// The frames waiting for end B, oldest first, as the ring's two runs (to record them; they
    /// stay queued).
    #[inline]
    pub fn queued_for_b(&self) -> (&[RawFrame], &[RawFrame]) {
        self.a_to_b.as_slices()
    }

    /// The frames waiting for end A, oldest first, as the ring's two runs.
    #[inline]
    pub fn queued_for_a(&self) -> (&[RawFrame], &[RawFrame]) {
        self.b_to_a.as_slices()
    }
}

impl<const N: usize> Bus for QueueEnd<'_, N> {
    #[inline]
    fn try_recv(&mut self) -> Option<RawFrame> {
        self.rx.pop_front()
    }

    #[inline]
    fn try_send(&mut self, frame: &RawFrame) -> Result<(), BusError> {
        self.tx.push_back(*frame).map_err(|_| BusError::Full)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wire_carries_frames_both_ways_and_refuses_when_full() {
        let mut w = Wire::<2>::new();
        let f = |id| RawFrame::new(id, &[id as u8]).unwrap();
        w.a().try_send(&f(1)).unwrap();
        w.a().try_send(&f(2)).unwrap();
        assert_eq!(w.a().try_send(&f(3)), Err(BusError::Full));
        assert_eq!(w.pending_for_b(), 2);
        w.b().try_send(&f(9)).unwrap();
        assert_eq!(w.b().try_recv(), Some(f(1)));
        assert_eq!(w.a().try_recv(), Some(f(9)));
        assert_eq!(w.a().try_recv(), None);
    }
}
