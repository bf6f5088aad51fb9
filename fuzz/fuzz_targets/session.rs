//! Fuzz target: session files (MCAP) must give an error or a recovered prefix, never a
//! panic or an allocation sized by an unchecked length.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = formats::session::read_session_bytes(data, Path::new("fuzz.mcap"));
});
