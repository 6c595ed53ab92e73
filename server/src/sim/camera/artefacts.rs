//! What lies on top of the screen's image: a glare spot, the D4xx emitter's
//! dots, specks and bars in front of the screen, the depth of the tablet plane,
//! sensor noise, and the separable Gaussian blur they use.

use super::*;

pub(super) fn add_glare(rgb: &mut [f32], (w, h): (usize, usize), g: &Glare) {
    let r = g.radius_px.max(0.1);
    let reach = 4.0 * r;
    let x0 = (g.u - reach).floor().max(0.0) as usize;
    let y0 = (g.v - reach).floor().max(0.0) as usize;
    let x1 = ((g.u + reach).ceil().max(0.0) as usize).min(w.saturating_sub(1));
    let y1 = ((g.v + reach).ceil().max(0.0) as usize).min(h.saturating_sub(1));
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d2 = (x as f64 - g.u).powi(2) + (y as f64 - g.v).powi(2);
            let add = (g.level * (-d2 / (2.0 * r * r)).exp()) as f32;
            for c in 0..3 {
                rgb[3 * (y * w + x) + c] += add;
            }
        }
    }
}

pub(super) fn add_emitter(rgb: &mut [f32], (w, h): (usize, usize), e: &Emitter, sigma: f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(e.seed);
    let count = (e.dots_per_kpx.max(0.0) * (w * h) as f64 / 1000.0).round() as usize;
    let reach = (3.0 * sigma).ceil() as i64;
    for _ in 0..count {
        let u = rng.random::<f64>() * w as f64;
        let v = rng.random::<f64>() * h as f64;
        // Laser speckle: exponentially distributed intensity.
        let peak = -e.level * rng.random::<f64>().max(1e-12).ln();
        let (cx, cy) = (u.round() as i64, v.round() as i64);
        for y in (cy - reach).max(0)..=(cy + reach).min(h as i64 - 1) {
            for x in (cx - reach).max(0)..=(cx + reach).min(w as i64 - 1) {
                let d2 = (x as f64 - u).powi(2) + (y as f64 - v).powi(2);
                let a = peak * (-d2 / (2.0 * sigma * sigma)).exp();
                let i = 3 * (y as usize * w + x as usize);
                for (c, k) in EMITTER_CHANNELS.iter().enumerate() {
                    rgb[i + c] += (a * k) as f32;
                }
            }
        }
    }
}

/// The fraction of light the specks and bars leave, blurred like the rest;
/// `None` when there are none.
pub(super) fn occlusion(config: &SimCameraConfig, (w, h): (usize, usize)) -> Option<Vec<f32>> {
    if config.specks.is_empty() && config.bars.is_empty() {
        return None;
    }
    let mut dark = vec![0f32; w * h];
    let mut supersample =
        |bbox: (f64, f64, f64, f64), inside: &dyn Fn(f64, f64) -> bool, d: f64| {
            let x0 = (bbox.0.floor() as i64).max(0);
            let x1 = (bbox.1.ceil() as i64).min(w as i64 - 1);
            let y0 = (bbox.2.floor() as i64).max(0);
            let y1 = (bbox.3.ceil() as i64).min(h as i64 - 1);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let mut hits = 0;
                    for sy in 0..4 {
                        for sx in 0..4 {
                            let su = x as f64 - 0.375 + 0.25 * f64::from(sx);
                            let sv = y as f64 - 0.375 + 0.25 * f64::from(sy);
                            if inside(su, sv) {
                                hits += 1;
                            }
                        }
                    }
                    dark[y as usize * w + x as usize] += (f64::from(hits) / 16.0 * d) as f32;
                }
            }
        };
    for s in &config.specks {
        let r = s.radius_px;
        supersample(
            (s.u - r, s.u + r, s.v - r, s.v + r),
            &|u, v| (u - s.u).hypot(v - s.v) <= r,
            s.darkness,
        );
    }
    for b in &config.bars {
        let r = b.width_px / 2.0;
        let bbox = (
            b.from[0].min(b.to[0]) - r,
            b.from[0].max(b.to[0]) + r,
            b.from[1].min(b.to[1]) - r,
            b.from[1].max(b.to[1]) + r,
        );
        supersample(
            bbox,
            &|u, v| segment_distance((u, v), b.from, b.to) <= r,
            b.darkness,
        );
    }
    if config.blur_sigma_px > 0.0 {
        dark = blur(&dark, w, h, config.blur_sigma_px);
    }
    Some(dark.into_iter().map(|d| 1.0 - d.min(1.0)).collect())
}

/// Depth along the optical axis of the tablet plane at each pixel, mm (0
/// where the ray misses it).
pub(super) fn plane_depth(cell: &Cell, (w, h): (usize, usize)) -> Vec<f32> {
    let intr = cell.intrinsics;
    // The tablet plane in the camera frame: n·X = d.
    let t = cell.base_to_camera(&cell.capture_pose).inverse() * cell.base_to_tablet.to_isometry();
    let n = t.rotation * Vector3::z();
    let d_plane = n.dot(&t.translation.vector);
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let ray = Vector3::new(
                (x as f64 - intr.cx) / intr.fx,
                (y as f64 - intr.cy) / intr.fy,
                1.0,
            );
            let denom = n.dot(&ray);
            let z = if denom.abs() > 1e-9 {
                d_plane / denom
            } else {
                0.0
            };
            out[y * w + x] = z.max(0.0) as f32;
        }
    }
    out
}

/// Adds Gaussian noise of `sigma` to every value (Box–Muller, both deviates
/// of each pair used: a frame needs about a million of them).
pub(super) fn add_gaussian(rng: &mut ChaCha8Rng, values: &mut [f32], sigma: f32) {
    if sigma <= 0.0 {
        return;
    }
    for pair in values.chunks_mut(2) {
        let u1 = rng.random::<f32>().max(f32::MIN_POSITIVE);
        let u2 = rng.random::<f32>();
        let r = sigma * (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f32::consts::TAU * u2).sin_cos();
        pair[0] += r * c;
        if let Some(second) = pair.get_mut(1) {
            *second += r * s;
        }
    }
}

pub(super) fn segment_distance(p: (f64, f64), a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.0 - a[0]) * dx + (p.1 - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p.0 - a[0] - t * dx).hypot(p.1 - a[1] - t * dy)
}

/// Separable Gaussian blur of a w×h field (edges clamped).
pub(super) fn blur(src: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    if w == 0 || h == 0 {
        return src.to_vec();
    }
    let r = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let sum: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / sum).collect();
    let rows = blur_pass(src, w, h, &kernel, r, true);
    blur_pass(&rows, w, h, &kernel, r, false)
}

/// One pass of [`blur`]: along rows (`along_x`) or along columns.
pub(super) fn blur_pass(
    src: &[f32],
    w: usize,
    h: usize,
    kernel: &[f32],
    r: i64,
    along_x: bool,
) -> Vec<f32> {
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (k, kv) in kernel.iter().enumerate() {
                let offset = k as i64 - r;
                let at = if along_x {
                    y * w + (x as i64 + offset).clamp(0, w as i64 - 1) as usize
                } else {
                    (y as i64 + offset).clamp(0, h as i64 - 1) as usize * w + x
                };
                acc += kv * src[at];
            }
            out[y * w + x] = acc;
        }
    }
    out
}
