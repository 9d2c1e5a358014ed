//! The CAN Simple codec on any frame, data or remote request: parsing, decoding and the exact
//! bit count never panic, and whatever parses re-emits to a frame that parses back to the same
//! bytes.
#![no_main]

use canproto::{DriveProtocol, Message, OdriveCanSimple, RawFrame};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((head, body)) = data.split_first_chunk::<2>() else {
        return;
    };
    let raw = u16::from_le_bytes(*head);
    let id = raw & 0x7FF;
    let body = &body[..body.len().min(8)];
    // The id's top bit picks a remote request (with the body's length as its length code).
    let f = if raw & 0x8000 != 0 {
        RawFrame::remote_request(id, body.len() as u8)
    } else {
        RawFrame::new(id, body)
    };
    let Some(f) = f else {
        return;
    };
    let _ = OdriveCanSimple::default().decode(&f);
    let _ = canproto::exact_bits(&f);
    if let Some((node, cmd)) = Message::request(&f) {
        assert_eq!(cmd.frame_id(node), id, "a request names its own id");
    }
    if let Ok((node, m)) = Message::parse(&f) {
        let once = m.emit(node);
        let (node2, m2) = Message::parse(&once).expect("an emitted frame parses");
        assert_eq!(node2, node);
        assert_eq!(m2.emit(node2), once, "emit and parse are inverse on what they produce");
    }
});
