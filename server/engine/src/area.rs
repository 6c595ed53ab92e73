//! The calibrated area: the convex hull of the landmarks' base-frame x, y, and
//! how far a point lies outside it. Targets outside it are extrapolations of a
//! model fitted only on the landmarks, so the run-time mapping refuses them
//! unless the caller allows extrapolation. Pure 2-D geometry.

use serde::{Deserialize, Serialize};

/// A convex polygon in the base frame's x, y (mm), counter-clockwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Area {
    /// The hull's corners, counter-clockwise, without repeating the first.
    pub hull: Vec<[f64; 2]>,
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (qx, qy) = (a[0] + t * dx - p[0], a[1] + t * dy - p[1]);
    (qx * qx + qy * qy).sqrt()
}

impl Area {
    /// The convex hull of `points` (Andrew's monotone chain). Collinear and
    /// duplicate points are dropped; fewer than three distinct points give a
    /// degenerate hull (a segment or a point) that only contains itself.
    pub fn hull_of(points: &[[f64; 2]]) -> Self {
        let mut pts: Vec<[f64; 2]> = points
            .iter()
            .copied()
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .collect();
        pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        pts.dedup();
        if pts.len() < 3 {
            return Area { hull: pts };
        }
        let mut lower: Vec<[f64; 2]> = Vec::new();
        for &p in &pts {
            while lower.len() >= 2
                && cross(lower[lower.len() - 2], lower[lower.len() - 1], p) <= 0.0
            {
                lower.pop();
            }
            lower.push(p);
        }
        let mut upper: Vec<[f64; 2]> = Vec::new();
        for &p in pts.iter().rev() {
            while upper.len() >= 2
                && cross(upper[upper.len() - 2], upper[upper.len() - 1], p) <= 0.0
            {
                upper.pop();
            }
            upper.push(p);
        }
        lower.pop();
        upper.pop();
        lower.extend(upper);
        Area { hull: lower }
    }

    /// How far `p` lies outside the area, mm (0 inside or on the boundary).
    /// An empty area is infinitely far from everything.
    pub fn outside_by(&self, p: [f64; 2]) -> f64 {
        outside_hull(&self.hull, p)
    }
}

/// [`Area::outside_by`] for a hull kept as its corners `h` (an
/// [`Area::hull`]), without building the area.
pub fn outside_hull(h: &[[f64; 2]], p: [f64; 2]) -> f64 {
    match h.len() {
        0 => f64::INFINITY,
        1 => segment_distance(p, h[0], h[0]),
        2 => segment_distance(p, h[0], h[1]),
        n => {
            let inside = (0..n).all(|i| cross(h[i], h[(i + 1) % n], p) >= 0.0);
            if inside {
                0.0
            } else {
                (0..n)
                    .map(|i| segment_distance(p, h[i], h[(i + 1) % n]))
                    .fold(f64::INFINITY, f64::min)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_a_grid_is_its_corners_and_distances_are_euclidean() {
        let mut grid = Vec::new();
        for i in 0..3 {
            for j in 0..3 {
                grid.push([10.0 * i as f64, 5.0 * j as f64]);
            }
        }
        let a = Area::hull_of(&grid);
        assert_eq!(
            a.hull,
            vec![[0.0, 0.0], [20.0, 0.0], [20.0, 10.0], [0.0, 10.0]]
        );
        assert_eq!(a.outside_by([10.0, 5.0]), 0.0);
        assert_eq!(a.outside_by([20.0, 10.0]), 0.0);
        assert!((a.outside_by([23.0, 14.0]) - 5.0).abs() < 1e-12);
        assert!((a.outside_by([-2.0, 5.0]) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn degenerate_hulls_still_measure_distance() {
        let a = Area::hull_of(&[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]);
        assert_eq!(a.hull.len(), 2);
        assert!((a.outside_by([1.0, 3.0]) - 3.0).abs() < 1e-12);
        assert_eq!(Area::hull_of(&[]).outside_by([0.0, 0.0]), f64::INFINITY);
    }
}
