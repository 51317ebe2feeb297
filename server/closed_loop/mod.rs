//! `sixthfinger eval closed-loop`: the paper's experiment on the simulator, in closed loop. The
//! real control loop ([`crate::control::InProcess`]: grasp machine, force policy, safety rules)
//! runs with the chosen detectors on the gel renderer's frames at 25 fps and drives the virtual
//! MX-64 through the real driver, over an in-process port; all of it on a virtual clock that
//! skips the waits, so it runs faster than real time while every computation costs what it
//! costs (or, `deterministic`, nothing, so that a run repeats exactly).
//!
//! Each grasp: the object is put in the hand (randomised placement, friction, lift), Start is
//! pressed, the patient lifts; during the hold the arm jerks once (a disturbance of a part of the
//! weight); Release is pressed. A pour adds water to the held cup instead. What counts, and how,
//! is in `docs/evaluation.md`; the JSON keys of [`Report`] are an interface.

pub mod faults;
pub mod objects;
mod record;

use crate::clock::{Clock, VirtualClock};
use crate::control::{Command, ControlSetup, Hardware, InProcess};
use crate::domain::settings::GraspSettings;
use crate::domain::trial::{EndReason, Record};
use crate::eval::EvalError;
use crate::servo::bus::Bus;
use crate::servo::finger::Mx64Finger;
use crate::servo::mx64::TendonRange;
use crate::sim::mx64::VirtualMx64;
use crate::sim::physics::{World, G};
use crate::sim::tactile::{ExposureLog, PathStats, VirtualCamera};
use crate::sim::wire::{InProcessServo, PortFault};
use crate::sim::{Config as SimConfig, Sim};
use crate::units::Milliamps;
use objects::{ObjectSpec, OBJECTS};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What to run.
#[derive(Clone, Debug)]
pub struct Options {
    pub seed: u64,
    pub grasps_per_object: usize,
    pub pours: usize,
    pub detector: String,
    pub models_dir: PathBuf,
    pub settings: GraspSettings,
    /// Work takes no virtual time: the run repeats exactly, and the latencies leave out what
    /// the detectors and the driver cost.
    pub deterministic: bool,
    /// Objects run side by side on this many threads.
    pub threads: usize,
    /// Only these objects (by name); empty: all of them.
    pub objects: Vec<String>,
    /// Frames take the real sensor's path: the camera's 3280×2464 MJPEG, its USB transfer and
    /// the decode (`sim::tactile::VirtualCamera::real_path`).
    pub real_path: bool,
    /// With `real_path`: decode each frame while its bytes arrive, a what-if the camera's
    /// driver does not offer (`sim::tactile::VirtualCamera::overlap_decode`).
    pub overlap_decode: bool,
    /// Record every grasp's frames as the detectors saw them (as rendered, or decoded on the
    /// real path), with their ground truth, under this folder, as a labelled dataset for
    /// training ([`record`]).
    pub record: Option<PathBuf>,
    /// The virtual MX-64's Bus Watchdog: the servo configuration's (`[servo] bus_watchdog_ms`).
    pub bus_watchdog: Duration,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            seed: 1,
            grasps_per_object: 30,
            pours: 30,
            detector: "baseline".into(),
            models_dir: crate::eval::default_models_dir(),
            settings: GraspSettings::default(),
            deterministic: false,
            threads: 1,
            objects: Vec::new(),
            real_path: false,
            overlap_decode: false,
            record: None,
            bus_watchdog: crate::servo::finger::Config::default().bus_watchdog(),
        }
    }
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ObjectResult {
    pub object: String,
    pub tuned: bool,
    pub grasps: usize,
    pub successes: usize,
    pub crushes: usize,
}

/// One grasp's outcome.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct GraspOutcome {
    pub object: String,
    pub pour: bool,
    pub success: bool,
    /// Why it failed, if it did.
    pub failure: Option<String>,
    pub crushed: bool,
    pub cap_violations: usize,
    /// Start pressed → the lifted object held without slip for half a second.
    pub grasp_time_s: Option<f64>,
    /// Peak normal force over the least that would have held it.
    pub peak_grip_ratio: Option<f64>,
    /// True slip onset → raised Goal Current written, for each slip that began while watched.
    pub latencies_ms: Vec<f64>,
    /// For each of those slips, the frame the raise was decided on, counted from the onset: 1 for
    /// the first frame exposed after it.
    pub frames_to_answer: Vec<usize>,
    /// Slips that ended (or dropped the object) before the grip was raised.
    pub unanswered: usize,
}

/// The evaluation's result. Its keys are read by other tools.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Report {
    pub grasps: usize,
    pub grasp_success_rate: f64,
    pub pours: usize,
    pub pouring_success_rate: f64,
    pub latency_ms_median: f64,
    pub latency_ms_p99: f64,
    pub slips_answered: usize,
    pub slips_unanswered: usize,
    /// The answered slips by the frame the raise was decided on, counted from the onset: entry k
    /// counts those decided on the k-th frame exposed after it, the last entry those on the
    /// [`FRAMES_COUNTED`]-th or later. On the first frame after the onset a slip has moved for
    /// 0–40 ms; each further frame costs a period.
    pub answers_by_frames: Vec<usize>,
    pub peak_grip_ratio_median: f64,
    pub crushes: usize,
    pub cap_violations: usize,
    pub grasp_time_s_median: f64,
    pub untuned_success_rate: f64,
    pub per_object: Vec<ObjectResult>,
    pub failures: Vec<GraspOutcome>,
    /// Every grasp, in order.
    pub outcomes: Vec<GraspOutcome>,
    pub detector: String,
    pub force_policy: String,
    pub initial_current_ma: i32,
    pub seed: u64,
    pub deterministic: bool,
    /// Simulated seconds over wall seconds.
    pub speed_vs_real_time: f64,
    /// A frame's capture (its exposure) → its decision on the control thread: transfer, decode,
    /// rating and hand-over (the medians of the loop's telemetry at the end of each grasp).
    pub capture_to_decision_ms_median: f64,
    /// Where the frames' time went on the real sensor's path (with `real_path` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub real_path: Option<PathReport>,
}

impl Report {
    /// [`answers_by_frames`](Report::answers_by_frames) in words: "1: 300, 2: 50, 3: 2" (the
    /// slips answered after each count of frames), from the first count that has any to the last.
    pub fn answers_by_frames_said(&self) -> String {
        let by = &self.answers_by_frames;
        let Some(first) = by.iter().position(|&n| n > 0) else { return "no".into() };
        let last = by.iter().rposition(|&n| n > 0).unwrap_or(first);
        (first..=last)
            .map(|k| format!("{k}{}: {}", if k == FRAMES_COUNTED { "+" } else { "" }, by[k]))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// The real sensor path's costs per frame, medians and 99th percentiles over the run.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PathReport {
    pub frames: usize,
    pub jpeg_kb_median: f64,
    /// Exposure → the frame's last byte over USB.
    pub transfer_ms_median: f64,
    pub decode_ms_median: f64,
    pub decode_ms_p99: f64,
    /// The detectors' time per frame: the medians of the control loop's telemetry (its median
    /// and 99th percentile over its last 250 frames) at the end of each grasp.
    pub rating_ms_median: f64,
    pub rating_ms_p99: f64,
}

/// What one object's series measured of the real path.
#[derive(Default)]
struct PathSample {
    stats: PathStats,
    rating_ms: Vec<f64>,
    rating_ms_p99: Vec<f64>,
    decision_ms: Vec<f64>,
}

/// The simulator and the control loop of one run, on one virtual clock.
pub(crate) struct Rig {
    pub sim: Sim,
    pub clock: VirtualClock,
    pub control: InProcess,
    records: tokio::sync::mpsc::Receiver<Record>,
    pub port_fault: PortFault,
    pub cap: Milliamps,
    pub ended: Vec<EndReason>,
    /// The real sensor path's costs, where the frames take it.
    path: Option<Arc<Mutex<PathStats>>>,
    /// Every exposed frame since it was last emptied, when the grasps are recorded.
    tap: Option<Arc<Mutex<Vec<crate::sensor::Frame>>>>,
    /// When the camera exposes its frames.
    exposures: Exposures,
    /// The camera's newest exposures, by sequence number (`VirtualCamera::exposed`).
    exposed: ExposureLog,
}

/// The camera's exposure times: every period from its start, in simulated seconds (the period
/// holds through drops and unplugs).
#[derive(Clone, Copy, Debug)]
struct Exposures {
    start_s: f64,
    period_s: f64,
}

impl Exposures {
    /// Frames exposed after `from` and up to `to`.
    fn between(&self, from: f64, to: f64) -> usize {
        let index = |t: f64| ((t - self.start_s) / self.period_s).floor();
        (index(to) - index(from)).max(0.0) as usize
    }

    /// Which frame after `onset` the one exposed at `exposed` is: 1 for the first (0 for one
    /// exposed before the onset).
    fn ordinal(&self, onset: f64, exposed: f64) -> usize {
        // Half a period on, so that an exposure instant a rounding below its grid line counts.
        self.between(onset, exposed + self.period_s / 2.0)
    }
}

/// The frame counts [`Report::answers_by_frames`] tells apart; more are counted with the last.
pub const FRAMES_COUNTED: usize = 4;

/// The bus's USB latency: a U2D2 with its latency timer at 1 ms (`docs/architecture.md`).
const USB_LATENCY: Duration = Duration::from_millis(1);
const BAUD: u32 = 1_000_000;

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
    fn take_frames(&mut self) -> Vec<crate::sensor::Frame> {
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
    fn acted_on(&self) -> Option<f64> {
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

/// Whether a slip that begins in `state` is one the grip must answer: the finger is on the object.
fn watched(state: crate::control::grasp::GraspState) -> bool {
    use crate::control::grasp::GraspState;
    matches!(state, GraspState::Touching | GraspState::Holding | GraspState::Regrip)
}

/// How a slip onset and the grip's answer to it are matched.
struct SlipWatch {
    exposures: Exposures,
    /// The onset being answered (s) and the goal current at that moment.
    pending: Option<(f64, f64)>,
    latencies_ms: Vec<f64>,
    frames_to_answer: Vec<usize>,
    unanswered: usize,
}

impl SlipWatch {
    fn new(exposures: Exposures) -> SlipWatch {
        SlipWatch { exposures, pending: None, latencies_ms: vec![], frames_to_answer: vec![], unanswered: 0 }
    }

    /// Looks at the world after a tick: `watching` whether a slip now must be answered,
    /// `acted_on` when the newest frame the loop acted on was exposed (the one a raise written in
    /// this tick was decided on).
    fn look(&mut self, w: &World, watching: bool, acted_on: Option<f64>) {
        let f = &w.finger;
        match (self.pending, w.object.slip_since) {
            (Some((t0, i0)), _) if f.goal_current_a > i0 + 1e-6 && f.goal_current_at >= t0 => {
                self.latencies_ms.push((f.goal_current_at - t0) * 1e3);
                let decided_on = acted_on.unwrap_or(f.goal_current_at).min(f.goal_current_at);
                self.frames_to_answer.push(self.exposures.ordinal(t0, decided_on));
                self.pending = None;
            }
            (Some((t0, _)), since) if since != Some(t0) => {
                self.unanswered += 1;
                self.pending = None;
            }
            (None, Some(t0)) if watching && f.goal_current_at < t0 => self.pending = Some((t0, f.goal_current_a)),
            _ => {}
        }
    }
}

/// Runs one grasp (or pour) of `object` on `rig`.
fn grasp(rig: &mut Rig, object: &ObjectSpec, pour: bool, rng: &mut Rng) -> GraspOutcome {
    let mass_g = if pour { objects::POUR_START_G } else { object.mass_g };
    rig.place(object, mass_g, rng);
    let mut cap_violations = 0;
    let mut out = GraspOutcome {
        object: object.name.into(),
        pour,
        success: false,
        failure: None,
        crushed: false,
        cap_violations: 0,
        grasp_time_s: None,
        peak_grip_ratio: None,
        latencies_ms: vec![],
        frames_to_answer: vec![],
        unanswered: 0,
    };
    let fail = |out: &mut GraspOutcome, why: String| {
        out.failure.get_or_insert(why);
    };
    let settle_until = rig.t() + 0.2;
    rig.run_until(settle_until, &mut cap_violations, |_| false);
    let t_start = rig.t();
    if let Err(e) =
        rig.command(|reply| Command::StartGrasp { object_id: None, patient_id: None, reply }, &mut cap_violations)
    {
        fail(&mut out, format!("start refused: {e}"));
        return out;
    }
    // Until contact and the lift.
    let mut watch = SlipWatch::new(rig.exposures);
    let mut dropped = false;
    let mut secured: Option<f64> = None;
    let mut quiet_since: Option<f64> = None;
    let mut lifted_at = None;
    rig.run_until(t_start + 6.0, &mut cap_violations, |r| {
        let (state, acted_on) = (r.state(), r.acted_on());
        r.world(|w| {
            watch.look(w, watched(state), acted_on);
            dropped |= w.object.dropped;
            if let Some(t0) = w.object.contact_since {
                if w.t >= t0 + w.params.lift_time_s {
                    lifted_at.get_or_insert(w.t);
                    if w.object.slipping {
                        quiet_since = None;
                    } else if quiet_since.get_or_insert(w.t).to_owned() + 0.5 <= w.t {
                        secured = Some(w.t);
                    }
                }
            }
        });
        secured.is_some() || dropped || !state.is_grasping()
    });
    let Some(secured_at) = secured else {
        let why = if dropped { "dropped while lifting" } else { "never held" };
        fail(&mut out, format!("{why} ({})", rig.state_said()));
        return finish(rig, out, watch, cap_violations);
    };
    out.grasp_time_s = Some(secured_at - t_start);
    // The hold: a pour, or a jerk of the arm.
    let hold_until = if pour {
        let total = rng.uniform(100.0, 250.0);
        let rate = rng.uniform(30.0, 60.0);
        let mut poured = 0.0;
        let mut last = rig.t();
        let end = rig.t() + total / rate + 10.0;
        rig.run_until(end, &mut cap_violations, |r| {
            let t = r.t();
            let add = ((t - last) * rate).min(total - poured);
            last = t;
            poured += add;
            let (state, acted_on) = (r.state(), r.acted_on());
            r.world(|w| {
                w.object.mass_kg += add / 1000.0;
                watch.look(w, watched(state), acted_on);
                dropped |= w.object.dropped;
            });
            poured >= total || dropped || !state.is_grasping()
        });
        rig.t() + 1.0
    } else {
        let jerk_at = rig.t() + rng.uniform(0.3, 1.5);
        let jerk_for = rng.uniform(0.15, 0.4);
        let jerk_n = object.mass_g / 1000.0 * G * rng.uniform(0.05, 0.25);
        let hold = rig.t() + rng.uniform(2.5, 4.0);
        rig.run_until(hold, &mut cap_violations, |r| {
            let t = r.t();
            let (state, acted_on) = (r.state(), r.acted_on());
            r.world(|w| {
                w.object.disturbance_n = if t >= jerk_at && t < jerk_at + jerk_for { jerk_n } else { 0.0 };
                watch.look(w, watched(state), acted_on);
                dropped |= w.object.dropped;
            });
            dropped || !state.is_grasping()
        });
        rig.world(|w| w.object.disturbance_n = 0.0);
        hold
    };
    rig.run_until(hold_until, &mut cap_violations, |r| {
        let (state, acted_on) = (r.state(), r.acted_on());
        r.world(|w| {
            watch.look(w, watched(state), acted_on);
            dropped |= w.object.dropped;
        });
        dropped || !state.is_grasping()
    });
    // Peak grip against the least that would have held the heaviest load of the grasp.
    let (peak_n, least_n) = rig.world(|w| (w.object.peak_normal_n, w.object.peak_load_n / w.object.friction));
    if least_n > 0.0 {
        out.peak_grip_ratio = Some(peak_n / least_n);
    }
    if let Some(limit) = object.crush_n {
        if peak_n > limit {
            out.crushed = true;
            fail(&mut out, format!("crushed: {peak_n:.1} N on a {limit} N limit"));
        }
    }
    if dropped {
        fail(&mut out, format!("dropped while held ({})", rig.state_said()));
    } else if !rig.state().is_grasping() {
        fail(&mut out, format!("the grasp ended by itself ({})", rig.state_said()));
    }
    finish(rig, out, watch, cap_violations)
}

/// Releases, waits for the finger to open and the grasp's end to be recorded, and scores it.
fn finish(rig: &mut Rig, mut out: GraspOutcome, watch: SlipWatch, mut cap_violations: usize) -> GraspOutcome {
    use crate::control::grasp::GraspState;
    rig.ended.clear();
    let released = rig.command(|reply| Command::Release { reply }, &mut cap_violations);
    let until = rig.t() + 5.0;
    rig.run_until(until, &mut cap_violations, |r| r.state() == GraspState::Idle && !r.ended.is_empty());
    let said = rig.state_said();
    if rig.state() == GraspState::Fault {
        // A reset, so that the next grasp starts from idle.
        let _ = rig.command(|reply| Command::Release { reply }, &mut cap_violations);
        let until = rig.t() + 5.0;
        rig.run_until(until, &mut cap_violations, |r| r.state() == GraspState::Idle);
    }
    if let Err(e) = released {
        out.failure.get_or_insert(format!("release refused: {e}"));
    }
    match rig.ended.first() {
        Some(EndReason::Released) => {}
        Some(other) => {
            out.failure.get_or_insert(format!("the grasp ended as {} ({said})", other.as_str()));
        }
        None => {
            out.failure.get_or_insert("the grasp's end was never recorded".into());
        }
    }
    out.cap_violations = cap_violations;
    if cap_violations > 0 {
        out.failure.get_or_insert(format!("goal current over the cap on {cap_violations} ticks"));
    }
    out.latencies_ms = watch.latencies_ms;
    out.frames_to_answer = watch.frames_to_answer;
    out.unanswered = watch.unanswered + watch.pending.is_some() as usize;
    out.success = out.failure.is_none();
    out
}

fn median(v: &mut [f64]) -> f64 {
    percentile(v, 0.5)
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn rate(ok: usize, n: usize) -> f64 {
    if n == 0 {
        f64::NAN
    } else {
        ok as f64 / n as f64
    }
}

/// The grasps of one object (its pours too, for the vessel), on a rig of their own.
/// Also returns the simulated seconds it took.
fn object_series(options: &Options, index: usize, pours: usize) -> Result<Series, EvalError> {
    let object = &OBJECTS[index];
    let mut rig = Rig::new(options, options.seed.wrapping_add(index as u64))?;
    let mut rng = Rng::new(options.seed, index as u64 + 1);
    let (mut out, mut path) = (Vec::new(), PathSample::default());
    let mut recorded = Vec::new();
    for k in 0..options.grasps_per_object + pours {
        let pour = k >= options.grasps_per_object;
        rig.take_frames();
        out.push(grasp(&mut rig, object, pour, &mut rng));
        if let Some(root) = &options.record {
            // The seed in the name keeps the grasps of several runs apart in one training set.
            let seed = options.seed;
            let name = if pour {
                format!("s{seed}-pour{:03}", k - options.grasps_per_object + 1)
            } else {
                format!("s{seed}-g{:03}", k + 1)
            };
            recorded.push(record::grasp(root, object.name, &name, &rig.take_frames())?);
        }
        let latency = rig.control.handle.telemetry.borrow().latency;
        if latency.frames > 0 {
            path.rating_ms.push(latency.perception_ms_median);
            path.rating_ms_p99.push(latency.perception_ms_p99);
            path.decision_ms.push(latency.decision_ms_median);
        }
    }
    if let Some(stats) = &rig.path {
        path.stats = stats.lock().unwrap_or_else(|e| e.into_inner()).clone();
    }
    Ok(Series { outcomes: out, simulated_s: rig.t(), path, recorded })
}

/// One object's series: its grasps, the simulated seconds they took, the real path's costs.
struct Series {
    outcomes: Vec<GraspOutcome>,
    simulated_s: f64,
    path: PathSample,
    /// The rows of the recorded dataset's `grasps.csv`.
    recorded: Vec<record::Row>,
}

/// Runs the whole evaluation; `progress` hears of each grasp as it ends.
pub fn run(options: &Options, progress: impl Fn(&GraspOutcome) + Sync) -> Result<Report, EvalError> {
    let started = Instant::now();
    let vessel = OBJECTS.iter().position(|o| o.name == objects::POUR_VESSEL).expect("the pour vessel is an object");
    for name in &options.objects {
        if ObjectSpec::by_name(name).is_none() {
            let known: Vec<&str> = OBJECTS.iter().map(|o| o.name).collect();
            return Err(EvalError::Dataset(format!("no object \"{name}\": the objects are {}", known.join(", "))));
        }
    }
    if let Some(root) = &options.record {
        record::check_empty(root)?;
    }
    let chosen: Vec<usize> = (0..OBJECTS.len())
        .filter(|&i| options.objects.is_empty() || options.objects.iter().any(|n| n == OBJECTS[i].name))
        .collect();
    let chosen = &chosen;
    let threads = options.threads.clamp(1, chosen.len());
    let mut results: Vec<Option<Result<Series, EvalError>>> = (0..OBJECTS.len()).map(|_| None).collect();
    std::thread::scope(|scope| {
        let progress = &progress;
        let workers: Vec<_> = (0..threads)
            .map(|w| {
                scope.spawn(move || {
                    (w..chosen.len())
                        .step_by(threads)
                        .map(|k| {
                            let i = chosen[k];
                            let pours = if i == vessel { options.pours } else { 0 };
                            let r = object_series(options, i, pours);
                            if let Ok(series) = &r {
                                series.outcomes.iter().for_each(progress);
                            }
                            (i, r)
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for w in workers {
            for (i, r) in w.join().expect("an evaluation thread panicked") {
                results[i] = Some(r);
            }
        }
    });
    let (mut all, mut simulated_s, mut path) = (Vec::new(), 0.0, PathSample::default());
    let mut recorded = Vec::new();
    for r in results.into_iter().flatten() {
        let series = r?;
        all.extend(series.outcomes);
        recorded.extend(series.recorded);
        simulated_s += series.simulated_s;
        let (p, s) = (&mut path, series.path);
        p.stats.jpeg_bytes.extend(s.stats.jpeg_bytes);
        p.stats.transfer_ms.extend(s.stats.transfer_ms);
        p.stats.decode_ms.extend(s.stats.decode_ms);
        p.rating_ms.extend(s.rating_ms);
        p.rating_ms_p99.extend(s.rating_ms_p99);
        p.decision_ms.extend(s.decision_ms);
    }
    if let Some(root) = &options.record {
        record::labels(root, &recorded)?;
    }
    let mut report = report(options, &all, simulated_s / started.elapsed().as_secs_f64());
    report.capture_to_decision_ms_median = median(&mut path.decision_ms);
    if options.real_path {
        let mut s = path.stats;
        report.real_path = Some(PathReport {
            frames: s.decode_ms.len(),
            jpeg_kb_median: median(&mut s.jpeg_bytes) / 1024.0,
            transfer_ms_median: median(&mut s.transfer_ms),
            decode_ms_median: median(&mut s.decode_ms),
            decode_ms_p99: percentile(&mut s.decode_ms, 0.99),
            rating_ms_median: median(&mut path.rating_ms),
            rating_ms_p99: median(&mut path.rating_ms_p99),
        });
    }
    Ok(report)
}

fn report(options: &Options, all: &[GraspOutcome], speed_vs_real_time: f64) -> Report {
    let grasps: Vec<&GraspOutcome> = all.iter().filter(|g| !g.pour).collect();
    let pours: Vec<&GraspOutcome> = all.iter().filter(|g| g.pour).collect();
    let mut latencies: Vec<f64> = all.iter().flat_map(|g| g.latencies_ms.iter().copied()).collect();
    let mut ratios: Vec<f64> = all.iter().filter_map(|g| g.peak_grip_ratio).collect();
    let mut times: Vec<f64> = grasps.iter().filter_map(|g| g.grasp_time_s).collect();
    let per_object: Vec<ObjectResult> = OBJECTS
        .iter()
        .filter(|o| options.objects.is_empty() || options.objects.iter().any(|n| n == o.name))
        .map(|o| {
            let mine: Vec<&&GraspOutcome> = grasps.iter().filter(|g| g.object == o.name).collect();
            ObjectResult {
                object: o.name.into(),
                tuned: o.tuned,
                grasps: mine.len(),
                successes: mine.iter().filter(|g| g.success).count(),
                crushes: mine.iter().filter(|g| g.crushed).count(),
            }
        })
        .collect();
    let untuned: Vec<&ObjectResult> = per_object.iter().filter(|o| !o.tuned).collect();
    let mut answers_by_frames = vec![0; FRAMES_COUNTED + 1];
    for &k in all.iter().flat_map(|g| &g.frames_to_answer) {
        answers_by_frames[k.min(FRAMES_COUNTED)] += 1;
    }
    Report {
        grasps: grasps.len(),
        grasp_success_rate: rate(grasps.iter().filter(|g| g.success).count(), grasps.len()),
        pours: pours.len(),
        pouring_success_rate: rate(pours.iter().filter(|g| g.success).count(), pours.len()),
        slips_answered: latencies.len(),
        slips_unanswered: all.iter().map(|g| g.unanswered).sum(),
        latency_ms_median: median(&mut latencies),
        latency_ms_p99: percentile(&mut latencies, 0.99),
        answers_by_frames,
        peak_grip_ratio_median: median(&mut ratios),
        crushes: all.iter().filter(|g| g.crushed).count(),
        cap_violations: all.iter().map(|g| g.cap_violations).sum(),
        grasp_time_s_median: median(&mut times),
        untuned_success_rate: rate(untuned.iter().map(|o| o.successes).sum(), untuned.iter().map(|o| o.grasps).sum()),
        per_object,
        failures: all.iter().filter(|g| !g.success).cloned().collect(),
        outcomes: all.to_vec(),
        detector: options.detector.clone(),
        force_policy: options.settings.force_policy.as_str().into(),
        initial_current_ma: options.settings.initial_current_ma.0,
        seed: options.seed,
        deterministic: options.deterministic,
        speed_vs_real_time,
        capture_to_decision_ms_median: f64::NAN,
        real_path: None,
    }
}
