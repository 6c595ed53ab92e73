//! The tablet WebSocket session (`/ws/tablet`): hello → welcome + show, then
//! contacts → acks, show updates pushed as they happen, typed error replies for
//! anything unusable, and a Close frame with a reason whenever the daemon ends
//! the connection (bad version, no hello, too many tablets, shutdown).
//!
//! One task per connection owns both halves of the socket: every write happens
//! in this loop, so replies and show updates never interleave mid-message.

use std::time::Duration;

use axum::extract::State;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade, close_code};
use axum::response::Response;
use protocol::tablet::{
    Contact, ContactPoint, DaemonMessage, DecodeError, ErrorCode, ErrorReply, Hello,
    PROTOCOL_VERSION, PageMessage, Welcome,
};
use tokio::sync::OwnedSemaphorePermit;

use super::{AppState, plausible};
use crate::tablet::{HubError, TabletHub, TabletId};

/// How long a new connection may take to say hello.
const HELLO_DEADLINE: Duration = Duration::from_secs(10);

pub(super) async fn tablet_ws(State(state): State<AppState>, ws: WebSocketUpgrade) -> Response {
    let limit = state.limits.max_message_bytes;
    ws.max_message_size(limit)
        .max_frame_size(limit)
        .on_upgrade(move |socket| async move {
            let permit = state.tablet_slots.clone().try_acquire_owned().ok();
            let mut session = Session { socket };
            match permit {
                Some(permit) => session.run(&state, permit).await,
                None => {
                    let why = format!(
                        "too many tablets: this daemon accepts {} at once",
                        state.limits.max_tablets
                    );
                    session.close_with(ErrorCode::TooManyTablets, why).await;
                }
            }
        })
}

struct Session {
    socket: WebSocket,
}

/// How a session ended (for the log).
enum End {
    PageClosed,
    Shutdown,
    Refused,
}

impl Session {
    async fn run(&mut self, state: &AppState, _permit: OwnedSemaphorePermit) {
        let hub = &state.hub;
        let Some(hello) = self.await_hello().await else {
            return;
        };
        warn_on_ratio_mismatch(hub, &hello);
        let id = hub.connect(hello.clone());
        tracing::info!(
            tablet = id,
            dpr = hello.device_pixel_ratio,
            width = hello.viewport.width,
            height = hello.viewport.height,
            page_version = %hello.page_version,
            "tablet connected"
        );
        let end = self.serve(state, hub, id).await;
        hub.disconnect(id);
        match end {
            End::PageClosed => tracing::info!(tablet = id, "tablet disconnected"),
            End::Shutdown => tracing::info!(tablet = id, "tablet closed for shutdown"),
            End::Refused => tracing::warn!(tablet = id, "tablet connection refused"),
        }
    }

    /// Waits for a valid hello; anything else ends the connection with a reason.
    async fn await_hello(&mut self) -> Option<Hello> {
        let first = tokio::time::timeout(HELLO_DEADLINE, self.next_text()).await;
        let text = match first {
            Err(_) => {
                self.close_with(
                    ErrorCode::HelloRequired,
                    format!("no hello within {HELLO_DEADLINE:?}"),
                )
                .await;
                return None;
            }
            Ok(None) => return None,
            Ok(Some(Err(code))) => {
                self.close_with(code, "the first message must be a hello".into())
                    .await;
                return None;
            }
            Ok(Some(Ok(text))) => text,
        };
        match PageMessage::decode(&text) {
            Ok(PageMessage::Hello(hello)) if hello.protocol == PROTOCOL_VERSION => {
                match check_hello(&hello) {
                    Ok(()) => Some(hello),
                    Err(why) => {
                        self.close_with(ErrorCode::Malformed, why).await;
                        None
                    }
                }
            }
            Ok(PageMessage::Hello(hello)) => {
                let why = format!(
                    "protocol version {} is not supported (this daemon speaks {PROTOCOL_VERSION}): reload the page",
                    hello.protocol
                );
                self.close_with(ErrorCode::UnsupportedVersion, why).await;
                None
            }
            Ok(_) => {
                self.close_with(
                    ErrorCode::HelloRequired,
                    "the first message must be a hello".into(),
                )
                .await;
                None
            }
            Err(err) => {
                self.close_with(
                    err.code(),
                    format!("{err}; the first message must be a hello"),
                )
                .await;
                None
            }
        }
    }

    async fn serve(&mut self, state: &AppState, hub: &TabletHub, id: TabletId) -> End {
        let mut show = hub.watch_show();
        let welcome = DaemonMessage::Welcome(Welcome {
            protocol: PROTOCOL_VERSION,
            tablet_id: id,
        });
        let current = DaemonMessage::Show(show.borrow_and_update().clone());
        if self.send(&welcome).await.is_err() || self.send(&current).await.is_err() {
            return End::PageClosed;
        }
        loop {
            tokio::select! {
                incoming = self.next_text() => {
                    let reply = match incoming {
                        None => return End::PageClosed,
                        Some(Err(code)) => error(code, "this protocol is JSON text frames only".into(), None),
                        Some(Ok(text)) => handle(hub, id, &text),
                    };
                    if let Some(reply) = &reply
                        && self.send(reply).await.is_err()
                    {
                        return End::PageClosed;
                    }
                    if let Some(DaemonMessage::Error(e)) = &reply
                        && e.code == ErrorCode::UnsupportedVersion
                    {
                        self.close(close_code::POLICY, &e.message).await;
                        return End::Refused;
                    }
                }
                changed = show.changed() => {
                    if changed.is_err() {
                        return End::Shutdown;
                    }
                    let msg = DaemonMessage::Show(show.borrow_and_update().clone());
                    if self.send(&msg).await.is_err() {
                        return End::PageClosed;
                    }
                }
                () = state.shutdown.cancelled() => {
                    self.close(close_code::AWAY, "the daemon is shutting down").await;
                    return End::Shutdown;
                }
            }
        }
    }

    /// The next text frame; `Some(Err)` for a binary frame; `None` when the page
    /// closed or the socket failed. Pings are answered by axum.
    async fn next_text(&mut self) -> Option<Result<String, ErrorCode>> {
        loop {
            match self.socket.recv().await? {
                Ok(Message::Text(t)) => return Some(Ok(t.as_str().to_owned())),
                Ok(Message::Binary(_)) => return Some(Err(ErrorCode::BinaryNotSupported)),
                Ok(Message::Close(_)) => return None,
                Ok(Message::Ping(_) | Message::Pong(_)) => {}
                Err(err) => {
                    // Includes frames over the size limit: tungstenite refuses
                    // them and the connection cannot continue.
                    tracing::warn!(cause = %err, "tablet socket failed");
                    return None;
                }
            }
        }
    }

    async fn send(&mut self, msg: &DaemonMessage) -> Result<(), axum::Error> {
        self.socket.send(Message::Text(msg.encode().into())).await
    }

    async fn close(&mut self, code: u16, reason: &str) {
        // A close reason is at most 123 bytes; cut at a char boundary.
        let mut end = reason.len().min(123);
        while !reason.is_char_boundary(end) {
            end -= 1;
        }
        let frame = CloseFrame {
            code,
            reason: reason[..end].into(),
        };
        let _ = self.socket.send(Message::Close(Some(frame))).await;
    }

    /// Sends a typed error, then closes with the same reason.
    async fn close_with(&mut self, code: ErrorCode, message: String) {
        tracing::warn!(?code, %message, "closing tablet connection");
        let reply = DaemonMessage::Error(ErrorReply {
            code,
            message: message.clone(),
            seq: None,
        });
        let _ = self.send(&reply).await;
        self.close(close_code::POLICY, &message).await;
    }
}

fn error(code: ErrorCode, message: String, seq: Option<u64>) -> Option<DaemonMessage> {
    Some(DaemonMessage::Error(ErrorReply { code, message, seq }))
}

/// One text message from a registered tablet → the reply to send, if any.
fn handle(hub: &TabletHub, id: TabletId, text: &str) -> Option<DaemonMessage> {
    match PageMessage::decode(text) {
        Ok(PageMessage::Hello(hello)) if hello.protocol != PROTOCOL_VERSION => error(
            ErrorCode::UnsupportedVersion,
            format!(
                "protocol version {} is not supported (this daemon speaks {PROTOCOL_VERSION})",
                hello.protocol
            ),
            None,
        ),
        Ok(PageMessage::Hello(hello)) => {
            if let Err(why) = check_hello(&hello) {
                return error(ErrorCode::Malformed, why, None);
            }
            warn_on_ratio_mismatch(hub, &hello);
            // Registered tablets are never removed while their session runs.
            if let Err(err) = hub.update(id, hello) {
                return error(ErrorCode::Malformed, err.to_string(), None);
            }
            None
        }
        Ok(PageMessage::Contact(contact)) if check_contact(&contact).is_err() => {
            let why = check_contact(&contact).expect_err("checked in the guard");
            error(ErrorCode::Malformed, why, Some(contact.seq))
        }
        Ok(PageMessage::Hover(hover)) => {
            let checked = hover
                .point
                .as_ref()
                .map_or(Ok(()), |p| check_point("hover.point", p));
            if let Err(why) = checked {
                return error(ErrorCode::Malformed, why, None);
            }
            match hub.hover(id, &hover) {
                Ok(()) => None,
                Err(err @ HubError::InputIgnored(..)) => {
                    error(ErrorCode::InputIgnored, err.to_string(), None)
                }
                Err(err) => error(ErrorCode::Malformed, err.to_string(), None),
            }
        }
        Ok(PageMessage::Shown(shown)) => match hub.shown(id, &shown) {
            Ok(()) => None,
            Err(err) => error(ErrorCode::Malformed, err.to_string(), None),
        },
        Ok(PageMessage::Contact(contact)) => match hub.contact(id, &contact) {
            Ok(ack) => Some(DaemonMessage::Ack(ack)),
            Err(err @ HubError::InputIgnored(..)) => {
                error(ErrorCode::InputIgnored, err.to_string(), Some(contact.seq))
            }
            Err(err) => error(ErrorCode::Malformed, err.to_string(), Some(contact.seq)),
        },
        Err(
            err @ (DecodeError::Malformed(_)
            | DecodeError::UnknownType(_)
            | DecodeError::TooLarge(_)),
        ) => {
            tracing::debug!(tablet = id, cause = %err, "unusable tablet message");
            error(err.code(), err.to_string(), None)
        }
    }
}

/// Δ in mm uses the configured ratio; a page reporting another one (browser
/// zoom, other display scaling) would make every mm figure wrong.
fn warn_on_ratio_mismatch(hub: &TabletHub, hello: &Hello) {
    let configured = hub.screen().device_pixel_ratio;
    if (hello.device_pixel_ratio - configured).abs() > 1e-9 {
        tracing::warn!(
            page = hello.device_pixel_ratio,
            configured,
            "the tablet reports another devicePixelRatio than --tablet-dpr: \
             check the browser zoom (100 %) and the display scaling"
        );
    }
}

/// The hello's numbers and strings within what a browser reports (issue
/// 20: dpr 0, −1 and 1e308 were accepted and made every Δ in mm wrong).
fn check_hello(h: &Hello) -> Result<(), String> {
    plausible("hello.device_pixel_ratio", h.device_pixel_ratio, 0.25, 8.0)?;
    for (name, size) in [("viewport", h.viewport), ("screen", h.screen)] {
        plausible(&format!("hello.{name}.width"), size.width, 1.0, 100_000.0)?;
        plausible(&format!("hello.{name}.height"), size.height, 1.0, 100_000.0)?;
    }
    for (name, text, max) in [
        ("page_version", &h.page_version, 64),
        ("user_agent", &h.user_agent, 1024),
    ] {
        if text.len() > max {
            return Err(format!(
                "hello.{name} is {} bytes long (at most {max})",
                text.len()
            ));
        }
    }
    Ok(())
}

/// A contact's points on a plausible page: coordinates within ±10⁶ CSS px,
/// pressure 0..=1, a finite timestamp.
fn check_point(at: &str, p: &ContactPoint) -> Result<(), String> {
    plausible(&format!("{at}.x"), p.x, -1e6, 1e6)?;
    plausible(&format!("{at}.y"), p.y, -1e6, 1e6)?;
    plausible(&format!("{at}.pressure"), p.pressure, 0.0, 1.0)?;
    plausible(&format!("{at}.timestamp_ms"), p.timestamp_ms, 0.0, 1e15)
}

fn check_contact(c: &Contact) -> Result<(), String> {
    check_point("contact.point", &c.point)?;
    for (i, p) in c.coalesced.iter().enumerate() {
        check_point(&format!("contact.coalesced[{i}]"), p)?;
    }
    Ok(())
}
