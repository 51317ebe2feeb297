//! The simulated tactile sensor: renders the simulator's contact at the configured frame rate.

use super::gel::GelRenderer;
use super::Sim;
use crate::sensor::{Frame, SensorError, TactileSource, FRAME_HEIGHT, FRAME_WIDTH};
use std::time::{Duration, Instant};

pub struct SimTactile {
    sim: Sim,
    renderer: GelRenderer,
    period: Duration,
    next_due: Option<Instant>,
    seq: u64,
}

impl SimTactile {
    pub fn new(sim: Sim, fps: f64, seed: u64) -> SimTactile {
        SimTactile { sim, renderer: GelRenderer::new(seed), period: Duration::from_secs_f64(1.0 / fps), next_due: None, seq: 0 }
    }
}

impl TactileSource for SimTactile {
    fn name(&self) -> &str {
        "sim"
    }

    fn poll_frame(&mut self, now: Instant) -> Result<Option<Frame>, SensorError> {
        let due = *self.next_due.get_or_insert(now);
        if now < due {
            return Ok(None);
        }
        // Frames are due on a fixed grid; after a stall, resume from now rather than burst.
        let next = due + self.period;
        self.next_due = Some(if next <= now { now + self.period } else { next });
        let (contact, faulted) = {
            let s = self.sim.at(now);
            (s.world.contact(), s.faults.sensor_disconnected)
        };
        if faulted {
            return Err(SensorError::Lost("simulated GelSight unplugged (injected fault)".into()));
        }
        let mut rgb = vec![0u8; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize];
        self.renderer.render(&contact, self.sim.seconds(now), &mut rgb);
        let frame = Frame { seq: self.seq, captured: now, width: FRAME_WIDTH, height: FRAME_HEIGHT, rgb };
        self.seq += 1;
        Ok(Some(frame))
    }
}
