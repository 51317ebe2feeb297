//! What a closed-loop run reports: per grasp, per object and in all, as the JSON of
//! `eval closed-loop --json` (its keys are an interface).

use super::*;

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ObjectResult {
    pub object: String,
    pub tuned: bool,
    pub grasps: usize,
    pub successes: usize,
    pub crushes: usize,
}

/// One grasp's outcome.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct GraspOutcome {
    pub object: String,
    pub pour: bool,
    pub success: bool,
    /// Why it failed, if it did.
    pub failure: Option<String>,
    pub crushed: bool,
    pub cap_violations: usize,
    /// Start pressed → the lifted object held without slip for half a second.
    pub grasp_time_s: Option<f64>,
    /// Peak normal force over the least that would have held it.
    pub peak_grip_ratio: Option<f64>,
    /// True slip onset → raised Goal Current written, for each slip that began while watched.
    pub latencies_ms: Vec<f64>,
    /// For each of those slips, the frame the raise was decided on, counted from the onset: 1 for
    /// the first frame exposed after it.
    pub frames_to_answer: Vec<usize>,
    /// Slips that ended (or dropped the object) before the grip was raised.
    pub unanswered: usize,
}

/// The evaluation's result. Its keys are read by other tools.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Report {
    pub grasps: usize,
    pub grasp_success_rate: f64,
    pub pours: usize,
    pub pouring_success_rate: f64,
    pub latency_ms_median: f64,
    pub latency_ms_p99: f64,
    pub slips_answered: usize,
    pub slips_unanswered: usize,
    /// The answered slips by the frame the raise was decided on, counted from the onset: entry k
    /// counts those decided on the k-th frame exposed after it, the last entry those on the
    /// [`FRAMES_COUNTED`]-th or later. On the first frame after the onset a slip has moved for
    /// 0–40 ms; each further frame costs a period.
    pub answers_by_frames: Vec<usize>,
    pub peak_grip_ratio_median: f64,
    pub crushes: usize,
    pub cap_violations: usize,
    pub grasp_time_s_median: f64,
    pub untuned_success_rate: f64,
    pub per_object: Vec<ObjectResult>,
    pub failures: Vec<GraspOutcome>,
    /// Every grasp, in order.
    pub outcomes: Vec<GraspOutcome>,
    pub detector: String,
    pub force_policy: String,
    pub initial_current_ma: i32,
    pub seed: u64,
    pub deterministic: bool,
    /// Simulated seconds over wall seconds.
    pub speed_vs_real_time: f64,
    /// A frame's capture (its exposure) → its decision on the control thread: transfer, decode,
    /// rating and hand-over (the medians of the loop's telemetry at the end of each grasp).
    pub capture_to_decision_ms_median: f64,
    /// Where the frames' time went on the real sensor's path (with `real_path` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub real_path: Option<PathReport>,
}

impl Report {
    /// [`answers_by_frames`](Report::answers_by_frames) in words: "1: 300, 2: 50, 3: 2" (the
    /// slips answered after each count of frames), from the first count that has any to the last.
    pub fn answers_by_frames_said(&self) -> String {
        let by = &self.answers_by_frames;
        let Some(first) = by.iter().position(|&n| n > 0) else { return "no".into() };
        let last = by.iter().rposition(|&n| n > 0).unwrap_or(first);
        (first..=last)
            .map(|k| format!("{k}{}: {}", if k == FRAMES_COUNTED { "+" } else { "" }, by[k]))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// The real sensor path's costs per frame, medians and 99th percentiles over the run.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PathReport {
    pub frames: usize,
    pub jpeg_kb_median: f64,
    /// Exposure → the frame's last byte over USB.
    pub transfer_ms_median: f64,
    pub decode_ms_median: f64,
    pub decode_ms_p99: f64,
    /// The detectors' time per frame: the medians of the control loop's telemetry (its median
    /// and 99th percentile over its last 250 frames) at the end of each grasp.
    pub rating_ms_median: f64,
    pub rating_ms_p99: f64,
}

/// "338 kB MJPEG, transfer 13.9 ms, decode 7.9 ms (p99 9.1), rating 2.1 ms (p99 3.0)": medians,
/// as `eval closed-loop --real-path` and the `reflex_real_path` bench say it.
impl std::fmt::Display for PathReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.0} kB MJPEG, transfer {:.1} ms, decode {:.1} ms (p99 {:.1}), rating {:.1} ms (p99 {:.1})",
            self.jpeg_kb_median,
            self.transfer_ms_median,
            self.decode_ms_median,
            self.decode_ms_p99,
            self.rating_ms_median,
            self.rating_ms_p99
        )
    }
}

pub(super) fn median(v: &mut [f64]) -> f64 {
    percentile(v, 0.5)
}

pub(super) fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

pub(super) fn rate(ok: usize, n: usize) -> f64 {
    if n == 0 {
        f64::NAN
    } else {
        ok as f64 / n as f64
    }
}

pub(super) fn report(options: &Options, all: &[GraspOutcome], speed_vs_real_time: f64) -> Report {
    let grasps: Vec<&GraspOutcome> = all.iter().filter(|g| !g.pour).collect();
    let pours: Vec<&GraspOutcome> = all.iter().filter(|g| g.pour).collect();
    let mut latencies: Vec<f64> = all.iter().flat_map(|g| g.latencies_ms.iter().copied()).collect();
    let mut ratios: Vec<f64> = all.iter().filter_map(|g| g.peak_grip_ratio).collect();
    let mut times: Vec<f64> = grasps.iter().filter_map(|g| g.grasp_time_s).collect();
    let per_object: Vec<ObjectResult> = OBJECTS
        .iter()
        .filter(|o| options.objects.is_empty() || options.objects.iter().any(|n| n == o.name))
        .map(|o| {
            let mine: Vec<&&GraspOutcome> = grasps.iter().filter(|g| g.object == o.name).collect();
            ObjectResult {
                object: o.name.into(),
                tuned: o.tuned,
                grasps: mine.len(),
                successes: mine.iter().filter(|g| g.success).count(),
                crushes: mine.iter().filter(|g| g.crushed).count(),
            }
        })
        .collect();
    let untuned: Vec<&ObjectResult> = per_object.iter().filter(|o| !o.tuned).collect();
    let mut answers_by_frames = vec![0; FRAMES_COUNTED + 1];
    for &k in all.iter().flat_map(|g| &g.frames_to_answer) {
        answers_by_frames[k.min(FRAMES_COUNTED)] += 1;
    }
    Report {
        grasps: grasps.len(),
        grasp_success_rate: rate(grasps.iter().filter(|g| g.success).count(), grasps.len()),
        pours: pours.len(),
        pouring_success_rate: rate(pours.iter().filter(|g| g.success).count(), pours.len()),
        slips_answered: latencies.len(),
        slips_unanswered: all.iter().map(|g| g.unanswered).sum(),
        latency_ms_median: median(&mut latencies),
        latency_ms_p99: percentile(&mut latencies, 0.99),
        answers_by_frames,
        peak_grip_ratio_median: median(&mut ratios),
        crushes: all.iter().filter(|g| g.crushed).count(),
        cap_violations: all.iter().map(|g| g.cap_violations).sum(),
        grasp_time_s_median: median(&mut times),
        untuned_success_rate: rate(untuned.iter().map(|o| o.successes).sum(), untuned.iter().map(|o| o.grasps).sum()),
        per_object,
        failures: all.iter().filter(|g| !g.success).cloned().collect(),
        outcomes: all.to_vec(),
        detector: options.detector.clone(),
        force_policy: options.settings.force_policy.as_str().into(),
        initial_current_ma: options.settings.initial_current_ma.0,
        seed: options.seed,
        deterministic: options.deterministic,
        speed_vs_real_time,
        capture_to_decision_ms_median: f64::NAN,
        real_path: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_and_percentiles_are_of_the_sorted_values_and_nan_when_there_are_none() {
        let mut v = [5.0, 1.0, 4.0, 2.0, 3.0];
        assert_eq!(median(&mut v), 3.0);
        assert_eq!(percentile(&mut v, 0.0), 1.0);
        assert_eq!(percentile(&mut v, 1.0), 5.0);
        assert!(median(&mut []).is_nan());
        assert_eq!(rate(3, 4), 0.75);
        assert!(rate(0, 0).is_nan(), "no grasps is no rate, not 0 %");
    }
}
