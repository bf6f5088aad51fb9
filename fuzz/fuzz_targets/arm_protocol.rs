//! Fuzz target: arm protocol parsing must never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
fuzz_target!(|data: &[u8]| {
    let mut split = acquire::protocol::LineSplitter::default();
    split.feed(data, |line| {
        let _ = acquire::protocol::parse_message(line);
    });
});
