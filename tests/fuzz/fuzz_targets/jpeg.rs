//! Any bytes as a camera frame for the quarter-size JPEG decoder: an image as large as its header
//! says, or a typed error; never a panic or a hang.
#![no_main]

#[path = "../checks.rs"]
#[allow(dead_code)]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::jpeg(data));
