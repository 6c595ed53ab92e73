//! The run-time mapping: a calibration as the robot program uses it
//! ([`TargetMap`]), and the one call that matters, [`TargetMap::target`]: an
//! image point (u, v) with depth, or a camera-frame point, plus the hand
//! orientation to use → the hand pose that puts the tool tip there (stage 1, or
//! stages 1 + 2 as calibrated), refused outside the calibrated tablet area
//! unless extrapolation is allowed, with the calibration's own error figures.
//!
//! A [`TargetMap`] holds the calibration as rigid transforms (hand→camera,
//! base→tablet, the capture pose) plus the pen offset and the stage-2
//! corrections, and derives the planar [`Kinematics`] from them, so a map built
//! from a fitted [`Calibration`] and one re-imported from exported transforms
//! (`usage::export`) compute their targets the same way. The `htm-depth`
//! model's depth scale multiplies the camera point before those transforms
//! ([`TargetMap::depth_scale`]). A target's uncertainty is the calibration's
//! parameter covariance propagated to that point plus the noise floor
//! ([`TargetUncertainty`]). Pure.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::area::Area;
use crate::calibration::model::Capture;
use crate::calibration::stage2::Affine;
use crate::calibration::{Calibration, HandOrientation, Kinematics, Model, ModelKind};
use crate::geometry::{DensoPose, Intrinsics, rot_x, rot_y, rot_z, transform};
use crate::numeric::{erf, jacobian_point};

mod request;
mod uncertainty;

pub use request::*;
pub use uncertainty::*;

/// Points may lie this far outside the landmarks' hull and still count as
/// inside the calibrated area, mm (detection noise on the outer landmarks).
pub const AREA_TOLERANCE_MM: f64 = 1.0;

/// Stage 2's two affine corrections with their centres (base mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stage2Map {
    /// A1: camera points onto the tablet's.
    pub a1: Affine,
    /// A1's centre, base mm.
    pub centre1: [f64; 2],
    /// A2: corrected hand targets onto the compensated touches.
    pub a2: Affine,
    /// A2's centre, base mm.
    pub centre2: [f64; 2],
}

/// A landmark of the calibration, as the fit saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LandmarkRef {
    /// Landmark id.
    pub id: u32,
    /// x^bi: where the camera (at the capture pose) put it, base x, y mm.
    pub camera_xy: [f64; 2],
    /// x^bt: where the tablet model puts it, base x, y mm.
    pub tablet_xy: [f64; 2],
}

/// The fit's touching errors on its own landmarks (in-sample), mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TouchErrors {
    /// Stage 1: mean |x^bi' − x^r'| (f2).
    pub stage1_mean: f64,
    /// Stage 1: the worst landmark.
    pub stage1_max: f64,
    /// Stages 1 + 2: mean, when stage 2 ran.
    pub stage2_mean: Option<f64>,
    /// Stages 1 + 2: the worst landmark, when stage 2 ran.
    pub stage2_max: Option<f64>,
}

/// A hand target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandTarget {
    /// Hand (flange) x in the base frame, mm.
    pub x: f64,
    /// Hand (flange) y in the base frame, mm.
    pub y: f64,
    /// The hand orientation (DENSO RX, RY, RZ, degrees).
    pub rotation: [f64; 3],
    /// The full DENSO pose, when a hand z was given.
    pub pose: Option<DensoPose>,
    /// Where the tool tip is aimed: base x, y mm (after A1 with stage 2).
    pub tip_xy: [f64; 2],
    /// The camera-frame point, mm.
    pub camera_point: [f64; 3],
    /// 1 or 2: the stages applied.
    pub stages: u8,
    /// True when the point lies outside the calibrated area.
    pub extrapolated: bool,
    /// The calibration's error figures.
    pub uncertainty: TargetUncertainty,
}

/// A calibration ready for use at run time.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetMap {
    /// The stage-1 model the calibration was fitted with.
    pub model: ModelKind,
    /// Base→hand at the capture pose. Its z is not recorded by a calibration
    /// (the planar model does not use it) and is 0 unless imported.
    pub capture: Isometry3<f64>,
    /// The camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Hand→camera: the camera frame in the hand (flange) frame. Its z is
    /// not observable by the planar model and is 0 unless imported.
    pub hand_to_camera: Isometry3<f64>,
    /// The pen tip's x, y in the hand frame, mm (its z is not observable).
    pub pen: [f64; 2],
    /// Base→tablet: the page frame (origin top-left, x right, y down) in the
    /// base frame. Its z is not observable and is 0 unless imported.
    pub base_to_tablet: Isometry3<f64>,
    /// The DH compatibility shift of the touch compensation, mm (zero otherwise).
    pub touch_shift: [f64; 2],
    /// Stage 2, when calibrated.
    pub stage2: Option<Stage2Map>,
    /// The landmarks the fit used.
    pub landmarks: Vec<LandmarkRef>,
    /// mm per CSS px of the tablet.
    pub mm_per_css_px: f64,
    /// The fit's in-sample touching errors.
    pub touch_errors: TouchErrors,
    /// The `htm-depth` model's depth scale: camera points (u, v, depth
    /// deprojected, or given) are multiplied by it before the rigid
    /// transforms apply; 1 for the other models.
    pub depth_scale: f64,
    /// The parameter covariance for propagated target uncertainty, when the
    /// calibration carries one.
    pub propagation: Option<Propagation>,
    area: Area,
    area2: Option<Area>,
    kin: Kinematics,
}

fn rotation_from_rows(m: &[[f64; 3]; 3]) -> Rotation3<f64> {
    let m = Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    );
    Rotation3::from_matrix_unchecked(m)
}

/// The planar kinematics of a set of rigid transforms (the same numbers the
/// calibration engine's `Kinematics` holds for a parameter vector).
fn planar(
    capture: &Isometry3<f64>,
    hand_to_camera: &Isometry3<f64>,
    pen: [f64; 2],
    base_to_tablet: &Isometry3<f64>,
    touch_shift: [f64; 2],
) -> Kinematics {
    let rc = capture.rotation.to_rotation_matrix();
    let rbc = rc * hand_to_camera.rotation.to_rotation_matrix();
    let m = rbc.matrix();
    let o = rc * hand_to_camera.translation.vector + capture.translation.vector;
    let t = base_to_tablet.rotation.to_rotation_matrix();
    let tm = t.matrix();
    Kinematics {
        camera: [
            [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
            [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        ],
        camera_origin: [o.x, o.y],
        tablet: [[tm[(0, 0)], tm[(0, 1)]], [tm[(1, 0)], tm[(1, 1)]]],
        tablet_origin: [
            base_to_tablet.translation.vector.x,
            base_to_tablet.translation.vector.y,
        ],
        pen,
        touch_shift,
    }
}

fn finite(what: &'static str, value: f64) -> Result<(), TargetError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(TargetError::NotFinite { what, value })
    }
}

impl TargetMap {
    /// Builds a map from its parts (the import path). `landmarks` span the
    /// calibrated area.
    #[allow(clippy::too_many_arguments)]
    pub fn from_parts(
        model: ModelKind,
        capture: Isometry3<f64>,
        intrinsics: Intrinsics,
        hand_to_camera: Isometry3<f64>,
        pen: [f64; 2],
        base_to_tablet: Isometry3<f64>,
        touch_shift: [f64; 2],
        stage2: Option<Stage2Map>,
        landmarks: Vec<LandmarkRef>,
        mm_per_css_px: f64,
        touch_errors: TouchErrors,
    ) -> Result<Self, MapError> {
        if landmarks.is_empty() {
            return Err(MapError::Invalid(
                "no landmarks: the calibrated area is empty".into(),
            ));
        }
        if !(mm_per_css_px.is_finite() && mm_per_css_px > 0.0) {
            return Err(MapError::Invalid(format!(
                "mm_per_css_px must be positive, got {mm_per_css_px}"
            )));
        }
        let kin = planar(&capture, &hand_to_camera, pen, &base_to_tablet, touch_shift);
        let nums = kin
            .camera
            .iter()
            .flatten()
            .chain(kin.tablet.iter().flatten())
            .chain(kin.camera_origin.iter())
            .chain(kin.tablet_origin.iter())
            .chain(pen.iter());
        if nums.copied().any(|v| !v.is_finite()) {
            return Err(MapError::Invalid(
                "a transform has a non-finite entry".into(),
            ));
        }
        // The area is spanned by the landmarks as the mapping itself sees them
        // (x^bi, or A1(x^bi) with stage 2), so every landmark's own observation
        // lies inside it whatever the fit's residuals.
        let area = Area::hull_of(&landmarks.iter().map(|l| l.camera_xy).collect::<Vec<_>>());
        let area2 = stage2.as_ref().map(|s| {
            Area::hull_of(
                &landmarks
                    .iter()
                    .map(|l| s.a1.apply(s.centre1, l.camera_xy))
                    .collect::<Vec<_>>(),
            )
        });
        Ok(TargetMap {
            model,
            capture,
            intrinsics,
            hand_to_camera,
            pen,
            base_to_tablet,
            touch_shift,
            stage2,
            landmarks,
            mm_per_css_px,
            touch_errors,
            depth_scale: 1.0,
            propagation: None,
            area,
            area2,
            kin,
        })
    }

    /// The same map with a depth scale (the `htm-depth` model): camera points
    /// are scaled by `depth_scale` before the transforms. The calibrated area
    /// is unchanged (it is spanned by the landmarks as the fit saw them).
    ///
    /// # Errors
    /// A scale that is not a positive finite number.
    pub fn with_depth_scale(mut self, depth_scale: f64) -> Result<Self, MapError> {
        if !(depth_scale.is_finite() && depth_scale > 0.0) {
            return Err(MapError::Invalid(format!(
                "depth_scale must be positive, got {depth_scale}"
            )));
        }
        let k = depth_scale / self.depth_scale;
        for row in &mut self.kin.camera {
            for v in row.iter_mut() {
                *v *= k;
            }
        }
        self.depth_scale = depth_scale;
        Ok(self)
    }

    /// The same map with a parameter covariance to propagate to targets.
    pub fn with_propagation(mut self, propagation: Option<Propagation>) -> Self {
        self.propagation = propagation;
        self
    }

    /// The propagated 2 × 2 covariance (mm²) of the hand x, y for camera
    /// point `t` at hand rotation `block`, with the noise floor; `None`
    /// without a stored covariance.
    pub fn target_covariance(
        &self,
        t: [f64; 3],
        block: &[[f64; 2]; 2],
        stage2: bool,
    ) -> Option<[[f64; 2]; 2]> {
        let p = self.propagation.as_ref()?;
        let (model, capture) = (p.model, p.capture);
        let s2 = match (&self.stage2, stage2) {
            (Some(s), true) => Some((s, p.stage2.as_ref()?, p.stage2_covariance.as_ref()?)),
            _ => None,
        };
        let (mut c, sigma) = match s2 {
            None => {
                let f = |th: &[f64]| model.kinematics(&capture, th).hand_target(t, block);
                let g = jacobian_point(&f, &p.stage1);
                (push_through(&g, &p.stage1_covariance), p.floor_sigma_mm)
            }
            Some((s, q, cov2)) => {
                // Centres held at the fitted ones: with A ≈ identity a centre
                // shift moves the output by (I − R·S)·shift ≈ 0.
                let with = |th: &[f64], q: &[f64]| {
                    let k = model.kinematics(&capture, th);
                    let a1 = Affine::from_slice(&q[0..5]);
                    let a2 = Affine::from_slice(&q[5..10]);
                    let a = a1.apply(s.centre1, k.camera_to_base(t));
                    let pen = k.pen_offset(block);
                    a2.apply(s.centre2, [a[0] - pen[0], a[1] - pen[1]])
                };
                let g1 = jacobian_point(&|th: &[f64]| with(th, q), &p.stage1);
                let g2 = jacobian_point(&|qq: &[f64]| with(&p.stage1, qq), q);
                let (c1, c2) = (
                    push_through(&g1, &p.stage1_covariance),
                    push_through(&g2, cov2),
                );
                let sum = [
                    [c1[0][0] + c2[0][0], c1[0][1] + c2[0][1]],
                    [c1[1][0] + c2[1][0], c1[1][1] + c2[1][1]],
                ];
                (sum, p.floor_sigma_stage2_mm.unwrap_or(p.floor_sigma_mm))
            }
        };
        c[0][0] += sigma * sigma;
        c[1][1] += sigma * sigma;
        Some(c)
    }

    /// The map of a fitted calibration: its parameters turned into transforms
    /// (`docs/model.md`: hT_c, bT_t of the six-DoF or DH model; unobservable z's 0).
    pub fn from_calibration(c: &Calibration) -> Result<Self, MapError> {
        let model = c.settings.model;
        let p = &c.stage1.vector;
        let dim = model.dim();
        if p.len() != dim || p.iter().any(|v| !v.is_finite()) {
            return Err(MapError::Invalid(format!(
                "stage 1 of the {} model must have {dim} finite parameters, has {}",
                model.kind.name(),
                p.len()
            )));
        }
        // The htm-depth model is the six-DoF one with a depth scale (13th).
        let depth_scale = if model.kind == ModelKind::HtmDepth {
            p[12]
        } else {
            1.0
        };
        let (hc, pen, bt, shift) = match model.kind {
            ModelKind::Htm | ModelKind::HtmDepth => {
                let [xc, yc, ac, bc, gc, xp, yp, at, bt, gt, xt, yt] = p[..12] else {
                    unreachable!("checked length")
                };
                (
                    transform(
                        rot_z(gc) * rot_y(bc + 180.0) * rot_x(ac + 180.0),
                        Vector3::new(xc, yc, 0.0),
                    ),
                    [xp, yp],
                    transform(
                        rot_z(gt) * rot_y(bt) * rot_x(at + 180.0),
                        Vector3::new(xt, yt, 0.0),
                    ),
                    [0.0, 0.0],
                )
            }
            ModelKind::Dh => {
                let [t1c, a1c, ac, bc, gc, t1t, a1t, at, bt, gt, xp, yp] = p[..12] else {
                    unreachable!("checked length")
                };
                (
                    transform(
                        rot_z(180.0 + t1c + gc) * rot_y(bc) * rot_x(ac),
                        Vector3::new(a1c, 0.0, 0.0),
                    ),
                    [xp, yp],
                    transform(
                        rot_x(180.0) * rot_z(t1t + gt) * rot_y(bt) * rot_x(at),
                        Vector3::new(a1t, 0.0, 0.0),
                    ),
                    if model.dh_compat {
                        [a1t, 0.0]
                    } else {
                        [0.0, 0.0]
                    },
                )
            }
        };
        let capture = Isometry3::from_parts(
            Translation3::new(c.capture.xy[0], c.capture.xy[1], 0.0),
            UnitQuaternion::from_rotation_matrix(&rotation_from_rows(&c.capture.rotation)),
        );
        let stage2 = c.stage2.as_ref().map(|s| Stage2Map {
            a1: s.a1,
            centre1: s.centre1,
            a2: s.a2,
            centre2: s.centre2,
        });
        let landmarks = c
            .stage1
            .residuals
            .iter()
            .map(|r| LandmarkRef {
                id: r.id,
                camera_xy: r.camera_xy,
                tablet_xy: r.tablet_xy,
            })
            .collect();
        let max = |v: &mut dyn Iterator<Item = f64>| v.fold(0.0_f64, f64::max);
        let touch_errors = TouchErrors {
            stage1_mean: c.touch_error_stage1.mm,
            stage1_max: max(&mut c.stage1.residuals.iter().map(|r| r.hand_mm)),
            stage2_mean: c.touch_error_stage2.map(|t| t.mm),
            stage2_max: c
                .stage2
                .as_ref()
                .map(|s| max(&mut s.residuals.iter().map(|r| r.hand_mm))),
        };
        let propagation = c.covariance.as_ref().map(|cov| Propagation {
            model,
            capture: c.capture,
            stage1: p.clone(),
            stage1_covariance: cov.stage1.clone(),
            stage2: c
                .stage2
                .as_ref()
                .map(|s| s.parameters.iter().map(|q| q.value).collect()),
            stage2_covariance: cov.stage2.clone(),
            floor_sigma_mm: cov.camera_sigma_mm,
            floor_sigma_stage2_mm: cov.camera_sigma_stage2_mm,
        });
        Ok(Self::from_parts(
            model.kind,
            capture,
            c.intrinsics,
            hc,
            pen,
            bt,
            shift,
            stage2,
            landmarks,
            c.mm_per_css_px,
            touch_errors,
        )?
        .with_depth_scale(depth_scale)?
        .with_propagation(propagation))
    }

    /// The planar kinematics the map computes with.
    pub fn kinematics(&self) -> &Kinematics {
        &self.kin
    }

    /// The calibrated area for the stages applied: the hull of the landmarks'
    /// x^bi (stage 1) or A1(x^bi) (stages 1 + 2), base mm.
    pub fn area(&self, stages: Stages) -> &Area {
        match (&self.area2, self.uses_stage2(stages)) {
            (Some(a), true) => a,
            _ => &self.area,
        }
    }

    /// The same map with another pen offset (after a tool change).
    pub fn with_pen(&self, pen: [f64; 2]) -> Self {
        let mut m = self.clone();
        m.pen = pen;
        m.kin.pen = pen;
        m
    }

    /// The landmark with `id`.
    pub fn landmark(&self, id: u32) -> Option<&LandmarkRef> {
        self.landmarks.iter().find(|l| l.id == id)
    }

    /// Base x, y where the tool tip is aimed for a camera-frame point: x^bi
    /// (stage 1) or A1(x^bi).
    pub fn tip_xy(&self, camera_point: [f64; 3], stage2: bool) -> [f64; 2] {
        let b = self.kin.camera_to_base(camera_point);
        match (&self.stage2, stage2) {
            (Some(s), true) => s.a1.apply(s.centre1, b),
            _ => b,
        }
    }

    /// The hand x, y that puts the tool tip on base point `tip_xy` (already
    /// A1-corrected with stage 2) with hand rotation block `block`.
    pub fn hand_xy_for_tip(
        &self,
        tip_xy: [f64; 2],
        block: &[[f64; 2]; 2],
        stage2: bool,
    ) -> [f64; 2] {
        let o = self.kin.pen_offset(block);
        let h = [tip_xy[0] - o[0], tip_xy[1] - o[1]];
        match (&self.stage2, stage2) {
            (Some(s), true) => s.a2.apply(s.centre2, h),
            _ => h,
        }
    }

    /// True when `stages` means applying stage 2 on this map.
    pub fn uses_stage2(&self, stages: Stages) -> bool {
        self.stage2.is_some() && stages == Stages::Calibrated
    }

    /// The hand pose that puts the tool tip on the requested point.
    ///
    /// # Errors
    /// Non-finite inputs, a non-positive depth, a pixel off the image, and a
    /// point outside the calibrated area (unless `allow_extrapolation`).
    pub fn target(&self, req: &TargetRequest) -> Result<HandTarget, TargetError> {
        let t = match req.aim {
            Aim::Pixel { u, v, depth } => {
                finite("u", u)?;
                finite("v", v)?;
                finite("depth", depth)?;
                if depth <= 0.0 {
                    return Err(TargetError::Depth(depth));
                }
                let k = &self.intrinsics;
                if !k.contains(u, v) {
                    return Err(TargetError::OffImage {
                        u,
                        v,
                        width: k.width,
                        height: k.height,
                    });
                }
                let p = k.deproject(u, v, depth);
                [p.x, p.y, p.z]
            }
            Aim::Camera { x, y, z } => {
                finite("camera x", x)?;
                finite("camera y", y)?;
                finite("camera z", z)?;
                if z <= 0.0 {
                    return Err(TargetError::Depth(z));
                }
                [x, y, z]
            }
        };
        let rotation = match req.orientation {
            HandOrientation::Yaw(phi) => {
                finite("yaw", phi)?;
                [180.0, 0.0, 180.0 - phi]
            }
            HandOrientation::Denso(r) => {
                for (what, v) in ["rx", "ry", "rz"].into_iter().zip(r) {
                    finite(what, v)?;
                }
                r
            }
        };
        if let Some(z) = req.hand_z {
            finite("hand z", z)?;
        }
        let s2 = self.uses_stage2(req.stages);
        let tip = self.tip_xy(t, s2);
        let outside = self.area(req.stages).outside_by(tip);
        let beyond = (outside - AREA_TOLERANCE_MM).max(0.0);
        if beyond > 0.0 && !req.allow_extrapolation {
            return Err(TargetError::OutsideArea {
                x: tip[0],
                y: tip[1],
                distance_mm: outside,
                tolerance_mm: AREA_TOLERANCE_MM,
                landmarks: self.landmarks.len(),
            });
        }
        let block = req.orientation.block();
        let [x, y] = self.hand_xy_for_tip(tip, &block, s2);
        let cov = self.target_covariance(t, &block, s2);
        let (mean, worst) = match (s2, self.touch_errors.stage2_mean) {
            (true, Some(m)) => (m, self.touch_errors.stage2_max.unwrap_or(m)),
            _ => (self.touch_errors.stage1_mean, self.touch_errors.stage1_max),
        };
        Ok(HandTarget {
            x,
            y,
            rotation,
            pose: req
                .hand_z
                .map(|z| DensoPose::new(x, y, z, rotation[0], rotation[1], rotation[2])),
            tip_xy: tip,
            camera_point: t,
            stages: if s2 { 2 } else { 1 },
            extrapolated: beyond > 0.0,
            uncertainty: TargetUncertainty {
                touch_error_mm: mean,
                worst_landmark_mm: worst,
                sigma_mm: cov.map(|c| [c[0][0].sqrt(), c[1][1].sqrt()]),
                covariance_mm2: cov,
                radius95_mm: cov.map(|c| radius_for(&c, 0.95)),
                extrapolated_by_mm: outside,
                basis: match cov {
                    Some(_) => format!(
                        "propagated: the stage-{} parameter covariance at this point plus the \
                         camera-point noise floor (1σ per axis and the 95 % radius); \
                         touch_error_mm: the in-sample error on the {} landmarks",
                        if s2 { "1+2" } else { "1" },
                        self.landmarks.len()
                    ),
                    None => format!(
                        "in-sample touching error of the stage-{} fit on its {} landmarks (the \
                         calibration carries no covariance: recalibrate for the propagated figures)",
                        if s2 { "1+2" } else { "1" },
                        self.landmarks.len()
                    ),
                },
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use std::ops::ControlFlow;

    use super::*;
    use crate::calibration::{FitSettings, Model, calibrate};
    use crate::dataset::Dataset;

    fn paper_fit(model: Model) -> (Dataset, Calibration) {
        let ds = Dataset::from_json(include_str!("../../../../../fixtures/sato2023.json")).unwrap();
        let mut s = FitSettings::fast(model, 1);
        s.bounds = ds.stage1_bounds(model.kind, false);
        s.stage2_bounds = ds.stage2_bounds();
        let c = calibrate(&ds.problem(), &ds.intrinsics, &s, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
        (ds, c)
    }

    fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        (a[0] - b[0]).abs() < tol && (a[1] - b[1]).abs() < tol
    }

    #[test]
    fn the_map_reproduces_the_engines_kinematics_and_targets() {
        for model in [
            Model::HTM,
            Model {
                kind: ModelKind::Dh,
                dh_compat: true,
            },
            Model {
                kind: ModelKind::HtmDepth,
                dh_compat: false,
            },
        ] {
            let (ds, c) = paper_fit(model);
            let m = TargetMap::from_calibration(&c).unwrap();
            let (a, b) = (m.kinematics(), &c.stage1.kinematics);
            for i in 0..2 {
                for j in 0..3 {
                    assert!((a.camera[i][j] - b.camera[i][j]).abs() < 1e-12, "{model:?}");
                }
                for j in 0..2 {
                    assert!((a.tablet[i][j] - b.tablet[i][j]).abs() < 1e-12, "{model:?}");
                }
            }
            assert!(close(a.camera_origin, b.camera_origin, 1e-9));
            assert!(close(a.tablet_origin, b.tablet_origin, 1e-9));
            assert_eq!(a.touch_shift, b.touch_shift);
            for (i, l) in ds.landmarks.iter().enumerate() {
                let o = HandOrientation::Denso([l.touch.hand.rx, l.touch.hand.ry, l.touch.hand.rz]);
                let mut req = TargetRequest::pixel(l.image.u, l.image.v, l.depth_mm, 0.0);
                req.orientation = o;
                let t = m.target(&req).unwrap();
                assert_eq!(t.stages, 2);
                let want = c.hand_target(l.image.u, l.image.v, l.depth_mm, &o);
                assert!(close([t.x, t.y], want, 1e-9), "landmark {i}");
                req.stages = Stages::Stage1;
                let t1 = m.target(&req).unwrap();
                let want1 = c.hand_target_stage1(l.image.u, l.image.v, l.depth_mm, &o);
                assert!(close([t1.x, t1.y], want1, 1e-9), "landmark {i}");
                assert!(!t.extrapolated);
            }
        }
    }

    #[test]
    fn the_95_percent_radius_of_a_round_gaussian_is_2_448_sigma() {
        let r = radius_for(&[[4.0, 0.0], [0.0, 4.0]], 0.95);
        assert!(
            // erf's approximation limits the agreement to ~1e-7.
            (r / 2.0 - (-2.0 * 0.05_f64.ln()).sqrt()).abs() < 1e-5,
            "{r}"
        );
        // Degenerate (a line): the 95 % interval of a 1-D Gaussian, 1.96σ.
        let r = radius_for(&[[1.0, 0.0], [0.0, 0.0]], 0.95);
        assert!((r - 1.959_964).abs() < 1e-3, "{r}");
        // Rotation does not matter.
        let (a, b) = (
            radius_for(&[[3.0, 0.0], [0.0, 1.0]], 0.95),
            radius_for(&[[2.0, 1.0], [1.0, 2.0]], 0.95),
        );
        assert!((a - b).abs() < 1e-9, "{a} {b}");
    }

    #[test]
    fn points_outside_the_landmarks_are_refused_unless_allowed() {
        let (_, c) = paper_fit(Model::HTM);
        let m = TargetMap::from_calibration(&c).unwrap();
        // A corner of the image lies far outside the 3×3 grid (u 119..558, v 105..381).
        let mut req = TargetRequest::pixel(5.0, 5.0, 168.0, 0.0);
        let e = m.target(&req).unwrap_err();
        let TargetError::OutsideArea { distance_mm, .. } = e else {
            panic!("{e:?}")
        };
        assert!(distance_mm > 10.0, "{distance_mm}");
        assert!(
            e.to_string().contains("outside the calibrated tablet area"),
            "{e}"
        );
        req.allow_extrapolation = true;
        let t = m.target(&req).unwrap();
        assert!(t.extrapolated && t.uncertainty.extrapolated_by_mm > 10.0);
        // Bad inputs name what is wrong.
        for (req, what) in [
            (
                TargetRequest::pixel(f64::NAN, 5.0, 168.0, 0.0),
                "u must be a finite",
            ),
            (
                TargetRequest::pixel(300.0, 200.0, 0.0, 0.0),
                "depth must be positive",
            ),
            (
                TargetRequest::pixel(700.0, 200.0, 168.0, 0.0),
                "outside the 640×480 image",
            ),
        ] {
            let e = m.target(&req).unwrap_err().to_string();
            assert!(e.contains(what), "{e}");
        }
    }

    #[test]
    fn a_hand_z_gives_a_full_pose_and_uncertainty_is_the_fits() {
        let (_, c) = paper_fit(Model::HTM);
        let m = TargetMap::from_calibration(&c).unwrap();
        let mut req = TargetRequest::pixel(338.0, 244.0, 169.2, 30.0);
        req.hand_z = Some(120.0);
        let t = m.target(&req).unwrap();
        let p = t.pose.unwrap();
        assert_eq!((p.x, p.y, p.z), (t.x, t.y, 120.0));
        assert_eq!([p.rx, p.ry, p.rz], [180.0, 0.0, 150.0]);
        let s2 = c.touch_error_stage2.unwrap().mm;
        assert_eq!(t.uncertainty.touch_error_mm, s2);
        // The worst landmark is the largest of stage 2's per-landmark
        // touching errors, worked out here from the hand the fit predicts
        // for each landmark and the hand that touched it (not the mean, and
        // not a maximum that only has to exceed it).
        // (The touched hand, x^r', is the data's: stage 1 lists it.)
        let stage2 = c.stage2.as_ref().unwrap();
        assert_eq!(stage2.residuals.len(), c.stage1.residuals.len());
        let worst = stage2
            .residuals
            .iter()
            .zip(&c.stage1.residuals)
            .map(|(r2, r1)| {
                let [px, py] = r2.predicted_hand_xy;
                let [cx, cy] = r1.compensated_hand_xy;
                (px - cx).hypot(py - cy)
            })
            .fold(0.0, f64::max);
        assert!((t.uncertainty.worst_landmark_mm - worst).abs() < 1e-12);
        assert!(
            worst > 1.2 * s2,
            "the worst of nine is well above their mean"
        );
    }
}
