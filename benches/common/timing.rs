//! Timing helpers shared by the benchmarks.
// Each benchmark includes this file and uses what it needs of it.
#![allow(dead_code)]

use std::time::Instant;

/// The wall times of `n` runs of `f`, milliseconds, sorted.
pub fn times_ms(n: usize, mut f: impl FnMut()) -> Vec<f64> {
    let mut ms: Vec<f64> = (0..n)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    ms
}

/// The median wall time of `n` runs of `f`, milliseconds.
pub fn median_ms(n: usize, f: impl FnMut()) -> f64 {
    times_ms(n, f)[n / 2]
}
