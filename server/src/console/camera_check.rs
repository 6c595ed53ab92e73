//! The camera check from the console, as `tabletcal camera-check` does it:
//! one frame with the tablet showing its landmarks, the detection drawn over
//! it and a verdict in words (landmarks found n of N, contrast, clipped
//! highlights, where depth is missing), before the operator starts. It needs
//! the camera and the tablet only (no session, no robot) and logs nothing:
//! the overlay is kept in memory for the page until the next check.

use std::io::Cursor;
use std::sync::Arc;

use protocol::tablet::Phase;
use serde::Serialize;

use super::{Console, ConsoleError, blocking, lock};
use crate::camera::check::{self, CameraCheck};
use crate::vision;

/// A camera check as the console shows it.
#[derive(Debug, Clone, Serialize)]
pub struct CameraCheckView {
    /// The check's figures.
    pub check: CameraCheck,
    /// The check in words, one line per topic, the verdict last.
    pub lines: Vec<String>,
    /// The verdict in one sentence.
    pub verdict: String,
}

impl Console {
    /// Shows the landmarks on the tablet, grabs one frame, detects and
    /// judges it; keeps the overlay for [`Console::camera_check_overlay`].
    ///
    /// # Errors
    /// No camera, a job running, the camera failed, or the overlay could not
    /// be encoded. A frame in which landmarks are missing is a verdict, not an
    /// error.
    pub async fn camera_check(&self) -> Result<CameraCheckView, ConsoleError> {
        let camera = self.devices.camera.clone().ok_or_else(|| {
            ConsoleError::unavailable(
                "camera not connected: start the daemon with --camera (see tabletcal serve --help)",
            )
        })?;
        self.busy()?;
        self.hub.set_phase(Phase::Capture);
        let layout = self.hub.show().layout;
        let detector = self.detector.clone();
        let (check, png) = blocking(move || {
            let frame = lock(&camera)
                .capture()
                .map_err(|e| ConsoleError::unavailable(format!("the camera failed: {e}")))?;
            let analysis = vision::analyse(&frame, &layout, &detector);
            let mut png = Vec::new();
            vision::overlay::overlay(&frame.colour, &analysis)
                .write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)
                .map_err(|e| ConsoleError::internal(format!("cannot encode the overlay: {e}")))?;
            Ok((check::check(&frame, &analysis, layout.len()), png))
        })
        .await?;
        lock(&self.live).camera_check_png = Some(Arc::new(png));
        Ok(CameraCheckView {
            lines: check.lines(),
            verdict: check.verdict(),
            check,
        })
    }

    /// The last camera check's overlay, PNG.
    ///
    /// # Errors
    /// Not found before the first check.
    pub fn camera_check_overlay(&self) -> Result<Arc<Vec<u8>>, ConsoleError> {
        lock(&self.live).camera_check_png.clone().ok_or_else(|| {
            ConsoleError::not_found("no camera check yet: press Check the camera first")
        })
    }
}
