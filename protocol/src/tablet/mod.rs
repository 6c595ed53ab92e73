//! The tablet page's wire protocol: JSON text messages over one WebSocket between
//! the page (`web/tablet.js`) and the daemon. Pure serde types and a strict
//! decoder; no socket, no clock, no logging.
//!
//! # Conversation
//! 1. The page connects to `/ws/tablet` and sends [`Hello`] (its protocol version,
//!    devicePixelRatio, viewport and screen size in CSS px, user agent, page
//!    version). It may send `hello` again whenever its viewport or ratio changes.
//! 2. The daemon answers [`Welcome`] and then a [`Show`] (layout, phase, the
//!    landmark being recorded, how to draw), and a new [`Show`] whenever that
//!    changes.
//! 3. Each pen contact is a [`Contact`] (fractional CSS px, pressure, timestamp);
//!    the daemon answers an [`Ack`] with the Δ it computed against the landmark
//!    being recorded.
//! 4. While the camera captures, the daemon changes the show's [`Pattern`]
//!    page by page (the blank page, every landmark, coded groups of them); the
//!    page answers each with [`Shown`] once it has painted it, so that the
//!    daemon knows from when on the camera's frames show it.
//! 5. While an active pen hovers above the glass (in the digitiser's range,
//!    not touching), the page reports [`Hover`] with its position, at most
//!    once per animation frame, and one [`Hover`] without a position when the
//!    pen leaves the range: the robot's automatic touches descend fast until
//!    the pen is in range and slowly from there on.
//! 6. A message the daemon cannot use gets an [`ErrorReply`] with an
//!    [`ErrorCode`]; the connection stays open unless the code says otherwise.
//!
//! Every message is an object with a `"type"` tag in snake case. Unknown fields
//! are rejected so that the page and these types cannot drift apart silently; the
//! golden examples in `fixtures/tablet/` are checked against both.
//!
//! # Landmark position
//! A landmark's CSS position is the *centre* of the square the page draws: one
//! CSS px (s×s device px, s = devicePixelRatio) by default, or one device px by
//! option. A square of an odd number of device px cannot be centred on an even
//! device-pixel boundary; the page then starts it at `round(s·x − n/2)`.

use serde::{Deserialize, Serialize};

use crate::layout::Layout;

/// The protocol version this crate speaks. A `hello` with another version gets
/// [`ErrorCode::UnsupportedVersion`] and the connection is closed.
///
/// Version 2 added the show's [`Pattern`] and the page's [`Shown`]; version 3
/// the page's [`Hover`].
pub const PROTOCOL_VERSION: u32 = 3;

/// Largest message either side accepts, in bytes. A page message is a few
/// hundred bytes; a `show` with a few hundred landmarks stays well below this.
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024;

/// A width and a height in CSS px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Size {
    /// Width, CSS px.
    pub width: f64,
    /// Height, CSS px.
    pub height: f64,
}

/// Page → daemon, first message and on every viewport or ratio change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hello {
    /// The protocol version the page speaks ([`PROTOCOL_VERSION`]).
    pub protocol: u32,
    /// The page's own version string (the daemon embeds it; a stale cached page
    /// shows up here).
    pub page_version: String,
    /// `window.devicePixelRatio`.
    pub device_pixel_ratio: f64,
    /// `innerWidth` × `innerHeight`, CSS px.
    pub viewport: Size,
    /// `screen.width` × `screen.height`, CSS px.
    pub screen: Size,
    /// `navigator.userAgent`.
    pub user_agent: String,
}

/// The kind of pointer that produced a contact (the DOM's `pointerType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointerType {
    /// A stylus on the digitiser: the measuring instrument.
    Pen,
    /// A finger (ignored by default: palms rest on tablets).
    Touch,
    /// A mouse (ignored by default).
    Mouse,
}

/// One sampled point of a contact.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactPoint {
    /// `clientX`, fractional CSS px from the page's left edge.
    pub x: f64,
    /// `clientY`, fractional CSS px from the page's top edge.
    pub y: f64,
    /// Normalised pressure 0..=1 (`PointerEvent.pressure`).
    pub pressure: f64,
    /// When the point was sampled: ms since the Unix epoch, fractional
    /// (`performance.timeOrigin + event.timeStamp`).
    pub timestamp_ms: f64,
}

/// Page → daemon: a pointer came down on the screen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contact {
    /// The page's sequence number for this contact; the [`Ack`] repeats it.
    pub seq: u64,
    /// What touched the screen.
    pub pointer_type: PointerType,
    /// The first contact point (the `pointerdown` event itself).
    pub point: ContactPoint,
    /// The coalesced points the browser merged into that event, oldest first
    /// (often empty or just the point itself).
    #[serde(default)]
    pub coalesced: Vec<ContactPoint>,
}

/// Page → daemon: a pointer hovers above the screen without touching it (an
/// active pen in its digitiser's range: `pointerType` pen, `buttons` 0,
/// pressure 0), or has left the range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hover {
    /// What hovers (pen; other types only when the show accepts them).
    pub pointer_type: PointerType,
    /// Where it is, pressure 0; `None`: it has left the range
    /// (`pointerleave`, `pointerout` or `pointercancel`).
    pub point: Option<ContactPoint>,
}

/// What the page shows, and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// The camera looks: every landmark and nothing else.
    #[default]
    Capture,
    /// The operator jogs the pen to one landmark: the one being recorded is
    /// marked with a light ring the camera never needs to see.
    Touch,
    /// The robot touches the landmarks by itself; the page shows each Δ.
    Check,
}

/// How large the page draws a landmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LandmarkSize {
    /// One CSS px: s×s device px (the paper's logical-pixel setup).
    #[default]
    CssPixel,
    /// One device px.
    DevicePixel,
}

/// Which pointer types the page reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputFilter {
    /// Report pen contacts.
    pub pen: bool,
    /// Report finger contacts.
    pub touch: bool,
    /// Report mouse presses.
    pub mouse: bool,
}

impl InputFilter {
    /// Pen only: the default, because a resting palm or a stray click must never
    /// count as a measurement.
    pub const PEN_ONLY: InputFilter = InputFilter {
        pen: true,
        touch: false,
        mouse: false,
    };

    /// Whether contacts of this pointer type are accepted.
    pub fn accepts(&self, pointer: PointerType) -> bool {
        match pointer {
            PointerType::Pen => self.pen,
            PointerType::Touch => self.touch,
            PointerType::Mouse => self.mouse,
        }
    }
}

impl Default for InputFilter {
    fn default() -> Self {
        Self::PEN_ONLY
    }
}

/// Daemon → page: the first reply to a valid [`Hello`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Welcome {
    /// The protocol version the daemon speaks.
    pub protocol: u32,
    /// The id the daemon gave this tablet connection.
    pub tablet_id: u64,
}

/// Which of the layout's landmarks the page draws.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Draw {
    /// Every landmark (what the operator sees outside a capture).
    #[default]
    All,
    /// None: the blank page the camera's difference images start from.
    Blank,
    /// Only the landmarks with these ids (one coded group of a capture).
    Only(Vec<u32>),
}

impl Draw {
    /// Whether the landmark `id` is drawn.
    pub fn includes(&self, id: u32) -> bool {
        match self {
            Draw::All => true,
            Draw::Blank => false,
            Draw::Only(ids) => ids.contains(&id),
        }
    }
}

/// The page pattern being shown, numbered so that the page can say when it is
/// on screen ([`Shown`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Pattern {
    /// Goes up by one with every new pattern (0: the daemon's first).
    pub seq: u64,
    /// What is drawn.
    pub draw: Draw,
}

/// Daemon → page: what to draw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Show {
    /// The landmarks, CSS px.
    pub layout: Layout,
    /// The phase.
    pub phase: Phase,
    /// The landmark being recorded or checked, if any.
    pub active_landmark: Option<u32>,
    /// How large a landmark is drawn.
    pub landmark_size: LandmarkSize,
    /// Which pointer types to report.
    pub input: InputFilter,
    /// Which landmarks are drawn (all of them, except while the camera
    /// captures).
    pub pattern: Pattern,
}

/// Page → daemon: the pattern `seq` is on screen (sent once the page has
/// painted it: after the animation frame that drew it and the next one).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shown {
    /// The pattern's `seq`.
    pub seq: u64,
    /// When it was painted: ms since the Unix epoch, fractional
    /// (`performance.timeOrigin + performance.now()`).
    pub painted_at_ms: f64,
}

/// The offset of a contact from the landmark being recorded: Δ = contact − landmark.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Delta {
    /// The landmark the contact was measured against.
    pub landmark_id: u32,
    /// Δx, CSS px (right positive).
    pub dx: f64,
    /// Δy, CSS px (down positive).
    pub dy: f64,
    /// Δx, mm on the panel.
    pub dx_mm: f64,
    /// Δy, mm on the panel.
    pub dy_mm: f64,
}

/// Daemon → page: a contact was received.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ack {
    /// The contact's `seq`.
    pub seq: u64,
    /// The Δ against the landmark being recorded; `None` when no landmark is.
    pub delta: Option<Delta>,
}

/// Why the daemon rejected a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// Not JSON, not an object, a missing `type`, or a known type with wrong or
    /// unknown fields.
    Malformed,
    /// A `type` this protocol version does not know.
    UnknownType,
    /// The `hello` asked for another protocol version (the daemon closes).
    UnsupportedVersion,
    /// A message before the `hello` (the daemon closes).
    HelloRequired,
    /// A binary frame (this protocol is JSON text only).
    BinaryNotSupported,
    /// A contact with a pointer type the daemon does not accept now.
    InputIgnored,
    /// Too many tablets are connected (the daemon closes).
    TooManyTablets,
}

/// Daemon → page: a typed error reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorReply {
    /// What kind of error.
    pub code: ErrorCode,
    /// A sentence for the person at the tablet (and the logs).
    pub message: String,
    /// The `seq` of the contact it refers to, if any.
    pub seq: Option<u64>,
}

/// Every message the page sends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum PageMessage {
    /// See [`Hello`].
    Hello(Hello),
    /// See [`Contact`].
    Contact(Contact),
    /// See [`Shown`].
    Shown(Shown),
    /// See [`Hover`].
    Hover(Hover),
}

/// Every message the daemon sends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum DaemonMessage {
    /// See [`Welcome`].
    Welcome(Welcome),
    /// See [`Show`].
    Show(Show),
    /// See [`Ack`].
    Ack(Ack),
    /// See [`ErrorReply`].
    Error(ErrorReply),
}

/// Why a text message could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Not JSON, not an object, no string `type`, or bad fields.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// A well-formed message of a type this version does not know.
    #[error("unknown message type {0:?}")]
    UnknownType(String),
    /// Longer than [`MAX_MESSAGE_BYTES`].
    #[error("message of {0} bytes is larger than the limit of {MAX_MESSAGE_BYTES}")]
    TooLarge(usize),
}

impl DecodeError {
    /// The error code to send back for this failure.
    pub fn code(&self) -> ErrorCode {
        match self {
            DecodeError::Malformed(_) | DecodeError::TooLarge(_) => ErrorCode::Malformed,
            DecodeError::UnknownType(_) => ErrorCode::UnknownType,
        }
    }
}

const PAGE_TYPES: &[&str] = &["hello", "contact", "shown", "hover"];
const DAEMON_TYPES: &[&str] = &["welcome", "show", "ack", "error"];

fn decode_tagged<T: serde::de::DeserializeOwned>(
    text: &str,
    known: &[&str],
) -> Result<T, DecodeError> {
    if text.len() > MAX_MESSAGE_BYTES {
        return Err(DecodeError::TooLarge(text.len()));
    }
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    let kind = value
        .as_object()
        .ok_or_else(|| DecodeError::Malformed("not a JSON object".into()))?
        .get("type")
        .and_then(serde_json::Value::as_str)
        .ok_or_else(|| DecodeError::Malformed("no string field `type`".into()))?;
    if !known.contains(&kind) {
        return Err(DecodeError::UnknownType(kind.to_owned()));
    }
    serde_json::from_value(value).map_err(|e| DecodeError::Malformed(e.to_string()))
}

impl PageMessage {
    /// Decodes one text frame from the page.
    ///
    /// # Errors
    /// [`DecodeError::UnknownType`] for a type this version does not know,
    /// [`DecodeError::Malformed`] for anything else that is not exactly a page
    /// message, [`DecodeError::TooLarge`] past [`MAX_MESSAGE_BYTES`].
    pub fn decode(text: &str) -> Result<Self, DecodeError> {
        decode_tagged(text, PAGE_TYPES)
    }

    /// Encodes the message as one JSON text frame.
    pub fn encode(&self) -> String {
        serde_json::to_string(self).expect("page messages always serialise")
    }
}

impl DaemonMessage {
    /// Decodes one text frame from the daemon.
    ///
    /// # Errors
    /// As [`PageMessage::decode`].
    pub fn decode(text: &str) -> Result<Self, DecodeError> {
        decode_tagged(text, DAEMON_TYPES)
    }

    /// Encodes the message as one JSON text frame.
    pub fn encode(&self) -> String {
        serde_json::to_string(self).expect("daemon messages always serialise")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_type_is_typed() {
        let err = PageMessage::decode(r#"{"type":"dance","x":1}"#).unwrap_err();
        assert_eq!(err, DecodeError::UnknownType("dance".into()));
        assert_eq!(err.code(), ErrorCode::UnknownType);
    }

    #[test]
    fn malformed_inputs_are_typed() {
        for text in [
            "",
            "not json",
            "[1,2]",
            r#"{"x":1}"#,
            r#"{"type":5}"#,
            r#"{"type":"contact","seq":1}"#,
            r#"{"type":"contact","seq":1,"pointer_type":"pen","point":{"x":1,"y":2,"pressure":0.5,"timestamp_ms":1},"extra":1}"#,
            r#"{"type":"contact","seq":1,"pointer_type":"laser","point":{"x":1,"y":2,"pressure":0.5,"timestamp_ms":1}}"#,
        ] {
            let err = PageMessage::decode(text).unwrap_err();
            assert!(matches!(err, DecodeError::Malformed(_)), "{text}: {err}");
            assert_eq!(err.code(), ErrorCode::Malformed);
        }
    }

    #[test]
    fn oversized_messages_are_refused_before_parsing() {
        let text = format!(
            r#"{{"type":"hello","pad":"{}"}}"#,
            "x".repeat(MAX_MESSAGE_BYTES)
        );
        assert!(matches!(
            PageMessage::decode(&text),
            Err(DecodeError::TooLarge(_))
        ));
    }

    #[test]
    fn daemon_messages_round_trip() {
        let msg = DaemonMessage::Show(Show {
            layout: Layout::paper(),
            phase: Phase::Touch,
            active_landmark: Some(3),
            landmark_size: LandmarkSize::DevicePixel,
            input: InputFilter::PEN_ONLY,
            pattern: Pattern {
                seq: 12,
                draw: Draw::Only(vec![1, 3, 5]),
            },
        });
        assert_eq!(DaemonMessage::decode(&msg.encode()).unwrap(), msg);
    }

    #[test]
    fn draw_says_which_landmarks_are_drawn() {
        assert!(Draw::All.includes(7));
        assert!(!Draw::Blank.includes(7));
        assert!(Draw::Only(vec![2, 7]).includes(7));
        assert!(!Draw::Only(vec![2, 7]).includes(3));
    }

    #[test]
    fn input_filter_defaults_to_pen_only() {
        let f = InputFilter::default();
        assert!(f.accepts(PointerType::Pen));
        assert!(!f.accepts(PointerType::Touch));
        assert!(!f.accepts(PointerType::Mouse));
    }
}

/// The golden examples in `fixtures/tablet/` decode to exactly these values and
/// encode back to the same JSON: the page (`web/tablet.js`) is written against
/// the same files, and the browser test checks what it really sends.
#[cfg(test)]
mod golden {
    use super::*;
    use crate::layout::Layout;

    fn same_json(a: &str, b: &str) {
        let a: serde_json::Value = serde_json::from_str(a).unwrap();
        let b: serde_json::Value = serde_json::from_str(b).unwrap();
        assert_eq!(a, b);
    }

    fn page(text: &str, expected: PageMessage) {
        assert_eq!(PageMessage::decode(text).unwrap(), expected);
        same_json(&expected.encode(), text);
    }

    fn daemon(text: &str, expected: DaemonMessage) {
        assert_eq!(DaemonMessage::decode(text).unwrap(), expected);
        same_json(&expected.encode(), text);
    }

    #[test]
    fn hello() {
        page(
            include_str!("../../../fixtures/tablet/hello.json"),
            PageMessage::Hello(Hello {
                protocol: PROTOCOL_VERSION,
                page_version: "1".into(),
                device_pixel_ratio: 2.0,
                viewport: Size { width: 1368.0, height: 912.0 },
                screen: Size { width: 1368.0, height: 912.0 },
                user_agent: "Mozilla/5.0 (Windows NT 10.0; Win64; x64) AppleWebKit/537.36 (KHTML, like Gecko) Chrome/120.0.0.0 Safari/537.36".into(),
            }),
        );
    }

    #[test]
    fn contact() {
        let point = ContactPoint {
            x: 721.25,
            y: 348.5,
            pressure: 0.41,
            timestamp_ms: 1_765_638_000_123.25,
        };
        page(
            include_str!("../../../fixtures/tablet/contact.json"),
            PageMessage::Contact(Contact {
                seq: 7,
                pointer_type: PointerType::Pen,
                point,
                coalesced: vec![point],
            }),
        );
    }

    #[test]
    fn hover() {
        page(
            include_str!("../../../fixtures/tablet/hover.json"),
            PageMessage::Hover(Hover {
                pointer_type: PointerType::Pen,
                point: Some(ContactPoint {
                    x: 684.5,
                    y: 455.75,
                    pressure: 0.0,
                    timestamp_ms: 1_765_638_000_789.5,
                }),
            }),
        );
        page(
            include_str!("../../../fixtures/tablet/hover-left.json"),
            PageMessage::Hover(Hover {
                pointer_type: PointerType::Pen,
                point: None,
            }),
        );
    }

    #[test]
    fn welcome() {
        daemon(
            include_str!("../../../fixtures/tablet/welcome.json"),
            DaemonMessage::Welcome(Welcome {
                protocol: PROTOCOL_VERSION,
                tablet_id: 1,
            }),
        );
    }

    #[test]
    fn show() {
        daemon(
            include_str!("../../../fixtures/tablet/show.json"),
            DaemonMessage::Show(Show {
                layout: Layout::paper(),
                phase: Phase::Touch,
                active_landmark: Some(4),
                landmark_size: LandmarkSize::CssPixel,
                input: InputFilter::PEN_ONLY,
                pattern: Pattern::default(),
            }),
        );
    }

    #[test]
    fn show_coded() {
        daemon(
            include_str!("../../../fixtures/tablet/show-coded.json"),
            DaemonMessage::Show(Show {
                layout: Layout::paper(),
                phase: Phase::Capture,
                active_landmark: None,
                landmark_size: LandmarkSize::CssPixel,
                input: InputFilter::PEN_ONLY,
                pattern: Pattern {
                    seq: 5,
                    draw: Draw::Only(vec![1, 3, 5, 7]),
                },
            }),
        );
    }

    #[test]
    fn show_blank() {
        daemon(
            include_str!("../../../fixtures/tablet/show-blank.json"),
            DaemonMessage::Show(Show {
                layout: Layout::paper(),
                phase: Phase::Capture,
                active_landmark: None,
                landmark_size: LandmarkSize::CssPixel,
                input: InputFilter::PEN_ONLY,
                pattern: Pattern {
                    seq: 4,
                    draw: Draw::Blank,
                },
            }),
        );
    }

    #[test]
    fn shown() {
        page(
            include_str!("../../../fixtures/tablet/shown.json"),
            PageMessage::Shown(Shown {
                seq: 5,
                painted_at_ms: 1_765_638_000_456.5,
            }),
        );
    }

    #[test]
    fn ack() {
        let k = crate::layout::Screen::SURFACE_PRO_7.mm_per_css_px();
        daemon(
            include_str!("../../../fixtures/tablet/ack.json"),
            DaemonMessage::Ack(Ack {
                seq: 7,
                delta: Some(Delta {
                    landmark_id: 4,
                    dx: 1.25,
                    dy: -1.5,
                    dx_mm: 1.25 * k,
                    dy_mm: -1.5 * k,
                }),
            }),
        );
    }

    #[test]
    fn error() {
        daemon(
            include_str!("../../../fixtures/tablet/error.json"),
            DaemonMessage::Error(ErrorReply {
                code: ErrorCode::UnknownType,
                message: DecodeError::UnknownType("dance".into()).to_string(),
                seq: None,
            }),
        );
    }
}
