//! Δ = contact − landmark, in CSS px and in mm on the panel. Pure arithmetic: the
//! one place that turns a pen contact into the paper's measurement.

use protocol::layout::{Landmark, Screen};
use protocol::tablet::Delta;

/// The offset of a contact at (`x`, `y`) CSS px from `landmark`, converted to mm
/// with `screen` (mm = px · s · 25.4 / PPI).
pub fn delta(x: f64, y: f64, landmark: &Landmark, screen: &Screen) -> Delta {
    let k = screen.mm_per_css_px();
    let dx = x - landmark.x;
    let dy = y - landmark.y;
    Delta {
        landmark_id: landmark.id,
        dx,
        dy,
        dx_mm: dx * k,
        dy_mm: dy * k,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_contact_on_the_landmark_has_no_offset() {
        let l = Landmark {
            id: 4,
            x: 720.0,
            y: 350.0,
        };
        let d = delta(720.0, 350.0, &l, &Screen::SURFACE_PRO_7);
        assert_eq!(
            (d.landmark_id, d.dx, d.dy, d.dx_mm, d.dy_mm),
            (4, 0.0, 0.0, 0.0, 0.0)
        );
    }

    #[test]
    fn offsets_are_contact_minus_landmark_and_scale_with_the_screen() {
        let l = Landmark {
            id: 0,
            x: 400.0,
            y: 150.0,
        };
        let d = delta(403.5, 148.0, &l, &Screen::SURFACE_PRO_7);
        assert_eq!((d.dx, d.dy), (3.5, -2.0));
        // 267 ppi at ratio 2: 0.190262 mm per CSS px (the paper's k).
        assert!((d.dx_mm - 3.5 * 0.190_262_172).abs() < 1e-6, "{d:?}");
        assert!((d.dy_mm + 2.0 * 0.190_262_172).abs() < 1e-6, "{d:?}");
        // A 96 ppi screen at ratio 1: one CSS px is 25.4/96 mm.
        let d = delta(
            401.0,
            150.0,
            &l,
            &Screen {
                ppi: 96.0,
                device_pixel_ratio: 1.0,
            },
        );
        assert!((d.dx_mm - 25.4 / 96.0).abs() < 1e-12);
    }
}
