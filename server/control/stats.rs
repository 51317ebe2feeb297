//! Tick timing and frame latency statistics over sliding windows, computed without allocating.

use serde::Serialize;
use std::time::{Duration, Instant};

/// Number of ticks the statistics cover (10 s at 100 Hz).
const WINDOW: usize = 1000;

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TickStats {
    /// Time between the starts of consecutive ticks.
    pub period_ms_median: f64,
    pub period_ms_p99: f64,
    /// The longest period in the window: one tick held up (say, by a blocked call) shows here
    /// even where it is too rare to move the p99.
    pub period_ms_max: f64,
    /// Time a tick spends working (the rest of the period it sleeps).
    pub busy_ms_median: f64,
    pub busy_ms_p99: f64,
    /// Ticks that overran their period since start.
    pub overruns: u64,
    /// Ticks in the window.
    pub samples: usize,
}

/// The latency of the tactile path, from each frame's capture timestamp (frames in the last
/// [`FRAME_WINDOW`]; grip changes in the last [`CHANGE_WINDOW`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct LatencyStats {
    /// Touch and slip detection of one frame, on the rating thread.
    pub perception_ms_median: f64,
    pub perception_ms_p99: f64,
    /// Capture → decision: the frame's percept is ready on the control thread (capture thread,
    /// decode, rating thread, hand-overs).
    pub capture_to_decision_ms_median: f64,
    pub capture_to_decision_ms_p99: f64,
    /// Frames in the window.
    pub frames: usize,
    /// Capture → servo: a grip change the frame prompted (touch, force step) is written to the
    /// servo. `None` until the first such change.
    pub capture_to_servo_ms_median: Option<f64>,
    pub capture_to_servo_ms_p99: Option<f64>,
    /// Grip changes in the window.
    pub grip_changes: usize,
    /// Physical slip onset (between frames, where the source knows it) → the first grip raise
    /// written to the servo after it: the finger's whole reflex, the wait for the frame that
    /// shows the slip and the detector included, as a human reflex is timed. Only sources that know the truth (the simulator, replays of
    /// its recordings) give it; `None` until one such slip was answered.
    pub slip_reaction_ms_median: Option<f64>,
    pub slip_reaction_ms_p99: Option<f64>,
    /// True slips answered by a grip raise, in the window.
    pub slips_answered: usize,
    /// True slips since start that stopped (or whose grasp ended) before any grip raise.
    pub slips_unanswered: u64,
    /// Frames since start the control thread never received: the camera's sequence skipped
    /// them because rating (or decoding) fell behind the camera.
    pub frames_dropped: u64,
}

/// The last `capacity` values, oldest overwritten first.
struct Window {
    values: Vec<f64>,
    capacity: usize,
    next: usize,
}

impl Window {
    fn new(capacity: usize) -> Window {
        Window { values: Vec::with_capacity(capacity), capacity, next: 0 }
    }

    fn push(&mut self, v: f64) {
        if self.values.len() < self.capacity {
            self.values.push(v);
        } else {
            self.values[self.next] = v;
        }
        self.next = (self.next + 1) % self.capacity;
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

pub struct TickRecorder {
    periods: Window,
    busy: Window,
    scratch: Vec<f64>,
    pub overruns: u64,
}

impl Default for TickRecorder {
    fn default() -> Self {
        TickRecorder {
            periods: Window::new(WINDOW),
            busy: Window::new(WINDOW),
            scratch: Vec::with_capacity(WINDOW),
            overruns: 0,
        }
    }
}

impl TickRecorder {
    pub fn record(&mut self, period: Duration, busy: Duration) {
        self.periods.push(ms(period));
        self.busy.push(ms(busy));
    }

    pub fn stats(&mut self) -> TickStats {
        let (pm, p99, pmax) = quantiles(&self.periods.values, &mut self.scratch);
        let (bm, b99, _) = quantiles(&self.busy.values, &mut self.scratch);
        TickStats {
            period_ms_median: pm,
            period_ms_p99: p99,
            period_ms_max: pmax,
            busy_ms_median: bm,
            busy_ms_p99: b99,
            overruns: self.overruns,
            samples: self.periods.values.len(),
        }
    }
}

/// Frames the latency statistics cover (10 s at 25 fps).
pub const FRAME_WINDOW: usize = 250;
/// Grip changes the capture → servo statistics cover.
pub const CHANGE_WINDOW: usize = 100;

pub struct LatencyRecorder {
    perception: Window,
    decision: Window,
    servo: Window,
    reaction: Window,
    /// The true slip going on, if any.
    true_slip: Option<TrueSlip>,
    slips_unanswered: u64,
    frames_dropped: u64,
    scratch: Vec<f64>,
}

/// A slip the source's ground truth reports, waiting for the finger's answer.
#[derive(Clone, Copy, Debug)]
struct TrueSlip {
    /// Capture of its first slipping frame.
    onset: Instant,
    /// Frames since the truth last said "slipping".
    quiet_frames: u32,
    /// A grip raise answered it (later raises during the same slip are the controller's further
    /// steps, not its reaction).
    answered: bool,
}

/// A true slip that stays stopped for this many frames (200 ms at 25 fps) is over; a shorter
/// pause is part of the same slip (stick-slip).
pub const SLIP_OVER_FRAMES: u32 = 5;

impl Default for LatencyRecorder {
    fn default() -> Self {
        LatencyRecorder {
            perception: Window::new(FRAME_WINDOW),
            decision: Window::new(FRAME_WINDOW),
            servo: Window::new(CHANGE_WINDOW),
            reaction: Window::new(CHANGE_WINDOW),
            true_slip: None,
            slips_unanswered: 0,
            frames_dropped: 0,
            scratch: Vec::with_capacity(FRAME_WINDOW),
        }
    }
}

impl LatencyRecorder {
    /// A frame perceived: how long perception took, and capture → percept ready.
    pub fn frame(&mut self, perception: Duration, decision: Duration) {
        self.perception.push(ms(perception));
        self.decision.push(ms(decision));
    }

    /// Frames skipped between two received ones.
    pub fn dropped(&mut self, frames: u64) {
        self.frames_dropped += frames;
    }

    /// A grip change written to the servo, capture of the frame behind it → written.
    pub fn grip_change(&mut self, servo: Duration) {
        self.servo.push(ms(servo));
    }

    /// The ground truth of a frame captured at `captured` (sources that know it: the
    /// simulator): whether the object in the grip slides over the gel, and for how long it had
    /// slid then. A slip is timed from its physical onset, `slipping_for` before the capture of
    /// the first frame that shows it, as a human reflex is.
    pub fn truth(&mut self, slipping_in_grip: bool, captured: Instant, slipping_for: Duration) {
        match &mut self.true_slip {
            None if slipping_in_grip => {
                let onset = captured.checked_sub(slipping_for).unwrap_or(captured);
                self.true_slip = Some(TrueSlip { onset, quiet_frames: 0, answered: false });
            }
            Some(slip) if slipping_in_grip => slip.quiet_frames = 0,
            Some(slip) => {
                slip.quiet_frames += 1;
                if slip.quiet_frames >= SLIP_OVER_FRAMES {
                    self.slips_unanswered += !slip.answered as u64;
                    self.true_slip = None;
                }
            }
            None => {}
        }
    }

    /// A grip raise for slip (a force step) was written to the servo at `written`: the first
    /// one during a true slip is the finger's answer to it.
    pub fn grip_raised(&mut self, written: Instant) {
        if let Some(slip) = self.true_slip.as_mut().filter(|s| !s.answered) {
            slip.answered = true;
            self.reaction.push(ms(written.saturating_duration_since(slip.onset)));
        }
    }

    /// The grasp ended (released, object lost, fault): a slip still unanswered never was.
    pub fn grasp_over(&mut self) {
        if let Some(slip) = self.true_slip.take() {
            self.slips_unanswered += !slip.answered as u64;
        }
    }

    pub fn stats(&mut self) -> LatencyStats {
        let (pm, p99, _) = quantiles(&self.perception.values, &mut self.scratch);
        let (dm, d99, _) = quantiles(&self.decision.values, &mut self.scratch);
        let changes = self.servo.values.len();
        let (sm, s99, _) = quantiles(&self.servo.values, &mut self.scratch);
        let answered = self.reaction.values.len();
        let (rm, r99, _) = quantiles(&self.reaction.values, &mut self.scratch);
        LatencyStats {
            perception_ms_median: pm,
            perception_ms_p99: p99,
            capture_to_decision_ms_median: dm,
            capture_to_decision_ms_p99: d99,
            frames: self.perception.values.len(),
            capture_to_servo_ms_median: (changes > 0).then_some(sm),
            capture_to_servo_ms_p99: (changes > 0).then_some(s99),
            grip_changes: changes,
            slip_reaction_ms_median: (answered > 0).then_some(rm),
            slip_reaction_ms_p99: (answered > 0).then_some(r99),
            slips_answered: answered,
            slips_unanswered: self.slips_unanswered,
            frames_dropped: self.frames_dropped,
        }
    }
}

/// Median, 99th percentile (nearest rank) and maximum.
fn quantiles(values: &[f64], scratch: &mut Vec<f64>) -> (f64, f64, f64) {
    if values.is_empty() {
        return (0.0, 0.0, 0.0);
    }
    scratch.clear();
    scratch.extend_from_slice(values);
    scratch.sort_unstable_by(f64::total_cmp);
    let at = |q: f64| scratch[((q * scratch.len() as f64).ceil() as usize).clamp(1, scratch.len()) - 1];
    (at(0.5), at(0.99), scratch[scratch.len() - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_p99_of_a_known_window() {
        let mut r = TickRecorder::default();
        for i in 1..=100 {
            r.record(Duration::from_millis(i), Duration::from_millis(1));
        }
        let s = r.stats();
        assert_eq!(s.period_ms_median, 50.0);
        assert_eq!(s.period_ms_p99, 99.0);
        assert_eq!(s.period_ms_max, 100.0);
        assert_eq!(s.busy_ms_median, 1.0);
    }

    #[test]
    fn window_slides() {
        let mut r = TickRecorder::default();
        for _ in 0..WINDOW {
            r.record(Duration::from_millis(50), Duration::ZERO);
        }
        for _ in 0..WINDOW {
            r.record(Duration::from_millis(10), Duration::ZERO);
        }
        let s = r.stats();
        assert_eq!(s.period_ms_p99, 10.0);
        assert_eq!(s.period_ms_max, 10.0, "the 50 ms ticks have left the window");
    }

    #[test]
    fn latency_of_frames_and_grip_changes() {
        let mut r = LatencyRecorder::default();
        assert_eq!(r.stats().capture_to_servo_ms_median, None, "no grip change yet");
        for i in 1..=FRAME_WINDOW as u64 + 50 {
            r.frame(Duration::from_millis(1 + i % 2), Duration::from_millis(10 + i % 10));
        }
        r.grip_change(Duration::from_millis(12));
        let s = r.stats();
        assert_eq!(s.frames, FRAME_WINDOW);
        assert_eq!((s.perception_ms_median, s.perception_ms_p99), (1.0, 2.0));
        assert_eq!((s.capture_to_decision_ms_median, s.capture_to_decision_ms_p99), (14.0, 19.0));
        assert_eq!((s.capture_to_servo_ms_median, s.grip_changes), (Some(12.0), 1));
    }

    #[test]
    fn a_true_slip_is_timed_from_its_onset_to_the_first_raise_only() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut r = LatencyRecorder::default();
        r.grip_raised(at(0));
        assert_eq!(r.stats().slips_answered, 0, "a raise without a true slip times nothing");
        r.truth(false, at(0), Duration::ZERO);
        r.truth(true, at(40), Duration::ZERO); // onset
        r.truth(true, at(80), Duration::ZERO);
        r.grip_raised(at(84));
        r.truth(true, at(120), Duration::ZERO);
        r.grip_raised(at(164)); // the controller's next step, same slip
        let s = r.stats();
        assert_eq!((s.slips_answered, s.slip_reaction_ms_median), (1, Some(44.0)), "{s:?}");
        // A pause shorter than SLIP_OVER_FRAMES is the same slip; a longer one ends it.
        for k in 0..SLIP_OVER_FRAMES as u64 - 1 {
            r.truth(false, at(200 + 40 * k), Duration::ZERO);
        }
        r.truth(true, at(400), Duration::ZERO);
        r.grip_raised(at(410));
        assert_eq!(r.stats().slips_answered, 1, "still the answered slip");
        for k in 0..SLIP_OVER_FRAMES as u64 {
            r.truth(false, at(440 + 40 * k), Duration::ZERO);
        }
        assert_eq!(r.stats().slips_unanswered, 0, "it was answered");
        // A slip that stops by itself, and one whose grasp ends first, went unanswered.
        r.truth(true, at(1000), Duration::ZERO);
        for k in 0..SLIP_OVER_FRAMES as u64 {
            r.truth(false, at(1040 + 40 * k), Duration::ZERO);
        }
        r.truth(true, at(2000), Duration::ZERO);
        r.grasp_over();
        r.grip_raised(at(2010));
        let s = r.stats();
        assert_eq!((s.slips_answered, s.slips_unanswered), (1, 2), "{s:?}");
    }

    #[test]
    fn a_slip_is_timed_from_its_physical_onset_not_from_the_frame_that_shows_it() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut r = LatencyRecorder::default();
        r.truth(false, at(0), Duration::ZERO);
        // The object began to slide 25 ms before the frame at 40 ms was exposed.
        r.truth(true, at(40), Duration::from_millis(25));
        r.truth(true, at(80), Duration::from_millis(65));
        r.grip_raised(at(84));
        assert_eq!(r.stats().slip_reaction_ms_median, Some(69.0), "from 15 ms, not from 40 ms");
    }
}
