//! The ground-truth cell of the simulation: where the camera sits on the hand,
//! where the pen tip is, where the tablet lies, what the camera and the screen
//! are. Pure geometry; the noise models live with the simulators that use it.
//!
//! The default, [`Cell::paper`], is the paper's fitted six-DoF cell (the
//! reproduced optimum of `docs/model.md`), completed with the out-of-plane numbers the
//! paper's planar model cannot see (camera height on the hand, pen length, tablet
//! height), chosen so that the centre landmark is seen at the paper's depth.

use nalgebra::{Isometry3, Point3, Vector3};
use protocol::layout::{Layout, Screen};
use serde::{Deserialize, Serialize};

use crate::geometry::{DensoPose, Intrinsics};

/// The six-DoF model's parameters (the paper's Table 5 names, mm and degrees).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SixDof {
    /// Camera x offset in the hand frame, mm.
    pub xc: f64,
    /// Camera y offset in the hand frame, mm.
    pub yc: f64,
    /// Camera rotation about x (added to 180°), degrees.
    pub ac: f64,
    /// Camera rotation about y (added to 180°), degrees.
    pub bc: f64,
    /// Camera rotation about z, degrees.
    pub gc: f64,
    /// Pen tip x in the hand frame, mm.
    pub xp: f64,
    /// Pen tip y in the hand frame, mm.
    pub yp: f64,
    /// Tablet rotation about x (added to 180°), degrees.
    pub at: f64,
    /// Tablet rotation about y, degrees.
    pub bt: f64,
    /// Tablet rotation about z, degrees.
    pub gt: f64,
    /// Tablet origin (page top-left) x in the base frame, mm.
    pub xt: f64,
    /// Tablet origin (page top-left) y in the base frame, mm.
    pub yt: f64,
}

impl SixDof {
    /// The reproduced six-DoF stage-1 optimum on the paper's data (`docs/model.md`).
    pub const PAPER_OPTIMUM: SixDof = SixDof {
        xc: -2.045,
        yc: 34.092,
        ac: -0.495,
        bc: 0.481,
        gc: 0.73,
        xp: -0.468,
        yp: -22.27,
        at: 1.53,
        bt: -11.943,
        gt: -1.265,
        xt: 193.342,
        yt: 31.627,
    };
}

/// Everything the simulation knows to be true about a cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cell {
    /// The hand pose at which the camera takes the calibration frame.
    pub capture_pose: DensoPose,
    /// The camera in the hand frame (hand→camera), as a DENSO-style pose.
    pub hand_to_camera: DensoPose,
    /// The camera's intrinsics.
    pub intrinsics: Intrinsics,
    /// The pen tip in the hand frame, mm.
    pub pen_tip: [f64; 3],
    /// The tablet page's frame in the base frame (base→tablet): origin at the
    /// page's top-left, x right, y down, z into the screen.
    pub base_to_tablet: DensoPose,
    /// The tablet's screen.
    pub screen: Screen,
    /// The landmarks the page draws.
    pub layout: Layout,
}

/// Where a pen tip is relative to the screen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScreenPoint {
    /// Page x of the tip's foot on the screen plane, CSS px.
    pub x: f64,
    /// Page y of the tip's foot on the screen plane, CSS px.
    pub y: f64,
    /// Height of the tip above the screen, mm (negative: pressed into it).
    pub height: f64,
}

impl Cell {
    /// Camera height below the flange along the hand's z axis in the paper-like
    /// cell, mm (not observable by the planar model).
    pub const PAPER_CAMERA_Z: f64 = 40.0;
    /// Pen tip distance below the flange along the hand's z axis, mm.
    pub const PAPER_PEN_Z: f64 = 150.0;
    /// Depth at which the camera sees the centre landmark (Table 2, m = 4), mm.
    pub const PAPER_CENTRE_DEPTH: f64 = 169.2;

    /// The paper's cell: the six-DoF optimum on the paper's capture pose,
    /// intrinsics, Surface Pro 7 and 3×3 snake layout.
    pub fn paper() -> Self {
        Self::from_six_dof(
            &SixDof::PAPER_OPTIMUM,
            DensoPose::new(320.0, -70.0, 290.0, 180.0, 0.0, 180.0),
            Intrinsics::PAPER_SR300,
            Screen::SURFACE_PRO_7,
            Layout::paper(),
            (
                Self::PAPER_CAMERA_Z,
                Self::PAPER_PEN_Z,
                Self::PAPER_CENTRE_DEPTH,
            ),
        )
    }

    /// A cell whose planar geometry is the six-DoF model `p`. The out-of-plane
    /// numbers are `(camera_z, pen_z, centre_depth)`: camera and pen tip offsets
    /// along the hand's z axis, and the depth at which the capture pose sees the
    /// layout's centre, which fixes the tablet's height.
    pub fn from_six_dof(
        p: &SixDof,
        capture_pose: DensoPose,
        intrinsics: Intrinsics,
        screen: Screen,
        layout: Layout,
        (camera_z, pen_z, centre_depth): (f64, f64, f64),
    ) -> Self {
        let mut cell = Self {
            capture_pose,
            hand_to_camera: DensoPose::new(p.xc, p.yc, camera_z, p.ac + 180.0, p.bc + 180.0, p.gc),
            intrinsics,
            pen_tip: [p.xp, p.yp, pen_z],
            base_to_tablet: DensoPose::new(p.xt, p.yt, 0.0, p.at + 180.0, p.bt, p.gt),
            screen,
            layout,
        };
        // Depth is affine in the tablet height: two evaluations fix it.
        let (cx, cy) = cell.layout_centre();
        let depth_at = |cell: &Cell| cell.camera_point_at_capture(cx, cy).z;
        let d0 = depth_at(&cell);
        cell.base_to_tablet.z = 1.0;
        let d1 = depth_at(&cell);
        cell.base_to_tablet.z = (centre_depth - d0) / (d1 - d0);
        cell
    }

    /// The six-DoF parameters of [`Cell::alternative`].
    pub const ALTERNATIVE_SIX_DOF: SixDof = SixDof {
        xc: 11.5,
        yc: 27.0,
        ac: 0.4,
        bc: -0.7,
        gc: -1.8,
        xp: 9.5,
        yp: -31.0,
        at: -0.9,
        bt: 6.5,
        gt: 24.0,
        xt: 190.0,
        yt: 10.0,
    };

    /// A second cell that differs from the paper's in every respect the
    /// calibration must find: another camera offset and mounting, a longer pen
    /// off to the other side, the tablet turned 24° and tilted the other way, a
    /// 4×4 layout seen from 15 cm. The capture pose is placed over the layout's
    /// centre (the page's centre), so every landmark is in view and the camera
    /// sees nothing but the screen.
    pub fn alternative() -> Self {
        let layout = Layout::even_grid(
            4,
            4,
            (504.0, 864.0),
            (296.0, 616.0),
            protocol::layout::GridOrder::Snake,
        );
        Self::centred(
            &Self::ALTERNATIVE_SIX_DOF,
            DensoPose::new(300.0, -60.0, 300.0, 180.0, 0.0, 180.0),
            Intrinsics::PAPER_SR300,
            Screen::SURFACE_PRO_7,
            layout,
            (35.0, 165.0, 150.0),
        )
    }

    /// A random cell (seeded), the family the 3-D model's and the classical
    /// baseline's studies run on: tablet turned up to ±40° and tilted a few
    /// degrees, camera and pen offsets, heights and screen density varied, a
    /// 3×3, 4×4 or 5×4 layout; the capture pose over the layout's centre.
    pub fn random(seed: u64) -> Self {
        let mut g = crate::numeric::Gaussian::new(seed);
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * g.uniform();
        let p = SixDof {
            xc: u(-15.0, 15.0),
            yc: u(20.0, 50.0),
            ac: u(-3.0, 3.0),
            bc: u(-3.0, 3.0),
            gc: u(-10.0, 10.0),
            xp: u(-15.0, 15.0),
            yp: u(-40.0, -10.0),
            at: u(-4.0, 4.0),
            bt: u(-12.0, 12.0),
            gt: u(-40.0, 40.0),
            xt: 190.0,
            yt: 30.0,
        };
        let (cols, rows) = [(3, 3), (4, 4), (5, 4)][(seed % 3) as usize];
        let layout = Layout::even_grid(
            cols,
            rows,
            (480.0, 880.0),
            (300.0, 620.0),
            protocol::layout::GridOrder::Snake,
        );
        let screen = Screen {
            ppi: u(220.0, 267.0),
            device_pixel_ratio: 2.0,
        };
        let out_of_plane = (u(20.0, 60.0), u(120.0, 180.0), u(150.0, 200.0));
        Self::centred(
            &p,
            DensoPose::new(300.0, -60.0, 300.0, 180.0, 0.0, 180.0),
            Intrinsics::PAPER_SR300,
            screen,
            layout,
            out_of_plane,
        )
    }

    /// Like [`Cell::from_six_dof`], with the capture pose's x, y moved (from
    /// `capture_guess`) until the camera sees the layout's centre at the
    /// principal point.
    pub fn centred(
        p: &SixDof,
        capture_guess: DensoPose,
        intrinsics: Intrinsics,
        screen: Screen,
        layout: Layout,
        out_of_plane: (f64, f64, f64),
    ) -> Self {
        let build = |capture: DensoPose| {
            Self::from_six_dof(p, capture, intrinsics, screen, layout.clone(), out_of_plane)
        };
        let mut cell = build(capture_guess);
        for _ in 0..6 {
            let (cx, cy) = cell.layout_centre();
            let image = |c: &Cell| c.image_of_page_point(cx, cy).map(|(u, v, _)| (u, v));
            let Some((u, v)) = image(&cell) else { break };
            // Numerical Jacobian of the centre's image over the hand's x, y.
            let mut jac = [[0.0; 2]; 2];
            for (col, (dx, dy)) in [(1.0, 0.0), (0.0, 1.0)].into_iter().enumerate() {
                let mut moved = cell.clone();
                moved.capture_pose.x += dx;
                moved.capture_pose.y += dy;
                let Some((mu, mv)) = image(&moved) else { break };
                jac[0][col] = mu - u;
                jac[1][col] = mv - v;
            }
            let det = jac[0][0] * jac[1][1] - jac[0][1] * jac[1][0];
            if det.abs() < 1e-12 {
                break;
            }
            let (eu, ev) = (intrinsics.cx - u, intrinsics.cy - v);
            let mut capture = cell.capture_pose;
            capture.x += (jac[1][1] * eu - jac[0][1] * ev) / det;
            capture.y += (-jac[1][0] * eu + jac[0][0] * ev) / det;
            cell = build(capture);
        }
        cell
    }

    /// Mean landmark position of the layout, CSS px.
    pub fn layout_centre(&self) -> (f64, f64) {
        let n = self.layout.len().max(1) as f64;
        let sx: f64 = self.layout.landmarks.iter().map(|l| l.x).sum();
        let sy: f64 = self.layout.landmarks.iter().map(|l| l.y).sum();
        (sx / n, sy / n)
    }

    /// The pen tip in the hand frame.
    pub fn pen_tip(&self) -> Vector3<f64> {
        Vector3::from(self.pen_tip)
    }

    /// A page point (CSS px) in the base frame, mm.
    pub fn page_to_base(&self, x_css: f64, y_css: f64) -> Point3<f64> {
        let k = self.screen.mm_per_css_px();
        self.base_to_tablet.to_isometry() * Point3::new(k * x_css, k * y_css, 0.0)
    }

    /// A base-frame point relative to the screen: its foot on the page (CSS px)
    /// and its height above the screen surface (mm).
    pub fn base_to_page(&self, p: &Point3<f64>) -> ScreenPoint {
        let k = self.screen.mm_per_css_px();
        let q = self.base_to_tablet.to_isometry().inverse() * p;
        // The tablet's z points into the screen, so "above" is −z.
        ScreenPoint {
            x: q.x / k,
            y: q.y / k,
            height: -q.z,
        }
    }

    /// The base→camera transform when the hand is at `hand`.
    pub fn base_to_camera(&self, hand: &DensoPose) -> Isometry3<f64> {
        hand.to_isometry() * self.hand_to_camera.to_isometry()
    }

    /// A page point (CSS px) in the camera frame at the capture pose, mm.
    pub fn camera_point_at_capture(&self, x_css: f64, y_css: f64) -> Point3<f64> {
        self.base_to_camera(&self.capture_pose).inverse() * self.page_to_base(x_css, y_css)
    }

    /// Where the camera at the capture pose sees a page point: (u, v) in px and
    /// the depth in mm, or `None` when it is behind the camera.
    pub fn image_of_page_point(&self, x_css: f64, y_css: f64) -> Option<(f64, f64, f64)> {
        self.image_of_page_point_from(&self.capture_pose, x_css, y_css)
    }

    /// Where the camera sees a page point with the hand at `hand`: (u, v) in
    /// px and the depth in mm, or `None` when it is behind the camera.
    pub fn image_of_page_point_from(
        &self,
        hand: &DensoPose,
        x_css: f64,
        y_css: f64,
    ) -> Option<(f64, f64, f64)> {
        let p = self.base_to_camera(hand).inverse() * self.page_to_base(x_css, y_css);
        self.intrinsics.project(&p)
    }

    /// The pen tip in the base frame with the hand at `hand`, mm.
    pub fn pen_tip_in_base(&self, hand: &DensoPose) -> Point3<f64> {
        hand.to_isometry() * Point3::from(self.pen_tip())
    }

    /// The hand pose, looking down at yaw `phi_deg` (the paper's φ), that puts the
    /// pen tip on the page point (x, y) CSS px, `height` mm above the screen.
    pub fn hand_pose_touching(
        &self,
        x_css: f64,
        y_css: f64,
        phi_deg: f64,
        height: f64,
    ) -> DensoPose {
        let o = DensoPose::downward(0.0, 0.0, 0.0, phi_deg);
        self.hand_pose_touching_oriented(x_css, y_css, [o.rx, o.ry, o.rz], height)
    }

    /// The hand pose with DENSO orientation `[rx, ry, rz]` (degrees) that puts
    /// the pen tip on the page point (x, y) CSS px, `height` mm above the
    /// screen (negative: pressed into it).
    pub fn hand_pose_touching_oriented(
        &self,
        x_css: f64,
        y_css: f64,
        [rx, ry, rz]: [f64; 3],
        height: f64,
    ) -> DensoPose {
        let target = self.page_to_base(x_css, y_css);
        // "Above" the screen is along the screen's outward normal, −z of the tablet.
        let normal = self.base_to_tablet.rotation() * -Vector3::z();
        let tip = target + normal * height;
        let orientation = DensoPose::new(0.0, 0.0, 0.0, rx, ry, rz);
        let hand = tip - orientation.rotation() * self.pen_tip();
        DensoPose::new(hand.x, hand.y, hand.z, rx, ry, rz)
    }
}

impl Default for Cell {
    fn default() -> Self {
        Self::paper()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Table 2 of the paper: (u, v, z, x_r, y_r, Δx, Δy) for m = 0..8.
    const TABLE2: [[f64; 7]; 9] = [
        [119.0, 105.0, 168.2, 289.0, 1.0, -3.0, 1.0],
        [339.0, 108.0, 168.6, 347.0, 8.0, -2.0, 3.0],
        [558.0, 109.0, 167.7, 403.0, 14.0, -1.0, 5.0],
        [556.0, 246.0, 167.5, 395.0, -20.0, -1.0, 4.0],
        [338.0, 244.0, 169.2, 327.0, -17.0, -3.0, -1.0],
        [119.0, 242.0, 168.7, 257.0, -16.0, 3.0, 3.0],
        [118.0, 379.0, 168.6, 249.0, -59.0, 2.0, 0.0],
        [337.0, 379.0, 170.2, 305.0, -67.0, -1.0, 3.0],
        [554.0, 381.0, 168.9, 363.0, -77.0, 1.0, 2.0],
    ];

    #[test]
    fn centre_landmark_is_seen_at_the_paper_depth_and_place() {
        let cell = Cell::paper();
        let (u, v, z) = cell.image_of_page_point(720.0, 350.0).unwrap();
        assert!((z - Cell::PAPER_CENTRE_DEPTH).abs() < 1e-9, "depth {z}");
        let [pu, pv, ..] = TABLE2[4];
        assert!((u - pu).abs() < 3.0 && (v - pv).abs() < 3.0, "({u}, {v})");
    }

    #[test]
    fn every_landmark_is_in_view() {
        let cell = Cell::paper();
        for l in &cell.layout.landmarks {
            let (u, v, z) = cell.image_of_page_point(l.x, l.y).unwrap();
            assert!(
                cell.intrinsics.contains(u, v),
                "landmark {} at ({u}, {v})",
                l.id
            );
            assert!(
                (140.0..200.0).contains(&z),
                "landmark {} at depth {z}",
                l.id
            );
        }
    }

    #[test]
    fn touch_poses_reproduce_the_papers_hand_positions() {
        // The paper's operator touched landmark m + Δ with the hand at (x_r, y_r) and
        // yaw φ = 90 − 22.5 m; the fitted cell puts the hand within the fit's
        // residual (f2 ≈ 1 mm mean) of those positions.
        let cell = Cell::paper();
        let mut total = 0.0;
        for (m, row) in TABLE2.iter().enumerate() {
            let l = cell.layout.landmarks[m];
            let phi = 90.0 - 22.5 * m as f64;
            let hand = cell.hand_pose_touching(l.x + row[5], l.y + row[6], phi, 0.0);
            let err = ((hand.x - row[3]).powi(2) + (hand.y - row[4]).powi(2)).sqrt();
            assert!(
                err < 3.0,
                "landmark {m}: hand ({}, {}) vs ({}, {})",
                hand.x,
                hand.y,
                row[3],
                row[4]
            );
            total += err;
        }
        assert!(total / 9.0 < 1.6, "mean {}", total / 9.0);
    }

    #[test]
    fn a_touching_pen_tip_is_on_the_screen_at_the_target() {
        let cell = Cell::paper();
        for (x, y, phi, h) in [
            (400.0, 150.0, 90.0, 0.0),
            (1040.0, 550.0, -90.0, 5.0),
            (700.0, 300.0, 12.0, -0.3),
        ] {
            let hand = cell.hand_pose_touching(x, y, phi, h);
            let s = cell.base_to_page(&cell.pen_tip_in_base(&hand));
            assert!((s.x - x).abs() < 1e-9 && (s.y - y).abs() < 1e-9, "{s:?}");
            assert!((s.height - h).abs() < 1e-9, "{s:?}");
        }
    }

    #[test]
    fn the_alternative_cell_sees_every_landmark_and_differs_from_the_paper() {
        let cell = Cell::alternative();
        assert_eq!(cell.layout.len(), 16);
        let (cx, cy) = cell.layout_centre();
        let (u, v, z) = cell.image_of_page_point(cx, cy).unwrap();
        assert!((u - cell.intrinsics.cx).abs() < 0.01 && (v - cell.intrinsics.cy).abs() < 0.01);
        assert!((z - 150.0).abs() < 0.5, "depth {z}");
        // The whole image is screen (a Surface Pro 7 page: 1368 × 912 CSS px).
        let h = crate::sim::camera::page_to_image(&cell)
            .try_inverse()
            .unwrap();
        for (u, v) in [(0.0, 0.0), (639.0, 0.0), (0.0, 479.0), (639.0, 479.0)] {
            let q = h * nalgebra::Vector3::new(u, v, 1.0);
            let (x, y) = (q.x / q.z, q.y / q.z);
            assert!(
                (0.0..1368.0).contains(&x) && (0.0..912.0).contains(&y),
                "image corner ({u}, {v}) sees page ({x}, {y})"
            );
        }
        for l in &cell.layout.landmarks {
            let (u, v, _) = cell.image_of_page_point(l.x, l.y).unwrap();
            assert!(
                u > 20.0 && v > 20.0 && u < 620.0 && v < 460.0,
                "landmark {} at ({u}, {v})",
                l.id
            );
        }
        assert_ne!(cell.pen_tip, Cell::paper().pen_tip);
    }

    #[test]
    fn page_and_base_are_inverse() {
        let cell = Cell::paper();
        let p = cell.page_to_base(123.0, 456.0);
        let s = cell.base_to_page(&p);
        assert!((s.x - 123.0).abs() < 1e-9 && (s.y - 456.0).abs() < 1e-9 && s.height.abs() < 1e-9);
    }
}
