//! The `sixthfinger` command line.

mod cli;

use cli::admin;
use cli::devices::{self, SimCommand};
use cli::eval::{self, EvalCommand};

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use sixthfinger::config::Config;
use std::net::SocketAddr;
use std::path::PathBuf;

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
        Some(Command::Sim(SimCommand::Servo { id })) => devices::sim_servo(id),
        Some(Command::Devices { config, port, baud, no_scan }) => devices::devices(config, port, baud, no_scan),
        Some(Command::Import { dataset, out }) => eval::import(&dataset, &out),
        Some(Command::Eval(e)) => eval::eval(e),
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
