//! The daemon's side of the tablet: [`TabletHub`] knows the connected tablets,
//! the layout and phase they show and the landmark being recorded, turns each pen
//! contact into a [`Touch`] (Δ in CSS px and mm, computed here, never by the
//! page) and fans touches out to whoever listens (the console, the record step,
//! the check). While the camera captures, it switches the page's [`Pattern`]
//! and waits until every tablet has painted it ([`TabletHub::show_pattern`]).
//!
//! No sockets here: the WebSocket session in [`crate::http`] feeds the hub; tests
//! and the simulated cell can drive it directly. The lock is a std `Mutex` held
//! only for short sections with no `.await` in them.

pub mod capture;
mod delta;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use protocol::layout::{Layout, Screen};
use protocol::tablet::{
    Ack, Contact, ContactPoint, Delta, Draw, Hello, Hover, InputFilter, LandmarkSize, Pattern,
    Phase, PointerType, Show, Shown,
};
use serde::Serialize;
use tokio::sync::{broadcast, watch};

pub use delta::delta;

/// How many touches a slow subscriber may fall behind before it sees `Lagged`.
const TOUCH_BACKLOG: usize = 64;

/// A connected tablet's id (unique for the daemon's lifetime).
pub type TabletId = u64;

/// One pen contact, measured against the landmark being recorded.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Touch {
    /// The tablet that reported it.
    pub tablet_id: TabletId,
    /// The page's sequence number for the contact.
    pub seq: u64,
    /// What touched (pen unless other input was enabled).
    pub pointer_type: PointerType,
    /// Where, in fractional CSS px, with pressure and timestamp.
    pub contact: ContactPoint,
    /// Δ = contact − landmark (CSS px and mm); `None` when no landmark is active.
    pub delta: Option<Delta>,
}

/// A pen hovering above a tablet's screen, in its digitiser's range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PenHover {
    /// The tablet that reported it.
    pub tablet_id: TabletId,
    /// What hovers.
    pub pointer_type: PointerType,
    /// Where, CSS px (pressure 0).
    pub point: ContactPoint,
}

/// What the hub knows of one connected tablet (from its latest `hello`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TabletInfo {
    /// The connection's id.
    pub id: TabletId,
    /// Its latest hello: devicePixelRatio, viewport, screen, user agent.
    pub hello: Hello,
    /// Contacts received on this connection.
    pub contacts: u64,
    /// The latest pattern the page said it painted (its `seq`), if any.
    pub shown: Option<u64>,
}

/// A snapshot for the console: who is connected and what they show.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HubStatus {
    /// Connected tablets, by id.
    pub tablets: Vec<TabletInfo>,
    /// What every tablet is told to show.
    pub show: Show,
    /// The screen the daemon converts Δ with.
    pub screen: Screen,
}

/// Why the hub refused a request.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HubError {
    /// The layout has no landmark with this id.
    #[error("the layout has no landmark {0}")]
    UnknownLandmark(u32),
    /// The layout has two landmarks with this id.
    #[error("the layout has landmark id {0} twice")]
    DuplicateLandmark(u32),
    /// The connection id is not (or no longer) registered.
    #[error("tablet {0} is not connected")]
    UnknownTablet(TabletId),
    /// The tablet sent a pointer type the hub does not accept now.
    #[error("{0:?} input is ignored (only {1:?} is accepted)")]
    InputIgnored(PointerType, InputFilter),
    /// The page says it painted a pattern the daemon never sent.
    #[error("the page reports pattern {shown} as painted, but the latest sent is {latest}")]
    UnknownPattern {
        /// What the page reported.
        shown: u64,
        /// The latest pattern sent.
        latest: u64,
    },
    /// No tablet is connected to show the pattern.
    #[error("no tablet is connected: open the tablet page")]
    NoTablet,
    /// Some tablets did not paint the pattern in time.
    #[error(
        "tablet {} did not show the capture page within {} ms (is the page in the foreground, the screen on?)",
        ids_text(.tablets), .waited.as_millis()
    )]
    NotShown {
        /// The pattern's seq.
        seq: u64,
        /// The tablets that had not painted it.
        tablets: Vec<TabletId>,
        /// How long the hub waited.
        waited: Duration,
    },
}

fn ids_text(ids: &[TabletId]) -> String {
    let ids: Vec<String> = ids.iter().map(u64::to_string).collect();
    ids.join(", ")
}

#[derive(Debug)]
struct Tablets {
    next_id: TabletId,
    connected: BTreeMap<TabletId, TabletInfo>,
}

#[derive(Debug)]
struct Inner {
    screen: Screen,
    tablets: Mutex<Tablets>,
    show: watch::Sender<Show>,
    touches: broadcast::Sender<Touch>,
    /// The pen in range, if any (only the latest report matters).
    hover: watch::Sender<Option<PenHover>>,
    connected: watch::Sender<usize>,
    /// Counts `shown` reports (and connects and disconnects), so that a waiter
    /// re-checks the tablets on every change.
    shown: watch::Sender<u64>,
}

/// The tablet hub: cheap to clone, every clone is the same hub.
#[derive(Debug, Clone)]
pub struct TabletHub {
    inner: Arc<Inner>,
}

impl TabletHub {
    /// A hub showing `layout` in the capture phase, converting Δ with `screen`.
    ///
    /// # Errors
    /// [`HubError::DuplicateLandmark`] when two landmarks share an id.
    pub fn new(
        layout: Layout,
        screen: Screen,
        landmark_size: LandmarkSize,
        input: InputFilter,
    ) -> Result<Self, HubError> {
        if let Some(id) = layout.duplicate_id() {
            return Err(HubError::DuplicateLandmark(id));
        }
        let show = Show {
            layout,
            phase: Phase::Capture,
            active_landmark: None,
            landmark_size,
            input,
            pattern: Pattern::default(),
        };
        Ok(Self {
            inner: Arc::new(Inner {
                screen,
                tablets: Mutex::new(Tablets {
                    next_id: 1,
                    connected: BTreeMap::new(),
                }),
                show: watch::Sender::new(show),
                touches: broadcast::Sender::new(TOUCH_BACKLOG),
                hover: watch::Sender::new(None),
                connected: watch::Sender::new(0),
                shown: watch::Sender::new(0),
            }),
        })
    }

    /// The screen Δ is converted with.
    pub fn screen(&self) -> Screen {
        self.inner.screen
    }

    /// What the tablets are told to show now.
    pub fn show(&self) -> Show {
        self.inner.show.borrow().clone()
    }

    /// A receiver that sees every change of [`TabletHub::show`] (only the latest
    /// value matters, so there is no backlog).
    pub fn watch_show(&self) -> watch::Receiver<Show> {
        self.inner.show.subscribe()
    }

    /// Switches every tablet to `phase`.
    pub fn set_phase(&self, phase: Phase) {
        self.inner.show.send_if_modified(|s| {
            let changed = s.phase != phase;
            s.phase = phase;
            changed
        });
    }

    /// Replaces the layout. The active landmark is cleared if the new layout
    /// does not have it.
    ///
    /// # Errors
    /// [`HubError::DuplicateLandmark`] when two landmarks share an id.
    pub fn set_layout(&self, layout: Layout) -> Result<(), HubError> {
        if let Some(id) = layout.duplicate_id() {
            return Err(HubError::DuplicateLandmark(id));
        }
        self.inner.show.send_modify(|s| {
            if s.active_landmark.is_some_and(|id| layout.get(id).is_none()) {
                s.active_landmark = None;
            }
            s.layout = layout;
        });
        Ok(())
    }

    /// Sets (or clears, with `None`) the landmark contacts are measured against.
    ///
    /// # Errors
    /// [`HubError::UnknownLandmark`] when the layout has no such landmark.
    pub fn set_active_landmark(&self, id: Option<u32>) -> Result<(), HubError> {
        if let Some(id) = id
            && self.inner.show.borrow().layout.get(id).is_none()
        {
            return Err(HubError::UnknownLandmark(id));
        }
        self.inner.show.send_if_modified(|s| {
            let changed = s.active_landmark != id;
            s.active_landmark = id;
            changed
        });
        Ok(())
    }

    /// Sets which pointer types the tablets report.
    pub fn set_input(&self, input: InputFilter) {
        self.inner.show.send_if_modified(|s| {
            let changed = s.input != input;
            s.input = input;
            changed
        });
    }

    /// Shows `draw` on every tablet as a new pattern and waits, at most
    /// `limit`, until each connected tablet has painted it; returns the
    /// pattern's seq. The camera's frames from then on show it (give the
    /// camera its own latency on top).
    ///
    /// # Errors
    /// [`HubError::NoTablet`] when none is connected, [`HubError::NotShown`]
    /// naming the tablets that had not painted it in time.
    pub async fn show_pattern(&self, draw: Draw, limit: Duration) -> Result<u64, HubError> {
        let mut changes = self.inner.shown.subscribe();
        let seq = self.set_pattern(draw);
        let deadline = tokio::time::Instant::now() + limit;
        loop {
            changes.mark_unchanged();
            let waiting = self.not_shown(seq);
            match waiting {
                None => return Err(HubError::NoTablet),
                Some(w) if w.is_empty() => return Ok(seq),
                Some(tablets) => {
                    if tokio::time::timeout_at(deadline, changes.changed())
                        .await
                        .is_err()
                    {
                        return Err(HubError::NotShown {
                            seq,
                            tablets,
                            waited: limit,
                        });
                    }
                }
            }
        }
    }

    /// Shows `draw` on every tablet as a new pattern, without waiting; returns
    /// its seq.
    pub fn set_pattern(&self, draw: Draw) -> u64 {
        let mut seq = 0;
        self.inner.show.send_modify(|s| {
            s.pattern = Pattern {
                seq: s.pattern.seq + 1,
                draw,
            };
            seq = s.pattern.seq;
        });
        seq
    }

    /// The connected tablets that have not painted pattern `seq` yet (`None`:
    /// no tablet is connected).
    fn not_shown(&self, seq: u64) -> Option<Vec<TabletId>> {
        let tablets = self.lock();
        if tablets.connected.is_empty() {
            return None;
        }
        Some(
            tablets
                .connected
                .values()
                .filter(|t| t.shown.is_none_or(|s| s < seq))
                .map(|t| t.id)
                .collect(),
        )
    }

    /// A tablet painted a pattern.
    ///
    /// # Errors
    /// [`HubError::UnknownTablet`] when `id` is not connected,
    /// [`HubError::UnknownPattern`] for a pattern never sent.
    pub fn shown(&self, id: TabletId, shown: &Shown) -> Result<(), HubError> {
        let latest = self.inner.show.borrow().pattern.seq;
        if shown.seq > latest {
            return Err(HubError::UnknownPattern {
                shown: shown.seq,
                latest,
            });
        }
        {
            let mut tablets = self.lock();
            let info = tablets
                .connected
                .get_mut(&id)
                .ok_or(HubError::UnknownTablet(id))?;
            info.shown = Some(info.shown.map_or(shown.seq, |s| s.max(shown.seq)));
        }
        self.inner.shown.send_modify(|n| *n += 1);
        Ok(())
    }

    /// Every touch from now on. A subscriber more than a few dozen touches
    /// behind gets `RecvError::Lagged`.
    pub fn subscribe(&self) -> broadcast::Receiver<Touch> {
        self.inner.touches.subscribe()
    }

    /// The pen hovering in range now, if any: updated on every hover report,
    /// cleared when the pen leaves the range, touches or its tablet goes.
    pub fn watch_hover(&self) -> watch::Receiver<Option<PenHover>> {
        self.inner.hover.subscribe()
    }

    /// Records a hover report.
    ///
    /// # Errors
    /// [`HubError::InputIgnored`] for a pointer type not accepted now,
    /// [`HubError::UnknownTablet`] when `id` is not connected.
    pub fn hover(&self, id: TabletId, hover: &Hover) -> Result<(), HubError> {
        let show = self.show();
        if !show.input.accepts(hover.pointer_type) {
            return Err(HubError::InputIgnored(hover.pointer_type, show.input));
        }
        if !self.lock().connected.contains_key(&id) {
            return Err(HubError::UnknownTablet(id));
        }
        let now = hover.point.map(|point| PenHover {
            tablet_id: id,
            pointer_type: hover.pointer_type,
            point,
        });
        self.inner.hover.send_replace(now);
        Ok(())
    }

    /// Clears the hover if it came from tablet `id`.
    fn clear_hover(&self, id: TabletId) {
        self.inner.hover.send_if_modified(|h| match h {
            Some(p) if p.tablet_id == id => {
                *h = None;
                true
            }
            _ => false,
        });
    }

    /// The number of connected tablets, updated on every connect and
    /// disconnect ("tablet not connected" in the console; tests wait on it).
    pub fn watch_connected(&self) -> watch::Receiver<usize> {
        self.inner.connected.subscribe()
    }

    /// Who is connected and what they show.
    pub fn status(&self) -> HubStatus {
        let tablets = self.lock().connected.values().cloned().collect::<Vec<_>>();
        HubStatus {
            tablets,
            show: self.show(),
            screen: self.inner.screen,
        }
    }

    /// Registers a tablet after its first `hello`; returns its id.
    pub fn connect(&self, hello: Hello) -> TabletId {
        let mut tablets = self.lock();
        let id = tablets.next_id;
        tablets.next_id += 1;
        tablets.connected.insert(
            id,
            TabletInfo {
                id,
                hello,
                contacts: 0,
                shown: None,
            },
        );
        self.inner.connected.send_replace(tablets.connected.len());
        drop(tablets);
        self.inner.shown.send_modify(|n| *n += 1);
        id
    }

    /// Records a repeated `hello` (new viewport or ratio).
    ///
    /// # Errors
    /// [`HubError::UnknownTablet`] when `id` is not connected.
    pub fn update(&self, id: TabletId, hello: Hello) -> Result<(), HubError> {
        let mut tablets = self.lock();
        let info = tablets
            .connected
            .get_mut(&id)
            .ok_or(HubError::UnknownTablet(id))?;
        info.hello = hello;
        Ok(())
    }

    /// Forgets a tablet whose connection ended.
    pub fn disconnect(&self, id: TabletId) {
        let mut tablets = self.lock();
        tablets.connected.remove(&id);
        self.inner.connected.send_replace(tablets.connected.len());
        drop(tablets);
        self.clear_hover(id);
        // A waiter may have been waiting for this one only.
        self.inner.shown.send_modify(|n| *n += 1);
    }

    /// Measures a contact against the active landmark, publishes the [`Touch`]
    /// and returns the page's [`Ack`].
    ///
    /// # Errors
    /// [`HubError::InputIgnored`] for a pointer type not accepted now,
    /// [`HubError::UnknownTablet`] when `id` is not connected.
    pub fn contact(&self, id: TabletId, contact: &Contact) -> Result<Ack, HubError> {
        let show = self.show();
        if !show.input.accepts(contact.pointer_type) {
            return Err(HubError::InputIgnored(contact.pointer_type, show.input));
        }
        {
            let mut tablets = self.lock();
            let info = tablets
                .connected
                .get_mut(&id)
                .ok_or(HubError::UnknownTablet(id))?;
            info.contacts += 1;
        }
        let delta = show
            .active_landmark
            .and_then(|lid| show.layout.get(lid))
            .map(|l| delta(contact.point.x, contact.point.y, l, &self.inner.screen));
        let touch = Touch {
            tablet_id: id,
            seq: contact.seq,
            pointer_type: contact.pointer_type,
            contact: contact.point,
            delta,
        };
        // A pen on the glass no longer hovers.
        self.clear_hover(id);
        // No subscriber is fine: nobody is recording right now.
        let _ = self.inner.touches.send(touch);
        Ok(Ack {
            seq: contact.seq,
            delta,
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Tablets> {
        // A panic while holding this lock leaves plain data behind; keep serving.
        self.inner
            .tablets
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::tablet::{PROTOCOL_VERSION, Size};

    fn hub() -> TabletHub {
        TabletHub::new(
            Layout::paper(),
            Screen::SURFACE_PRO_7,
            LandmarkSize::CssPixel,
            InputFilter::PEN_ONLY,
        )
        .unwrap()
    }

    fn hello() -> Hello {
        Hello {
            protocol: PROTOCOL_VERSION,
            page_version: "test".into(),
            device_pixel_ratio: 2.0,
            viewport: Size {
                width: 1368.0,
                height: 912.0,
            },
            screen: Size {
                width: 1368.0,
                height: 912.0,
            },
            user_agent: "unit".into(),
        }
    }

    fn contact(seq: u64, pointer_type: PointerType, x: f64, y: f64) -> Contact {
        Contact {
            seq,
            pointer_type,
            point: ContactPoint {
                x,
                y,
                pressure: 0.5,
                timestamp_ms: 0.0,
            },
            coalesced: vec![],
        }
    }

    #[test]
    fn contacts_are_measured_against_the_active_landmark_and_published() {
        let hub = hub();
        let mut touches = hub.subscribe();
        let id = hub.connect(hello());
        hub.set_active_landmark(Some(4)).unwrap();
        let ack = hub
            .contact(id, &contact(1, PointerType::Pen, 722.0, 349.0))
            .unwrap();
        let d = ack.delta.unwrap();
        assert_eq!((d.landmark_id, d.dx, d.dy), (4, 2.0, -1.0));
        let touch = touches.try_recv().unwrap();
        assert_eq!(touch.delta, Some(d));
        assert_eq!(touch.tablet_id, id);
        assert_eq!(hub.status().tablets[0].contacts, 1);
    }

    #[test]
    fn without_an_active_landmark_there_is_no_delta() {
        let hub = hub();
        let id = hub.connect(hello());
        let ack = hub
            .contact(id, &contact(1, PointerType::Pen, 1.0, 1.0))
            .unwrap();
        assert_eq!(ack.delta, None);
    }

    #[test]
    fn mouse_and_touch_are_ignored_unless_enabled() {
        let hub = hub();
        let id = hub.connect(hello());
        let err = hub
            .contact(id, &contact(1, PointerType::Mouse, 1.0, 1.0))
            .unwrap_err();
        assert!(matches!(err, HubError::InputIgnored(PointerType::Mouse, _)));
        hub.set_input(InputFilter {
            pen: true,
            touch: true,
            mouse: true,
        });
        hub.contact(id, &contact(2, PointerType::Touch, 1.0, 1.0))
            .unwrap();
    }

    #[test]
    fn unknown_landmarks_and_tablets_are_refused() {
        let hub = hub();
        assert_eq!(
            hub.set_active_landmark(Some(99)),
            Err(HubError::UnknownLandmark(99))
        );
        assert_eq!(
            hub.contact(42, &contact(1, PointerType::Pen, 1.0, 1.0)),
            Err(HubError::UnknownTablet(42))
        );
        let mut layout = Layout::paper();
        layout.landmarks[1].id = 0;
        assert_eq!(hub.set_layout(layout), Err(HubError::DuplicateLandmark(0)));
    }

    #[test]
    fn show_changes_are_watched_and_a_vanished_landmark_is_cleared() {
        let hub = hub();
        let mut rx = hub.watch_show();
        rx.mark_unchanged();
        hub.set_active_landmark(Some(8)).unwrap();
        hub.set_phase(Phase::Touch);
        assert!(rx.has_changed().unwrap());
        assert_eq!(rx.borrow_and_update().active_landmark, Some(8));
        hub.set_layout(Layout::grid(
            &[100.0],
            &[100.0],
            protocol::layout::GridOrder::RowMajor,
        ))
        .unwrap();
        assert_eq!(hub.show().active_landmark, None);
        assert_eq!(hub.show().phase, Phase::Touch);
    }

    #[tokio::test]
    async fn a_pattern_is_shown_once_every_tablet_has_painted_it() {
        let hub = hub();
        let limit = Duration::from_secs(5);
        assert_eq!(
            hub.show_pattern(Draw::Blank, limit).await,
            Err(HubError::NoTablet)
        );
        let a = hub.connect(hello());
        let b = hub.connect(hello());
        let waiter = {
            let hub = hub.clone();
            tokio::spawn(async move { hub.show_pattern(Draw::Only(vec![1, 2]), limit).await })
        };
        let mut show = hub.watch_show();
        let seq = show
            .wait_for(|s| s.pattern.draw == Draw::Only(vec![1, 2]))
            .await
            .unwrap()
            .pattern
            .seq;
        let painted = |seq| Shown {
            seq,
            painted_at_ms: 0.0,
        };
        hub.shown(a, &painted(seq)).unwrap();
        assert!(!waiter.is_finished());
        // A page cannot have painted what was never sent.
        assert_eq!(
            hub.shown(b, &painted(seq + 1)),
            Err(HubError::UnknownPattern {
                shown: seq + 1,
                latest: seq
            })
        );
        hub.shown(b, &painted(seq)).unwrap();
        assert_eq!(waiter.await.unwrap(), Ok(seq));
        assert_eq!(hub.status().tablets[0].shown, Some(seq));
    }

    #[tokio::test]
    async fn a_tablet_that_does_not_paint_is_named() {
        let hub = hub();
        let a = hub.connect(hello());
        let b = hub.connect(hello());
        let limit = Duration::from_millis(100);
        let waiter = {
            let hub = hub.clone();
            tokio::spawn(async move { hub.show_pattern(Draw::Blank, limit).await })
        };
        let seq = hub
            .watch_show()
            .wait_for(|s| s.pattern.draw == Draw::Blank)
            .await
            .unwrap()
            .pattern
            .seq;
        hub.shown(
            a,
            &Shown {
                seq,
                painted_at_ms: 0.0,
            },
        )
        .unwrap();
        let err = waiter.await.unwrap().unwrap_err();
        assert_eq!(
            err,
            HubError::NotShown {
                seq,
                tablets: vec![b],
                waited: limit
            }
        );
        assert!(
            err.to_string().starts_with("tablet 2 did not show"),
            "{err}"
        );
        // The one that never paints leaves: the next pattern needs only `a`.
        hub.disconnect(b);
        let waiter = {
            let hub = hub.clone();
            tokio::spawn(async move { hub.show_pattern(Draw::All, limit).await })
        };
        let seq = hub
            .watch_show()
            .wait_for(|s| s.pattern.draw == Draw::All)
            .await
            .unwrap()
            .pattern
            .seq;
        hub.shown(
            a,
            &Shown {
                seq,
                painted_at_ms: 0.0,
            },
        )
        .unwrap();
        assert_eq!(waiter.await.unwrap(), Ok(seq));
    }

    #[test]
    fn disconnected_tablets_leave_the_status() {
        let hub = hub();
        let a = hub.connect(hello());
        let b = hub.connect(hello());
        assert_ne!(a, b);
        assert_eq!(*hub.watch_connected().borrow(), 2);
        hub.disconnect(a);
        assert_eq!(*hub.watch_connected().borrow(), 1);
        let ids: Vec<_> = hub.status().tablets.iter().map(|t| t.id).collect();
        assert_eq!(ids, vec![b]);
    }
}
