//! A classic CAN frame held by value (11-bit id, 0-8 data bytes, or a remote request with its
//! length code), the unit the codec works on.
//! Conversions to and from any [`embedded_can::Frame`] let the same codec serve bxCAN on the MCU,
//! SocketCAN on Linux and the in-process bus of the tests.

use embedded_can::{Frame, Id, StandardId};

/// A classic frame with a standard (11-bit) identifier: a data frame, or a remote request (RTR:
/// no data, the length code of the data it asks for).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct RawFrame {
    id: u16,
    /// Data bytes (0 for a remote request).
    len: u8,
    /// 0 for a data frame; for a remote request 0x80 | its length code. Kept apart from `len`
    /// so that `data()`, on every frame the cycle decodes, has no branch.
    rtr: u8,
    data: [u8; 8],
}

impl RawFrame {
    /// A frame with identifier `id` (at most 0x7FF) and `data` (at most 8 bytes); None otherwise.
    #[inline]
    pub fn new(id: u16, data: &[u8]) -> Option<Self> {
        if id > 0x7FF || data.len() > 8 {
            return None;
        }
        let mut d = [0u8; 8];
        d.get_mut(..data.len())?.copy_from_slice(data);
        Some(Self {
            id,
            len: data.len() as u8,
            rtr: 0,
            data: d,
        })
    }

    /// A frame with identifier `id` (at most 0x7FF) and the first `len` (at most 8) bytes of
    /// `data`, the rest zeroed; None otherwise. [`RawFrame::new`] without a copy of run-time
    /// length (a `memcpy` call per frame on the M4F).
    #[inline]
    pub fn from_array(id: u16, data: [u8; 8], len: u8) -> Option<Self> {
        if id > 0x7FF || len > 8 {
            return None;
        }
        // Bytes past `len` are zero, as `new` leaves them: frames compare equal by value.
        let keep = u64::MAX.checked_shr(64 - 8 * u32::from(len)).unwrap_or(0);
        Some(Self {
            id,
            len,
            rtr: 0,
            data: (u64::from_le_bytes(data) & keep).to_le_bytes(),
        })
    }

    /// A remote request (RTR) for identifier `id` (at most 0x7FF) asking for `dlc` bytes (at
    /// most 8); None otherwise.
    #[inline]
    pub fn remote_request(id: u16, dlc: u8) -> Option<Self> {
        if id > 0x7FF || dlc > 8 {
            return None;
        }
        Some(Self {
            id,
            len: 0,
            rtr: 0x80 | dlc,
            data: [0; 8],
        })
    }

    /// Whether this is a remote request (RTR).
    #[inline]
    pub fn is_remote(&self) -> bool {
        self.rtr != 0
    }

    /// The 11-bit identifier.
    #[inline]
    pub fn id(&self) -> u16 {
        self.id
    }

    /// The data bytes (none for a remote request).
    #[inline]
    pub fn data(&self) -> &[u8] {
        self.data.get(..usize::from(self.len)).unwrap_or(&[])
    }

    /// Data length code (for a remote request, the length it asks for).
    #[inline]
    pub fn len(&self) -> usize {
        if self.rtr != 0 {
            usize::from(self.rtr & 0x0F)
        } else {
            usize::from(self.len)
        }
    }

    /// True when the frame carries no data.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.data().is_empty()
    }

    /// Converts from any `embedded_can` frame; None for extended ids, which CAN Simple does not
    /// use.
    #[inline]
    pub fn from_frame<F: Frame>(f: &F) -> Option<Self> {
        match f.id() {
            Id::Standard(s) if f.is_remote_frame() => {
                Self::remote_request(s.as_raw(), u8::try_from(f.dlc()).ok()?)
            }
            Id::Standard(s) => Self::new(s.as_raw(), f.data()),
            Id::Extended(_) => None,
        }
    }

    /// Converts into any `embedded_can` frame type.
    #[inline]
    pub fn to_frame<F: Frame>(&self) -> Option<F> {
        let id = StandardId::new(self.id)?;
        if self.is_remote() {
            F::new_remote(id, self.len())
        } else {
            F::new(id, self.data())
        }
    }

    /// Bits this frame occupies on the bus, worst case with bit stuffing: classic base frame
    /// `47 + 8n` bits of which `34 + 8n` are subject to stuffing (one stuff bit per 4 in the worst
    /// case), plus a 3-bit interframe space already counted in the 47.
    #[inline]
    pub fn worst_case_bits(&self) -> u32 {
        let n = u32::from(self.len);
        47 + 8 * n + (34 + 8 * n - 1) / 4
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_limits_and_bits() {
        assert!(RawFrame::new(0x800, &[]).is_none());
        assert!(RawFrame::new(0x7FF, &[0; 9]).is_none());
        let f = RawFrame::new(0x123, &[1, 2, 3]).unwrap();
        assert_eq!(f.data(), &[1, 2, 3]);
        // 8 data bytes: 111 bits nominal, 24 stuff bits worst case = 135 (the usual figure).
        assert_eq!(RawFrame::new(1, &[0; 8]).unwrap().worst_case_bits(), 135);
        assert_eq!(RawFrame::new(1, &[]).unwrap().worst_case_bits(), 55);
        // A remote request carries no data, whatever length it asks for.
        let r = RawFrame::remote_request(0x029, 8).unwrap();
        assert!(r.is_remote() && r.data().is_empty() && r.is_empty());
        assert_eq!((r.len(), r.worst_case_bits()), (8, 55));
        assert!(RawFrame::remote_request(0x800, 0).is_none());
        assert!(RawFrame::remote_request(1, 9).is_none());
        assert_ne!(r, RawFrame::new(0x029, &[]).unwrap());
    }

    #[test]
    fn a_frame_from_an_array_is_the_frame_of_its_first_bytes() {
        let junk = [9, 8, 7, 6, 5, 4, 3, 2];
        for len in 0..=8u8 {
            let f = RawFrame::from_array(0x123, junk, len).unwrap();
            assert_eq!(f, RawFrame::new(0x123, &junk[..usize::from(len)]).unwrap());
        }
        assert!(RawFrame::from_array(0x800, junk, 8).is_none());
        assert!(RawFrame::from_array(0x7FF, junk, 9).is_none());
    }
}
