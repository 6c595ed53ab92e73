//! The camera check: what one capture of the landmark page says about the
//! camera set-up before the operator starts, in words — landmarks found n of
//! N (and what is wrong with each missing one), their contrast, clipped
//! highlights, where the depth is missing — and a verdict.
//!
//! Pure: a frame and the detector's [`Analysis`] of it in, a [`CameraCheck`]
//! out. Capturing, detecting and drawing the overlay are the caller's
//! (`tabletcal camera-check`, the console).

use serde::Serialize;

use super::Frame;
use crate::vision::Analysis;

/// A landmark's contrast at or above this is comfortably detected: 1.5 × the
/// detector's default threshold (0.04). One-CSS-px landmarks at the paper's
/// distance show 0.09–0.17 (simulated).
pub const GOOD_CONTRAST: f64 = 0.06;
/// Clipped pixels above this fraction of the image call for less exposure.
pub const SATURATION_LIMIT: f64 = 0.02;
/// A ninth of the image with more depth missing than this is named.
pub const DEPTH_REGION_LIMIT: f64 = 0.10;

const REGIONS: [&str; 9] = [
    "top left",
    "top",
    "top right",
    "left",
    "centre",
    "right",
    "bottom left",
    "bottom",
    "bottom right",
];

/// The contrast of the landmarks found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Contrast {
    /// Median peak darkness relative to the background, 0..1.
    pub median: f64,
    /// The weakest landmark's contrast.
    pub weakest: f64,
    /// The weakest landmark's id.
    pub weakest_id: u32,
}

/// Where the depth image has no depth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DepthCoverage {
    /// Fraction of all pixels without depth.
    pub missing: f64,
    /// The ninths of the image (top left … bottom right) with more than
    /// [`DEPTH_REGION_LIMIT`] missing, and how much.
    pub regions: Vec<(String, f64)>,
    /// Landmarks found but without enough depth around them.
    pub landmarks_without_depth: Vec<u32>,
}

/// The camera check of one capture.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraCheck {
    /// Landmarks in the layout.
    pub total: usize,
    /// Landmarks found with a depth.
    pub found: usize,
    /// What is wrong with each landmark not found, in words.
    pub problems: Vec<String>,
    /// Why nothing could be matched at all, if so.
    pub fatal: Option<String>,
    /// Contrast of the landmarks found (none found: `None`).
    pub contrast: Option<Contrast>,
    /// Fraction of pixels with a colour channel at 255.
    pub saturated: f64,
    /// Median grey level of the image, 0–255.
    pub brightness: f64,
    /// Where depth is missing.
    pub depth: DepthCoverage,
    /// RMS distance of the landmarks from the fitted grid, px.
    pub fit_residual_px: Option<f64>,
    /// Every landmark found with depth, contrast not weak, highlights not clipped.
    pub ready: bool,
}

/// Judges one capture from its detector analysis against a layout of
/// `landmarks` landmarks.
pub fn check(frame: &Frame, analysis: &Analysis, landmarks: usize) -> CameraCheck {
    let total = landmarks;
    let observations: Vec<_> = analysis
        .landmarks
        .iter()
        .filter_map(|l| l.observation)
        .collect();
    let problems: Vec<String> = analysis
        .landmarks
        .iter()
        .filter_map(|l| {
            l.problem
                .as_ref()
                .map(|p| format!("landmark {}: {p}", l.id))
        })
        .collect();
    let landmarks_without_depth: Vec<u32> = analysis
        .landmarks
        .iter()
        .filter(|l| matches!(l.problem, Some(crate::vision::Problem::DepthHole { .. })))
        .map(|l| l.id)
        .collect();
    let contrast = {
        let mut c: Vec<(f64, u32)> = observations
            .iter()
            .map(|o| (o.quality.contrast, o.id))
            .collect();
        c.sort_by(|a, b| a.0.total_cmp(&b.0));
        c.first().map(|&(weakest, weakest_id)| Contrast {
            median: c[c.len() / 2].0,
            weakest,
            weakest_id,
        })
    };
    let pixels = f64::from(frame.colour.width()) * f64::from(frame.colour.height());
    let saturated =
        frame.colour.pixels().filter(|p| p.0.contains(&255)).count() as f64 / pixels.max(1.0);
    let brightness = {
        let mut histogram = [0usize; 256];
        for p in frame.colour.pixels() {
            let [r, g, b] = p.0;
            let grey = (u32::from(r) * 299 + u32::from(g) * 587 + u32::from(b) * 114) / 1000;
            histogram[grey as usize] += 1;
        }
        let half = (pixels / 2.0) as usize;
        let mut seen = 0;
        histogram
            .iter()
            .position(|&n| {
                seen += n;
                seen > half
            })
            .unwrap_or(0) as f64
    };
    let depth = depth_coverage(frame, landmarks_without_depth);
    let fatal = analysis.fatal.as_ref().map(ToString::to_string);
    let found = observations.len();
    let ready = fatal.is_none()
        && total > 0
        && found == total
        && contrast.is_some_and(|c| c.weakest >= GOOD_CONTRAST)
        && saturated <= SATURATION_LIMIT;
    CameraCheck {
        total,
        found,
        problems,
        fatal,
        contrast,
        saturated,
        brightness,
        depth,
        fit_residual_px: analysis.fit_residual_px,
        ready,
    }
}

fn depth_coverage(frame: &Frame, landmarks_without_depth: Vec<u32>) -> DepthCoverage {
    let (w, h) = frame.depth.dimensions();
    let mut missing = [0usize; 9];
    let mut size = [0usize; 9];
    for (x, y, p) in frame.depth.enumerate_pixels() {
        let region = (3 * y / h.max(1)) as usize * 3 + (3 * x / w.max(1)) as usize;
        size[region] += 1;
        if p.0[0] == 0 {
            missing[region] += 1;
        }
    }
    let all: usize = missing.iter().sum();
    let regions = REGIONS
        .iter()
        .zip(missing.iter().zip(size.iter()))
        .filter(|(_, (_, s))| **s > 0)
        .map(|(name, (m, s))| ((*name).to_owned(), *m as f64 / *s as f64))
        .filter(|(_, f)| *f > DEPTH_REGION_LIMIT)
        .collect();
    DepthCoverage {
        missing: all as f64 / (f64::from(w) * f64::from(h)).max(1.0),
        regions,
        landmarks_without_depth,
    }
}

fn percent(f: f64) -> String {
    format!("{:.0} %", 100.0 * f)
}

impl CameraCheck {
    /// The check in words, one line per topic, the verdict last.
    pub fn lines(&self) -> Vec<String> {
        let mut lines = Vec::new();
        let fit = self
            .fit_residual_px
            .map(|r| format!(" (grid fit {r:.2} px)"))
            .unwrap_or_default();
        lines.push(format!(
            "landmarks: {} of {} found with depth{fit}",
            self.found, self.total
        ));
        if let Some(f) = &self.fatal {
            lines.push(format!("  {f}"));
        }
        for p in &self.problems {
            lines.push(format!("  {p}"));
        }
        match self.contrast {
            Some(c) => lines.push(format!(
                "contrast: median {:.2}, weakest {:.2} (landmark {}): {}",
                c.median,
                c.weakest,
                c.weakest_id,
                if c.weakest >= GOOD_CONTRAST {
                    "good".to_owned()
                } else {
                    format!(
                        "weak (below {GOOD_CONTRAST}): lower the exposure, dim the room light on the screen, check the focus"
                    )
                }
            )),
            None => lines.push("contrast: no landmark found to measure it on".to_owned()),
        }
        lines.push(format!(
            "exposure: median grey {:.0}, {} of the image clipped{}",
            self.brightness,
            percent(self.saturated),
            if self.saturated > SATURATION_LIMIT {
                ": too bright, lower --exposure (or the tablet's brightness)"
            } else {
                ""
            }
        ));
        let regions: Vec<String> = self
            .depth
            .regions
            .iter()
            .map(|(name, f)| format!("{name} {}", percent(*f)))
            .collect();
        let mut depth = format!(
            "depth: missing at {} of the image",
            percent(self.depth.missing)
        );
        if !regions.is_empty() {
            depth.push_str(&format!(" ({})", regions.join(", ")));
        }
        if !self.depth.landmarks_without_depth.is_empty() {
            let ids: Vec<String> = self
                .depth
                .landmarks_without_depth
                .iter()
                .map(u32::to_string)
                .collect();
            depth.push_str(&format!(
                "; no depth at landmark {} (try --emitter on, or move the camera so the screen is not a mirror to it)",
                ids.join(", ")
            ));
        }
        lines.push(depth);
        lines.push(self.verdict());
        lines
    }

    /// The verdict in one sentence.
    pub fn verdict(&self) -> String {
        if self.ready {
            return format!(
                "verdict: ready: all {} landmarks found with depth and good contrast",
                self.total
            );
        }
        let mut why = Vec::new();
        if self.found < self.total || self.fatal.is_some() {
            why.push(format!(
                "{} of {} landmarks not found",
                self.total.saturating_sub(self.found),
                self.total
            ));
        }
        if self.contrast.is_some_and(|c| c.weakest < GOOD_CONTRAST) {
            why.push("weak contrast".to_owned());
        }
        if self.saturated > SATURATION_LIMIT {
            why.push("clipped highlights".to_owned());
        }
        if self.total == 0 && self.fatal.is_none() {
            why.push("the layout has no landmarks".to_owned());
        }
        format!("verdict: NOT ready: {}", why.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::camera::{SimCameraConfig, render};
    use crate::sim::cell::Cell;
    use crate::vision::{DetectorConfig, analyse};

    fn paper_capture() -> (Frame, Analysis, usize) {
        let cell = Cell::paper();
        let frame = render(&cell, &SimCameraConfig::default(), 7);
        let analysis = analyse(&frame, &cell.layout, &DetectorConfig::default());
        (frame, analysis, cell.layout.len())
    }

    #[test]
    fn a_clean_capture_is_ready_and_says_so() {
        let (frame, analysis, n) = paper_capture();
        let c = check(&frame, &analysis, n);
        assert!(c.ready, "{:?}", c.lines());
        assert_eq!((c.found, c.total), (9, 9));
        let lines = c.lines();
        assert_eq!(lines.last().unwrap(), &c.verdict());
        assert!(
            c.verdict().starts_with("verdict: ready: all 9"),
            "{}",
            c.verdict()
        );
        assert!(lines[0].starts_with("landmarks: 9 of 9 found with depth (grid fit"));
    }

    #[test]
    fn clipped_highlights_weak_contrast_and_no_screen_each_stop_the_verdict() {
        let (mut frame, analysis, n) = paper_capture();
        // A tenth of the image burnt out.
        for y in 0..frame.colour.height() / 10 {
            for x in 0..frame.colour.width() {
                frame.colour.put_pixel(x, y, image::Rgb([255, 255, 255]));
            }
        }
        let c = check(&frame, &analysis, n);
        assert!(!c.ready);
        assert!(c.saturated > 0.09, "{}", c.saturated);
        assert_eq!(c.verdict(), "verdict: NOT ready: clipped highlights");
        assert!(c.lines().iter().any(|l| l.contains("lower --exposure")));

        let (frame, mut analysis, n) = paper_capture();
        for l in &mut analysis.landmarks {
            if let Some(o) = &mut l.observation {
                o.quality.contrast = 0.045;
            }
        }
        let c = check(&frame, &analysis, n);
        assert_eq!(c.verdict(), "verdict: NOT ready: weak contrast");
        assert!(c.lines().iter().any(|l| l.contains("weak (below 0.06)")));

        let (mut frame, _, n) = paper_capture();
        frame.colour = image::RgbImage::new(frame.colour.width(), frame.colour.height());
        let cell = Cell::paper();
        let dark = analyse(&frame, &cell.layout, &DetectorConfig::default());
        let c = check(&frame, &dark, n);
        assert_eq!((c.found, c.total), (0, 9));
        assert_eq!(
            c.verdict(),
            "verdict: NOT ready: 9 of 9 landmarks not found"
        );
        assert!(
            c.lines().iter().any(|l| l.contains("no lit screen")),
            "{:?}",
            c.lines()
        );
    }

    #[test]
    fn missing_depth_is_named_by_the_ninth_of_the_image() {
        let (mut frame, analysis, n) = paper_capture();
        let (w, h) = frame.depth.dimensions();
        // The bottom-right ninth has no depth at all.
        for y in 2 * h / 3..h {
            for x in 2 * w / 3..w {
                frame.depth.put_pixel(x, y, image::Luma([0]));
            }
        }
        let c = check(&frame, &analysis, n);
        let bottom_right = c
            .depth
            .regions
            .iter()
            .find(|(name, _)| name == "bottom right")
            .expect("named");
        assert!(bottom_right.1 > 0.99, "{bottom_right:?}");
        assert!(
            c.depth
                .regions
                .iter()
                .all(|(name, _)| name == "bottom right")
        );
        let line = c
            .lines()
            .into_iter()
            .find(|l| l.starts_with("depth:"))
            .unwrap();
        assert!(line.contains("(bottom right 100 %)"), "{line}");
    }
}
