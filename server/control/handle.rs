//! The control thread as the rest of the service sees it: what it starts with, how it is
//! started and stopped, and the handle through which the web side commands and watches it.

use super::messages::{Command, ControlError, Reply, Telemetry};
use super::thread::{Controller, Pace};
use super::trial_recording::TrialRecorder;
use super::Config;
use crate::clock::Clock;
use crate::domain::settings::GraspSettings;
use crate::domain::trial::Event;
use crate::perception::Perception;
use crate::sensor::{Frame, TactileSource};
use crate::servo::FingerActuator;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, oneshot, watch};

/// The devices the control thread owns.
pub struct Hardware {
    pub source: Box<dyn TactileSource>,
    pub actuator: Box<dyn FingerActuator>,
}

/// The web side's view of the control thread.
#[derive(Clone)]
pub struct ControlHandle {
    commands: SyncSender<Command>,
    /// E-stops on their own path: never behind other commands, never refused as busy. Each
    /// carries the tick under way when it was pressed.
    estops: mpsc::Sender<(u64, Reply<u64>)>,
    tick: Arc<AtomicU64>,
    pub telemetry: watch::Receiver<Telemetry>,
    pub events: broadcast::Sender<Event>,
    pub frames: watch::Receiver<Option<Arc<Frame>>>,
    /// Service start: the zero of every `t_ms`.
    pub epoch: Instant,
}

impl ControlHandle {
    /// Sends a command and waits for its answer (the thread answers within a tick or two).
    pub async fn request<T>(&self, make: impl FnOnce(Reply<T>) -> Command) -> Result<T, ControlError> {
        answer(self.send(make)?).await
    }

    /// Sends a command without waiting: its answer comes on the returned receiver.
    pub fn send<T>(
        &self,
        make: impl FnOnce(Reply<T>) -> Command,
    ) -> Result<oneshot::Receiver<Result<T, ControlError>>, ControlError> {
        let (tx, rx) = oneshot::channel();
        match self.commands.try_send(make(tx)) {
            Ok(()) => Ok(rx),
            Err(TrySendError::Full(_)) => Err(ControlError::Busy),
            Err(TrySendError::Disconnected(_)) => Err(ControlError::Stopped),
        }
    }

    /// E-stop: torque off at the thread's next look, which comes before any other command.
    /// Answers once the torque-off was written with how many ticks began from the press to the
    /// write (1: the next tick wrote it; 0: the tick under way did), or with why it could not be.
    pub async fn estop(&self) -> Result<u64, ControlError> {
        let (tx, rx) = oneshot::channel();
        let pressed_at = self.tick.load(Ordering::Acquire);
        self.estops.send((pressed_at, tx)).map_err(|_| ControlError::Stopped)?;
        answer(rx).await
    }

    /// Asks the thread to stop after its current tick.
    pub fn shutdown(&self) {
        let _ = self.commands.send(Command::Shutdown);
    }
}

/// The thread's answer to a request (it answers within a tick or two); none within 2 s, or a
/// dropped reply, means it has stopped.
async fn answer<T>(rx: oneshot::Receiver<Result<T, ControlError>>) -> Result<T, ControlError> {
    match tokio::time::timeout(Duration::from_secs(2), rx).await {
        Ok(Ok(answer)) => answer,
        Ok(Err(_)) | Err(_) => Err(ControlError::Stopped),
    }
}

/// The running control thread.
pub struct ControlThread {
    pub handle: ControlHandle,
    join: JoinHandle<()>,
}

impl ControlThread {
    /// Stops the thread and waits for it (it leaves the actuator safe).
    pub fn stop(self) {
        self.handle.shutdown();
        if self.join.join().is_err() {
            tracing::error!("the control thread panicked");
        }
    }
}

/// The control thread's ends of its channels: what it is asked, and where it publishes (none of
/// those sends can block).
pub(super) struct Channels {
    pub commands: Receiver<Command>,
    pub estops: Receiver<(u64, Reply<u64>)>,
    /// The tick under way, for the e-stops' count of ticks waited.
    pub tick: Arc<AtomicU64>,
    pub events: broadcast::Sender<Event>,
    pub frames: watch::Sender<Option<Arc<Frame>>>,
    pub telemetry: watch::Sender<Telemetry>,
}

/// Everything the control thread starts with.
pub struct ControlSetup {
    pub hardware: Hardware,
    pub perception: Perception,
    pub settings: GraspSettings,
    pub config: Config,
    /// The id the next grasp gets (one past the largest in the database).
    pub next_grasp_id: i64,
    pub records: crate::domain::trial::RecordQueue,
    /// Where each grasp's tactile recording goes; `None` records nothing.
    pub recorder: Option<TrialRecorder>,
    /// The wall clock, or the closed-loop evaluation's virtual one.
    pub clock: Clock,
}

/// The channels between a new controller and its handle.
fn connect(epoch: Instant) -> (Channels, ControlHandle) {
    let (cmd_tx, cmd_rx) = mpsc::sync_channel(64);
    let (estop_tx, estop_rx) = mpsc::channel();
    let (events, _) = broadcast::channel(256);
    let (frames_tx, frames_rx) = watch::channel(None);
    let (telemetry_tx, telemetry_rx) = watch::channel(Telemetry::default());
    let tick = Arc::new(AtomicU64::new(0));
    let channels = Channels {
        tick: tick.clone(),
        commands: cmd_rx,
        estops: estop_rx,
        events: events.clone(),
        frames: frames_tx,
        telemetry: telemetry_tx,
    };
    let handle = ControlHandle {
        commands: cmd_tx,
        estops: estop_tx,
        tick,
        telemetry: telemetry_rx,
        events,
        frames: frames_rx,
        epoch,
    };
    (channels, handle)
}

/// Starts the control thread.
pub fn spawn(setup: ControlSetup) -> std::io::Result<ControlThread> {
    let epoch = setup.clock.now();
    let (channels, handle) = connect(epoch);
    let controller = Controller::new(setup, epoch, channels, true)?;
    controller.publish();
    let join = std::thread::Builder::new().name("control".into()).spawn(move || controller.run())?;
    Ok(ControlThread { handle, join })
}

/// The control loop run by its caller, one tick at a time, on the clock of its setup: the
/// closed-loop evaluation drives it this way on a virtual clock, with the simulator's devices
/// in the same thread. Dropping it leaves the finger safe, as the thread does.
pub struct InProcess {
    controller: Controller,
    pace: Pace,
    pub handle: ControlHandle,
}

impl InProcess {
    pub fn new(setup: ControlSetup) -> InProcess {
        let epoch = setup.clock.now();
        let (channels, handle) = connect(epoch);
        let mut controller = Controller::new(setup, epoch, channels, false).expect("rating inline starts no thread");
        controller.warm_up();
        controller.publish();
        InProcess { controller, pace: Pace::new(epoch), handle }
    }

    /// One tick, then the wait for the next; false once shut down.
    pub fn cycle(&mut self) -> bool {
        self.controller.cycle(&mut self.pace)
    }
}
