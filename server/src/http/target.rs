//! The run-time target endpoint, operator token only:
//!
//! - `PUT /api/target/calibration`: load the calibration to aim with (the JSON
//!   `tabletcal calibrate` saves, a `tabletcal export` transforms file, or a
//!   3-D calibration);
//! - `GET /api/target/calibration`: what is loaded;
//! - `POST /api/target`: `{"uv": [u, v], "depth": z}` or `{"camera_point":
//!   [x, y, z]}`, with `"yaw"` (degrees, default 0) or `"rotation"` ([RX, RY,
//!   RZ]), optional `"hand_z"`, `"stage1"` and `"allow_extrapolation"` → the
//!   [`HandTarget`] with its uncertainty (the propagated 1σ per axis and 95 %
//!   radius at that point, see [`crate::usage::TargetUncertainty`]). A point outside the
//!   calibrated tablet area is refused with 422 and `"kind":
//!   "outside_calibrated_area"` unless `"allow_extrapolation": true`. With a
//!   3-D calibration the image may have been taken anywhere: `"image_pose":
//!   [x, y, z, rx, ry, rz]` (default: the calibration's capture pose) → the
//!   full hand pose ([`Target3d`]) with its uncertainty and place against the
//!   calibrated area; a point beside it or off the screen is refused the same
//!   way; `hand_z` and `stage1` do not apply and are refused in words.
//!
//! Errors are JSON `{"error": message, "kind": …}`. The mapping itself is
//! [`crate::usage`]'s; this module only parses, locks and answers.

use std::sync::{Arc, RwLock};

use axum::Json;
use axum::body::Bytes;
use axum::extract::{FromRef, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::routing::{post, put};
use serde::{Deserialize, Serialize};

use super::auth::RequireOperator;
use super::plausible;
use crate::calibration::HandOrientation;
use crate::calibration::rigid::Calibration3d;
use crate::geometry::DensoPose;
use crate::usage::anywhere::{self, OutsideArea3d, Target3d};
use crate::usage::file::{Loaded, any_from_json};
use crate::usage::{Aim, HandTarget, Stages, TargetError, TargetMap, TargetRequest};

/// The calibration the daemon aims with: empty until one is loaded. Cheap to
/// clone (shared).
#[derive(Debug, Clone, Default)]
pub struct ActiveCalibration(Arc<RwLock<Option<Arc<Loaded>>>>);

impl ActiveCalibration {
    /// Makes `map` the one to aim with (the console calls this after a fit or a
    /// pen re-calibration).
    pub fn set(&self, map: TargetMap) {
        self.load(Loaded::Planar(Box::new(map)));
    }

    /// Makes the 3-D calibration `cal` the one to aim with (the console calls
    /// this after a 3-D fit).
    pub fn set_3d(&self, cal: Calibration3d) {
        self.load(Loaded::Rigid(Box::new(cal)));
    }

    fn load(&self, loaded: Loaded) {
        *self.0.write().unwrap_or_else(|p| p.into_inner()) = Some(Arc::new(loaded));
    }

    /// The loaded calibration, if any.
    pub fn get(&self) -> Option<Arc<Loaded>> {
        self.0.read().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

/// The routes of this module (mounted by [`super::routes`]), over any state
/// that gives the [`ActiveCalibration`].
pub fn routes<S>() -> axum::Router<S>
where
    S: Clone + Send + Sync + 'static,
    ActiveCalibration: FromRef<S>,
{
    axum::Router::new()
        .route("/api/target/calibration", put(load).get(loaded))
        .route("/api/target", post(target))
}

#[derive(Debug, Serialize)]
struct ErrorBody {
    error: String,
    kind: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    distance_mm: Option<f64>,
}

/// A target refused outside the calibrated area (either model): 422 with
/// how far outside it lies.
fn outside_area(message: String, distance_mm: f64) -> Response {
    (
        StatusCode::UNPROCESSABLE_ENTITY,
        Json(ErrorBody {
            error: message,
            kind: "outside_calibrated_area",
            distance_mm: Some(distance_mm),
        }),
    )
        .into_response()
}

fn error(status: StatusCode, kind: &'static str, message: impl Into<String>) -> Response {
    (
        status,
        Json(ErrorBody {
            error: message.into(),
            kind,
            distance_mm: None,
        }),
    )
        .into_response()
}

/// What is loaded.
#[derive(Debug, Serialize)]
struct Summary {
    /// `htm`, `dh`, `htm-depth` or `htm3d`.
    model: &'static str,
    /// Landmarks fitted (a 3-D calibration: camera points).
    landmarks: usize,
    stage2: bool,
    /// The pen tip in the hand: x, y (planar), or x, y, z (3-D), mm.
    pen_mm: Vec<f64>,
    /// The in-sample touching error (planar: the final stage's mean; 3-D:
    /// the touches' RMS), mm.
    touch_error_mm: f64,
    /// True when an image taken at any pose can be aimed from (3-D).
    any_pose: bool,
}

fn summary(loaded: &Loaded) -> Summary {
    match loaded {
        Loaded::Planar(m) => Summary {
            model: m.model.name(),
            landmarks: m.landmarks.len(),
            stage2: m.stage2.is_some(),
            pen_mm: m.pen.to_vec(),
            touch_error_mm: m
                .touch_errors
                .stage2_mean
                .unwrap_or(m.touch_errors.stage1_mean),
            any_pose: false,
        },
        Loaded::Rigid(c) => Summary {
            model: "htm3d",
            landmarks: c.fit.counts[0],
            stage2: false,
            pen_mm: c.fit.params.pen_tip.to_vec(),
            touch_error_mm: c.fit.residuals.touch_rms_mm,
            any_pose: true,
        },
    }
}

async fn load(
    _: RequireOperator,
    State(active): State<ActiveCalibration>,
    body: Bytes,
) -> Response {
    let Ok(text) = std::str::from_utf8(&body) else {
        return error(
            StatusCode::BAD_REQUEST,
            "bad_calibration",
            "the body is not UTF-8 text",
        );
    };
    match any_from_json(text) {
        Ok(loaded) => {
            let s = summary(&loaded);
            active.load(loaded);
            tracing::info!(
                model = s.model,
                landmarks = s.landmarks,
                "calibration loaded"
            );
            Json(s).into_response()
        }
        Err(e) => error(StatusCode::BAD_REQUEST, "bad_calibration", e.to_string()),
    }
}

async fn loaded(_: RequireOperator, State(active): State<ActiveCalibration>) -> Response {
    match active.get() {
        Some(m) => Json(summary(&m)).into_response(),
        None => no_calibration(),
    }
}

fn no_calibration() -> Response {
    error(
        StatusCode::CONFLICT,
        "no_calibration",
        "no calibration is loaded: PUT one to /api/target/calibration first",
    )
}

/// The request body of `POST /api/target`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TargetBody {
    uv: Option<[f64; 2]>,
    depth: Option<f64>,
    camera_point: Option<[f64; 3]>,
    yaw: Option<f64>,
    rotation: Option<[f64; 3]>,
    hand_z: Option<f64>,
    image_pose: Option<[f64; 6]>,
    #[serde(default)]
    stage1: bool,
    #[serde(default)]
    allow_extrapolation: bool,
}

/// Plausible ranges of a target request's numbers: finite, and within what a
/// camera on a robot's hand can mean (a pixel within a 100 000 px image, a
/// depth or a point within 10 m, a hand height within the 10 m workspace, an
/// angle within one turn either way). Beyond them the arithmetic still runs
/// (1e308° is a finite yaw) and answers nonsense; here the field is named.
const MAX_PIXEL: f64 = 1e5;
const MAX_DISTANCE_MM: f64 = 1e4;
const MAX_ANGLE_DEG: f64 = 360.0;

fn check_ranges(b: &TargetBody) -> Result<(), String> {
    if let Some(uv) = b.uv {
        for v in uv {
            plausible("uv", v, -MAX_PIXEL, MAX_PIXEL)?;
        }
    }
    if let Some(depth) = b.depth {
        plausible("depth", depth, f64::MIN_POSITIVE, MAX_DISTANCE_MM)?;
    }
    if let Some(p) = b.camera_point {
        for v in p {
            plausible("camera_point", v, -MAX_DISTANCE_MM, MAX_DISTANCE_MM)?;
        }
    }
    if let Some(yaw) = b.yaw {
        plausible("yaw", yaw, -MAX_ANGLE_DEG, MAX_ANGLE_DEG)?;
    }
    if let Some(r) = b.rotation {
        for v in r {
            plausible("rotation", v, -MAX_ANGLE_DEG, MAX_ANGLE_DEG)?;
        }
    }
    if let Some(z) = b.hand_z {
        plausible("hand_z", z, -MAX_DISTANCE_MM, MAX_DISTANCE_MM)?;
    }
    if let Some(p) = b.image_pose {
        for v in &p[..3] {
            plausible("image_pose", *v, -MAX_DISTANCE_MM, MAX_DISTANCE_MM)?;
        }
        for v in &p[3..] {
            plausible("image_pose", *v, -MAX_ANGLE_DEG, MAX_ANGLE_DEG)?;
        }
    }
    Ok(())
}

fn request(b: &TargetBody) -> Result<TargetRequest, String> {
    check_ranges(b)?;
    let aim = match (b.uv, b.depth, b.camera_point) {
        (Some([u, v]), Some(depth), None) => Aim::Pixel { u, v, depth },
        (None, None, Some([x, y, z])) => Aim::Camera { x, y, z },
        _ => return Err("give \"uv\" with \"depth\", or \"camera_point\"".into()),
    };
    let orientation = match (b.yaw, b.rotation) {
        (_, None) => HandOrientation::Yaw(b.yaw.unwrap_or(0.0)),
        (None, Some(r)) => HandOrientation::Denso(r),
        (Some(_), Some(_)) => return Err("give \"yaw\" or \"rotation\", not both".into()),
    };
    Ok(TargetRequest {
        aim,
        orientation,
        hand_z: b.hand_z,
        stages: if b.stage1 {
            Stages::Stage1
        } else {
            Stages::Calibrated
        },
        allow_extrapolation: b.allow_extrapolation,
    })
}

async fn target(
    _: RequireOperator,
    State(active): State<ActiveCalibration>,
    body: Bytes,
) -> Response {
    let body: TargetBody = match serde_json::from_slice(&body) {
        Ok(b) => b,
        Err(e) => return error(StatusCode::BAD_REQUEST, "bad_request", e.to_string()),
    };
    let req = match request(&body) {
        Ok(r) => r,
        Err(e) => return error(StatusCode::BAD_REQUEST, "bad_request", e),
    };
    let Some(loaded) = active.get() else {
        return no_calibration();
    };
    let map = match &*loaded {
        Loaded::Planar(map) => map,
        Loaded::Rigid(cal) => {
            return match aim_3d(cal, &body, &req) {
                Ok(Ok(t)) => Json::<Target3d>(t).into_response(),
                Ok(Err(outside)) => outside_area(outside.to_string(), outside.distance_mm()),
                Err(e) => error(StatusCode::BAD_REQUEST, "bad_request", e),
            };
        }
    };
    if body.image_pose.is_some() {
        return error(
            StatusCode::BAD_REQUEST,
            "bad_request",
            "image_pose: the loaded calibration is the paper's planar model, which holds at its \
             capture pose only; load a 3-D calibration to aim from an image taken elsewhere",
        );
    }
    match map.target(&req) {
        Ok(t) => Json::<HandTarget>(t).into_response(),
        Err(e @ TargetError::OutsideArea { distance_mm, .. }) => {
            outside_area(e.to_string(), distance_mm)
        }
        Err(e) => error(StatusCode::BAD_REQUEST, "bad_request", e.to_string()),
    }
}

/// The 3-D calibration's target for `req` (or why it lies outside the
/// calibrated area); the planar-only fields refused.
fn aim_3d(
    cal: &Calibration3d,
    body: &TargetBody,
    req: &TargetRequest,
) -> Result<Result<Target3d, OutsideArea3d>, String> {
    if body.hand_z.is_some() {
        return Err(
            "hand_z: a 3-D calibration knows the hand's z at the target; leave it out".into(),
        );
    }
    if body.stage1 {
        return Err("stage1: a 3-D calibration has one stage; leave it out".into());
    }
    let image_pose = body.image_pose.map(DensoPose::from_array);
    Ok(anywhere::target(
        cal,
        &req.aim,
        image_pose,
        &req.orientation,
        req.allow_extrapolation,
    ))
}
