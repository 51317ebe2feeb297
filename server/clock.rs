//! Time for the control loop and the simulator: the wall clock in service, or a virtual clock
//! that the closed-loop evaluation (`crate::closed_loop`) runs faster than real time.
//!
//! The virtual clock runs at the wall clock's speed while something works and skips ahead where
//! the loop would wait (for the next tick, the next frame, a servo answer on the wire). So the
//! control tick, the detectors and the driver cost what they really cost, and only idle time is
//! left out.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The clock the control thread reads and waits on.
#[derive(Clone, Debug, Default)]
pub enum Clock {
    #[default]
    Wall,
    Virtual(VirtualClock),
}

impl Clock {
    pub fn now(&self) -> Instant {
        match self {
            Clock::Wall => Instant::now(),
            Clock::Virtual(v) => v.now(),
        }
    }

    /// Waits until `t` (not at all if it has passed).
    pub fn sleep_until(&self, t: Instant) {
        match self {
            Clock::Wall => crate::sensor::sleep_until(t),
            Clock::Virtual(v) => v.sleep_until(t),
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Base {
    /// The virtual time at `wall`.
    at: Instant,
    wall: Instant,
    /// Whether work takes its wall time; if not, only waits pass time and a run repeats exactly.
    counts_work: bool,
}

/// Virtual time, shared by everything of one closed-loop run. It never runs behind the wall clock
/// it started from, so `Instant`s of both compare sensibly.
#[derive(Clone, Debug)]
pub struct VirtualClock(Arc<Mutex<Base>>);

impl Default for VirtualClock {
    fn default() -> Self {
        let now = Instant::now();
        VirtualClock(Arc::new(Mutex::new(Base { at: now, wall: now, counts_work: true })))
    }
}

impl VirtualClock {
    fn base(&self) -> std::sync::MutexGuard<'_, Base> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A clock on which work takes no time at all: only waits pass it, so a run on it repeats
    /// exactly, though it leaves out what the detectors and the driver cost.
    pub fn pure() -> VirtualClock {
        let c = VirtualClock::default();
        c.base().counts_work = false;
        c
    }

    /// Whether work takes its wall time on this clock.
    pub fn counts_work(&self) -> bool {
        self.base().counts_work
    }

    pub fn now(&self) -> Instant {
        let b = *self.base();
        if b.counts_work {
            b.at + b.wall.elapsed()
        } else {
            b.at
        }
    }

    fn set(&self, t: Instant) {
        let mut b = self.base();
        (b.at, b.wall) = (t, Instant::now());
    }

    /// Skips ahead to `t` at once: waiting costs no wall time.
    pub fn sleep_until(&self, t: Instant) {
        if t > self.now() {
            self.set(t);
        }
    }

    /// Lets `d` pass at once (the wire time of a simulated transfer).
    pub fn pass(&self, d: Duration) {
        let t = self.now() + d;
        self.set(t);
    }

    /// Runs `f` without counting its wall time: the simulator's own work (rendering a frame the
    /// camera would have exposed) is not the controller's.
    pub fn excluding<T>(&self, f: impl FnOnce() -> T) -> T {
        let t = self.now();
        let r = f();
        self.set(t);
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waits_skip_ahead_and_work_is_counted() {
        let c = VirtualClock::default();
        let t0 = c.now();
        c.sleep_until(t0 + Duration::from_secs(3600));
        let t1 = c.now();
        assert!(t1 - t0 >= Duration::from_secs(3600), "an hour passed at once");
        std::thread::sleep(Duration::from_millis(5));
        assert!(c.now() - t1 >= Duration::from_millis(5), "work takes its wall time");
        c.sleep_until(t0);
        assert!(c.now() >= t1, "never backwards");
        let before = c.now();
        c.excluding(|| std::thread::sleep(Duration::from_millis(5)));
        assert!(c.now() - before < Duration::from_millis(5), "excluded work costs nothing");
        c.pass(Duration::from_millis(250));
        assert!(c.now() - before >= Duration::from_millis(250));
    }

    #[test]
    fn on_a_pure_clock_only_waits_pass_time() {
        let c = VirtualClock::pure();
        let t0 = c.now();
        std::thread::sleep(Duration::from_millis(2));
        assert_eq!(c.now(), t0);
        c.pass(Duration::from_millis(3));
        assert_eq!(c.now(), t0 + Duration::from_millis(3));
    }
}
