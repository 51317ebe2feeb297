//! The patient's button: a USB push button or foot switch (Linux presents both as a keyboard or
//! a joystick) that starts and releases the grasp, as the paper's trigger does.
//!
//! A thread of its own reads the button's key events ([`ButtonSource`]: the real device through
//! evdev, the simulator's virtual button, or a recorded `evtest` transcript), turns them into
//! presses ([`Presses`]: debounced, a click or a long press) and sends each press to the control
//! thread like any other client. The control thread decides what a press does from its own
//! state: a click starts a grasp when idle and releases one that closes or holds; a long press
//! releases at once; nothing happens during a fault or while the button is switched off. The
//! button needs no login and no control lease, and can do nothing else.

pub mod device;
pub mod transcript;

/// A press and the button's link are the control thread's vocabulary: the button is one of its
/// clients.
pub use crate::control::messages::{ButtonLink as Link, ButtonPress as Press};
use crate::control::messages::{ButtonOutcome, Command};
use crate::control::ControlHandle;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// `[trigger]`: which input device is the patient's button, and how presses are told apart.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// `"auto"` (the first device that reports `key` and is not a whole keyboard), a piece of the
    /// device's name, its USB id (`"413d:2107"`), a path (`/dev/input/event5`), or `""` for no
    /// button. The simulator has a virtual button instead.
    pub device: String,
    /// The key the button sends: a Linux key name (`KEY_SPACE`, `BTN_0`, `KEY_B`) or its code.
    pub key: String,
    /// A press held this long releases the grasp at once, ms.
    pub long_press_ms: u32,
    /// A change of the key must hold this long to count (contact bounce), ms.
    pub debounce_ms: u32,
    /// A recorded button session (`evtest`'s output, see `transcript.rs`) played as the button,
    /// at its own pace, in place of any device or the simulator's virtual button: for tests
    /// and demonstrations. Relative paths are inside `server.data_dir`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replay: Option<std::path::PathBuf>,
}

impl Default for Config {
    fn default() -> Self {
        Config { device: "auto".into(), key: "KEY_SPACE".into(), long_press_ms: 2000, debounce_ms: 30, replay: None }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), crate::validate::Invalid> {
        use crate::validate::{in_range, Invalid};
        device::key_code(&self.key).map_err(|why| Invalid::new("key", &self.key, why))?;
        in_range("long_press_ms", self.long_press_ms, 300, 10_000)?;
        in_range("debounce_ms", self.debounce_ms, 1, 200)?;
        if self.debounce_ms * 4 > self.long_press_ms {
            let why = format!("must be under a quarter of long_press_ms ({})", self.long_press_ms);
            return Err(Invalid::new("debounce_ms", self.debounce_ms, why));
        }
        Ok(())
    }

    /// With a real finger, the button must be named by what a stranger's device cannot take by
    /// merely being plugged in or calling itself a button: its USB id or its path (best a
    /// `/dev/input/by-path/…` one, which is the USB port it is plugged into). `"auto"` and name
    /// pieces stay for the simulator.
    pub fn validate_named(&self) -> Result<(), crate::validate::Invalid> {
        let d = self.device.trim();
        let usb_id = d.len() == 9
            && d.as_bytes()[4] == b':'
            && d.split(':').all(|half| half.len() == 4 && half.chars().all(|c| c.is_ascii_hexdigit()));
        if d.is_empty() || usb_id || d.starts_with("/dev/") {
            return Ok(());
        }
        Err(crate::validate::Invalid::new(
            "device",
            format!("\"{}\"", self.device),
            "on a real finger the patient's button must be named by its USB id (\"413d:2107\") or its path \
             (/dev/input/by-path/…, the USB port it is plugged into), so that no other device can become it: \
             `sixthfinger devices` lists both; \"\" for no button",
        ))
    }

    pub fn presses(&self) -> Presses {
        Presses::new(Duration::from_millis(self.debounce_ms as u64), Duration::from_millis(self.long_press_ms as u64))
    }
}

/// The button's key as the debouncer sees it: each change must hold for `debounce` before it
/// counts; a press that counts is a click when let go before `long`, a long press when held
/// that long. Times come from the events, so a recorded stream replays exactly.
#[derive(Clone, Debug)]
pub struct Presses {
    debounce: Duration,
    long: Duration,
    /// The key as last reported, and since when.
    raw: bool,
    raw_since: Option<Instant>,
    /// The key as it counts.
    down: bool,
    down_since: Option<Instant>,
    long_reported: bool,
}

impl Presses {
    pub fn new(debounce: Duration, long: Duration) -> Presses {
        Presses { debounce, long, raw: false, raw_since: None, down: false, down_since: None, long_reported: false }
    }

    /// The next time something can happen without a new event: a change that has held long
    /// enough, or a press that has become long.
    pub fn deadline(&self) -> Option<Instant> {
        let settle = self.raw_since.filter(|_| self.raw != self.down).map(|t| t + self.debounce);
        let long = self.down_since.filter(|_| self.down && !self.long_reported).map(|t| t + self.long);
        settle.into_iter().chain(long).min()
    }

    /// The key went down (`true`) or up at `at`; auto-repeats are not changes. Each press
    /// comes with when it became one.
    pub fn key(&mut self, at: Instant, down: bool) -> Vec<(Instant, Press)> {
        let mut presses = self.advance(at);
        if down != self.raw {
            self.raw = down;
            self.raw_since = Some(at);
        }
        presses.extend(self.advance(at));
        presses
    }

    /// Everything due by `now`, in order.
    pub fn advance(&mut self, now: Instant) -> Vec<(Instant, Press)> {
        let mut presses = Vec::new();
        while let Some(due) = self.deadline().filter(|&d| d <= now) {
            if self.down && !self.long_reported && self.down_since.is_some_and(|t| t + self.long == due) {
                self.long_reported = true;
                presses.push((due, Press::Long));
                continue;
            }
            // A change that held: it counts from when it happened.
            self.down = self.raw;
            if self.down {
                self.down_since = self.raw_since;
                self.long_reported = false;
            } else if !self.long_reported {
                presses.push((due, Press::Click));
            }
        }
        presses
    }

    /// The device went away: whatever press was under way never happened.
    pub fn forget(&mut self) {
        *self = Presses::new(self.debounce, self.long);
    }
}

/// What a button source has next.
#[derive(Clone, Debug, PartialEq)]
pub enum Next {
    /// The button's key went down or up.
    Key { at: Instant, down: bool },
    /// Nothing until the deadline asked for, which is now `now`.
    Quiet { now: Instant },
    /// A button was found and opened (named as Linux names it).
    Plugged { name: String },
    /// The button went away, or none is there: why, in words for the dashboard.
    Unplugged { why: String },
    /// The source has no more (a recorded stream at its end).
    Closed,
}

/// Where the button's key events come from. One call waits until an event or `deadline`.
pub trait ButtonSource: Send {
    fn next(&mut self, deadline: Instant) -> Next;
    /// The source's clock (the recorded one for a transcript).
    fn now(&self) -> Instant;
}

/// Whatever acts on the presses and on the button coming and going.
pub trait ButtonSink {
    /// A press, and when it became one (on the source's clock).
    fn press(&mut self, at: Instant, press: Press);
    fn link(&mut self, link: Link);
}

/// Reads `source` until it closes or `stop` turns true, handing every press and every change of
/// the link to `sink`.
pub fn run(source: &mut dyn ButtonSource, presses: &mut Presses, sink: &mut dyn ButtonSink, stop: &AtomicBool) {
    // The stop flag is looked at least this often.
    const LOOK: Duration = Duration::from_millis(200);
    while !stop.load(Ordering::Relaxed) {
        let cap = source.now() + LOOK;
        let deadline = presses.deadline().map_or(cap, |d| d.min(cap));
        match source.next(deadline) {
            Next::Key { at, down } => presses.key(at, down).into_iter().for_each(|(at, p)| sink.press(at, p)),
            Next::Quiet { now } => presses.advance(now).into_iter().for_each(|(at, p)| sink.press(at, p)),
            Next::Plugged { name } => sink.link(Link { connected: true, detail: name, changed_from: None }),
            Next::Unplugged { why } => {
                presses.forget();
                sink.link(Link { connected: false, detail: why, changed_from: None });
            }
            Next::Closed => break,
        }
    }
}

/// The button's thread: presses go to the control thread; the grasps a press starts or
/// releases are written to the audit log.
pub struct ButtonThread {
    stop: Arc<AtomicBool>,
    join: Option<std::thread::JoinHandle<()>>,
}

impl ButtonThread {
    pub fn spawn(
        mut source: Box<dyn ButtonSource>,
        config: &Config,
        short_time_slice: bool,
        control: ControlHandle,
        audit: crate::auth::audit::AuditLog,
        runtime: tokio::runtime::Handle,
        audit_links: bool,
    ) -> std::io::Result<ButtonThread> {
        let stop = Arc::new(AtomicBool::new(false));
        let mut presses = config.presses();
        let flag = stop.clone();
        let join = std::thread::Builder::new().name("button".into()).spawn(move || {
            if short_time_slice {
                crate::os::wakeup::shorten_slice("button");
            }
            let mut sink = ControlSink {
                control,
                audit,
                runtime,
                device: String::new(),
                first: None,
                connected: None,
                audit_links,
            };
            run(source.as_mut(), &mut presses, &mut sink, &flag);
        })?;
        Ok(ButtonThread { stop, join: Some(join) })
    }
}

impl Drop for ButtonThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(j) = self.join.take() {
            let _ = j.join();
        }
    }
}

struct ControlSink {
    control: ControlHandle,
    audit: crate::auth::audit::AuditLog,
    runtime: tokio::runtime::Handle,
    device: String,
    /// The first device that was the button, by [`identity`].
    first: Option<String>,
    /// Whether the button was there at the last change.
    connected: Option<bool>,
    /// Plugs, unplugs and changes of the device go to the audit log (a real input device's).
    audit_links: bool,
}

/// A device as the button's description names it, without its `/dev/input/eventN` path, which
/// changes from one plug to the next.
fn identity(detail: &str) -> &str {
    match detail.split_once(' ') {
        Some((path, rest)) if path.starts_with("/dev/") => rest,
        _ => detail,
    }
}

impl ControlSink {
    /// Sends a command, trying again for a while if the control thread's queue is full (a flood
    /// of API commands must not swallow the patient's press).
    fn send<T>(&self, make: impl Fn(crate::control::messages::Reply<T>) -> Command) -> Option<T> {
        use crate::control::messages::ControlError;
        for _ in 0..50 {
            match self.runtime.block_on(self.control.request(&make)) {
                Ok(answer) => return Some(answer),
                Err(ControlError::Busy) => std::thread::sleep(Duration::from_millis(10)),
                Err(e) => {
                    tracing::error!("the patient's button could not reach the control thread: {e}");
                    return None;
                }
            }
        }
        tracing::error!("the control thread stayed busy for 0.5 s; a press of the patient's button was lost");
        None
    }
}

impl ButtonSink for ControlSink {
    fn press(&mut self, _at: Instant, press: Press) {
        let Some(outcome) = self.send(|reply| Command::Button { press, reply }) else { return };
        tracing::info!("patient's button: {press:?}: {outcome}");
        let action = match outcome {
            ButtonOutcome::Started(_) => "grasp start",
            ButtonOutcome::Released(_) => "grasp release",
            ButtonOutcome::Ignored(_) => return,
        };
        self.audit.record(crate::auth::audit_chain::NewAudit {
            actor: "patient's button".into(),
            role: None,
            address: self.device.clone(),
            action: action.into(),
            detail: outcome.to_string(),
            status: None,
        });
    }

    fn link(&mut self, mut link: Link) {
        if link.connected {
            tracing::info!("patient's button connected: {}", link.detail);
            self.device = link.detail.clone();
            let now = identity(&link.detail).to_string();
            match &self.first {
                None => self.first = Some(now),
                Some(first) if *first != now => {
                    tracing::warn!("a different device is now the patient's button: {} (was {first})", link.detail);
                    link.changed_from = Some(first.clone());
                }
                Some(_) => {}
            }
        } else {
            tracing::warn!("patient's button not connected: {}", link.detail);
        }
        if self.audit_links && self.connected != Some(link.connected) {
            self.connected = Some(link.connected);
            let (action, detail) = match (&link.changed_from, link.connected) {
                (Some(was), _) => ("button changed", format!("{} became the button in place of {was}", link.detail)),
                (None, true) => ("button plugged", link.detail.clone()),
                (None, false) => ("button unplugged", link.detail.clone()),
            };
            self.audit.record(crate::auth::audit_chain::NewAudit {
                actor: "patient's button".into(),
                role: None,
                address: "-".into(),
                action: action.into(),
                detail,
                status: None,
            });
        }
        self.send(|reply| Command::ButtonLink { link: link.clone(), reply });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_real_fingers_button_is_named_by_usb_id_or_path() {
        let named = |device: &str| Config { device: device.into(), ..Config::default() }.validate_named();
        for ok in ["", "3553:b001", "/dev/input/by-path/pci-0000:00:14.0-usb-0:2:1.0-event", "/dev/input/event5"] {
            assert!(named(ok).is_ok(), "{ok:?}");
        }
        for refused in ["auto", "footswitch", "3553:b0011", "g553:b001", "input/event5"] {
            let e = named(refused).unwrap_err();
            assert_eq!(e.key, "device", "{refused:?}");
        }
    }

    #[test]
    fn a_buttons_identity_leaves_out_its_event_path() {
        let a = "/dev/input/event5 \"PCsensor FootSwitch\" [3553:b001]: keys KEY_SPACE";
        let b = "/dev/input/event7 \"PCsensor FootSwitch\" [3553:b001]: keys KEY_SPACE";
        assert_eq!(identity(a), identity(b), "the same switch plugged again");
        assert_ne!(identity(a), identity("/dev/input/event5 \"Presenter\" [1234:5678]: keys KEY_SPACE"));
        assert_eq!(identity("simulator's virtual button"), "simulator's virtual button");
    }

    fn ms(base: Instant, t: u64) -> Instant {
        base + Duration::from_millis(t)
    }

    fn presses() -> Presses {
        Presses::new(Duration::from_millis(30), Duration::from_millis(2000))
    }

    fn only(got: Vec<(Instant, Press)>) -> Vec<Press> {
        got.into_iter().map(|(_, p)| p).collect()
    }

    #[test]
    fn a_bouncing_press_is_one_click() {
        let (t0, mut p) = (Instant::now(), presses());
        let mut got = Vec::new();
        for (t, down) in
            [(0, true), (3, false), (6, true), (9, false), (12, true), (150, false), (152, true), (155, false)]
        {
            got.extend(p.key(ms(t0, t), down));
        }
        got.extend(p.advance(ms(t0, 400)));
        assert_eq!(got, [(ms(t0, 185), Press::Click)], "a click once the last let-go has held");
    }

    #[test]
    fn a_change_shorter_than_the_debounce_never_counts() {
        let (t0, mut p) = (Instant::now(), presses());
        let mut got = p.key(ms(t0, 0), true);
        got.extend(p.key(ms(t0, 20), false));
        got.extend(p.advance(ms(t0, 5000)));
        assert!(got.is_empty(), "{got:?}");
    }

    #[test]
    fn a_held_press_is_long_once_at_the_long_press_time_and_no_click_after() {
        let (t0, mut p) = (Instant::now(), presses());
        let mut got = p.key(ms(t0, 0), true);
        assert_eq!(p.deadline(), Some(ms(t0, 30)));
        got.extend(p.advance(ms(t0, 30)));
        assert_eq!(p.deadline(), Some(ms(t0, 2000)), "long from when the key went down");
        assert!(p.advance(ms(t0, 1999)).is_empty());
        got.extend(p.advance(ms(t0, 2000)));
        got.extend(p.key(ms(t0, 2500), true));
        got.extend(p.key(ms(t0, 3000), false));
        got.extend(p.advance(ms(t0, 4000)));
        assert_eq!(got, [(ms(t0, 2000), Press::Long)]);
    }

    #[test]
    fn a_late_look_finds_what_came_due_in_order() {
        let (t0, mut p) = (Instant::now(), presses());
        p.key(ms(t0, 0), true);
        // Looked at only when the let-go came: the long press came first, at its time, so the
        // let-go is no click.
        let mut got = p.key(ms(t0, 2500), false);
        got.extend(p.advance(ms(t0, 9000)));
        assert_eq!(got, [(ms(t0, 2000), Press::Long)]);
        p.key(ms(t0, 10_000), true);
        p.key(ms(t0, 10_100), false);
        assert_eq!(only(p.advance(ms(t0, 10_200))), [Press::Click]);
    }

    #[test]
    fn an_unplug_forgets_the_press_under_way() {
        let (t0, mut p) = (Instant::now(), presses());
        p.key(ms(t0, 0), true);
        p.advance(ms(t0, 100));
        p.forget();
        assert_eq!(p.deadline(), None);
        assert!(p.advance(ms(t0, 5000)).is_empty());
    }
}
