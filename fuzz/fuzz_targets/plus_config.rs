//! Fuzz target: plus config parsing must never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = formats::PlusConfig::from_bytes(data, Path::new("fuzz.xml"));
});
