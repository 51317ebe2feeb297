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

mod commands;
mod journal;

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
