//! Any text a viewer sends on the live stream: at most the stream's frame rate, or refused.
#![no_main]

use sixthfinger::api::stream::{requested_fps, MAX_FPS};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(fps) = requested_fps(text) {
        assert!(fps <= MAX_FPS);
    }
});
