//! Tests of the engine's contact estimator ([`super::estimate`]) on simulated
//! cells: the cells live in the server's `sim`, so the tests live here.

use nalgebra::{Isometry3, Rotation3, UnitQuaternion, Vector3};

use super::estimate::*;
use crate::geometry::DensoPose;
use crate::sim::cell::Cell;

fn prior_for(cell: &Cell, pen_error_mm: f64) -> Prior {
    // A screen guessed level at the right height, turned 20° off.
    let truth = cell.base_to_tablet.to_isometry();
    let level = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.35)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    Prior {
        pen_tip: [0.0, 0.0, cell.pen_tip[2] + pen_error_mm],
        pen_sigma_mm: 20.0,
        screen: Isometry3::from_parts(truth.translation, level),
        screen_height_sigma_mm: 30.0,
        screen_tilt_sigma_rad: 0.1,
        mm_per_css_px: cell.screen.mm_per_css_px(),
        contact_sigma_mm: 0.2,
    }
}

fn touch(cell: &Cell, x: f64, y: f64, rotation: [f64; 3]) -> ContactSample {
    ContactSample {
        hand: cell.hand_pose_touching_oriented(x, y, rotation, 0.0),
        contact: [x, y],
    }
}

#[test]
fn four_touches_at_far_apart_yaws_find_the_pen_and_the_screen() {
    for cell in [Cell::paper(), Cell::alternative()] {
        let prior = prior_for(&cell, 20.0);
        let down = |phi: f64| {
            let o = DensoPose::downward(0.0, 0.0, 0.0, phi);
            [o.rx, o.ry, o.rz]
        };
        let samples = [
            touch(&cell, 600.0, 450.0, down(0.0)),
            touch(&cell, 750.0, 450.0, down(90.0)),
            touch(&cell, 600.0, 600.0, down(-90.0)),
            touch(&cell, 500.0, 350.0, down(45.0)),
        ];
        let e = fit(&prior, &samples);
        // Exact contacts: the priors cost a few µm of misfit at most.
        assert!(e.rms_mm < 0.03, "{e:?}");
        // In the plane: the pen's offset and the screen's orientation.
        assert!((e.pen_tip.x - cell.pen_tip[0]).abs() < 0.05, "{e:?}");
        assert!((e.pen_tip.y - cell.pen_tip[1]).abs() < 0.05, "{e:?}");
        let truth = cell.base_to_tablet.to_isometry();
        assert!(e.screen.rotation.angle_to(&truth.rotation) < 1e-3);
        // Straight down, the pen length and the screen's height are one
        // quantity: whatever the split, a straight-down pose lands right.
        let hand = e.hand_for(900.0, 200.0, &down_rotation(30.0), 0.0);
        let tip = cell.base_to_page(&cell.pen_tip_in_base(&hand));
        assert!(
            (tip.x - 900.0).abs() < 0.3 && (tip.y - 200.0).abs() < 0.3,
            "{tip:?}"
        );
        // (Far from the four touches: their small spread extrapolated.)
        assert!(tip.height.abs() < 0.15, "{tip:?}");
        // And it says how sure it is of that height (far from the four
        // touches, well under a millimetre).
        let s = e.height_sigma_mm(&hand);
        assert!(s > tip.height.abs() / 4.0 && s < 1.0, "{s}");
    }
}

fn down_rotation(phi: f64) -> Rotation3<f64> {
    DensoPose::downward(0.0, 0.0, 0.0, phi).rotation()
}

#[test]
fn tilted_touches_pin_the_pen_length() {
    let cell = Cell::paper();
    let prior = prior_for(&cell, -20.0);
    let samples: Vec<ContactSample> = [
        (600.0, 450.0, [180.0, 0.0, 180.0]),
        (750.0, 450.0, [180.0, 0.0, 90.0]),
        (600.0, 600.0, [180.0, 0.0, 270.0]),
        (500.0, 350.0, [172.0, 0.0, 180.0]),
        (800.0, 300.0, [180.0, 8.0, 120.0]),
        (450.0, 500.0, [186.0, -5.0, 200.0]),
    ]
    .iter()
    .map(|&(x, y, o)| touch(&cell, x, y, o))
    .collect();
    let e = fit(&prior, &samples);
    // 20 mm wrong to start with; the leaned touches pin the length.
    for i in 0..3 {
        assert!((e.pen_tip[i] - cell.pen_tip[i]).abs() < 0.1, "{e:?}");
    }
    let truth = cell.base_to_tablet.to_isometry();
    assert!((e.screen.translation.vector - truth.translation.vector).norm() < 0.3);
}

#[test]
fn before_any_touch_the_prior_is_the_estimate_and_its_uncertainty_is_the_pens() {
    let cell = Cell::paper();
    let prior = prior_for(&cell, 0.0);
    let e = prior.estimate();
    assert_eq!(e.touches, 0);
    assert!((e.pen_tip.z - cell.pen_tip[2]).abs() < 1e-6);
    let hand = e.hand_for(600.0, 450.0, &down_rotation(0.0), 0.0);
    let s = e.height_sigma_mm(&hand);
    assert!(s > 15.0, "the pen's 20 mm show: {s}");
    // One touch: the height near it is known but for the screen's
    // unknown tilt over the distance (the pen's offset not known yet).
    let one = fit(&prior, &[touch(&cell, 600.0, 450.0, [180.0, 0.0, 180.0])]);
    assert!(
        one.height_sigma_mm(&hand) < 0.2 * s,
        "{}",
        one.height_sigma_mm(&hand)
    );
}
