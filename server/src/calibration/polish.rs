//! Local polish for the optimiser's current best: a bounded Nelder–Mead simplex
//! (for any objective) and an iteratively reweighted Levenberg–Marquardt
//! (for objectives that are sums of Euclidean norms, like F¹ and F²).
//!
//! Why IRLS–LM for the calibration: F = mean |r_i| over 2-D residuals is smooth
//! wherever no residual is exactly zero, but badly conditioned (a camera tilt of
//! 1° moves points as much as 3 mm of camera offset at 168 mm depth), and
//! Nelder–Mead crawls along such valleys: seeds then disagree in the third
//! decimal of F. Minimising Σ w_i |r_i|² with w_i = 1/|r_i| from the current
//! point (the Weiszfeld idea) with a damped Gauss–Newton step converges to the
//! minimum of Σ |r_i| in a few dozen iterations with a forward-difference
//! Jacobian. Every step is clamped into the bounds and kept only if it lowers
//! the true objective. Nelder–Mead stays for generic objectives (DE's tests).

/// Minimises `f` from `x0` inside `bounds`, with initial simplex steps `step`
/// (per dimension) and at most `max_evals` evaluations. Returns the best point,
/// its value and the evaluations spent. A simplex squashed against a bound
/// degenerates, so the search restarts from its best point (fresh simplex) while
/// that still helps.
pub fn nelder_mead<F: Fn(&[f64]) -> f64>(
    f: &F,
    x0: &[f64],
    f0: f64,
    step: &[f64],
    bounds: &[[f64; 2]],
    max_evals: usize,
) -> (Vec<f64>, f64, usize) {
    let (mut x, mut fx, mut used) = nelder_mead_once(f, x0, f0, step, bounds, max_evals);
    for _ in 0..4 {
        if used >= max_evals {
            break;
        }
        let (y, fy, u) = nelder_mead_once(f, &x, fx, step, bounds, max_evals - used);
        used += u;
        let better = fy < fx;
        if better {
            (x, fx) = (y, fy);
        }
        if !better {
            break;
        }
    }
    (x, fx, used)
}

fn nelder_mead_once<F: Fn(&[f64]) -> f64>(
    f: &F,
    x0: &[f64],
    f0: f64,
    step: &[f64],
    bounds: &[[f64; 2]],
    max_evals: usize,
) -> (Vec<f64>, f64, usize) {
    let d = x0.len();
    let clamp = |x: &mut [f64]| {
        for (v, b) in x.iter_mut().zip(bounds) {
            *v = v.clamp(b[0], b[1]);
        }
    };
    let mut simplex: Vec<Vec<f64>> = Vec::with_capacity(d + 1);
    let mut values: Vec<f64> = Vec::with_capacity(d + 1);
    simplex.push(x0.to_vec());
    values.push(f0);
    let mut evals = 0;
    for j in 0..d {
        let mut x = x0.to_vec();
        // Step away from the nearer bound so the vertex stays distinct.
        let s = step[j];
        x[j] = if x[j] + s <= bounds[j][1] {
            x[j] + s
        } else {
            x[j] - s
        };
        clamp(&mut x);
        values.push(f(&x));
        simplex.push(x);
        evals += 1;
    }
    let mut order: Vec<usize> = (0..=d).collect();
    let mut centroid = vec![0.0; d];
    let mut xr = vec![0.0; d];
    let mut xe = vec![0.0; d];
    while evals < max_evals {
        order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
        let (best, worst, second) = (order[0], order[d], order[d - 1]);
        if values[worst] - values[best] <= 1e-15 * (1.0 + values[best].abs()) {
            break;
        }
        centroid.iter_mut().for_each(|c| *c = 0.0);
        for &i in &order[..d] {
            for (c, v) in centroid.iter_mut().zip(&simplex[i]) {
                *c += v / d as f64;
            }
        }
        let along = |t: f64, out: &mut Vec<f64>| {
            for j in 0..d {
                out[j] = centroid[j] + t * (simplex[worst][j] - centroid[j]);
            }
            clamp(out);
        };
        along(-1.0, &mut xr);
        let fr = f(&xr);
        evals += 1;
        if fr < values[best] {
            along(-2.0, &mut xe);
            let fe = f(&xe);
            evals += 1;
            if fe < fr {
                simplex[worst].copy_from_slice(&xe);
                values[worst] = fe;
            } else {
                simplex[worst].copy_from_slice(&xr);
                values[worst] = fr;
            }
        } else if fr < values[second] {
            simplex[worst].copy_from_slice(&xr);
            values[worst] = fr;
        } else {
            // Contract outside if the reflection helped a little, else inside.
            let t = if fr < values[worst] { -0.5 } else { 0.5 };
            along(t, &mut xe);
            let fc = f(&xe);
            evals += 1;
            if fc < values[worst].min(fr) {
                simplex[worst].copy_from_slice(&xe);
                values[worst] = fc;
            } else {
                // Shrink towards the best vertex.
                let xb = simplex[best].clone();
                for &i in &order[1..] {
                    for j in 0..d {
                        simplex[i][j] = xb[j] + 0.5 * (simplex[i][j] - xb[j]);
                    }
                    values[i] = f(&simplex[i]);
                    evals += 1;
                }
            }
        }
    }
    let best = (0..=d)
        .min_by(|&a, &b| values[a].total_cmp(&values[b]))
        .expect("simplex has d + 1 ≥ 1 vertices");
    (simplex.swap_remove(best), values[best], evals)
}

/// Minimises scale · Σ |r_i| over 2-D residuals `r_i` that `residuals(x, out)`
/// writes, from `x0` inside `bounds`, with at most `max_evals` residual
/// evaluations. Returns the best point, its objective and the evaluations spent.
pub fn irls_lm<R: Fn(&[f64], &mut Vec<[f64; 2]>)>(
    residuals: &R,
    scale: f64,
    x0: &[f64],
    bounds: &[[f64; 2]],
    max_evals: usize,
) -> (Vec<f64>, f64, usize) {
    use nalgebra::{DMatrix, DVector};
    let d = x0.len();
    let objective = |r: &[[f64; 2]]| scale * r.iter().map(|v| v[0].hypot(v[1])).sum::<f64>();
    let mut x = x0.to_vec();
    let mut r = Vec::new();
    residuals(&x, &mut r);
    let mut fx = objective(&r);
    let mut evals = 1;
    let m = r.len();
    let mut jac = vec![[0.0f64; 2]; m * d];
    let mut rh = Vec::with_capacity(m);
    let mut lambda = 1e-3;
    let mut xt = vec![0.0; d];
    while evals + d < max_evals {
        // Forward-difference Jacobian.
        for j in 0..d {
            let h = 1e-7 * x[j].abs().max(1.0);
            let mut xh = x.clone();
            xh[j] += h;
            residuals(&xh, &mut rh);
            for i in 0..m {
                jac[i * d + j] = [(rh[i][0] - r[i][0]) / h, (rh[i][1] - r[i][1]) / h];
            }
        }
        evals += d;
        // Weighted normal equations: w_i = 1 / |r_i|.
        let mut a = DMatrix::<f64>::zeros(d, d);
        let mut g = DVector::<f64>::zeros(d);
        for i in 0..m {
            let w = 1.0 / r[i][0].hypot(r[i][1]).max(1e-9);
            for c in 0..2 {
                for p in 0..d {
                    let jp = jac[i * d + p][c];
                    g[p] -= w * jp * r[i][c];
                    for q in p..d {
                        a[(p, q)] += w * jp * jac[i * d + q][c];
                    }
                }
            }
        }
        for p in 0..d {
            for q in 0..p {
                a[(p, q)] = a[(q, p)];
            }
        }
        let mut improved = false;
        while evals < max_evals && lambda < 1e12 {
            let mut damped = a.clone();
            for p in 0..d {
                damped[(p, p)] += lambda * a[(p, p)].max(1e-12);
            }
            let Some(step) = damped.cholesky().map(|c| c.solve(&g)) else {
                lambda *= 10.0;
                continue;
            };
            for j in 0..d {
                xt[j] = (x[j] + step[j]).clamp(bounds[j][0], bounds[j][1]);
            }
            residuals(&xt, &mut rh);
            evals += 1;
            let ft = objective(&rh);
            if ft < fx {
                let gain = fx - ft;
                x.copy_from_slice(&xt);
                std::mem::swap(&mut r, &mut rh);
                fx = ft;
                lambda = (lambda * 0.3).max(1e-12);
                improved = gain > 1e-12 * fx.max(1e-300);
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (x, fx, evals)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_minimum_of_a_shifted_quadratic() {
        let f = |x: &[f64]| (x[0] - 1.0).powi(2) + 10.0 * (x[1] + 2.0).powi(2) + x[2].abs();
        let x0 = [0.0, 0.0, 0.5];
        let (x, v, _) = nelder_mead(&f, &x0, f(&x0), &[0.5; 3], &[[-5.0, 5.0]; 3], 5000);
        assert!(v < 1e-8, "{x:?} {v}");
    }

    #[test]
    fn irls_lm_minimises_a_sum_of_distances() {
        // The geometric median of four points; its optimum is the point (1, 1)
        // because it is one of them and the others balance around it.
        let pts = [[1.0, 1.0], [3.0, 1.0], [1.0, 3.0], [-1.0, -1.0]];
        let res = |x: &[f64], out: &mut Vec<[f64; 2]>| {
            out.clear();
            out.extend(pts.iter().map(|p| [x[0] - p[0], x[1] - p[1]]));
        };
        let (x, v, _) = irls_lm(&res, 1.0, &[2.5, -0.5], &[[-5.0, 5.0]; 2], 2000);
        let f = |x: &[f64]| {
            pts.iter()
                .map(|p| (x[0] - p[0]).hypot(x[1] - p[1]))
                .sum::<f64>()
        };
        assert!(v <= f(&[1.0, 1.0]) + 1e-6, "{x:?} {v}");
        // A linear least-distance fit with an exact solution converges tightly.
        let res = |x: &[f64], out: &mut Vec<[f64; 2]>| {
            out.clear();
            for t in 0..6 {
                let t = t as f64;
                out.push([x[0] + x[1] * t - (2.0 + 0.5 * t), x[2] * t - 1.5 * t]);
            }
        };
        let (x, v, _) = irls_lm(&res, 1.0, &[0.0, 0.0, 0.0], &[[-5.0, 5.0]; 3], 2000);
        assert!(v < 1e-6, "{x:?} {v}");
    }

    #[test]
    fn respects_bounds() {
        let f = |x: &[f64]| (x[0] - 10.0).powi(2) + x[1].powi(2);
        let x0 = [0.0, 1.0];
        let (x, _, _) = nelder_mead(&f, &x0, f(&x0), &[0.5; 2], &[[-1.0, 2.0]; 2], 2000);
        assert!((x[0] - 2.0).abs() < 1e-6 && x[1].abs() < 1e-4, "{x:?}");
    }
}
