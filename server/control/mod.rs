//! The control thread: the only owner of the hardware and of the grasp state.
//!
//! Each tick (`Controller::step`): drain commands → poll the tactile source → perceive → read the
//! servo status → advance the grasp machine → write changed goals → publish. Publishing never
//! waits: the latest telemetry and frame go out through `watch` (`send_replace`), events through
//! `broadcast` (a slow viewer lags and skips ahead), database records through an unbounded queue
//! that a store task drains. So no viewer and no disk can delay a tick. Between ticks the thread
//! waits on the tactile source, and a frame that arrives runs the next tick at once.

pub mod force;
pub mod grasp;
pub mod settings;
pub mod stats;
pub mod trial_recording;

use crate::config::ControlConfig;
use crate::perception::{Percept, Perception};
use crate::sensor::recording::Meta;
use crate::sensor::{Frame, TactileSource};
use crate::servo::{ActuatorError, ActuatorStatus, FingerActuator};
use crate::sim::{Sim, SimCommand, SimStatus};
use crate::units::{unix_ms_now, Closure, Milliamps};
use grasp::{ActuatorGoal, CommandError, EndReason, EventKind, GraspMachine, GraspState, Observation, Timing};
use serde::Serialize;
use settings::GraspSettings;
use stats::{LatencyRecorder, LatencyStats, TickRecorder, TickStats};
use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, oneshot, watch};
use trial_recording::{FrameTelemetry, TrialRecorder};

/// The latest state of the finger, published every tick.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Telemetry {
    pub tick: u64,
    /// Milliseconds since the service started.
    pub t_ms: u64,
    pub state: GraspState,
    pub fault: Option<String>,
    /// Set while the tactile sensor is gone: why, and what the finger does meanwhile.
    pub sensor_alarm: Option<String>,
    pub grasp_id: Option<i64>,
    pub object_id: Option<i64>,
    pub patient_id: Option<i64>,
    pub goal_current_ma: Milliamps,
    pub present_current_ma: Milliamps,
    pub closure: Closure,
    pub temperature_c: f32,
    pub touch: f32,
    pub slip: f32,
    pub in_contact: bool,
    pub slip_count: u32,
    pub peak_current_ma: Milliamps,
    pub frame_seq: Option<u64>,
    pub frame_age_ms: Option<f64>,
    pub tick_stats: TickStats,
    pub latency: LatencyStats,
    pub sensor: String,
    pub servo: String,
    pub touch_detector: &'static str,
    pub slip_detector: &'static str,
    pub settings: GraspSettings,
}

/// One line of a grasp's event log.
#[derive(Clone, Debug, Serialize)]
pub struct Event {
    pub t_ms: u64,
    pub grasp_id: Option<i64>,
    pub kind: EventKind,
    pub message: String,
    pub current_ma: Option<Milliamps>,
}

/// What the control thread asks the store to persist, in order.
#[derive(Clone, Debug)]
pub enum Record {
    GraspStarted { id: i64, at_ms: i64, object_id: Option<i64>, patient_id: Option<i64>, settings: GraspSettings },
    Event { grasp_id: i64, at_ms: i64, kind: EventKind, message: String, current: Option<Milliamps> },
    GraspEnded { id: i64, at_ms: i64, reason: EndReason, peak_current: Milliamps, slip_count: u32 },
}

/// Why the control thread did not do what was asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error(transparent)]
    Refused(#[from] CommandError),
    #[error("no tactile frame has arrived yet: the sensor is not delivering images, so touch cannot be detected")]
    NoFrame,
    #[error("the tactile sensor is gone ({0})")]
    SensorLost(String),
    #[error("this command needs the simulator, but the service runs on real hardware")]
    NotSimulated,
    #[error("the servo refused: {0}")]
    Actuator(#[from] ActuatorError),
    #[error("the control thread is busy; try again")]
    Busy,
    #[error("the control thread has stopped (see the service log); restart the service")]
    Stopped,
}

type Reply<T> = oneshot::Sender<Result<T, ControlError>>;

/// Requests to the control thread; each carries where to send its answer.
pub enum Command {
    StartGrasp {
        object_id: Option<i64>,
        patient_id: Option<i64>,
        reply: Reply<i64>,
    },
    Release {
        reply: Reply<()>,
    },
    EStop {
        reply: Reply<()>,
    },
    /// Already validated by the caller.
    UpdateSettings {
        settings: GraspSettings,
        reply: Reply<()>,
    },
    Sim {
        command: Option<SimCommand>,
        reply: Reply<SimStatus>,
    },
    Shutdown,
}

/// The devices the control thread owns.
pub struct Hardware {
    pub source: Box<dyn TactileSource>,
    pub actuator: Box<dyn FingerActuator>,
    /// Present when the devices are simulated, for the simulator's test hooks.
    pub sim: Option<Sim>,
    /// The virtual MX-64 the simulated mode's driver talks to; it lives as long as the devices.
    pub virtual_servo: Option<crate::sim::pty::PtyServo>,
}

/// The web side's view of the control thread.
#[derive(Clone)]
pub struct ControlHandle {
    commands: SyncSender<Command>,
    pub telemetry: watch::Receiver<Telemetry>,
    pub events: broadcast::Sender<Event>,
    pub frames: watch::Receiver<Option<Arc<Frame>>>,
    /// Service start: the zero of every `t_ms`.
    pub epoch: Instant,
}

impl ControlHandle {
    /// Sends a command and waits for its answer (the thread answers within a tick or two).
    pub async fn request<T>(&self, make: impl FnOnce(Reply<T>) -> Command) -> Result<T, ControlError> {
        let (tx, rx) = oneshot::channel();
        match self.commands.try_send(make(tx)) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => return Err(ControlError::Busy),
            Err(TrySendError::Disconnected(_)) => return Err(ControlError::Stopped),
        }
        match tokio::time::timeout(Duration::from_secs(2), rx).await {
            Ok(Ok(answer)) => answer,
            Ok(Err(_)) | Err(_) => Err(ControlError::Stopped),
        }
    }

    /// Asks the thread to stop after its current tick.
    pub fn shutdown(&self) {
        let _ = self.commands.send(Command::Shutdown);
    }
}

/// The running control thread.
pub struct ControlThread {
    pub handle: ControlHandle,
    join: JoinHandle<()>,
}

impl ControlThread {
    /// Stops the thread and waits for it (it leaves the actuator safe).
    pub fn stop(self) {
        self.handle.shutdown();
        if self.join.join().is_err() {
            tracing::error!("the control thread panicked");
        }
    }
}

/// Everything the control thread starts with.
pub struct ControlSetup {
    pub hardware: Hardware,
    pub perception: Perception,
    pub settings: GraspSettings,
    pub config: ControlConfig,
    /// The id the next grasp gets (one past the largest in the database).
    pub next_grasp_id: i64,
    pub records: tokio::sync::mpsc::UnboundedSender<Record>,
    /// Where each grasp's tactile recording goes; `None` records nothing.
    pub recorder: Option<TrialRecorder>,
}

/// Starts the control thread.
pub fn spawn(setup: ControlSetup) -> std::io::Result<ControlThread> {
    let epoch = Instant::now();
    let (cmd_tx, cmd_rx) = mpsc::sync_channel(64);
    let (events, _) = broadcast::channel(256);
    let (frames_tx, frames_rx) = watch::channel(None);
    let (telemetry_tx, telemetry_rx) = watch::channel(Telemetry::default());
    let controller = Controller::new(setup, epoch, cmd_rx, events.clone(), frames_tx, telemetry_tx);
    controller.publish();
    let join = std::thread::Builder::new().name("control".into()).spawn(move || controller.run())?;
    let handle = ControlHandle { commands: cmd_tx, telemetry: telemetry_rx, events, frames: frames_rx, epoch };
    Ok(ControlThread { handle, join })
}

/// The grasp in progress, as the database knows it.
#[derive(Clone, Copy)]
struct ActiveGrasp {
    id: i64,
    object_id: Option<i64>,
    patient_id: Option<i64>,
}

struct Controller {
    hw: Hardware,
    perception: Perception,
    machine: GraspMachine,
    config: ControlConfig,
    epoch: Instant,
    commands: Receiver<Command>,
    events: broadcast::Sender<Event>,
    frames: watch::Sender<Option<Arc<Frame>>>,
    telemetry: watch::Sender<Telemetry>,
    records: tokio::sync::mpsc::UnboundedSender<Record>,
    tick: u64,
    stats: TickRecorder,
    tick_stats: TickStats,
    latency: LatencyRecorder,
    latency_stats: LatencyStats,
    next_grasp_id: i64,
    grasp: Option<ActiveGrasp>,
    last_frame: Option<Arc<Frame>>,
    last_frame_at: Instant,
    percept: Percept,
    status: ActuatorStatus,
    applied: Option<ActuatorGoal>,
    /// While the tactile sensor is gone: the alarm text and since when.
    sensor_lost: Option<(String, Instant)>,
    recorder: Option<TrialRecorder>,
    /// Since when status reads fail (the first of the failed reads in a row).
    failing_since: Option<Instant>,
}

impl Controller {
    fn new(
        setup: ControlSetup,
        epoch: Instant,
        commands: Receiver<Command>,
        events: broadcast::Sender<Event>,
        frames: watch::Sender<Option<Arc<Frame>>>,
        telemetry: watch::Sender<Telemetry>,
    ) -> Controller {
        let timing = Timing::from(&setup.config);
        Controller {
            hw: setup.hardware,
            perception: setup.perception,
            machine: GraspMachine::new(setup.settings, timing, epoch),
            config: setup.config,
            epoch,
            commands,
            events,
            frames,
            telemetry,
            records: setup.records,
            tick: 0,
            stats: TickRecorder::default(),
            tick_stats: TickStats::default(),
            latency: LatencyRecorder::default(),
            latency_stats: LatencyStats::default(),
            next_grasp_id: setup.next_grasp_id,
            grasp: None,
            last_frame: None,
            last_frame_at: epoch,
            percept: Percept::default(),
            status: ActuatorStatus::default(),
            applied: None,
            sensor_lost: None,
            recorder: setup.recorder,
            failing_since: None,
        }
    }

    fn run(mut self) {
        tracing::info!(sensor = self.hw.source.name(), servo = self.hw.actuator.name(), "control thread started");
        self.perception.warm_up();
        let period = Duration::from_millis(self.config.tick_ms as u64);
        let mut next = Instant::now();
        let mut previous: Option<Instant> = None;
        loop {
            let start = Instant::now();
            let keep_going = self.step(start);
            let busy = start.elapsed();
            if let Some(p) = previous {
                self.stats.record(start - p, busy);
            }
            previous = Some(start);
            if self.tick % 25 == 0 {
                self.tick_stats = self.stats.stats();
                let allocating = self.latency_stats.frames_allocating;
                self.latency_stats = self.latency.stats();
                if allocating == 0 && self.latency_stats.frames_allocating > 0 {
                    tracing::warn!(
                        "rating frames fell back on the system allocator ({} so far): the frame arena's \
                         {} MiB region was full (models too large for it) or taken; detection goes on, with less \
                         predictable timing (see docs/architecture.md)",
                        self.latency_stats.frames_allocating,
                        crate::frame_arena::REGION_BYTES >> 20
                    );
                }
            }
            self.publish();
            if !keep_going {
                break;
            }
            next += period;
            let now = Instant::now();
            if next > now {
                // Between ticks, wait on the camera: a frame that arrives before the next tick is
                // perceived and acted on at once, and the ticks fall in step with the frames from
                // then on (one early tick per frame at most: 100 Hz becomes at most 125 with a
                // 25 fps camera). Not sooner than a tenth of a period after the last tick
                // started, so that a source that kept saying "ready" could not make the loop spin.
                crate::sensor::sleep_until(start + period / 10);
                if self.hw.source.wait_until(next) {
                    next = Instant::now();
                }
            } else {
                self.stats.overruns += 1;
                next = now;
            }
        }
        tracing::info!("control thread stopping");
        // Dropping the controller leaves the finger safe (see `Drop`).
    }

    /// One tick. Returns false when asked to shut down.
    fn step(&mut self, now: Instant) -> bool {
        self.tick += 1;
        loop {
            match self.commands.try_recv() {
                Ok(Command::Shutdown) | Err(TryRecvError::Disconnected) => return false,
                Ok(cmd) => self.handle(cmd, now),
                Err(TryRecvError::Empty) => break,
            }
        }
        let new_frame = self.poll_sensor(now);
        let status = self.hw.actuator.read_status(now);
        let read_ok = status.is_ok();
        match status {
            Ok(s) => {
                // A new alert is a fault; one still latched while a reset reboots the servo is not.
                if let (Some(alert), None) = (s.alert, self.status.alert) {
                    self.actuator_fault(now, ActuatorError::Hardware(alert.to_string()));
                }
                self.status = s;
            }
            Err(e) => {
                // One lost answer is line noise; answers lost for half a tick period or more (so
                // two reads at least: on the regular grid, two ticks in a row) are a fault. Time,
                // not a count: a frame's early tick can read again a millisecond later, inside
                // the same burst of noise.
                let failing = now.saturating_duration_since(*self.failing_since.get_or_insert(now));
                if failing >= Duration::from_millis(self.config.tick_ms as u64) / 2 {
                    self.actuator_fault(now, e);
                } else {
                    tracing::warn!("servo status read failed (failing for {} ms): {e}", failing.as_millis());
                }
            }
        }
        if read_ok {
            self.failing_since = None;
        }
        let obs = Observation {
            now,
            in_contact: self.percept.in_contact,
            // The debounced slip state holds until the next frame says otherwise; the onset is
            // an edge, seen on the tick its frame arrives. (Slipping only on frame ticks made a
            // slip that went on look stopped between frames: Regrip fell back to Holding at the
            // first frameless tick after the refractory time, and re-entered a tick later.)
            slipping: self.percept.slipping,
            slip_onset: self.percept.slip_onset && new_frame,
            seen_at: self.last_frame_at,
            closure: self.status.closure,
            present_current: self.status.present_current,
        };
        // Without frames a grasp in progress is frozen: it keeps its grip (opening or squeezing
        // blind are both worse) until frames return. Releasing needs no frames and goes on.
        let blind = self.sensor_lost.is_some() && self.machine.state().is_grasping();
        let grip = self.machine.goal().current;
        if !blind {
            self.machine.tick(&obs);
        }
        // A grip change this tick decided (touch, force step) came from the newest frame.
        let decided = self.machine.goal().current != grip && self.machine.state().is_grasping();
        self.apply_goal(now);
        if decided && self.applied == Some(self.machine.goal()) {
            let written = Instant::now();
            self.latency.grip_change(written.saturating_duration_since(self.last_frame_at));
            if self.machine.goal().current > grip && self.machine.state() == GraspState::Regrip {
                self.latency.grip_raised(written);
            }
        }
        if !self.machine.state().is_grasping() {
            self.latency.grasp_over();
        }
        self.flush(now);
        true
    }

    /// Polls the tactile source; true when a new frame was perceived this tick.
    fn poll_sensor(&mut self, now: Instant) -> bool {
        match self.hw.source.poll_frame(now) {
            Ok(Some(frame)) => {
                if let Some((_, since)) = self.sensor_lost.take() {
                    self.sensor_back(now, since);
                }
                let s = self.machine.settings();
                let (touch, slip) = (s.touch_threshold, s.slip_threshold);
                let started = Instant::now();
                self.percept = self.perception.process(&frame, touch, slip);
                let done = Instant::now();
                self.latency.frame(done - started, done.saturating_duration_since(frame.captured));
                self.last_frame_at = frame.captured;
                if let Some(truth) = frame.truth {
                    let gripping =
                        matches!(self.machine.state(), GraspState::Touching | GraspState::Holding | GraspState::Regrip);
                    self.latency.truth(gripping && truth.contact && truth.slipping, frame.captured);
                }
                let frame = Arc::new(frame);
                self.record_frame(&frame);
                self.last_frame = Some(frame.clone());
                self.frames.send_replace(Some(frame));
                true
            }
            Ok(None) => {
                let silent = now.saturating_duration_since(self.last_frame_at);
                if silent > Duration::from_millis(self.config.sensor_timeout_ms as u64) {
                    self.sensor_alarm(now, format!("no tactile frame for {} ms", silent.as_millis()));
                }
                false
            }
            Err(e) => {
                self.sensor_alarm(now, e.to_string());
                false
            }
        }
    }

    /// The sensor is gone: raise the alarm once, keep the grip, and wait for frames.
    fn sensor_alarm(&mut self, now: Instant, why: String) {
        if self.sensor_lost.is_some() {
            return;
        }
        let alarm = if self.machine.state().is_grasping() {
            format!(
                "{why}: grip held at {}, slip detection paused until frames return; check the sensor cable",
                self.machine.goal().current
            )
        } else {
            format!("{why}: grasps cannot start until frames return; check the sensor cable")
        };
        self.note(now, EventKind::Alarm, alarm.clone());
        self.sensor_lost = Some((alarm, now));
    }

    fn sensor_back(&mut self, now: Instant, since: Instant) {
        let gap = now.saturating_duration_since(since).as_millis();
        self.perception.resume_after_gap();
        let message = if self.machine.state().is_grasping() {
            self.machine.resume_after_sensor_gap(now);
            format!("tactile sensor {} back after {gap} ms: slip detection resumed", self.hw.source.name())
        } else {
            format!("tactile sensor {} back after {gap} ms", self.hw.source.name())
        };
        self.note(now, EventKind::Info, message);
    }

    fn actuator_fault(&mut self, now: Instant, e: ActuatorError) {
        let torque_off = matches!(e, ActuatorError::Hardware(_));
        let msg = match &e {
            ActuatorError::Hardware(_) => format!("{e}"),
            _ => format!("{e}; check the servo power and cable"),
        };
        self.machine.fault(now, msg, torque_off);
        // Make the next goal write happen again once the servo answers.
        self.applied = None;
    }

    fn handle(&mut self, cmd: Command, now: Instant) {
        match cmd {
            // State-changing commands publish before they answer, so a client that reads the
            // state after the answer sees the change.
            Command::StartGrasp { object_id, patient_id, reply } => {
                let result = self.start(now, object_id, patient_id);
                self.publish();
                let _ = reply.send(result);
            }
            Command::Release { reply } => {
                self.machine.release(now);
                self.publish();
                let _ = reply.send(Ok(()));
            }
            Command::EStop { reply } => {
                self.machine.estop(now);
                // Torque off now, not at the end of the tick.
                self.apply_goal(now);
                self.publish();
                let _ = reply.send(Ok(()));
            }
            Command::UpdateSettings { settings, reply } => {
                self.machine.apply_settings(settings);
                self.publish();
                let _ = reply.send(Ok(()));
            }
            Command::Sim { command, reply } => {
                let answer = match &self.hw.sim {
                    None => Err(ControlError::NotSimulated),
                    Some(sim) => Ok(match command {
                        Some(c) => sim.apply(&c),
                        None => sim.status(),
                    }),
                };
                let _ = reply.send(answer);
            }
            Command::Shutdown => unreachable!("handled by step"),
        }
    }

    fn start(&mut self, now: Instant, object_id: Option<i64>, patient_id: Option<i64>) -> Result<i64, ControlError> {
        if let Some((alarm, _)) = &self.sensor_lost {
            return Err(ControlError::SensorLost(alarm.clone()));
        }
        let reference = self.last_frame.clone().ok_or(ControlError::NoFrame)?;
        self.machine.start(now)?;
        self.perception.reset(&reference);
        self.percept = Percept::default();
        let id = self.next_grasp_id;
        self.next_grasp_id += 1;
        self.grasp = Some(ActiveGrasp { id, object_id, patient_id });
        if let Some(r) = self.recorder.as_mut() {
            let mut meta = Meta::new(self.hw.source.name(), reference.width, reference.height, 25.0);
            (meta.grasp_id, meta.object_id, meta.patient_id) = (Some(id), object_id, patient_id);
            r.start(id, meta);
        }
        let settings = self.machine.settings().clone();
        let _ = self.records.send(Record::GraspStarted { id, at_ms: unix_ms_now(), object_id, patient_id, settings });
        Ok(id)
    }

    /// Writes whatever part of the goal changed since the last write.
    fn apply_goal(&mut self, now: Instant) {
        let goal = self.machine.goal();
        let last = self.applied;
        let result = (|| -> Result<(), ActuatorError> {
            let a = self.hw.actuator.as_mut();
            if last.map(|l| l.torque) != Some(goal.torque) && !goal.torque {
                a.disable()?;
            }
            if last.map(|l| l.current) != Some(goal.current) {
                a.set_goal_current(goal.current)?;
            }
            if last.map(|l| l.position) != Some(goal.position) {
                a.set_goal_position(goal.position)?;
            }
            if last.map(|l| l.torque) != Some(goal.torque) && goal.torque {
                a.enable()?;
            }
            Ok(())
        })();
        match result {
            Ok(()) => self.applied = Some(goal),
            Err(e) => {
                if self.machine.state() != GraspState::Fault {
                    self.actuator_fault(now, e);
                }
            }
        }
    }

    fn t_ms(&self, now: Instant) -> u64 {
        now.saturating_duration_since(self.epoch).as_millis() as u64
    }

    /// Logs, broadcasts and (during a grasp) records an event of the controller's own.
    fn note(&mut self, now: Instant, kind: EventKind, message: String) {
        tracing::warn!("{message}");
        let grasp_id = self.grasp.map(|g| g.id);
        if let Some(id) = grasp_id {
            let _ = self.records.send(Record::Event {
                grasp_id: id,
                at_ms: unix_ms_now(),
                kind,
                message: message.clone(),
                current: None,
            });
        }
        let _ = self.events.send(Event { t_ms: self.t_ms(now), grasp_id, kind, message, current_ma: None });
    }

    /// Publishes the machine's events and records a grasp that ended.
    fn flush(&mut self, now: Instant) {
        let t_ms = self.t_ms(now);
        let grasp_id = self.grasp.map(|g| g.id);
        let at_ms = unix_ms_now();
        for e in self.machine.drain_events() {
            if e.kind == EventKind::Fault {
                tracing::error!("{}", e.message);
            } else {
                tracing::debug!("{}", e.message);
            }
            if let Some(id) = grasp_id {
                let _ = self.records.send(Record::Event {
                    grasp_id: id,
                    at_ms,
                    kind: e.kind,
                    message: e.message.clone(),
                    current: e.current,
                });
            }
            let _ = self.events.send(Event { t_ms, grasp_id, kind: e.kind, message: e.message, current_ma: e.current });
        }
        if let Some(reason) = self.machine.take_ended() {
            self.record_end(reason);
        }
    }

    /// Hands a frame of the grasp in progress to the recorder (never waits).
    fn record_frame(&mut self, frame: &Arc<Frame>) {
        let (Some(r), Some(g)) = (self.recorder.as_mut(), self.grasp) else { return };
        let p = self.percept;
        let telemetry = FrameTelemetry {
            seq: frame.seq,
            t_ms: frame.captured.saturating_duration_since(self.epoch).as_millis() as u64,
            state: self.machine.state(),
            goal_current_ma: self.machine.goal().current,
            present_current_ma: self.status.present_current,
            closure: self.status.closure,
            touch: p.touch,
            slip: p.slip,
            in_contact: p.in_contact,
            slipping: p.slipping,
        };
        r.frame(g.id, frame, telemetry);
    }

    /// Records the end of the grasp in progress, if any.
    fn record_end(&mut self, reason: EndReason) {
        if let Some(grasp) = self.grasp.take() {
            if let Some(r) = self.recorder.as_mut() {
                r.end(grasp.id);
            }
            let _ = self.records.send(Record::GraspEnded {
                id: grasp.id,
                at_ms: unix_ms_now(),
                reason,
                peak_current: self.machine.peak_current(),
                slip_count: self.machine.slip_count(),
            });
        }
    }

    /// Publishes the latest telemetry (never blocks).
    fn publish(&self) {
        self.telemetry.send_replace(self.telemetry());
    }

    fn telemetry(&self) -> Telemetry {
        let now = Instant::now();
        let (touch_detector, slip_detector) = self.perception.names();
        Telemetry {
            tick: self.tick,
            t_ms: self.t_ms(now),
            state: self.machine.state(),
            fault: self.machine.fault_reason().map(str::to_string),
            sensor_alarm: self.sensor_lost.as_ref().map(|(a, _)| a.clone()),
            grasp_id: self.grasp.map(|g| g.id),
            object_id: self.grasp.and_then(|g| g.object_id),
            patient_id: self.grasp.and_then(|g| g.patient_id),
            goal_current_ma: self.machine.goal().current,
            present_current_ma: self.status.present_current,
            closure: self.status.closure,
            temperature_c: self.status.temperature_c,
            touch: self.percept.touch,
            slip: self.percept.slip,
            in_contact: self.percept.in_contact,
            slip_count: self.machine.slip_count(),
            peak_current_ma: self.machine.peak_current(),
            frame_seq: self.last_frame.as_ref().map(|f| f.seq),
            frame_age_ms: self
                .last_frame
                .as_ref()
                .map(|f| now.saturating_duration_since(f.captured).as_secs_f64() * 1e3),
            tick_stats: self.tick_stats,
            latency: self.latency_stats,
            sensor: self.hw.source.name().to_string(),
            servo: self.hw.actuator.name().to_string(),
            touch_detector,
            slip_detector,
            settings: self.machine.settings().clone(),
        }
    }
}

impl Drop for Controller {
    /// Leaves the finger safe on shutdown and on panic: an unfinished grasp is recorded as
    /// aborted and the torque goes off (the tendon slackens and the finger opens).
    fn drop(&mut self) {
        self.record_end(EndReason::Aborted);
        if let Err(e) = self.hw.actuator.disable() {
            tracing::error!("could not turn the servo torque off at shutdown: {e}");
        }
    }
}
