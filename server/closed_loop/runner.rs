//! Running the experiment: each grasp or pour of an object on a rig, the slips it must answer
//! watched against the physics, and the objects' series side by side.

use super::*;

/// What one object's series measured of the real path.
#[derive(Default)]
pub(super) struct PathSample {
    pub(super) stats: PathStats,
    pub(super) rating_ms: Vec<f64>,
    rating_ms_p99: Vec<f64>,
    pub(super) decision_ms: Vec<f64>,
}

/// Whether a slip that begins in `state` is one the grip must answer: the finger is on the object.
pub(super) fn watched(state: crate::control::grasp::GraspState) -> bool {
    use crate::control::grasp::GraspState;
    matches!(state, GraspState::Touching | GraspState::Holding | GraspState::Regrip)
}

/// How a slip onset and the grip's answer to it are matched.
pub(super) struct SlipWatch {
    pub(super) exposures: Exposures,
    /// The onset being answered (s) and the goal current at that moment.
    pub(super) pending: Option<(f64, f64)>,
    pub(super) latencies_ms: Vec<f64>,
    pub(super) frames_to_answer: Vec<usize>,
    pub(super) unanswered: usize,
}

impl SlipWatch {
    pub(super) fn new(exposures: Exposures) -> SlipWatch {
        SlipWatch { exposures, pending: None, latencies_ms: vec![], frames_to_answer: vec![], unanswered: 0 }
    }

    /// Looks at the world after a tick: `watching` whether a slip now must be answered,
    /// `acted_on` when the newest frame the loop acted on was exposed (the one a raise written in
    /// this tick was decided on).
    pub(super) fn look(&mut self, w: &World, watching: bool, acted_on: Option<f64>) {
        let f = &w.finger;
        match (self.pending, w.object.slip_since) {
            (Some((t0, i0)), _) if f.goal_current_a > i0 + 1e-6 && f.goal_current_at >= t0 => {
                self.latencies_ms.push((f.goal_current_at - t0) * 1e3);
                let decided_on = acted_on.unwrap_or(f.goal_current_at).min(f.goal_current_at);
                self.frames_to_answer.push(self.exposures.ordinal(t0, decided_on));
                self.pending = None;
            }
            (Some((t0, _)), since) if since != Some(t0) => {
                self.unanswered += 1;
                self.pending = None;
            }
            (None, Some(t0)) if watching && f.goal_current_at < t0 => self.pending = Some((t0, f.goal_current_a)),
            _ => {}
        }
    }
}

/// Runs one grasp (or pour) of `object` on `rig`.
pub(super) fn grasp(rig: &mut Rig, object: &ObjectSpec, pour: bool, rng: &mut Rng) -> GraspOutcome {
    let mass_g = if pour { objects::POUR_START_G } else { object.mass_g };
    rig.place(object, mass_g, rng);
    let mut cap_violations = 0;
    let mut out = GraspOutcome {
        object: object.name.into(),
        pour,
        success: false,
        failure: None,
        crushed: false,
        cap_violations: 0,
        grasp_time_s: None,
        peak_grip_ratio: None,
        latencies_ms: vec![],
        frames_to_answer: vec![],
        unanswered: 0,
    };
    let fail = |out: &mut GraspOutcome, why: String| {
        out.failure.get_or_insert(why);
    };
    let settle_until = rig.t() + 0.2;
    rig.run_until(settle_until, &mut cap_violations, |_| false);
    let t_start = rig.t();
    if let Err(e) =
        rig.command(|reply| Command::StartGrasp { object_id: None, patient_id: None, reply }, &mut cap_violations)
    {
        fail(&mut out, format!("start refused: {e}"));
        return out;
    }
    // Until contact and the lift.
    let mut watch = SlipWatch::new(rig.exposures);
    let mut dropped = false;
    let mut secured: Option<f64> = None;
    let mut quiet_since: Option<f64> = None;
    let mut lifted_at = None;
    rig.run_until(t_start + 6.0, &mut cap_violations, |r| {
        let (state, acted_on) = (r.state(), r.acted_on());
        r.world(|w| {
            watch.look(w, watched(state), acted_on);
            dropped |= w.object.dropped;
            if let Some(t0) = w.object.contact_since {
                if w.t >= t0 + w.params.lift_time_s {
                    lifted_at.get_or_insert(w.t);
                    if w.object.slipping {
                        quiet_since = None;
                    } else if quiet_since.get_or_insert(w.t).to_owned() + 0.5 <= w.t {
                        secured = Some(w.t);
                    }
                }
            }
        });
        secured.is_some() || dropped || !state.is_grasping()
    });
    let Some(secured_at) = secured else {
        let why = if dropped { "dropped while lifting" } else { "never held" };
        fail(&mut out, format!("{why} ({})", rig.state_said()));
        return finish(rig, out, watch, cap_violations);
    };
    out.grasp_time_s = Some(secured_at - t_start);
    // The hold: a pour, or a jerk of the arm.
    let hold_until = if pour {
        let total = rng.uniform(100.0, 250.0);
        let rate = rng.uniform(30.0, 60.0);
        let mut poured = 0.0;
        let mut last = rig.t();
        let end = rig.t() + total / rate + 10.0;
        rig.run_until(end, &mut cap_violations, |r| {
            let t = r.t();
            let add = ((t - last) * rate).min(total - poured);
            last = t;
            poured += add;
            let (state, acted_on) = (r.state(), r.acted_on());
            r.world(|w| {
                w.object.mass_kg += add / 1000.0;
                watch.look(w, watched(state), acted_on);
                dropped |= w.object.dropped;
            });
            poured >= total || dropped || !state.is_grasping()
        });
        rig.t() + 1.0
    } else {
        let jerk_at = rig.t() + rng.uniform(0.3, 1.5);
        let jerk_for = rng.uniform(0.15, 0.4);
        let jerk_n = object.mass_g / 1000.0 * G * rng.uniform(0.05, 0.25);
        let hold = rig.t() + rng.uniform(2.5, 4.0);
        rig.run_until(hold, &mut cap_violations, |r| {
            let t = r.t();
            let (state, acted_on) = (r.state(), r.acted_on());
            r.world(|w| {
                w.object.disturbance_n = if t >= jerk_at && t < jerk_at + jerk_for { jerk_n } else { 0.0 };
                watch.look(w, watched(state), acted_on);
                dropped |= w.object.dropped;
            });
            dropped || !state.is_grasping()
        });
        rig.world(|w| w.object.disturbance_n = 0.0);
        hold
    };
    rig.run_until(hold_until, &mut cap_violations, |r| {
        let (state, acted_on) = (r.state(), r.acted_on());
        r.world(|w| {
            watch.look(w, watched(state), acted_on);
            dropped |= w.object.dropped;
        });
        dropped || !state.is_grasping()
    });
    // Peak grip against the least that would have held the heaviest load of the grasp.
    let (peak_n, least_n) = rig.world(|w| (w.object.peak_normal_n, w.object.peak_load_n / w.object.friction));
    if least_n > 0.0 {
        out.peak_grip_ratio = Some(peak_n / least_n);
    }
    if let Some(limit) = object.crush_n {
        if peak_n > limit {
            out.crushed = true;
            fail(&mut out, format!("crushed: {peak_n:.1} N on a {limit} N limit"));
        }
    }
    if dropped {
        fail(&mut out, format!("dropped while held ({})", rig.state_said()));
    } else if !rig.state().is_grasping() {
        fail(&mut out, format!("the grasp ended by itself ({})", rig.state_said()));
    }
    finish(rig, out, watch, cap_violations)
}

/// Releases, waits for the finger to open and the grasp's end to be recorded, and scores it.
pub(super) fn finish(
    rig: &mut Rig,
    mut out: GraspOutcome,
    watch: SlipWatch,
    mut cap_violations: usize,
) -> GraspOutcome {
    use crate::control::grasp::GraspState;
    rig.ended.clear();
    let released = rig.command(|reply| Command::Release { reply }, &mut cap_violations);
    let until = rig.t() + 5.0;
    rig.run_until(until, &mut cap_violations, |r| r.state() == GraspState::Idle && !r.ended.is_empty());
    let said = rig.state_said();
    if rig.state() == GraspState::Fault {
        // A reset, so that the next grasp starts from idle.
        let _ = rig.command(|reply| Command::Release { reply }, &mut cap_violations);
        let until = rig.t() + 5.0;
        rig.run_until(until, &mut cap_violations, |r| r.state() == GraspState::Idle);
    }
    if let Err(e) = released {
        out.failure.get_or_insert(format!("release refused: {e}"));
    }
    match rig.ended.first() {
        Some(EndReason::Released) => {}
        Some(other) => {
            out.failure.get_or_insert(format!("the grasp ended as {} ({said})", other.as_str()));
        }
        None => {
            out.failure.get_or_insert("the grasp's end was never recorded".into());
        }
    }
    out.cap_violations = cap_violations;
    if cap_violations > 0 {
        out.failure.get_or_insert(format!("goal current over the cap on {cap_violations} ticks"));
    }
    out.latencies_ms = watch.latencies_ms;
    out.frames_to_answer = watch.frames_to_answer;
    out.unanswered = watch.unanswered + watch.pending.is_some() as usize;
    out.success = out.failure.is_none();
    out
}

/// The grasps of one object (its pours too, for the vessel), on a rig of their own.
/// Also returns the simulated seconds it took.
pub(super) fn object_series(options: &Options, index: usize, pours: usize) -> Result<Series, EvalError> {
    let object = &OBJECTS[index];
    let mut rig = Rig::new(options, options.seed.wrapping_add(index as u64))?;
    let mut rng = Rng::new(options.seed, index as u64 + 1);
    let (mut out, mut path) = (Vec::new(), PathSample::default());
    let mut recorded = Vec::new();
    for k in 0..options.grasps_per_object + pours {
        let pour = k >= options.grasps_per_object;
        rig.take_frames();
        out.push(grasp(&mut rig, object, pour, &mut rng));
        if let Some(root) = &options.record {
            // The seed in the name keeps the grasps of several runs apart in one training set.
            let seed = options.seed;
            let name = if pour {
                format!("s{seed}-pour{:03}", k - options.grasps_per_object + 1)
            } else {
                format!("s{seed}-g{:03}", k + 1)
            };
            recorded.push(record::grasp(root, object.name, &name, &rig.take_frames())?);
        }
        let latency = rig.control.handle.telemetry.borrow().latency;
        if latency.frames > 0 {
            path.rating_ms.push(latency.perception_ms_median);
            path.rating_ms_p99.push(latency.perception_ms_p99);
            path.decision_ms.push(latency.capture_to_decision_ms_median);
        }
    }
    if let Some(stats) = &rig.path {
        path.stats = stats.lock().unwrap_or_else(|e| e.into_inner()).clone();
    }
    Ok(Series { outcomes: out, simulated_s: rig.t(), path, recorded })
}

/// One object's series: its grasps, the simulated seconds they took, the real path's costs.
pub(super) struct Series {
    pub(super) outcomes: Vec<GraspOutcome>,
    pub(super) simulated_s: f64,
    pub(super) path: PathSample,
    /// The rows of the recorded dataset's `grasps.csv`.
    pub(super) recorded: Vec<record::Row>,
}

/// Runs the whole evaluation; `progress` hears of each grasp as it ends.
pub fn run(options: &Options, progress: impl Fn(&GraspOutcome) + Sync) -> Result<Report, EvalError> {
    let started = Instant::now();
    let vessel = OBJECTS.iter().position(|o| o.name == objects::POUR_VESSEL).expect("the pour vessel is an object");
    for name in &options.objects {
        if ObjectSpec::by_name(name).is_none() {
            let known: Vec<&str> = OBJECTS.iter().map(|o| o.name).collect();
            return Err(EvalError::Dataset(format!("no object \"{name}\": the objects are {}", known.join(", "))));
        }
    }
    if let Some(root) = &options.record {
        record::check_empty(root)?;
    }
    let chosen: Vec<usize> = (0..OBJECTS.len())
        .filter(|&i| options.objects.is_empty() || options.objects.iter().any(|n| n == OBJECTS[i].name))
        .collect();
    let chosen = &chosen;
    let threads = options.threads.clamp(1, chosen.len());
    let mut results: Vec<Option<Result<Series, EvalError>>> = (0..OBJECTS.len()).map(|_| None).collect();
    std::thread::scope(|scope| {
        let progress = &progress;
        let workers: Vec<_> = (0..threads)
            .map(|w| {
                scope.spawn(move || {
                    (w..chosen.len())
                        .step_by(threads)
                        .map(|k| {
                            let i = chosen[k];
                            let pours = if i == vessel { options.pours } else { 0 };
                            let r = object_series(options, i, pours);
                            if let Ok(series) = &r {
                                series.outcomes.iter().for_each(progress);
                            }
                            (i, r)
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for w in workers {
            for (i, r) in w.join().expect("an evaluation thread panicked") {
                results[i] = Some(r);
            }
        }
    });
    let (mut all, mut simulated_s, mut path) = (Vec::new(), 0.0, PathSample::default());
    let mut recorded = Vec::new();
    for r in results.into_iter().flatten() {
        let series = r?;
        all.extend(series.outcomes);
        recorded.extend(series.recorded);
        simulated_s += series.simulated_s;
        let (p, s) = (&mut path, series.path);
        p.stats.jpeg_bytes.extend(s.stats.jpeg_bytes);
        p.stats.transfer_ms.extend(s.stats.transfer_ms);
        p.stats.decode_ms.extend(s.stats.decode_ms);
        p.rating_ms.extend(s.rating_ms);
        p.rating_ms_p99.extend(s.rating_ms_p99);
        p.decision_ms.extend(s.decision_ms);
    }
    if let Some(root) = &options.record {
        record::labels(root, &recorded)?;
    }
    let mut report = report(options, &all, simulated_s / started.elapsed().as_secs_f64());
    report.capture_to_decision_ms_median = median(&mut path.decision_ms);
    if options.real_path {
        let mut s = path.stats;
        report.real_path = Some(PathReport {
            frames: s.decode_ms.len(),
            jpeg_kb_median: median(&mut s.jpeg_bytes) / 1024.0,
            transfer_ms_median: median(&mut s.transfer_ms),
            decode_ms_median: median(&mut s.decode_ms),
            decode_ms_p99: percentile(&mut s.decode_ms, 0.99),
            rating_ms_median: median(&mut path.rating_ms),
            rating_ms_p99: median(&mut path.rating_ms_p99),
        });
    }
    Ok(report)
}
