//! A viewer that stops reading must not slow the control loop, nor the other viewers: its send
//! loop blocks on its own socket until it is dropped, while ticks and frames go on.

mod common;

use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};

/// Opens a WebSocket by hand with a tiny receive buffer, then never reads from it.
async fn stalled_client(addr: std::net::SocketAddr, token: &str) -> TcpStream {
    let socket = TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(4096).unwrap();
    let mut stream = socket.connect(addr).await.unwrap();
    let request = format!(
        "GET /api/v1/stream?fps=25 HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\nAuthorization: Bearer {token}\r\n\r\n"
    );
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        stream.read_exact(&mut byte).await.unwrap();
        head.push(byte[0]);
    }
    let head = String::from_utf8_lossy(&head);
    assert!(head.starts_with("HTTP/1.1 101"), "upgrade answered: {head}");
    stream
}

/// What the control loop and a healthy viewer did over one stretch of time.
struct Stretch {
    ticks_per_s: f64,
    ticks: u64,
    overruns: u64,
    healthy_frames: usize,
}

/// Ticks per second and overruns of the control loop over `secs`, while `healthy` reads along.
async fn measure(s: &common::TestServer, healthy: &mut common::Viewer, secs: f64) -> Stretch {
    let before = s.state().await;
    let frames_before = healthy.frames;
    let t0 = tokio::time::Instant::now();
    healthy.drain(secs).await;
    let after = s.state().await;
    let elapsed = t0.elapsed().as_secs_f64();
    let ticks = after["tick"].as_u64().unwrap() - before["tick"].as_u64().unwrap();
    let overruns =
        after["tick_stats"]["overruns"].as_u64().unwrap() - before["tick_stats"]["overruns"].as_u64().unwrap();
    Stretch { ticks_per_s: ticks as f64 / elapsed, ticks, overruns, healthy_frames: healthy.frames - frames_before }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_viewer_does_not_delay_a_tick() {
    let s = common::start_with(|c| {
        // Big frames fill the socket buffers quickly; a short timeout shows the send really blocked.
        c.stream.jpeg_quality = 100;
        c.stream.viewer_timeout_ms = 1500;
    })
    .await;
    let mut healthy = s.viewer("").await;
    healthy.drain(0.5).await;

    let base = measure(&s, &mut healthy, 3.0).await;
    let mut stalled = stalled_client(s.running.addr, &s.token).await;
    let stall = measure(&s, &mut healthy, 6.0).await;
    let ts = s.state().await["tick_stats"].clone();
    let (p99, max) = (ts["period_ms_p99"].as_f64().unwrap(), ts["period_ms_max"].as_f64().unwrap());
    eprintln!(
        "ticks/s without/with a stalled viewer: {:.1} / {:.1}; overruns {} / {} (of {} / {} ticks); \
         healthy viewer frames {} in 3 s / {} in 6 s; tick period p99 {p99:.2} ms, max {max:.2} ms",
        base.ticks_per_s,
        stall.ticks_per_s,
        base.overruns,
        stall.overruns,
        base.ticks,
        stall.ticks,
        base.healthy_frames,
        stall.healthy_frames
    );

    // A tick that waited on the stalled socket would have waited up to the viewer timeout
    // (1.5 s): the longest period would show it, and the rate would lose those ticks.
    assert!(max < 500.0, "one tick was held up for {max:.1} ms");
    assert!(base.ticks_per_s > 80.0, "the control loop runs near 100 Hz: {:.1}", base.ticks_per_s);
    assert!(
        stall.ticks_per_s >= 0.95 * base.ticks_per_s,
        "a stalled viewer slowed the loop: {:.1} → {:.1} ticks/s",
        base.ticks_per_s,
        stall.ticks_per_s
    );
    // Overruns also count the scheduler's hiccups on a busy 2-core machine (CI saw 4 in 600
    // ticks once): bound their share, not their number.
    let share = |x: &Stretch| x.overruns as f64 / x.ticks.max(1) as f64;
    assert!(
        share(&stall) <= 2.0 * share(&base) + 0.02,
        "overruns grew: {} of {} ticks → {} of {}",
        base.overruns,
        base.ticks,
        stall.overruns,
        stall.ticks
    );
    assert!(
        stall.healthy_frames as f64 >= 0.8 * 2.0 * base.healthy_frames as f64,
        "the healthy viewer kept its frames: {} → {}",
        base.healthy_frames,
        stall.healthy_frames
    );
    assert!(p99 < 20.0, "tick period p99 {p99:.2} ms");

    // The server gave up on the stalled viewer: what it had queued drains, then the socket ends.
    let mut queued = 0usize;
    let mut buf = vec![0u8; 1 << 16];
    loop {
        match tokio::time::timeout(Duration::from_secs(5), stalled.read(&mut buf)).await {
            Ok(Ok(0)) => break,
            Ok(Ok(n)) => queued += n,
            Ok(Err(_)) => break,
            Err(_) => panic!("the stalled viewer was never dropped ({queued} bytes were queued)"),
        }
    }
    assert!(queued > 100_000, "the stalled viewer really had data waiting: {queued} bytes");
    s.stop().await;
}
