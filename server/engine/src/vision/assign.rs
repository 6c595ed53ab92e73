//! Blob ↔ landmark-id assignment without the camera calibration.
//!
//! The page drew a known layout (any set of points, any ids); the camera sees it
//! through an unknown homography. Hypotheses come from pairing a landmark and
//! one of its nearest neighbours with a blob and one of its nearest blobs: the
//! similarity that maps one pair onto the other, if its rotation is within
//! `max_rotation_deg` of the orientation prior, is scored by how many landmarks
//! it puts next to a blob. The best one is refined (similarity → affine →
//! homography, re-matching each time); the caller verifies the residuals.
//! Pure arithmetic.

use nalgebra::{DMatrix, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::DetectorConfig;

/// How the page's axes appear in the image: the angle from image +u to the
/// direction of page +x, turning towards image +v. The paper's camera sees page
/// x along +u and page y along +v (`Deg0`); a camera mounted a quarter turn
/// round sees `Deg90`, `Deg180` or `Deg270`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum Orientation {
    /// Page x → +u, page y → +v.
    #[default]
    #[serde(rename = "0")]
    Deg0,
    /// Page x → +v, page y → −u.
    #[serde(rename = "90")]
    Deg90,
    /// Page x → −u, page y → −v.
    #[serde(rename = "180")]
    Deg180,
    /// Page x → −v, page y → +u.
    #[serde(rename = "270")]
    Deg270,
}

impl Orientation {
    /// The angle in radians.
    pub fn radians(self) -> f64 {
        match self {
            Orientation::Deg0 => 0.0,
            Orientation::Deg90 => std::f64::consts::FRAC_PI_2,
            Orientation::Deg180 => std::f64::consts::PI,
            Orientation::Deg270 => -std::f64::consts::FRAC_PI_2,
        }
    }
}

/// The outcome of an assignment.
#[derive(Debug, Clone, PartialEq)]
pub struct Assignment {
    /// Page (CSS px) → image (px) projective map.
    pub model: Matrix3<f64>,
    /// For each landmark, the index of its blob.
    pub matches: Vec<Option<usize>>,
    /// RMS distance between matched blobs and the model's prediction, px.
    pub residual_rms: f64,
}

/// Where `model` puts the page point `p`, or `None` at infinity.
pub fn apply(model: &Matrix3<f64>, p: (f64, f64)) -> Option<(f64, f64)> {
    let q = model * Vector3::new(p.0, p.1, 1.0);
    (q.z.abs() > 1e-12 && q.x.is_finite() && q.y.is_finite()).then(|| (q.x / q.z, q.y / q.z))
}

const PAGE_NEIGHBOURS: usize = 3;
/// Landmarks whose neighbour pairs seed hypotheses.
const ANCHORS: usize = 8;
const BLOB_NEIGHBOURS: usize = 4;

/// Matches landmarks at `page` (CSS px) to blob centres (px).
/// `None` when no hypothesis matches two landmarks.
pub fn assign(
    page: &[(f64, f64)],
    blobs: &[(f64, f64)],
    config: &DetectorConfig,
) -> Option<Assignment> {
    if page.is_empty() || blobs.is_empty() {
        return None;
    }
    if page.len() == 1 {
        // One landmark: only a lone blob is unambiguous; the map is a translation.
        if blobs.len() != 1 {
            return None;
        }
        let (p, b) = (page[0], blobs[0]);
        let model = Matrix3::new(1.0, 0.0, b.0 - p.0, 0.0, 1.0, b.1 - p.1, 0.0, 0.0, 1.0);
        return Some(Assignment {
            model,
            matches: vec![Some(0)],
            residual_rms: 0.0,
        });
    }
    let page_nn = neighbours(page, PAGE_NEIGHBOURS);
    let blob_nn = neighbours(blobs, BLOB_NEIGHBOURS);
    let spacing = page_nn
        .iter()
        .enumerate()
        .flat_map(|(i, js)| js.iter().map(move |&j| (i, j)))
        .map(|(i, j)| dist(page[i], page[j]))
        .fold(f64::INFINITY, f64::min);
    if !(spacing.is_finite() && spacing > 0.0) {
        return None;
    }
    let prior = config.orientation.radians();
    let max_rot = config.max_rotation_deg.to_radians();

    // Every hypothesis is scored; the best few are refined, because a
    // similarity from one neighbouring pair extrapolates poorly across a tilted
    // grid, so the right one may start with fewer matches than a shifted one.
    // A few anchor landmarks spread through the layout are enough: any one of
    // them seen with a neighbour gives the right hypothesis. The most central
    // go first (they extrapolate least across a tilted grid), and once some
    // hypothesis puts every landmark next to a blob no more anchors are tried.
    let step = page.len().div_ceil(ANCHORS).max(1);
    let n = page.len() as f64;
    let centroid = page
        .iter()
        .fold((0.0, 0.0), |c, p| (c.0 + p.0 / n, c.1 + p.1 / n));
    let mut anchors: Vec<usize> = (0..page.len()).step_by(step).collect();
    anchors.sort_by(|&a, &b| dist(page[a], centroid).total_cmp(&dist(page[b], centroid)));
    let mut hypotheses: Vec<(usize, f64, Matrix3<f64>, f64)> = Vec::new();
    for &i in &anchors {
        if hypotheses.iter().any(|h| h.0 == page.len()) {
            break;
        }
        for &j in &page_nn[i] {
            let dp = (page[j].0 - page[i].0, page[j].1 - page[i].1);
            let page_len = dp.0.hypot(dp.1);
            let page_angle = dp.1.atan2(dp.0) + prior;
            for (a, bs) in blob_nn.iter().enumerate() {
                for &b in bs {
                    let db = (blobs[b].0 - blobs[a].0, blobs[b].1 - blobs[a].1);
                    let rot = wrap(db.1.atan2(db.0) - page_angle);
                    if rot.abs() > max_rot {
                        continue;
                    }
                    let scale = db.0.hypot(db.1) / page_len;
                    let model = similarity(page[i], blobs[a], scale, prior + rot);
                    let tol = config.match_tolerance * scale * spacing;
                    let (count, total) = score(&model, page, blobs, tol);
                    if count >= 2 {
                        hypotheses.push((count, total, model, tol));
                    }
                }
            }
        }
    }
    hypotheses.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.total_cmp(&b.1)));
    let mut best: Option<Candidate> = None;
    // Many hypotheses are the same grid seen from different pairs: refine only
    // distinct starting matches.
    let mut seen: Vec<Vec<Option<usize>>> = Vec::new();
    for (_, _, start, tol) in hypotheses.into_iter().take(SCANNED_HYPOTHESES) {
        if seen.len() >= REFINED_HYPOTHESES {
            break;
        }
        let first = match_all(&start, page, blobs, tol);
        if seen.contains(&first) {
            continue;
        }
        seen.push(first);
        let (model, matches) = refine(start, page, blobs, tol);
        let count = matches.iter().flatten().count();
        let rms = residual(&model, page, blobs, &matches);
        let better = best
            .as_ref()
            .is_none_or(|(c, r, ..)| count > *c || (count == *c && rms < *r));
        if better {
            best = Some((count, rms, model, matches));
        }
        // Every landmark matched, well inside the residual limit: no other
        // hypothesis can do better.
        if count == page.len() && rms <= config.max_residual_px / 4.0 {
            break;
        }
    }
    let (_, residual_rms, model, matches) = best?;
    Some(Assignment {
        model,
        matches,
        residual_rms,
    })
}

/// A refined hypothesis: matched count, RMS residual, model, matches.
type Candidate = (usize, f64, Matrix3<f64>, Vec<Option<usize>>);

/// How many of the best-scoring hypotheses are refined.
const REFINED_HYPOTHESES: usize = 12;
/// How many of the best-scoring hypotheses are looked at to find those.
const SCANNED_HYPOTHESES: usize = 400;

/// Alternately fits the model to the matches and re-matches.
fn refine(
    mut model: Matrix3<f64>,
    page: &[(f64, f64)],
    blobs: &[(f64, f64)],
    tol: f64,
) -> (Matrix3<f64>, Vec<Option<usize>>) {
    let mut matches = match_all(&model, page, blobs, tol);
    for _ in 0..8 {
        let (src, dst): (Vec<_>, Vec<_>) = matches
            .iter()
            .enumerate()
            .filter_map(|(k, m)| m.map(|m| (page[k], blobs[m])))
            .unzip();
        let Some(refined) = fit(&src, &dst) else {
            break;
        };
        model = refined;
        let next = match_all(&model, page, blobs, tol);
        if next == matches {
            break;
        }
        matches = next;
    }
    (model, matches)
}

/// RMS distance between matched blobs and their predicted places, px.
fn residual(
    model: &Matrix3<f64>,
    page: &[(f64, f64)],
    blobs: &[(f64, f64)],
    matches: &[Option<usize>],
) -> f64 {
    let (n, sum) = matches
        .iter()
        .enumerate()
        .filter_map(|(k, m)| {
            let m = (*m)?;
            apply(model, page[k]).map(|p| dist(p, blobs[m]).powi(2))
        })
        .fold((0usize, 0f64), |(n, s), d| (n + 1, s + d));
    if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
}

fn dist(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI
}

/// The `k` nearest other points of each point.
fn neighbours(points: &[(f64, f64)], k: usize) -> Vec<Vec<usize>> {
    (0..points.len())
        .map(|i| {
            let mut others: Vec<(f64, usize)> = (0..points.len())
                .filter(|&j| j != i)
                .map(|j| (dist(points[i], points[j]), j))
                .collect();
            others.sort_by(|a, b| a.0.total_cmp(&b.0));
            others.into_iter().take(k).map(|(_, j)| j).collect()
        })
        .collect()
}

/// The similarity putting page point `p` at image point `b`, with this scale
/// and rotation.
fn similarity(p: (f64, f64), b: (f64, f64), scale: f64, angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    let (a11, a12, a21, a22) = (scale * c, -scale * s, scale * s, scale * c);
    Matrix3::new(
        a11,
        a12,
        b.0 - a11 * p.0 - a12 * p.1,
        a21,
        a22,
        b.1 - a21 * p.0 - a22 * p.1,
        0.0,
        0.0,
        1.0,
    )
}

/// Landmarks with a blob within `tol` of their prediction, and their summed distance.
fn score(
    model: &Matrix3<f64>,
    page: &[(f64, f64)],
    blobs: &[(f64, f64)],
    tol: f64,
) -> (usize, f64) {
    let mut count = 0;
    let mut total = 0.0;
    for &p in page {
        let Some(q) = apply(model, p) else { continue };
        let nearest = blobs
            .iter()
            .map(|&b| dist(q, b))
            .fold(f64::INFINITY, f64::min);
        if nearest <= tol {
            count += 1;
            total += nearest;
        }
    }
    (count, total)
}

/// Each landmark's nearest blob within `tol`; a blob claimed twice goes to the
/// nearer landmark.
fn match_all(
    model: &Matrix3<f64>,
    page: &[(f64, f64)],
    blobs: &[(f64, f64)],
    tol: f64,
) -> Vec<Option<usize>> {
    let mut owner: Vec<Option<(usize, f64)>> = vec![None; blobs.len()];
    for (k, &p) in page.iter().enumerate() {
        let Some(q) = apply(model, p) else { continue };
        let nearest = blobs
            .iter()
            .enumerate()
            .map(|(m, &b)| (m, dist(q, b)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((m, d)) = nearest
            && d <= tol
            && owner[m].is_none_or(|(_, od)| d < od)
        {
            owner[m] = Some((k, d));
        }
    }
    let mut matches = vec![None; page.len()];
    for (m, o) in owner.iter().enumerate() {
        if let Some((k, _)) = o {
            matches[*k] = Some(m);
        }
    }
    matches
}

/// Least-squares map from `src` to `dst`: a homography from 5 points on, an
/// affine map from 3, a similarity from 2.
pub fn fit(src: &[(f64, f64)], dst: &[(f64, f64)]) -> Option<Matrix3<f64>> {
    match src.len() {
        0 | 1 => None,
        2 => {
            let dp = (src[1].0 - src[0].0, src[1].1 - src[0].1);
            let db = (dst[1].0 - dst[0].0, dst[1].1 - dst[0].1);
            let len = dp.0.hypot(dp.1);
            if len == 0.0 {
                return None;
            }
            let angle = db.1.atan2(db.0) - dp.1.atan2(dp.0);
            Some(similarity(src[0], dst[0], db.0.hypot(db.1) / len, angle))
        }
        3 | 4 => fit_affine(src, dst),
        _ => fit_homography(src, dst).or_else(|| fit_affine(src, dst)),
    }
}

/// Translation and scale that move `points` to mean 0, mean distance √2 (Hartley).
fn normaliser(points: &[(f64, f64)]) -> Option<Matrix3<f64>> {
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(x, y), p| (x + p.0 / n, y + p.1 / n));
    let mean_dist = points
        .iter()
        .map(|p| (p.0 - mx).hypot(p.1 - my))
        .sum::<f64>()
        / n;
    if mean_dist.is_nan() || mean_dist <= 1e-12 {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean_dist;
    Some(Matrix3::new(
        s,
        0.0,
        -s * mx,
        0.0,
        s,
        -s * my,
        0.0,
        0.0,
        1.0,
    ))
}

fn transform_all(t: &Matrix3<f64>, points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    points
        .iter()
        .map(|&(x, y)| (t[(0, 0)] * x + t[(0, 2)], t[(1, 1)] * y + t[(1, 2)]))
        .collect()
}

fn fit_affine(src: &[(f64, f64)], dst: &[(f64, f64)]) -> Option<Matrix3<f64>> {
    let (ts, td) = (normaliser(src)?, normaliser(dst)?);
    let (s, d) = (transform_all(&ts, src), transform_all(&td, dst));
    let a = DMatrix::from_fn(s.len(), 3, |r, c| [s[r].0, s[r].1, 1.0][c]);
    let svd = crate::calibration::bounded::svd(a)?;
    let bu = nalgebra::DVector::from_iterator(d.len(), d.iter().map(|p| p.0));
    let bv = nalgebra::DVector::from_iterator(d.len(), d.iter().map(|p| p.1));
    let xu = svd.solve(&bu, 1e-12).ok()?;
    let xv = svd.solve(&bv, 1e-12).ok()?;
    let m = Matrix3::new(xu[0], xu[1], xu[2], xv[0], xv[1], xv[2], 0.0, 0.0, 1.0);
    denormalise(&ts, &td, &m)
}

fn fit_homography(src: &[(f64, f64)], dst: &[(f64, f64)]) -> Option<Matrix3<f64>> {
    let (ts, td) = (normaliser(src)?, normaliser(dst)?);
    let (s, d) = (transform_all(&ts, src), transform_all(&td, dst));
    // DLT: the null vector of A (2n×9) is the eigenvector of AᵀA with the
    // smallest eigenvalue (AᵀA is 9×9 whatever n is).
    let mut ata = nalgebra::SMatrix::<f64, 9, 9>::zeros();
    for (&(x, y), &(u, v)) in s.iter().zip(&d) {
        let r1 = nalgebra::SVector::<f64, 9>::from([-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u]);
        let r2 = nalgebra::SVector::<f64, 9>::from([0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]);
        ata += r1 * r1.transpose() + r2 * r2.transpose();
    }
    let eig = crate::calibration::bounded::symmetric_eigen9(ata)?;
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let h = eig.eigenvectors.column(k);
    let m = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    denormalise(&ts, &td, &m)
}

fn denormalise(ts: &Matrix3<f64>, td: &Matrix3<f64>, m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let h = td.try_inverse()? * m * ts;
    let scale = h[(2, 2)];
    if scale.is_nan() || scale.abs() <= 1e-15 || h.iter().any(|x| !x.is_finite()) {
        return None;
    }
    Some(h / scale)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize) -> Vec<(f64, f64)> {
        (0..n * n)
            .map(|k| (100.0 + 80.0 * (k % n) as f64, 50.0 + 60.0 * (k / n) as f64))
            .collect()
    }

    fn homography() -> Matrix3<f64> {
        Matrix3::new(0.7, 0.05, 20.0, -0.03, 0.68, 15.0, 0.0002, -0.0001, 1.0)
    }

    #[test]
    fn homography_fit_recovers_the_map() {
        let h = homography();
        let src = grid(3);
        let dst: Vec<_> = src.iter().map(|&p| apply(&h, p).unwrap()).collect();
        let fitted = fit(&src, &dst).unwrap();
        for &p in &src {
            let (a, b) = (apply(&h, p).unwrap(), apply(&fitted, p).unwrap());
            assert!(dist(a, b) < 1e-6, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn shuffled_blobs_with_an_extra_one_are_assigned() {
        let h = homography();
        let page = grid(5);
        let mut blobs: Vec<_> = page.iter().map(|&p| apply(&h, p).unwrap()).collect();
        blobs.reverse();
        blobs.push((5.0, 5.0));
        let a = assign(&page, &blobs, &DetectorConfig::default()).unwrap();
        for (k, m) in a.matches.iter().enumerate() {
            assert_eq!(*m, Some(page.len() - 1 - k), "landmark {k}");
        }
        assert!(a.residual_rms < 1e-6);
    }

    #[test]
    fn a_camera_turned_a_quarter_needs_the_prior() {
        // Page x → +v, page y → −u.
        let turn = Matrix3::new(0.0, -0.7, 400.0, 0.7, 0.0, 20.0, 0.0, 0.0, 1.0);
        let page = grid(3);
        let blobs: Vec<_> = page.iter().map(|&p| apply(&turn, p).unwrap()).collect();
        let config = DetectorConfig {
            orientation: Orientation::Deg90,
            ..DetectorConfig::default()
        };
        let a = assign(&page, &blobs, &config).unwrap();
        assert!(a.matches.iter().enumerate().all(|(k, m)| *m == Some(k)));
        // Under the default prior no hypothesis is within 30° of the truth.
        let wrong = assign(&page, &blobs, &DetectorConfig::default());
        assert!(wrong.is_none_or(|a| a.matches.iter().enumerate().any(|(k, m)| *m != Some(k))));
    }
}
