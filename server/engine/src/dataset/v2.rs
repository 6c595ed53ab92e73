//! Dataset format version 2: several captures, each with the hand pose it was
//! taken at and the landmarks it saw, and touches, each with the hand pose at
//! contact and the contact point the tablet reported, aimed at a landmark or at
//! nothing in particular. Camera landmarks need not be touched and touches need
//! not be seen. Version 1 files read as one capture whose touches hit their
//! landmarks ([`DatasetV2::from_v1`]); [`AnyDataset`] reads either version.
//!
//! Validation ([`DatasetV2::validate`]) is its own function, apart from version
//! 1's, and names the JSON path of the offending field like it. Pure: parsing
//! and checks on strings and values (the server reads the file).

use std::collections::BTreeMap;

use protocol::layout::Screen;
use protocol::tablet::Size;
use serde::{Deserialize, Serialize};

use super::edge;
use super::{
    BlobQuality, BoundsSection, Dataset, DatasetError, FORMAT, ImagePoint, JsonError,
    LandmarkRecord, LandmarkTouch, PagePoint, TouchDelta, bounds_section, finite, invalid, pose,
    positive, screen_and_intrinsics,
};
use crate::calibration::fit::MIN_LANDMARKS;
use crate::geometry::{DensoPose, Intrinsics};

/// The version [`DatasetV2`] reads and writes.
pub const VERSION_2: u32 = 2;

/// A capture must see at least this many landmarks to place the camera: six
/// unknowns of a pose from three equations per point, with some redundancy.
pub const MIN_CAPTURE_LANDMARKS: usize = 4;

/// The 3-D model needs at least this many touches: they tie the tablet (and
/// with it the camera) to the robot's base through the pen tip.
pub const MIN_TOUCHES: usize = 3;

/// Touches whose hand orientations all lie within this angle of each other
/// count as one orientation, degrees: the pen offset cannot be told from the
/// tablet's position then.
pub const SAME_ORIENTATION_DEG: f64 = 1.0;

/// A recorded calibration session, version 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetV2 {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION_2`].
    pub version: u32,
    /// The tablet screen (PPI and devicePixelRatio).
    pub screen: Screen,
    /// The page's size in CSS px (the tablet's viewport): contacts and
    /// landmarks must lie on it. Optional (a version-1 file does not know it);
    /// without it only negative page coordinates are refused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub page: Option<Size>,
    /// The camera intrinsics (px).
    pub intrinsics: Intrinsics,
    /// The captures, in the order they were taken (at least one). The first is
    /// the operator's capture pose: the planar models use it alone.
    pub captures: Vec<CaptureRecord>,
    /// The touches, in the order they were recorded.
    pub touches: Vec<TouchRecord>,
    /// Optional search bounds for the planar models, as in version 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds: Option<BoundsSection>,
    /// Free-form provenance (session id, timestamps, operator, source).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub meta: Option<serde_json::Value>,
}

/// One capture: where the hand was and what the camera saw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureRecord {
    /// The hand (flange) pose when the image was taken, as read from the
    /// controller.
    pub hand: DensoPose,
    /// The landmarks found in the image (at least [`MIN_CAPTURE_LANDMARKS`]).
    pub landmarks: Vec<SeenLandmark>,
}

/// A landmark as one capture saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeenLandmark {
    /// The landmark's id: the same id is the same page point throughout the
    /// file (every capture and every touch).
    pub id: u32,
    /// Where the page drew it, CSS px.
    pub page: PagePoint,
    /// The blob centre in this capture's image, px.
    pub image: ImagePoint,
    /// Depth at the blob centre along the optical axis, mm (> 0).
    pub depth_mm: f64,
    /// Blob quality from the vision module, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blob: Option<BlobQuality>,
}

/// One touch: the hand pose at contact and where the tablet says the pen
/// touched.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TouchRecord {
    /// The hand (flange) pose at contact, z included, as read from the
    /// controller.
    pub hand: DensoPose,
    /// The contact point the tablet reported, CSS px.
    pub contact: PagePoint,
    /// The landmark the touch aimed at, if any (its id).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub landmark: Option<u32>,
}

/// A dataset of either version, as read.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyDataset {
    /// A version-1 file, kept as it is (the paper's models fit it exactly as
    /// before).
    V1(Dataset),
    /// A version-2 file.
    V2(DatasetV2),
}

/// The fields every version shares, read first to choose the parser.
#[derive(Deserialize)]
struct Head {
    format: serde_json::Value,
    version: serde_json::Value,
}

impl AnyDataset {
    /// Parses and validates a dataset of version 1 or 2.
    ///
    /// # Errors
    /// A [`DatasetError`] naming the JSON path; another version is refused at
    /// `version`.
    pub fn from_json(text: &str) -> Result<AnyDataset, DatasetError> {
        super::edge::check_document(text)?;
        let head: Head = JsonError::parse(text)?;
        if head.format != FORMAT {
            return Err(invalid(
                "format",
                format!("expected \"{FORMAT}\", got {}", head.format),
            ));
        }
        match head.version.as_u64() {
            Some(1) => Ok(AnyDataset::V1(Dataset::from_json(text)?)),
            Some(2) => Ok(AnyDataset::V2(DatasetV2::from_json(text)?)),
            _ => Err(invalid(
                "version",
                format!(
                    "this tabletcal reads versions 1 and 2, the file is version {}",
                    head.version
                ),
            )),
        }
    }

    /// The file's version.
    pub fn version(&self) -> u32 {
        match self {
            AnyDataset::V1(_) => super::VERSION,
            AnyDataset::V2(_) => VERSION_2,
        }
    }

    /// The dataset as version 2 (a version-1 file converted).
    pub fn to_v2(&self) -> DatasetV2 {
        match self {
            AnyDataset::V1(d) => DatasetV2::from_v1(d),
            AnyDataset::V2(d) => d.clone(),
        }
    }

    /// What the planar (paper's) models fit: a version-1 file as it is, a
    /// version-2 file through [`DatasetV2::planar`].
    ///
    /// # Errors
    /// As [`DatasetV2::planar`].
    pub fn planar(&self) -> Result<Dataset, DatasetError> {
        match self {
            AnyDataset::V1(d) => Ok(d.clone()),
            AnyDataset::V2(d) => d.planar(),
        }
    }
}

impl DatasetV2 {
    /// Parses and validates a version-2 dataset from JSON text.
    ///
    /// # Errors
    /// A [`DatasetError`] naming the JSON path of the first problem.
    pub fn from_json(text: &str) -> Result<DatasetV2, DatasetError> {
        super::edge::check_document(text)?;
        let ds: DatasetV2 = JsonError::parse(text)?;
        ds.validate()?;
        Ok(ds)
    }

    /// The dataset as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a dataset always serialises")
    }

    /// A version-1 dataset as version 2: one capture at its capture pose that
    /// saw every landmark, and one touch per landmark aimed at it, the contact
    /// being the landmark plus the recorded Δ.
    pub fn from_v1(d: &Dataset) -> DatasetV2 {
        DatasetV2 {
            format: FORMAT.to_string(),
            version: VERSION_2,
            screen: d.screen,
            page: None,
            intrinsics: d.intrinsics,
            captures: vec![CaptureRecord {
                hand: d.capture_pose,
                landmarks: d
                    .landmarks
                    .iter()
                    .map(|l| SeenLandmark {
                        id: l.id,
                        page: l.page,
                        image: l.image,
                        depth_mm: l.depth_mm,
                        blob: l.blob,
                    })
                    .collect(),
            }],
            touches: d
                .landmarks
                .iter()
                .map(|l| TouchRecord {
                    hand: l.touch.hand,
                    contact: PagePoint {
                        x: l.page.x + l.touch.delta.dx,
                        y: l.page.y + l.touch.delta.dy,
                    },
                    landmark: Some(l.id),
                })
                .collect(),
            bounds: d.bounds.clone(),
            meta: d.meta.clone(),
        }
    }

    /// The version-1 view the planar (paper's) models fit: the first capture,
    /// and for each landmark it saw that touches aimed at, the last such touch
    /// (a landmark recorded again is redone), in the order the landmarks were
    /// first touched; Δ = contact − landmark.
    ///
    /// # Errors
    /// At `touches` when fewer than [`MIN_LANDMARKS`] touched landmarks were
    /// seen by the first capture.
    pub fn planar(&self) -> Result<Dataset, DatasetError> {
        let Some(first) = self.captures.first() else {
            return Err(invalid("captures", "at least one capture is needed"));
        };
        let seen: BTreeMap<u32, &SeenLandmark> =
            first.landmarks.iter().map(|l| (l.id, l)).collect();
        let mut order: Vec<u32> = Vec::new();
        let mut last: BTreeMap<u32, &TouchRecord> = BTreeMap::new();
        for t in &self.touches {
            let Some(id) = t.landmark.filter(|id| seen.contains_key(id)) else {
                continue;
            };
            if last.insert(id, t).is_none() {
                order.push(id);
            }
        }
        if order.len() < MIN_LANDMARKS {
            return Err(invalid(
                "touches",
                format!(
                    "{} touches aim at landmarks that captures[0] saw; the planar models need at \
                     least {MIN_LANDMARKS} (the 3-D model uses every touch)",
                    order.len()
                ),
            ));
        }
        let landmarks = order
            .iter()
            .map(|id| {
                let (l, t) = (seen[id], last[id]);
                LandmarkRecord {
                    id: *id,
                    page: l.page,
                    image: l.image,
                    depth_mm: l.depth_mm,
                    blob: l.blob,
                    touch: LandmarkTouch {
                        hand: t.hand,
                        delta: TouchDelta {
                            dx: t.contact.x - l.page.x,
                            dy: t.contact.y - l.page.y,
                        },
                    },
                }
            })
            .collect();
        Ok(Dataset {
            format: FORMAT.to_string(),
            version: super::VERSION,
            screen: self.screen,
            intrinsics: self.intrinsics,
            capture_pose: first.hand,
            landmarks,
            bounds: self.bounds.clone(),
            meta: self.meta.clone(),
        })
    }

    /// Checks everything serde cannot: format and version, finite numbers,
    /// positive depths and scales, enough landmarks per capture, ids unique per
    /// capture and naming one page point throughout, contacts on the screen,
    /// enough touches at more than one hand orientation, sane bounds.
    ///
    /// # Errors
    /// The first problem, naming its JSON path.
    pub fn validate(&self) -> Result<(), DatasetError> {
        super::header(&self.format, self.version, VERSION_2, || {
            format!(
                "a version-2 dataset says version {VERSION_2}, this one says {}",
                self.version
            )
        })?;
        screen_and_intrinsics(&self.screen, &self.intrinsics)?;
        if let Some(p) = &self.page {
            positive("page.width", p.width)?;
            positive("page.height", p.height)?;
        }
        if self.captures.is_empty() {
            return Err(invalid("captures", "at least one capture is needed"));
        }
        // id → (page point, where first seen).
        let mut pages: BTreeMap<u32, (PagePoint, String)> = BTreeMap::new();
        for (c, capture) in self.captures.iter().enumerate() {
            self.capture(c, capture, &mut pages)?;
        }
        if self.touches.len() < MIN_TOUCHES {
            return Err(invalid(
                "touches",
                format!(
                    "{} touches are too few to tie the tablet to the robot (need at least \
                     {MIN_TOUCHES})",
                    self.touches.len()
                ),
            ));
        }
        for (i, t) in self.touches.iter().enumerate() {
            let at = format!("touches[{i}]");
            pose(&format!("{at}.hand"), &t.hand)?;
            self.on_page(&format!("{at}.contact"), t.contact)?;
        }
        let r0 = self.touches[0].hand.rotation();
        let spread = self
            .touches
            .iter()
            .map(|t| r0.angle_to(&t.hand.rotation()).to_degrees())
            .fold(0.0, f64::max);
        if spread < SAME_ORIENTATION_DEG {
            return Err(invalid(
                "touches",
                format!(
                    "all {} touches are at one hand orientation (within {spread:.2}°), so the \
                     pen offset cannot be told from the tablet's position; touch at two or more \
                     hand yaws",
                    self.touches.len()
                ),
            ));
        }
        if let Some(b) = &self.bounds {
            bounds_section(b)?;
        }
        check_ranges(self)
    }

    fn capture(
        &self,
        c: usize,
        capture: &CaptureRecord,
        pages: &mut BTreeMap<u32, (PagePoint, String)>,
    ) -> Result<(), DatasetError> {
        let at = format!("captures[{c}]");
        pose(&format!("{at}.hand"), &capture.hand)?;
        if capture.landmarks.len() < MIN_CAPTURE_LANDMARKS {
            return Err(invalid(
                format!("{at}.landmarks"),
                format!(
                    "{} landmarks are too few to place the camera (need at least \
                     {MIN_CAPTURE_LANDMARKS})",
                    capture.landmarks.len()
                ),
            ));
        }
        let k = &self.intrinsics;
        let mut ids = BTreeMap::new();
        for (j, l) in capture.landmarks.iter().enumerate() {
            let at = format!("{at}.landmarks[{j}]");
            if let Some(first) = ids.insert(l.id, j) {
                return Err(invalid(
                    format!("{at}.id"),
                    format!(
                        "landmark {} appears twice in this capture (also landmarks[{first}])",
                        l.id
                    ),
                ));
            }
            self.on_page(&format!("{at}.page"), l.page)?;
            finite(&format!("{at}.image.u"), l.image.u)?;
            finite(&format!("{at}.image.v"), l.image.v)?;
            if !k.contains(l.image.u, l.image.v) {
                return Err(invalid(
                    format!("{at}.image"),
                    format!(
                        "({}, {}) lies outside the {}×{} image",
                        l.image.u, l.image.v, k.width, k.height
                    ),
                ));
            }
            positive(&format!("{at}.depth_mm"), l.depth_mm)?;
            if let Some(b) = &l.blob {
                finite(&format!("{at}.blob.area_px"), b.area_px)?;
                finite(&format!("{at}.blob.contrast"), b.contrast)?;
                finite(&format!("{at}.blob.depth_spread_mm"), b.depth_spread_mm)?;
            }
            match pages.get(&l.id) {
                Some((p, first))
                    if (p.x - l.page.x).abs() > 1e-6 || (p.y - l.page.y).abs() > 1e-6 =>
                {
                    return Err(invalid(
                        format!("{at}.page"),
                        format!(
                            "landmark {} is at ({}, {}) here but at ({}, {}) in {first}: one id \
                             is one page point",
                            l.id, l.page.x, l.page.y, p.x, p.y
                        ),
                    ));
                }
                Some(_) => {}
                None => {
                    pages.insert(l.id, (l.page, at.clone()));
                }
            }
        }
        Ok(())
    }

    /// A page point is finite and on the page (x, y ≥ 0, and inside the
    /// page's size when the file gives it).
    fn on_page(&self, at: &str, p: PagePoint) -> Result<(), DatasetError> {
        finite(&format!("{at}.x"), p.x)?;
        finite(&format!("{at}.y"), p.y)?;
        let (w, h) = self
            .page
            .map_or((f64::INFINITY, f64::INFINITY), |s| (s.width, s.height));
        if !(0.0..=w).contains(&p.x) || !(0.0..=h).contains(&p.y) {
            let size = self.page.map_or_else(
                || "the page (coordinates cannot be negative)".to_string(),
                |s| format!("the {}×{} CSS px page", s.width, s.height),
            );
            return Err(invalid(at, format!("({}, {}) lies off {size}", p.x, p.y)));
        }
        Ok(())
    }

    /// Indices of the captures whose hand pose does not look straight down
    /// (its z axis more than `tolerance_deg` from the base's −z).
    pub fn tilted_captures(&self, tolerance_deg: f64) -> Vec<usize> {
        self.captures
            .iter()
            .enumerate()
            .filter(|(_, c)| tilt_deg(&c.hand) > tolerance_deg)
            .map(|(i, _)| i)
            .collect()
    }
}

/// How far a hand pose's z axis is from looking straight down (the base's
/// −z), degrees.
pub fn tilt_deg(hand: &DensoPose) -> f64 {
    let z = hand.rotation() * nalgebra::Vector3::z();
    (-z.z).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Most captures a version-2 dataset may hold.
pub const MAX_CAPTURES: usize = 64;

/// Plausible ranges of every number of a parsed version-2 dataset (after the
/// finite and sign checks of [`DatasetV2::validate`]): the same ranges as
/// version 1's, at most [`MAX_CAPTURES`] captures and [`edge::MAX_LANDMARKS`]
/// landmarks (over all captures) and touches.
///
/// # Errors
/// The first implausible field, by JSON path.
pub fn check_ranges(ds: &DatasetV2) -> Result<(), DatasetError> {
    edge::screen_and_intrinsics(&ds.screen, &ds.intrinsics)?;
    if let Some(p) = &ds.page {
        edge::PAGE.check("page.width", p.width)?;
        edge::PAGE.check("page.height", p.height)?;
    }
    edge::at_most("captures", "captures", ds.captures.len(), MAX_CAPTURES)?;
    let seen_total: usize = ds.captures.iter().map(|c| c.landmarks.len()).sum();
    edge::at_most(
        "captures",
        "landmarks over all captures",
        seen_total,
        edge::MAX_LANDMARKS,
    )?;
    edge::at_most("touches", "touches", ds.touches.len(), edge::MAX_LANDMARKS)?;
    for (c, capture) in ds.captures.iter().enumerate() {
        let at = format!("captures[{c}]");
        edge::pose(&format!("{at}.hand"), &capture.hand)?;
        for (j, l) in capture.landmarks.iter().enumerate() {
            edge::seen(
                &format!("{at}.landmarks[{j}]"),
                &l.page,
                l.depth_mm,
                l.blob.as_ref(),
            )?;
        }
    }
    for (i, t) in ds.touches.iter().enumerate() {
        let at = format!("touches[{i}]");
        edge::pose(&format!("{at}.hand"), &t.hand)?;
        edge::PAGE.check(&format!("{at}.contact.x"), t.contact.x)?;
        edge::PAGE.check(&format!("{at}.contact.y"), t.contact.y)?;
    }
    edge::bounds(ds.bounds.as_ref())
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: &str = include_str!("../../../../fixtures/sato2023.json");

    /// A small valid version-2 dataset: two captures of a 2×2 grid and three
    /// touches at three yaws, one of them aimed at nothing.
    fn small() -> serde_json::Value {
        let lm = |id: u32, x: f64, y: f64, u: f64, v: f64| serde_json::json!({"id": id, "page": {"x": x, "y": y}, "image": {"u": u, "v": v}, "depth_mm": 170.0});
        let pose = |x: f64, z: f64, rz: f64| serde_json::json!({"x": x, "y": 0.0, "z": z, "rx": 180.0, "ry": 0.0, "rz": rz});
        serde_json::json!({
            "format": "tabletcal-dataset",
            "version": 2,
            "screen": {"ppi": 267.0, "device_pixel_ratio": 2.0},
            "page": {"width": 1368.0, "height": 912.0},
            "intrinsics": {"width": 640, "height": 480, "fx": 617.7, "fy": 617.7, "cx": 316.5, "cy": 242.3},
            "captures": [
                {"hand": pose(320.0, 290.0, 180.0), "landmarks": [
                    lm(0, 400.0, 150.0, 119.0, 105.0), lm(1, 720.0, 150.0, 339.0, 108.0),
                    lm(2, 400.0, 550.0, 118.0, 379.0), lm(3, 720.0, 550.0, 337.0, 379.0)]},
                {"hand": pose(330.0, 250.0, 160.0), "landmarks": [
                    lm(0, 400.0, 150.0, 100.0, 90.0), lm(1, 720.0, 150.0, 350.0, 95.0),
                    lm(2, 400.0, 550.0, 110.0, 400.0), lm(3, 720.0, 550.0, 360.0, 390.0)]}
            ],
            "touches": [
                {"hand": pose(289.0, 230.8, 90.0), "contact": {"x": 397.0, "y": 151.0}, "landmark": 0},
                {"hand": pose(347.0, 230.8, 112.5), "contact": {"x": 718.0, "y": 153.0}, "landmark": 1},
                {"hand": pose(300.0, 230.8, 135.0), "contact": {"x": 600.0, "y": 400.0}}
            ]
        })
    }

    fn edited(f: impl FnOnce(&mut serde_json::Value)) -> Result<AnyDataset, DatasetError> {
        let mut v = small();
        f(&mut v);
        AnyDataset::from_json(&v.to_string())
    }

    fn path_of(r: Result<AnyDataset, DatasetError>) -> String {
        let e = r.expect_err("the edit makes the dataset invalid");
        let msg = e.to_string();
        assert!(msg.contains(e.path()), "{msg}");
        e.path().to_string()
    }

    #[test]
    fn a_version_2_dataset_is_valid_and_round_trips() {
        let AnyDataset::V2(ds) = edited(|_| {}).unwrap() else {
            panic!("version 2 reads as V2")
        };
        assert_eq!(ds.captures.len(), 2);
        assert_eq!(ds.touches[2].landmark, None);
        assert_eq!(DatasetV2::from_json(&ds.to_json()).unwrap(), ds);
        assert!(ds.tilted_captures(0.5).is_empty());
    }

    #[test]
    fn version_1_reads_as_itself_and_converts_to_one_capture() {
        let any = AnyDataset::from_json(PAPER).unwrap();
        let AnyDataset::V1(v1) = &any else {
            panic!("version 1 reads as V1")
        };
        assert_eq!(any.version(), 1);
        assert_eq!(&any.planar().unwrap(), v1);
        let v2 = any.to_v2();
        v2.validate()
            .expect("a converted version-1 dataset is valid");
        assert_eq!(v2.captures.len(), 1);
        assert_eq!(v2.captures[0].landmarks.len(), 9);
        assert_eq!(v2.touches.len(), 9);
        for (t, l) in v2.touches.iter().zip(&v1.landmarks) {
            assert_eq!(t.landmark, Some(l.id));
            assert_eq!(t.hand, l.touch.hand);
            assert_eq!(t.contact.x, l.page.x + l.touch.delta.dx);
        }
        // Back to the planar view: the same dataset (the paper's Δ are whole
        // CSS px, so contact − landmark gives them back exactly).
        assert_eq!(&v2.planar().unwrap(), v1);
    }

    #[test]
    fn the_planar_view_uses_the_last_touch_of_each_seen_landmark() {
        let ds = edited(|v| {
            let touches = v["touches"].as_array_mut().unwrap();
            let mut again = touches[0].clone();
            again["contact"]["x"] = 401.0.into();
            touches.push(again);
        })
        .unwrap();
        // Only two touched landmarks were seen: too few for the planar models.
        assert_eq!(path_of(ds.planar().map(|_| ds.clone())), "touches");
        let AnyDataset::V2(mut v2) = ds else {
            unreachable!()
        };
        v2.touches[2].landmark = Some(2);
        v2.touches.push(TouchRecord {
            landmark: Some(3),
            ..v2.touches[2]
        });
        let p = v2.planar().unwrap();
        let ids: Vec<u32> = p.landmarks.iter().map(|l| l.id).collect();
        assert_eq!(ids, [0, 1, 2, 3]);
        assert_eq!(
            p.landmarks[0].touch.delta.dx, 1.0,
            "the redone touch is used"
        );
        assert_eq!(p.capture_pose, v2.captures[0].hand);
        p.validate().unwrap();
    }

    #[test]
    fn errors_name_the_json_path() {
        type Edit = Box<dyn FnOnce(&mut serde_json::Value)>;
        let cases: Vec<(&str, Edit)> = vec![
            ("version", Box::new(|v| v["version"] = 3.into())),
            ("version", Box::new(|v| v["version"] = "two".into())),
            ("format", Box::new(|v| v["format"] = "other".into())),
            (
                "captures[1].landmarks",
                Box::new(|v| {
                    v["captures"][1]["landmarks"]
                        .as_array_mut()
                        .unwrap()
                        .truncate(3);
                }),
            ),
            (
                "captures",
                Box::new(|v| v["captures"] = serde_json::json!([])),
            ),
            (
                "touches[1].contact",
                Box::new(|v| v["touches"][1]["contact"]["x"] = 1400.0.into()),
            ),
            (
                "touches[2].contact",
                Box::new(|v| v["touches"][2]["contact"]["y"] = (-3.0).into()),
            ),
            (
                "touches",
                Box::new(|v| {
                    for t in v["touches"].as_array_mut().unwrap() {
                        t["hand"]["rz"] = 90.0.into();
                    }
                }),
            ),
            (
                "touches",
                Box::new(|v| {
                    v["touches"].as_array_mut().unwrap().truncate(2);
                }),
            ),
            (
                "captures[1].landmarks[2].page",
                Box::new(|v| v["captures"][1]["landmarks"][2]["page"]["x"] = 401.0.into()),
            ),
            (
                "captures[0].landmarks[3].id",
                Box::new(|v| v["captures"][0]["landmarks"][3]["id"] = 1.into()),
            ),
            (
                "captures[0].landmarks[1].image",
                Box::new(|v| v["captures"][0]["landmarks"][1]["image"]["v"] = 480.0.into()),
            ),
            (
                "captures[1].landmarks[0].depth_mm",
                Box::new(|v| v["captures"][1]["landmarks"][0]["depth_mm"] = 0.0.into()),
            ),
            (
                "captures[0].hand.z",
                Box::new(|v| v["captures"][0]["hand"]["z"] = "high".into()),
            ),
            (
                "touches[0].landmark",
                Box::new(|v| v["touches"][0]["landmark"] = (-1).into()),
            ),
            (
                "touches[0].pressure",
                Box::new(|v| v["touches"][0]["pressure"] = 0.5.into()),
            ),
            ("page.width", Box::new(|v| v["page"]["width"] = 0.0.into())),
            (
                "bounds.htm.xc",
                Box::new(|v| v["bounds"] = serde_json::json!({"htm": {"xc": [3, 1]}})),
            ),
        ];
        for (want, edit) in cases {
            assert_eq!(path_of(edited(edit)), want);
        }
    }

    #[test]
    fn without_a_page_size_only_negative_contacts_are_off_the_screen() {
        let ok = edited(|v| {
            v.as_object_mut().unwrap().remove("page");
            v["touches"][1]["contact"]["x"] = 1400.0.into();
        });
        assert!(ok.is_ok(), "{ok:?}");
    }

    #[test]
    fn tilt_is_measured_from_straight_down() {
        let down = DensoPose::new(0.0, 0.0, 0.0, 180.0, 0.0, 37.0);
        assert!(tilt_deg(&down) < 1e-9);
        let tilted = DensoPose::new(0.0, 0.0, 0.0, 170.0, 0.0, 37.0);
        assert!((tilt_deg(&tilted) - 10.0).abs() < 1e-9);
        let both = DensoPose::new(0.0, 0.0, 0.0, 180.0, 6.0, 0.0);
        assert!((tilt_deg(&both) - 6.0).abs() < 1e-9);
    }
}
