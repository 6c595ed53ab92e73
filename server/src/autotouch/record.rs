//! A touch the run recorded, as the session's log keeps it
//! ([`AutoTouchRecord`]): one conversion for every caller of the driver (the
//! console and `sim-autotouch`).

use super::driver::Recorded;
use crate::dataset::PagePoint;
use crate::session::AutoTouchRecord;

impl Recorded {
    /// The session log's record of it: touch `n` of the session's automatic
    /// touches, in collection run `run`, kept at `recorded_at_unix_ms`.
    pub fn record(&self, n: u32, run: u32, recorded_at_unix_ms: u64) -> AutoTouchRecord {
        AutoTouchRecord {
            n,
            run,
            bootstrap: self.bootstrap,
            aim: PagePoint {
                x: self.aim.page[0],
                y: self.aim.page[1],
            },
            phi_deg: self.aim.phi_deg,
            tilt_deg: self.aim.tilt_deg,
            hand: self.hand,
            contact: PagePoint {
                x: self.contact[0],
                y: self.contact[1],
            },
            tablet_id: self.tablet_id,
            touch_seq: self.touch_seq,
            recorded_at_unix_ms,
        }
    }
}
