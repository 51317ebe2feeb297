//! A test image for the JPEG decoder's tests, shared by its unit tests
//! (`server/sensor/jpeg/tests.rs`) and `tests/jpeg.rs`.

/// An RGB8 test image: smooth gradients, a sharp edge and fine texture.
pub fn picture(w: usize, h: usize) -> Vec<u8> {
    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            let edge = if x > w / 3 { 200 } else { 60 };
            let texture = ((x * 7 + y * 13) % 17) as u8 * 3;
            rgb[i] = (x * 255 / w) as u8;
            rgb[i + 1] = edge - texture;
            rgb[i + 2] = (y * 255 / h) as u8 ^ texture;
        }
    }
    rgb
}
