//! A simulated tablet: a WebSocket client that speaks exactly the page's
//! messages (`protocol::tablet`), so the daemon cannot tell it from
//! `web/tablet.js`. The simulated cell calls [`SimTablet::touch`] when its pen
//! tip reaches the screen; tests use it to poke the daemon with anything.

use std::collections::VecDeque;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use futures_util::{SinkExt, StreamExt};
use protocol::tablet::{
    Ack, Contact, ContactPoint, DaemonMessage, DecodeError, ErrorReply, Hello, PROTOCOL_VERSION,
    PageMessage, PointerType, Show, Size, Welcome,
};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

/// How long [`SimTablet`] waits for the daemon's answer to one message.
pub const REPLY_DEADLINE: Duration = Duration::from_secs(5);

/// What went wrong talking to the daemon.
#[derive(Debug, thiserror::Error)]
pub enum SimTabletError {
    /// The WebSocket failed (connect refused, HTTP 401, I/O).
    #[error("websocket: {0}")]
    WebSocket(#[from] Box<tokio_tungstenite::tungstenite::Error>),
    /// The daemon closed the connection, with its reason.
    #[error("the daemon closed the connection: {0:?}")]
    Closed(Option<String>),
    /// The daemon sent something that is not a daemon message.
    #[error("undecodable daemon message: {0}")]
    Decode(#[from] DecodeError),
    /// The daemon answered with a typed error.
    #[error("the daemon refused: {0:?}")]
    Rejected(ErrorReply),
    /// No answer in time.
    #[error("no answer within {0:?} while waiting for {1}")]
    Timeout(Duration, &'static str),
}

/// A connected simulated tablet.
#[derive(Debug)]
pub struct SimTablet {
    ws: WebSocketStream<MaybeTlsStream<TcpStream>>,
    welcome: Welcome,
    show: Option<Show>,
    next_seq: u64,
    // Messages read while waiting for something else, in arrival order.
    inbox: VecDeque<DaemonMessage>,
}

impl SimTablet {
    /// A Surface Pro 7's hello: ratio 2, 1368×912 CSS px.
    pub fn surface_pro_7_hello() -> Hello {
        let size = Size {
            width: 1368.0,
            height: 912.0,
        };
        Hello {
            protocol: PROTOCOL_VERSION,
            page_version: concat!("sim-", env!("CARGO_PKG_VERSION")).into(),
            device_pixel_ratio: 2.0,
            viewport: size,
            screen: size,
            user_agent: "tabletcal SimTablet".into(),
        }
    }

    /// Connects to `url` (`ws://host:port/ws/tablet[?token=…]`), says `hello`
    /// and waits for the welcome and the first show.
    ///
    /// # Errors
    /// [`SimTabletError`] when the connection is refused or the daemon does not
    /// welcome the tablet in time.
    pub async fn connect(url: &str, hello: Hello) -> Result<Self, SimTabletError> {
        let (ws, _response) = tokio_tungstenite::connect_async(url)
            .await
            .map_err(Box::new)?;
        let mut tablet = Self {
            ws,
            welcome: Welcome {
                protocol: 0,
                tablet_id: 0,
            },
            show: None,
            next_seq: 1,
            inbox: VecDeque::new(),
        };
        tablet.send(&PageMessage::Hello(hello)).await?;
        let welcome = tablet
            .recv_until("welcome", |m| matches!(m, DaemonMessage::Welcome(_)))
            .await?;
        if let DaemonMessage::Welcome(w) = welcome {
            tablet.welcome = w;
        }
        tablet
            .recv_until("the first show", |m| matches!(m, DaemonMessage::Show(_)))
            .await?;
        Ok(tablet)
    }

    /// The daemon's welcome (protocol, tablet id).
    pub fn welcome(&self) -> &Welcome {
        &self.welcome
    }

    /// The latest show received.
    pub fn show(&self) -> Option<&Show> {
        self.show.as_ref()
    }

    /// A pen touches the screen at (`x_css`, `y_css`): sends the contact and
    /// returns the daemon's ack (with the Δ it computed).
    ///
    /// # Errors
    /// [`SimTabletError::Rejected`] when the daemon answers with an error.
    pub async fn touch(&mut self, x_css: f64, y_css: f64) -> Result<Ack, SimTabletError> {
        let point = ContactPoint {
            x: x_css,
            y: y_css,
            pressure: 0.5,
            timestamp_ms: now_ms(),
        };
        self.contact(PointerType::Pen, point).await
    }

    /// Any pointer comes down at `point`; returns the ack.
    ///
    /// # Errors
    /// As [`SimTablet::touch`].
    pub async fn contact(
        &mut self,
        pointer_type: PointerType,
        point: ContactPoint,
    ) -> Result<Ack, SimTabletError> {
        let seq = self.next_seq;
        self.next_seq += 1;
        self.send(&PageMessage::Contact(Contact {
            seq,
            pointer_type,
            point,
            coalesced: vec![point],
        }))
        .await?;
        let reply = self
            .recv_until("the contact's ack", |m| match m {
                DaemonMessage::Ack(a) => a.seq == seq,
                DaemonMessage::Error(e) => e.seq == Some(seq),
                _ => false,
            })
            .await?;
        match reply {
            DaemonMessage::Ack(ack) => Ok(ack),
            DaemonMessage::Error(e) => Err(SimTabletError::Rejected(e)),
            _ => unreachable!("recv_until returned a message its predicate accepted"),
        }
    }

    /// Sends one page message.
    ///
    /// # Errors
    /// [`SimTabletError::WebSocket`] when the socket fails.
    pub async fn send(&mut self, msg: &PageMessage) -> Result<(), SimTabletError> {
        self.send_text(&msg.encode()).await
    }

    /// Sends any text frame (tests send broken ones on purpose).
    ///
    /// # Errors
    /// [`SimTabletError::WebSocket`] when the socket fails.
    pub async fn send_text(&mut self, text: &str) -> Result<(), SimTabletError> {
        self.ws
            .send(Message::Text(text.into()))
            .await
            .map_err(|e| SimTabletError::WebSocket(Box::new(e)))
    }

    /// Sends a raw frame (binary, oversized…).
    ///
    /// # Errors
    /// [`SimTabletError::WebSocket`] when the socket fails.
    pub async fn send_raw(&mut self, msg: Message) -> Result<(), SimTabletError> {
        self.ws
            .send(msg)
            .await
            .map_err(|e| SimTabletError::WebSocket(Box::new(e)))
    }

    /// The next daemon message (buffered ones first), within [`REPLY_DEADLINE`].
    ///
    /// # Errors
    /// [`SimTabletError::Closed`] with the daemon's reason when it closed.
    pub async fn recv(&mut self) -> Result<DaemonMessage, SimTabletError> {
        if let Some(m) = self.inbox.pop_front() {
            return Ok(m);
        }
        self.read("a daemon message").await
    }

    /// Reads until a message matches `want` and returns it; the others stay
    /// buffered for [`SimTablet::recv`]. Gives up after [`REPLY_DEADLINE`].
    ///
    /// # Errors
    /// [`SimTabletError::Timeout`], [`SimTabletError::Closed`].
    pub async fn recv_until(
        &mut self,
        what: &'static str,
        want: impl Fn(&DaemonMessage) -> bool,
    ) -> Result<DaemonMessage, SimTabletError> {
        if let Some(i) = self.inbox.iter().position(&want) {
            return Ok(self.inbox.remove(i).expect("index from position"));
        }
        let deadline = tokio::time::Instant::now() + REPLY_DEADLINE;
        loop {
            let m = tokio::time::timeout_at(deadline, self.read(what))
                .await
                .map_err(|_| SimTabletError::Timeout(REPLY_DEADLINE, what))??;
            if want(&m) {
                return Ok(m);
            }
            self.inbox.push_back(m);
        }
    }

    /// Waits until the daemon shows something that satisfies `want`.
    ///
    /// # Errors
    /// As [`SimTablet::recv_until`].
    pub async fn show_until(
        &mut self,
        what: &'static str,
        want: impl Fn(&Show) -> bool,
    ) -> Result<Show, SimTabletError> {
        if let Some(s) = &self.show
            && want(s)
        {
            return Ok(s.clone());
        }
        let m = self
            .recv_until(what, |m| matches!(m, DaemonMessage::Show(s) if want(s)))
            .await?;
        match m {
            DaemonMessage::Show(s) => Ok(s),
            _ => unreachable!("recv_until returned a message its predicate accepted"),
        }
    }

    /// Closes the connection politely.
    ///
    /// # Errors
    /// [`SimTabletError::WebSocket`] when the socket fails.
    pub async fn close(mut self) -> Result<(), SimTabletError> {
        self.ws
            .close(None)
            .await
            .map_err(|e| SimTabletError::WebSocket(Box::new(e)))
    }

    async fn read(&mut self, what: &'static str) -> Result<DaemonMessage, SimTabletError> {
        let read = async {
            loop {
                match self.ws.next().await {
                    None => return Err(SimTabletError::Closed(None)),
                    Some(Err(e)) => return Err(SimTabletError::WebSocket(Box::new(e))),
                    Some(Ok(Message::Text(t))) => {
                        let m = DaemonMessage::decode(t.as_str())?;
                        if let DaemonMessage::Show(s) = &m {
                            self.show = Some(s.clone());
                        }
                        return Ok(m);
                    }
                    Some(Ok(Message::Close(frame))) => {
                        return Err(SimTabletError::Closed(
                            frame.map(|f| f.reason.as_str().to_owned()),
                        ));
                    }
                    Some(Ok(_)) => {}
                }
            }
        };
        tokio::time::timeout(REPLY_DEADLINE, read)
            .await
            .map_err(|_| SimTabletError::Timeout(REPLY_DEADLINE, what))?
    }
}

fn now_ms() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64() * 1000.0)
        .unwrap_or(0.0)
}
