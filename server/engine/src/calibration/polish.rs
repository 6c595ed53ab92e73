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
/// Plain IRLS: [`irls_lm_radial`] with weight 1.
pub fn irls_lm<R: Fn(&[f64], &mut Vec<[f64; 2]>)>(
    residuals: &R,
    scale: f64,
    x0: &[f64],
    bounds: &[[f64; 2]],
    max_evals: usize,
) -> (Vec<f64>, f64, usize) {
    irls_lm_radial(residuals, scale, x0, bounds, 1.0, max_evals)
}

/// As [`irls_lm`], with the curvature the normal matrix gives each residual
/// along its own direction scaled by `radial`. |r_i| curves only across r_i
/// (its Hessian through J_i is J_iᵀ·(I − r̂r̂ᵀ)·J_i / |r_i|); IRLS's
/// J_iᵀ·J_i / |r_i| (`radial` 1) adds the same curvature along r̂ too, which
/// shortens every step there: on an optimum where that matters (the DH model
/// on the paper's data) it converges linearly, each polish gaining a few
/// 10⁻⁸ mm for its whole budget. 0 is Newton's matrix, which a residual near
/// zero makes wild; between them a fraction keeps the matrix honest and the
/// steps tame.
pub fn irls_lm_radial<R: Fn(&[f64], &mut Vec<[f64; 2]>)>(
    residuals: &R,
    scale: f64,
    x0: &[f64],
    bounds: &[[f64; 2]],
    radial: f64,
    max_evals: usize,
) -> (Vec<f64>, f64, usize) {
    let d = x0.len();
    let norm = |v: &[f64; 2]| (v[0] * v[0] + v[1] * v[1]).sqrt();
    let objective = |r: &[[f64; 2]]| scale * r.iter().map(norm).sum::<f64>();
    let mut x = x0.to_vec();
    let mut r = Vec::new();
    residuals(&x, &mut r);
    let mut fx = objective(&r);
    let mut evals = 1;
    let m = r.len();
    // Flat, allocation-free work space: the Jacobian row of residual i's
    // component c is jac[(2i + c)·d ..][..d]; matrices are row-major d × d.
    let mut jac = vec![0.0f64; 2 * m * d];
    let mut rh = Vec::with_capacity(m);
    let mut xh = x.clone();
    let mut a = vec![0.0f64; d * d];
    let mut g = vec![0.0f64; d];
    let mut damped = vec![0.0f64; d * d];
    let mut step = vec![0.0f64; d];
    let mut lambda = 1e-3;
    let mut xt = vec![0.0; d];
    let mut held = vec![false; d];
    let mut along = vec![0.0f64; d];
    let mut across = vec![0.0f64; d];
    while evals + d < max_evals {
        // Forward-difference Jacobian.
        for j in 0..d {
            let h = 1e-7 * x[j].abs().max(1.0);
            xh.copy_from_slice(&x);
            xh[j] += h;
            residuals(&xh, &mut rh);
            for i in 0..m {
                jac[2 * i * d + j] = (rh[i][0] - r[i][0]) / h;
                jac[(2 * i + 1) * d + j] = (rh[i][1] - r[i][1]) / h;
            }
        }
        evals += d;
        // Weighted normal equations (upper triangle): w_i = 1 / |r_i|.
        a.fill(0.0);
        g.fill(0.0);
        if radial == 1.0 {
            // Plain IRLS: w_i·I (its own loop, the bits of every fit before
            // the radial weight existed).
            for i in 0..m {
                let w = 1.0 / norm(&r[i]).max(1e-9);
                for c in 0..2 {
                    let row = &jac[(2 * i + c) * d..(2 * i + c + 1) * d];
                    let rc = r[i][c];
                    for p in 0..d {
                        let wjp = w * row[p];
                        g[p] -= wjp * rc;
                        let ap = &mut a[p * d..(p + 1) * d];
                        for q in p..d {
                            ap[q] += wjp * row[q];
                        }
                    }
                }
            }
        } else {
            // w_i·(radial·r̂r̂ᵀ + t̂t̂ᵀ), in the residual's own axes: u = r̂ᵀJ_i
            // (along it), t = t̂ᵀJ_i (across it); the gradient is Σ u.
            for i in 0..m {
                let nr = norm(&r[i]).max(1e-9);
                let w = 1.0 / nr;
                let (c0, c1) = (r[i][0] / nr, r[i][1] / nr);
                let j0 = &jac[2 * i * d..(2 * i + 1) * d];
                let j1 = &jac[(2 * i + 1) * d..(2 * i + 2) * d];
                for p in 0..d {
                    along[p] = c0 * j0[p] + c1 * j1[p];
                    across[p] = c0 * j1[p] - c1 * j0[p];
                    g[p] -= along[p];
                }
                for p in 0..d {
                    let (up, tp) = (w * radial * along[p], w * across[p]);
                    let ap = &mut a[p * d..(p + 1) * d];
                    for q in p..d {
                        ap[q] += up * along[q] + tp * across[q];
                    }
                }
            }
        }
        // Parameters at a bound that the descent direction pushes outward
        // are held there this iteration: their clamped steps would bend
        // every step of the others and get it refused, stalling the polish
        // at a minimum on the bound (DH's a1c on the paper's data).
        for j in 0..d {
            let tol = 1e-12 * (bounds[j][1] - bounds[j][0]).abs();
            held[j] = (x[j] <= bounds[j][0] + tol && g[j] < 0.0)
                || (x[j] >= bounds[j][1] - tol && g[j] > 0.0);
        }
        let mut improved = false;
        while evals < max_evals && lambda < 1e12 {
            for p in 0..d {
                for q in p..d {
                    damped[p * d + q] = if held[p] || held[q] {
                        0.0
                    } else {
                        a[p * d + q]
                    };
                }
                damped[p * d + p] += lambda * a[p * d + p].max(1e-12);
            }
            step.copy_from_slice(&g);
            for j in 0..d {
                if held[j] {
                    step[j] = 0.0;
                }
            }
            if !cholesky_solve(&mut damped, d, &mut step) {
                lambda *= 10.0;
                continue;
            }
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

/// As [`irls_lm_radial`] for residuals in which each pair (h, p) of `summed`
/// enters only through `x[h] + x[p]` (a direction along which nothing
/// changes): the polish moves their sum, within the sum of their bounds, in
/// p's place, and splits it back keeping `x[h]` where it was as far as p's
/// bounds allow. Polished as two parameters, rounding noise alone moves the
/// pair along their difference until a bound bends the steps.
pub fn irls_lm_summed<R: Fn(&[f64], &mut Vec<[f64; 2]>)>(
    residuals: &R,
    scale: f64,
    x0: &[f64],
    bounds: &[[f64; 2]],
    summed: &[(usize, usize)],
    radial: f64,
    max_evals: usize,
) -> (Vec<f64>, f64, usize) {
    if summed.is_empty() {
        return irls_lm_radial(residuals, scale, x0, bounds, radial, max_evals);
    }
    let free: Vec<usize> = (0..x0.len())
        .filter(|j| !summed.iter().any(|&(h, _)| h == *j))
        .collect();
    let mut y0: Vec<f64> = free.iter().map(|&j| x0[j]).collect();
    let mut free_bounds: Vec<[f64; 2]> = free.iter().map(|&j| bounds[j]).collect();
    for &(h, p) in summed {
        let k = free
            .iter()
            .position(|&j| j == p)
            .expect("a pair's partner is free");
        y0[k] = x0[h] + x0[p];
        free_bounds[k] = [bounds[h][0] + bounds[p][0], bounds[h][1] + bounds[p][1]];
    }
    let expand = |y: &[f64], x: &mut [f64]| {
        for (&j, &v) in free.iter().zip(y) {
            x[j] = v;
        }
        for &(h, p) in summed {
            let sum = x[p];
            x[p] = (sum - x0[h]).clamp(bounds[p][0], bounds[p][1]);
            x[h] = sum - x[p];
        }
    };
    let full = std::cell::RefCell::new(x0.to_vec());
    let reduced = |y: &[f64], out: &mut Vec<[f64; 2]>| {
        let mut x = full.borrow_mut();
        expand(y, &mut x);
        residuals(&x, out);
    };
    let (y, v, used) = irls_lm_radial(&reduced, scale, &y0, &free_bounds, radial, max_evals);
    let mut x = x0.to_vec();
    expand(&y, &mut x);
    (x, v, used)
}

/// Solves A·x = b in place for a symmetric positive definite `a` (row-major
/// d × d, only the upper triangle read; overwritten by the Cholesky factor
/// Uᵀ·U = A in the upper triangle). False when A is not positive definite.
fn cholesky_solve(a: &mut [f64], d: usize, b: &mut [f64]) -> bool {
    for j in 0..d {
        let mut s = a[j * d + j];
        for k in 0..j {
            s -= a[k * d + j] * a[k * d + j];
        }
        if !(s > 0.0 && s.is_finite()) {
            return false;
        }
        let u = s.sqrt();
        a[j * d + j] = u;
        for i in j + 1..d {
            let mut t = a[j * d + i];
            for k in 0..j {
                t -= a[k * d + j] * a[k * d + i];
            }
            a[j * d + i] = t / u;
        }
    }
    // Uᵀ·y = b, then U·x = y.
    for i in 0..d {
        let mut t = b[i];
        for k in 0..i {
            t -= a[k * d + i] * b[k];
        }
        b[i] = t / a[i * d + i];
    }
    for i in (0..d).rev() {
        let mut t = b[i];
        for k in i + 1..d {
            t -= a[i * d + k] * b[k];
        }
        b[i] = t / a[i * d + i];
    }
    b.iter().all(|v| v.is_finite())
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

    /// Distances to four points, none at the optimum (all residuals stay
    /// away from zero); parameters 0 and 2 enter only through their sum.
    fn four_distances(x: &[f64], out: &mut Vec<[f64; 2]>) {
        let pts = [[0.0, 0.0], [4.0, 0.5], [1.0, 3.0], [3.5, 3.5]];
        out.clear();
        out.extend(pts.iter().map(|p| [x[0] + x[2] - p[0], x[1] - p[1]]));
    }

    #[test]
    fn less_radial_curvature_converges_in_fewer_evaluations_to_the_same_point() {
        let b = [[-10.0, 10.0]; 3];
        let x0 = [0.5, 0.2, 0.0];
        let (xi, vi, ni) = irls_lm_summed(&four_distances, 1.0, &x0, &b, &[(2, 0)], 1.0, 5000);
        let (xr, vr, nr) = irls_lm_summed(&four_distances, 1.0, &x0, &b, &[(2, 0)], 0.3, 5000);
        assert!((vi - vr).abs() < 1e-9, "{vi} against {vr}");
        // The sum is flat near its minimum: 10⁻⁹ in value is µm in place.
        assert!((xi[0] - xr[0]).hypot(xi[1] - xr[1]) < 1e-5, "{xi:?} {xr:?}");
        assert!(nr < ni, "radial 0.3 took {nr} evaluations, plain IRLS {ni}");
    }

    #[test]
    fn a_summed_pair_moves_as_its_sum_and_reaches_past_one_of_its_bounds() {
        // The optimum needs x0 + x2 ≈ 2.09; x2 starts at −1.5 and x0 may not
        // exceed 3, so the sum can be reached only by moving x2 as well.
        let b = [[-10.0, 3.0], [-10.0, 10.0], [-10.0, 10.0]];
        let x0 = [0.5, 0.2, -1.5];
        let (x, v, _) = irls_lm_summed(&four_distances, 1.0, &x0, &b, &[(2, 0)], 0.3, 5000);
        // The same optimum as the problem without the third parameter.
        let two = |y: &[f64], out: &mut Vec<[f64; 2]>| four_distances(&[y[0], y[1], 0.0], out);
        let (y, w, _) = irls_lm(&two, 1.0, &[0.5, 0.2], &[[-10.0, 10.0]; 2], 5000);
        assert!((v - w).abs() < 1e-9, "{v} against {w}");
        assert!((x[0] + x[2] - y[0]).abs() < 1e-5 && (x[1] - y[1]).abs() < 1e-5);
        // Within their bounds: x0 at its upper bound, x2 moved only as far
        // as that needs.
        assert_eq!(x[0], 3.0);
        assert!((x[2] - (y[0] - 3.0)).abs() < 1e-5, "{x:?}");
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
    fn cholesky_solves_a_small_spd_system() {
        // A = [[4, 2, 0.4], [2, 5, 1], [0.4, 1, 3]], x = (1, −2, 0.5).
        let full = [4.0, 2.0, 0.4, 2.0, 5.0, 1.0, 0.4, 1.0, 3.0];
        let x = [1.0, -2.0, 0.5];
        let mut b: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| full[i * 3 + j] * x[j]).sum())
            .collect();
        let mut a = full;
        assert!(cholesky_solve(&mut a, 3, &mut b));
        for (got, want) in b.iter().zip(x) {
            assert!((got - want).abs() < 1e-12, "{b:?}");
        }
        let mut singular = [1.0, 1.0, 1.0, 1.0];
        assert!(!cholesky_solve(&mut singular, 2, &mut [1.0, 2.0]));
    }

    #[test]
    fn respects_bounds() {
        let f = |x: &[f64]| (x[0] - 10.0).powi(2) + x[1].powi(2);
        let x0 = [0.0, 1.0];
        let (x, _, _) = nelder_mead(&f, &x0, f(&x0), &[0.5; 2], &[[-1.0, 2.0]; 2], 2000);
        assert!((x[0] - 2.0).abs() < 1e-6 && x[1].abs() < 1e-4, "{x:?}");
    }
}
