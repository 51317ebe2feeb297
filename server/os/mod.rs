//! What the service asks of the operating system beyond the standard library: sleeping until an
//! instant, a thread's CPU-time clock, and a short scheduler time slice for the threads that
//! must wake on time (`wakeup`). Everything else in the crate may import it; it imports nothing
//! of the crate.

use std::time::{Duration, Instant};

pub mod wakeup;

/// Sleeps until `deadline` (not at all if it has passed).
pub fn sleep_until(deadline: Instant) {
    let now = Instant::now();
    if deadline > now {
        std::thread::sleep(deadline - now);
    }
}

/// The CPU time `thread` has used so far; `None` once the thread is gone.
pub fn cpu_time(thread: libc::clockid_t) -> Option<Duration> {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid timespec to write to; a clock id of a thread that ended gives an
    // error, not undefined behaviour.
    if unsafe { libc::clock_gettime(thread, &mut ts) } != 0 {
        return None;
    }
    Some(Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32))
}

/// The CPU-time clock of the calling thread.
pub fn this_thread_clock() -> libc::clockid_t {
    let mut id: libc::clockid_t = libc::CLOCK_THREAD_CPUTIME_ID;
    // SAFETY: `pthread_self` is always valid for the calling thread and `id` is written to only.
    // On failure `id` keeps the calling thread's own clock, which is right for its reads.
    unsafe { libc::pthread_getcpuclockid(libc::pthread_self(), &mut id) };
    id
}
