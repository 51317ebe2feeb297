//! The `sixthfinger` command line.

mod admin;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use sixthfinger::config::Config;
use std::net::SocketAddr;
use std::path::PathBuf;

/// Rating a frame allocates from a fixed region, never from the system allocator (see
/// `frame_arena`); everything else goes to the system allocator as usual.
#[global_allocator]
static ALLOCATOR: sixthfinger::frame_arena::FrameArena<std::alloc::System> =
    sixthfinger::frame_arena::FrameArena::new(std::alloc::System);

/// Control software of the sixthfinger soft robotic extra finger.
///
/// Without a subcommand it runs `serve`: the dashboard on http://127.0.0.1:8080 with the embedded
/// simulator unless the config names real hardware.
#[derive(Parser)]
#[command(version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    serve: ServeArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Run the control loop and the web dashboard/API (the default).
    Serve(ServeArgs),
    /// List serial ports (with USB ids and the FTDI latency timer), scan them for Dynamixel
    /// servos at the common baud rates, list cameras, and list input devices with the keys they
    /// report and which one `[trigger]` would take as the patient's button.
    Devices {
        /// The configuration whose `[trigger]` picks the button (defaults otherwise).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Scan only this port (e.g. /dev/ttyUSB0, or a virtual servo's /dev/pts/N).
        #[arg(long)]
        port: Option<String>,
        /// Scan only this baud rate.
        #[arg(long)]
        baud: Option<u32>,
        /// List ports without scanning them for servos.
        #[arg(long)]
        no_scan: bool,
    },
    /// Import tactile videos (AVI etc., decoded by ffmpeg) with a labels CSV into recordings, e.g.
    /// the GelSight Mini slip dataset: DATASET/grasps.csv (object,grasp,label,camera_0,…) and the
    /// videos it names become OUT/<object>/<grasp>/<camera>/ recordings.
    Import {
        /// Folder with grasps.csv and the videos it names.
        #[arg(long, value_name = "DIR")]
        dataset: PathBuf,
        /// Folder the recordings go to (created if missing).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Evaluate the live touch or slip detector on a labelled dataset (see docs/evaluation.md).
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Run one of the simulators on its own, for your own tools and scripts.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Manage the accounts that sign in to the dashboard (works while the service runs).
    #[command(subcommand)]
    User(admin::UserCommand),
    /// Manage API tokens for scripts and headless clients (works while the service runs).
    #[command(subcommand)]
    Token(admin::TokenCommand),
    /// Make a TLS certificate for serving HTTPS on the clinic LAN.
    #[command(subcommand)]
    Cert(admin::CertCommand),
    /// The audit log's integrity (works while the service runs).
    #[command(subcommand)]
    Audit(admin::AuditCommand),
    /// Check a configuration as `serve` would start with it: every key, and the detectors it
    /// chooses with their model files. Exits non-zero, naming the key or file, if serve would
    /// refuse it.
    CheckConfig {
        /// The configuration file (the same as --config).
        #[arg(value_name = "FILE")]
        file: Option<PathBuf>,
        #[command(flatten)]
        serve: ServeArgs,
    },
}

#[derive(Subcommand)]
enum EvalCommand {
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
struct ClosedLoopArgs {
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
struct EvalArgs {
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

#[derive(Subcommand)]
enum SimCommand {
    /// A virtual MX-64(2.0) on a pseudo-terminal. Prints the device path (e.g. /dev/pts/3) on the
    /// first line of stdout and serves Protocol 2.0 until killed; point ROBOTIS's SDK or
    /// DYNAMIXEL Wizard at that path (any baud rate).
    Servo {
        /// The servo's ID.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(0..=252))]
        id: u8,
    },
}

#[derive(Args, Clone, Default)]
struct ServeArgs {
    /// TOML configuration file (see deploy/sixthfinger.example.toml); without it, defaults apply.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Address and port to listen on, overriding `server.bind` (default 127.0.0.1:8080).
    #[arg(long, value_name = "ADDR:PORT")]
    bind: Option<SocketAddr>,
    /// Folder for the database and recordings, overriding `server.data_dir` (default ./data).
    #[arg(long, value_name = "DIR")]
    data_dir: Option<PathBuf>,
    /// The tactile sensor, overriding `hardware.sensor`: sim, gelsight, or replay.
    #[arg(long, value_name = "KIND")]
    sensor: Option<sixthfinger::config::SensorKind>,
    /// Play this recording as the sensor (implies --sensor replay).
    #[arg(long, value_name = "DIR")]
    replay: Option<PathBuf>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // The closed-loop evaluation runs thousands of grasps, faults among them, each of which the
    // control loop logs as the service would: its summary says what happened.
    let quiet = matches!(cli.command, Some(Command::Eval(EvalCommand::ClosedLoop(_))));
    let default_filter = if quiet {
        "warn,sixthfinger::control=off,sixthfinger::servo=off"
    } else {
        "info,tower_http=warn,sqlx=warn,tract_linalg=warn"
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter)),
        )
        .init();
    let result = match cli.command {
        Some(Command::Serve(a)) => run(a),
        Some(Command::Sim(SimCommand::Servo { id })) => sim_servo(id),
        Some(Command::Devices { config, port, baud, no_scan }) => devices(config, port, baud, no_scan),
        Some(Command::Import { dataset, out }) => import(&dataset, &out),
        Some(Command::Eval(e)) => eval(e),
        Some(Command::User(c)) => admin::user(c),
        Some(Command::Token(c)) => admin::token(c),
        Some(Command::Cert(c)) => admin::cert(c),
        Some(Command::Audit(c)) => admin::audit(c),
        Some(Command::CheckConfig { file, mut serve }) => {
            serve.config = file.or(serve.config);
            check_config(serve)
        }
        None => run(cli.serve),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// The configuration `serve` runs with: the file, then the flags over it.
fn load_config(args: ServeArgs) -> anyhow::Result<Config> {
    let mut config = match &args.config {
        Some(path) => Config::from_file(path)?,
        None => Config::default(),
    };
    if let Some(bind) = args.bind {
        config.server.bind = bind;
    }
    if let Some(dir) = args.data_dir {
        config.server.data_dir = dir;
    }
    if let Some(kind) = args.sensor {
        config.hardware.sensor = kind;
    }
    if let Some(path) = args.replay {
        config.hardware.sensor = sixthfinger::config::SensorKind::Replay;
        config.replay.path = path;
    }
    Ok(config)
}

fn check_config(args: ServeArgs) -> anyhow::Result<()> {
    let config = load_config(args)?;
    config.validate()?;
    let detectors = sixthfinger::app::build_perception(&config)?.status;
    let p = &detectors.provenance;
    println!("The configuration is valid.");
    println!(
        "Detectors: `{}` (perception.detector = \"{}\"): touch {}, slip {}",
        p.set, detectors.choice, p.touch, p.slip
    );
    for m in &p.models {
        println!("  {}  {}", m.sha256, config.perception.models_dir.join(&m.file).display());
    }
    if let Some(alarm) = detectors.alarm {
        println!("Warning: {alarm}");
    }
    Ok(())
}

fn run(args: ServeArgs) -> anyhow::Result<()> {
    let config = load_config(args)?;
    let runtime =
        tokio::runtime::Builder::new_multi_thread().enable_all().build().context("cannot start the async runtime")?;
    runtime.block_on(async {
        let mut running = sixthfinger::app::start(config).await?;
        match (&running.first_run_link, &running.first_run_file) {
            (Some(_), Some(file)) => println!(
                "sixthfinger is running. There is no account yet: the one-time link that signs in the first admin is \
                 in {} (readable by this service's user only). Open it in a browser on this PC within 30 minutes.",
                file.display()
            ),
            (Some(link), None) => println!(
                "sixthfinger is running. There is no account yet: open this one-time link in a browser on this PC \
                 within 30 minutes to sign in as the first admin (Ctrl-C stops it):\n\n    {link}\n"
            ),
            (None, _) => println!("sixthfinger is running: open {}/ and sign in (Ctrl-C stops it)", running.url),
        }
        tokio::select! {
            _ = wait_for_signal() => running.stop().await,
            _ = running.control_stopped() => {
                tracing::error!("the control thread died (see above); its last act turned the torque off; stopping");
                // A supervisor restarts the service on this error; do not keep it waiting.
                if tokio::time::timeout(std::time::Duration::from_millis(800), running.stop()).await.is_err() {
                    tracing::warn!("the rest of the service did not stop within 0.8 s; exiting anyway");
                }
                anyhow::bail!("the control thread died: the service cannot move the finger safely, so it exits")
            }
        }
    })
}

fn devices(config: Option<PathBuf>, only_port: Option<String>, baud: Option<u32>, no_scan: bool) -> anyhow::Result<()> {
    use sixthfinger::servo::discovery;
    use std::io::Write;
    let trigger = match &config {
        Some(path) => {
            let trigger = Config::from_file(path)?.trigger;
            trigger.validate().map_err(|e| sixthfinger::config::ConfigError::from(e.within("trigger")))?;
            trigger
        }
        None => Default::default(),
    };
    let ports = discovery::serial_ports_in(std::path::Path::new("/sys"));
    println!("Serial ports:");
    if ports.is_empty() {
        println!("  none found under /sys/class/tty: is the U2D2 plugged in? (`--port` scans another path)");
    }
    for p in &ports {
        println!("  {}", p.describe());
    }
    let bauds: Vec<u32> = match baud {
        Some(b) if sixthfinger::servo::mx64::BAUD_RATES.contains(&b) => vec![b],
        Some(b) => {
            anyhow::bail!("--baud {b} is not a rate the MX-64 supports: {:?}", sixthfinger::servo::mx64::BAUD_RATES)
        }
        None => discovery::SCAN_BAUDS.to_vec(),
    };
    let targets: Vec<(String, Option<u64>)> = match only_port {
        Some(p) => vec![(p, None)],
        None => ports.iter().map(|p| (p.path.clone(), p.latency_timer_ms)).collect(),
    };
    if !no_scan {
        for (path, latency) in targets {
            println!("Servos on {path}:");
            let latency = std::time::Duration::from_millis(latency.unwrap_or(0));
            let found = discovery::scan(&path, &bauds, latency, |b, id| {
                eprint!("\r  scanning {b} baud: ID {id:3}/252");
                let _ = std::io::stderr().flush();
            });
            eprint!("\r{:40}\r", "");
            match found {
                Ok(f) if f.is_empty() => println!("  none answered (check the servo's power; try DYNAMIXEL Wizard 2.0 for other bauds or Protocol 1.0)"),
                Ok(f) => f.iter().for_each(|s| println!("  {}", s.describe())),
                Err(e) => println!("  {e}"),
            }
        }
    }
    use sixthfinger::sensor::discovery::{video_devices_in, VideoDevice};
    println!("Cameras:");
    let cameras = video_devices_in(std::path::Path::new("/sys/class/video4linux"));
    if cameras.is_empty() {
        println!("  none found under /sys/class/video4linux: is the GelSight Mini plugged in?");
    }
    for VideoDevice { path, name, usb_id, index } in &cameras {
        let id = usb_id.map(|(v, p)| format!(" [{v:04x}:{p:04x}]")).unwrap_or_default();
        let role = if *index == 0 { "capture" } else { "metadata" };
        let gelsight =
            if cameras.iter().any(|c| &c.path == path && c.is_gelsight()) { "  <- GelSight Mini" } else { "" };
        println!("  {} \"{name}\"{id} ({role}){gelsight}", path.display());
    }
    if !cfg!(feature = "gelsight") {
        println!("  (this build has no GelSight capture: build with --features gelsight)");
    }
    print!("{}", input_devices(&trigger, &sixthfinger::trigger::device::input_devices()));
    Ok(())
}

/// The input devices, and which one `[trigger]` takes as the patient's button.
fn input_devices(trigger: &sixthfinger::trigger::Config, all: &[sixthfinger::trigger::device::InputDevice]) -> String {
    use std::fmt::Write;
    let mut out = String::from("Input devices (the patient's button, [trigger]):\n");
    if all.is_empty() {
        out +=
            "  none can be opened under /dev/input: is the button plugged in, and is this user in the `input` group?\n";
    }
    let chosen = sixthfinger::trigger::device::choose(trigger, all);
    for d in all {
        let mark = if chosen.as_ref().is_ok_and(|c| c.path == d.path) { "  <- the patient's button" } else { "" };
        let _ = writeln!(out, "  {}{mark}", d.describe());
    }
    match (trigger.device.trim(), chosen) {
        ("", _) => out += "  [trigger] device is empty: no button is used\n",
        (_, Err(why)) => {
            let _ = writeln!(out, "  [trigger] device = {:?}, key = {:?}: {why}", trigger.device, trigger.key);
        }
        (_, Ok(_)) => {}
    }
    out
}

fn import(dataset: &std::path::Path, out: &std::path::Path) -> anyhow::Result<()> {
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

fn eval(command: EvalCommand) -> anyhow::Result<()> {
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
        eprintln!(
            "real sensor path over {} frames: {:.0} kB MJPEG, transfer {:.1} ms, decode {:.1} ms (p99 {:.1}), \
             rating {:.1} ms (p99 {:.1}) (medians)",
            p.frames,
            p.jpeg_kb_median,
            p.transfer_ms_median,
            p.decode_ms_median,
            p.decode_ms_p99,
            p.rating_ms_median,
            p.rating_ms_p99
        );
    }
    write_json(&r, &args.json)
}

fn sim_servo(id: u8) -> anyhow::Result<()> {
    use sixthfinger::servo::mx64::TendonRange;
    use sixthfinger::sim::{mx64::VirtualMx64, pty::PtyServo, Sim};
    use std::io::Write;
    let sim = Sim::new(&sixthfinger::sim::Config::default(), std::time::Instant::now());
    let servo = PtyServo::spawn(VirtualMx64::new(sim.clone(), id, TendonRange::default()), sim)
        .context("cannot open a pseudo-terminal for the virtual servo")?;
    println!("{}", servo.path().display());
    std::io::stdout().flush()?;
    eprintln!("virtual MX-64(2.0), model 311, ID {id}, on {} (Ctrl-C stops it)", servo.path().display());
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(wait_for_signal());
    Ok(())
}

/// SIGINT (Ctrl-C) or SIGTERM (systemd stop).
async fn wait_for_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).expect("SIGTERM handler");
        tokio::select! {
            _ = ctrl_c => {},
            _ = term.recv() => {},
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}
