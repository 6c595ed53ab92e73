//! The simulated tablet's digitiser: the pure contact and hover state
//! machines ([`Digitiser`], [`HoverSense`]) and the task that watches the real
//! pen tip and reports through the page protocol ([`PenWatcher`]).

use std::sync::Arc;
use std::time::Instant;

use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

use super::super::tablet::{SimTablet, SimTabletError};
use super::{HOVER_PERIOD_S, PenContact, PhysicalArm, REARM_HEIGHT_MM, Truth};
use crate::geometry::DensoPose;

/// The simulated tablet's digitiser: watches the real pen tip.
#[derive(Debug)]
pub(super) struct PenWatcher {
    pub(super) truth: Truth,
    pub(super) page: [f64; 2],
    pub(super) hover_range_mm: f64,
    pub(super) arm: Arc<PhysicalArm>,
    pub(super) poses: watch::Receiver<DensoPose>,
    pub(super) contacts: Arc<watch::Sender<PenContact>>,
}

/// A contact the digitiser detected: where the tip crossed the screen plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Crossing {
    pub(super) x: f64,
    pub(super) y: f64,
}

/// The digitiser's state machine, pure: armed until a contact, re-armed above
/// [`REARM_HEIGHT_MM`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Digitiser {
    pub(super) armed: bool,
    pub(super) last: Option<(f64, f64, f64)>,
}

impl Digitiser {
    pub(super) fn new() -> Self {
        Self {
            armed: true,
            last: None,
        }
    }

    /// The tip is at page (x, y), `height` mm above the screen: a contact when
    /// it reaches the plane inside the page while armed. The contact point is
    /// interpolated to where the path crossed the plane.
    pub(super) fn step(
        &mut self,
        (x, y, height): (f64, f64, f64),
        page: [f64; 2],
    ) -> Option<Crossing> {
        let prev = self.last.replace((x, y, height));
        if height > REARM_HEIGHT_MM {
            self.armed = true;
            return None;
        }
        if !self.armed || height > 0.0 {
            return None;
        }
        let (cx, cy) = match prev {
            Some((px, py, ph)) if ph > 0.0 => {
                let t = ph / (ph - height);
                (px + t * (x - px), py + t * (y - py))
            }
            _ => (x, y),
        };
        if !((0.0..=page[0]).contains(&cx) && (0.0..=page[1]).contains(&cy)) {
            return None;
        }
        self.armed = false;
        Some(Crossing { x: cx, y: cy })
    }
}

/// What the digitiser says about a pen above the glass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum HoverReport {
    /// In range at page (x, y).
    At(f64, f64),
    /// Out of range (it was in range before).
    Left,
}

/// The hover half of the digitiser, pure: in range while the tip is above the
/// page within the range; reports at most every [`HOVER_PERIOD_S`] while it
/// stays there, at once when it enters and when it leaves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct HoverSense {
    pub(super) in_range: bool,
    pub(super) last_at_s: f64,
}

impl HoverSense {
    pub(super) fn new() -> Self {
        Self {
            in_range: false,
            last_at_s: f64::NEG_INFINITY,
        }
    }

    /// The tip is at page (x, y), `height` mm above the glass at time `now_s`.
    pub(super) fn step(
        &mut self,
        (x, y, height): (f64, f64, f64),
        page: [f64; 2],
        range_mm: f64,
        now_s: f64,
    ) -> Option<HoverReport> {
        let on_page = (0.0..=page[0]).contains(&x) && (0.0..=page[1]).contains(&y);
        let in_range = on_page && height > 0.0 && height <= range_mm;
        let was = std::mem::replace(&mut self.in_range, in_range);
        if !in_range {
            return was.then_some(HoverReport::Left);
        }
        if was && now_s - self.last_at_s < HOVER_PERIOD_S {
            return None;
        }
        self.last_at_s = now_s;
        Some(HoverReport::At(x, y))
    }
}

impl PenWatcher {
    pub(super) fn tip(&self, reported: &DensoPose) -> (f64, f64, f64) {
        let hand = self.arm.physical(reported);
        let s = self
            .truth
            .with(|cell| cell.base_to_page(&cell.pen_tip_in_base(&hand)));
        (s.x, s.y, s.height)
    }

    pub(super) async fn run(mut self, mut tablet: SimTablet, shutdown: CancellationToken) {
        let mut digitiser = Digitiser::new();
        let mut hover = HoverSense::new();
        let started = Instant::now();
        let now = *self.poses.borrow_and_update();
        digitiser.step(self.tip(&now), self.page);
        loop {
            tokio::select! {
                () = shutdown.cancelled() => break,
                changed = self.poses.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    let reported = *self.poses.borrow_and_update();
                    let tip = self.tip(&reported);
                    let t = started.elapsed().as_secs_f64();
                    let sensed = hover.step(tip, self.page, self.hover_range_mm, t);
                    let crossing = digitiser.step(tip, self.page);
                    if let Some(h) = sensed.filter(|_| crossing.is_none()) {
                        let at = match h {
                            HoverReport::At(x, y) => Some((x, y)),
                            HoverReport::Left => None,
                        };
                        if let Err(e) = tablet.hover(at).await {
                            tracing::info!(error = %e, "simulated tablet: disconnected");
                            break;
                        }
                    }
                    let Some(c) = crossing else {
                        continue;
                    };
                    let ack = tablet.touch(c.x, c.y).await.map_err(|e| e.to_string());
                    if let Err(e) = &ack {
                        tracing::warn!(error = %e, "simulated tablet: contact not acknowledged");
                    }
                    self.contacts.send_modify(|p| {
                        p.count += 1;
                        p.x = c.x;
                        p.y = c.y;
                        p.ack = ack;
                    });
                }
                // Read what the daemon shows, so nothing piles up unread.
                msg = tablet.recv() => match msg {
                    Ok(_) | Err(SimTabletError::Timeout(..)) => {}
                    Err(e) => {
                        tracing::info!(error = %e, "simulated tablet: disconnected");
                        break;
                    }
                },
            }
        }
        let _ = tablet.close().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAGE: [f64; 2] = [1368.0, 912.0];

    #[test]
    fn one_contact_per_descent_at_the_crossing_point() {
        let mut d = Digitiser::new();
        assert_eq!(d.step((100.0, 100.0, 5.0), PAGE), None);
        let c = d.step((102.0, 100.0, -1.0), PAGE).expect("a contact");
        // 5 / 6 of the way from 100 to 102.
        assert!((c.x - (100.0 + 2.0 * 5.0 / 6.0)).abs() < 1e-12 && c.y == 100.0);
        // Pressing further or wobbling below the re-arm height: no new contact.
        assert_eq!(d.step((102.0, 100.0, -1.5), PAGE), None);
        assert_eq!(d.step((102.0, 100.0, 0.3), PAGE), None);
        assert_eq!(d.step((102.0, 100.0, -0.1), PAGE), None);
        // Lift clear, come down again: a second contact.
        assert_eq!(d.step((102.0, 100.0, 2.0), PAGE), None);
        assert!(d.step((102.0, 100.0, 0.0), PAGE).is_some());
    }

    #[test]
    fn hover_is_reported_in_range_at_the_frame_rate_and_once_on_leaving() {
        let mut h = HoverSense::new();
        // Out of range, off the page, on the glass: nothing.
        assert_eq!(h.step((100.0, 100.0, 30.0), PAGE, 10.0, 0.0), None);
        assert_eq!(h.step((-1.0, 100.0, 5.0), PAGE, 10.0, 0.0), None);
        // Entering: at once.
        assert_eq!(
            h.step((100.0, 100.0, 9.0), PAGE, 10.0, 0.001),
            Some(HoverReport::At(100.0, 100.0))
        );
        // Still in range within the frame period: quiet; after it: again.
        assert_eq!(h.step((100.0, 100.0, 8.0), PAGE, 10.0, 0.005), None);
        assert_eq!(
            h.step((101.0, 100.0, 7.0), PAGE, 10.0, 0.02),
            Some(HoverReport::At(101.0, 100.0))
        );
        // Touching: the pen left the hover range (the contact says the rest).
        assert_eq!(
            h.step((101.0, 100.0, 0.0), PAGE, 10.0, 0.03),
            Some(HoverReport::Left)
        );
        assert_eq!(h.step((101.0, 100.0, -0.5), PAGE, 10.0, 0.04), None);
        // A passive stylus (range 0) never hovers.
        let mut p = HoverSense::new();
        assert_eq!(p.step((100.0, 100.0, 0.2), PAGE, 0.0, 0.0), None);
    }

    #[test]
    fn no_contact_off_the_page() {
        let mut d = Digitiser::new();
        assert_eq!(d.step((-5.0, 100.0, 1.0), PAGE), None);
        assert_eq!(d.step((-5.0, 100.0, -1.0), PAGE), None);
        assert_eq!(d.step((1400.0, 100.0, -1.0), PAGE), None);
    }
}
