//! The force policy: on slip, raise the goal current by the therapist's step, never above the cap,
//! and not more often than the refractory interval allows (the grip needs that long to act).

use super::settings::GraspSettings;
use crate::units::Milliamps;
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForcePolicy {
    pub step: Milliamps,
    pub cap: Milliamps,
    pub refractory: Duration,
}

impl ForcePolicy {
    pub fn from_settings(s: &GraspSettings) -> ForcePolicy {
        ForcePolicy {
            step: s.force_step_ma,
            cap: s.max_current_ma,
            refractory: Duration::from_millis(s.refractory_ms as u64),
        }
    }

    /// Whether the refractory interval since `last_raise` is over at `now`.
    pub fn ready(&self, last_raise: Option<Instant>, now: Instant) -> bool {
        last_raise.is_none_or(|t| now.saturating_duration_since(t) >= self.refractory)
    }

    /// The raised current for a slip at `now`, or `None` when it must not (or cannot) rise.
    pub fn on_slip(&self, current: Milliamps, last_raise: Option<Instant>, now: Instant) -> Option<Milliamps> {
        if !self.ready(last_raise, now) {
            return None;
        }
        let next = current.step_towards_cap(self.step, self.cap);
        (next > current).then_some(next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn policy() -> ForcePolicy {
        ForcePolicy { step: Milliamps(100), cap: Milliamps(450), refractory: Duration::from_millis(150) }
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
        assert_eq!(p.on_slip(Milliamps(200), Some(t0), t0 + Duration::from_millis(149)), None);
        assert_eq!(p.on_slip(Milliamps(200), Some(t0), t0 + Duration::from_millis(150)), Some(Milliamps(300)));
    }

    proptest! {
        #[test]
        fn never_exceeds_the_cap(start in 0i32..3000, step in 1i32..2000, cap in 1i32..3000, gaps in proptest::collection::vec(0u64..400, 1..200)) {
            let p = ForcePolicy { step: Milliamps(step), cap: Milliamps(cap), refractory: Duration::from_millis(100) };
            let t0 = Instant::now();
            let mut now = t0;
            let mut current = Milliamps(start.min(cap));
            let mut last = None;
            for g in gaps {
                now += Duration::from_millis(g);
                if let Some(n) = p.on_slip(current, last, now) {
                    prop_assert!(n > current);
                    current = n;
                    last = Some(now);
                }
                prop_assert!(current.0 <= cap);
            }
        }
    }
}
