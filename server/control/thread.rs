//! The control thread: the only owner of the servo and of the grasp state.
//!
//! Each tick (`Controller::step`): drain commands → take the frames rated since the last tick
//! (the rating thread owns the tactile source and the detectors, `perception/rating.rs`) and
//! gate them → read the servo status → advance the grasp machine → write changed goals →
//! publish. Publishing never waits: the latest telemetry and frame go out through `watch`
//! (`send_replace`), events through `broadcast` (a slow viewer lags and skips ahead), database
//! records through a bounded queue that a store task drains. So no viewer, no disk and no model
//! can delay a tick. Between ticks the thread waits on the ratings, and a rated frame that
//! arrives runs the next tick at once. The rules that keep the finger safe are in `safety.rs`;
//! this file applies them.

use super::grasp::{ActuatorGoal, GraspMachine, GraspState, Observation, Timing};
use super::handle::{Channels, ControlSetup};
use super::messages::{ButtonOutcome, ButtonPress as Press, ButtonTelemetry, Command, ControlError, Telemetry};
use super::safety::{self, ReadFailure, SensorWatch, ServoReads};
use super::stats::{LatencyRecorder, LatencyStats, TickRecorder, TickStats};
use super::trial_recording::{FrameTelemetry, TrialRecorder};
use super::Config;
use crate::clock::Clock;
use crate::domain::trial::{EndReason, Event, EventKind, Record};
use crate::perception::rating::{InlineRating, Rated, Rating, RatingThread, Restart};
use crate::perception::{Gates, Percept, Provenance};
use crate::sensor::recording::Meta;
use crate::sensor::Frame;
use crate::servo::{ActuatorError, ActuatorStatus, FingerActuator, HardwareFault};
use crate::units::unix_ms_now;
use std::sync::mpsc::TryRecvError;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The grasp in progress, as the database knows it.
#[derive(Clone, Copy)]
struct ActiveGrasp {
    id: i64,
    object_id: Option<i64>,
    patient_id: Option<i64>,
}

/// When the loop's ticks fall: the next one's due time, and when the last one started.
pub(super) struct Pace {
    next: Instant,
    previous: Option<Instant>,
}

impl Pace {
    pub(super) fn new(now: Instant) -> Pace {
        Pace { next: now, previous: None }
    }
}

pub(super) struct Controller {
    actuator: Box<dyn FingerActuator>,
    clock: Clock,
    /// The tactile source and the detectors, on their rating thread or inline.
    rating: Box<dyn Rating>,
    /// The epoch of the detectors' history the decisions are made with (see `Rating::restart`).
    rating_epoch: u64,
    gates: Gates,
    machine: GraspMachine,
    config: Config,
    epoch: Instant,
    ch: Channels,
    records: crate::domain::trial::RecordQueue,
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
    sensor: SensorWatch,
    recorder: Option<TrialRecorder>,
    reads: ServoReads,
    button: ButtonTelemetry,
    /// The detectors and model files that judge every grasp, for its row and its recording.
    judges: Arc<Provenance>,
}

impl Controller {
    /// A controller whose frames are rated on a rating thread (`apart`) or within its ticks.
    pub(super) fn new(setup: ControlSetup, epoch: Instant, ch: Channels, apart: bool) -> std::io::Result<Controller> {
        let timing = Timing::from(&setup.config);
        let ms = |v: u32| Duration::from_millis(v as u64);
        let (tick, sensor_timeout) = (ms(setup.config.tick_ms), ms(setup.config.sensor_timeout_ms));
        let judges = Arc::new(setup.perception.provenance().clone());
        let (detectors, gates) = setup.perception.into_parts();
        let source = setup.hardware.source;
        let rating: Box<dyn Rating> = if apart {
            Box::new(RatingThread::spawn(source, detectors)?)
        } else {
            Box::new(InlineRating::new(source, detectors, setup.clock.clone()))
        };
        Ok(Controller {
            actuator: setup.hardware.actuator,
            clock: setup.clock,
            rating,
            rating_epoch: 0,
            gates,
            machine: GraspMachine::new(setup.settings, timing, epoch),
            config: setup.config,
            epoch,
            ch,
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
            sensor: SensorWatch::new(sensor_timeout),
            recorder: setup.recorder,
            button: ButtonTelemetry::default(),
            reads: ServoReads::new(tick),
            judges,
        })
    }

    pub(super) fn run(mut self) {
        tracing::info!(sensor = self.rating.source_name(), servo = self.actuator.name(), "control thread started");
        if self.config.short_time_slice {
            crate::os::wakeup::shorten_slice("control");
        }
        self.warm_up();
        let mut pace = Pace::new(self.clock.now());
        while self.cycle(&mut pace) {}
        tracing::info!("control thread stopping");
        // Dropping the controller leaves the finger safe (see `Drop`).
    }

    /// Runs the detectors once, so the first frame is not the one that pays for their set-up.
    pub(super) fn warm_up(&mut self) {
        self.rating.warm_up();
    }

    /// One tick, then the wait for the next. Returns false when asked to shut down.
    pub(super) fn cycle(&mut self, pace: &mut Pace) -> bool {
        let period = Duration::from_millis(self.config.tick_ms as u64);
        let start = self.clock.now();
        let keep_going = self.step(start);
        let busy = self.clock.now().saturating_duration_since(start);
        if let Some(p) = pace.previous {
            self.stats.record(start - p, busy);
        }
        pace.previous = Some(start);
        if self.tick % 25 == 0 {
            self.tick_stats = self.stats.stats();
            self.latency_stats = self.latency.stats();
        }
        self.publish();
        if !keep_going {
            return false;
        }
        pace.next += period;
        let now = self.clock.now();
        if pace.next > now {
            // Between ticks, wait on the camera: a frame that arrives before the next tick is
            // perceived and acted on at once, and the ticks fall in step with the frames from
            // then on (one early tick per frame at most: 100 Hz becomes at most 125 with a
            // 25 fps camera). Not sooner than a tenth of a period after the last tick
            // started, so that a source that kept saying "ready" could not make the loop spin.
            self.clock.sleep_until(start + period / 10);
            if self.rating.wait_until(pace.next) {
                pace.next = self.clock.now();
            }
        } else {
            self.stats.overruns += 1;
            pace.next = now;
        }
        true
    }

    /// One tick. Returns false when asked to shut down.
    fn step(&mut self, now: Instant) -> bool {
        self.tick += 1;
        self.ch.tick.store(self.tick, std::sync::atomic::Ordering::Release);
        loop {
            // An e-stop goes first, also between the commands queued before it.
            self.take_estops(now);
            match self.ch.commands.try_recv() {
                Ok(Command::Shutdown) | Err(TryRecvError::Disconnected) => return false,
                Ok(cmd) => self.handle(cmd, now),
                Err(TryRecvError::Empty) => break,
            }
        }
        self.poll_sensor(now);
        match self.actuator.read_status(now) {
            Ok(s) => {
                self.reads.answered();
                if let Some(alert) = safety::new_alert(self.status.alert, s.alert) {
                    self.actuator_fault(now, ActuatorError::Hardware(HardwareFault::Alert(alert)));
                }
                self.status = s;
            }
            Err(e) => match self.reads.failed(now) {
                ReadFailure::Fault => self.actuator_fault(now, e),
                ReadFailure::Noise { failing_for } => {
                    tracing::warn!("servo status read failed (failing for {} ms): {e}", failing_for.as_millis())
                }
            },
        }
        let obs = Observation {
            now,
            in_contact: self.percept.in_contact,
            // The debounced slip state holds until the next frame says otherwise: a slip that
            // goes on must not look stopped on the ticks between frames.
            slipping: self.percept.slipping,
            slip: self.percept.slip,
            slip_sure: self.percept.sure,
            seen_at: self.last_frame_at,
            closure: self.status.closure,
            present_current: self.status.present_current,
        };
        let blind = self.sensor.freezes(self.machine.state());
        let grip = self.machine.goal().current;
        if !blind {
            self.machine.tick(&obs);
        }
        // A grip change this tick decided (touch, force step) came from the newest frame.
        let decided = self.machine.goal().current != grip && self.machine.state().is_grasping();
        // A failed write has become a fault; the next tick writes again.
        let _ = self.apply_goal(now);
        if decided && self.applied == Some(self.machine.goal()) {
            let written = self.clock.now();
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

    /// Takes the frames rated since the last tick, in order, and decides on each.
    fn poll_sensor(&mut self, now: Instant) {
        let mut any = false;
        loop {
            match self.rating.poll(now) {
                Ok(Some(rated)) => {
                    any = true;
                    self.perceive(now, rated);
                }
                Ok(None) => break,
                Err(e) => {
                    self.sensor_alarm(now, &e.to_string());
                    return;
                }
            }
        }
        if !any {
            if let Some(why) = self.sensor.silence(now, self.last_frame_at) {
                self.sensor_alarm(now, &why);
            }
        }
    }

    /// One rated frame: the decision, the latency figures, the recording and the stream.
    fn perceive(&mut self, now: Instant, rated: Rated) {
        let Rated { frame, ratings, epoch, rating } = rated;
        if let Some(gap) = self.sensor.frame(now) {
            self.sensor_back(now, gap);
        }
        if let Some(last) = &self.last_frame {
            self.latency.dropped(frame.seq.saturating_sub(last.seq + 1));
        }
        // A rating made before the detectors' history last started over belongs to the grasp
        // (or the stretch before a gap) that is over: it decides nothing.
        if epoch == self.rating_epoch {
            let s = self.machine.settings();
            self.percept = self.gates.decide(ratings, s.touch_threshold, s.slip_threshold);
            let done = self.clock.now();
            self.latency.frame(rating, done.saturating_duration_since(frame.captured));
        }
        self.last_frame_at = frame.captured;
        if let Some(truth) = frame.truth {
            let gripping =
                matches!(self.machine.state(), GraspState::Touching | GraspState::Holding | GraspState::Regrip);
            let slipping_for = std::time::Duration::from_secs_f32(truth.slipping_for_ms.max(0.0) / 1e3);
            self.latency.truth(gripping && truth.contact && truth.slipping, frame.captured, slipping_for);
        }
        let frame = Arc::new(frame);
        self.record_frame(&frame);
        self.last_frame = Some(frame.clone());
        self.ch.frames.send_replace(Some(frame));
    }

    /// The sensor is gone: raise the alarm once, keep the grip, and wait for frames.
    fn sensor_alarm(&mut self, now: Instant, why: &str) {
        let holding = self.machine.state().is_grasping().then(|| self.machine.goal().current);
        if let Some(alarm) = self.sensor.lost(now, why, holding) {
            self.note(now, EventKind::Alarm, alarm);
        }
    }

    fn sensor_back(&mut self, now: Instant, gap: Duration) {
        let gap = gap.as_millis();
        self.rating_epoch = self.rating.restart(Restart::Gap);
        self.gates.reset_slip();
        let message = if self.machine.state().is_grasping() {
            self.machine.resume_after_sensor_gap(now);
            format!("tactile sensor {} back after {gap} ms: slip detection resumed", self.rating.source_name())
        } else {
            format!("tactile sensor {} back after {gap} ms", self.rating.source_name())
        };
        self.note(now, EventKind::Info, message);
    }

    fn actuator_fault(&mut self, now: Instant, e: ActuatorError) {
        self.machine.fault(now, safety::on_servo_failure(&e));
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
            Command::Button { press, reply } => {
                let outcome = self.button(now, press);
                self.button.last_press_t_ms = Some(self.t_ms(now));
                self.button.last_press = Some(format!("{}: {outcome}", press.as_str()));
                self.publish();
                let _ = reply.send(Ok(outcome));
            }
            Command::ButtonLink { link, reply } => {
                if let Some(was) = &link.changed_from {
                    let alarm = format!(
                        "a different device is now the patient's button: {} (it was {was}); check that it is the \
                         patient's, and name it in [trigger] device by its path",
                        link.detail
                    );
                    self.note(now, EventKind::Alarm, alarm.clone());
                    self.button.alarm = Some(alarm);
                } else if link.connected {
                    if self.button.alarm.take().is_some() {
                        self.note(now, EventKind::Info, format!("the patient's button is back ({})", link.detail));
                    }
                } else if self.button.connected {
                    let alarm = format!("the patient's button is unplugged ({}): plug it back in", link.detail);
                    self.note(now, EventKind::Alarm, alarm.clone());
                    self.button.alarm = Some(alarm);
                }
                self.button.configured = true;
                (self.button.connected, self.button.detail) = (link.connected, link.detail);
                self.publish();
                let _ = reply.send(Ok(()));
            }
            Command::UpdateSettings { settings, reply } => {
                self.machine.apply_settings(settings);
                self.publish();
                let _ = reply.send(Ok(()));
            }
            Command::Shutdown => unreachable!("handled by step"),
        }
    }

    /// Every e-stop pressed since the last look: torque off now, not at the end of the tick, and
    /// each answered with whether the servo took it and how many ticks it waited.
    fn take_estops(&mut self, now: Instant) {
        let mut written = None;
        while let Ok((pressed_at, reply)) = self.ch.estops.try_recv() {
            let result = written.get_or_insert_with(|| {
                self.machine.estop(now);
                let result = self.apply_goal(now).map_err(ControlError::TorqueOffFailed);
                self.publish();
                result
            });
            let _ = reply.send(result.clone().map(|()| self.tick.saturating_sub(pressed_at)));
        }
    }

    /// A press of the patient's button: a click starts a grasp when idle and releases one that
    /// closes or holds; a long press releases at once. A fault stays the therapist's to reset.
    fn button(&mut self, now: Instant, press: Press) -> ButtonOutcome {
        let ignored = |why: &str| ButtonOutcome::Ignored(why.to_string());
        if !self.machine.settings().patient_button {
            return ignored("the patient's button is switched off on the dashboard");
        }
        match (self.machine.state(), press) {
            (GraspState::Idle, Press::Click) => match self.start(now, None, None) {
                Ok(id) => {
                    self.note(now, EventKind::Info, "started by the patient's button".into());
                    ButtonOutcome::Started(id)
                }
                Err(e) => ButtonOutcome::Ignored(format!("the grasp could not start: {e}")),
            },
            (GraspState::Idle, Press::Long) => ignored("a long press only releases"),
            (GraspState::Fault, _) => ignored("the finger is in a fault: the therapist resets it"),
            (GraspState::Releasing, _) => ignored("the finger is already opening"),
            (_, _) => {
                let id = self.grasp.map_or(0, |g| g.id);
                self.note(now, EventKind::Info, "released by the patient's button".into());
                self.machine.release(now);
                ButtonOutcome::Released(id)
            }
        }
    }

    fn start(&mut self, now: Instant, object_id: Option<i64>, patient_id: Option<i64>) -> Result<i64, ControlError> {
        if let Some(alarm) = self.sensor.alarm() {
            return Err(ControlError::SensorLost(alarm.to_string()));
        }
        let reference = self.last_frame.clone().ok_or(ControlError::NoFrame)?;
        self.machine.start(now)?;
        self.rating_epoch = self.rating.restart(Restart::Grasp(reference.clone()));
        self.gates.reset();
        self.percept = Percept::default();
        let id = self.next_grasp_id;
        self.next_grasp_id += 1;
        self.grasp = Some(ActiveGrasp { id, object_id, patient_id });
        if let Some(r) = self.recorder.as_mut() {
            let mut meta = Meta::new(self.rating.source_name(), reference.width, reference.height, 25.0);
            (meta.grasp_id, meta.object_id, meta.patient_id) = (Some(id), object_id, patient_id);
            meta.detectors = Some(Provenance::clone(&self.judges));
            r.start(id, meta);
        }
        let settings = self.machine.settings().clone();
        let detectors = self.judges.clone();
        self.records.push(Record::GraspStarted {
            id,
            at_ms: unix_ms_now(),
            object_id,
            patient_id,
            settings,
            detectors,
        });
        Ok(id)
    }

    /// Writes whatever part of the goal changed since the last write. A failure is a fault
    /// already; the error is returned for a caller that must answer with it (e-stop).
    fn apply_goal(&mut self, now: Instant) -> Result<(), ActuatorError> {
        let goal = self.machine.goal();
        let last = self.applied;
        let result = (|| -> Result<(), ActuatorError> {
            let a = self.actuator.as_mut();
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
        match &result {
            Ok(()) => self.applied = Some(goal),
            Err(e) => {
                if self.machine.state() != GraspState::Fault {
                    self.actuator_fault(now, e.clone());
                }
            }
        }
        result
    }

    fn t_ms(&self, now: Instant) -> u64 {
        now.saturating_duration_since(self.epoch).as_millis() as u64
    }

    /// Logs, broadcasts and (during a grasp) records an event of the controller's own.
    fn note(&mut self, now: Instant, kind: EventKind, message: String) {
        tracing::warn!("{message}");
        let grasp_id = self.grasp.map(|g| g.id);
        if let Some(id) = grasp_id {
            self.records.push(Record::Event {
                grasp_id: id,
                at_ms: unix_ms_now(),
                kind,
                message: message.clone(),
                current: None,
            });
        }
        let _ = self.ch.events.send(Event { t_ms: self.t_ms(now), grasp_id, kind, message, current_ma: None });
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
                self.records.push(Record::Event {
                    grasp_id: id,
                    at_ms,
                    kind: e.kind,
                    message: e.message.clone(),
                    current: e.current,
                });
            }
            let _ =
                self.ch.events.send(Event { t_ms, grasp_id, kind: e.kind, message: e.message, current_ma: e.current });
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
            self.records.push(Record::GraspEnded {
                id: grasp.id,
                at_ms: unix_ms_now(),
                reason,
                peak_current: self.machine.peak_current(),
                slip_count: self.machine.slip_count(),
            });
        }
    }

    /// Publishes the latest telemetry (never blocks).
    pub(super) fn publish(&self) {
        self.ch.telemetry.send_replace(self.telemetry());
    }

    fn telemetry(&self) -> Telemetry {
        let now = self.clock.now();
        let (touch_detector, slip_detector) = self.rating.detector_names();
        Telemetry {
            tick: self.tick,
            t_ms: self.t_ms(now),
            state: self.machine.state(),
            fault: self.machine.fault_reason().map(str::to_string),
            sensor_alarm: self.sensor.alarm().map(str::to_string),
            records_lost: self.records.dropped(),
            recording_alarm: self.recorder.as_ref().and_then(TrialRecorder::alarm),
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
            sensor: self.rating.source_name().to_string(),
            servo: self.actuator.name().to_string(),
            touch_detector,
            slip_detector,
            settings: self.machine.settings().clone(),
            button: self.button.clone(),
        }
    }
}

impl Drop for Controller {
    /// Leaves the finger safe on shutdown and on panic: an unfinished grasp is recorded as
    /// aborted and the torque goes off (the tendon slackens and the finger opens).
    fn drop(&mut self) {
        self.record_end(EndReason::Aborted);
        if let Err(e) = self.actuator.disable() {
            tracing::error!("could not turn the servo torque off at shutdown: {e}");
        }
    }
}
