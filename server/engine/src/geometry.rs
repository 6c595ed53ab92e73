//! Geometry shared by the calibration model, the simulators and the drivers:
//! rotations in degrees, DENSO poses (X, Y, Z, RX, RY, RZ) ↔ rigid transforms,
//! the pinhole camera, and the axis-aligned workspace box autonomous moves stay
//! in. Pure functions of their inputs.
//!
//! Units: millimetres and degrees everywhere (the robot's and the paper's units),
//! image coordinates in px. Rotations follow the paper's conventions (Sato 2023):
//! `Rx(a) = [[1,0,0],[0,c,−s],[0,s,c]]` and likewise for Ry, Rz, and a DENSO pose's
//! orientation is R = Rz(RZ)·Ry(RY)·Rx(RX).

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Rotation about x by `deg` degrees.
pub fn rot_x(deg: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), deg.to_radians())
}

/// Rotation about y by `deg` degrees.
pub fn rot_y(deg: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::y_axis(), deg.to_radians())
}

/// Rotation about z by `deg` degrees.
pub fn rot_z(deg: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), deg.to_radians())
}

/// The plane affine map m·p + t (rows of `m`; each component summed left to
/// right, m₀·p₀ + m₁·p₁ + t, the order every caller's bits depend on).
#[inline(always)]
pub fn affine_2d(m: &[[f64; 2]; 2], t: &[f64; 2], p: [f64; 2]) -> [f64; 2] {
    [
        m[0][0] * p[0] + m[0][1] * p[1] + t[0],
        m[1][0] * p[0] + m[1][1] * p[1] + t[1],
    ]
}

/// A rigid transform from a rotation and a translation (mm).
pub fn transform(rotation: Rotation3<f64>, translation: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(translation),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// A robot hand (flange) pose as the DENSO controller reports and accepts it:
/// position in mm, orientation as RX, RY, RZ in degrees with R = Rz·Ry·Rx.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DensoPose {
    /// X in mm (base frame).
    pub x: f64,
    /// Y in mm (base frame).
    pub y: f64,
    /// Z in mm (base frame).
    pub z: f64,
    /// Rotation about x, degrees (applied first).
    pub rx: f64,
    /// Rotation about y, degrees.
    pub ry: f64,
    /// Rotation about z, degrees (applied last).
    pub rz: f64,
}

impl DensoPose {
    /// A pose from its six numbers in DENSO order (X, Y, Z, RX, RY, RZ).
    pub const fn new(x: f64, y: f64, z: f64, rx: f64, ry: f64, rz: f64) -> Self {
        Self {
            x,
            y,
            z,
            rx,
            ry,
            rz,
        }
    }

    /// The six numbers in DENSO order (X, Y, Z, RX, RY, RZ).
    pub fn to_array(&self) -> [f64; 6] {
        [self.x, self.y, self.z, self.rx, self.ry, self.rz]
    }

    /// A pose from its six numbers in DENSO order.
    pub fn from_array(v: [f64; 6]) -> Self {
        Self::new(v[0], v[1], v[2], v[3], v[4], v[5])
    }

    /// A pose looking straight down as in the paper: (RX, RY, RZ) = (180, 0, 180 − φ),
    /// which equals Ry(−180)·Rz(φ); φ is the paper's hand yaw of Eq. 7.
    pub fn downward(x: f64, y: f64, z: f64, phi_deg: f64) -> Self {
        Self::new(x, y, z, 180.0, 0.0, 180.0 - phi_deg)
    }

    /// The orientation R = Rz(RZ)·Ry(RY)·Rx(RX).
    pub fn rotation(&self) -> Rotation3<f64> {
        rot_z(self.rz) * rot_y(self.ry) * rot_x(self.rx)
    }

    /// The position in mm.
    pub fn position(&self) -> Vector3<f64> {
        Vector3::new(self.x, self.y, self.z)
    }

    /// The base→hand transform this pose describes.
    pub fn to_isometry(&self) -> Isometry3<f64> {
        transform(self.rotation(), self.position())
    }

    /// The DENSO pose of a base→hand transform. Angles come out in (−180, 180];
    /// at RY = ±90 (gimbal lock) RX is set to 0 and RZ carries the whole yaw.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let r = iso.rotation.to_rotation_matrix();
        let m = r.matrix();
        // R = Rz(c)·Ry(b)·Rx(a): m[2,0] = −sin b, m[2,1] = cos b sin a, m[2,2] = cos b cos a,
        // m[1,0] = sin c cos b, m[0,0] = cos c cos b.
        let sb = (-m[(2, 0)]).clamp(-1.0, 1.0);
        let (a, b, c) = if sb.abs() > 1.0 - 1e-12 {
            let b = sb.asin();
            let c = (-m[(0, 1)]).atan2(m[(1, 1)]);
            (0.0, b, c)
        } else {
            (
                m[(2, 1)].atan2(m[(2, 2)]),
                sb.asin(),
                m[(1, 0)].atan2(m[(0, 0)]),
            )
        };
        let t = iso.translation.vector;
        Self::new(
            t.x,
            t.y,
            t.z,
            a.to_degrees(),
            b.to_degrees(),
            c.to_degrees(),
        )
    }
}

/// Pinhole intrinsics of a camera without distortion (the SR300 colour stream
/// with depth aligned to it), in px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Image width in px.
    pub width: u32,
    /// Image height in px.
    pub height: u32,
    /// Focal length along x, px.
    pub fx: f64,
    /// Focal length along y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
}

impl Intrinsics {
    /// The paper's SR300 colour stream at 640×480 (Table 3).
    pub const PAPER_SR300: Intrinsics = Intrinsics {
        width: 640,
        height: 480,
        fx: 617.7,
        fy: 617.7,
        cx: 316.5,
        cy: 242.3,
    };

    /// The camera-frame point seen at pixel (u, v) with depth `z` mm along the
    /// optical axis (the paper's Eq. 3: t_i = (z(u−cx)/fx, z(v−cy)/fy, z)).
    pub fn deproject(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        Point3::new(z * (u - self.cx) / self.fx, z * (v - self.cy) / self.fy, z)
    }

    /// The pixel (u, v) and depth of a camera-frame point, or `None` when the point
    /// is not in front of the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64, f64)> {
        if p.z <= 0.0 {
            return None;
        }
        Some((
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
            p.z,
        ))
    }

    /// True when (u, v) lies on the sensor (pixel centres at integer coordinates,
    /// so the sensor spans −0.5 … width − 0.5).
    pub fn contains(&self, u: f64, v: f64) -> bool {
        u >= -0.5 && v >= -0.5 && u < self.width as f64 - 0.5 && v < self.height as f64 - 0.5
    }
}

impl Default for Intrinsics {
    fn default() -> Self {
        Self::PAPER_SR300
    }
}

/// An axis-aligned box in the robot base frame, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    /// Smallest X, Y, Z.
    pub min: [f64; 3],
    /// Largest X, Y, Z.
    pub max: [f64; 3],
}

impl Workspace {
    /// True if (x, y, z) lies inside (bounds included).
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn rotations_follow_the_spec_matrices() {
        let r = rot_x(90.0);
        let y = r * Vector3::y();
        assert!(close(y.z, 1.0, 1e-12), "Rx(90)·ŷ = ẑ, got {y}");
        let r = rot_y(90.0);
        let z = r * Vector3::z();
        assert!(close(z.x, 1.0, 1e-12), "Ry(90)·ẑ = x̂, got {z}");
        let r = rot_z(90.0);
        let x = r * Vector3::x();
        assert!(close(x.y, 1.0, 1e-12), "Rz(90)·x̂ = ŷ, got {x}");
    }

    #[test]
    fn downward_pose_is_ry_minus_180_times_rz_phi() {
        for phi in [-90.0, -22.5, 0.0, 45.0, 90.0] {
            let a = DensoPose::downward(0.0, 0.0, 0.0, phi).rotation();
            let b = rot_y(-180.0) * rot_z(phi);
            assert!((a.matrix() - b.matrix()).norm() < 1e-12, "phi {phi}");
        }
    }

    #[test]
    fn denso_pose_round_trips_through_isometry() {
        let poses = [
            DensoPose::new(320.0, -70.0, 290.0, 180.0, 0.0, 180.0),
            DensoPose::new(1.0, 2.0, 3.0, 10.0, -20.0, 30.0),
            DensoPose::new(-5.0, 0.0, 7.5, -170.0, 45.0, -100.0),
        ];
        for p in poses {
            let q = DensoPose::from_isometry(&p.to_isometry());
            let back = q.to_isometry();
            let d = (back.to_homogeneous() - p.to_isometry().to_homogeneous()).norm();
            assert!(d < 1e-9, "{p:?} -> {q:?}");
        }
        // Away from the ±180 wrap the angles themselves come back.
        let p = DensoPose::new(1.0, 2.0, 3.0, 10.0, -20.0, 30.0);
        let q = DensoPose::from_isometry(&p.to_isometry());
        for (a, b) in p.to_array().iter().zip(q.to_array()) {
            assert!(close(*a, b, 1e-9), "{p:?} vs {q:?}");
        }
    }

    #[test]
    fn gimbal_lock_still_round_trips() {
        let p = DensoPose::new(0.0, 0.0, 0.0, 30.0, 90.0, 10.0);
        let q = DensoPose::from_isometry(&p.to_isometry());
        let d = (q.to_isometry().to_homogeneous() - p.to_isometry().to_homogeneous()).norm();
        assert!(d < 1e-6, "{q:?}");
    }

    #[test]
    fn deprojection_inverts_projection() {
        let k = Intrinsics::PAPER_SR300;
        let p = k.deproject(119.0, 105.0, 168.2);
        let (u, v, z) = k.project(&p).unwrap();
        assert!(close(u, 119.0, 1e-9) && close(v, 105.0, 1e-9) && close(z, 168.2, 1e-12));
        assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
        assert!(k.contains(0.0, 0.0) && !k.contains(640.0, 10.0));
    }
}
