//! The simulated tactile sensor. Like a real camera it captures on its own thread at a fixed
//! frame rate and hands frames over through a short queue, so rendering never runs on the control
//! thread; `poll_frame` only takes the newest frame waiting.

use super::gel::GelRenderer;
use super::Sim;
use crate::sensor::{Frame, SensorError, TactileSource, FRAME_HEIGHT, FRAME_WIDTH};
use std::sync::mpsc::{sync_channel, Receiver, TryRecvError, TrySendError};
use std::time::{Duration, Instant};

pub struct SimTactile {
    sim: Sim,
    frames: Receiver<Frame>,
}

impl SimTactile {
    /// Starts the simulated camera thread; it ends when this source is dropped.
    pub fn new(sim: Sim, fps: f64, seed: u64) -> SimTactile {
        let (tx, frames) = sync_channel::<Frame>(2);
        let camera = sim.clone();
        let period = Duration::from_secs_f64(1.0 / fps);
        std::thread::Builder::new()
            .name("sim-camera".into())
            .spawn(move || {
                let mut renderer = GelRenderer::new(seed);
                let mut next = Instant::now();
                for seq in 0.. {
                    let now = Instant::now();
                    if next > now {
                        std::thread::sleep(next - now);
                    }
                    let captured = Instant::now();
                    next = (next + period).max(captured);
                    let (contact, unplugged) = {
                        let s = camera.at(captured);
                        (s.world.contact(), s.faults.sensor_disconnected)
                    };
                    if unplugged {
                        continue;
                    }
                    let mut rgb = vec![0u8; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize];
                    renderer.render(&contact, camera.seconds(captured), &mut rgb);
                    let frame = Frame { seq, captured, width: FRAME_WIDTH, height: FRAME_HEIGHT, rgb };
                    match tx.try_send(frame) {
                        // A full queue means the consumer is behind: like a camera, drop the frame.
                        Ok(()) | Err(TrySendError::Full(_)) => {}
                        Err(TrySendError::Disconnected(_)) => break,
                    }
                }
            })
            .expect("cannot start the simulated camera thread");
        SimTactile { sim, frames }
    }
}

impl TactileSource for SimTactile {
    fn name(&self) -> &str {
        "sim"
    }

    fn poll_frame(&mut self, now: Instant) -> Result<Option<Frame>, SensorError> {
        if self.sim.at(now).faults.sensor_disconnected {
            return Err(SensorError::Lost("simulated GelSight unplugged (injected fault)".into()));
        }
        let mut newest = None;
        loop {
            match self.frames.try_recv() {
                Ok(f) => newest = Some(f),
                Err(TryRecvError::Empty) => return Ok(newest),
                Err(TryRecvError::Disconnected) => {
                    return Err(SensorError::Lost("the simulated camera thread stopped".into()));
                }
            }
        }
    }
}
