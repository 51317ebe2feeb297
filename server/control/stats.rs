//! Tick timing and frame latency statistics over sliding windows, computed without allocating.

use serde::Serialize;
use std::time::Duration;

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
    /// Touch and slip detection of one frame, on the control thread.
    pub perception_ms_median: f64,
    pub perception_ms_p99: f64,
    /// Capture → decision: the frame's percept is ready (capture thread, hand-over, perception).
    pub decision_ms_median: f64,
    pub decision_ms_p99: f64,
    /// Frames in the window.
    pub frames: usize,
    /// Capture → servo: a grip change the frame prompted (touch, force step) is written to the
    /// servo. `None` until the first such change.
    pub servo_ms_median: Option<f64>,
    pub servo_ms_p99: Option<f64>,
    /// Grip changes in the window.
    pub grip_changes: usize,
    /// Frames since start whose perception fell back on the system allocator because the frame
    /// arena had no room (see `frame_arena`); 0 while the per-frame path allocates nothing.
    pub frames_allocating: usize,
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
    scratch: Vec<f64>,
}

impl Default for LatencyRecorder {
    fn default() -> Self {
        LatencyRecorder {
            perception: Window::new(FRAME_WINDOW),
            decision: Window::new(FRAME_WINDOW),
            servo: Window::new(CHANGE_WINDOW),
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

    /// A grip change written to the servo, capture of the frame behind it → written.
    pub fn grip_change(&mut self, servo: Duration) {
        self.servo.push(ms(servo));
    }

    pub fn stats(&mut self) -> LatencyStats {
        let (pm, p99, _) = quantiles(&self.perception.values, &mut self.scratch);
        let (dm, d99, _) = quantiles(&self.decision.values, &mut self.scratch);
        let changes = self.servo.values.len();
        let (sm, s99, _) = quantiles(&self.servo.values, &mut self.scratch);
        LatencyStats {
            perception_ms_median: pm,
            perception_ms_p99: p99,
            decision_ms_median: dm,
            decision_ms_p99: d99,
            frames: self.perception.values.len(),
            servo_ms_median: (changes > 0).then_some(sm),
            servo_ms_p99: (changes > 0).then_some(s99),
            grip_changes: changes,
            frames_allocating: crate::frame_arena::stats().missed_frames,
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
        assert_eq!(r.stats().servo_ms_median, None, "no grip change yet");
        for i in 1..=FRAME_WINDOW as u64 + 50 {
            r.frame(Duration::from_millis(1 + i % 2), Duration::from_millis(10 + i % 10));
        }
        r.grip_change(Duration::from_millis(12));
        let s = r.stats();
        assert_eq!(s.frames, FRAME_WINDOW);
        assert_eq!((s.perception_ms_median, s.perception_ms_p99), (1.0, 2.0));
        assert_eq!((s.decision_ms_median, s.decision_ms_p99), (14.0, 19.0));
        assert_eq!((s.servo_ms_median, s.grip_changes), (Some(12.0), 1));
    }
}
