//! The simulated tactile camera. Like the real one it is a [`Camera`] read by a capture thread
//! (`crate::sensor::capture`) at a fixed frame rate, so rendering never runs on the control thread
//! and the unplug fault goes through the same reconnection code as a pulled GelSight cable.
//! Each frame carries the simulator's ground truth (contact, gross slip and its onset, stick ratio,
//! normal force).

use super::gel::{GelRenderer, Indenter};
use super::Config as SimConfig;
use super::Sim;
use crate::sensor::capture::{Backoff, Camera, CaptureSource, Captured};
use crate::sensor::{Truth, FRAME_HEIGHT, FRAME_WIDTH};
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
        let mut rgb = vec![0u8; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize];
        self.renderer.render(&contact, self.sim.seconds(captured), &mut rgb);
        let truth = Truth {
            contact: contact.normal_n > 0.0,
            slipping: contact.slipping,
            slip_onset: contact.slipping && !std::mem::replace(&mut self.was_slipping, contact.slipping),
            stick_ratio: contact.stick_ratio as f32,
            normal_n: contact.normal_n as f32,
        };
        Ok(Captured { captured, width: FRAME_WIDTH, height: FRAME_HEIGHT, rgb, truth: Some(truth) })
    }

    fn close(&mut self) {
        self.open = false;
    }
}
