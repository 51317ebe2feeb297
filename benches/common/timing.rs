//! Timing helpers shared by the benchmarks.

use std::time::Instant;

/// The median wall time of `n` runs of `f`, milliseconds.
pub fn median_ms(n: usize, mut f: impl FnMut()) -> f64 {
    let mut ms: Vec<f64> = (0..n)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    ms[n / 2]
}
