//! A success rate and its Wilson score interval: how sure a rate of few trials is.

use serde::Serialize;

/// z for a two-sided 95 % interval.
const Z95: f64 = 1.959_963_984_540_054;

/// Successes out of attempts, with the rate and its 95 % Wilson interval (all null before the
/// first attempt).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Rate {
    pub attempts: i64,
    pub successes: i64,
    pub failures: i64,
    pub success_rate: Option<f64>,
    pub ci_low: Option<f64>,
    pub ci_high: Option<f64>,
}

impl Rate {
    pub fn of(successes: i64, attempts: i64) -> Rate {
        let (ci_low, ci_high) = wilson(successes, attempts).map_or((None, None), |(l, h)| (Some(l), Some(h)));
        Rate {
            attempts,
            successes,
            failures: attempts - successes,
            success_rate: (attempts > 0).then(|| successes as f64 / attempts as f64),
            ci_low,
            ci_high,
        }
    }
}

/// The 95 % Wilson score interval of `successes` in `n` trials; none for no trials. Unlike the
/// normal approximation it stays inside 0–1 and is not zero wide at 0 of 5 or 10 of 10.
pub fn wilson(successes: i64, n: i64) -> Option<(f64, f64)> {
    if n <= 0 || successes < 0 || successes > n {
        return None;
    }
    let (n, p) = (n as f64, successes as f64 / n as f64);
    let z2 = Z95 * Z95;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = Z95 / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    Some(((centre - half).max(0.0), (centre + half).min(1.0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against bounds worked out by hand from the score formula, to four places.
    #[test]
    fn wilson_bounds_match_hand_computed_ones() {
        let close = |a: f64, b: f64| (a - b).abs() < 5e-4;
        let (l, h) = wilson(2, 3).unwrap();
        assert!(close(l, 0.2077) && close(h, 0.9385), "2 of 3: {l} – {h}");
        let (l, h) = wilson(0, 5).unwrap();
        assert!(close(l, 0.0) && close(h, 0.4345), "0 of 5: {l} – {h}");
        let (l, h) = wilson(10, 10).unwrap();
        assert!(close(l, 0.7225) && close(h, 1.0) && h <= 1.0, "10 of 10: {l} – {h}");
        assert_eq!(wilson(0, 0), None);
        assert_eq!(wilson(4, 3), None);
        let r = Rate::of(2, 3);
        assert_eq!((r.failures, r.success_rate.map(|x| (x * 1e4).round())), (1, Some(6667.0)));
    }
}
