//! Wiring: opens the database, builds the devices the config names, starts the control thread,
//! the recorder, the JPEG encoder and the HTTP server — and stops them in the safe order.

use crate::api::access::{Access, FirstRun};
use crate::api::{self, stream, AppState};
use crate::auth::{self, lease::Lease, limits::SignInLimits};
use crate::config::{Config, SensorKind, ServoKind};
use crate::control::trial_recording::TrialRecorder;
use crate::control::{self, ControlSetup, Hardware};
use crate::perception::detector_set::InForce;
use crate::sensor::TactileSource;
use crate::servo::bus::{Bus, SerialPort};
use crate::servo::finger::Mx64Finger;
use crate::servo::FingerActuator;
use crate::sim::{mx64::VirtualMx64, pty::PtyServo, tactile::sim_source, Sim};
use crate::store::{recorder, Store};
use crate::supervisor;
use anyhow::Context;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{oneshot, watch};
use tokio::task::JoinHandle;

/// A running service.
pub struct Running {
    pub addr: SocketAddr,
    /// Resolves if the control thread stops by itself (it panicked).
    control_stopped: Option<oneshot::Receiver<()>>,
    /// The dashboard's address: `http://` or, under TLS, `https://`, with a name it answers to.
    pub url: String,
    /// While no account exists: the one-time link that creates the first admin and signs them in
    /// (from this PC only, for [`FirstRun::LIFETIME`]).
    pub first_run_link: Option<String>,
    /// Under systemd: the file (0600, in the data dir) that holds the link instead of the log.
    pub first_run_file: Option<std::path::PathBuf>,
    shutdown: oneshot::Sender<()>,
    task: JoinHandle<anyhow::Result<()>>,
}

impl Running {
    /// Stops the service: viewers are closed, the control thread finishes its tick and leaves the
    /// finger safe, every pending record is written, and the database is closed.
    pub async fn stop(self) -> anyhow::Result<()> {
        supervisor::notify("STOPPING=1");
        let _ = self.shutdown.send(());
        self.task.await.context("the server task panicked")?
    }

    /// Waits until the control thread stops by itself: it died (its `Drop` has turned the
    /// torque off), and the service must end with an error so that its supervisor restarts it.
    pub async fn control_stopped(&mut self) {
        match self.control_stopped.take() {
            Some(rx) => {
                let _ = rx.await;
            }
            None => std::future::pending().await,
        }
    }
}

/// USB latency of a serial port: the FTDI latency timer where there is one (the U2D2), else
/// none (a pty). Warns with the fix when the timer is not 1 ms.
fn port_latency(port: &str) -> Duration {
    let tty = std::path::Path::new(port).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    match crate::servo::discovery::latency_timer_ms(std::path::Path::new("/sys"), &tty) {
        Some(ms) => {
            if ms != 1 {
                tracing::warn!(
                    "the FTDI latency timer of {port} is {ms} ms, which delays every servo answer: \
                     `echo 1 | sudo tee /sys/bus/usb-serial/devices/{tty}/latency_timer`, or install \
                     deploy/99-u2d2.rules to make it permanent"
                );
            }
            Duration::from_millis(ms)
        }
        None => Duration::ZERO,
    }
}

fn open_servo(
    config: &Config,
    path: &str,
    baud: u32,
    allowance: Duration,
    watchdog: Duration,
) -> anyhow::Result<Box<dyn FingerActuator>> {
    let port = SerialPort::open(path, baud)?;
    let bus = Bus::new(port, port_latency(path)).with_allowance(allowance);
    let s = &config.servo;
    let finger = Mx64Finger::init(bus, s.id, s.range(), config.safety.hard_max_current_ma, s.profile())
        .and_then(|f| f.with_bus_watchdog(watchdog))
        .with_context(|| format!("cannot set up the MX-64 (ID {}) on {path}", s.id))?;
    Ok(Box::new(finger))
}

/// Time the virtual MX-64 may take to answer.
const VIRTUAL_SERVO_ALLOWANCE: Duration = Duration::from_millis(50);

/// The time a servo on `port` may take to answer. A pseudo-terminal's other end is a program on
/// this host (`sixthfinger sim servo`, or a bridge such as socat to a servo elsewhere), which a
/// busy host schedules late, so it gets the virtual servo's allowance; a serial port gets a
/// real servo's.
fn answer_allowance(port: &str) -> Duration {
    let path = std::fs::canonicalize(port).unwrap_or_else(|_| port.into());
    if path.starts_with("/dev/pts") {
        VIRTUAL_SERVO_ALLOWANCE
    } else {
        Bus::<SerialPort>::SERVO_ALLOWANCE
    }
}

/// The in-process virtual MX-64's Bus Watchdog. It dies with the service, so the watchdog guards
/// nothing there; it is armed all the same, so the simulated mode runs the real sequence, but
/// long enough that a busy host's scheduling never fires it.
const VIRTUAL_SERVO_WATCHDOG: Duration = Duration::from_secs(1);

/// The patient's button's thread: a recorded session where `[trigger] replay` names one, else
/// the simulator's virtual button where the servo is simulated, else the input device
/// `[trigger] device` names (none when it is empty).
fn start_button(
    config: &crate::trigger::Config,
    data_dir: &std::path::Path,
    simulated: bool,
    short_time_slice: bool,
    control: &control::ControlHandle,
    access: &Access,
) -> anyhow::Result<(Option<crate::trigger::ButtonThread>, Option<crate::sim::button::VirtualButtonHandle>)> {
    let (source, handle): (Box<dyn crate::trigger::ButtonSource>, _) = if let Some(path) = &config.replay {
        let path = data_dir.join(path);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read the button session [trigger] replay = {}", path.display()))?;
        let key = crate::trigger::device::key_code(&config.key).map_err(anyhow::Error::msg)?;
        let session = crate::trigger::transcript::Transcript::parse(&text, key)
            .map_err(|why| anyhow::anyhow!("[trigger] replay = {}: {why}", path.display()))?;
        (Box::new(session.paced()), None)
    } else if simulated {
        let (button, handle) = crate::sim::button::virtual_button();
        (Box::new(button), Some(handle))
    } else if config.device.trim().is_empty() {
        return Ok((None, None));
    } else {
        (Box::new(crate::trigger::device::EvdevButton::new(config).map_err(anyhow::Error::msg)?), None)
    };
    // A real input device's plugs and unplugs are audited; a replay's or the simulator's are not.
    let real_device = config.replay.is_none() && !simulated;
    let runtime = tokio::runtime::Handle::current();
    let thread = crate::trigger::ButtonThread::spawn(
        source,
        config,
        short_time_slice,
        control.clone(),
        access.audit.clone(),
        runtime,
        real_device,
    )
    .context("cannot start the patient's button's thread")?;
    Ok((Some(thread), handle))
}

/// The simulator, where anything is simulated: the handle the API's test hooks use, and the
/// virtual MX-64, which must outlive the driver that talks to it.
struct Simulator {
    sim: Sim,
    _servo: Option<PtyServo>,
}

fn build_hardware(config: &Config) -> anyhow::Result<(Hardware, Option<Simulator>)> {
    let simulated = config.hardware.sensor == SensorKind::Sim || config.hardware.servo == ServoKind::Sim;
    let sim = simulated.then(|| Sim::new(&config.sim, Instant::now()));
    let source: Box<dyn TactileSource> = match (config.hardware.sensor, &sim) {
        (SensorKind::Sim, Some(sim)) => Box::new(sim_source(sim.clone(), &config.sim)),
        (SensorKind::Sim, None) => unreachable!("a simulated sensor makes a simulator"),
        (SensorKind::Replay, _) => Box::new(config.replay.open().context("cannot open the replay recording")?),
        #[cfg(feature = "gelsight")]
        (SensorKind::Gelsight, _) => Box::new(crate::sensor::gelsight::source(&config.gelsight)),
        #[cfg(not(feature = "gelsight"))]
        (SensorKind::Gelsight, _) => unreachable!("refused by Config::validate"),
    };
    let (actuator, virtual_servo) = match (config.hardware.servo, &sim) {
        // The simulated mode runs the real driver against a virtual MX-64 on a pty.
        (ServoKind::Sim, Some(sim)) => {
            let device = VirtualMx64::new(sim.clone(), config.servo.id, config.servo.range());
            let servo = PtyServo::spawn(device, sim.clone()).context("cannot start the virtual MX-64")?;
            let path = servo.path().to_string_lossy().into_owned();
            // The virtual servo is a thread of this process: give it the time a busy host may
            // take to schedule it, rather than fault on a late answer.
            (open_servo(config, &path, 1_000_000, VIRTUAL_SERVO_ALLOWANCE, VIRTUAL_SERVO_WATCHDOG)?, Some(servo))
        }
        (ServoKind::Sim, None) => unreachable!("a simulated servo makes a simulator"),
        (ServoKind::Mx64, _) => {
            let (port, baud, watchdog) = (&config.servo.port, config.servo.baud, config.servo.bus_watchdog());
            (open_servo(config, port, baud, answer_allowance(port), watchdog)?, None)
        }
    };
    let simulator = sim.map(|sim| Simulator { sim, _servo: virtual_servo });
    #[cfg(feature = "fault-injection")]
    let actuator = fault_injection::panic_after(actuator);
    Ok((Hardware { source, actuator }, simulator))
}

/// The detectors of `perception.detector`, built once at start-up, before the control thread
/// starts: a missing or broken model file stops the service at once. Logs which run.
pub fn build_perception(config: &Config) -> anyhow::Result<InForce> {
    let in_force = config.perception.build(config.real_gel())?;
    let s = &in_force.status;
    let files: Vec<String> = s.provenance.models.iter().map(|m| format!("{} {}", m.file, &m.sha256[..12])).collect();
    tracing::info!(
        "perception: `{}` detectors (perception.detector = \"{}\"): touch {}, slip {}{}{}",
        s.provenance.set,
        s.choice,
        s.provenance.touch,
        s.provenance.slip,
        if files.is_empty() { "" } else { "; models " },
        files.join(", ")
    );
    if let Some(alarm) = s.alarm {
        tracing::warn!("perception: {alarm}");
    }
    Ok(in_force)
}

/// The file in the data dir that holds the first-run link under systemd.
pub const FIRST_RUN_FILE: &str = "first-run-link";

/// Validates `config` and starts everything; returns once the server listens.
pub async fn start(config: Config) -> anyhow::Result<Running> {
    config.validate()?;
    crate::private_files::restrict_umask();
    let tls = match (&config.server.tls_cert, &config.server.tls_key) {
        (Some(cert), Some(key)) => Some(crate::http::tls_config(cert, key)?),
        _ => None,
    };
    // The servo first: its set-up turns the torque off before anything else can fail or wait,
    // so a finger left closed by a killed or hung run opens by its own elasticity.
    let (hardware, simulator) = build_hardware(&config)?;
    let InForce { perception, status: detectors } = build_perception(&config)?;
    let db_path = config.database_path();
    let store = Store::open(&db_path)
        .await
        .with_context(|| format!("cannot open the database {}", db_path.display()))?
        .with(&config.store);
    // Made by an older version, or by hand, under a wider umask: narrowed to the service's user.
    for path in [config.server.data_dir.as_path(), db_path.as_path()] {
        if let Err(e) = crate::private_files::narrow(path) {
            tracing::warn!("cannot make {} private to this user: {e}", path.display());
        }
    }
    let hard_max = config.safety.hard_max_current_ma;
    let settings = match store.load_settings().await? {
        Some(saved) => match saved.validate(hard_max) {
            Ok(()) => saved,
            Err(e) => {
                tracing::warn!(
                    "saved grasp settings no longer fit this config ({e}); using the config's [grasp] values"
                );
                config.grasp.clone()
            }
        },
        None => config.grasp.clone(),
    };
    let (records_tx, records_rx) = crate::domain::trial::RecordQueue::new(crate::domain::trial::RECORD_QUEUE);
    let control = control::spawn(ControlSetup {
        hardware,
        perception,
        settings,
        config: config.control.clone(),
        next_grasp_id: store
            .next_grasp_id()
            .await?
            .max(crate::control::trial_recording::next_grasp_id_after(&config.recordings_path())),
        records: records_tx,
        recorder: match config.recording.enabled {
            true => Some(TrialRecorder::spawn(config.recordings_path(), &config.recording).with_context(|| {
                format!("cannot create the recordings folder {}", config.recordings_path().display())
            })?),
            false => None,
        },
        clock: Default::default(),
    })
    .context("cannot start the control thread")?;
    let handle = control.handle.clone();
    let (stopped_tx, stopped_rx) = oneshot::channel();
    let mut telemetry = handle.telemetry.clone();
    tokio::spawn(async move {
        // The thread publishes every tick; the channel closes when the thread ends.
        while telemetry.changed().await.is_ok() {}
        let _ = stopped_tx.send(());
    });
    let ticks = handle.telemetry.clone();
    // Ready means the sensor delivers: a script's first start must not race the first frame.
    let mut frames = handle.frames.clone();
    if tokio::time::timeout(Duration::from_secs(3), frames.wait_for(|f| f.is_some())).await.is_err() {
        tracing::warn!("no tactile frame within 3 s of start-up; grasps are refused until frames arrive");
    }
    let recorder = tokio::spawn(recorder::run(store.clone(), records_rx, handle.events.clone(), handle.epoch));
    let (stop_viewers, viewers_stop) = watch::channel(false);
    let accounts = crate::auth::Accounts::of(&store);
    // Nobody can sign in yet: a one-time link creates the first admin.
    let first_run = (accounts.user_count().await? == 0).then(|| auth::new_secret(""));
    let first_run_state = Arc::new(Mutex::new(first_run.as_deref().map(|secret| FirstRun {
        digest: auth::digest(secret),
        expires: Instant::now() + FirstRun::LIFETIME,
        file: None,
    })));
    let access = Access {
        audit: auth::audit::AuditLog::spawn(accounts.clone()),
        accounts,
        lease: Lease::default(),
        limits: SignInLimits::new(&config.auth),
        idle: config.auth.idle(),
        secure_cookies: config.server.tls_cert.is_some(),
        first_run: first_run_state.clone(),
    };
    // The simulated world (load, slip, the virtual button) is the API's to change only where no
    // real actuator moves: with a real MX-64 a faked pour or press would move a real finger.
    let world = simulator.as_ref().filter(|_| config.hardware.servo == ServoKind::Sim).map(|s| s.sim.clone());
    let (button, virtual_button) = start_button(
        &config.trigger,
        &config.server.data_dir,
        world.is_some(),
        config.control.short_time_slice,
        &handle,
        &access,
    )?;
    let state = AppState {
        frames: stream::spawn_encoder(handle.frames.clone(), config.stream.jpeg_quality),
        control: handle,
        store: store.clone(),
        hard_max_current: hard_max,
        stream: config.stream.clone(),
        sim: world,
        settings_edit: Arc::new(tokio::sync::Mutex::new(())),
        shutdown: viewers_stop,
        recordings: config.recording.enabled.then(|| config.recordings_path()),
        hosts: api::guard::Hosts::new(config.server.bind.ip(), &config.server.hosts),
        access,
        limits: config.http.clone(),
        button: virtual_button,
        detectors: Arc::new(detectors),
    };
    let router = api::app(state, config.server.static_dir.clone());
    let bind = config.server.bind;
    let listener = match std::net::TcpListener::bind(bind) {
        Ok(l) => l,
        Err(e) => {
            tokio::task::spawn_blocking(move || control.stop()).await?;
            return Err(e).with_context(|| {
                format!("cannot listen on {bind}: is another sixthfinger running? choose another address with --bind")
            });
        }
    };
    let addr = listener.local_addr()?;
    let host = match bind.ip() {
        ip if ip.is_unspecified() => config.server.hosts[0].clone(),
        std::net::IpAddr::V6(ip) => format!("[{ip}]"),
        ip => ip.to_string(),
    };
    let url = format!("{}://{host}:{}", if tls.is_some() { "https" } else { "http" }, addr.port());
    let first_run_link = first_run.map(|secret| format!("{url}/first-run?token={secret}"));
    // Under systemd standard output is the journal, which others may read: the link goes to a
    // file only the service's user can read, and the log names the file.
    let first_run_file = match &first_run_link {
        Some(link) if supervisor::under_systemd() => {
            let file = config.server.data_dir.join(FIRST_RUN_FILE);
            crate::private_files::write_private(&file, format!("{link}\n").as_bytes())
                .with_context(|| format!("cannot write the first-run link to {}", file.display()))?;
            if let Some(f) = first_run_state.lock().unwrap_or_else(|e| e.into_inner()).as_mut() {
                f.file = Some(file.clone());
            }
            Some(file)
        }
        _ => None,
    };
    tracing::info!("dashboard on {url}/ (database {})", db_path.display());
    let handle = axum_server::Handle::new();
    let serving = tokio::spawn(crate::http::serve(listener, router, tls, config.http.clone(), handle.clone()));
    supervisor::notify("READY=1");
    if let Some(period) = supervisor::watchdog_period() {
        tokio::spawn(supervisor::feed_watchdog(period, ticks));
    }
    let (shutdown, shutdown_rx) = oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        let _ = shutdown_rx.await;
        tracing::info!("shutting down");
        stop_viewers.send_replace(true);
        // Open WebSockets were told to close; do not wait on a client that ignores it.
        handle.graceful_shutdown(Some(Duration::from_secs(5)));
        serving.await.context("the HTTP server task panicked")?.context("the HTTP server failed")?;
        // The button's thread sends to the control thread: it stops first.
        tokio::task::spawn_blocking(move || drop(button)).await?;
        tokio::task::spawn_blocking(move || control.stop()).await?;
        // The control thread has left the finger safe: its virtual servo may go now.
        drop(simulator);
        recorder.await.context("the recorder task panicked")?;
        store.close().await;
        tracing::info!("stopped cleanly");
        Ok(())
    });
    Ok(Running { addr, control_stopped: Some(stopped_rx), url, first_run_link, first_run_file, shutdown, task })
}

/// Faults that only test builds carry (feature `fault-injection`, which the tests enable).
#[cfg(feature = "fault-injection")]
mod fault_injection {
    use crate::servo::FingerActuator;
    use std::time::{Duration, Instant};

    /// `actuator`, wrapped in [`PanicAfter`] when its variable is set.
    pub(super) fn panic_after(actuator: Box<dyn FingerActuator>) -> Box<dyn FingerActuator> {
        match std::env::var(PanicAfter::VAR).ok().and_then(|ms| ms.parse().ok()) {
            Some(ms) => Box::new(PanicAfter { inner: actuator, at: Instant::now() + Duration::from_millis(ms) }),
            None => actuator,
        }
    }

    /// A test-only fault: with `SIXTHFINGER_TEST_PANIC_CONTROL_MS=N` set, the control thread panics
    /// (inside its servo read) N ms after start-up, so that a test can check that the service then
    /// ends with an error, the torque off.
    struct PanicAfter {
        inner: Box<dyn FingerActuator>,
        at: Instant,
    }

    impl PanicAfter {
        const VAR: &str = "SIXTHFINGER_TEST_PANIC_CONTROL_MS";
    }

    impl FingerActuator for PanicAfter {
        fn name(&self) -> &str {
            self.inner.name()
        }
        fn enable(&mut self) -> Result<(), crate::servo::ActuatorError> {
            self.inner.enable()
        }
        fn disable(&mut self) -> Result<(), crate::servo::ActuatorError> {
            self.inner.disable()
        }
        fn set_goal_position(&mut self, goal: crate::units::Closure) -> Result<(), crate::servo::ActuatorError> {
            self.inner.set_goal_position(goal)
        }
        fn set_goal_current(&mut self, goal: crate::units::Milliamps) -> Result<(), crate::servo::ActuatorError> {
            self.inner.set_goal_current(goal)
        }
        fn read_status(&mut self, now: Instant) -> Result<crate::servo::ActuatorStatus, crate::servo::ActuatorError> {
            if now >= self.at {
                panic!("the test fault {} fired", PanicAfter::VAR);
            }
            self.inner.read_status(now)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pty_servo_gets_the_virtual_allowance_and_a_serial_port_a_real_ones() {
        assert_eq!(answer_allowance("/dev/pts/ptmx"), VIRTUAL_SERVO_ALLOWANCE);
        // socat and the like name their pty with a link.
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join("ttyVIRT0");
        std::os::unix::fs::symlink("/dev/pts/ptmx", &link).unwrap();
        assert_eq!(answer_allowance(link.to_str().unwrap()), VIRTUAL_SERVO_ALLOWANCE);
        assert_eq!(answer_allowance("/dev/ttyUSB0"), Bus::<SerialPort>::SERVO_ALLOWANCE);
        assert_eq!(
            answer_allowance("/dev/serial/by-id/usb-FTDI_USB__-__Serial_Converter-if00-port0"),
            Bus::<SerialPort>::SERVO_ALLOWANCE
        );
    }
}
