//! The bits a classic base frame (data or remote request) really occupies on the bus: its CRC-15
//! computed and its stuff bits counted, as a bus analyser sees it (`canbusload -e`). The worst case
//! ([`RawFrame::worst_case_bits`]) bounds it for scheduling; this is what a run actually used.
//!
//! ```text
//! stuffed:   SOF 1 | id 11 | RTR 1 | IDE 1 | r0 1 | DLC 4 | data 8n | CRC 15   (34 + 8n bits)
//! unstuffed: CRC delimiter 1 | ACK 1 | ACK delimiter 1 | EOF 7 | interframe space 3  (13 bits)
//! ```
//! After five equal bits in the stuffed part the transmitter inserts one of the opposite level,
//! which itself starts the next run. Two table lookups a byte (callgrind: about 330 instructions
//! a frame with the counting thread's own work); the host computes it off the control loop, the
//! MCU not at all.

use crate::RawFrame;

const POLY: u16 = 0x4599;

/// CRC-15/CAN of each byte value from a zero register, for the data field a byte at a time.
const TABLE: [u16; 256] = {
    let mut t = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut r = (i as u16) << 7;
        let mut k = 0;
        while k < 8 {
            r = if r & 0x4000 != 0 {
                ((r << 1) ^ POLY) & 0x7FFF
            } else {
                (r << 1) & 0x7FFF
            };
            k += 1;
        }
        t[i] = r;
        i += 1;
    }
    t
};

/// `crc` advanced by the `width` low bits of `value`, MSB first.
fn crc_bits(mut crc: u16, value: u32, width: u32) -> u16 {
    for b in (0..width).rev() {
        let top = (crc >> 14) & 1 != 0;
        crc = (crc << 1) & 0x7FFF;
        if top != ((value >> b) & 1 != 0) {
            crc ^= POLY;
        }
    }
    crc
}

/// `crc` advanced by one byte.
fn crc_byte(crc: u16, byte: u8) -> u16 {
    let i = usize::from(((crc >> 7) as u8) ^ byte);
    ((crc << 8) & 0x7FFF) ^ TABLE.get(i).copied().unwrap_or(0)
}

/// The stuffing state after a bit: the level of the current run (bit 2) and its length less
/// one (bits 0-1: a run of five is stuffed, so at most four are pending).
#[derive(Clone, Copy)]
struct Stuffer {
    state: u8,
    stuff: u32,
}

/// One bit through the stuffing rule: the next state and whether a stuff bit followed it.
const fn stuff_step(state: u8, bit: bool) -> (u8, bool) {
    let level = state & 4 != 0;
    let run = (state & 3) + 1;
    if level != bit {
        ((bit as u8) << 2, false)
    } else if run == 4 {
        // The fifth equal bit: a stuff bit of the other level starts the next run.
        ((!bit as u8) << 2, true)
    } else {
        (state & 4 | run, false)
    }
}

/// For each state and byte: the state after the byte's eight bits (MSB first) and the stuff
/// bits among them (at most 2), as `stuff << 3 | state`.
const STUFF: [u8; 8 * 256] = {
    let mut t = [0u8; 8 * 256];
    let mut st = 0;
    while st < 8 {
        let mut byte = 0;
        while byte < 256 {
            let (mut s, mut n, mut k) = (st as u8, 0u8, 0);
            while k < 8 {
                let (next, stuffed) = stuff_step(s, (byte >> (7 - k)) & 1 != 0);
                s = next;
                n += stuffed as u8;
                k += 1;
            }
            t[st * 256 + byte] = n << 3 | s;
            byte += 1;
        }
        st += 1;
    }
    t
};

impl Stuffer {
    /// After the start-of-frame bit: a dominant run of one.
    const fn after_sof() -> Self {
        Self { state: 0, stuff: 0 }
    }

    fn byte(&mut self, b: u8) {
        let e = STUFF
            .get(usize::from(self.state) * 256 + usize::from(b))
            .copied()
            .unwrap_or(0);
        self.state = e & 7;
        self.stuff += u32::from(e >> 3);
    }

    /// The `width` low bits of `value`, MSB first: whole bytes through the table.
    fn bits(&mut self, value: u32, width: u32) {
        let mut w = width;
        while w >= 8 {
            w -= 8;
            self.byte((value >> w) as u8);
        }
        for b in (0..w).rev() {
            let (s, stuffed) = stuff_step(self.state, (value >> b) & 1 != 0);
            self.state = s;
            self.stuff += u32::from(stuffed);
        }
    }
}

/// Bits the frame occupies on the bus with its actual stuffing, interframe space included.
pub fn exact_bits(f: &RawFrame) -> u32 {
    // After SOF: identifier, RTR (recessive for a remote request), IDE 0, r0 0, DLC: 18 bits.
    let rtr = u32::from(f.is_remote()) << 6;
    let header = (u32::from(f.id()) << 7) | rtr | (f.len() as u32 & 0xF);
    let crc = crc_bits(0, header >> 16, 3);
    let mut crc = crc_byte(crc_byte(crc, (header >> 8) as u8), header as u8);
    let mut st = Stuffer::after_sof();
    st.bits(header, 18);
    for b in f.data() {
        crc = crc_byte(crc, *b);
        st.byte(*b);
    }
    st.bits(u32::from(crc), 15);
    34 + 8 * f.data().len() as u32 + st.stuff + 13
}

/// CRC-15/CAN of a byte string (for its check value).
#[cfg(test)]
fn crc15(bytes: &[u8]) -> u16 {
    bytes.iter().fold(0, |c, b| crc_byte(c, *b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The standard check value of CRC-15/CAN.
    #[test]
    fn crc15_check_value() {
        assert_eq!(crc15(b"123456789"), 0x059E);
        // The table and the bit-by-bit form agree.
        for b in 0..=255u8 {
            assert_eq!(crc_byte(0x1234, b), crc_bits(0x1234, u32::from(b), 8));
        }
    }

    /// Worked by hand: id 0, no data: 34 dominant bits (the CRC of zeros is zero), a stuff bit
    /// after every five: 34 + 6 + 13 = 53.
    #[test]
    fn all_dominant_frame() {
        assert_eq!(exact_bits(&RawFrame::new(0, &[]).unwrap()), 53);
    }

    /// Frames of this product and extremes, against an independent derivation: the frame as a
    /// string of bits, the CRC by polynomial long division, the stuff bits by scanning the
    /// string (a 30-line Python script, run once to get these numbers).
    #[test]
    fn against_a_bit_string_derivation() {
        let cases: [(u16, &[u8], u32); 7] = [
            (0x555, &[], 48),
            (0x7FF, &[], 50),
            // Set_Input_Torque 1.0 Nm to node 1.
            (0x02E, &[0, 0, 0x80, 0x3F], 86),
            // Get_Encoder_Estimates -0.5 turn, 2 turn/s from node 1.
            (0x029, &[0, 0, 0, 0xBF, 0, 0, 0, 0x40], 124),
            // A heartbeat: WATCHDOG_TIMER_EXPIRED, IDLE, Trajectory_Done.
            (0x021, &[0, 0, 0, 1, 1, 0, 1, 0], 125),
            (0x7FF, &[0xFF; 8], 126),
            (0, &[0; 8], 127),
        ];
        for (id, data, bits) in cases {
            let f = RawFrame::new(id, data).unwrap();
            assert_eq!(exact_bits(&f), bits, "id 0x{id:03X} {data:?}");
        }
        // Remote requests: the RTR bit recessive, the length code of what is asked, no data.
        for (id, dlc, bits) in [(0x029u16, 8u8, 48u32), (0x003, 8, 50), (0x03C, 8, 48)] {
            let f = RawFrame::remote_request(id, dlc).unwrap();
            assert_eq!(exact_bits(&f), bits, "RTR id 0x{id:03X}");
            assert_eq!(exact_bits(&f), exact_bits_bitwise(&f));
        }
    }

    /// Bit by bit: the frame's bits in order, the CRC one bit at a time, a counter of equal
    /// bits that a stuff bit resets.
    fn exact_bits_bitwise(f: &RawFrame) -> u32 {
        let mut bits = std::vec![false];
        let mut put = |v: u32, w: u32| (0..w).rev().for_each(|b| bits.push((v >> b) & 1 != 0));
        put(u32::from(f.id()), 11);
        put(u32::from(f.is_remote()), 1);
        put(0, 2);
        put(f.len() as u32, 4);
        for b in f.data() {
            put(u32::from(*b), 8);
        }
        let mut crc = 0u16;
        for &b in &bits {
            let top = (crc >> 14) & 1 != 0;
            crc = (crc << 1) & 0x7FFF;
            if top != b {
                crc ^= POLY;
            }
        }
        (0..15).rev().for_each(|k| bits.push((crc >> k) & 1 != 0));
        let (mut run, mut last, mut stuff) = (0, None, 0);
        for &b in &bits {
            run = if last == Some(b) { run + 1 } else { 1 };
            last = Some(b);
            if run == 5 {
                stuff += 1;
                run = 1;
                last = Some(!b);
            }
        }
        bits.len() as u32 + stuff + 13
    }

    proptest! {
        /// The run-by-run count equals the bit-by-bit one.
        #[test]
        fn runs_equal_bit_by_bit(id in 0u16..0x800, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let f = RawFrame::new(id, &data).unwrap();
            prop_assert_eq!(exact_bits(&f), exact_bits_bitwise(&f));
            let r = RawFrame::remote_request(id, data.len() as u8).unwrap();
            prop_assert_eq!(exact_bits(&r), exact_bits_bitwise(&r));
        }

        /// Never fewer than the unstuffed frame, never more than the worst case.
        #[test]
        fn between_unstuffed_and_worst_case(id in 0u16..0x800, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let f = RawFrame::new(id, &data).unwrap();
            let bits = exact_bits(&f);
            prop_assert!(bits >= 47 + 8 * data.len() as u32);
            prop_assert!(bits <= f.worst_case_bits());
        }
    }
}
