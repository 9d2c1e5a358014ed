//! The CAN Simple codec on any frame: parsing and decoding never panic, and whatever parses
//! re-emits to a frame that parses back to the same bytes.
#![no_main]

use canproto::{DriveProtocol, Message, OdriveCanSimple, RawFrame};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((head, body)) = data.split_first_chunk::<2>() else {
        return;
    };
    let id = u16::from_le_bytes(*head) & 0x7FF;
    let Some(f) = RawFrame::new(id, &body[..body.len().min(8)]) else {
        return;
    };
    let _ = OdriveCanSimple::default().decode(&f);
    if let Ok((node, m)) = Message::parse(&f) {
        let once = m.emit(node);
        let (node2, m2) = Message::parse(&once).expect("an emitted frame parses");
        assert_eq!(node2, node);
        assert_eq!(m2.emit(node2), once, "emit and parse are inverse on what they produce");
    }
});
