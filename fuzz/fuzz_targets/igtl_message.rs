//! OpenIGTLink messages: the first 58 bytes as a header (size-checked against 1 MiB), the
//! rest as the body; the body is also parsed as every type with a matching CRC, so the
//! content parsers see arbitrary bytes. Must never panic.
#![no_main]

use acquire::igtl::wire::{crc64, parse_body, parse_header, Header, HEADER_SIZE};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if data.len() < HEADER_SIZE {
        return;
    }
    let (head, body) = data.split_at(HEADER_SIZE);
    let Ok(head) = <&[u8; HEADER_SIZE]>::try_from(head) else { return };
    if let Ok(h) = parse_header(head, 1 << 20) {
        let _ = parse_body(&h, body);
    }
    for version in 1..=3 {
        for kind in ["IMAGE", "TRANSFORM", "POSITION", "STATUS"] {
            let h = Header {
                version,
                kind: kind.into(),
                device: String::new(),
                timestamp_secs: 0.0,
                body_size: body.len() as u64,
                crc: crc64(body),
            };
            let _ = parse_body(&h, body);
        }
    }
});
