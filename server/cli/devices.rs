//! `sixthfinger devices` and `sixthfinger sim servo`: what is plugged in (serial ports and
//! their servos, cameras, input devices), and the virtual MX-64 on a pseudo-terminal.

use anyhow::Context;
use clap::Subcommand;
use sixthfinger::config::Config;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum SimCommand {
    /// A virtual MX-64(2.0) on a pseudo-terminal. Prints the device path (e.g. /dev/pts/3) on the
    /// first line of stdout and serves Protocol 2.0 until killed; point ROBOTIS's SDK or
    /// DYNAMIXEL Wizard at that path (any baud rate).
    Servo {
        /// The servo's ID.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(0..=252))]
        id: u8,
    },
}

pub fn devices(
    config: Option<PathBuf>,
    only_port: Option<String>,
    baud: Option<u32>,
    no_scan: bool,
) -> anyhow::Result<()> {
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

pub fn sim_servo(id: u8) -> anyhow::Result<()> {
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
    runtime.block_on(crate::wait_for_signal());
    Ok(())
}
