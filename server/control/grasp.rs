//! The grasp state machine (the paper's Fig. 3):
//!
//! `Idle → Closing → Touching → Holding ⇄ Regrip → Releasing → Idle`, and `Fault` from anywhere.
//!
//! Pure logic: observations in, the actuator goal and events out. The control thread applies the
//! goal to the hardware; tests drive the machine with made-up observations and clocks.

use super::force::ForcePolicy;
use super::safety::Fault;
use crate::domain::settings::GraspSettings;
pub use crate::domain::trial::{EndReason, EventKind};
use crate::perception::SlipEvents;
use crate::units::{Closure, Milliamps};
use serde::Serialize;
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum GraspState {
    #[default]
    Idle,
    Closing,
    Touching,
    Holding,
    Regrip,
    Releasing,
    Fault,
}

impl GraspState {
    pub fn as_str(self) -> &'static str {
        match self {
            GraspState::Idle => "idle",
            GraspState::Closing => "closing",
            GraspState::Touching => "touching",
            GraspState::Holding => "holding",
            GraspState::Regrip => "regrip",
            GraspState::Releasing => "releasing",
            GraspState::Fault => "fault",
        }
    }

    /// The finger is on or moving towards an object.
    pub fn is_grasping(self) -> bool {
        matches!(self, GraspState::Closing | GraspState::Touching | GraspState::Holding | GraspState::Regrip)
    }
}

/// What the actuator should be doing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuatorGoal {
    pub torque: bool,
    pub position: Closure,
    pub current: Milliamps,
}

/// Something worth a line in the event log.
#[derive(Clone, Debug, PartialEq)]
pub struct MachineEvent {
    pub kind: EventKind,
    pub message: String,
    pub current: Option<Milliamps>,
}

/// The inputs of one tick.
#[derive(Clone, Copy, Debug)]
pub struct Observation {
    pub now: Instant,
    pub in_contact: bool,
    /// Slip is going on (debounced), as of the newest frame.
    pub slipping: bool,
    /// The newest frame's slip probability.
    pub slip: f32,
    /// The newest frame's slip detector is sure of the slip: it is acted on while the grip still
    /// settles, too.
    pub slip_sure: bool,
    /// When the newest frame, the one `slipping` judges, was captured.
    pub seen_at: Instant,
    pub closure: Closure,
    pub present_current: Milliamps,
}

/// Timing limits of the machine, from the config.
#[derive(Clone, Copy, Debug)]
pub struct Timing {
    pub closing_timeout: Duration,
    pub settle: Duration,
    pub release_timeout: Duration,
    pub contact_lost: Duration,
}

impl From<&super::Config> for Timing {
    fn from(c: &super::Config) -> Timing {
        let ms = |v: u32| Duration::from_millis(v as u64);
        Timing {
            closing_timeout: ms(c.closing_timeout_ms),
            settle: ms(c.settle_ms),
            release_timeout: ms(c.release_timeout_ms),
            contact_lost: ms(c.contact_lost_ms),
        }
    }
}

/// Why a command was refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CommandError {
    #[error("a grasp is already running (state {0}): release it first")]
    Busy(&'static str),
    #[error("the finger is in the fault state ({0}): press Release to reset and open it first")]
    InFault(String),
    #[error("the finger is still opening: wait until it is idle")]
    Releasing,
}

/// Closure at which the finger counts as open.
const OPEN_ENOUGH: f32 = 0.05;
/// Closure at which a closing finger has found nothing.
const CLOSED_ON_NOTHING: f32 = 0.97;

pub struct GraspMachine {
    state: GraspState,
    entered: Instant,
    goal: ActuatorGoal,
    settings: GraspSettings,
    policy: ForcePolicy,
    timing: Timing,
    fault: Option<String>,
    /// When the frame that prompted the last grip step was captured.
    last_raise: Option<Instant>,
    /// When the newest frame that showed slip was captured, and the grip the last slip began at.
    last_slip_seen: Option<Instant>,
    slipped_at: Option<Milliamps>,
    /// When the grip last eased off.
    last_relax: Option<Instant>,
    last_contact: Instant,
    at_cap_reported: bool,
    slip_count: u32,
    slip_events: SlipEvents,
    peak_current: Milliamps,
    /// A grasp is in progress (from start until its end is recorded).
    active: bool,
    end: Option<EndReason>,
    ended: Option<EndReason>,
    events: Vec<MachineEvent>,
}

impl GraspMachine {
    pub fn new(settings: GraspSettings, timing: Timing, now: Instant) -> GraspMachine {
        GraspMachine {
            state: GraspState::Idle,
            entered: now,
            goal: ActuatorGoal { torque: true, position: Closure::OPEN, current: settings.approach_current_ma },
            policy: ForcePolicy::from_settings(&settings),
            settings,
            timing,
            fault: None,
            last_raise: None,
            last_slip_seen: None,
            slipped_at: None,
            last_relax: None,
            last_contact: now,
            at_cap_reported: false,
            slip_count: 0,
            slip_events: SlipEvents::default(),
            peak_current: Milliamps::ZERO,
            active: false,
            end: None,
            ended: None,
            events: Vec::with_capacity(16),
        }
    }

    pub fn state(&self) -> GraspState {
        self.state
    }
    pub fn goal(&self) -> ActuatorGoal {
        self.goal
    }
    pub fn fault_reason(&self) -> Option<&str> {
        self.fault.as_deref()
    }
    pub fn slip_count(&self) -> u32 {
        self.slip_count
    }
    pub fn peak_current(&self) -> Milliamps {
        self.peak_current
    }
    pub fn settings(&self) -> &GraspSettings {
        &self.settings
    }

    /// Events since the last call.
    pub fn drain_events(&mut self) -> std::vec::Drain<'_, MachineEvent> {
        self.events.drain(..)
    }

    /// Whether a grasp is in progress.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// The end of a grasp, once, when it has fully ended (finger open, or fault).
    pub fn take_ended(&mut self) -> Option<EndReason> {
        self.ended.take()
    }

    fn emit(&mut self, kind: EventKind, message: String) {
        let current = Some(self.goal.current);
        self.events.push(MachineEvent { kind, message, current });
    }

    fn enter(&mut self, state: GraspState, now: Instant, why: &str) {
        if state == self.state {
            return;
        }
        self.state = state;
        self.entered = now;
        let msg =
            if why.is_empty() { format!("→ {}", state.as_str()) } else { format!("→ {}: {why}", state.as_str()) };
        self.emit(EventKind::State, msg);
    }

    /// Ends the grasp in progress, if any, with the reason set earlier or else `reason`.
    fn finish(&mut self, reason: EndReason) {
        if self.active {
            self.active = false;
            self.ended = Some(self.end.take().unwrap_or(reason));
        }
    }

    /// Start pressed: close on the object at the approach current.
    pub fn start(&mut self, now: Instant) -> Result<(), CommandError> {
        match self.state {
            GraspState::Idle => {}
            GraspState::Fault => return Err(CommandError::InFault(self.fault.clone().unwrap_or_default())),
            GraspState::Releasing => return Err(CommandError::Releasing),
            s => return Err(CommandError::Busy(s.as_str())),
        }
        self.slip_count = 0;
        self.slip_events.reset();
        self.peak_current = Milliamps::ZERO;
        self.last_raise = None;
        self.last_slip_seen = None;
        self.slipped_at = None;
        self.last_relax = None;
        self.at_cap_reported = false;
        self.active = true;
        self.end = None;
        self.ended = None;
        self.goal =
            ActuatorGoal { torque: true, position: Closure::CLOSED, current: self.settings.approach_current_ma };
        self.enter(GraspState::Closing, now, "start pressed");
        Ok(())
    }

    /// Release pressed: open to home. From the fault state this is the reset.
    pub fn release(&mut self, now: Instant) {
        match self.state {
            GraspState::Idle | GraspState::Releasing => {}
            GraspState::Fault => {
                self.fault = None;
                self.goal =
                    ActuatorGoal { torque: true, position: Closure::OPEN, current: self.settings.approach_current_ma };
                self.enter(GraspState::Releasing, now, "reset: opening the finger");
            }
            _ => self.open(now, EndReason::Released, "release pressed"),
        }
    }

    fn open(&mut self, now: Instant, end: EndReason, why: &str) {
        self.end.get_or_insert(end);
        self.goal.position = Closure::OPEN;
        self.goal.current = self.settings.approach_current_ma;
        self.enter(GraspState::Releasing, now, why);
    }

    /// E-stop: torque off at once, from any state.
    pub fn estop(&mut self, now: Instant) {
        self.goal.torque = false;
        self.fault_with(now, EndReason::EStop, "e-stop pressed: torque is off".into());
    }

    /// A hardware fault: the torque goes off where [`Fault::torque_off`] says, else the grip is
    /// kept.
    pub fn fault(&mut self, now: Instant, fault: Fault) {
        let torque_off = fault.torque_off();
        // A link that keeps failing is one fault, whatever each failure says (a corrupted
        // answer names its own checksum); a hardware error still turns the torque off.
        if self.state == GraspState::Fault && !torque_off {
            return;
        }
        if torque_off {
            self.goal.torque = false;
        }
        self.fault_with(now, EndReason::Fault, fault.to_string());
    }

    fn fault_with(&mut self, now: Instant, end: EndReason, reason: String) {
        if self.state == GraspState::Fault && self.fault.as_deref() == Some(reason.as_str()) {
            return;
        }
        // An e-stop or a fault says more about how the grasp ended than a release or a lost
        // contact that came before it (a release that times out, an e-stop while opening).
        self.end = Some(end);
        self.finish(EndReason::Fault);
        self.emit(EventKind::Fault, reason.clone());
        self.fault = Some(reason);
        self.enter(GraspState::Fault, now, "");
    }

    /// New therapist settings. A lowered cap takes effect at once.
    pub fn apply_settings(&mut self, settings: GraspSettings) {
        self.policy = ForcePolicy::from_settings(&settings);
        if self.goal.current > settings.max_current_ma {
            self.goal.current = settings.max_current_ma;
            self.emit(EventKind::ForceStep, format!("grip current lowered to the new cap {}", settings.max_current_ma));
        }
        self.settings = settings;
    }

    /// The tactile sensor is back after a gap during which this machine was not ticked: the
    /// timers that judge contact restart now, so the gap itself does not end the grasp.
    pub fn resume_after_sensor_gap(&mut self, now: Instant) {
        self.last_contact = now;
        if matches!(self.state, GraspState::Closing | GraspState::Touching) {
            self.entered = now;
        }
    }

    /// One control tick.
    pub fn tick(&mut self, obs: &Observation) {
        let now = obs.now;
        let in_state = now.saturating_duration_since(self.entered);
        if self.state.is_grasping() {
            self.peak_current = self.peak_current.max(obs.present_current);
        }
        match self.state {
            GraspState::Idle | GraspState::Fault => {}
            GraspState::Closing => {
                if obs.in_contact {
                    self.goal.current = self.settings.initial_current_ma;
                    self.last_contact = now;
                    self.emit(EventKind::Touch, format!("touch: grip at {}", self.goal.current));
                    self.enter(GraspState::Touching, now, "contact");
                } else if in_state >= self.timing.closing_timeout || obs.closure.0 >= CLOSED_ON_NOTHING {
                    self.open(now, EndReason::NoContact, "no object touched: is it in the hand?");
                }
            }
            GraspState::Touching => {
                if obs.in_contact {
                    self.last_contact = now;
                }
                if obs.slipping && obs.slip_sure {
                    // The settle time keeps the pressing from passing for slip; a slip the
                    // detector is sure of is no pressing.
                    self.enter(GraspState::Holding, now, "a sure slip while the grip settled");
                    self.hold(obs);
                } else if in_state >= self.timing.settle {
                    self.enter(GraspState::Holding, now, "watching for slip");
                }
            }
            GraspState::Holding | GraspState::Regrip => self.hold(obs),
            GraspState::Releasing => {
                if obs.closure.0 <= OPEN_ENOUGH {
                    self.finish(EndReason::Released);
                    self.enter(GraspState::Idle, now, "finger open");
                } else if in_state >= self.timing.release_timeout {
                    let after = self.timing.release_timeout;
                    self.fault(now, Fault::ReleaseTimedOut { after, closure: obs.closure.0 });
                }
            }
        }
    }

    fn hold(&mut self, obs: &Observation) {
        let now = obs.now;
        if obs.in_contact {
            self.last_contact = now;
        } else if now.saturating_duration_since(self.last_contact) >= self.timing.contact_lost {
            self.open(now, EndReason::ContactLost, "contact lost: the object slipped out");
            return;
        }
        // Slip is watched from Holding on: a slip that began while the grip settled counts now.
        if self.slip_events.update(obs.slipping, true) {
            self.slip_count += 1;
            self.slipped_at = Some(self.goal.current);
            self.emit(EventKind::Slip, format!("slip #{}", self.slip_count));
        }
        if obs.slipping {
            self.last_slip_seen = Some(obs.seen_at);
            self.enter(GraspState::Regrip, now, "slip");
            // The refractory time runs on the frames' clock: the next step waits for a frame
            // captured that long after the one that prompted the last step. Between frames
            // the slip state is the newest frame's, which cannot show what the last step did.
            // A step answers a frame that shows slip itself. The gate stays on through a few
            // quiet frames so that one slip counts once; those frames are no reason to squeeze.
            let shows_slip = obs.slip >= self.policy.threshold;
            let raised =
                shows_slip.then(|| self.policy.on_slip(self.goal.current, obs.slip, self.last_raise, obs.seen_at));
            if let Some(next) = raised.flatten() {
                self.goal.current = next;
                self.last_raise = Some(obs.seen_at);
                self.emit(EventKind::ForceStep, format!("grip raised to {next}"));
            } else if self.goal.current >= self.policy.cap && !self.at_cap_reported {
                self.at_cap_reported = true;
                self.emit(
                    EventKind::Info,
                    format!("slipping at the force cap {}: consider releasing", self.policy.cap),
                );
            }
        } else if self.state == GraspState::Regrip && self.policy.ready(self.last_raise, obs.seen_at) {
            self.enter(GraspState::Holding, now, "slip stopped");
        } else if self.state == GraspState::Holding {
            self.relax(obs.seen_at);
        }
    }

    /// Eases the grip off where the force policy says so (judged on the frames' clock).
    fn relax(&mut self, seen_at: Instant) {
        let Some(slip_seen) = self.last_slip_seen else { return };
        let quiet = seen_at.saturating_duration_since(slip_seen);
        let changed = self.last_relax.into_iter().chain(self.last_raise).max().unwrap_or(slip_seen);
        let since = seen_at.saturating_duration_since(changed);
        if let Some(next) = self.policy.relaxed(self.goal.current, quiet, since, self.slipped_at) {
            if self.last_relax.is_none_or(|t| t < slip_seen) {
                self.emit(
                    EventKind::ForceStep,
                    format!("no slip for {} ms: easing the grip off from {}", quiet.as_millis(), self.goal.current),
                );
            }
            self.goal.current = next;
            self.last_relax = Some(seen_at);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MS: Duration = Duration::from_millis(1);

    /// The settings these tests were written for: 500 mA on touch, a fixed 100 mA step, 150 ms
    /// between steps.
    fn settings() -> GraspSettings {
        GraspSettings {
            initial_current_ma: Milliamps(500),
            refractory_ms: 150,
            force_policy: crate::control::force::StepRule::Fixed,
            ..GraspSettings::default()
        }
    }

    fn timing() -> Timing {
        Timing { closing_timeout: 4000 * MS, settle: 200 * MS, release_timeout: 3000 * MS, contact_lost: 300 * MS }
    }

    struct Rig {
        m: GraspMachine,
        now: Instant,
        obs: Observation,
        /// A new frame every this many 10 ms ticks (the observation's slip state holds between).
        ticks_per_frame: u32,
        /// How long before the tick that sees it each frame was captured.
        frame_age: Duration,
        tick: u32,
    }

    impl Rig {
        fn new() -> Rig {
            let now = Instant::now();
            let obs = Observation {
                now,
                in_contact: false,
                slipping: false,
                slip: 0.0,
                slip_sure: false,
                seen_at: now,
                closure: Closure(0.0),
                present_current: Milliamps(0),
            };
            Rig {
                m: GraspMachine::new(settings(), timing(), now),
                now,
                obs,
                ticks_per_frame: 1,
                frame_age: Duration::ZERO,
                tick: 0,
            }
        }
        /// A grasp started on an object that is touched, run until it holds it.
        fn holding() -> Rig {
            let mut r = Rig::new();
            r.m.start(r.now).unwrap();
            r.obs.in_contact = true;
            r.obs.closure = Closure(0.6);
            r.run(300);
            r
        }
        fn run(&mut self, ms: u64) {
            for _ in 0..ms / 10 {
                self.now += 10 * MS;
                self.obs.now = self.now;
                self.tick += 1;
                if self.tick % self.ticks_per_frame == 0 {
                    self.obs.seen_at = self.now - self.frame_age;
                }
                self.m.tick(&self.obs);
            }
        }
        /// The frames show slip (probability 1, the gate on) or none.
        fn slipping(&mut self, on: bool) {
            self.obs.slipping = on;
            self.obs.slip = if on { 1.0 } else { 0.0 };
        }
        fn kinds(&mut self) -> Vec<EventKind> {
            self.m.drain_events().map(|e| e.kind).collect()
        }
    }

    #[test]
    fn a_grasp_like_the_paper_figure_3() {
        let mut r = Rig::new();
        r.m.start(r.now).unwrap();
        assert_eq!(r.m.state(), GraspState::Closing);
        assert_eq!(r.m.goal().current, Milliamps(150), "approach current while closing");
        r.obs.closure = Closure(0.56);
        r.obs.in_contact = true;
        r.run(10);
        assert_eq!(r.m.state(), GraspState::Touching);
        assert_eq!(r.m.goal().current, Milliamps(500), "initial grip on touch");
        r.run(200);
        assert_eq!(r.m.state(), GraspState::Holding);
        r.slipping(true);
        r.run(10);
        assert_eq!(r.m.state(), GraspState::Regrip);
        assert_eq!(r.m.goal().current, Milliamps(600));
        r.run(100);
        assert_eq!(r.m.goal().current, Milliamps(600), "refractory: no second step within 150 ms");
        r.run(60);
        assert_eq!(r.m.goal().current, Milliamps(700));
        r.slipping(false);
        r.run(200);
        assert_eq!(r.m.state(), GraspState::Holding);
        assert_eq!(r.m.slip_count(), 1);
        r.m.release(r.now);
        assert_eq!(r.m.state(), GraspState::Releasing);
        assert_eq!(r.m.goal().position, Closure::OPEN);
        r.obs.in_contact = false;
        r.obs.closure = Closure(0.02);
        r.run(10);
        assert_eq!(r.m.state(), GraspState::Idle);
        assert_eq!(r.m.take_ended(), Some(EndReason::Released));
        let kinds = r.kinds();
        assert!(kinds.contains(&EventKind::Touch) && kinds.contains(&EventKind::Slip));
        assert_eq!(kinds.iter().filter(|k| **k == EventKind::ForceStep).count(), 2);
    }

    #[test]
    fn a_slip_already_going_on_when_the_grip_settles_is_one_slip_event() {
        let mut r = Rig::new();
        r.m.start(r.now).unwrap();
        r.obs.closure = Closure(0.56);
        r.obs.in_contact = true;
        r.run(10);
        // The slip starts while the grip settles: its onset comes in Touching.
        r.slipping(true);
        r.run(10);
        assert_eq!(r.m.state(), GraspState::Touching);
        r.run(200);
        assert_eq!(r.m.state(), GraspState::Regrip, "still slipping once settled");
        r.run(500);
        assert_eq!(r.m.slip_count(), 1, "one slip, however long it lasts");
        let kinds = r.kinds();
        assert_eq!(kinds.iter().filter(|k| **k == EventKind::Slip).count(), 1);
        assert!(kinds.iter().filter(|k| **k == EventKind::ForceStep).count() >= 3);
        assert_eq!(r.m.state(), GraspState::Regrip, "no 'slip stopped' while it goes on");
    }

    #[test]
    fn a_sure_slip_is_answered_while_the_grip_settles() {
        let mut r = Rig::new();
        r.m.start(r.now).unwrap();
        r.obs.closure = Closure(0.56);
        r.obs.in_contact = true;
        r.run(10);
        assert_eq!(r.m.state(), GraspState::Touching);
        let initial = r.m.goal().current;
        r.slipping(true);
        r.obs.slip = 0.99;
        r.obs.slip_sure = true;
        r.run(10);
        assert_eq!(r.m.state(), GraspState::Regrip, "answered at once, not after the settle time");
        assert!(r.m.goal().current > initial, "the grip is raised on the same tick");
        assert_eq!(r.m.slip_count(), 1);
    }

    #[test]
    fn a_step_waits_for_a_frame_taken_once_the_last_step_had_time_to_act() {
        let mut r = Rig::new();
        r.ticks_per_frame = 4; // 25 fps on a 10 ms tick
        r.frame_age = 12 * MS; // captured, rendered, then seen at the next tick
        r.m.start(r.now).unwrap();
        r.obs.closure = Closure(0.56);
        r.obs.in_contact = true;
        r.run(40);
        r.run(200);
        assert_eq!(r.m.state(), GraspState::Holding);
        r.run(30);
        r.slipping(true);
        r.run(10); // a frame tick
        assert_eq!(r.m.goal().current, Milliamps(600), "the first step at once");
        // 150 ms later the newest frame was captured 120 ms after the one that prompted the step.
        r.run(150);
        assert_eq!(r.m.goal().current, Milliamps(600), "a frame from before the step had time to act");
        // The next frame was captured 160 ms after it, though only 148 ms after the step.
        r.run(10);
        assert_eq!(r.m.goal().current, Milliamps(700), "the first frame 150 ms on");
        assert_eq!(r.m.state(), GraspState::Regrip, "no 'slip stopped' between frames");
        let states = r.kinds().into_iter().filter(|k| *k == EventKind::State).count();
        r.run(400);
        assert_eq!(r.m.goal().current, Milliamps(900));
        assert_eq!(r.kinds().into_iter().filter(|k| *k == EventKind::State).count(), 0, "after {states} changes");
    }

    #[test]
    fn quiet_frames_while_the_slip_gate_turns_off_raise_nothing() {
        let mut r = Rig::holding();
        r.slipping(true);
        r.run(10);
        assert_eq!(r.m.goal().current, Milliamps(600), "the step");
        // The gate stays on through quiet frames (it needs three to turn off) past the
        // refractory interval: the frames themselves show no slip.
        r.obs.slip = 0.1;
        r.run(300);
        assert_eq!(r.m.goal().current, Milliamps(600), "no second step on quiet frames");
        r.obs.slip = 0.8;
        r.run(10);
        assert_eq!(r.m.goal().current, Milliamps(700), "a frame that shows slip again is answered");
    }

    #[test]
    fn an_e_stop_or_fault_while_opening_is_how_the_grasp_ended() {
        for estop in [true, false] {
            let mut r = Rig::holding();
            r.m.release(r.now);
            assert_eq!(r.m.state(), GraspState::Releasing);
            if estop {
                r.m.estop(r.now);
            } else {
                r.m.fault(r.now, Fault::ReleaseTimedOut { after: Duration::from_millis(2000), closure: 0.5 });
            }
            let want = if estop { EndReason::EStop } else { EndReason::Fault };
            assert_eq!(r.m.take_ended(), Some(want), "not `released`");
        }
    }

    #[test]
    fn the_relax_rule_eases_off_after_a_quiet_second_but_not_below_the_margin() {
        use crate::control::force::{StepRule, RELAX_MARGIN};
        let mut r = Rig::new();
        r.m.apply_settings(GraspSettings { force_policy: StepRule::Relax, ..settings() });
        r.m.start(r.now).unwrap();
        r.obs.in_contact = true;
        r.obs.closure = Closure(0.6);
        r.run(300);
        r.slipping(true);
        r.obs.slip = 1.0;
        r.run(10);
        r.run(150);
        r.run(10);
        assert_eq!(r.m.goal().current, Milliamps(700), "two steps from 500");
        r.slipping(false);
        r.run(900);
        assert_eq!(r.m.goal().current, Milliamps(700), "no easing within a second of the slip");
        r.run(3000);
        let floor = Milliamps((500.0 * RELAX_MARGIN) as i32);
        assert!(r.m.goal().current < Milliamps(700), "eased off: {}", r.m.goal().current);
        r.run(20_000);
        assert_eq!(r.m.goal().current, floor, "down to 1.25 × the grip it slipped at");
        assert_eq!(r.m.state(), GraspState::Holding);
        let kinds = r.kinds();
        assert_eq!(
            kinds.iter().filter(|k| **k == EventKind::ForceStep).count(),
            3,
            "two raises, one easing: {kinds:?}"
        );
    }

    #[test]
    fn closing_on_nothing_opens_again() {
        let mut r = Rig::new();
        r.m.start(r.now).unwrap();
        r.obs.closure = Closure(0.99);
        r.run(10);
        assert_eq!(r.m.state(), GraspState::Releasing);
        r.obs.closure = Closure(0.0);
        r.run(10);
        assert_eq!(r.m.take_ended(), Some(EndReason::NoContact));
    }

    #[test]
    fn losing_contact_while_holding_ends_the_grasp() {
        let mut r = Rig::holding();
        assert_eq!(r.m.state(), GraspState::Holding);
        r.obs.in_contact = false;
        r.run(200);
        assert_eq!(r.m.state(), GraspState::Holding, "a short gap is tolerated");
        r.run(200);
        assert_eq!(r.m.state(), GraspState::Releasing);
        r.obs.closure = Closure(0.0);
        r.run(10);
        assert_eq!(r.m.take_ended(), Some(EndReason::ContactLost));
    }

    #[test]
    fn estop_drops_torque_and_blocks_start_until_reset() {
        let mut r = Rig::new();
        r.m.start(r.now).unwrap();
        r.m.estop(r.now);
        assert_eq!(r.m.state(), GraspState::Fault);
        assert!(!r.m.goal().torque);
        assert_eq!(r.m.take_ended(), Some(EndReason::EStop));
        assert!(matches!(r.m.start(r.now), Err(CommandError::InFault(_))));
        r.m.release(r.now);
        assert!(r.m.goal().torque && r.m.state() == GraspState::Releasing);
        r.run(10);
        assert_eq!(r.m.state(), GraspState::Idle);
        assert_eq!(r.m.take_ended(), None, "the reset is not a second grasp");
        r.m.start(r.now).unwrap();
    }

    #[test]
    fn a_servo_that_stops_answering_keeps_the_grip() {
        let mut r = Rig::new();
        r.m.start(r.now).unwrap();
        r.obs.in_contact = true;
        r.run(300);
        let before = r.m.goal();
        let timeout = crate::servo::bus::BusError::Timeout {
            port: "/dev/ttyUSB0".into(),
            id: 1,
            instruction: "READ",
            timeout_ms: 2.0,
            attempts: 1,
        };
        r.m.fault(r.now, Fault::Servo(crate::servo::ActuatorError::NoResponse(timeout)));
        assert_eq!(r.m.state(), GraspState::Fault);
        assert_eq!(r.m.goal(), before, "grip unchanged while the servo is silent");
    }

    #[test]
    fn second_start_is_refused_while_busy() {
        let mut r = Rig::new();
        r.m.start(r.now).unwrap();
        assert_eq!(r.m.start(r.now), Err(CommandError::Busy("closing")));
    }

    #[test]
    fn lowering_the_cap_mid_grasp_clamps_at_once() {
        let mut r = Rig::new();
        r.m.start(r.now).unwrap();
        r.obs.in_contact = true;
        r.run(300);
        let s = GraspSettings {
            max_current_ma: Milliamps(400),
            initial_current_ma: Milliamps(300),
            ..GraspSettings::default()
        };
        r.m.apply_settings(s);
        assert_eq!(r.m.goal().current, Milliamps(400));
    }

    #[test]
    fn release_that_never_opens_faults_with_torque_off() {
        let mut r = Rig::holding();
        r.m.release(r.now);
        r.run(3100);
        assert_eq!(r.m.state(), GraspState::Fault);
        assert!(!r.m.goal().torque);
        assert!(r.m.fault_reason().unwrap().contains("did not open"));
    }

    proptest! {
        /// Whatever the commands, observations and settings changes, the goal current stays at
        /// or under the cap in force.
        #[test]
        fn goal_current_never_exceeds_the_cap(ops in proptest::collection::vec((0u8..8, 0u64..300, 100i32..2000), 1..300)) {
            let mut r = Rig::new();
            let mut cap = r.m.settings().max_current_ma;
            for (op, ms, value) in ops {
                match op {
                    0 => { let _ = r.m.start(r.now); }
                    1 => r.m.release(r.now),
                    2 => { r.obs.in_contact = !r.obs.in_contact; }
                    3 => { r.slipping(true); }
                    4 => { r.slipping(false); }
                    5 => {
                        let s = GraspSettings {
                            max_current_ma: Milliamps(value),
                            initial_current_ma: Milliamps(value.min(500)),
                            approach_current_ma: Milliamps(value.min(150)),
                            force_step_ma: Milliamps(value.min(100)),
                            ..GraspSettings::default()
                        };
                        cap = s.max_current_ma;
                        r.m.apply_settings(s);
                    }
                    6 => { r.obs.closure = Closure((value as f32 / 2000.0).min(1.0)); }
                    _ => r.m.estop(r.now),
                }
                r.run(ms);
                prop_assert!(r.m.goal().current <= cap, "goal {} over cap {}", r.m.goal().current, cap);
            }
        }
    }
}
