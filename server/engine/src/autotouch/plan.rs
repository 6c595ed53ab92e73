//! Where the arm touches next, and how it comes down: the bootstrap touches
//! that find the screen (over its middle, hand yaws far apart), the
//! collection plan (N touches over the area the camera saw, yaws spread,
//! tilts where the arm allows) and each touch's descent (a fast approach to a
//! safe height above the predicted glass, a slow descent to a depth limit
//! below it), sized by the estimate's uncertainty.
//!
//! Pure: values in, values out; no I/O, no clock, no logging.

use nalgebra::{Rotation3, Unit, Vector3};

use super::estimate::Estimate;
use crate::geometry::DensoPose;

/// A box on the page, CSS px.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PageBox {
    /// Left and right edges.
    pub x: [f64; 2],
    /// Top and bottom edges.
    pub y: [f64; 2],
}

impl PageBox {
    /// The box's centre.
    pub fn centre(&self) -> [f64; 2] {
        [0.5 * (self.x[0] + self.x[1]), 0.5 * (self.y[0] + self.y[1])]
    }

    /// The smallest box holding every point (`None` without points).
    pub fn around(points: impl IntoIterator<Item = [f64; 2]>) -> Option<PageBox> {
        let mut b: Option<PageBox> = None;
        for [x, y] in points {
            let e = b.get_or_insert(PageBox {
                x: [x, x],
                y: [y, y],
            });
            e.x = [e.x[0].min(x), e.x[1].max(x)];
            e.y = [e.y[0].min(y), e.y[1].max(y)];
        }
        b
    }
}

/// One touch to make: the page point aimed at and the hand's orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aim {
    /// Where the pen tip should land, CSS px.
    pub page: [f64; 2],
    /// The hand yaw, the paper's φ (degrees: DENSO RZ = 180 − φ looking
    /// straight down).
    pub phi_deg: f64,
    /// How far the hand leans from straight down, degrees.
    pub tilt_deg: f64,
    /// Towards which base-frame direction it leans, degrees.
    pub tilt_towards_deg: f64,
}

impl Aim {
    /// The hand's rotation: straight down at yaw φ, leaned by the tilt.
    pub fn rotation(&self) -> Rotation3<f64> {
        let down = DensoPose::downward(0.0, 0.0, 0.0, self.phi_deg).rotation();
        if self.tilt_deg == 0.0 {
            return down;
        }
        let a = self.tilt_towards_deg.to_radians();
        // Leaning towards direction a: turning about the horizontal axis
        // perpendicular to it.
        let axis = Unit::new_normalize(Vector3::new(-a.sin(), a.cos(), 0.0));
        Rotation3::from_axis_angle(&axis, self.tilt_deg.to_radians()) * down
    }
}

/// What the plan may do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanSettings {
    /// Touches to collect after the bootstrap.
    pub touches: usize,
    /// The page region to cover (the area the camera saw), CSS px.
    pub region: PageBox,
    /// The hand yaws to spread over, φ degrees (lowest, highest).
    pub phi_range_deg: [f64; 2],
    /// The largest lean from straight down, degrees (0: a four-axis arm).
    pub max_tilt_deg: f64,
}

/// The default number of touches collected.
pub const DEFAULT_TOUCHES: usize = 30;
/// The default yaw range, φ degrees (the paper's schedule spans it).
pub const DEFAULT_PHI_RANGE_DEG: [f64; 2] = [-90.0, 90.0];
/// The default lean of tilted touches, degrees.
pub const DEFAULT_MAX_TILT_DEG: f64 = 8.0;

/// The bootstrap's touches, as hand offsets in the base frame from the
/// capture pose (mm) and hand yaws (φ, degrees, relative to the capture's
/// yaw). Three at the same hand position, yaws a quarter turn apart: the
/// tip circles the flange's axis, so their contacts give the pen's offset
/// in the hand, and they stay where the first one found the glass; a fourth
/// `spread_mm` aside, at a yaw between, gives the page's direction in the
/// base frame.
pub fn bootstrap_moves(spread_mm: f64) -> [([f64; 2], f64); 4] {
    [
        ([0.0, 0.0], 0.0),
        ([0.0, 0.0], 90.0),
        ([0.0, 0.0], -90.0),
        ([spread_mm, 0.0], 45.0),
    ]
}

/// The collection: `touches` page points over the region (a jittered grid
/// visited row by row in a snake), each with its own yaw (a golden-ratio
/// sequence over the range, so that neighbours differ) and, where the arm
/// allows, every other touch leaned by the largest tilt towards a turning
/// direction.
pub fn collection(s: &PlanSettings) -> Vec<Aim> {
    let n = s.touches;
    if n == 0 {
        return Vec::new();
    }
    let (w, h) = (
        (s.region.x[1] - s.region.x[0]).max(0.0),
        (s.region.y[1] - s.region.y[0]).max(0.0),
    );
    let aspect = if h > 0.0 { (w / h).max(0.1) } else { 10.0 };
    let cols = ((n as f64 * aspect).sqrt().round() as usize).clamp(1, n);
    let rows = n.div_ceil(cols);
    const GOLDEN: f64 = 0.618_033_988_749_895;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let (r, c) = (i / cols, i % cols);
        let c = if r % 2 == 1 { cols - 1 - c } else { c };
        // A fixed jitter (a second golden sequence) keeps the points off one
        // grid's lines without a random generator.
        let jx = ((i as f64 * GOLDEN * 1.7).fract() - 0.5) * 0.5;
        let jy = ((i as f64 * GOLDEN * 2.3).fract() - 0.5) * 0.5;
        let fx = (c as f64 + 0.5 + jx) / cols as f64;
        let fy = (r as f64 + 0.5 + jy) / rows as f64;
        let page = [s.region.x[0] + fx * w, s.region.y[0] + fy * h];
        let [lo, hi] = s.phi_range_deg;
        let phi_deg = lo + (hi - lo) * ((i as f64 + 0.5) * GOLDEN).fract();
        let tilted = s.max_tilt_deg > 0.0 && i % 2 == 1;
        out.push(Aim {
            page,
            phi_deg,
            tilt_deg: if tilted { s.max_tilt_deg } else { 0.0 },
            tilt_towards_deg: (i as f64 * 137.5).rem_euclid(360.0),
        });
    }
    out
}

/// How a descent is sized.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DescentSettings {
    /// The tip's height above the predicted glass where the slow descent
    /// starts, at the least, mm.
    pub clearance_mm: f64,
    /// How far below the predicted glass the descent goes at most, at the
    /// least, mm (the pen's spring or the glass takes the rest).
    pub depth_mm: f64,
    /// How many σ of the predicted height the approach and the depth limit
    /// add.
    pub sigmas: f64,
    /// Never more than this above or below the prediction, mm.
    pub max_margin_mm: f64,
}

impl Default for DescentSettings {
    fn default() -> Self {
        Self {
            clearance_mm: 3.0,
            depth_mm: 1.5,
            sigmas: 4.0,
            max_margin_mm: 120.0,
        }
    }
}

/// One descent: where it starts (fast to there) and where it would stop if
/// nothing touched, both along the predicted screen normal above the aim.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Descent {
    /// The hand at the approach height.
    pub approach: DensoPose,
    /// The hand at the depth limit.
    pub limit: DensoPose,
    /// The approach's height above the predicted glass, mm.
    pub approach_height_mm: f64,
    /// The depth limit below it, mm.
    pub depth_mm: f64,
}

/// The descent for `aim` under `estimate`; `widen` multiplies its margins (a
/// retry after a descent that met nothing).
pub fn descent(estimate: &Estimate, aim: &Aim, s: &DescentSettings, widen: f64) -> Descent {
    let rotation = aim.rotation();
    let [x, y] = aim.page;
    let on_glass = estimate.hand_for(x, y, &rotation, 0.0);
    let sigma = estimate.height_sigma_mm(&on_glass);
    let margin = (s.sigmas * sigma * widen).min(s.max_margin_mm);
    let up = s.clearance_mm * widen.max(1.0) + margin;
    let down = s.depth_mm * widen.max(1.0) + margin;
    Descent {
        approach: estimate.hand_for(x, y, &rotation, up),
        limit: estimate.hand_for(x, y, &rotation, -down),
        approach_height_mm: up,
        depth_mm: down,
    }
}

/// The page point the pen tip lands on (to the estimate) if the hand goes
/// straight down from base (x, y) at `rotation`.
pub fn page_under(estimate: &Estimate, x: f64, y: f64, rotation: &Rotation3<f64>) -> [f64; 2] {
    // The tip's position for a hand at (x, y, 0), moved down to the glass
    // along the base's z.
    let hand = DensoPose::from_isometry(&nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(x, y, 0.0),
        nalgebra::UnitQuaternion::from_rotation_matrix(rotation),
    ));
    let tip = hand.to_isometry() * nalgebra::Point3::from(estimate.pen_tip);
    let n = estimate.outward_normal();
    let (px, py, h) = estimate.base_to_page(&tip);
    // Slide along base z until the height is 0: h changes by n·z per mm.
    if n.z.abs() < 1e-6 {
        return [px, py];
    }
    let dz = -h / n.z;
    let (qx, qy, _) = estimate.base_to_page(&(tip + Vector3::z() * dz));
    [qx, qy]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(n: usize, tilt: f64) -> PlanSettings {
        PlanSettings {
            touches: n,
            region: PageBox {
                x: [300.0, 1000.0],
                y: [200.0, 700.0],
            },
            phi_range_deg: DEFAULT_PHI_RANGE_DEG,
            max_tilt_deg: tilt,
        }
    }

    #[test]
    fn the_collection_covers_the_region_with_spread_yaws_and_tilts() {
        let s = settings(30, 8.0);
        let plan = collection(&s);
        assert_eq!(plan.len(), 30);
        for a in &plan {
            assert!((300.0..=1000.0).contains(&a.page[0]), "{a:?}");
            assert!((200.0..=700.0).contains(&a.page[1]), "{a:?}");
            assert!((-90.0..=90.0).contains(&a.phi_deg), "{a:?}");
        }
        // Every quarter of the region gets touches.
        let c = s.region.centre();
        for (right, low) in [(false, false), (true, false), (false, true), (true, true)] {
            let k = plan
                .iter()
                .filter(|a| (a.page[0] > c[0]) == right && (a.page[1] > c[1]) == low)
                .count();
            assert!(k >= 5, "quarter {right} {low}: {k}");
        }
        // Yaws spread: each sixth of the range is used.
        for b in 0..6 {
            let lo = -90.0 + 30.0 * f64::from(b);
            assert!(
                plan.iter()
                    .any(|a| a.phi_deg >= lo && a.phi_deg < lo + 30.0)
            );
        }
        // Half of them lean by the tilt, towards many directions.
        let tilted: Vec<&Aim> = plan.iter().filter(|a| a.tilt_deg > 0.0).collect();
        assert_eq!(tilted.len(), 15);
        // A four-axis arm: no tilt at all.
        assert!(
            collection(&settings(30, 0.0))
                .iter()
                .all(|a| a.tilt_deg == 0.0)
        );
        assert!(collection(&settings(0, 8.0)).is_empty());
    }

    #[test]
    fn a_leaned_aim_leans_by_its_tilt() {
        let a = Aim {
            page: [0.0, 0.0],
            phi_deg: 30.0,
            tilt_deg: 8.0,
            tilt_towards_deg: 60.0,
        };
        let z = a.rotation() * Vector3::z();
        let lean = z.angle(&-Vector3::z()).to_degrees();
        assert!((lean - 8.0).abs() < 1e-9, "{lean}");
        // The flange's z (towards the pen tip) leans the pen's tip away from
        // the lean direction: the hand is over there.
        let dir = z.y.atan2(z.x).to_degrees().rem_euclid(360.0);
        assert!((dir - 240.0).abs() < 1e-6, "{dir}");
        let straight = Aim { tilt_deg: 0.0, ..a };
        let d = DensoPose::downward(0.0, 0.0, 0.0, 30.0);
        assert!((straight.rotation().angle_to(&d.rotation())).abs() < 1e-12);
    }

    #[test]
    fn bootstrap_yaws_are_far_apart() {
        let m = bootstrap_moves(30.0);
        for i in 0..4 {
            for j in 0..i {
                assert!((m[i].1 - m[j].1).abs() >= 45.0);
            }
        }
    }
}
