//! Serving the router: plain HTTP on loopback or HTTPS (rustls), with the limits that keep one
//! slow or hostile client from holding the dashboard and its e-stop away: a connection cap, a
//! deadline for a request's headers and for its whole handling, and a body size limit.

use crate::validate::{in_range, Invalid};
use anyhow::Context;
use axum_server::accept::Accept;
use axum_server::Handle;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// `[http]`: the server's limits.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Connections open at once; a new one beyond it is closed at once.
    pub max_connections: u32,
    /// Connections open at once from one address, so that one PC cannot hold them all (this
    /// machine's own clients, on 127.0.0.1 or ::1, are not capped).
    pub max_connections_per_address: u32,
    /// Time a client has to send a request's headers (a connection that trickles them is closed).
    pub header_timeout_ms: u32,
    /// Time a request has, body and answer, before it is answered 408.
    pub request_timeout_ms: u32,
    /// Largest request body (JSON), bytes.
    pub max_body_bytes: u32,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            max_connections: 256,
            max_connections_per_address: 64,
            header_timeout_ms: 5000,
            request_timeout_ms: 10_000,
            max_body_bytes: 64 * 1024,
        }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("max_connections", self.max_connections, 8, 65_536)?;
        in_range("max_connections_per_address", self.max_connections_per_address, 4, 65_536)?;
        in_range("header_timeout_ms", self.header_timeout_ms, 100, 60_000)?;
        in_range("request_timeout_ms", self.request_timeout_ms, 100, 600_000)?;
        in_range("max_body_bytes", self.max_body_bytes, 1024, 16 * 1024 * 1024)
    }
}

/// The HTTPS configuration of a certificate chain and key (PEM files), HTTP/1.1 only (the
/// dashboard's WebSocket upgrade is an HTTP/1.1 feature).
pub fn tls_config(cert: &Path, key: &Path) -> anyhow::Result<axum_server::tls_rustls::RustlsConfig> {
    use rustls::pki_types::{pem::PemObject, CertificateDer, PrivateKeyDer};
    let fix = "write a new pair with `sixthfinger cert self-signed --host NAME`, or point server.tls_cert and \
               server.tls_key at the clinic's PEM files";
    let certs = CertificateDer::pem_file_iter(cert)
        .and_then(|certs| certs.collect::<Result<Vec<_>, _>>())
        .with_context(|| format!("cannot read the TLS certificate {} ({fix})", cert.display()))?;
    if certs.is_empty() {
        anyhow::bail!("the TLS certificate file {} holds no certificate ({fix})", cert.display());
    }
    if let Some(mode) = crate::private_files::readable_by_others(key).ok().flatten() {
        anyhow::bail!(
            "the TLS private key {} may be read by others than its owner (mode {mode:03o}): whoever reads it can \
             pose as this finger. `chmod 600 {}` (and `chown` it to the service's user), then start again",
            key.display(),
            key.display()
        );
    }
    let key = PrivateKeyDer::from_pem_file(key)
        .with_context(|| format!("cannot read the TLS private key {} ({fix})", key.display()))?;
    // ring rather than aws-lc-rs: it builds without cmake. It lacks the post-quantum key
    // exchange, for which rustls marks it deprecated (see docs/architecture.md).
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut c = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .context("the TLS library has no protocol version")?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .with_context(|| format!("the TLS certificate and key do not belong together ({fix})"))?;
    c.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(axum_server::tls_rustls::RustlsConfig::from_config(Arc::new(c)))
}

/// An acceptor that closes a new connection while `max` are open, or `per_address` from its
/// address.
#[derive(Clone)]
struct Capped<A> {
    inner: A,
    handle: Handle<SocketAddr>,
    max: usize,
    per_address: usize,
    open: Arc<std::sync::Mutex<std::collections::HashMap<std::net::IpAddr, usize>>>,
}

/// A connection counted against its address while it is open (unless it is this machine's).
pub struct Counted {
    stream: tokio::net::TcpStream,
    _slot: Option<AddressSlot>,
}

/// Whether a peer is this machine itself (the kiosk beside the patient, the button, local
/// scripts), which `max_connections_per_address` does not cap: no other PC can connect from
/// it, and an e-stop from beside the patient must never be refused because that PC's own
/// clients hold many connections. Other loopback addresses stand for other PCs in the tests.
fn is_this_machine(address: std::net::IpAddr) -> bool {
    match address {
        std::net::IpAddr::V4(a) => a == std::net::Ipv4Addr::LOCALHOST,
        std::net::IpAddr::V6(a) => {
            a == std::net::Ipv6Addr::LOCALHOST || a.to_ipv4_mapped() == Some(std::net::Ipv4Addr::LOCALHOST)
        }
    }
}

struct AddressSlot {
    address: std::net::IpAddr,
    open: Arc<std::sync::Mutex<std::collections::HashMap<std::net::IpAddr, usize>>>,
}

impl Drop for AddressSlot {
    fn drop(&mut self) {
        let mut open = self.open.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(n) = open.get_mut(&self.address) {
            *n -= 1;
            if *n == 0 {
                open.remove(&self.address);
            }
        }
    }
}

impl tokio::io::AsyncRead for Counted {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.stream).poll_read(cx, buf)
    }
}

impl tokio::io::AsyncWrite for Counted {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.stream).poll_write(cx, buf)
    }
    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.stream).poll_flush(cx)
    }
    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.stream).poll_shutdown(cx)
    }
}

impl<A, S> Accept<tokio::net::TcpStream, S> for Capped<A>
where
    A: Accept<Counted, S>,
{
    type Stream = A::Stream;
    type Service = A::Service;
    type Future = futures_util::future::Either<std::future::Ready<std::io::Result<(A::Stream, A::Service)>>, A::Future>;

    fn accept(&self, stream: tokio::net::TcpStream, service: S) -> Self::Future {
        use futures_util::future::Either;
        let refuse = |why: String| {
            tracing::warn!("{why}: closing a new connection");
            Either::Left(std::future::ready(Err(std::io::Error::other(why))))
        };
        // The count includes this connection.
        if self.handle.connection_count() > self.max {
            return refuse(format!("{} connections are open ([http] max_connections)", self.max));
        }
        let Ok(address) = stream.peer_addr().map(|a| a.ip()) else {
            return refuse("a connection without a peer address".into());
        };
        if is_this_machine(address) {
            return Either::Right(self.inner.accept(Counted { stream, _slot: None }, service));
        }
        {
            let mut open = self.open.lock().unwrap_or_else(|e| e.into_inner());
            let n = open.entry(address).or_default();
            if *n >= self.per_address {
                let n = *n;
                drop(open);
                return refuse(format!("{n} connections from {address} are open ([http] max_connections_per_address)"));
            }
            *n += 1;
        }
        let slot = AddressSlot { address, open: self.open.clone() };
        Either::Right(self.inner.accept(Counted { stream, _slot: Some(slot) }, service))
    }
}

/// Serves `router` on `listener` until `handle` shuts it down.
pub async fn serve(
    listener: std::net::TcpListener,
    router: axum::Router,
    tls: Option<axum_server::tls_rustls::RustlsConfig>,
    config: Config,
    handle: Handle<SocketAddr>,
) -> std::io::Result<()> {
    let app = router.into_make_service_with_connect_info::<SocketAddr>();
    let (max, per_address) = (config.max_connections as usize, config.max_connections_per_address as usize);
    let open = Arc::new(std::sync::Mutex::new(std::collections::HashMap::new()));
    let headers = Duration::from_millis(config.header_timeout_ms as u64);
    match tls {
        Some(tls) => {
            let mut server = axum_server::from_tcp_rustls(listener, tls)?
                .map(|inner| Capped { inner, handle: handle.clone(), max, per_address, open: open.clone() })
                .handle(handle);
            server.http_builder().http1().header_read_timeout(headers);
            server.first_request_timeout(headers).serve(app).await
        }
        None => {
            let mut server = axum_server::from_tcp(listener)?
                .map(|inner| Capped { inner, handle: handle.clone(), max, per_address, open: open.clone() })
                .handle(handle);
            server.http_builder().http1().header_read_timeout(headers);
            server.first_request_timeout(headers).serve(app).await
        }
    }
}
