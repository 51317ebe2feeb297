//! Time for the control loop and the simulator: the wall clock in service, or a virtual clock
//! that the closed-loop evaluation (`crate::closed_loop`) runs faster than real time.
//!
//! The virtual clock advances by the CPU time of the thread that runs the loop while it works,
//! and skips ahead where the loop would wait (for the next tick, the next frame, a servo answer on
//! the wire). So the control tick, the detectors and the driver cost what they really cost, and
//! neither idle time nor the time the thread spent off its core (another thread's turn, a
//! virtual machine's host pausing it) is counted.

use crate::os::{cpu_time, this_thread_clock};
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
            Clock::Wall => crate::os::sleep_until(t),
            Clock::Virtual(v) => v.sleep_until(t),
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Base {
    /// The virtual time when the working thread had used `cpu`.
    at: Instant,
    cpu: Duration,
    /// The CPU-time clock of the thread that made this clock (the one that runs the loop).
    thread: libc::clockid_t,
    /// Whether work takes its time; if not, only waits pass time and a run repeats exactly.
    counts_work: bool,
}

/// Virtual time, shared by everything of one closed-loop run, counting the work of the thread
/// that made it (from any thread that reads it). It starts at the wall clock's now.
#[derive(Clone, Debug)]
pub struct VirtualClock(Arc<Mutex<Base>>);

impl Default for VirtualClock {
    fn default() -> Self {
        let thread = this_thread_clock();
        let cpu = cpu_time(thread).unwrap_or_default();
        VirtualClock(Arc::new(Mutex::new(Base { at: Instant::now(), cpu, thread, counts_work: true })))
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

    /// Whether work takes its time on this clock.
    pub fn counts_work(&self) -> bool {
        self.base().counts_work
    }

    pub fn now(&self) -> Instant {
        let b = *self.base();
        if b.counts_work {
            b.at + cpu_time(b.thread).map_or(Duration::ZERO, |c| c.saturating_sub(b.cpu))
        } else {
            b.at
        }
    }

    fn set(&self, t: Instant) {
        let mut b = self.base();
        b.at = t;
        if let Some(cpu) = cpu_time(b.thread) {
            b.cpu = cpu;
        }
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

    /// Works on the CPU for `d` of its own time.
    fn spin(d: Duration) {
        let start = cpu_time(this_thread_clock()).unwrap();
        while cpu_time(this_thread_clock()).unwrap() - start < d {
            std::hint::black_box(0u64);
        }
    }

    #[test]
    fn work_on_another_thread_is_not_counted_but_the_owners_is_from_anywhere() {
        let c = VirtualClock::default();
        let t0 = c.now();
        let other = c.clone();
        let seen = std::thread::spawn(move || {
            spin(Duration::from_millis(20));
            other.now()
        })
        .join()
        .unwrap();
        assert!(seen - t0 < Duration::from_millis(10), "another thread's work is not this clock's");
        spin(Duration::from_millis(10));
        let c2 = c.clone();
        let from_elsewhere = std::thread::spawn(move || c2.now()).join().unwrap();
        assert!(from_elsewhere - t0 >= Duration::from_millis(10), "the owner's work, read from another thread");
    }

    #[test]
    fn waits_skip_ahead_and_work_is_counted() {
        let c = VirtualClock::default();
        let t0 = c.now();
        c.sleep_until(t0 + Duration::from_secs(3600));
        let t1 = c.now();
        assert!(t1 - t0 >= Duration::from_secs(3600), "an hour passed at once");
        spin(Duration::from_millis(5));
        assert!(c.now() - t1 >= Duration::from_millis(5), "work takes its time");
        let t2 = c.now();
        std::thread::sleep(Duration::from_millis(20));
        assert!(c.now() - t2 < Duration::from_millis(5), "time off the core is not work");
        c.sleep_until(t0);
        assert!(c.now() >= t2, "never backwards");
        let before = c.now();
        c.excluding(|| spin(Duration::from_millis(5)));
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
