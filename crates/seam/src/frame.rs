//! A classic CAN frame held by value (11-bit id, 0-8 data bytes), the unit the codec works on.
//! Conversions to and from any [`embedded_can::Frame`] let the same codec serve bxCAN on the MCU,
//! SocketCAN on Linux and the in-process bus of the tests.

use embedded_can::{Frame, Id, StandardId};

/// A classic data frame with a standard (11-bit) identifier.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct RawFrame {
    id: u16,
    len: u8,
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
            data: d,
        })
    }

    /// The 11-bit identifier.
    #[inline]
    pub fn id(&self) -> u16 {
        self.id
    }

    /// The data bytes.
    #[inline]
    pub fn data(&self) -> &[u8] {
        self.data.get(..usize::from(self.len)).unwrap_or(&[])
    }

    /// Data length code.
    #[inline]
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// True when the frame carries no data.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Converts from any `embedded_can` frame; None for extended ids and remote frames, which
    /// CAN Simple does not use in this product.
    #[inline]
    pub fn from_frame<F: Frame>(f: &F) -> Option<Self> {
        match f.id() {
            Id::Standard(s) if !f.is_remote_frame() => Self::new(s.as_raw(), f.data()),
            _ => None,
        }
    }

    /// Converts into any `embedded_can` frame type.
    #[inline]
    pub fn to_frame<F: Frame>(&self) -> Option<F> {
        F::new(StandardId::new(self.id)?, self.data())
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
    }
}
