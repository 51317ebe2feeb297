//! The live stream: `GET /api/v1/stream[?fps=N]` upgrades to a WebSocket that carries JSON
//! telemetry and events as text and the tactile image as binary JPEG.
//!
//! Every frame is encoded once, by one encoder task, and the same bytes go to every viewer; no
//! encoding happens while nobody watches. Each viewer has its own send loop: a slow one skips
//! frames and lagged events instead of queueing them, and one that stops reading altogether is
//! dropped after `stream.viewer_timeout_ms`. Nothing here can reach back into the control thread.

use super::access::Caller;
use super::{ApiQuery, ApiResult, AppState};
use crate::auth::Credential;
use crate::sensor::Frame;
use axum::body::Bytes;
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{close_code, CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::response::Response;
use axum::Extension;
use futures_util::{SinkExt, StreamExt};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, watch};
use tokio::time::{Instant, MissedTickBehavior};

/// `[stream]`: what viewers get.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// JPEG quality of the frames sent to viewers (1–100).
    pub jpeg_quality: u8,
    /// Telemetry messages per second sent to each viewer.
    pub telemetry_hz: u32,
    /// A viewer that takes no data for this long is disconnected.
    pub viewer_timeout_ms: u32,
    /// Viewers at once; the next is refused with a close reason that says so.
    pub max_viewers: u32,
    /// Viewers at once of one account or token, so that one caller cannot take every slot.
    pub max_viewers_per_caller: u32,
    /// Largest message a viewer may send (they send only `{"fps": N}`), bytes.
    pub max_message_bytes: u32,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            jpeg_quality: 80,
            telemetry_hz: 25,
            viewer_timeout_ms: 10_000,
            max_viewers: 20,
            max_viewers_per_caller: 5,
            max_message_bytes: 4096,
        }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), crate::validate::Invalid> {
        use crate::validate::in_range;
        in_range("jpeg_quality", self.jpeg_quality, 1, 100)?;
        in_range("telemetry_hz", self.telemetry_hz, 1, 100)?;
        in_range("viewer_timeout_ms", self.viewer_timeout_ms, 100, 600_000)?;
        in_range("max_viewers", self.max_viewers, 1, 1000)?;
        in_range("max_viewers_per_caller", self.max_viewers_per_caller, 1, 1000)?;
        in_range("max_message_bytes", self.max_message_bytes, 64, 1024 * 1024)
    }

    pub fn viewer_timeout(&self) -> Duration {
        Duration::from_millis(self.viewer_timeout_ms as u64)
    }
}

/// Highest frame rate a viewer can ask for.
pub const MAX_FPS: u32 = 25;

/// The latest encoded frame and the number of viewers that want frames.
#[derive(Clone)]
pub struct JpegFrames {
    pub latest: watch::Receiver<Option<Bytes>>,
    viewers: Arc<AtomicUsize>,
    /// Viewers by caller (`alice`, `token:NAME`).
    by_caller: Arc<std::sync::Mutex<std::collections::HashMap<String, usize>>>,
}

/// Starts the encoder task over the control thread's frames.
pub fn spawn_encoder(mut frames: watch::Receiver<Option<Arc<Frame>>>, quality: u8) -> JpegFrames {
    let (tx, latest) = watch::channel(None);
    let viewers = Arc::new(AtomicUsize::new(0));
    let watching = viewers.clone();
    tokio::spawn(async move {
        while frames.changed().await.is_ok() {
            if watching.load(Ordering::Relaxed) == 0 {
                continue;
            }
            let Some(frame) = frames.borrow_and_update().clone() else {
                continue;
            };
            match tokio::task::spawn_blocking(move || encode_jpeg(&frame, quality)).await {
                Ok(Ok(bytes)) => {
                    tx.send_replace(Some(bytes));
                }
                Ok(Err(e)) => tracing::error!("JPEG encoding failed: {e}"),
                Err(e) => tracing::error!("JPEG encoder task failed: {e}"),
            }
        }
    });
    JpegFrames { latest, viewers, by_caller: Arc::default() }
}

/// Encodes an RGB frame as a baseline JPEG.
pub fn encode_jpeg(frame: &Frame, quality: u8) -> Result<Bytes, jpeg_encoder::EncodingError> {
    let mut out = Vec::with_capacity(24 * 1024);
    let encoder = jpeg_encoder::Encoder::new(&mut out, quality);
    encoder.encode(&frame.rgb, frame.width as u16, frame.height as u16, jpeg_encoder::ColorType::Rgb)?;
    Ok(Bytes::from(out))
}

#[derive(Deserialize)]
pub struct StreamQuery {
    fps: Option<u32>,
}

/// What a viewer may send: `{"fps": N}` (0 = no frames).
#[derive(Deserialize)]
struct ViewerRequest {
    fps: u32,
}

/// The frame rate a viewer's text message asks for, at most [`MAX_FPS`].
pub fn requested_fps(text: &str) -> Result<u32, serde_json::Error> {
    serde_json::from_str::<ViewerRequest>(text).map(|r| r.fps.min(MAX_FPS))
}

#[derive(Serialize)]
struct Tagged<'a, T: Serialize> {
    #[serde(rename = "type")]
    kind: &'a str,
    #[serde(flatten)]
    body: &'a T,
}

#[derive(Serialize)]
struct EventMessage<'a> {
    #[serde(rename = "type")]
    kind: &'a str,
    event: &'a crate::domain::trial::Event,
}

pub async fn stream(
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
    ApiQuery(q): ApiQuery<StreamQuery>,
    State(s): State<AppState>,
    Extension(Caller(p)): Extension<Caller>,
) -> ApiResult<Response> {
    let fps = q.fps.unwrap_or(MAX_FPS).min(MAX_FPS);
    // The slot is taken before the upgrade, so that two viewers arriving at once cannot both
    // take the last one.
    let guard = ViewerGuard::new(&s.frames, p.label());
    let full = if guard.count > s.stream.max_viewers as usize {
        Some(format!("{} viewers are watching already: close another dashboard", s.stream.max_viewers))
    } else if guard.of_caller > s.stream.max_viewers_per_caller as usize {
        Some(format!(
            "{} watches on {} dashboards already, the most one account may: close one of them",
            p.label(),
            s.stream.max_viewers_per_caller
        ))
    } else {
        None
    };
    let max = s.stream.max_message_bytes as usize;
    let ws = ws?.max_message_size(max).max_frame_size(max);
    Ok(ws.on_upgrade(move |mut socket| async move {
        if let Some(reason) = full {
            tracing::warn!("refused a viewer: {reason} ([stream] max_viewers, max_viewers_per_caller)");
            let close = CloseFrame { code: close_code::AGAIN, reason: Utf8Bytes::from(reason) };
            drop(guard);
            let _ = socket.send(Message::Close(Some(close))).await;
            return;
        }
        viewer(socket, s, fps, p.credential, guard).await
    }))
}

/// How often an open stream checks that its viewer is still signed in.
const RECHECK: Duration = Duration::from_secs(2);

/// Counts a viewer for the encoder and the cap while it lives.
struct ViewerGuard {
    frames: JpegFrames,
    caller: String,
    /// Viewers with this one, of everybody and of its caller.
    count: usize,
    of_caller: usize,
}

impl ViewerGuard {
    fn new(frames: &JpegFrames, caller: String) -> ViewerGuard {
        let count = frames.viewers.fetch_add(1, Ordering::Relaxed) + 1;
        let of_caller = {
            let mut by = frames.by_caller.lock().unwrap_or_else(|e| e.into_inner());
            let n = by.entry(caller.clone()).or_default();
            *n += 1;
            *n
        };
        ViewerGuard { frames: frames.clone(), caller, count, of_caller }
    }
}

impl Drop for ViewerGuard {
    fn drop(&mut self) {
        self.frames.viewers.fetch_sub(1, Ordering::Relaxed);
        let mut by = self.frames.by_caller.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(n) = by.get_mut(&self.caller) {
            *n -= 1;
            if *n == 0 {
                by.remove(&self.caller);
            }
        }
    }
}

async fn viewer(socket: WebSocket, s: AppState, fps: u32, credential: Credential, guard: ViewerGuard) {
    // The slot is given back before a close frame goes out, so that a client that has read the
    // close can connect again at once.
    let mut slot = Some(guard);
    let (mut sink, mut incoming) = socket.split();
    let (fps_tx, fps_rx) = watch::channel(fps);
    let max = s.stream.max_message_bytes;
    let mut reader = tokio::spawn(async move {
        while let Some(msg) = incoming.next().await {
            let Ok(msg) = msg else {
                // Too big (over [stream] max_message_bytes) or not WebSocket at all.
                let reason = format!("a viewer sends only {{\"fps\": N}}, at most {max} bytes");
                return Some(CloseFrame { code: close_code::SIZE, reason: Utf8Bytes::from(reason) });
            };
            match msg {
                Message::Text(t) => match requested_fps(&t) {
                    Ok(fps) => {
                        fps_tx.send_replace(fps);
                    }
                    Err(e) => tracing::debug!("ignored viewer message {t:?}: {e}"),
                },
                Message::Close(_) => break,
                _ => {}
            }
        }
        None
    });

    let mut telemetry_tick = tokio::time::interval(Duration::from_secs_f64(1.0 / s.stream.telemetry_hz as f64));
    telemetry_tick.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut events = s.control.events.subscribe();
    let mut frames = s.frames.latest.clone();
    frames.mark_unchanged();
    let mut next_frame_due = Instant::now();
    let mut shutdown = s.shutdown.clone();
    let mut recheck = tokio::time::interval(RECHECK);
    recheck.set_missed_tick_behavior(MissedTickBehavior::Delay);

    loop {
        let msg = tokio::select! {
            refused = &mut reader => {
                if let Ok(Some(close)) = refused {
                    slot = None;
                    let _ = sink.send(Message::Close(Some(close))).await;
                }
                break;
            }
            _ = recheck.tick() => match s.access.accounts.keep_alive(credential, s.access.idle).await {
                Ok(true) => continue,
                // Signed out, expired, removed or revoked: the stream ends with the session.
                Ok(false) => {
                    let close = CloseFrame { code: close_code::POLICY, reason: Utf8Bytes::from_static("signed out") };
                    slot = None;
                    let _ = sink.send(Message::Close(Some(close))).await;
                    break;
                }
                Err(e) => {
                    tracing::warn!("cannot check a viewer's session: {e}");
                    continue;
                }
            },
            _ = shutdown.changed() => {
                slot = None;
                let _ = sink.send(Message::Close(None)).await;
                break;
            }
            _ = telemetry_tick.tick() => {
                let t = s.control.telemetry.borrow().clone();
                Message::Text(Utf8Bytes::from(serde_json::to_string(&Tagged { kind: "telemetry", body: &t }).expect("telemetry serialises")))
            }
            ev = events.recv() => match ev {
                Ok(e) => Message::Text(Utf8Bytes::from(serde_json::to_string(&EventMessage { kind: "event", event: &e }).expect("event serialises"))),
                // A viewer that fell behind skips ahead; the event log keeps everything.
                Err(broadcast::error::RecvError::Lagged(_)) => continue,
                Err(broadcast::error::RecvError::Closed) => break,
            },
            changed = frames.changed() => {
                if changed.is_err() {
                    break;
                }
                let fps = *fps_rx.borrow();
                if fps == 0 {
                    continue;
                }
                let period = Duration::from_secs_f64(1.0 / fps as f64);
                let now = Instant::now();
                // Frames go out on a fixed grid so the average rate is `fps`; a quarter period
                // of slack absorbs the source's jitter, and a viewer that paused does not burst.
                if now + period / 4 < next_frame_due {
                    continue;
                }
                next_frame_due = (next_frame_due + period).max(now - period / 2);
                let Some(bytes) = frames.borrow_and_update().clone() else { continue };
                Message::Binary(bytes)
            }
        };
        match tokio::time::timeout(s.stream.viewer_timeout(), sink.send(msg)).await {
            Ok(Ok(())) => {}
            Ok(Err(_)) => break,
            Err(_) => {
                tracing::warn!("dropping a viewer that took no data for {} ms", s.stream.viewer_timeout().as_millis());
                break;
            }
        }
    }
    reader.abort();
    drop(slot);
}
