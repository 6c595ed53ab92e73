//! The capture step: at the capture pose, a coded capture (the tablet shows
//! the blank page, every landmark and the coded groups in turn while the
//! camera sums its frames of each; detection on the differences, each
//! landmark's id read from the codes), or one frame when no tablet is
//! connected or the coded capture fails; its landmarks detected, frame,
//! pages and overlay saved beside the session, the capture logged; and the
//! files of a capture read back.

use std::time::SystemTime;

use protocol::tablet::Phase;

use super::{Console, ConsoleError, Event, Job, blocking, lock};
use crate::camera::pages::pages_frame;
use crate::session::{CaptureRecord, Entry, SeenLandmark};
use crate::tablet::capture::{CaptureConfig, capture_pages};
use crate::vision::{self, Pages};

impl Console {
    /// Grabs a frame at the capture pose (read from the robot), detects the
    /// landmarks, saves frame + overlay and logs the capture.
    ///
    /// # Errors
    /// Camera or robot not connected, the camera failed, or the files could
    /// not be written. A frame in which landmarks are missing is kept and
    /// returned with its problems in words.
    pub async fn capture(&self, session: &str) -> Result<CaptureRecord, ConsoleError> {
        let s = self.session(session)?;
        let camera = self.devices.camera.clone().ok_or_else(|| {
            ConsoleError::unavailable("camera not connected: start the daemon with --camera")
        })?;
        // The arm must stand still while the pages are shown.
        let _job = self.begin(Job::Capturing)?;
        let pose = self.read_pose().await?;
        self.hub.set_phase(Phase::Capture);
        lock(&self.live).active = None;
        let layout = lock(&s).info().layout.clone();
        let pages = self.coded_capture(&camera, &layout).await;
        let detector = self.detector.clone();
        let record = blocking(move || {
            let (frame, analysis) = match &pages {
                Some(p) => (
                    pages_frame(p, SystemTime::now()),
                    vision::analyse_pages(p, &layout, &detector),
                ),
                None => {
                    let frame = lock(&camera).capture().map_err(|e| {
                        ConsoleError::unavailable(format!("the camera failed: {e}"))
                    })?;
                    let analysis = vision::analyse(&frame, &layout, &detector);
                    (frame, analysis)
                }
            };
            let mut session = lock(&s);
            let overlay = vision::overlay::overlay(&frame.colour, &analysis);
            let n = session.next_capture_no();
            let dir = session.save_frame(n, &frame, &overlay)?;
            if let Some(p) = &pages {
                session.save_pages(n, p)?;
            }
            let problems: Vec<String> = match analysis.detection() {
                Ok(_) => Vec::new(),
                Err(vision::VisionError::Landmarks(ps)) => {
                    ps.iter().map(ToString::to_string).collect()
                }
                Err(e) => vec![e.to_string()],
            };
            let landmarks = analysis
                .landmarks
                .iter()
                .filter_map(|l| l.observation)
                .map(|o| SeenLandmark {
                    id: o.id,
                    u: o.u,
                    v: o.v,
                    depth_mm: o.depth_mm,
                    blob: crate::dataset::BlobQuality {
                        area_px: f64::from(o.quality.area_px),
                        contrast: o.quality.contrast,
                        depth_spread_mm: o.quality.depth_spread_mm,
                    },
                })
                .collect();
            let record = CaptureRecord {
                n,
                dir,
                capture_pose: pose,
                intrinsics: frame.intrinsics,
                landmarks,
                problems,
                fit_residual_px: analysis.fit_residual_px,
                captured_at_unix_ms: frame.captured_at_unix_ms(),
            };
            match session.append(Entry::Capture(record))? {
                Entry::Capture(c) => Ok(c.clone()),
                _ => unreachable!("append returns what was appended"),
            }
        })
        .await?;
        self.emit(Event::Captured {
            session: session.to_owned(),
            capture: record.clone(),
        });
        Ok(record)
    }

    /// The coded capture's pages, or `None` (one frame then) when no tablet
    /// is connected or it failed (said in the log).
    async fn coded_capture(
        &self,
        camera: &crate::devices::SharedCamera,
        layout: &protocol::layout::Layout,
    ) -> Option<Pages> {
        if *self.hub.watch_connected().borrow() == 0 {
            return None;
        }
        let plan = vision::Plan::for_layout(layout);
        match capture_pages(&self.hub, camera, &plan, &CaptureConfig::default()).await {
            Ok(pages) => Some(pages),
            Err(e) => {
                tracing::warn!(error = %e, "the coded capture failed; one frame instead");
                None
            }
        }
    }

    /// The bytes of a file of capture `n` (`colour.png`, `overlay.png`, `depth.png`, `camera.json`).
    ///
    /// # Errors
    /// No such session, capture or file.
    pub async fn capture_file(
        &self,
        session: &str,
        n: u32,
        file: &str,
    ) -> Result<Vec<u8>, ConsoleError> {
        use crate::camera::file::{CAMERA_FILE, COLOUR_FILE, DEPTH_FILE, OVERLAY_FILE};
        if ![COLOUR_FILE, DEPTH_FILE, CAMERA_FILE, OVERLAY_FILE].contains(&file) {
            return Err(ConsoleError::not_found(format!(
                "a capture has no file {file:?}"
            )));
        }
        let s = self.session(session)?;
        let file = file.to_owned();
        blocking(move || {
            let session = lock(&s);
            let c = session
                .captures()
                .find(|c| c.n == n)
                .ok_or_else(|| ConsoleError::not_found(format!("there is no capture {n}")))?;
            let path = session.dir().join(&c.dir).join(&file);
            std::fs::read(&path)
                .map_err(|e| ConsoleError::not_found(format!("{}: {e}", path.display())))
        })
        .await
    }
}
