//! `sixthfinger import` and `sixthfinger eval …`: labelled datasets into recordings, the
//! detectors over them, and the closed-loop experiment on the simulator.

use anyhow::Context;
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum EvalCommand {
    /// Stream every video of DIR/grasps.csv (object,grasp,label,camera_0,camera_2) at 25 fps
    /// through the live slip detector; a video is `slip` if a slip event fires while in contact.
    Slip {
        #[command(flatten)]
        args: EvalArgs,
    },
    /// Write the per-frame slip features of every video of DIR/grasps.csv to a CSV, for training
    /// (models/train/).
    Features {
        #[arg(long, value_name = "DIR")]
        dataset: PathBuf,
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
    },
    /// Rate every image of DIR/touch.csv (image,label[,reference]; label contact or none; the
    /// reference, an untouched image of the same sensor, is needed by a detector that compares with
    /// it: the baseline, and the touch model if its file has a `reference` input).
    Touch {
        #[command(flatten)]
        args: EvalArgs,
    },
    /// The paper's experiment on the simulator in closed loop: grasps of fourteen objects and
    /// pours into a held cup, through the real control loop, driver and detectors, faster than
    /// real time (see docs/evaluation.md).
    ClosedLoop(ClosedLoopArgs),
}

#[derive(Args)]
pub struct ClosedLoopArgs {
    /// Seed of every random choice (placement, friction, lift, disturbances, pours).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Grasps of each object.
    #[arg(long, value_name = "N", default_value_t = 30)]
    grasps_per_object: usize,
    /// Pours into the held paper cup.
    #[arg(long, value_name = "N", default_value_t = 30)]
    pours: usize,
    /// The detectors, as for `eval slip`.
    #[arg(long, value_name = "NAME", default_value = "baseline",
          value_parser = clap::builder::PossibleValuesParser::new(sixthfinger::eval::DETECTORS.iter().copied()))]
    detector: String,
    /// Folder of the model files; default: the models/ folder of the source tree.
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// Grasp settings to change from the defaults, as for `PUT /api/v1/settings`, e.g.
    /// '{"force_policy": "relax", "initial_current_ma": 300}'.
    #[arg(long, value_name = "JSON")]
    settings: Option<String>,
    /// Let computation take no simulated time, so that a run repeats exactly (the latencies
    /// then leave out the detectors' and the driver's cost).
    #[arg(long)]
    deterministic: bool,
    /// Run objects side by side on this many threads (each counts only its own CPU time, so
    /// sharing a core slows the run, not its latencies).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Only this object (repeat for more); default: all fourteen.
    #[arg(long = "object", value_name = "NAME")]
    objects: Vec<String>,
    /// Send the frames the real sensor's way: scaled up to the camera's 3280×2464 and encoded as
    /// its MJPEG (off the clock), over USB, and decoded as the capture thread decodes a real frame
    /// (its wall time delays the frame, not the ticks). Slow: each frame's encoding takes wall
    /// time.
    #[arg(long)]
    real_path: bool,
    /// With --real-path: decode each frame while its bytes arrive rather than once the whole
    /// frame is in. A what-if: the camera's driver (V4L2) hands over whole frames only.
    #[arg(long, requires = "real_path")]
    overlap_decode: bool,
    /// Record every grasp's frames as the detectors saw them (as rendered, or with --real-path
    /// as decoded), with their ground truth, under DIR (new or
    /// empty), as a labelled dataset laid out like the real recordings: `grasps.csv` and one
    /// video per grasp, labelled `slip` if the object slid. `eval features` and the training
    /// scripts read it (models/README.md).
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// Instead of the experiment: this many grasps with a fault injected at a random moment,
    /// each checked against the fault's documented safe state.
    #[arg(long, value_name = "N")]
    faults: Option<usize>,
    /// Write the JSON report to PATH, or to standard output with `-`.
    #[arg(long, value_name = "PATH|-")]
    json: Option<PathBuf>,
}

/// What `eval slip` and `eval touch` share.
#[derive(Args)]
pub struct EvalArgs {
    /// The labelled dataset folder.
    #[arg(long, value_name = "DIR")]
    dataset: PathBuf,
    /// Which detectors: the non-learned baselines, the touch CNN with the feature GRU (model),
    /// with the clip transformer (timesformer), or with the mean of both slip models (fused).
    /// A model file that is missing or does not load stops the command, naming it.
    #[arg(long, value_name = "NAME", default_value = "baseline",
          value_parser = clap::builder::PossibleValuesParser::new(sixthfinger::eval::DETECTORS.iter().copied()))]
    detector: String,
    /// Folder of the model files (touch.onnx, slip.onnx, slip_timesformer.onnx and .json);
    /// default: the models/ folder of the source tree this binary was built from.
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// Write the JSON report to PATH, or to standard output with `-`.
    #[arg(long, value_name = "PATH|-")]
    json: Option<PathBuf>,
}

impl EvalArgs {
    fn models_dir(&self) -> PathBuf {
        self.models.clone().unwrap_or_else(sixthfinger::eval::default_models_dir)
    }
}

pub fn import(dataset: &std::path::Path, out: &std::path::Path) -> anyhow::Result<()> {
    use sixthfinger::sensor::import::import_dataset;
    let report = import_dataset(dataset, out, |video| eprintln!("importing {}", video.display()))?;
    let frames: u64 = report.imported.iter().map(|(_, n)| n).sum();
    println!(
        "imported {} videos ({frames} frames) into {}; {} already there, {} failed",
        report.imported.len(),
        out.display(),
        report.skipped.len(),
        report.failed.len()
    );
    for e in &report.failed {
        eprintln!("error: {e}");
    }
    if !report.failed.is_empty() {
        anyhow::bail!("{} videos could not be imported (nothing was written for them)", report.failed.len());
    }
    Ok(())
}

/// The one-line summary of a closed-loop run; a figure with nothing to measure says so.
fn closed_loop_summary(r: &sixthfinger::closed_loop::Report) -> String {
    let held = |n: usize, rate: f64, what: &str| match n {
        0 => format!("no {what}"),
        n => format!("{n} {what} {:.1} % held", rate * 100.0),
    };
    let reaction = match r.slips_answered {
        0 => format!("no slip answered ({} unanswered)", r.slips_unanswered),
        n => format!(
            "median {:.1} ms, p99 {:.1} ms ({n} slips, {} unanswered; slips by the frame that decided them {})",
            r.latency_ms_median,
            r.latency_ms_p99,
            r.slips_unanswered,
            r.answers_by_frames_said()
        ),
    };
    let measured = |v: f64, text: String, none: &str| if v.is_finite() { text } else { none.to_string() };
    format!(
        "{}, {}, {} crushes, {} cap violations; slip onset → grip raised {reaction}; {}; {}; detector {}, \
         force policy {}, {:.0}× real time",
        held(r.grasps, r.grasp_success_rate, "grasps"),
        held(r.pours, r.pouring_success_rate, "pours"),
        r.crushes,
        r.cap_violations,
        measured(
            r.peak_grip_ratio_median,
            format!("peak grip {:.2}× the least that holds (median)", r.peak_grip_ratio_median),
            "no peak grip ratio"
        ),
        measured(
            r.grasp_time_s_median,
            format!("grasp time median {:.2} s", r.grasp_time_s_median),
            "no grasp got to holding"
        ),
        r.detector,
        r.force_policy,
        r.speed_vs_real_time
    )
}

fn write_json(report: &impl serde::Serialize, json: &Option<PathBuf>) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(report)?;
    match json {
        Some(p) if p.as_os_str() == "-" => println!("{text}"),
        Some(p) => std::fs::write(p, text + "\n").with_context(|| format!("cannot write {}", p.display()))?,
        None => {}
    }
    Ok(())
}

pub fn eval(command: EvalCommand) -> anyhow::Result<()> {
    use sixthfinger::eval;
    // With --json -, standard output is the report alone; the summary goes to standard error.
    match command {
        EvalCommand::Slip { args } => {
            let r = eval::eval_slip(&args.dataset, &args.detector, &args.models_dir(), |v| {
                eprintln!("{}/{}/{}: {} -> {}", v.object, v.grasp, v.camera, v.label, v.predicted)
            })?;
            eprintln!(
                "{} videos ({} slip, {} stable), detector {}: balanced accuracy {:.3}, slip recall {:.3}, false alarms {:.3}, grasp balanced accuracy {:.3}, {:.2} ms/frame median ({:.2} p99)",
                r.videos, r.slip_videos, r.stable_videos, r.detector, r.balanced_accuracy, r.slip_recall,
                r.false_alarm_rate, r.grasp_balanced_accuracy, r.ms_per_frame_median, r.ms_per_frame_p99
            );
            write_json(&r, &args.json)
        }
        EvalCommand::Features { dataset, out } => {
            let n = eval::dump_features(&dataset, &out, |v| eprintln!("{}", v.display()))?;
            eprintln!("wrote {n} frames of features to {}", out.display());
            Ok(())
        }
        EvalCommand::Touch { args } => {
            let r = eval::eval_touch(&args.dataset, &args.detector, &args.models_dir())?;
            eprintln!(
                "{} images, detector {}: accuracy {:.3}, precision {:.3}, recall {:.3}, {:.2} ms/frame median",
                r.images, r.detector, r.accuracy, r.precision, r.recall, r.ms_per_frame_median
            );
            write_json(&r, &args.json)
        }
        EvalCommand::ClosedLoop(args) => closed_loop(args),
    }
}

fn closed_loop(args: ClosedLoopArgs) -> anyhow::Result<()> {
    use sixthfinger::closed_loop::{self, Options};
    use sixthfinger::domain::settings::{GraspSettings, SettingsPatch};
    let mut settings = GraspSettings::default();
    if let Some(json) = &args.settings {
        let value: serde_json::Value = serde_json::from_str(json).context("--settings is not JSON")?;
        let map =
            value.as_object().context("--settings must be a JSON object, e.g. '{\"initial_current_ma\": 300}'")?;
        settings = settings.patched(&SettingsPatch::from_json(map).map_err(|e| anyhow::anyhow!("--settings: {e}"))?);
        let hard = sixthfinger::control::safety::Config::default().hard_max_current_ma;
        settings.validate(hard).map_err(|e| anyhow::anyhow!("--settings: {e}"))?;
    }
    let options = Options {
        seed: args.seed,
        grasps_per_object: args.grasps_per_object,
        pours: args.pours,
        detector: args.detector,
        models_dir: args.models.unwrap_or_else(sixthfinger::eval::default_models_dir),
        settings,
        deterministic: args.deterministic,
        threads: args.threads.max(1),
        objects: args.objects,
        real_path: args.real_path,
        overlap_decode: args.overlap_decode,
        record: args.record,
        ..Options::default()
    };
    if let Some(n) = args.faults {
        let r = closed_loop::faults::run(&options, n, |g| {
            if !g.as_expected {
                eprintln!("{} at {:.2} s ({}): {}", g.fault, g.at_s, g.object, g.failure.as_deref().unwrap_or(""))
            }
        })?;
        eprintln!(
            "{} fault-injected grasps, detector {}: {} in the expected safe state ({:.1} %), {} cap violations",
            r.fault_grasps,
            r.detector,
            r.as_expected,
            r.safe_state_rate * 100.0,
            r.cap_violations
        );
        return write_json(&r, &args.json);
    }
    let r = closed_loop::run(&options, |g| {
        let verdict = if g.success { "held".to_string() } else { g.failure.clone().unwrap_or_default() };
        eprintln!("{}{}: {verdict}", g.object, if g.pour { " (pour)" } else { "" });
    })?;
    eprintln!("{}", closed_loop_summary(&r));
    if let Some(p) = &r.real_path {
        eprintln!("real sensor path over {} frames: {p} (medians)", p.frames);
    }
    write_json(&r, &args.json)
}
