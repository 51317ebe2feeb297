//! Any text as the configuration file: it parses or is refused with a message, and a parsed one
//! validates or is refused naming a key; nothing panics.
#![no_main]

use sixthfinger::config::Config;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(config) = Config::from_toml(text) {
        let _ = config.validate();
    }
});
