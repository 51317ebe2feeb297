//! The live gates that turn per-frame probabilities into decisions, and the one rule that counts
//! slip events. The controller, `eval` and the Python training (`models/train/slip_gate.py`, which
//! reads the same constants from `models/slip_gate.json`) all decide with these.
//!
//! A gate is a hysteresis: a decision turns on after `on_frames` consecutive frames at or above
//! the threshold and off after `off_frames` consecutive frames below `off_ratio` × threshold.
//! A slip detector may be sure of a frame on its own
//! ([`SlipDetector::is_sure`](super::SlipDetector::is_sure)): such a frame at or above the
//! threshold, whose own touch rating is at or above the touch threshold, turns slip on at once.
//! (The frame that lets go of an object, still in contact by the gate, jumps the markers back:
//! that is no slip to be sure of.) The training scores the learned detectors with the same rule.

use super::Ratings;

/// How a gate debounces one probability.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GateRule {
    pub on_frames: u32,
    pub off_frames: u32,
    pub off_ratio: f32,
}

/// Contact: two frames to touch, three to let go.
pub const CONTACT: GateRule = GateRule { on_frames: 2, off_frames: 3, off_ratio: 0.7 };
/// Slip: two frames to start, three quiet ones to stop; watched only in contact.
pub const SLIP: GateRule = GateRule { on_frames: 2, off_frames: 3, off_ratio: 0.6 };

/// The contact and slip decisions of a frame stream.
#[derive(Clone, Debug)]
pub struct Gates {
    contact: Hysteresis,
    slip: Hysteresis,
    /// The last frame was in contact and a sure slip at or above the threshold.
    sure: bool,
}

impl Default for Gates {
    fn default() -> Self {
        Gates { contact: Hysteresis::of(CONTACT), slip: Hysteresis::of(SLIP), sure: false }
    }
}

impl Gates {
    /// Both decisions start over (a new grasp).
    pub fn reset(&mut self) {
        self.contact.reset();
        self.slip.reset();
    }

    /// The slip decision starts over (frames resume after a gap); contact stays.
    pub fn reset_slip(&mut self) {
        self.slip.reset();
    }

    /// One frame's ratings; returns (in contact, slipping).
    pub fn update(&mut self, r: Ratings, touch_threshold: f32, slip_threshold: f32) -> (bool, bool) {
        let (in_contact, _) = self.contact.feed(CONTACT, r.touch, touch_threshold);
        self.sure = false;
        if !in_contact {
            self.slip.reset();
            return (false, false);
        }
        self.sure = r.slip_sure && r.slip >= slip_threshold && r.touch >= touch_threshold;
        let (slipping, _) = if self.sure { self.slip.turn_on() } else { self.slip.feed(SLIP, r.slip, slip_threshold) };
        (true, slipping)
    }

    /// One frame's ratings as a [`Percept`](super::Percept).
    pub fn decide(&mut self, r: Ratings, touch_threshold: f32, slip_threshold: f32) -> super::Percept {
        let (in_contact, slipping) = self.update(r, touch_threshold, slip_threshold);
        super::Percept { touch: r.touch, slip: r.slip, in_contact, slipping, sure: self.sure }
    }
}

/// Slip events as the controller counts them: each episode of the slip decision counts once — at
/// its onset while slip is watched, or, for one already going on when watching begins (it began
/// while the grip settled), at that moment.
#[derive(Clone, Debug, Default)]
pub struct SlipEvents {
    /// The episode going on has been counted.
    counted: bool,
}

impl SlipEvents {
    pub fn reset(&mut self) {
        self.counted = false;
    }

    /// One step of the slip decision; true when a slip event counts here. Feeding the same
    /// decision again (ticks between frames) counts nothing more.
    pub fn update(&mut self, slipping: bool, watching: bool) -> bool {
        let counts = slipping && watching && !self.counted;
        self.counted = slipping && (self.counted || counts);
        counts
    }
}

#[derive(Clone, Debug)]
pub struct Hysteresis {
    on_frames: u32,
    off_frames: u32,
    active: bool,
    run: u32,
}

impl Hysteresis {
    pub fn new(on_frames: u32, off_frames: u32) -> Hysteresis {
        Hysteresis { on_frames, off_frames, active: false, run: 0 }
    }

    pub fn of(rule: GateRule) -> Hysteresis {
        Hysteresis::new(rule.on_frames, rule.off_frames)
    }

    pub fn reset(&mut self) {
        self.active = false;
        self.run = 0;
    }

    /// Feeds one probability against `threshold` under `rule`; returns (active, turned_on_now).
    fn feed(&mut self, rule: GateRule, p: f32, threshold: f32) -> (bool, bool) {
        self.update(p >= threshold, p < rule.off_ratio * threshold)
    }

    /// Turns on now, whatever the run so far; returns (active, turned_on_now).
    fn turn_on(&mut self) -> (bool, bool) {
        let was = self.active;
        self.active = true;
        self.run = 0;
        (true, !was)
    }

    /// Feeds one frame's comparison results; returns (active, turned_on_now).
    pub fn update(&mut self, above_on: bool, below_off: bool) -> (bool, bool) {
        let towards_change = if self.active { below_off } else { above_on };
        self.run = if towards_change { self.run + 1 } else { 0 };
        let needed = if self.active { self.off_frames } else { self.on_frames };
        if self.run >= needed {
            self.active = !self.active;
            self.run = 0;
            return (self.active, self.active);
        }
        (self.active, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_slip_episode_counts_once_at_its_onset_or_when_watching_begins() {
        let mut e = SlipEvents::default();
        assert!(!e.update(true, false), "not watched: the grip is settling");
        assert!(e.update(true, true), "already going on when watching begins: counts then");
        assert!(!e.update(true, true), "one episode, however long");
        assert!(!e.update(false, true));
        assert!(e.update(true, true), "a new onset");
        let mut e = SlipEvents::default();
        assert!(!e.update(true, false));
        assert!(!e.update(false, false), "began and ended while settling: never counted");
        assert!(!e.update(false, true));
    }

    /// A frame's ratings, the slip detector not sure of it.
    fn plain(touch: f32, slip: f32) -> Ratings {
        Ratings { touch, slip, slip_sure: false }
    }

    /// A frame's ratings, the slip detector sure of it.
    fn sure(touch: f32, slip: f32) -> Ratings {
        Ratings { touch, slip, slip_sure: true }
    }

    #[test]
    fn slip_is_only_decided_in_contact() {
        let mut g = Gates::default();
        assert_eq!(g.update(plain(0.9, 0.9), 0.5, 0.5), (false, false));
        assert_eq!(g.update(plain(0.9, 0.9), 0.5, 0.5), (true, false), "contact after two frames; slip's first");
        assert_eq!(g.update(plain(0.9, 0.9), 0.5, 0.5), (true, true));
        assert_eq!(g.update(plain(0.36, 0.9), 0.5, 0.5), (true, true), "0.36 is above the contact's off level 0.35");
        for _ in 0..2 {
            assert_eq!(g.update(plain(0.1, 0.9), 0.5, 0.5), (true, true));
        }
        assert_eq!(g.update(plain(0.1, 0.9), 0.5, 0.5), (false, false), "out of contact: slip starts over");
        g.update(plain(0.9, 0.9), 0.5, 0.5);
        assert_eq!(g.update(plain(0.9, 0.9), 0.5, 0.5), (true, false), "two frames again before slip");
    }

    #[test]
    fn a_sure_frame_turns_slip_on_at_once() {
        let mut g = Gates::default();
        for _ in 0..2 {
            g.update(plain(0.9, 0.0), 0.5, 0.5);
        }
        assert_eq!(g.update(plain(0.9, 0.9), 0.5, 0.5), (true, false), "not sure: two frames");
        assert_eq!(g.update(plain(0.9, 0.2), 0.5, 0.5), (true, false));
        assert_eq!(g.update(sure(0.9, 0.6), 0.5, 0.5), (true, true), "sure: one frame");
        assert!(g.decide(sure(0.9, 0.6), 0.5, 0.5).sure);
        for _ in 0..3 {
            g.update(sure(0.9, 0.1), 0.5, 0.5);
        }
        assert_eq!(g.update(plain(0.9, 0.1), 0.5, 0.5), (true, false), "three quiet frames end it as before");
        let below = g.decide(sure(0.9, 0.45), 0.5, 0.5);
        assert!(!below.slipping && !below.sure, "sure of a slip under the threshold: nothing");
        assert_eq!(g.update(sure(0.9, 0.96), 0.5, 0.98), (true, false), "a threshold over the rating rules");
        let mut g = Gates::default();
        for _ in 0..2 {
            g.update(plain(0.9, 0.0), 0.5, 0.5);
        }
        let letting_go = g.decide(sure(0.4, 0.99), 0.5, 0.5);
        assert!(letting_go.in_contact, "0.4 is above the contact's off level 0.35");
        assert!(!letting_go.sure && !letting_go.slipping, "sure of a slip on a frame that shows no touch: not at once");
        assert_eq!(g.update(sure(0.4, 0.99), 0.5, 0.5), (true, true), "a second such frame turns slip on");
        let mut out = Gates::default();
        assert_eq!(out.update(sure(0.9, 0.99), 0.5, 0.5), (false, false), "not in contact yet: no slip");
        assert!(!out.decide(sure(0.1, 0.99), 0.5, 0.5).sure);
    }

    /// `models/slip_gate.json` is what the Python training reads: it must say what this file does.
    #[test]
    fn the_constants_file_of_the_training_says_the_same() {
        let text = include_str!("../../models/slip_gate.json");
        let v: serde_json::Value = serde_json::from_str(text).unwrap();
        for (name, rule) in [("contact", CONTACT), ("slip", SLIP)] {
            let g = &v[name];
            assert_eq!(g["on_frames"].as_u64(), Some(rule.on_frames as u64), "{name}");
            assert_eq!(g["off_frames"].as_u64(), Some(rule.off_frames as u64), "{name}");
            assert_eq!(g["off_ratio"].as_f64().map(|r| r as f32), Some(rule.off_ratio), "{name}");
        }
        let d = &v["difftouch"];
        assert_eq!(d["centre"].as_f64().map(|c| c as f32), Some(crate::perception::baseline::DIFF_TOUCH_CENTRE));
        assert_eq!(d["width"].as_f64().map(|w| w as f32), Some(crate::perception::baseline::DIFF_TOUCH_WIDTH));
        let sure = v["gru_sure"].as_f64().map(|s| s as f32);
        assert_eq!(sure, Some(crate::perception::model::GRU_SURE), "the GRU's sure level");
        let nearly = v["gru_nearly_sure"].as_f64().map(|s| s as f32);
        assert_eq!(nearly, Some(crate::perception::model::GRU_NEARLY_SURE), "the GRU's level with motion");
        let px = &v["slip_motion_px"];
        assert_eq!(px["markers"].as_f64().map(|p| p as f32), Some(crate::perception::baseline::MARKER_SLIP_PX));
        assert_eq!(px["imprint"].as_f64().map(|p| p as f32), Some(crate::perception::baseline::IMPRINT_SLIP_PX));
        let settle = crate::control::Config::default().settle_ms;
        assert_eq!(v["settle_ms"].as_u64(), Some(settle as u64), "the controller's default settle time");
    }

    #[test]
    fn single_spike_does_not_fire() {
        let mut h = Hysteresis::new(2, 3);
        assert_eq!(h.update(true, false), (false, false));
        assert_eq!(h.update(false, true), (false, false));
        assert_eq!(h.update(true, false), (false, false));
        assert_eq!(h.update(true, false), (true, true));
        assert_eq!(h.update(true, false), (true, false));
    }

    #[test]
    fn turns_off_only_after_quiet_frames() {
        let mut h = Hysteresis::new(1, 3);
        assert_eq!(h.update(true, false), (true, true));
        assert_eq!(h.update(false, true), (true, false));
        assert_eq!(h.update(false, true), (true, false));
        assert_eq!(h.update(false, false), (true, false), "between thresholds keeps the state");
        assert_eq!(h.update(false, true), (true, false));
        assert_eq!(h.update(false, true), (true, false));
        assert_eq!(h.update(false, true), (false, false));
    }
}
