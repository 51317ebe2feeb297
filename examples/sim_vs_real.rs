//! Writes docs/sim-vs-real.png: real GelSight Mini frames from the shared recordings (fixtures,
//! BSD-2-Clause, see tests/fixtures/gelsight/) beside simulated ones.
//!
//! Run: `cargo run --example sim_vs_real [OUT.png]`.
//!
//! Row 1, real: untouched gel (blue box, frame 0); an avocado pressed in (frame 80).
//! Row 2, simulated: untouched; sphere; cylinder.
//! Row 3, simulated: flat box; textured sphere; sphere under shear near μN (incipient slip: the
//! rim of the contact slips, the stuck centre carries the markers along).

use sixthfinger::sim::gel::{GelRenderer, Indenter};
use sixthfinger::sim::physics::ContactState;

const W: u32 = 320;
const H: u32 = 240;

fn fixture(name: &str) -> Vec<u8> {
    let path = format!("{}/tests/fixtures/gelsight/{name}", env!("CARGO_MANIFEST_DIR"));
    image::open(&path).unwrap_or_else(|e| panic!("{path}: {e}")).to_rgb8().into_raw()
}

fn sim(indenter: Indenter, contact: ContactState) -> Vec<u8> {
    let mut r = GelRenderer::new(1);
    r.indenter = indenter;
    let mut out = vec![0u8; (W * H * 3) as usize];
    r.render(&contact, 0.0, &mut out);
    out
}

fn main() {
    let out = std::env::args().nth(1).unwrap_or_else(|| format!("{}/docs/sim-vs-real.png", env!("CARGO_MANIFEST_DIR")));
    let pressed = ContactState { normal_n: 4.0, shear_n: 0.3, stick_ratio: 0.95, ..Default::default() };
    let sheared = ContactState { normal_n: 4.0, shear_n: 2.3, stick_ratio: 0.35, ..Default::default() };
    let blank = vec![255u8; (W * H * 3) as usize];
    let tiles = [
        fixture("untouched.png"),
        fixture("frame.png"),
        blank,
        sim(Indenter::Sphere, ContactState::default()),
        sim(Indenter::Sphere, pressed),
        sim(Indenter::Cylinder, pressed),
        sim(Indenter::Box, pressed),
        sim(Indenter::Textured, pressed),
        sim(Indenter::Sphere, sheared),
    ];
    let (cols, gap) = (3u32, 4u32);
    let rows = tiles.len() as u32 / cols;
    let mut canvas = image::RgbImage::from_pixel(
        cols * W + (cols - 1) * gap,
        rows * H + (rows - 1) * gap,
        image::Rgb([255, 255, 255]),
    );
    for (k, tile) in tiles.iter().enumerate() {
        let (ox, oy) = ((k as u32 % cols) * (W + gap), (k as u32 / cols) * (H + gap));
        for y in 0..H {
            for x in 0..W {
                let i = ((y * W + x) * 3) as usize;
                canvas.put_pixel(ox + x, oy + y, image::Rgb([tile[i], tile[i + 1], tile[i + 2]]));
            }
        }
    }
    canvas.save(&out).unwrap_or_else(|e| panic!("{out}: {e}"));
    println!("wrote {out}");
}
