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
use crate::sensor::capture::{Backoff, Camera, CaptureSource, Captured};
use crate::sensor::{Frame, SensorError, TactileSource, Truth, FRAME_HEIGHT, FRAME_WIDTH};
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
    fn open(&mut self) -> Result<String, String> {
        if self.unplugged() {
            return Err("simulated GelSight Mini unplugged (injected fault): no such device".into());
        }
        self.open = true;
        self.next = Instant::now();
        Ok("simulated GelSight Mini".into())
    }

    fn grab(&mut self) -> Result<Captured, String> {
        assert!(self.open, "grab before open");
        let now = Instant::now();
        if self.next > now {
            std::thread::sleep(self.next - now);
        }
        let captured = Instant::now();
        self.next = (self.next + self.period).max(captured);
        let (contact, unplugged) = {
            let s = self.sim.at(captured);
            (s.world.contact(), s.faults.sensor_disconnected)
        };
        if unplugged {
            return Err("simulated GelSight Mini unplugged (injected fault)".into());
        }
        let (rgb, truth) = expose(&mut self.renderer, &contact, self.sim.seconds(captured), &mut self.was_slipping);
        Ok(Captured { captured, width: FRAME_WIDTH, height: FRAME_HEIGHT, rgb, truth: Some(truth) })
    }

    fn close(&mut self) {
        self.open = false;
    }
}

/// Renders what the gel shows at simulated time `t` with its ground truth; `was_slipping` is the
/// previous frame's gross slip, for the onset flag.
fn expose(renderer: &mut GelRenderer, contact: &ContactState, t: f64, was_slipping: &mut bool) -> (Vec<u8>, Truth) {
    let mut rgb = vec![0u8; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize];
    renderer.render(contact, t, &mut rgb);
    let slipped_before = std::mem::replace(was_slipping, contact.slipping);
    let truth = Truth {
        contact: contact.normal_n > 0.0,
        slipping: contact.slipping,
        slip_onset: contact.slipping && !slipped_before,
        stick_ratio: contact.stick_ratio as f32,
        normal_n: contact.normal_n as f32,
    };
    (rgb, truth)
}

/// The simulated camera without a thread, on a virtual clock, for the closed-loop evaluation:
/// a frame is exposed every period of virtual time and is ready at its capture instant (the
/// real sensor's transfer and decode are not simulated: `docs/evaluation.md`). Rendering costs
/// no virtual time; it draws the indenter of the sim's state. Unplugged, it reports the loss as the capture thread does, and the frames
/// resume where the period says once it is plugged back in.
pub struct VirtualCamera {
    sim: Sim,
    clock: VirtualClock,
    renderer: GelRenderer,
    period: Duration,
    next: Instant,
    seq: u64,
    was_slipping: bool,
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
        }
    }
}

impl TactileSource for VirtualCamera {
    fn name(&self) -> &str {
        "sim"
    }

    fn poll_frame(&mut self, now: Instant) -> Result<Option<Frame>, SensorError> {
        if self.next > now {
            return Ok(None);
        }
        // The newest exposure due; any older ones were dropped, as a camera drops them.
        let behind = (now - self.next).as_secs_f64() / self.period.as_secs_f64();
        let skipped = behind.floor() as u32;
        let captured = self.next + self.period * skipped;
        self.next = captured + self.period;
        self.seq += skipped as u64;
        let (contact, unplugged) = {
            let s = self.sim.at(captured);
            self.renderer.indenter = s.indenter;
            (s.world.contact(), s.faults.sensor_disconnected)
        };
        if unplugged {
            return Err(SensorError::Lost("simulated GelSight Mini unplugged (injected fault)".into()));
        }
        let t = self.sim.seconds(captured);
        let (renderer, was_slipping) = (&mut self.renderer, &mut self.was_slipping);
        let (rgb, truth) = self.clock.excluding(|| expose(renderer, &contact, t, was_slipping));
        let seq = self.seq;
        self.seq += 1;
        Ok(Some(Frame { seq, captured, width: FRAME_WIDTH, height: FRAME_HEIGHT, rgb, truth: Some(truth) }))
    }

    fn wait_until(&mut self, deadline: Instant) -> bool {
        let early = self.next < deadline;
        self.clock.sleep_until(if early { self.next } else { deadline });
        early
    }
}
