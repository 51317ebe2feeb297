//! The simulated tactile camera. Like the real one it is a [`Camera`] read by a capture thread
//! (`crate::sensor::capture`) at a fixed frame rate, so rendering never runs on the control thread
//! and the unplug fault goes through the same reconnection code as a pulled GelSight cable.
//! Each frame carries the simulator's ground truth (contact, gross slip and its onset, stick ratio,
//! normal force).

use super::gel::{GelRenderer, Indenter};
use super::physics::ContactState;
use super::Config as SimConfig;
use super::Sim;
use crate::clock::VirtualClock;
use crate::sensor::capture::{Backoff, Camera, CameraError, CaptureSource, Captured};
use crate::sensor::{Frame, SensorError, TactileSource, Truth, FRAME_HEIGHT, FRAME_WIDTH};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub struct SimCamera {
    sim: Sim,
    renderer: GelRenderer,
    period: Duration,
    next: Instant,
    open: bool,
    was_slipping: bool,
}

impl SimCamera {
    pub fn new(sim: Sim, fps: f64, seed: u64, indenter: Indenter) -> SimCamera {
        let mut renderer = GelRenderer::new(seed);
        renderer.indenter = indenter;
        SimCamera {
            sim,
            renderer,
            period: Duration::from_secs_f64(1.0 / fps),
            next: Instant::now(),
            open: false,
            was_slipping: false,
        }
    }

    fn unplugged(&self) -> bool {
        self.sim.at(Instant::now()).faults.sensor_disconnected
    }
}

/// The simulated sensor as the control thread sees it.
pub fn sim_source(sim: Sim, config: &SimConfig) -> CaptureSource {
    let (fps, seed, indenter) = (config.fps, config.seed, config.indenter);
    CaptureSource::spawn("sim", move || SimCamera::new(sim, fps, seed, indenter), Backoff::default(), None)
}

impl Camera for SimCamera {
    fn open(&mut self) -> Result<String, CameraError> {
        if self.unplugged() {
            return Err(CameraError::Unplugged { opening: true });
        }
        self.open = true;
        self.next = Instant::now();
        Ok("simulated GelSight Mini".into())
    }

    fn grab(&mut self) -> Result<Captured, CameraError> {
        assert!(self.open, "grab before open");
        let now = Instant::now();
        if self.next > now {
            std::thread::sleep(self.next - now);
        }
        let captured = Instant::now();
        self.next = (self.next + self.period).max(captured);
        let (contact, slip_since, unplugged) = {
            let s = self.sim.at(captured);
            (s.world.contact(), s.world.object.slip_since, s.faults.sensor_disconnected)
        };
        if unplugged {
            return Err(CameraError::Unplugged { opening: false });
        }
        let t = self.sim.seconds(captured);
        let (rgb, truth) = expose(&mut self.renderer, &contact, t, slip_since, &mut self.was_slipping);
        Ok(Captured { captured, width: FRAME_WIDTH, height: FRAME_HEIGHT, rgb, truth: Some(truth) })
    }

    fn close(&mut self) {
        self.open = false;
    }
}

/// Renders what the gel shows at simulated time `t` with its ground truth; `slip_since`: when the
/// world's current gross slip began (s); `was_slipping` is the previous frame's gross slip, for
/// the onset flag.
fn expose(
    renderer: &mut GelRenderer,
    contact: &ContactState,
    t: f64,
    slip_since: Option<f64>,
    was_slipping: &mut bool,
) -> (Vec<u8>, Truth) {
    let mut rgb = vec![0u8; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize];
    renderer.render(contact, t, &mut rgb);
    let slipped_before = std::mem::replace(was_slipping, contact.slipping);
    let truth = Truth {
        contact: contact.normal_n > 0.0,
        slipping: contact.slipping,
        slip_onset: contact.slipping && !slipped_before,
        stick_ratio: contact.stick_ratio as f32,
        normal_n: contact.normal_n as f32,
        slipping_for_ms: match slip_since {
            Some(t0) if contact.slipping => ((t - t0).max(0.0) * 1e3) as f32,
            _ => 0.0,
        },
    };
    (rgb, truth)
}

/// The simulated camera without a thread, on a virtual clock, for the closed-loop evaluation:
/// a frame is exposed every period of virtual time and is ready at its capture instant, or on
/// the real sensor's path ([`VirtualCamera::real_path`]) once it has crossed USB and been
/// decoded. Rendering costs no virtual time; it draws the indenter of the sim's state.
/// Unplugged, it reports the loss as the capture thread does, and the frames resume where the
/// period says once it is plugged back in.
pub struct VirtualCamera {
    sim: Sim,
    clock: VirtualClock,
    renderer: GelRenderer,
    period: Duration,
    next: Instant,
    seq: u64,
    was_slipping: bool,
    /// The real sensor's path, where the frames take it.
    path: Option<CameraPath>,
    /// Where a copy of each exposed frame goes, when someone records them.
    tap: Option<Arc<Mutex<Vec<Frame>>>>,
    /// The newest exposures' sequence numbers and capture instants (see [`VirtualCamera::exposed`]).
    exposed: ExposureLog,
}

/// The newest exposures of a [`VirtualCamera`], oldest first: sequence number, capture instant.
pub type ExposureLog = Arc<Mutex<std::collections::VecDeque<(u64, Instant)>>>;

/// How many of the newest exposures [`VirtualCamera::exposed`] keeps: more than are ever in flight.
const EXPOSURES_KEPT: usize = 16;

/// The GelSight Mini's own frame size.
pub const CAMERA_WIDTH: usize = 3280;
pub const CAMERA_HEIGHT: usize = 2464;
/// USB 2.0's high-bandwidth isochronous limit, bytes per second (3 × 1024 bytes each 125 µs
/// microframe), the most a UVC camera's stream gets.
pub const USB_BYTES_PER_S: f64 = 24_576_000.0;
/// The JPEG quality of the simulated camera's MJPEG.
pub const MJPEG_QUALITY: u8 = 90;

/// The real sensor's path for the closed loop: each exposure scaled up to the camera's
/// 3280×2464 and JPEG-encoded (the camera's own work: off the clock), sent at
/// [`USB_BYTES_PER_S`], then decoded to the working image by the service's decoder as the
/// capture thread decodes a real frame: beside the control loop, which ticks on meanwhile. A
/// frame is ready its decode's wall time after its last byte arrived, or after the decoder
/// finished the frame before; one that would wait longer than a frame period for the decoder is
/// dropped, as a camera read too slowly drops frames.
struct CameraPath {
    /// Decoded frames (or why one did not decode) on their way, with when each is ready.
    in_flight: std::collections::VecDeque<(Result<Frame, SensorError>, Instant)>,
    /// When the decoder is done with the frames it has been given.
    decoder_free: Option<Instant>,
    /// What if the decoder were handed the bytes as they arrive: a frame's decode starts with
    /// its first byte, and the frame is ready once both its last byte arrived and its decode's
    /// time passed. V4L2 hands over whole frames only; this measures what that costs.
    overlapped: bool,
    stats: Arc<Mutex<PathStats>>,
}

/// What the frames cost on the real path, frame by frame.
#[derive(Clone, Debug, Default)]
pub struct PathStats {
    pub jpeg_bytes: Vec<f64>,
    pub transfer_ms: Vec<f64>,
    pub decode_ms: Vec<f64>,
}

impl VirtualCamera {
    pub fn new(sim: Sim, clock: VirtualClock, fps: f64, seed: u64) -> VirtualCamera {
        let renderer = GelRenderer::new(seed);
        let next = clock.now();
        VirtualCamera {
            sim,
            clock,
            renderer,
            period: Duration::from_secs_f64(1.0 / fps),
            next,
            seq: 0,
            was_slipping: false,
            path: None,
            tap: None,
            exposed: Default::default(),
        }
    }

    /// Where the newest exposures are listed, by sequence number with their capture instant:
    /// what a frame the control loop names was exposed at, once the camera is its.
    pub fn exposed(&self) -> ExposureLog {
        self.exposed.clone()
    }

    /// Keeps a copy of every exposed frame, with its ground truth, as the detectors get it: as
    /// rendered, or on the real path as decoded (a frame the decoder dropped is not kept);
    /// returns where they gather. The taker empties it.
    pub fn tap(&mut self) -> Arc<Mutex<Vec<Frame>>> {
        let frames = Arc::new(Mutex::new(Vec::new()));
        self.tap = Some(frames.clone());
        frames
    }

    /// Sends the frames the real sensor's way (see [`CameraPath`]); returns where their costs
    /// are counted.
    pub fn real_path(&mut self) -> Arc<Mutex<PathStats>> {
        let stats = Arc::new(Mutex::new(PathStats::default()));
        self.path = Some(CameraPath {
            in_flight: Default::default(),
            decoder_free: None,
            overlapped: false,
            stats: stats.clone(),
        });
        stats
    }

    /// On the real path, decodes each frame while its bytes arrive (see [`CameraPath`]): a
    /// what-if, not a path the GelSight Mini's driver offers.
    pub fn overlap_decode(&mut self) {
        if let Some(path) = self.path.as_mut() {
            path.overlapped = true;
        }
    }

    /// The decoded frame in flight that is ready by `now`.
    fn deliver(&mut self, now: Instant) -> Result<Option<Frame>, SensorError> {
        let Some(path) = self.path.as_mut() else { return Ok(None) };
        if path.in_flight.front().is_none_or(|f| f.1 > now) {
            return Ok(None);
        }
        path.in_flight.pop_front().expect("looked at").0.map(Some)
    }

    /// Puts `frame`, exposed and encoded as `jpeg`, on the real path: over the wire, then
    /// through the decoder once it is free (see [`CameraPath`]), which decodes over its pixels.
    fn send(&mut self, mut frame: Frame, jpeg: &[u8]) {
        let (period, clock, tap) = (self.period, &self.clock, &self.tap);
        let Some(path) = self.path.as_mut() else { return };
        let arrives = frame.captured + Duration::from_secs_f64(jpeg.len() as f64 / USB_BYTES_PER_S);
        let first_byte = if path.overlapped { frame.captured } else { arrives };
        let starts = path.decoder_free.map_or(first_byte, |free| free.max(first_byte));
        if starts > first_byte + period {
            return;
        }
        let (decoded, took) = clock.excluding(|| {
            let wall = Instant::now();
            let decoded = crate::sensor::decode::decode_frame(jpeg, &mut frame.rgb);
            // On a pure clock work takes no time, the decode's included.
            (decoded, if clock.counts_work() { wall.elapsed() } else { Duration::ZERO })
        });
        let ready = (starts + took).max(arrives);
        path.decoder_free = Some(ready);
        let mut stats = path.stats.lock().unwrap_or_else(|e| e.into_inner());
        stats.jpeg_bytes.push(jpeg.len() as f64);
        stats.transfer_ms.push((arrives - frame.captured).as_secs_f64() * 1e3);
        stats.decode_ms.push(took.as_secs_f64() * 1e3);
        if decoded.is_ok() {
            keep(tap, clock, &frame);
        }
        let frame = decoded.map(|()| frame).map_err(SensorError::Decode);
        path.in_flight.push_back((frame, ready));
    }
}

/// Puts a copy of `frame` where `tap` gathers them, if someone records them; off the clock.
fn keep(tap: &Option<Arc<Mutex<Vec<Frame>>>>, clock: &VirtualClock, frame: &Frame) {
    if let Some(tap) = tap {
        clock.excluding(|| tap.lock().unwrap_or_else(|e| e.into_inner()).push(frame.clone()));
    }
}

/// `rgb` (`w`×`h`) scaled up by bilinear interpolation (pixel centres aligned) to fill the
/// rectangle `inner` (x, y, width, height) of an `ow`×`oh` image; outside it the edge pixels
/// repeat.
pub fn upscale(rgb: &[u8], w: usize, h: usize, ow: usize, oh: usize, inner: (usize, usize, usize, usize)) -> Vec<u8> {
    // Source position of each output column and row, in 1/256 of a pixel.
    let taps = |n: usize, on: usize, start: usize, len: usize| -> Vec<(usize, u32)> {
        (0..on)
            .map(|o| {
                let x = ((o as f64 - start as f64 + 0.5) * n as f64 / len as f64 - 0.5).clamp(0.0, (n - 1) as f64);
                let i = (x.floor() as usize).min(n.saturating_sub(2));
                (i, ((x - i as f64) * 256.0).round() as u32)
            })
            .collect()
    };
    let (xs, ys) = (taps(w, ow, inner.0, inner.2), taps(h, oh, inner.1, inner.3));
    // Each source row scaled across once (a value ≤ 255 × 256 fits 16 bits); an output row is
    // then two of them blended, which is the same integer arithmetic as blending down first.
    let across = |y: usize| -> Vec<u16> {
        let src = &rgb[y * w * 3..][..w * 3];
        let mut line = vec![0u16; ow * 3];
        for (o, &(x, fx)) in line.chunks_exact_mut(3).zip(&xs) {
            let x1 = (x + 1).min(w - 1);
            for k in 0..3 {
                o[k] = (src[x * 3 + k] as u32 * (256 - fx) + src[x1 * 3 + k] as u32 * fx) as u16;
            }
        }
        line
    };
    let rows: Vec<Vec<u16>> = (0..h).map(across).collect();
    let mut out = vec![0u8; ow * oh * 3];
    for (line, &(y, fy)) in out.chunks_exact_mut(ow * 3).zip(&ys) {
        let (a, b) = (&rows[y], &rows[(y + 1).min(h - 1)]);
        for ((o, &a), &b) in line.iter_mut().zip(a).zip(b) {
            *o = ((a as u32 * (256 - fy) + b as u32 * fy + (1 << 15)) >> 16) as u8;
        }
    }
    out
}

/// The camera's MJPEG of a working-size frame, encoded at [`MJPEG_QUALITY`] without restart
/// markers (whether the GelSight Mini's frames carry them is not known, so the decode is not
/// credited with them). The working image is what the official preprocessing keeps of the
/// camera's frame, so it is scaled up into the frame's centre, [`CROP`](crate::sensor::decode::CROP)
/// short of each border, and the gel's margin around it repeats its edge.
pub fn camera_mjpeg(rgb: &[u8]) -> Vec<u8> {
    let crop = crate::sensor::decode::CROP;
    let (x0, y0) = ((CAMERA_WIDTH as f64 * crop).round() as usize, (CAMERA_HEIGHT as f64 * crop).round() as usize);
    let inner = (x0, y0, CAMERA_WIDTH - 2 * x0, CAMERA_HEIGHT - 2 * y0);
    let big = upscale(rgb, FRAME_WIDTH as usize, FRAME_HEIGHT as usize, CAMERA_WIDTH, CAMERA_HEIGHT, inner);
    let mut jpeg = Vec::with_capacity(1 << 20);
    let mut encoder = jpeg_encoder::Encoder::new(&mut jpeg, MJPEG_QUALITY);
    // 4:2:2, as a UVC camera's MJPEG made from its sensor's YUYV commonly is.
    encoder.set_sampling_factor(jpeg_encoder::SamplingFactor::F_2_1);
    encoder
        .encode(&big, CAMERA_WIDTH as u16, CAMERA_HEIGHT as u16, jpeg_encoder::ColorType::Rgb)
        .expect("a frame of the right size encodes");
    jpeg
}

impl TactileSource for VirtualCamera {
    fn name(&self) -> &str {
        "sim"
    }

    fn poll_frame(&mut self, now: Instant) -> Result<Option<Frame>, SensorError> {
        if self.next > now {
            return self.deliver(now);
        }
        // The newest exposure due; any older ones were dropped, as a camera drops them.
        let behind = (now - self.next).as_secs_f64() / self.period.as_secs_f64();
        let skipped = behind.floor() as u32;
        let captured = self.next + self.period * skipped;
        self.next = captured + self.period;
        self.seq += skipped as u64;
        let (contact, slip_since, unplugged) = {
            let s = self.sim.at(captured);
            self.renderer.indenter = s.indenter;
            (s.world.contact(), s.world.object.slip_since, s.faults.sensor_disconnected)
        };
        if unplugged {
            return Err(SensorError::Unplugged);
        }
        let t = self.sim.seconds(captured);
        let (renderer, was_slipping) = (&mut self.renderer, &mut self.was_slipping);
        let (rgb, truth) = self.clock.excluding(|| expose(renderer, &contact, t, slip_since, was_slipping));
        let seq = self.seq;
        self.seq += 1;
        {
            let mut exposed = self.exposed.lock().unwrap_or_else(|e| e.into_inner());
            if exposed.len() == EXPOSURES_KEPT {
                exposed.pop_front();
            }
            exposed.push_back((seq, captured));
        }
        let frame = Frame { seq, captured, width: FRAME_WIDTH, height: FRAME_HEIGHT, rgb, truth: Some(truth) };
        if self.path.is_none() {
            keep(&self.tap, &self.clock, &frame);
            return Ok(Some(frame));
        }
        let jpeg = self.clock.excluding(|| camera_mjpeg(&frame.rgb));
        self.send(frame, &jpeg);
        self.deliver(now)
    }

    fn wait_until(&mut self, deadline: Instant) -> bool {
        let arrival = self.path.as_ref().and_then(|p| p.in_flight.front().map(|f| f.1));
        let next = arrival.map_or(self.next, |a| a.min(self.next));
        let early = next < deadline;
        self.clock.sleep_until(if early { next } else { deadline });
        early
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upscaling_keeps_flat_areas_flat_and_ramps_straight() {
        let (w, h) = (8, 4);
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                rgb[(y * w + x) * 3..][..3].copy_from_slice(&[(x * 32) as u8, 100, (y * 60) as u8]);
            }
        }
        let big = upscale(&rgb, w, h, 80, 40, (0, 0, 80, 40));
        for y in 0..40 {
            for x in 0..80 {
                let p = &big[(y * 80 + x) * 3..][..3];
                assert_eq!(p[1], 100, "a flat channel stays flat at ({x}, {y})");
                // Between the centres of source pixels, the ramp is linear (x/10 − 0.45 source
                // pixels, held at the edges).
                let sx = (x as f64 / 10.0 + 0.05 - 0.5).clamp(0.0, 7.0);
                assert!((p[0] as f64 - sx * 32.0).abs() <= 1.0, "({x}, {y}): {} against {}", p[0], sx * 32.0);
            }
        }
    }

    #[test]
    fn upscaling_is_bilinear_interpolation_pixel_by_pixel() {
        // Each output pixel against the two-by-two blend of its source pixels, computed alone.
        let (w, h, ow, oh, inner) = (7, 5, 61, 43, (4, 3, 50, 36));
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 97 % 256) as u8).collect();
        let big = upscale(&rgb, w, h, ow, oh, inner);
        let tap = |o: usize, n: usize, start: usize, len: usize| {
            let x = ((o as f64 - start as f64 + 0.5) * n as f64 / len as f64 - 0.5).clamp(0.0, (n - 1) as f64);
            let i = (x.floor() as usize).min(n - 2);
            (i, ((x - i as f64) * 256.0).round() as u32)
        };
        for oy in 0..oh {
            let (y, fy) = tap(oy, h, inner.1, inner.3);
            for ox in 0..ow {
                let (x, fx) = tap(ox, w, inner.0, inner.2);
                for k in 0..3 {
                    let p = |x: usize, y: usize| rgb[(y * w + x) * 3 + k] as u32;
                    let top = p(x, y) * (256 - fx) + p(x + 1, y) * fx;
                    let bottom = p(x, y + 1) * (256 - fx) + p(x + 1, y + 1) * fx;
                    let want = ((top * (256 - fy) + bottom * fy + (1 << 15)) >> 16) as u8;
                    assert_eq!(big[(oy * ow + ox) * 3 + k], want, "({ox}, {oy}) channel {k}");
                }
            }
        }
    }

    #[test]
    fn on_the_real_path_a_frame_arrives_after_its_transfer_and_decoded() {
        let clock = VirtualClock::default();
        let sim = Sim::new(&SimConfig::default(), clock.now());
        let mut camera = VirtualCamera::new(sim, clock.clone(), 25.0, 1);
        let stats = camera.real_path();
        let tap = camera.tap();
        // Exposed at once, but its bytes are still on the wire, then in the decoder.
        let before = clock.now();
        assert!(camera.poll_frame(clock.now()).unwrap().is_none());
        let polled = clock.now() - before;
        let s = stats.lock().unwrap().clone();
        let decode = Duration::from_secs_f64(s.decode_ms[0] / 1e3);
        assert!(polled < decode / 2, "the decode ({decode:?}) does not hold the caller ({polled:?})");
        let frame = loop {
            let asked = clock.now();
            let early = camera.wait_until(asked + Duration::from_secs(1));
            assert!(
                early && clock.now() - asked <= Duration::from_millis(40),
                "wakes for the frame or the next exposure"
            );
            if let Some(frame) = camera.poll_frame(clock.now()).unwrap() {
                break frame;
            }
        };
        let exposed = frame.captured;
        assert!(frame.seq == 0 && exposed <= before, "stamped at its exposure");
        let kb = s.jpeg_bytes[0] / 1024.0;
        assert!((100.0..2000.0).contains(&kb), "an 8-megapixel MJPEG frame: {kb:.0} kB");
        let wire_ms = s.jpeg_bytes[0] / USB_BYTES_PER_S * 1e3;
        assert!((s.transfer_ms[0] - wire_ms).abs() < 0.01, "{} ms on the wire", s.transfer_ms[0]);
        let ready = Duration::from_secs_f64(wire_ms / 1e3) + decode;
        assert!(clock.now() - exposed >= ready, "ready after its transfer and its decode");
        assert!(clock.now() - exposed < ready + Duration::from_millis(20), "and not much later");
        // The decoded frame is the rendered one, through the camera's size and back.
        let mut direct = VirtualCamera::new(Sim::new(&SimConfig::default(), exposed), VirtualClock::default(), 25.0, 1);
        let rendered = direct.poll_frame(direct.clock.now()).unwrap().unwrap();
        let mse = frame.rgb.iter().zip(&rendered.rgb).map(|(a, b)| (*a as f64 - *b as f64).powi(2)).sum::<f64>()
            / frame.rgb.len() as f64;
        assert!(10.0 * (255.0f64.powi(2) / mse).log10() > 35.0, "MSE {mse:.1}");
        // A recording keeps the frame the detectors got, decoded, with its truth.
        let kept = std::mem::take(&mut *tap.lock().unwrap());
        let first = kept.first().expect("the tap kept the exposed frame");
        assert_eq!((first.seq, &first.rgb, first.truth), (frame.seq, &frame.rgb, frame.truth));
        assert_ne!(first.rgb, rendered.rgb, "the decoded frame, not the rendered one");
    }

    #[test]
    fn a_decode_overlapped_with_the_transfer_is_ready_when_both_are_done() {
        let clock = VirtualClock::default();
        let sim = Sim::new(&SimConfig::default(), clock.now());
        let mut camera = VirtualCamera::new(sim, clock.clone(), 25.0, 1);
        let stats = camera.real_path();
        camera.overlap_decode();
        let frame = loop {
            camera.wait_until(clock.now() + Duration::from_secs(1));
            if let Some(frame) = camera.poll_frame(clock.now()).unwrap() {
                break frame;
            }
        };
        let s = stats.lock().unwrap().clone();
        let (wire, decode) =
            (Duration::from_secs_f64(s.transfer_ms[0] / 1e3), Duration::from_secs_f64(s.decode_ms[0] / 1e3));
        let took = clock.now() - frame.captured;
        assert!(took >= wire.max(decode), "not before its last byte nor its decode's time: {took:?}");
        // In series they would take the sum: the overlap saves most of the shorter.
        assert!(took + wire.min(decode) / 2 < wire + decode, "{took:?}: wire {wire:?}, decode {decode:?}");
    }
}
