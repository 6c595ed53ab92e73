//! A coded capture on the tablet: shows each page of a [`Plan`] (and waits
//! until every tablet has painted it), lets the camera settle, and sums its
//! next frames into [`Pages`]; the detection on them is
//! [`crate::vision::analyse_pages`]. The arm must stand still meanwhile (the
//! caller holds the console's job slot).
//!
//! Timing: a page is usable from the first frame whose exposure began after
//! the page was painted. Frames are taken by their capture time (the end of
//! the exposure) once [`CaptureConfig::settle`] has passed since the page
//! said it was shown: the exposure, the display's latency and a margin. A
//! camera whose clock is not the system's (its stamps far from now) is timed
//! by when its frames arrive instead.

use std::time::{Duration, Instant, SystemTime};

use protocol::tablet::Draw;

use super::{HubError, TabletHub};
use crate::camera::{CameraError, Frame};
use crate::devices::SharedCamera;
use crate::vision::pages::PagesError;
use crate::vision::{Pages, Plan};

/// How a coded capture takes its frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureConfig {
    /// Frames summed per page.
    pub frames_per_page: u32,
    /// From a page's `shown` to the end of the first frame that may be used:
    /// the camera's exposure, the display's latency and a margin.
    pub settle: Duration,
    /// How long a tablet may take to paint a page.
    pub show_limit: Duration,
}

impl Default for CaptureConfig {
    /// Three frames a page, 60 ms to settle (a 33 ms exposure at 30 fps, an
    /// LCD's response and a frame of display latency), 3 s to paint.
    fn default() -> Self {
        Self {
            frames_per_page: 3,
            settle: Duration::from_millis(60),
            show_limit: Duration::from_secs(3),
        }
    }
}

/// Frames a page may discard while it settles before the camera is taken to
/// be stuck.
const MAX_DISCARDS: usize = 30;
/// A frame stamped further than this from now is on another clock.
const CLOCK_MISMATCH: Duration = Duration::from_secs(2);

/// Why a coded capture failed.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The tablet did not show a page.
    #[error("the tablet: {0}")]
    Tablet(#[from] HubError),
    /// The camera failed.
    #[error("the camera failed: {0}")]
    Camera(#[from] CameraError),
    /// The camera's frames do not fit together.
    #[error("the camera's frames: {0}")]
    Pages(#[from] PagesError),
    /// The camera gave no frame after the page was shown.
    #[error("the camera gave no fresh frame within {MAX_DISCARDS} frames after the page was shown")]
    Stale,
}

/// Shows `plan`'s pages on the tablets one by one and sums the camera's frames
/// of each. The tablets show every landmark again afterwards, whatever
/// happened.
///
/// # Errors
/// [`CaptureError`] naming the tablet or the camera that failed.
pub async fn capture_pages(
    hub: &TabletHub,
    camera: &SharedCamera,
    plan: &Plan,
    config: &CaptureConfig,
) -> Result<Pages, CaptureError> {
    let result = show_and_grab(hub, camera, plan, config).await;
    hub.set_pattern(Draw::All);
    result
}

async fn show_and_grab(
    hub: &TabletHub,
    camera: &SharedCamera,
    plan: &Plan,
    config: &CaptureConfig,
) -> Result<Pages, CaptureError> {
    let mut pages: Option<Pages> = None;
    for (i, page) in plan.pages.iter().enumerate() {
        hub.show_pattern(page.draw.clone(), config.show_limit)
            .await?;
        let shown = (Instant::now(), SystemTime::now());
        let camera = camera.clone();
        let config = *config;
        let frames = tokio::task::spawn_blocking(move || grab(&camera, shown, &config))
            .await
            .map_err(|e| CaptureError::Camera(CameraError::Device(e.to_string())))??;
        let pages = pages.get_or_insert_with(|| {
            Pages::new(plan, frames[0].intrinsics, frames[0].depth_scale_mm)
        });
        for f in &frames {
            pages.add(i, &f.colour, &f.depth)?;
        }
    }
    pages.ok_or(CaptureError::Stale)
}

/// The page's frames: the first that ended `settle` after it was shown, and
/// the next ones.
fn grab(
    camera: &SharedCamera,
    (shown, shown_sys): (Instant, SystemTime),
    config: &CaptureConfig,
) -> Result<Vec<Frame>, CaptureError> {
    let mut source = camera
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let fresh = |f: &Frame| {
        let now = SystemTime::now();
        let stamp_is_ours = match now.duration_since(f.captured_at) {
            Ok(age) => age < CLOCK_MISMATCH,
            Err(ahead) => ahead.duration() < CLOCK_MISMATCH,
        };
        if stamp_is_ours {
            f.captured_at >= shown_sys + config.settle
        } else {
            Instant::now() >= shown + config.settle
        }
    };
    let mut first = None;
    for _ in 0..=MAX_DISCARDS {
        let f = source.capture()?;
        if fresh(&f) {
            first = Some(f);
            break;
        }
    }
    let first = first.ok_or(CaptureError::Stale)?;
    let mut frames = vec![first];
    while frames.len() < config.frames_per_page.max(1) as usize {
        frames.push(source.capture()?);
    }
    Ok(frames)
}
