//! The detection drawn for a person to check at a glance: on the colour image
//! of a single frame, on the difference image of a coded capture (white where
//! nothing changed, dark where a landmark was drawn: the screen's structure is
//! gone, so what the detector saw is what the eye sees). Green crosses and ids
//! at the landmarks found, red boxes around rejected components, yellow
//! crosses at dark spots no landmark claimed (a coded capture's strays), and
//! magenta circles with ids where a landmark was expected but has a problem.
//! Pure: an image and an [`Analysis`] in, a new image out.

use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_hollow_circle_mut, draw_hollow_rect_mut, draw_line_segment_mut};
use imageproc::rect::Rect;

use super::Analysis;
use super::plane::Plane;

const GREEN: Rgb<u8> = Rgb([0, 200, 0]);
const RED: Rgb<u8> = Rgb([230, 0, 0]);
const YELLOW: Rgb<u8> = Rgb([230, 200, 0]);
const MAGENTA: Rgb<u8> = Rgb([220, 0, 220]);

/// The analysis drawn on its difference image (a coded capture) or on the
/// colour image (a single frame).
pub fn overlay(colour: &RgbImage, analysis: &Analysis) -> RgbImage {
    let mut out = match &analysis.difference {
        Some(d) => difference_image(d, analysis),
        None => colour.clone(),
    };
    for b in analysis.blobs.iter().filter(|b| b.rejected.is_some()) {
        let [x0, y0, x1, y1] = b.bbox;
        let rect = Rect::at(x0 as i32 - 2, y0 as i32 - 2).of_size(x1 - x0 + 5, y1 - y0 + 5);
        draw_hollow_rect_mut(&mut out, rect, RED);
    }
    for &i in &analysis.unassigned {
        let b = &analysis.blobs[i];
        cross(&mut out, (b.u, b.v), 4.0, YELLOW);
    }
    for l in &analysis.landmarks {
        match (&l.observation, l.predicted) {
            (Some(o), _) => {
                cross(&mut out, (o.u, o.v), 6.0, GREEN);
                label(&mut out, (o.u + 5.0, o.v + 5.0), l.id, GREEN);
            }
            (None, Some(p)) if p.0.is_finite() && p.1.is_finite() => {
                let c = (p.0.round() as i32, p.1.round() as i32);
                draw_hollow_circle_mut(&mut out, c, 8, MAGENTA);
                label(&mut out, (p.0 + 9.0, p.1 + 9.0), l.id, MAGENTA);
            }
            _ => {}
        }
    }
    out
}

/// A difference image as a picture: 255 where nothing changed, black at the
/// strength of the median landmark, linear between (negative differences,
/// noise, stay near white).
pub fn difference_image(d: &Plane, analysis: &Analysis) -> RgbImage {
    let mut peaks: Vec<f64> = analysis
        .landmarks
        .iter()
        .filter_map(|l| l.observation)
        .map(|o| o.u)
        .zip(
            analysis
                .landmarks
                .iter()
                .filter_map(|l| l.observation)
                .map(|o| o.v),
        )
        .map(|(u, v)| f64::from(d.at(u.round() as usize, v.round() as usize)))
        .collect();
    peaks.sort_by(f64::total_cmp);
    let full = peaks
        .get(peaks.len() / 2)
        .copied()
        .filter(|p| *p > 0.0)
        .unwrap_or_else(|| 10.0 * analysis.noise_grey.unwrap_or(1.0).max(0.1));
    let scale = 255.0 / full as f32;
    RgbImage::from_fn(d.width as u32, d.height as u32, |x, y| {
        let v = (255.0 - d.at(x as usize, y as usize) * scale).clamp(0.0, 255.0) as u8;
        Rgb([v, v, v])
    })
}

fn cross(img: &mut RgbImage, (u, v): (f64, f64), r: f64, colour: Rgb<u8>) {
    let (u, v, r) = (u as f32, v as f32, r as f32);
    draw_line_segment_mut(img, (u - r, v), (u - 1.5, v), colour);
    draw_line_segment_mut(img, (u + 1.5, v), (u + r, v), colour);
    draw_line_segment_mut(img, (u, v - r), (u, v - 1.5), colour);
    draw_line_segment_mut(img, (u, v + 1.5), (u, v + r), colour);
}

/// 3×5 digits, one row per byte (bit 2 = left column).
const DIGITS: [[u8; 5]; 10] = [
    [7, 5, 5, 5, 7],
    [2, 6, 2, 2, 7],
    [7, 1, 7, 4, 7],
    [7, 1, 7, 1, 7],
    [5, 5, 7, 1, 1],
    [7, 4, 7, 1, 7],
    [7, 4, 7, 5, 7],
    [7, 1, 1, 1, 1],
    [7, 5, 7, 5, 7],
    [7, 5, 7, 1, 7],
];

/// Draws `id` in 2×-scaled 3×5 digits with its top-left at `at`.
fn label(img: &mut RgbImage, at: (f64, f64), id: u32, colour: Rgb<u8>) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (x0, y0) = (at.0.round() as i64, at.1.round() as i64);
    for (k, ch) in id.to_string().bytes().enumerate() {
        let glyph = DIGITS[usize::from(ch - b'0')];
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) == 0 {
                    continue;
                }
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let x = x0 + k as i64 * 8 + col * 2 + dx;
                    let y = y0 + row as i64 * 2 + dy;
                    if (0..w).contains(&x) && (0..h).contains(&y) {
                        img.put_pixel(x as u32, y as u32, colour);
                    }
                }
            }
        }
    }
}
