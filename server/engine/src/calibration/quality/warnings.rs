//! Identifiability warnings in words: what the data cannot pin down and why.
//! Each warning has a kind (for programs), a message (for the operator) and a
//! `known` flag for the models' built-in symmetries, which are facts about the
//! model rather than problems with the data. Pure.

use serde::{Deserialize, Serialize};

use super::uncertainty::Uncertainty;
use crate::calibration::model::{ModelKind, Problem};

/// What a warning is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WarningKind {
    /// A parameter sits at its search bound.
    AtBound,
    /// The six-DoF models' α_t, β_t sign symmetry.
    SignSymmetry,
    /// A direction in parameter space the data (or the model) do not constrain.
    FlatDirection,
    /// A parameter is determined only to a large fraction of its search range.
    PoorlyDetermined,
    /// The hand's yaw barely changes across the touches.
    LittleHandRotation,
    /// Two landmarks are nearly on top of each other.
    LandmarksClose,
    /// The landmarks cover too small an area.
    SmallSpread,
}

/// One warning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Warning {
    /// What it is about.
    pub kind: WarningKind,
    /// Parameters concerned (names as in the tables).
    pub parameters: Vec<String>,
    /// The warning in words.
    pub message: String,
    /// A known property of the model, not a problem with these data.
    pub known: bool,
}

/// Thresholds of the data checks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Thresholds {
    /// Minimum spread (max − min) of hand yaw across touches, degrees.
    pub min_yaw_spread_deg: f64,
    /// Minimum distance between two landmarks on the page, mm.
    pub min_landmark_distance_mm: f64,
    /// Minimum RMS distance of the landmarks from their centroid, mm.
    pub min_spread_mm: f64,
    /// A direction whose 1σ extent exceeds this many search ranges is "poor".
    pub poor_fraction_of_range: f64,
}

impl Default for Thresholds {
    /// Yaw spread 30° (the paper turns the hand through 180°), landmarks 5 mm
    /// apart (a blob is about that wide), spread 15 mm RMS, SE ≤ 25 % of range.
    fn default() -> Self {
        Thresholds {
            min_yaw_spread_deg: 30.0,
            min_landmark_distance_mm: 5.0,
            min_spread_mm: 15.0,
            poor_fraction_of_range: 0.25,
        }
    }
}

fn describe(components: &[(String, f64)]) -> String {
    components
        .iter()
        .take(4)
        .enumerate()
        .map(|(i, (n, w))| {
            let sign = if i == 0 {
                if *w < 0.0 { "−" } else { "" }
            } else if *w < 0.0 {
                " − "
            } else {
                " + "
            };
            format!("{sign}{:.2}·{n}", w.abs())
        })
        .collect()
}

/// The hand yaw of a touch (degrees) from its rotation block: the angle of the
/// hand's x axis in the base frame.
pub fn hand_yaw(block: &[[f64; 2]; 2]) -> f64 {
    block[1][0].atan2(block[0][0]).to_degrees()
}

/// Spread of angles (degrees) on the circle: 360 minus the largest gap.
pub fn angular_spread(angles: &[f64]) -> f64 {
    if angles.len() < 2 {
        return 0.0;
    }
    let mut a: Vec<f64> = angles.iter().map(|x| x.rem_euclid(360.0)).collect();
    a.sort_by(f64::total_cmp);
    let mut gap = a[0] + 360.0 - a[a.len() - 1];
    for w in a.windows(2) {
        gap = gap.max(w[1] - w[0]);
    }
    360.0 - gap
}

/// Warnings about the data alone (independent of any fit).
pub fn data_warnings(problem: &Problem, t: &Thresholds) -> Vec<Warning> {
    let mut out = Vec::new();
    let obs = &problem.observations;
    let yaws: Vec<f64> = obs.iter().map(|o| hand_yaw(&o.hand_rotation)).collect();
    let spread = angular_spread(&yaws);
    if spread < t.min_yaw_spread_deg {
        out.push(Warning {
            kind: WarningKind::LittleHandRotation,
            parameters: vec!["xp".into(), "yp".into()],
            message: format!(
                "the hand yaw varies by only {spread:.1}° across the touches (want at least {:.0}°): \
                 the pen offset (xp, yp) then moves every hand target by the same amount and \
                 cannot be told apart from the camera and tablet offsets; touch with the hand \
                 turned through 90° or more (the paper turns it through 180°)",
                t.min_yaw_spread_deg
            ),
            known: false,
        });
    }
    for i in 0..obs.len() {
        for j in i + 1..obs.len() {
            let (a, b) = (obs[i].page_mm, obs[j].page_mm);
            let d = (a[0] - b[0]).hypot(a[1] - b[1]);
            if d < t.min_landmark_distance_mm {
                out.push(Warning {
                    kind: WarningKind::LandmarksClose,
                    parameters: vec![],
                    message: format!(
                        "landmarks {} and {} are only {d:.1} mm apart on the page (want at least \
                         {:.0} mm): the second adds little information and their blobs may merge",
                        obs[i].id, obs[j].id, t.min_landmark_distance_mm
                    ),
                    known: false,
                });
            }
        }
    }
    let n = obs.len().max(1) as f64;
    let c = [
        obs.iter().map(|o| o.page_mm[0]).sum::<f64>() / n,
        obs.iter().map(|o| o.page_mm[1]).sum::<f64>() / n,
    ];
    let rms = (obs
        .iter()
        .map(|o| (o.page_mm[0] - c[0]).powi(2) + (o.page_mm[1] - c[1]).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    if rms < t.min_spread_mm {
        out.push(Warning {
            kind: WarningKind::SmallSpread,
            parameters: vec![],
            message: format!(
                "the landmarks lie within {rms:.1} mm (RMS) of their centre (want at least {:.0} mm): \
                 rotations and tilts are poorly determined and errors grow quickly away from \
                 the landmarks; spread them over the working area",
                t.min_spread_mm
            ),
            known: false,
        });
    }
    out
}

/// True when a flat direction lies in the span of the model's known flat
/// directions: for DH, θ1c − γc and θ1t − γt (only the sums matter), written in
/// the bound-scaled coordinates of `u`.
fn known_flat(kind: ModelKind, u: &Uncertainty, vector: &[f64]) -> bool {
    if kind != ModelKind::Dh {
        return false;
    }
    let p = u.parameters.len();
    let idx = |n: &str| u.parameters.iter().position(|q| q.name == n);
    let range = |i: usize| (u.parameters[i].bounds[1] - u.parameters[i].bounds[0]).abs();
    let mut basis: Vec<Vec<f64>> = Vec::new();
    for (a, b) in [("t1c", "gc"), ("t1t", "gt")] {
        let (Some(i), Some(j)) = (idx(a), idx(b)) else {
            continue;
        };
        // x = D·y: x_i + x_j constant ⇔ D_i y_i = −D_j y_j.
        let mut v = vec![0.0; p];
        v[i] = 1.0 / range(i);
        v[j] = -1.0 / range(j);
        let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter_mut().for_each(|x| *x /= n);
        basis.push(v);
    }
    // The two known directions are orthogonal (disjoint supports): project.
    let mut rest = vector.to_vec();
    for e in &basis {
        let d: f64 = rest.iter().zip(e).map(|(x, y)| x * y).sum();
        rest.iter_mut().zip(e).for_each(|(x, y)| *x -= d * y);
    }
    rest.iter().map(|x| x * x).sum::<f64>().sqrt() < 0.05
}

/// The camera parameters whose trade-off a single capture view leaves weak:
/// tilting the camera moves every landmark by about depth × tilt, which a
/// camera offset undoes; only the depth's variation across the image (and its
/// noise) separates them.
const CAMERA_TILT_OFFSET: [&str; 5] = ["xc", "yc", "ac", "bc", "a1c"];

/// Warnings about a fit: the known symmetries of the model, parameters at
/// their bounds, flat and poorly determined directions.
pub fn fit_warnings(kind: ModelKind, u: &Uncertainty, t: &Thresholds) -> Vec<Warning> {
    let mut out = Vec::new();
    match kind {
        ModelKind::Htm | ModelKind::HtmDepth => {
            let at = u.get("at").map_or(0.0, |p| p.value);
            let bt = u.get("bt").map_or(0.0, |p| p.value);
            out.push(Warning {
                kind: WarningKind::SignSymmetry,
                parameters: vec!["at".into(), "bt".into()],
                message: format!(
                    "α_t, β_t have a sign symmetry: (α_t, β_t) = ({at:.2}°, {bt:.2}°) and \
                     ({:.2}°, {:.2}°) fit equally well, because only planar points are compared; \
                     the data cannot choose the sign and no prediction depends on it",
                    -at, -bt
                ),
                known: true,
            });
        }
        ModelKind::Dh => {
            for (pair, a, b) in [("camera", "t1c", "gc"), ("tablet", "t1t", "gt")] {
                let se = u
                    .combination_se(&[(a, 1.0), (b, 1.0)])
                    .map_or(String::new(), |s| {
                        format!(" (their sum is known to ±{s:.2}°)")
                    });
                out.push(Warning {
                    kind: WarningKind::FlatDirection,
                    parameters: vec![a.into(), b.into()],
                    message: format!(
                        "the DH {pair} angles {a} and {b} enter only as their sum {a} + {b}: \
                         any split fits equally, so each alone is arbitrary{se}"
                    ),
                    known: true,
                });
            }
        }
    }
    for p in &u.parameters {
        if p.at_bound {
            let [lo, hi] = p.bounds;
            let which = if (p.value - lo).abs() <= (p.value - hi).abs() {
                ("lower", lo)
            } else {
                ("upper", hi)
            };
            out.push(Warning {
                kind: WarningKind::AtBound,
                parameters: vec![p.name.clone()],
                message: format!(
                    "{} = {:.3} {} sits at its {} bound {}: the best fit wants it beyond the \
                     search range; widen that bound if the range was a guess, otherwise suspect \
                     the model (an error it cannot represent is being absorbed here); its \
                     standard error is not meaningful",
                    p.name, p.value, p.unit, which.0, which.1
                ),
                known: false,
            });
        }
    }
    for f in &u.flat {
        if known_flat(kind, u, &f.vector) {
            continue;
        }
        out.push(Warning {
            kind: WarningKind::FlatDirection,
            parameters: f.components.iter().map(|c| c.0.clone()).collect(),
            message: format!(
                "the data do not constrain the combination {} (in units of the search ranges): \
                 these parameters can trade off against each other without changing the fit",
                describe(&f.components)
            ),
            known: false,
        });
    }
    for w in u.weak.iter().filter(|w| w.size > t.poor_fraction_of_range) {
        let names: Vec<String> = w
            .components
            .iter()
            .filter(|c| c.1.abs() >= 0.2)
            .map(|c| c.0.clone())
            .collect();
        // Parameters at a bound are reported already; their SE is not meaningful.
        if names.iter().any(|n| u.get(n).is_some_and(|p| p.at_bound)) {
            continue;
        }
        let known = names
            .iter()
            .all(|n| CAMERA_TILT_OFFSET.contains(&n.as_str()));
        let why = if known {
            ": camera tilt against camera offset, which one capture view of a plane \
             separates only through the depth's variation across the image; the hand \
             targets on the tablet do not depend on the split (capture a second view to \
             pin it down)"
        } else {
            ""
        };
        out.push(Warning {
            kind: WarningKind::PoorlyDetermined,
            parameters: names,
            message: format!(
                "the combination {} is determined only to ±{:.0} % of the search ranges (1σ){why}",
                describe(&w.components),
                100.0 * w.size
            ),
            known,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angular_spread_wraps() {
        assert!((angular_spread(&[90.0, -90.0, 0.0]) - 180.0).abs() < 1e-9);
        assert!((angular_spread(&[179.0, -179.0]) - 2.0).abs() < 1e-9);
        assert_eq!(angular_spread(&[10.0]), 0.0);
    }

    #[test]
    fn flat_directions_are_described_with_signs() {
        let s = describe(&[("xc".into(), 0.7), ("xt".into(), -0.7)]);
        assert_eq!(s, "0.70·xc − 0.70·xt");
    }
}
