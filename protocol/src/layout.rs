//! Landmark layouts and tablet screens: the tablet-side geometry every other part
//! of tabletcal agrees on.
//!
//! A landmark is a single (CSS) pixel drawn by the tablet page at a position in
//! CSS ("logical") px, origin top-left of the page, x right, y down. Its `id` is
//! the index the operator records it under; ids need not follow the drawing order.
//! This module owns no drawing and no I/O.

use serde::{Deserialize, Serialize};

/// One landmark: an id and where the page draws it, in CSS px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Landmark {
    /// The landmark's id (0-based index in the paper's recording order).
    pub id: u32,
    /// Horizontal position on the page, CSS px from the left edge.
    pub x: f64,
    /// Vertical position on the page, CSS px from the top edge.
    pub y: f64,
}

/// The order in which a rectangular grid's landmarks receive their ids.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GridOrder {
    /// Row by row, every row left to right.
    RowMajor,
    /// Row by row, alternating direction: the first row left to right, the
    /// second right to left, … (the paper's order, which keeps the jog short).
    Snake,
}

/// A set of landmarks with distinct ids.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layout {
    /// The landmarks, in id order when built by this module's constructors.
    pub landmarks: Vec<Landmark>,
}

impl Layout {
    /// The paper's 3×3 grid: x ∈ {400, 720, 1040}, y ∈ {150, 350, 550} CSS px in
    /// snake order (ids 0–2 top row left→right, 3–5 middle row right→left, 6–8
    /// bottom row left→right).
    pub fn paper() -> Self {
        Self::grid(
            &[400.0, 720.0, 1040.0],
            &[150.0, 350.0, 550.0],
            GridOrder::Snake,
        )
    }

    /// A rectangular grid with the given column positions `xs` and row positions
    /// `ys` (CSS px), ids assigned row by row in `order`.
    pub fn grid(xs: &[f64], ys: &[f64], order: GridOrder) -> Self {
        let mut landmarks = Vec::with_capacity(xs.len() * ys.len());
        for (row, &y) in ys.iter().enumerate() {
            let reversed = order == GridOrder::Snake && row % 2 == 1;
            let columns: Box<dyn Iterator<Item = &f64>> = if reversed {
                Box::new(xs.iter().rev())
            } else {
                Box::new(xs.iter())
            };
            for &x in columns {
                let id = u32::try_from(landmarks.len()).expect("fewer than 2^32 landmarks");
                landmarks.push(Landmark { id, x, y });
            }
        }
        Self { landmarks }
    }

    /// An evenly spaced `columns × rows` grid spanning `x0..=x1` and `y0..=y1`.
    /// A single column (row) sits at `x0` (`y0`).
    pub fn even_grid(
        columns: usize,
        rows: usize,
        (x0, x1): (f64, f64),
        (y0, y1): (f64, f64),
        order: GridOrder,
    ) -> Self {
        let spread = |n: usize, a: f64, b: f64| -> Vec<f64> {
            if n <= 1 {
                return vec![a; n];
            }
            (0..n)
                .map(|i| a + (b - a) * i as f64 / (n - 1) as f64)
                .collect()
        };
        Self::grid(&spread(columns, x0, x1), &spread(rows, y0, y1), order)
    }

    /// The landmark with this id, if any.
    pub fn get(&self, id: u32) -> Option<&Landmark> {
        self.landmarks.iter().find(|l| l.id == id)
    }

    /// Number of landmarks.
    pub fn len(&self) -> usize {
        self.landmarks.len()
    }

    /// True when the layout has no landmarks.
    pub fn is_empty(&self) -> bool {
        self.landmarks.is_empty()
    }

    /// The first id that appears twice, if any.
    pub fn duplicate_id(&self) -> Option<u32> {
        let mut ids: Vec<u32> = self.landmarks.iter().map(|l| l.id).collect();
        ids.sort_unstable();
        ids.windows(2).find(|w| w[0] == w[1]).map(|w| w[0])
    }
}

impl Default for Layout {
    fn default() -> Self {
        Self::paper()
    }
}

/// A tablet screen's pixel geometry: how CSS px map to millimetres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Screen {
    /// Physical (device) pixels per inch of the panel.
    pub ppi: f64,
    /// Device pixels per CSS px (the browser's `devicePixelRatio`, Windows'
    /// display scaling: 2.0 at 200 %).
    pub device_pixel_ratio: f64,
}

impl Screen {
    /// The paper's Surface Pro 7: 267 ppi at 200 % scaling.
    pub const SURFACE_PRO_7: Screen = Screen {
        ppi: 267.0,
        device_pixel_ratio: 2.0,
    };

    /// Millimetres per CSS px, k = s · 25.4 / PPI (the paper's Eq. 9; 0.190262 on
    /// the Surface Pro 7).
    pub fn mm_per_css_px(&self) -> f64 {
        self.device_pixel_ratio * 25.4 / self.ppi
    }
}

impl Default for Screen {
    fn default() -> Self {
        Self::SURFACE_PRO_7
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_grid_is_the_snake_of_the_spec() {
        let points: Vec<(f64, f64)> = Layout::paper()
            .landmarks
            .iter()
            .map(|l| (l.x, l.y))
            .collect();
        assert_eq!(
            points,
            vec![
                (400.0, 150.0),
                (720.0, 150.0),
                (1040.0, 150.0),
                (1040.0, 350.0),
                (720.0, 350.0),
                (400.0, 350.0),
                (400.0, 550.0),
                (720.0, 550.0),
                (1040.0, 550.0),
            ]
        );
        let ids: Vec<u32> = Layout::paper().landmarks.iter().map(|l| l.id).collect();
        assert_eq!(ids, (0..9).collect::<Vec<_>>());
    }

    #[test]
    fn even_grid_spans_its_range_in_row_major_order() {
        let layout = Layout::even_grid(5, 4, (100.0, 500.0), (50.0, 350.0), GridOrder::RowMajor);
        assert_eq!(layout.len(), 20);
        assert_eq!(
            layout.landmarks[0],
            Landmark {
                id: 0,
                x: 100.0,
                y: 50.0
            }
        );
        assert_eq!(
            layout.landmarks[4],
            Landmark {
                id: 4,
                x: 500.0,
                y: 50.0
            }
        );
        assert_eq!(
            layout.landmarks[5],
            Landmark {
                id: 5,
                x: 100.0,
                y: 150.0
            }
        );
        assert_eq!(
            layout.landmarks[19],
            Landmark {
                id: 19,
                x: 500.0,
                y: 350.0
            }
        );
        assert_eq!(layout.duplicate_id(), None);
    }

    #[test]
    fn duplicate_ids_are_found() {
        let mut layout = Layout::paper();
        layout.landmarks[7].id = 2;
        assert_eq!(layout.duplicate_id(), Some(2));
    }

    #[test]
    fn surface_pro_scale_matches_the_paper() {
        let k = Screen::SURFACE_PRO_7.mm_per_css_px();
        assert!((k - 0.190_262_17).abs() < 1e-8, "k = {k}");
    }

    #[test]
    fn layout_json_round_trips_and_rejects_unknown_fields() {
        let layout = Layout::paper();
        let json = serde_json::to_string(&layout).unwrap();
        assert_eq!(serde_json::from_str::<Layout>(&json).unwrap(), layout);
        let err = serde_json::from_str::<Layout>(r#"{"landmarks":[{"id":0,"x":1,"y":2,"z":3}]}"#)
            .unwrap_err();
        assert!(err.to_string().contains("unknown field `z`"), "{err}");
    }
}
