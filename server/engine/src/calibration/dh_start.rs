//! The DH model's start from the coarse cell ([`super::bounds::coarse_cell`]).
//!
//! DH pins the camera to the hand's x axis (origin (a1c, 0)) and the tablet
//! origin to the base's x axis ((a1t, 0)), and makes up for both with tilts
//! (the paper's α_t = 35°), so the six-DoF estimate does not map onto it
//! parameter by parameter. Two small fits do, each of four parameters to the
//! landmarks' base positions that the coarse tablet gives:
//! - the camera block (θ1c + γc, a1c, αc, βc): the DH camera's base point of
//!   every sighting against that landmark's position;
//! - the tablet block (θ1t + γt, a1t, αt, βt): the DH tablet's base point of
//!   every page point against the same.
//!
//! The tablet's tilts enter through their cosines only, so (αt, βt) and
//! (−αt, −βt) are one cell, and αt = 0 is a stationary point of its fit: it
//! starts tilted. The pen comes from the coarse cell as it is. Pure.

use super::bounds::{CoarseCell, coarse_cell, wrap};
use super::model::{DH_PARAMS, Model, ModelKind, Problem};
use super::polish::irls_lm;

/// Residual evaluations allowed per block fit (each is nine or so 2-D
/// points: microseconds).
const BLOCK_EVALS: usize = 200;

/// The tablet fit's starting tilt about the page's x axis, degrees (away
/// from 0, where the fit has no gradient in it).
const TILT_START: f64 = 20.0;

/// The DH parameter vectors to start DE from, inside `bounds` (DH order:
/// θ1c, a1c, αc, βc, γc, θ1t, a1t, αt, βt, γt, xp, yp): the two block fits
/// with both signs of the tablet's tilts. Empty when the coarse estimate
/// fails or `bounds` are not twelve.
pub fn dh_starts(problem: &Problem, bounds: &[[f64; 2]]) -> Vec<Vec<f64>> {
    match coarse_cell(problem) {
        Some(c) if bounds.len() == DH_PARAMS.len() => starts_from(problem, &c, bounds),
        _ => Vec::new(),
    }
}

fn starts_from(problem: &Problem, c: &CoarseCell, bounds: &[[f64; 2]]) -> Vec<Vec<f64>> {
    let model = Model {
        kind: ModelKind::Dh,
        dh_compat: false,
    };
    let targets: Vec<[f64; 2]> = problem
        .observations
        .iter()
        .map(|ob| c.page_to_base(ob.page_mm))
        .collect();
    // A DH vector of a camera block and a tablet block (joint angle θ
    // carrying the whole yaw, split onto its two parameters afterwards).
    let full = |cam: &[f64], tab: &[f64]| -> Vec<f64> {
        vec![
            cam[0], cam[1], cam[2], cam[3], 0.0, tab[0], tab[1], tab[2], tab[3], 0.0, c.pen[0],
            c.pen[1],
        ]
    };
    let summed = |i: usize, j: usize| [bounds[i][0] + bounds[j][0], bounds[i][1] + bounds[j][1]];
    let clamp = |v: f64, b: [f64; 2]| v.clamp(b[0], b[1]);

    let tab0 = [
        clamp(-c.tablet_yaw, summed(5, 9)),
        clamp(c.tablet_origin[0], bounds[6]),
        clamp(TILT_START, bounds[7]),
        0.0,
    ];
    let camera_bounds = [summed(0, 4), bounds[1], bounds[2], bounds[3]];
    let cam0 = [
        clamp(wrap(c.camera_yaw - 180.0), camera_bounds[0]),
        clamp(c.camera_xy[0], bounds[1]),
        0.0,
        0.0,
    ];
    let camera_residuals = |cam: &[f64], out: &mut Vec<[f64; 2]>| {
        let k = model.kinematics(&problem.capture, &full(cam, &tab0));
        out.clear();
        out.extend(problem.observations.iter().zip(&targets).map(|(ob, t)| {
            let b = k.camera_to_base(ob.camera_point);
            [b[0] - t[0], b[1] - t[1]]
        }));
    };
    let (cam, _, _) = irls_lm(&camera_residuals, 1.0, &cam0, &camera_bounds, BLOCK_EVALS);
    let tablet_residuals = |tab: &[f64], out: &mut Vec<[f64; 2]>| {
        let k = model.kinematics(&problem.capture, &full(&cam0, tab));
        out.clear();
        out.extend(problem.observations.iter().zip(&targets).map(|(ob, t)| {
            let b = k.page_to_base(ob.page_mm);
            [b[0] - t[0], b[1] - t[1]]
        }));
    };
    let tablet_bounds = [summed(5, 9), bounds[6], bounds[7], bounds[8]];
    let (tab, _, _) = irls_lm(&tablet_residuals, 1.0, &tab0, &tablet_bounds, BLOCK_EVALS);
    [1.0, -1.0]
        .iter()
        .map(|sign| {
            let mut x = full(&cam, &[tab[0], tab[1], sign * tab[2], sign * tab[3]]);
            split_yaw(&mut x, 0, 4, bounds);
            split_yaw(&mut x, 5, 9, bounds);
            for (v, b) in x.iter_mut().zip(bounds) {
                *v = v.clamp(b[0], b[1]);
            }
            x
        })
        .collect()
}

/// Moves the part of the summed yaw in `x[joint]` that its bounds do not
/// allow onto `x[rotation]` (only their sum enters the model).
fn split_yaw(x: &mut [f64], joint: usize, rotation: usize, bounds: &[[f64; 2]]) {
    let sum = x[joint] + x[rotation];
    x[joint] = sum.clamp(bounds[joint][0], bounds[joint][1]);
    x[rotation] = sum - x[joint];
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::bounds::PAPER_DH;
    use crate::calibration::polish::irls_lm_summed;
    use crate::dataset::Dataset;

    #[test]
    fn a_start_polished_alone_reaches_the_dh_optimum_on_the_papers_data() {
        let ds = Dataset::from_json(include_str!("../../../../fixtures/sato2023.json"))
            .expect("fixture parses");
        let problem = ds.problem();
        let model = Model {
            kind: ModelKind::Dh,
            dh_compat: false,
        };
        let starts = dh_starts(&problem, &PAPER_DH);
        assert_eq!(starts.len(), 2);
        let res = |p: &[f64], out: &mut Vec<[f64; 2]>| problem.pair_residuals(&model, p, out);
        let n = problem.len() as f64;
        for x in &starts {
            for (v, b) in x.iter().zip(&PAPER_DH) {
                assert!((b[0]..=b[1]).contains(v), "{x:?} outside the bounds");
            }
            // Far from the optimum before (F¹ 7.47; the box's centre is worse
            // than 30 mm), and the two signs of the tablet tilts are one cell.
            let f = problem.score(&model, x).total;
            assert!(f < 12.0, "start F¹ {f}");
            assert!((f - problem.score(&model, &starts[0]).total).abs() < 1e-9);
        }
        let centre: Vec<f64> = PAPER_DH.iter().map(|b| 0.5 * (b[0] + b[1])).collect();
        assert!(problem.score(&model, &centre).total > 30.0);
        // No DE: the local polish alone, from the start, finds the optimum
        // that DE finds on every seed (F¹ 7.467483).
        let (best, v, _) = irls_lm_summed(
            &res,
            1.0 / n,
            &starts[0],
            &PAPER_DH,
            model.summed_with(),
            0.3,
            4000,
        );
        assert!((v - 7.467483).abs() < 1e-5, "polished F¹ {v} at {best:?}");
    }
}
