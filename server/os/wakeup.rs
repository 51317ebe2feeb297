//! Waking the control thread on time when both cores are busy.
//!
//! A tick that falls due while a model, a decode and the viewers' sends fill the cores waits
//! for one of them to use up its time slice before the kernel runs it. Linux's EEVDF scheduler
//! (6.12 and later) lets a normal thread ask for a shorter slice (`sched_setattr` with
//! `sched_runtime`), and a waking thread whose slice is shorter than the running one's takes
//! the core at once. That costs the thread nothing of its share of the CPU and needs no
//! privilege and no real-time policy (which would let a runaway control thread starve the
//! service's own web server and watchdog). Kernels before 6.12 accept the request and ignore
//! it, which [`request_short_slice`] reports. See docs/architecture.md, "The control and
//! button threads ask for a short time slice".

use std::time::Duration;

/// The slice the control thread asks for: the least the kernel grants (0.1 ms), longer than a
/// tick's own work between two waits on the servo or the ratings.
pub const CONTROL_SLICE: Duration = Duration::from_micros(100);

/// What came of asking for a slice.
#[derive(Debug, PartialEq, Eq)]
pub enum Slice {
    /// The kernel keeps the slice (as it reads back).
    Granted(Duration),
    /// The kernel took the request but keeps no slice per thread (before Linux 6.12).
    Ignored,
}

/// Asks the kernel for `slice` on the calling thread, keeping its policy (normal) and nice.
#[cfg(target_os = "linux")]
pub fn request_short_slice(slice: Duration) -> std::io::Result<Slice> {
    // `struct sched_attr` of sched_setattr(2), version 1 (56 bytes).
    #[repr(C)]
    #[derive(Default)]
    struct SchedAttr {
        size: u32,
        policy: u32,
        flags: u64,
        nice: i32,
        priority: u32,
        runtime: u64,
        deadline: u64,
        period: u64,
        util_min: u32,
        util_max: u32,
    }
    let size = std::mem::size_of::<SchedAttr>() as u32;
    let read = || {
        let mut attr = SchedAttr::default();
        // SAFETY: the kernel writes at most `size` bytes into `attr`, which is that large.
        if unsafe { libc::syscall(libc::SYS_sched_getattr, 0, &mut attr as *mut SchedAttr, size, 0) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(attr)
    };
    let now = read()?;
    if now.policy != libc::SCHED_OTHER as u32 {
        return Err(std::io::Error::other(format!(
            "the thread runs under scheduling policy {}, not the normal one: its slice is left as it is",
            now.policy
        )));
    }
    let wanted =
        SchedAttr { size, policy: now.policy, nice: now.nice, runtime: slice.as_nanos() as u64, ..Default::default() };
    // SAFETY: `wanted` is a complete sched_attr of the size it states; the kernel only reads it.
    if unsafe { libc::syscall(libc::SYS_sched_setattr, 0, &wanted as *const SchedAttr, 0) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    let kept = read()?.runtime;
    Ok(if kept == 0 { Slice::Ignored } else { Slice::Granted(Duration::from_nanos(kept)) })
}

#[cfg(not(target_os = "linux"))]
pub fn request_short_slice(_slice: Duration) -> std::io::Result<Slice> {
    Ok(Slice::Ignored)
}

/// Asks for [`CONTROL_SLICE`] on the calling thread and says in the log what came of it.
pub fn shorten_slice(thread: &str) {
    match request_short_slice(CONTROL_SLICE) {
        Ok(Slice::Granted(s)) => tracing::info!("{thread} thread runs with a {} µs time slice", s.as_micros()),
        Ok(Slice::Ignored) => tracing::info!(
            "{thread} thread: this kernel keeps no time slice per thread (Linux 6.12 or later does); \
             its wake-ups may wait for other threads' slices when the cores are busy"
        ),
        Err(e) => tracing::warn!("{thread} thread: could not ask for a short time slice ({e}); it runs as it was"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Linux 6.12 or later, where the kernel keeps a slice per thread.
    fn kernel_keeps_slices() -> bool {
        let release = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
        let mut parts = release.split(|c: char| !c.is_ascii_digit()).filter_map(|p| p.parse::<u32>().ok());
        (parts.next().unwrap_or(0), parts.next().unwrap_or(0)) >= (6, 12)
    }

    #[test]
    fn a_short_slice_is_granted_where_the_kernel_keeps_slices() {
        std::thread::spawn(|| {
            let got = request_short_slice(CONTROL_SLICE).expect("a normal thread may ask for a slice");
            if kernel_keeps_slices() {
                assert_eq!(got, Slice::Granted(CONTROL_SLICE));
            } else {
                assert_eq!(got, Slice::Ignored);
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_slice_below_the_kernels_least_is_raised_to_it() {
        std::thread::spawn(|| {
            if let Slice::Granted(s) = request_short_slice(Duration::from_micros(1)).unwrap() {
                assert_eq!(s, Duration::from_micros(100));
            }
        })
        .join()
        .unwrap();
    }
}
