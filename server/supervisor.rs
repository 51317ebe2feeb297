//! The service and its supervisor (systemd, `Type=notify`): it says when it is ready and when it
//! stops, and proves every `WatchdogSec / 2` that the control loop still ticks, so that a hung
//! service is killed and restarted. The protocol is one datagram per message to the socket in
//! `$NOTIFY_SOCKET` (sd_notify(3)); without it, as outside systemd, nothing is sent.

use std::time::Duration;
use tokio::sync::watch;

/// Whether systemd runs this process as a service (it sets `$INVOCATION_ID` for each run), so
/// that standard output goes to the journal.
pub fn under_systemd() -> bool {
    std::env::var_os("INVOCATION_ID").is_some()
}

/// Sends `state` (`READY=1`, `WATCHDOG=1`, `STOPPING=1`, `STATUS=…`) to the supervisor, if any.
pub fn notify(state: &str) {
    let Some(path) = std::env::var_os("NOTIFY_SOCKET") else { return };
    if let Err(e) = send(&path, state) {
        tracing::warn!("cannot tell the supervisor {state:?} through NOTIFY_SOCKET: {e}");
    }
}

#[cfg(unix)]
fn send(path: &std::ffi::OsStr, state: &str) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    use std::os::unix::net::UnixDatagram;
    let socket = UnixDatagram::unbound()?;
    let bytes = path.as_bytes();
    if let Some(name) = bytes.strip_prefix(b"@") {
        #[cfg(target_os = "linux")]
        {
            use std::os::linux::net::SocketAddrExt;
            let addr = std::os::unix::net::SocketAddr::from_abstract_name(name)?;
            socket.send_to_addr(state.as_bytes(), &addr)?;
            return Ok(());
        }
        #[cfg(not(target_os = "linux"))]
        return Err(std::io::Error::other(format!("abstract socket {name:?} needs Linux")));
    }
    socket.send_to(state.as_bytes(), path)?;
    Ok(())
}

#[cfg(not(unix))]
fn send(_path: &std::ffi::OsStr, _state: &str) -> std::io::Result<()> {
    Err(std::io::Error::other("sd_notify needs Unix"))
}

/// The supervisor's watchdog period (`$WATCHDOG_USEC`, for this process per `$WATCHDOG_PID`).
pub fn watchdog_period() -> Option<Duration> {
    if let Some(pid) = std::env::var("WATCHDOG_PID").ok().and_then(|p| p.parse::<u32>().ok()) {
        if pid != std::process::id() {
            return None;
        }
    }
    let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
    (usec > 0).then(|| Duration::from_micros(usec))
}

/// Feeds the supervisor's watchdog every half period while the control loop publishes new
/// telemetry (it does every tick); a stuck loop stops the feeding and the supervisor restarts
/// the service.
pub async fn feed_watchdog<T: Send + Sync + 'static>(period: Duration, mut telemetry: watch::Receiver<T>) {
    let mut every = tokio::time::interval(period / 2);
    every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        every.tick().await;
        match telemetry.has_changed() {
            Ok(true) => {
                telemetry.mark_unchanged();
                notify("WATCHDOG=1");
            }
            Ok(false) => tracing::error!(
                "the control loop has not ticked for {} ms: not feeding the supervisor's watchdog",
                (period / 2).as_millis()
            ),
            Err(_) => return,
        }
    }
}

#[cfg(all(test, unix))]
mod tests {
    #[test]
    fn a_message_reaches_the_socket_named_in_notify_socket() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let socket = std::os::unix::net::UnixDatagram::bind(&path).unwrap();
        super::send(path.as_os_str(), "READY=1").unwrap();
        let mut buf = [0u8; 64];
        let n = socket.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"READY=1");
    }
}
