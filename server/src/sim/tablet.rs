//! A simulated tablet: a WebSocket client that speaks exactly the page's
//! messages (`protocol::tablet`), so the daemon cannot tell it from
//! `web/tablet.js`. The simulated cell calls [`SimTablet::touch`] when its pen
//! tip reaches the screen; tests use it to poke the daemon with anything.
//!
//! Like the page, it paints every show's pattern on its screen ([`SimScreen`],
//! which the simulated camera looks at) and says `shown` once it has.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use futures_util::{SinkExt, StreamExt};
use protocol::layout::Layout;
use protocol::tablet::{
    Ack, Contact, ContactPoint, DaemonMessage, DecodeError, Draw, ErrorReply, Hello, Hover,
    PROTOCOL_VERSION, PageMessage, PointerType, Show, Shown, Size, Welcome,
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

/// How many painted patterns a [`SimScreen`] remembers (a frame's exposure
/// spans a few at most).
const SCREEN_HISTORY: usize = 8;

/// What a simulated tablet's screen showed lately, and when: what the
/// simulated camera sees. Cheap to clone; every clone is the same screen.
#[derive(Debug, Clone, Default)]
pub struct SimScreen(Arc<Mutex<VecDeque<Painted>>>);

#[derive(Debug, Clone)]
struct Painted {
    layout: Layout,
    draw: Draw,
    at: Instant,
}

impl SimScreen {
    /// A screen that has painted nothing yet (the camera then sees every
    /// landmark, as on a page that shows them all).
    pub fn new() -> Self {
        Self::default()
    }

    /// The page painted `show` now.
    pub fn paint(&self, show: &Show) {
        let mut history = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        history.push_back(Painted {
            layout: show.layout.clone(),
            draw: show.pattern.draw.clone(),
            at: Instant::now(),
        });
        while history.len() > SCREEN_HISTORY {
            history.pop_front();
        }
    }

    /// For each landmark id in `ids`, the fraction of the exposure from
    /// `start` to `end` during which the screen drew it (a pattern that changed
    /// during the exposure shows blended, as it does on a real sensor).
    pub fn drawn_during(&self, ids: &[u32], start: Instant, end: Instant) -> Vec<f32> {
        let history = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        if history.is_empty() {
            return vec![1.0; ids.len()];
        }
        let drawn = |p: &Painted, id: u32| p.draw.includes(id) && p.layout.get(id).is_some();
        let span = end.saturating_duration_since(start).as_secs_f64();
        let mut out = vec![0f32; ids.len()];
        for (i, p) in history.iter().enumerate() {
            // This pattern was on screen from its paint to the next one's (the
            // oldest remembered one: since before anything that matters).
            let from = if i == 0 { start.min(p.at) } else { p.at };
            let to = history.get(i + 1).map_or(end.max(p.at), |next| next.at);
            let weight = if span > 0.0 {
                let a = from.max(start);
                let b = to.min(end);
                b.saturating_duration_since(a).as_secs_f64() / span
            } else if from <= end && (end < to || i + 1 == history.len()) {
                1.0
            } else {
                0.0
            };
            if weight > 0.0 {
                for (o, &id) in out.iter_mut().zip(ids) {
                    if drawn(p, id) {
                        *o += weight as f32;
                    }
                }
            }
        }
        out
    }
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
    screen: SimScreen,
    // Whether each show is answered with `shown` (as the page does).
    answer_shown: bool,
    // A `shown` not known to be sent yet (its send may have been cancelled,
    // inside a `select!`): sent before anything is read.
    owed_shown: Option<Shown>,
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
        Self::connect_to_screen(url, hello, SimScreen::new()).await
    }

    /// [`SimTablet::connect`], painting on `screen` (the one the simulated
    /// camera looks at).
    ///
    /// # Errors
    /// As [`SimTablet::connect`].
    pub async fn connect_to_screen(
        url: &str,
        hello: Hello,
        screen: SimScreen,
    ) -> Result<Self, SimTabletError> {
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
            screen,
            answer_shown: true,
            owed_shown: None,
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

    /// The screen this tablet paints on.
    pub fn screen(&self) -> SimScreen {
        self.screen.clone()
    }

    /// Whether each show is answered with `shown` once painted (on by
    /// default, as the page does; off: a page that never gets to paint, like
    /// one in a background tab).
    pub fn set_answer_shown(&mut self, on: bool) {
        self.answer_shown = on;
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

    /// An active pen hovers at (`x_css`, `y_css`), or (`None`) has left the
    /// digitiser's range: sends the hover report (the daemon answers only
    /// when it refuses one; that error is read with the next messages).
    ///
    /// # Errors
    /// [`SimTabletError::WebSocket`] when the socket fails.
    pub async fn hover(&mut self, at: Option<(f64, f64)>) -> Result<(), SimTabletError> {
        let point = at.map(|(x, y)| ContactPoint {
            x,
            y,
            pressure: 0.0,
            timestamp_ms: now_ms(),
        });
        self.send(&PageMessage::Hover(Hover {
            pointer_type: PointerType::Pen,
            point,
        }))
        .await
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
        self.pay_shown().await?;
        let read = async {
            loop {
                match self.ws.next().await {
                    None => return Err(SimTabletError::Closed(None)),
                    Some(Err(e)) => return Err(SimTabletError::WebSocket(Box::new(e))),
                    Some(Ok(Message::Text(t))) => {
                        return Ok(DaemonMessage::decode(t.as_str())?);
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
        let m = tokio::time::timeout(REPLY_DEADLINE, read)
            .await
            .map_err(|_| SimTabletError::Timeout(REPLY_DEADLINE, what))??;
        if let DaemonMessage::Show(s) = &m {
            self.show = Some(s.clone());
            self.screen.paint(s);
            if self.answer_shown {
                self.owed_shown = Some(Shown {
                    seq: s.pattern.seq,
                    painted_at_ms: now_ms(),
                });
                self.pay_shown().await?;
            }
        }
        Ok(m)
    }

    /// Sends the `shown` still owed, if any (a repeated one is harmless: the
    /// daemon keeps the latest).
    async fn pay_shown(&mut self) -> Result<(), SimTabletError> {
        if let Some(shown) = self.owed_shown {
            self.send(&PageMessage::Shown(shown)).await?;
            self.owed_shown = None;
        }
        Ok(())
    }
}

fn now_ms() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64() * 1000.0)
        .unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::tablet::{InputFilter, LandmarkSize, Pattern, Phase};

    fn show(draw: Draw) -> Show {
        Show {
            layout: Layout::paper(),
            phase: Phase::Capture,
            active_landmark: None,
            landmark_size: LandmarkSize::CssPixel,
            input: InputFilter::PEN_ONLY,
            pattern: Pattern { seq: 1, draw },
        }
    }

    #[test]
    fn the_screen_blends_a_pattern_that_changes_during_the_exposure() {
        let screen = SimScreen::new();
        let ids = [0, 1, 2];
        let t0 = Instant::now();
        // Nothing painted yet: every landmark.
        assert_eq!(screen.drawn_during(&ids, t0, t0), vec![1.0; 3]);
        screen.paint(&show(Draw::Blank));
        std::thread::sleep(Duration::from_millis(20));
        screen.paint(&show(Draw::Only(vec![1, 2])));
        let mid = Instant::now();
        std::thread::sleep(Duration::from_millis(20));
        let end = Instant::now();
        // After the change: only 1 and 2, fully.
        assert_eq!(screen.drawn_during(&ids, mid, end), vec![0.0, 1.0, 1.0]);
        // Across it: 1 and 2 for the part after the change.
        let across = screen.drawn_during(&ids, t0, end);
        let after = end.duration_since(mid).as_secs_f32() / end.duration_since(t0).as_secs_f32();
        assert_eq!(across[0], 0.0);
        assert!((across[1] - after).abs() < 1e-2, "{across:?} vs {after}");
        // A zero-length exposure sees what is on screen then.
        assert_eq!(screen.drawn_during(&ids, end, end), vec![0.0, 1.0, 1.0]);
    }
}
