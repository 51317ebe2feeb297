//! A recording's three files from any bytes (the first four give the lengths of meta.json and
//! frames.csv): it opens or is refused, and every frame of one that opens can be read.
#![no_main]

use sixthfinger::sensor::recording::Recording;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let [m0, m1, c0, c1, rest @ ..] = data else { return };
    let meta_len = (u16::from_le_bytes([*m0, *m1]) as usize).min(rest.len());
    let (meta, rest) = rest.split_at(meta_len);
    let csv_len = (u16::from_le_bytes([*c0, *c1]) as usize).min(rest.len());
    let (csv, mjpeg) = rest.split_at(csv_len);
    if let Ok(recording) = Recording::parse(std::path::Path::new("fuzz"), meta, csv, mjpeg.to_vec()) {
        for i in 0..recording.index.len() {
            let _ = recording.jpeg(i);
        }
    }
});
