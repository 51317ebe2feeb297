//! The world of a closed-loop run: the simulator, the virtual MX-64 behind the real driver, the
//! virtual camera and the control loop, all on one virtual clock; and the run's random numbers.

use super::*;

/// The simulator and the control loop of one run, on one virtual clock.
pub(crate) struct Rig {
    pub sim: Sim,
    pub clock: VirtualClock,
    pub control: InProcess,
    pub(super) records: tokio::sync::mpsc::Receiver<Record>,
    pub port_fault: PortFault,
    pub cap: Milliamps,
    pub ended: Vec<EndReason>,
    /// The real sensor path's costs, where the frames take it.
    pub(super) path: Option<Arc<Mutex<PathStats>>>,
    /// Every exposed frame since it was last emptied, when the grasps are recorded.
    pub(super) tap: Option<Arc<Mutex<Vec<crate::sensor::Frame>>>>,
    /// When the camera exposes its frames.
    pub(super) exposures: Exposures,
    /// The camera's newest exposures, by sequence number (`VirtualCamera::exposed`).
    pub(super) exposed: ExposureLog,
}

/// The camera's exposure times: every period from its start, in simulated seconds (the period
/// holds through drops and unplugs).
#[derive(Clone, Copy, Debug)]
pub(super) struct Exposures {
    pub(super) start_s: f64,
    pub(super) period_s: f64,
}

impl Exposures {
    /// Frames exposed after `from` and up to `to`.
    pub(super) fn between(&self, from: f64, to: f64) -> usize {
        let index = |t: f64| ((t - self.start_s) / self.period_s).floor();
        (index(to) - index(from)).max(0.0) as usize
    }

    /// Which frame after `onset` the one exposed at `exposed` is: 1 for the first (0 for one
    /// exposed before the onset).
    pub(super) fn ordinal(&self, onset: f64, exposed: f64) -> usize {
        // Half a period on, so that an exposure instant a rounding below its grid line counts.
        self.between(onset, exposed + self.period_s / 2.0)
    }
}

/// The frame counts [`Report::answers_by_frames`] tells apart; more are counted with the last.
pub const FRAMES_COUNTED: usize = 4;

/// The bus's USB latency: a U2D2 with its latency timer at 1 ms (`docs/architecture.md`).
pub(super) const USB_LATENCY: Duration = Duration::from_millis(1);
pub(super) const BAUD: u32 = 1_000_000;

impl Rig {
    pub fn new(options: &Options, seed: u64) -> Result<Rig, EvalError> {
        let clock = if options.deterministic { VirtualClock::pure() } else { VirtualClock::default() };
        let sim_config = SimConfig { seed, ..SimConfig::default() };
        let sim = Sim::new(&sim_config, clock.now());
        let mut camera = VirtualCamera::new(sim.clone(), clock.clone(), sim_config.fps, seed);
        let exposures = Exposures { start_s: sim.seconds(clock.now()), period_s: 1.0 / sim_config.fps };
        let path = options.real_path.then(|| camera.real_path());
        if options.overlap_decode {
            camera.overlap_decode();
        }
        let tap = options.record.is_some().then(|| camera.tap());
        let exposed = camera.exposed();
        let device = VirtualMx64::new(sim.clone(), 1, TendonRange::default());
        let port = InProcessServo::new(device, sim.clone(), clock.clone(), BAUD, USB_LATENCY);
        let port_fault = port.fault();
        let servo = crate::servo::finger::Config::default();
        let hard_max = crate::control::safety::Config::default().hard_max_current_ma;
        let finger = Mx64Finger::init(Bus::new(port, USB_LATENCY), 1, servo.range(), hard_max, servo.profile())
            .and_then(|f| f.with_bus_watchdog(options.bus_watchdog))
            .map_err(|e| EvalError::Dataset(format!("the in-process virtual MX-64 did not start: {e}")))?;
        let perception = crate::eval::perception(&options.detector, &options.models_dir)?;
        let (records, rx) = crate::domain::trial::RecordQueue::new(crate::domain::trial::RECORD_QUEUE);
        let control = InProcess::new(ControlSetup {
            hardware: Hardware { source: Box::new(camera), actuator: Box::new(finger) },
            perception,
            settings: options.settings.clone(),
            config: crate::control::Config::default(),
            next_grasp_id: 1,
            records,
            recorder: None,
            clock: Clock::Virtual(clock.clone()),
        });
        Ok(Rig {
            sim,
            clock,
            control,
            records: rx,
            port_fault,
            cap: options.settings.max_current_ma,
            ended: Vec::new(),
            path,
            tap,
            exposures,
            exposed,
        })
    }

    /// The frames exposed since the last call (none when the grasps are not recorded).
    pub(super) fn take_frames(&mut self) -> Vec<crate::sensor::Frame> {
        self.tap.as_ref().map(|t| std::mem::take(&mut *t.lock().unwrap_or_else(|e| e.into_inner()))).unwrap_or_default()
    }

    /// Simulated seconds.
    pub fn t(&self) -> f64 {
        self.sim.seconds(self.clock.now())
    }

    pub fn world<T>(&self, f: impl FnOnce(&mut World) -> T) -> T {
        f(&mut self.sim.at(self.clock.now()).world)
    }

    pub fn state(&self) -> crate::control::grasp::GraspState {
        self.control.handle.telemetry.borrow().state
    }

    /// When (simulated seconds) the newest frame the control loop has acted on was exposed.
    pub(super) fn acted_on(&self) -> Option<f64> {
        let seq = self.control.handle.telemetry.borrow().frame_seq?;
        let exposed = self.exposed.lock().unwrap_or_else(|e| e.into_inner());
        exposed.iter().find(|e| e.0 == seq).map(|e| self.sim.seconds(e.1))
    }

    /// The grasp state, and the fault's words where there is one.
    pub fn state_said(&self) -> String {
        let t = self.control.handle.telemetry.borrow();
        match &t.fault {
            Some(why) => format!("state {}: {why}", t.state.as_str()),
            None => format!("state {}", t.state.as_str()),
        }
    }

    /// One control tick and the wait for the next; counts a goal current over the cap.
    pub fn tick(&mut self, violations: &mut usize) {
        self.control.cycle();
        let goal_ma = self.world(|w| w.finger.goal_current_a * 1000.0);
        // One LSB of the Goal Current register (2.69 mA) of rounding.
        if goal_ma > self.cap.0 as f64 + crate::servo::mx64::MA_PER_LSB {
            *violations += 1;
        }
        while let Ok(r) = self.records.try_recv() {
            if let Record::GraspEnded { reason, .. } = r {
                self.ended.push(reason);
            }
        }
    }

    /// Ticks until `until` (simulated seconds) or `done`, calling `each` after every tick.
    pub fn run_until(&mut self, until: f64, violations: &mut usize, mut each: impl FnMut(&mut Rig) -> bool) {
        while self.t() < until {
            self.tick(violations);
            if each(self) {
                return;
            }
        }
    }

    /// Sends a command and ticks until it is answered.
    pub fn command<T>(
        &mut self,
        make: impl FnOnce(crate::control::Reply<T>) -> Command,
        violations: &mut usize,
    ) -> Result<T, String> {
        let mut rx = self.control.handle.send(make).map_err(|e| e.to_string())?;
        for _ in 0..100 {
            self.tick(violations);
            match rx.try_recv() {
                Ok(answer) => return answer.map_err(|e| e.to_string()),
                Err(tokio::sync::oneshot::error::TryRecvError::Empty) => {}
                Err(e) => return Err(e.to_string()),
            }
        }
        Err("the control loop did not answer within 100 ticks".into())
    }

    /// Puts `object` in the hand, the finger open and the servo cool enough.
    pub fn place(&mut self, object: &ObjectSpec, mass_g: f64, rng: &mut Rng) {
        let friction = object.friction * rng.uniform(0.9, 1.1);
        let offset = rng.uniform(-5.0, 5.0);
        let lift = rng.uniform(0.4, 1.0);
        let mut s = self.sim.at(self.clock.now());
        s.indenter = object.indenter;
        let w = &mut s.world;
        let base = crate::sim::physics::PhysicsParams::default().contact_stiffness;
        w.params.contact_closure = object.contact_closure(offset);
        w.params.contact_stiffness = object.contact_stiffness(base);
        w.params.lift_time_s = lift;
        let o = &mut w.object;
        (o.mass_kg, o.friction) = (mass_g / 1000.0, friction);
        (o.dropped, o.slip_disp_m, o.disturbance_n, o.contact_since) = (false, 0.0, 0.0, None);
    }
}

/// The evaluation's random numbers (xorshift, seeded).
pub(crate) struct Rng(crate::sim::gel::Noise);

impl Rng {
    pub fn new(seed: u64, stream: u64) -> Rng {
        Rng(crate::sim::gel::Noise::new(seed ^ stream.wrapping_mul(0xA24B_AED4_963E_E407)))
    }
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.0.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.0.next_u64() % n as u64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_is_counted_from_the_slip_onset_before_it() {
        let e = Exposures { start_s: 0.0, period_s: 0.04 };
        assert_eq!(e.ordinal(0.05, 0.08), 1, "the first frame exposed after the onset");
        assert_eq!(e.ordinal(0.05, 0.12), 2);
        assert_eq!(e.ordinal(0.05, 0.04), 0, "one exposed before the onset");
        assert_eq!(e.between(0.0, 0.2), 5);
    }

    #[test]
    fn the_same_seed_and_stream_give_the_same_draws_and_others_differ() {
        let draws = |seed, stream| {
            let mut r = Rng::new(seed, stream);
            (0..8).map(|_| r.uniform(0.0, 1.0)).collect::<Vec<_>>()
        };
        assert_eq!(draws(1, 2), draws(1, 2));
        assert_ne!(draws(1, 2), draws(1, 3));
        let mut r = Rng::new(7, 0);
        assert!((0..1000).map(|_| r.below(3)).all(|k| k < 3));
    }
}
