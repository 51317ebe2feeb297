//! Protocol 2.0 bytes from the servo (or a noisy line), in two pieces as a serial port delivers
//! them: the decoder never panics or loops, and every packet it returns encodes again.
#![no_main]

use sixthfinger::servo::protocol::Decoder;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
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
});
