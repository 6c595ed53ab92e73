//! The daemon's accept loop: which TCP connections are served, for how long,
//! and how they end at shutdown.
//!
//! `axum::serve` accepts whatever the kernel hands it and sets no header-read
//! timeout, so a peer that opens sockets and sends nothing holds them for
//! ever, and a connection cap that makes newcomers wait then locks out
//! everyone, STOP included. Here instead:
//!
//! - **Header-read and idle timeout** ([`Limits::header_timeout`]): a
//!   connection must deliver a request's whole header within this time of
//!   opening or of its previous response, or it is closed (hyper's
//!   `header_read_timeout`, which restarts whenever the connection goes idle).
//! - **Caps that never make anyone wait** ([`crate::admission`]): at most
//!   [`Limits::max_connections_per_peer`] connections per peer address and
//!   [`Limits::max_connections`] in all. Every connection is accepted at once;
//!   when one more would pass a cap, the longest-idle connection (no request
//!   in flight, not a WebSocket) of that peer, or for the total of any peer,
//!   is closed to make room. Idle sockets therefore cannot starve STOP or
//!   anything else: a new connection always takes the place of the stalest
//!   idle one. Only when every connection is busy with a request or is a
//!   WebSocket (both need a token on a LAN daemon) is a newcomer refused.
//! - **Shutdown**: no new connections; idle ones close, requests in flight
//!   finish, for at most [`DRAIN_DEADLINE`].
//!
//! Each request carries a [`ConnInfo`] extension (the addresses of its
//! connection), which the same-origin rules ([`super::origin`]) use to know
//! which Host names this daemon.

use std::convert::Infallible;
use std::io;
use std::net::SocketAddr;
use std::pin::{Pin, pin};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::Router;
use axum::http::{Request, StatusCode};
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tower::ServiceExt;

use super::Limits;
use crate::admission::{Admission, Slot};

/// How long shutdown waits for requests in flight before it gives up on them.
pub const DRAIN_DEADLINE: Duration = Duration::from_secs(10);

/// Largest request head (request line and headers) hyper buffers, bytes.
const MAX_HEAD_BYTES: usize = 16 * 1024;

/// The addresses of the connection a request came on (a request extension).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConnInfo {
    /// This daemon's address as the peer reached it.
    pub local: SocketAddr,
    /// The peer.
    pub peer: SocketAddr,
}

/// Serves `app` on `listener` under `limits` until `shutdown` is cancelled,
/// then drains (see the module docs).
///
/// # Errors
/// When the listener's own address cannot be read.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: Limits,
    shutdown: CancellationToken,
) -> io::Result<()> {
    let local = listener.local_addr()?;
    let admission = Admission::new(limits.max_connections, limits.max_connections_per_peer);
    let tracker = TaskTracker::new();
    loop {
        let accepted = tokio::select! {
            () = shutdown.cancelled() => break,
            a = listener.accept() => a,
        };
        let (stream, peer) = match accepted {
            Ok(a) => a,
            Err(e) if is_connection_error(&e) => continue,
            Err(e) => {
                // Out of file descriptors and the like: as axum's own
                // listener does, log, wait a little and go on.
                tracing::error!(cause = %e, "accept failed");
                tokio::select! {
                    () = shutdown.cancelled() => break,
                    () = tokio::time::sleep(Duration::from_secs(1)) => continue,
                }
            }
        };
        let Some(slot) = admission.admit(peer.ip()) else {
            tracing::warn!(%peer, "connection refused: every connection is busy");
            continue;
        };
        let _ = stream.set_nodelay(true);
        let info = ConnInfo {
            local: stream.local_addr().unwrap_or(local),
            peer,
        };
        tracker.spawn(serve_connection(
            stream,
            slot,
            info,
            app.clone(),
            limits,
            shutdown.clone(),
        ));
    }
    drop(listener);
    tracker.close();
    if tokio::time::timeout(DRAIN_DEADLINE, tracker.wait())
        .await
        .is_err()
    {
        tracing::warn!(
            connections = tracker.len(),
            "requests still in flight after {DRAIN_DEADLINE:?}; stopping anyway"
        );
    }
    Ok(())
}

async fn serve_connection(
    stream: TcpStream,
    slot: Slot,
    info: ConnInfo,
    app: Router,
    limits: Limits,
    shutdown: CancellationToken,
) {
    let activity = slot.activity();
    let evicted = slot.evicted();
    let service = hyper::service::service_fn(move |mut req: Request<Incoming>| {
        req.extensions_mut().insert(info);
        let app = app.clone();
        let activity = activity.clone();
        async move {
            let busy = activity.begin_request();
            let res = app.oneshot(req).await?;
            if res.status() == StatusCode::SWITCHING_PROTOCOLS {
                // A WebSocket now owns the socket: it lives as long as its
                // session and is never taken for an idle one.
                activity.set_pinned(true);
            }
            drop(busy);
            Ok::<_, Infallible>(res)
        }
    });
    let io = TokioIo::new(AdmittedStream {
        io: stream,
        _slot: slot,
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout)
        .max_buf_size(MAX_HEAD_BYTES)
        .keep_alive(true);
    let mut connection = pin!(builder.serve_connection(io, service).with_upgrades());
    let mut draining = false;
    loop {
        tokio::select! {
            result = connection.as_mut() => {
                if let Err(e) = result {
                    tracing::debug!(peer = %info.peer, cause = %e, "connection ended");
                }
                return;
            }
            () = evicted.cancelled() => {
                tracing::debug!(peer = %info.peer, "idle connection closed to make room");
                return;
            }
            () = shutdown.cancelled(), if !draining => {
                draining = true;
                connection.as_mut().graceful_shutdown();
            }
        }
    }
}

/// Errors of one connection (the peer gave up), not of the listener.
fn is_connection_error(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionRefused
            | io::ErrorKind::ConnectionAborted
            | io::ErrorKind::ConnectionReset
    )
}

/// An accepted connection holding its slot until dropped.
#[derive(Debug)]
struct AdmittedStream {
    io: TcpStream,
    _slot: Slot,
}

impl AsyncRead for AdmittedStream {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_read(cx, buf)
    }
}

impl AsyncWrite for AdmittedStream {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().io).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }
}
