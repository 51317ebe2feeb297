//! What must hold for each fuzz target, as plain functions of the input bytes: the cargo-fuzz
//! targets in `fuzz_targets/` run them under libFuzzer, and `tests/fuzz_short.rs` runs them over
//! the seeds, every crash ever found and a short seeded mutation run in every `cargo test`.

use sixthfinger::api::stream::{requested_fps, MAX_FPS};
use sixthfinger::config::Config;
use sixthfinger::sensor::import::parse_labels;
use sixthfinger::sensor::jpeg;
use sixthfinger::sensor::recording::Recording;
use sixthfinger::servo::protocol::Decoder;
use std::path::{Component, Path};

/// Protocol 2.0 bytes from the servo (or a noisy line), in two pieces as a serial port delivers
/// them: the decoder never panics or loops, and every packet it returns encodes again.
pub fn protocol_decoder(data: &[u8]) {
    let cut = data.first().map_or(0, |b| *b as usize % data.len().max(1));
    let mut decoder = Decoder::new();
    for piece in [&data[..cut], &data[cut..]] {
        decoder.push(piece);
        while let Some(decoded) = decoder.next_packet() {
            if let Ok(packet) = decoded {
                let _ = packet.encode();
            }
        }
    }
}

/// Any text as the configuration file: it parses or is refused with a message, and a parsed one
/// validates or is refused naming a key; nothing panics.
pub fn config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(config) = Config::from_toml(text) {
        let _ = config.validate();
    }
}

/// Any text a viewer sends on the live stream: at most the stream's frame rate, or refused.
pub fn viewer_message(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(fps) = requested_fps(text) {
        assert!(fps <= MAX_FPS, "{text:?} asked for {fps} fps");
    }
}

/// A recording's three files from any bytes (the first four give the lengths of meta.json and
/// frames.csv): it opens or is refused, and every frame of one that opens can be read.
pub fn recording_reader(data: &[u8]) {
    let [m0, m1, c0, c1, rest @ ..] = data else { return };
    let meta_len = (u16::from_le_bytes([*m0, *m1]) as usize).min(rest.len());
    let (meta, rest) = rest.split_at(meta_len);
    let csv_len = (u16::from_le_bytes([*c0, *c1]) as usize).min(rest.len());
    let (csv, mjpeg) = rest.split_at(csv_len);
    if let Ok(recording) = Recording::parse(Path::new("fuzz"), meta, csv, mjpeg.to_vec()) {
        for i in 0..recording.index.len() {
            let _ = recording.jpeg(i);
        }
    }
}

/// Any bytes as a camera frame for the quarter-size JPEG decoder, on one to three threads: an
/// image as large as its header says, or a typed error; never a panic or a hang.
pub fn jpeg(data: &[u8]) {
    let threads = 1 + data.len() % 3;
    if let Ok(image) = jpeg::decode(data, threads, (0, 0)) {
        let (width, rows) = (image.width(), image.rows());
        assert_eq!(image.pixels().len(), width * rows * image.channels());
        if width > 0 && rows > 0 {
            let mut mean = [0u8; 3];
            image.box_filter(&[(0, width)], &[(0, rows)], &mut mean);
        }
    }
}

fn stays_inside(p: &Path) -> bool {
    p.components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

/// Any text as an import's grasps.csv: every row that is accepted names folders and videos that
/// stay inside the output and dataset folders.
pub fn import_labels(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(rows) = parse_labels(Path::new("grasps.csv"), text) else { return };
    for row in rows {
        for (camera, video) in &row.videos {
            let dest = Path::new(&row.object).join(&row.grasp).join(camera);
            assert!(stays_inside(&dest) && dest.components().count() == 3, "{dest:?}");
            assert!(stays_inside(Path::new(video)), "{video:?}");
        }
    }
}
