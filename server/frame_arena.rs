//! The per-frame arena: a global allocator that serves a thread's allocations from a fixed
//! region while it rates a frame, and rewinds the region once every block has been freed, so
//! that rating a frame never calls the system allocator.
//!
//! Why: tract allocates every node's output on every run (hundreds to thousands of blocks a
//! frame for the learned detectors; the model card has the counts) and offers no way to hand it
//! buffers. The system allocator may take a
//! lock or make a system call at any of them. Inside [`frame`] they come from a bump pointer in
//! static memory instead: bounded time, no lock, no system call.
//!
//! The rules that keep a block from being reused while it is still in use:
//! - A region is rewound only when every block it served has been freed (`live == 0`). A block
//!   that outlives its frame (kept in a detector's state, say) keeps its region from rewinding;
//!   later frames then go on from the region's rest and then from the system allocator
//!   ([`Stats::overflowed`] counts those), never from a block still in use.
//! - One thread at a time holds a region (`busy`): the rating thread, an `eval` or a test
//!   thread. A thread that finds all [`REGIONS`] held, and every thread outside [`frame`], uses
//!   the system allocator.
//! - Any thread may free a block of a region: `live` is atomic.
//! - A block the system allocator served is never moved into a region (realloc stays with the
//!   allocator that served the block), so a long-lived buffer that grows during a frame (tract's
//!   scratch space) stays out of it. Buffers that a detector sizes on its first frame and keeps
//!   are made with [`reserve_lasting`], outside the region, for the same reason.
//!
//! Installed by the `sixthfinger` binary (`main.rs`), the benches and the library's unit tests;
//! without it [`frame`] just runs its closure.

use std::alloc::{GlobalAlloc, Layout};
use std::cell::{Cell, UnsafeCell};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Regions: one per thread rating frames at once (the rating thread, an `eval`, test threads).
pub const REGIONS: usize = 4;
/// Bytes of each region: room for the largest shipped detector's frame (see the model card's
/// allocations per frame), with margin.
pub const REGION_BYTES: usize = 8 << 20;

/// The global allocator: a region inside [`frame`], `A` everywhere else.
pub struct FrameArena<A> {
    system: A,
}

impl<A> FrameArena<A> {
    pub const fn new(system: A) -> FrameArena<A> {
        FrameArena { system }
    }
}

#[repr(align(64))]
struct Regions(UnsafeCell<[u8; REGIONS * REGION_BYTES]>);

// SAFETY: each byte is handed out once per rewind of its region, to one allocation; a region's
// bump offset is only moved by the thread that holds it.
unsafe impl Sync for Regions {}

static MEMORY: Regions = Regions(UnsafeCell::new([0; REGIONS * REGION_BYTES]));

/// One region's bookkeeping.
struct Region {
    /// Offset of the first free byte.
    next: AtomicUsize,
    /// Blocks not yet freed.
    live: AtomicUsize,
    /// A thread is inside [`frame`] with this region.
    busy: AtomicBool,
}

#[allow(clippy::declare_interior_mutable_const)] // a template for the array below, copied per element
const REGION: Region = Region { next: AtomicUsize::new(0), live: AtomicUsize::new(0), busy: AtomicBool::new(false) };
static REGION_STATE: [Region; REGIONS] = [REGION; REGIONS];
static SERVED: AtomicUsize = AtomicUsize::new(0);
static OVERFLOWED: AtomicUsize = AtomicUsize::new(0);
static HIGH_WATER: AtomicUsize = AtomicUsize::new(0);
static MISSED_FRAMES: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// The region this thread holds, plus one (0: none).
    static HELD: Cell<usize> = const { Cell::new(0) };
}

fn base(region: usize) -> usize {
    MEMORY.0.get() as usize + region * REGION_BYTES
}

/// The region `ptr` lies in, if any.
fn region_of(ptr: *mut u8) -> Option<usize> {
    let offset = (ptr as usize).checked_sub(base(0))?;
    (offset < REGIONS * REGION_BYTES).then_some(offset / REGION_BYTES)
}

/// The region this thread holds.
fn held() -> Option<usize> {
    // `try_with`: a thread's last deallocations may come after its locals are gone.
    HELD.try_with(Cell::get).unwrap_or(0).checked_sub(1)
}

/// A block of `region` for `layout`, or None when it does not fit (only by its holder).
fn bump(region: usize, layout: Layout) -> Option<*mut u8> {
    let r = &REGION_STATE[region];
    let next = r.next.load(Ordering::Relaxed);
    let start = (base(region) + next).next_multiple_of(layout.align()) - base(region);
    let end = start.checked_add(layout.size()).filter(|&end| end <= REGION_BYTES);
    let Some(end) = end else {
        OVERFLOWED.fetch_add(1, Ordering::Relaxed);
        return None;
    };
    r.next.store(end, Ordering::Relaxed);
    r.live.fetch_add(1, Ordering::Relaxed);
    HIGH_WATER.fetch_max(end, Ordering::Relaxed);
    SERVED.fetch_add(1, Ordering::Relaxed);
    Some((base(region) + start) as *mut u8)
}

// SAFETY: every pointer returned is either the system allocator's or an unused, aligned block
// of a region (see the module's rules); each is freed by the allocator that served it.
unsafe impl<A: GlobalAlloc> GlobalAlloc for FrameArena<A> {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if let Some(p) = held().and_then(|r| bump(r, layout)) {
            return p;
        }
        unsafe { self.system.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if let Some(p) = held().and_then(|r| bump(r, layout)) {
            // The region's bytes are reused from earlier frames.
            unsafe { p.write_bytes(0, layout.size()) };
            return p;
        }
        unsafe { self.system.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        match region_of(ptr) {
            Some(r) => _ = REGION_STATE[r].live.fetch_sub(1, Ordering::Release),
            None => unsafe { self.system.dealloc(ptr, layout) },
        }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let Some(region) = region_of(ptr) else {
            return unsafe { self.system.realloc(ptr, layout, new_size) };
        };
        // The holder's newest block grows or shrinks in place when the region has room.
        let r = &REGION_STATE[region];
        let offset = ptr as usize - base(region);
        let newest = offset + layout.size() == r.next.load(Ordering::Relaxed);
        if held() == Some(region) && newest && offset + new_size <= REGION_BYTES {
            r.next.store(offset + new_size, Ordering::Relaxed);
            HIGH_WATER.fetch_max(offset + new_size, Ordering::Relaxed);
            return ptr;
        }
        // SAFETY: realloc's contract gives `new_size` with `layout`'s (valid) alignment.
        let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
        let new = unsafe { self.alloc(new_layout) };
        if !new.is_null() {
            unsafe { std::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size)) };
            r.live.fetch_sub(1, Ordering::Release);
        }
        new
    }
}

/// Runs `f` with this thread's allocations served by a free region (when the arena is the
/// global allocator and a region is free). The region is rewound, on the way in and out, when
/// all its blocks are free.
/// Nested calls run inside the outer one.
pub fn frame<R>(f: impl FnOnce() -> R) -> R {
    if held().is_some() {
        return f();
    }
    let free = |r: &Region| r.busy.compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed).is_ok();
    let Some(region) = REGION_STATE.iter().position(free) else {
        MISSED_FRAMES.fetch_add(1, Ordering::Relaxed);
        return f();
    };
    /// Gives the region back on the way out, a panic included.
    struct Leave {
        region: usize,
        overflowed: usize,
    }
    impl Drop for Leave {
        fn drop(&mut self) {
            HELD.with(|h| h.set(0));
            if OVERFLOWED.load(Ordering::Relaxed) != self.overflowed {
                MISSED_FRAMES.fetch_add(1, Ordering::Relaxed);
            }
            let r = &REGION_STATE[self.region];
            if r.live.load(Ordering::Acquire) == 0 {
                r.next.store(0, Ordering::Relaxed);
            }
            r.busy.store(false, Ordering::Release);
        }
    }
    // Blocks freed since the last frame left it may have emptied the region.
    let r = &REGION_STATE[region];
    if r.live.load(Ordering::Acquire) == 0 {
        r.next.store(0, Ordering::Relaxed);
    }
    HELD.with(|h| h.set(region + 1));
    let _leave = Leave { region, overflowed: OVERFLOWED.load(Ordering::Relaxed) };
    f()
}

/// Runs `f` with the system allocator, also inside [`frame`]: for what outlives the frame (a
/// detector's frame-sized buffers, sized on its first frame), which would otherwise keep the
/// region from rewinding.
pub fn outside_frame<R>(f: impl FnOnce() -> R) -> R {
    /// Holds the region again on the way out.
    struct Back(usize);
    impl Drop for Back {
        fn drop(&mut self) {
            HELD.with(|h| h.set(self.0));
        }
    }
    let _back = Back(HELD.with(|h| h.replace(0)));
    f()
}

/// Makes room for `len` items in `v`, a buffer that lives across frames, with the system
/// allocator (see [`outside_frame`]); once it has the room, this costs nothing.
pub fn reserve_lasting<T>(v: &mut Vec<T>, len: usize) {
    if v.capacity() < len {
        outside_frame(|| v.reserve_exact(len - v.len()));
    }
}

/// Whether this thread holds a region now: inside [`frame`], with a region free. (Its
/// allocations come from it if the binary installed [`FrameArena`] as its global allocator.)
pub fn holds_region() -> bool {
    held().is_some()
}

/// What the regions have done since the process started.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stats {
    /// Blocks served from the region.
    pub served: usize,
    /// Blocks asked for inside [`frame`] that did not fit and came from the system allocator.
    pub overflowed: usize,
    /// Calls of [`frame`] that used the system allocator: no region was free, or it filled up.
    pub missed_frames: usize,
    /// Blocks of all regions not yet freed (0 between frames when nothing outlives its frame).
    pub live: usize,
    /// The most bytes of one region in use at once.
    pub high_water: usize,
}

pub fn stats() -> Stats {
    Stats {
        served: SERVED.load(Ordering::Relaxed),
        overflowed: OVERFLOWED.load(Ordering::Relaxed),
        missed_frames: MISSED_FRAMES.load(Ordering::Relaxed),
        live: REGION_STATE.iter().map(|r| r.live.load(Ordering::Relaxed)).sum(),
        high_water: HIGH_WATER.load(Ordering::Relaxed),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alloc_count::allocations;

    /// The tests that keep blocks past their frame run one at a time, so that each finds the
    /// regions rewound (frames elsewhere in the tests leave nothing behind).
    static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

    fn offset_in_region(p: *const u8) -> usize {
        (p as usize - base(0)) % REGION_BYTES
    }

    #[test]
    fn blocks_of_a_frame_come_from_a_region_that_rewinds_after_it() {
        let _one = ONE_AT_A_TIME.lock().unwrap();
        for _ in 0..3 {
            let ((first, held), system) = allocations(|| {
                frame(|| {
                    let v = vec![7u32; 1000];
                    let w = vec![8u32; 1000];
                    (v.as_ptr(), holds_region() && region_of(w.as_ptr() as *mut u8).is_some())
                })
            });
            assert!(held, "a region should be free and serve both vectors");
            assert_eq!(system, 0, "a vector came from the system allocator");
            assert_eq!(offset_in_region(first.cast()), 0, "the region was not rewound after the last frame");
        }
    }

    #[test]
    fn a_block_that_outlives_its_frame_is_never_handed_out_again() {
        let _one = ONE_AT_A_TIME.lock().unwrap();
        let kept = frame(|| {
            assert!(holds_region());
            vec![0xA5u8; 4096]
        });
        let region = region_of(kept.as_ptr() as *mut u8).expect("kept comes from a region");
        assert!(REGION_STATE[region].live.load(Ordering::Relaxed) >= 1);
        for _ in 0..50 {
            frame(|| {
                let v = vec![0x5Au8; 4096];
                assert_ne!(v.as_ptr(), kept.as_ptr());
            });
        }
        assert!(kept.iter().all(|&b| b == 0xA5), "a later frame wrote over a live block");
        drop(kept);
        assert_eq!(REGION_STATE[region].live.load(Ordering::Relaxed), 0);
        frame(|| assert_eq!(offset_in_region(Box::new(1u8).as_ref()), 0, "not rewound once all was freed"));
    }

    #[test]
    fn zeroed_blocks_are_zero_though_the_region_held_other_bytes() {
        for _ in 0..3 {
            frame(|| {
                drop(vec![0xFFu8; 1 << 16]);
                let z = vec![0u8; 1 << 16]; // alloc_zeroed
                assert!(z.iter().all(|&b| b == 0));
            });
        }
    }

    #[test]
    fn a_vector_grows_in_place_or_moves_within_the_region_keeping_its_contents() {
        let (sum, system) = allocations(|| {
            frame(|| {
                let mut v = Vec::new();
                let other = Box::new(1u64); // so that v is not always the newest block
                for i in 0..10_000u64 {
                    v.push(i);
                }
                v.iter().sum::<u64>() + *other
            })
        });
        assert_eq!(sum, (0..10_000u64).sum::<u64>() + 1);
        assert_eq!(system, 0);
    }

    #[test]
    fn a_system_block_grown_inside_a_frame_stays_with_the_system_allocator() {
        let mut v: Vec<u8> = Vec::with_capacity(16);
        let (_, system) = allocations(|| frame(|| v.extend_from_slice(&[1; 4096])));
        assert_eq!(system, 1, "the growth should be one system realloc");
        assert!(region_of(v.as_mut_ptr()).is_none());
    }

    #[test]
    fn what_does_not_fit_comes_from_the_system_allocator() {
        let before = stats();
        let (len, system) = allocations(|| frame(|| vec![3u8; REGION_BYTES + 1].iter().filter(|&&b| b == 3).count()));
        assert_eq!(len, REGION_BYTES + 1);
        assert_eq!(system, 1);
        let after = stats();
        assert!(after.overflowed > before.overflowed);
        assert!(after.missed_frames > before.missed_frames, "the frame should count as one that allocated");
    }

    #[test]
    fn another_thread_may_free_a_block_of_a_region() {
        let _one = ONE_AT_A_TIME.lock().unwrap();
        let kept = frame(|| Box::new([9u8; 256]));
        let region = region_of(kept.as_ptr() as *mut u8).expect("from a region");
        let before = REGION_STATE[region].live.load(Ordering::Relaxed);
        std::thread::spawn(move || drop(kept)).join().unwrap();
        assert_eq!(REGION_STATE[region].live.load(Ordering::Relaxed), before - 1);
    }

    /// Eight threads (more than there are regions) rate "frames" at once: blocks of random sizes
    /// and alignments, some grown, some kept for a few frames, some handed to another thread to
    /// free. Every block must keep its own bytes until it is freed.
    #[test]
    fn blocks_keep_their_bytes_under_many_threads_keeping_growing_and_passing_them_on() {
        use std::sync::mpsc;
        const THREADS: usize = 8;
        let _one = ONE_AT_A_TIME.lock().unwrap();
        let before = stats();
        let (tx, rx) = mpsc::channel::<(u8, Vec<u8>)>();
        let checker = std::thread::spawn(move || {
            let mut n = 0;
            for (tag, v) in rx {
                assert!(v.iter().all(|&b| b == tag), "a passed block was overwritten");
                n += 1;
            }
            n
        });
        let workers: Vec<_> = (0..THREADS)
            .map(|t| {
                let tx = tx.clone();
                std::thread::spawn(move || {
                    let mut seed = 0x9E37_79B9_7F4A_7C15u64 ^ (t as u64 + 1);
                    let mut rand = move |n: u64| {
                        seed ^= seed << 13;
                        seed ^= seed >> 7;
                        seed ^= seed << 17;
                        seed % n
                    };
                    let mut kept: Vec<(u8, Vec<u8>)> = Vec::with_capacity(64);
                    for f in 0..300u32 {
                        frame(|| {
                            let mut here = Vec::new();
                            for k in 0..(1 + rand(40)) {
                                let tag = (t as u32 * 31 + f * 7 + k as u32) as u8;
                                let mut v = vec![tag; 1 + rand(5000) as usize];
                                if rand(4) == 0 {
                                    v.resize(v.len() + rand(20_000) as usize, tag);
                                    // grows
                                }
                                let aligned = Box::new(std::mem::MaybeUninit::<[u128; 8]>::uninit());
                                assert_eq!(aligned.as_ptr() as usize % std::mem::align_of::<u128>(), 0);
                                match rand(10) {
                                    0 => kept.push((tag, v)),
                                    1 => tx.send((tag, v)).unwrap(),
                                    _ => here.push((tag, v)),
                                }
                            }
                            for (tag, v) in &here {
                                assert!(v.iter().all(|b| b == tag), "a block was overwritten within its frame");
                            }
                        });
                        // Kept blocks are checked and some let go, outside the frames.
                        for (tag, v) in &kept {
                            assert!(v.iter().all(|b| b == tag), "a kept block was overwritten by a later frame");
                        }
                        if kept.len() > 8 {
                            kept.drain(..4);
                        }
                    }
                })
            })
            .collect();
        drop(tx);
        for w in workers {
            w.join().unwrap();
        }
        assert!(checker.join().unwrap() > 0);
        let after = stats();
        assert!(after.served - before.served > 10_000, "the regions served too little to test them");
        assert!(after.missed_frames > before.missed_frames, "eight threads should have found the four regions taken");
    }
}
