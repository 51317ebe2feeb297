//! The force policy: on slip, raise the goal current by a step, never above the cap, and not
//! more often than the refractory interval allows (the grip needs that long to act). How big the
//! step is, and whether the grip eases off again, is the therapist's choice of [`StepRule`].

pub use crate::domain::settings::StepRule;
use crate::domain::settings::{GraspSettings, SCALED_MAX, SCALED_MIN};
use crate::units::Milliamps;

use std::time::{Duration, Instant};

/// Relaxation: how long without slip before it starts, its pace, and where it stops.
pub const RELAX_AFTER: Duration = Duration::from_millis(1000);
pub const RELAX_EVERY: Duration = Duration::from_millis(200);
pub const RELAX_STEP: Milliamps = Milliamps(10);
pub const RELAX_MARGIN: f32 = 1.25;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForcePolicy {
    pub step: Milliamps,
    pub cap: Milliamps,
    pub refractory: Duration,
    pub rule: StepRule,
    /// The slip threshold, which the scaled step measures certainty from.
    pub threshold: f32,
}

impl ForcePolicy {
    pub fn from_settings(s: &GraspSettings) -> ForcePolicy {
        ForcePolicy {
            step: s.force_step_ma,
            cap: s.max_current_ma,
            refractory: Duration::from_millis(s.refractory_ms as u64),
            rule: s.force_policy,
            threshold: s.slip_threshold,
        }
    }

    /// Whether the refractory interval since `last_raise` is over at `now`.
    pub fn ready(&self, last_raise: Option<Instant>, now: Instant) -> bool {
        last_raise.is_none_or(|t| now.saturating_duration_since(t) >= self.refractory)
    }

    /// The step for a slip the detector rates `slip` (a probability over the threshold).
    pub fn step_for(&self, slip: f32) -> Milliamps {
        match self.rule {
            StepRule::Fixed | StepRule::Relax => self.step,
            StepRule::Scaled => {
                let sure = ((slip - self.threshold) / (1.0 - self.threshold).max(1e-3)).clamp(0.0, 1.0);
                let factor = SCALED_MIN + (SCALED_MAX - SCALED_MIN) * sure;
                Milliamps((self.step.0 as f32 * factor).round().max(1.0) as i32)
            }
        }
    }

    /// The raised current for a slip rated `slip` at `now`, or `None` when it must not (or
    /// cannot) rise.
    pub fn on_slip(
        &self,
        current: Milliamps,
        slip: f32,
        last_raise: Option<Instant>,
        now: Instant,
    ) -> Option<Milliamps> {
        if !self.ready(last_raise, now) {
            return None;
        }
        let next = current.step_towards_cap(self.step_for(slip), self.cap);
        (next > current).then_some(next)
    }

    /// The eased-off current, where the rule relaxes: `quiet` is how long no slip has been
    /// seen, `since_last` since the last change, `slipped_at` the grip of the last slip.
    pub fn relaxed(
        &self,
        current: Milliamps,
        quiet: Duration,
        since_last: Duration,
        slipped_at: Option<Milliamps>,
    ) -> Option<Milliamps> {
        if self.rule != StepRule::Relax || quiet < RELAX_AFTER || since_last < RELAX_EVERY {
            return None;
        }
        let floor = Milliamps((slipped_at?.0 as f32 * RELAX_MARGIN).round() as i32);
        let next = Milliamps((current.0 - RELAX_STEP.0).max(floor.0));
        (next < current).then_some(next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn policy() -> ForcePolicy {
        ForcePolicy {
            step: Milliamps(100),
            cap: Milliamps(450),
            refractory: Duration::from_millis(150),
            rule: StepRule::Fixed,
            threshold: 0.5,
        }
    }

    #[test]
    fn steps_until_the_cap_then_stops() {
        let p = policy();
        let t0 = Instant::now();
        let mut i = Milliamps(200);
        let mut seen = vec![];
        for k in 0..6 {
            if let Some(n) = p.on_slip(
                i,
                1.0,
                (k > 0).then(|| t0 + Duration::from_millis(150 * (k - 1))),
                t0 + Duration::from_millis(150 * k),
            ) {
                i = n;
                seen.push(i.0);
            }
        }
        assert_eq!(seen, vec![300, 400, 450]);
    }

    #[test]
    fn refractory_interval_blocks_a_second_raise() {
        let p = policy();
        let t0 = Instant::now();
        assert_eq!(p.on_slip(Milliamps(200), 1.0, Some(t0), t0 + Duration::from_millis(149)), None);
        assert_eq!(p.on_slip(Milliamps(200), 1.0, Some(t0), t0 + Duration::from_millis(150)), Some(Milliamps(300)));
    }

    #[test]
    fn the_scaled_step_grows_with_the_detectors_certainty() {
        let p = ForcePolicy { rule: StepRule::Scaled, cap: Milliamps(3000), ..policy() };
        assert_eq!(p.step_for(0.5), Milliamps(50), "just over the threshold: half a step");
        assert_eq!(p.step_for(0.75), Milliamps(125));
        assert_eq!(p.step_for(1.0), Milliamps(200), "certain: two steps");
        assert_eq!(policy().step_for(0.5), Milliamps(100), "the fixed rule ignores certainty");
    }

    #[test]
    fn relaxing_eases_off_slowly_to_a_margin_over_the_last_slip() {
        let p = ForcePolicy { rule: StepRule::Relax, ..policy() };
        let (s, ms) = (Duration::from_secs(2), Duration::from_millis);
        assert_eq!(p.relaxed(Milliamps(800), s, ms(200), Some(Milliamps(500))), Some(Milliamps(790)));
        assert_eq!(p.relaxed(Milliamps(630), s, ms(200), Some(Milliamps(500))), Some(Milliamps(625)), "floor 1.25×");
        assert_eq!(p.relaxed(Milliamps(625), s, ms(200), Some(Milliamps(500))), None, "at the floor");
        assert_eq!(p.relaxed(Milliamps(800), ms(900), ms(200), Some(Milliamps(500))), None, "too soon after a slip");
        assert_eq!(p.relaxed(Milliamps(800), s, ms(100), Some(Milliamps(500))), None, "not faster than its pace");
        assert_eq!(p.relaxed(Milliamps(800), s, ms(200), None), None, "no slip, no limit known: no easing");
        assert_eq!(policy().relaxed(Milliamps(800), s, ms(200), Some(Milliamps(500))), None, "fixed never eases");
    }

    proptest! {
        #[test]
        fn never_exceeds_the_cap(start in 0i32..3000, step in 1i32..2000, cap in 1i32..3000, rule in 0u8..3, slip in 0.0f32..1.0, gaps in proptest::collection::vec(0u64..400, 1..200)) {
            let rule = [StepRule::Fixed, StepRule::Scaled, StepRule::Relax][rule as usize];
            let p = ForcePolicy { step: Milliamps(step), cap: Milliamps(cap), refractory: Duration::from_millis(100), rule, threshold: 0.5 };
            let t0 = Instant::now();
            let mut now = t0;
            let mut current = Milliamps(start.min(cap));
            let mut last = None;
            for g in gaps {
                now += Duration::from_millis(g);
                if let Some(n) = p.on_slip(current, slip, last, now) {
                    prop_assert!(n > current);
                    current = n;
                    last = Some(now);
                }
                prop_assert!(current.0 <= cap);
            }
        }
    }
}
