//! Tick timing statistics over a sliding window, computed without allocating.

use serde::Serialize;
use std::time::Duration;

/// Number of ticks the statistics cover (10 s at 100 Hz).
const WINDOW: usize = 1000;

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TickStats {
    /// Time between the starts of consecutive ticks.
    pub period_ms_median: f64,
    pub period_ms_p99: f64,
    /// The longest period in the window: one tick held up (say, by a blocked call) shows here
    /// even where it is too rare to move the p99.
    pub period_ms_max: f64,
    /// Time a tick spends working (the rest of the period it sleeps).
    pub busy_ms_median: f64,
    pub busy_ms_p99: f64,
    /// Ticks that overran their period since start.
    pub overruns: u64,
    /// Ticks in the window.
    pub samples: usize,
}

pub struct TickRecorder {
    periods: Vec<f64>,
    busy: Vec<f64>,
    next: usize,
    scratch: Vec<f64>,
    pub overruns: u64,
}

impl Default for TickRecorder {
    fn default() -> Self {
        TickRecorder {
            periods: Vec::with_capacity(WINDOW),
            busy: Vec::with_capacity(WINDOW),
            next: 0,
            scratch: Vec::with_capacity(WINDOW),
            overruns: 0,
        }
    }
}

impl TickRecorder {
    pub fn record(&mut self, period: Duration, busy: Duration) {
        let (p, b) = (period.as_secs_f64() * 1e3, busy.as_secs_f64() * 1e3);
        if self.periods.len() < WINDOW {
            self.periods.push(p);
            self.busy.push(b);
        } else {
            self.periods[self.next] = p;
            self.busy[self.next] = b;
        }
        self.next = (self.next + 1) % WINDOW;
    }

    pub fn stats(&mut self) -> TickStats {
        let (pm, p99, pmax) = quantiles(&self.periods, &mut self.scratch);
        let (bm, b99, _) = quantiles(&self.busy, &mut self.scratch);
        TickStats {
            period_ms_median: pm,
            period_ms_p99: p99,
            period_ms_max: pmax,
            busy_ms_median: bm,
            busy_ms_p99: b99,
            overruns: self.overruns,
            samples: self.periods.len(),
        }
    }
}

/// Median, 99th percentile (nearest rank) and maximum.
fn quantiles(values: &[f64], scratch: &mut Vec<f64>) -> (f64, f64, f64) {
    if values.is_empty() {
        return (0.0, 0.0, 0.0);
    }
    scratch.clear();
    scratch.extend_from_slice(values);
    scratch.sort_unstable_by(f64::total_cmp);
    let at = |q: f64| scratch[((q * scratch.len() as f64).ceil() as usize).clamp(1, scratch.len()) - 1];
    (at(0.5), at(0.99), scratch[scratch.len() - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_p99_of_a_known_window() {
        let mut r = TickRecorder::default();
        for i in 1..=100 {
            r.record(Duration::from_millis(i), Duration::from_millis(1));
        }
        let s = r.stats();
        assert_eq!(s.period_ms_median, 50.0);
        assert_eq!(s.period_ms_p99, 99.0);
        assert_eq!(s.period_ms_max, 100.0);
        assert_eq!(s.busy_ms_median, 1.0);
    }

    #[test]
    fn window_slides() {
        let mut r = TickRecorder::default();
        for _ in 0..WINDOW {
            r.record(Duration::from_millis(50), Duration::ZERO);
        }
        for _ in 0..WINDOW {
            r.record(Duration::from_millis(10), Duration::ZERO);
        }
        let s = r.stats();
        assert_eq!(s.period_ms_p99, 10.0);
        assert_eq!(s.period_ms_max, 10.0, "the 50 ms ticks have left the window");
    }
}
