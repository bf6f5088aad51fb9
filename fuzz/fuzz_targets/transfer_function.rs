//! Fuzz target: transfer function parsing must never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(tf) = render::TransferFunction::from_json(text, "fuzz.json") {
            assert!(tf.validate().is_ok());
        }
    }
});
