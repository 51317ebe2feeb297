//! The HTTP limits that keep one slow or hostile client from holding the dashboard and its
//! e-stop away: idle half-open connections, the connection cap, the header and request
//! deadlines, the body size, the WebSocket message size and the viewer cap.

mod common;

use futures_util::{SinkExt, StreamExt};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;

/// A connection that sends half a request's headers and then nothing.
async fn half_open(addr: std::net::SocketAddr) -> TcpStream {
    half_open_from(addr, "127.0.0.1").await
}

/// [`half_open`] from the local address `from` (another loopback address is another PC).
async fn half_open_from(addr: std::net::SocketAddr, from: &str) -> TcpStream {
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.bind(format!("{from}:0").parse().unwrap()).unwrap();
    let mut c = socket.connect(addr).await.unwrap();
    c.write_all(format!("GET /api/v1/state HTTP/1.1\r\nHost: {addr}\r\n").as_bytes()).await.unwrap();
    c
}

/// Whether the server has closed `c` within `wait`.
async fn closed_within(c: &mut TcpStream, wait: Duration) -> bool {
    let mut buf = [0u8; 1024];
    loop {
        match tokio::time::timeout(wait, c.read(&mut buf)).await {
            Err(_) => return false,
            Ok(Ok(0)) | Ok(Err(_)) => return true,
            // An answer (a 408, say) before the close.
            Ok(Ok(_)) => continue,
        }
    }
}

/// How many of `conns` the server closes at once (within 300 ms).
async fn closed_at_once(conns: &mut [TcpStream]) -> usize {
    let mut closed = 0;
    for c in conns.iter_mut() {
        if closed_within(c, Duration::from_millis(300)).await {
            closed += 1;
        }
    }
    closed
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_hundred_idle_half_open_connections_do_not_hold_the_e_stop_away() {
    let s = common::start_with(|c| c.http.header_timeout_ms = 1000).await;
    let addr = s.running.addr;
    // From four other PCs, each within its share of the connections ([http]
    // max_connections_per_address).
    let mut idle = Vec::new();
    for n in 0..200 {
        idle.push(half_open_from(addr, &format!("127.0.0.{}", 10 + n % 4)).await);
    }
    let mut took = Vec::new();
    for _ in 0..5 {
        let t0 = Instant::now();
        let (code, body) = s.press("/api/v1/estop").await;
        took.push(t0.elapsed());
        assert_eq!(code, 200, "{body}");
    }
    took.sort();
    eprintln!("5 e-stops beside 200 idle half-open connections answered in {took:?} (median {:?})", took[2]);
    assert!(took[2] < Duration::from_millis(100), "e-stop answered in {took:?} beside 200 idle connections");
    let page = s.http.get(s.url("/")).send().await.unwrap();
    assert_eq!(page.status().as_u16(), 200, "the dashboard still loads");
    // The idle ones are closed once their header time is up.
    let t0 = Instant::now();
    for c in idle.iter_mut().take(20) {
        assert!(closed_within(c, Duration::from_secs(3)).await, "a trickling client is closed");
    }
    assert!(t0.elapsed() < Duration::from_secs(3), "closed after about 1 s: {:?}", t0.elapsed());
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_beyond_the_cap_are_closed_at_once() {
    let s = common::start_with(|c| {
        c.http.max_connections = 20;
        c.http.header_timeout_ms = 60_000;
    })
    .await;
    let mut conns = Vec::new();
    for _ in 0..30 {
        conns.push(half_open(s.running.addr).await);
    }
    let closed = closed_at_once(&mut conns).await;
    assert!((9..=11).contains(&closed), "the 10 beyond 20 are closed, the others kept: {closed}");
    drop(conns);
    // Once they are gone, new ones are served again.
    let deadline = Instant::now() + common::patience(3.0);
    while s.http.get(s.url("/api/v1/state")).send().await.is_err() {
        assert!(Instant::now() < deadline, "served again once the idle connections closed");
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_pc_holds_at_most_its_share_but_the_machine_itself_is_not_capped() {
    let s = common::start_with(|c| {
        c.http.max_connections_per_address = 8;
        c.http.header_timeout_ms = 60_000;
    })
    .await;
    let addr = s.running.addr;
    // Another PC: the 4 beyond its 8 are closed at once.
    let mut other = Vec::new();
    for _ in 0..12 {
        other.push(half_open_from(addr, "127.0.0.20").await);
    }
    let closed = closed_at_once(&mut other).await;
    assert_eq!(closed, 4, "the 4 beyond the 8 of one address are closed, the others kept");
    // The machine itself holds more than that share and still presses the e-stop.
    let mut own = Vec::new();
    for _ in 0..12 {
        own.push(half_open(addr).await);
    }
    for c in own.iter_mut().take(3) {
        assert!(!closed_within(c, Duration::from_millis(100)).await, "the machine's own connections are kept");
    }
    let (code, body) = s.press("/api/v1/estop").await;
    assert_eq!(code, 200, "{body}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_big_body_and_a_slow_body_get_the_json_error() {
    let s = common::start_with(|c| c.http.request_timeout_ms = 300).await;
    let big = serde_json::json!({"name": "cup", "notes": "n".repeat(70 * 1024)});
    for path in ["/api/v1/objects", "/api/v1/grasp/start", "/api/v1/session"] {
        let (code, body) = s.post(path, big.clone()).await;
        assert_eq!((code, body["error"]["code"].as_str()), (413, Some("too_large")), "{path}: {body}");
    }
    // A body promised and never sent: answered 408 when the request's time is up.
    let mut c = TcpStream::connect(s.running.addr).await.unwrap();
    let head = format!(
        "POST /api/v1/objects HTTP/1.1\r\nHost: {}\r\nAuthorization: Bearer {}\r\nContent-Type: application/json\r\n\
         Content-Length: 100\r\n\r\n{{\"name\":",
        s.running.addr, s.token
    );
    c.write_all(head.as_bytes()).await.unwrap();
    let mut answer = vec![0u8; 4096];
    let n = tokio::time::timeout(Duration::from_secs(3), c.read(&mut answer)).await.expect("answered").unwrap();
    let answer = String::from_utf8_lossy(&answer[..n]);
    assert!(answer.starts_with("HTTP/1.1 408") && answer.contains("\"timeout\""), "{answer}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_oversized_viewer_message_and_one_viewer_too_many_are_closed_with_a_reason() {
    let s = common::start_with(|c| c.stream.max_viewers = 2).await;
    let mut first = s.viewer("?fps=0").await;
    let (mut second, _) = tokio_tungstenite::connect_async(s.stream_request("?fps=0")).await.unwrap();
    let (mut third, _) = tokio_tungstenite::connect_async(s.stream_request("?fps=0")).await.unwrap();
    let close = loop {
        match third.next().await {
            Some(Ok(Message::Close(Some(frame)))) => break frame,
            Some(Ok(_)) => continue,
            other => panic!("the third viewer is closed with a reason: {other:?}"),
        }
    };
    assert_eq!(u16::from(close.code), 1013);
    assert!(close.reason.contains("2 viewers are watching already"), "{}", close.reason);
    first.until(3.0, "telemetry for the first viewer", |_| true).await;

    // A viewer sends only {"fps": N}: a 5 KiB message closes its stream with 1009.
    second.send(Message::Text(format!("{{\"fps\": 1, \"x\": \"{}\"}}", "x".repeat(5000)).into())).await.unwrap();
    let close = loop {
        match tokio::time::timeout(Duration::from_secs(3), second.next()).await.expect("closed in time") {
            Some(Ok(Message::Close(Some(frame)))) => break frame,
            Some(Ok(_)) => continue,
            other => panic!("closed with a reason: {other:?}"),
        }
    };
    assert_eq!(u16::from(close.code), 1009, "{close:?}");
    assert!(close.reason.contains("at most 4096 bytes"), "{}", close.reason);
    // Its slot is free again.
    let mut again = s.viewer("?fps=0").await;
    again.until(3.0, "telemetry for a new viewer", |_| true).await;
    s.stop().await;
}
