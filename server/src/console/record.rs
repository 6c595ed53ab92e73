//! The record step: select a landmark (the tablet marks it, Δ is measured
//! against it), the operator jogs the pen onto it (in the simulated cell the
//! simulated operator does), and the hand pose read over b-CAP is kept with
//! the tablet's Δ, durably.

use protocol::layout::Layout;
use protocol::tablet::{Delta, Phase};

use super::{ActiveLandmark, Console, ConsoleError, Event, Job, blocking, lock, now_unix_ms};
use crate::devices::default_phi_deg;
use crate::session::{Entry, TouchRecord};
use crate::tablet::Touch;

/// How far from the landmark a touch may be and still be recorded, mm.
pub const MAX_TOUCH_DISTANCE_MM: f64 = 5.0;

impl Console {
    pub(super) fn active_landmark(
        layout: &Layout,
        id: u32,
    ) -> Result<ActiveLandmark, ConsoleError> {
        let index = layout
            .landmarks
            .iter()
            .position(|l| l.id == id)
            .ok_or_else(|| ConsoleError::invalid(format!("the layout has no landmark {id}")))?;
        let phi = default_phi_deg(index, layout.len());
        Ok(ActiveLandmark {
            id,
            index,
            phi_deg: phi,
            rz_deg: 180.0 - phi,
        })
    }

    /// The record step moves to landmark `id`: the tablet marks it, Δ is
    /// measured against it, earlier touches no longer count.
    ///
    /// # Errors
    /// No such session or landmark.
    pub async fn select_landmark(
        &self,
        session: &str,
        id: u32,
    ) -> Result<ActiveLandmark, ConsoleError> {
        let s = self.session(session)?;
        let layout = lock(&s).info().layout.clone();
        let active = Self::active_landmark(&layout, id)?;
        self.activate(session, &layout, active)
    }

    /// Makes `active` the landmark the tablet marks and Δ is measured
    /// against (earlier touches no longer count) and tells every console.
    pub(super) fn activate(
        &self,
        session: &str,
        layout: &Layout,
        active: ActiveLandmark,
    ) -> Result<ActiveLandmark, ConsoleError> {
        let id = active.id;
        let layout = layout.clone();
        if self.hub.show().layout != layout {
            self.hub
                .set_layout(layout)
                .map_err(|e| ConsoleError::internal(e.to_string()))?;
        }
        self.hub.set_phase(Phase::Touch);
        self.hub
            .set_active_landmark(Some(id))
            .map_err(|e| ConsoleError::invalid(e.to_string()))?;
        {
            let mut live = lock(&self.live);
            live.last_touch = None;
            live.active = Some((session.to_owned(), active));
        }
        self.emit(Event::Landmark {
            session: session.to_owned(),
            landmark: active,
        });
        Ok(active)
    }

    /// Records landmark `id`: the hand pose from the robot and the last
    /// touch's Δ, durably, then tells every console. Idempotent: recording
    /// the same contact again returns the sample already kept.
    ///
    /// # Errors
    /// In words: robot or tablet not connected, landmark not selected, no
    /// touch yet, touch too far, the pose cannot be read, the log cannot be
    /// written.
    pub async fn record(&self, session: &str, id: u32) -> Result<TouchRecord, ConsoleError> {
        let s = self.session(session)?;
        let (active, touch, delta) = self.touch_on(session, id, None)?;
        let hand = self.read_pose().await?;
        let (record, new) = blocking(move || {
            let mut session = lock(&s);
            // A second Record of the same contact (a double click, a retried
            // request) is the sample already kept: one contact, one sample.
            if let Some(kept) = session.touch_history().find(|t| {
                t.landmark_id == id && t.tablet_id == touch.tablet_id && t.touch_seq == touch.seq
            }) {
                return Ok((*kept, false));
            }
            let record = TouchRecord {
                n: session.next_touch_no(),
                landmark_id: id,
                phi_deg: active.phi_deg,
                hand,
                delta,
                tablet_id: touch.tablet_id,
                touch_seq: touch.seq,
                recorded_at_unix_ms: now_unix_ms(),
            };
            match session.append(Entry::Touch(record))? {
                Entry::Touch(t) => Ok((*t, true)),
                _ => unreachable!("append returns what was appended"),
            }
        })
        .await?;
        if new {
            self.emit(Event::Recorded {
                session: session.to_owned(),
                touch: record,
            });
        }
        Ok(record)
    }

    /// The last touch on landmark `id`, the one being recorded in `session`
    /// (at hand yaw `phi_deg` when given), and its Δ, when it is close enough
    /// to record.
    ///
    /// # Errors
    /// In words: robot or tablet not connected, another landmark (or yaw)
    /// selected, no touch yet, touch too far.
    pub(super) fn touch_on(
        &self,
        session: &str,
        id: u32,
        phi_deg: Option<f64>,
    ) -> Result<(ActiveLandmark, Touch, Delta), ConsoleError> {
        self.robot()?;
        self.tablet_connected()?;
        let (active, touch) = {
            let live = lock(&self.live);
            (live.active.clone(), live.last_touch.clone())
        };
        let active = match active {
            Some((sid, a))
                if sid == session
                    && a.id == id
                    && phi_deg.is_none_or(|p| (p - a.phi_deg).abs() < 1e-9) =>
            {
                a
            }
            _ => {
                return Err(ConsoleError::conflict(format!(
                    "landmark {id} is not the one being recorded: select it first (the tablet then marks it)"
                )));
            }
        };
        let no_touch = || {
            ConsoleError::conflict(format!(
                "no touch on landmark {id} yet: jog the pen onto it until the tablet reports the contact"
            ))
        };
        let (touch, _) = touch.ok_or_else(no_touch)?;
        let delta = touch
            .delta
            .filter(|d| d.landmark_id == id)
            .ok_or_else(no_touch)?;
        let dist_mm = delta.dx_mm.hypot(delta.dy_mm);
        if dist_mm > MAX_TOUCH_DISTANCE_MM {
            return Err(ConsoleError::conflict(format!(
                "touch too far from landmark {id}: Δ = ({:.1}, {:.1}) px = {dist_mm:.1} mm, more than {MAX_TOUCH_DISTANCE_MM} mm; jog closer and touch again",
                delta.dx, delta.dy
            )));
        }
        Ok((active, touch, delta))
    }

    /// The simulated operator jogs the pen onto landmark `id` (simulated cell).
    ///
    /// # Errors
    /// No simulated operator, busy, or the jog failed.
    pub async fn jog(&self, session: &str, id: u32) -> Result<ActiveLandmark, ConsoleError> {
        let operator = self.devices.operator.clone().ok_or_else(|| {
            ConsoleError::conflict("there is no simulated operator (only in the simulated cell): jog with the teach pendant")
        })?;
        let active = self.select_landmark(session, id).await?;
        let _job = self.begin(Job::Jogging)?;
        operator
            .jog_to(id, active.phi_deg)
            .await
            .map_err(|e| ConsoleError::conflict(format!("the simulated jog failed: {e}")))?;
        Ok(active)
    }
}
