//! What the contacts alone say about the cell: the pen tip in the hand and the
//! screen's pose in the base frame, fitted to automatic (or manual) touches,
//! each a hand pose read from the controller and the contact point the tablet
//! measured. No camera, no landmark: this is what lets the arm find the
//! screen and touch it without anyone jogging it.
//!
//! The model: for touch i with hand pose Hᵢ and contact (xᵢ, yᵢ) CSS px,
//! Hᵢ·p = T·(k·xᵢ, k·yᵢ, 0), with p the pen tip in the hand, T the screen's
//! pose (the tablet frame: x right and y down the page, z into the glass) and
//! k mm per CSS px. A Levenberg–Marquardt fit of p and T, with two weak priors
//! that only speak where the touches are silent: the pen tip near the
//! operator's rough length along the flange axis (± its stated error), and
//! the screen near a prior orientation. With straight-down touches only, the
//! pen length and the screen's height are one quantity (the gauge); the prior
//! splits it, and the straight-down poses the planner then predicts do not
//! depend on how.
//!
//! Robust to a bad contact (a slipped pen, a hand pose read late): a contact
//! whose misfit stays beyond [`OUTLIER_SIGMAS`] of the contacts' σ is left
//! out of the fit, worst first, and named in [`Estimate::dropped`] (the
//! touch itself stays recorded). The fit starts from the prior and, when the
//! caller has one, from the previous estimate, and keeps the better.
//!
//! Pure: values in, values out; no I/O, no clock, no logging.

use nalgebra::{
    DMatrix, DVector, Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};

use crate::geometry::DensoPose;

/// One touch the fit uses: the hand pose and the contact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactSample {
    /// The hand pose read from the controller with the pen on the glass.
    pub hand: DensoPose,
    /// The contact the tablet measured, CSS px.
    pub contact: [f64; 2],
}

/// What is known before any touch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    /// The pen tip in the hand frame, mm (the operator's rough length along
    /// the flange's z axis, or a manual touch's fit).
    pub pen_tip: [f64; 3],
    /// How far off the pen tip may be, mm per axis (one σ).
    pub pen_sigma_mm: f64,
    /// The screen's pose guessed before any touch (its turn in its own plane
    /// and its position along it are not held to the guess at all).
    pub screen: Isometry3<f64>,
    /// How far off the screen's height (along the guessed normal) may be, mm
    /// (one σ).
    pub screen_height_sigma_mm: f64,
    /// How far the screen may be tilted from the guess, rad (one σ).
    pub screen_tilt_sigma_rad: f64,
    /// mm per CSS px of the screen.
    pub mm_per_css_px: f64,
    /// The contacts' measurement error, mm (digitiser and arm together).
    pub contact_sigma_mm: f64,
}

/// The fitted pen tip and screen, with what they predict.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// The pen tip in the hand frame, mm.
    pub pen_tip: Vector3<f64>,
    /// The screen's pose in the base frame (tablet frame, see the module).
    pub screen: Isometry3<f64>,
    /// mm per CSS px.
    pub mm_per_css_px: f64,
    /// Touches fitted (the dropped ones not counted).
    pub touches: usize,
    /// RMS of the kept contacts' misfit, mm.
    pub rms_mm: f64,
    /// The contacts left out of the fit (misfit far beyond their σ), in the
    /// order they were dropped.
    pub dropped: Vec<Dropped>,
    /// The parameters' covariance (pen tip 3, screen translation 3, screen
    /// rotation 3 as a rotation vector on the left), mm² and rad².
    covariance: DMatrix<f64>,
}

/// A contact the fit left out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dropped {
    /// Its index in the samples given to [`fit`].
    pub index: usize,
    /// Its misfit when it was dropped (the fit with it), mm.
    pub misfit_mm: f64,
}

/// A contact whose misfit is beyond this many σ of the contacts' error is
/// left out (a slipped pen, a contact read late); 5 σ at the default 0.2 mm
/// is 1 mm, ten times what a good contact misses by on the simulated cell.
pub const OUTLIER_SIGMAS: f64 = 5.0;

/// Contacts are only dropped while more than this many are kept, and never
/// more than a third of them: with fewer, a bad contact far from the others
/// is fitted by tilting the screen and the good ones look wrong instead.
const MIN_KEPT: usize = 8;

/// Parameters: pen tip (3), screen translation (3), rotation vector δ with
/// R = exp(δ)·R₀ (3).
const N_PARAMS: usize = 9;

/// The σ of the "free" priors: the screen's position along its plane, mm,
/// and its turn in it, rad (large against anything a touch says, small
/// enough to keep the normal equations well conditioned).
const FREE_MM: f64 = 1e3;
const FREE_RAD: f64 = 10.0;

impl Prior {
    /// The estimate before any touch: the prior itself.
    pub fn estimate(&self) -> Estimate {
        fit(self, &[])
    }

    /// The parameters of the prior (the pen tip, the screen, no turn).
    fn theta(&self) -> DVector<f64> {
        let mut theta = DVector::zeros(N_PARAMS);
        theta
            .fixed_rows_mut::<3>(0)
            .copy_from(&Vector3::from(self.pen_tip));
        theta
            .fixed_rows_mut::<3>(3)
            .copy_from(&self.screen.translation.vector);
        theta
    }
}

/// Fits the pen tip and the screen to `samples` under `prior`, starting from
/// the prior.
pub fn fit(prior: &Prior, samples: &[ContactSample]) -> Estimate {
    fit_from(prior, samples, None)
}

/// Fits the pen tip and the screen to `samples` under `prior`, from the prior
/// and from `start` (the previous estimate, if any), keeping the better;
/// then leaves out, worst first, contacts whose misfit stays beyond
/// [`OUTLIER_SIGMAS`].
pub fn fit_from(prior: &Prior, samples: &[ContactSample], start: Option<&Estimate>) -> Estimate {
    let r0 = prior.screen.rotation;
    let mut starts = vec![prior.theta()];
    if let Some(e) = start {
        let mut t = DVector::zeros(N_PARAMS);
        t.fixed_rows_mut::<3>(0).copy_from(&e.pen_tip);
        t.fixed_rows_mut::<3>(3)
            .copy_from(&e.screen.translation.vector);
        t.fixed_rows_mut::<3>(6)
            .copy_from(&(e.screen.rotation * r0.inverse()).scaled_axis());
        starts.push(t);
    }
    let mut kept: Vec<usize> = (0..samples.len()).collect();
    let (mut theta, _) = starts
        .into_iter()
        .map(|t| levenberg_marquardt(prior, samples, t))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("at least the prior's start");
    let mut dropped = Vec::new();
    loop {
        let (pen_tip, screen) = unpack(&theta, &r0);
        let worst = kept
            .iter()
            .enumerate()
            .map(|(at, &i)| {
                let m = contact_misfit(&pen_tip, &screen, prior.mm_per_css_px, &samples[i]).norm();
                (at, i, m)
            })
            .max_by(|a, b| a.2.total_cmp(&b.2));
        let Some((at, index, misfit_mm)) = worst else {
            break;
        };
        let may_drop = kept.len() > MIN_KEPT && 3 * (dropped.len() + 1) <= samples.len();
        if misfit_mm <= OUTLIER_SIGMAS * prior.contact_sigma_mm || !may_drop {
            break;
        }
        kept.remove(at);
        dropped.push(Dropped { index, misfit_mm });
        let subset: Vec<ContactSample> = kept.iter().map(|&i| samples[i]).collect();
        theta = levenberg_marquardt(prior, &subset, theta).0;
    }
    let subset: Vec<ContactSample> = kept.iter().map(|&i| samples[i]).collect();
    let residuals = |th: &DVector<f64>| residuals(prior, &subset, th);
    let current = residuals(&theta);
    let j = jacobian(&residuals, &theta, &current);
    let covariance = (j.transpose() * &j)
        .try_inverse()
        .unwrap_or_else(|| DMatrix::from_diagonal_element(N_PARAMS, N_PARAMS, 1e6));
    let (pen_tip, screen) = unpack(&theta, &r0);
    let rms_mm = if subset.is_empty() {
        0.0
    } else {
        let sum: f64 = subset
            .iter()
            .map(|s| contact_misfit(&pen_tip, &screen, prior.mm_per_css_px, s).norm_squared())
            .sum();
        (sum / subset.len() as f64).sqrt()
    };
    Estimate {
        pen_tip,
        screen,
        mm_per_css_px: prior.mm_per_css_px,
        touches: subset.len(),
        rms_mm,
        dropped,
        covariance,
    }
}

/// The least-squares fit from `theta`: the parameters and their cost.
fn levenberg_marquardt(
    prior: &Prior,
    samples: &[ContactSample],
    mut theta: DVector<f64>,
) -> (DVector<f64>, f64) {
    let residuals = |th: &DVector<f64>| residuals(prior, samples, th);
    let mut lambda = 1e-3;
    let mut current = residuals(&theta);
    let mut cost = current.norm_squared();
    for _ in 0..200 {
        let j = jacobian(&residuals, &theta, &current);
        let jt = j.transpose();
        let jtj = &jt * &j;
        let g = &jt * &current;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for i in 0..N_PARAMS {
                a[(i, i)] += lambda * (1.0 + jtj[(i, i)]);
            }
            let Some(step) = a.lu().solve(&(-&g)) else {
                lambda *= 10.0;
                continue;
            };
            let next = &theta + &step;
            let r = residuals(&next);
            let c = r.norm_squared();
            if c < cost {
                let small = step.norm() < 1e-10 * (1.0 + theta.norm());
                theta = next;
                current = r;
                let done = small || (cost - c) < 1e-14 * (1.0 + cost);
                cost = c;
                lambda = (lambda / 10.0).max(1e-12);
                improved = !done;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (theta, cost)
}

fn unpack(theta: &DVector<f64>, r0: &UnitQuaternion<f64>) -> (Vector3<f64>, Isometry3<f64>) {
    let p = Vector3::new(theta[0], theta[1], theta[2]);
    let t = Vector3::new(theta[3], theta[4], theta[5]);
    let d = Vector3::new(theta[6], theta[7], theta[8]);
    let r = UnitQuaternion::from_scaled_axis(d) * r0;
    (p, Isometry3::from_parts(Translation3::from(t), r))
}

fn contact_misfit(
    pen_tip: &Vector3<f64>,
    screen: &Isometry3<f64>,
    k: f64,
    s: &ContactSample,
) -> Vector3<f64> {
    let tip = s.hand.to_isometry() * Point3::from(*pen_tip);
    let on_screen = screen * Point3::new(k * s.contact[0], k * s.contact[1], 0.0);
    tip - on_screen
}

fn residuals(prior: &Prior, samples: &[ContactSample], theta: &DVector<f64>) -> DVector<f64> {
    let (p, screen) = unpack(theta, &prior.screen.rotation);
    let mut r = DVector::zeros(3 * samples.len() + 9);
    for (i, s) in samples.iter().enumerate() {
        let m = contact_misfit(&p, &screen, prior.mm_per_css_px, s) / prior.contact_sigma_mm;
        r.fixed_rows_mut::<3>(3 * i).copy_from(&m);
    }
    let n = 3 * samples.len();
    let dp = (p - Vector3::from(prior.pen_tip)) / prior.pen_sigma_mm;
    r.fixed_rows_mut::<3>(n).copy_from(&dp);
    // In the guessed screen's frame: tilt (x, y) held to the guess, the turn
    // in the plane (z) and the position along the plane free but for a very
    // weak pull, so that no touch at all still gives a well-posed estimate.
    let to_local = prior.screen.rotation.inverse();
    let d = to_local * Vector3::new(theta[6], theta[7], theta[8]);
    let tilt = prior.screen_tilt_sigma_rad;
    r.fixed_rows_mut::<3>(n + 3)
        .copy_from(&Vector3::new(d.x / tilt, d.y / tilt, d.z / FREE_RAD));
    let dt = to_local * (screen.translation.vector - prior.screen.translation.vector);
    r.fixed_rows_mut::<3>(n + 6).copy_from(&Vector3::new(
        dt.x / FREE_MM,
        dt.y / FREE_MM,
        dt.z / prior.screen_height_sigma_mm,
    ));
    r
}

fn jacobian(
    f: &impl Fn(&DVector<f64>) -> DVector<f64>,
    theta: &DVector<f64>,
    at: &DVector<f64>,
) -> DMatrix<f64> {
    let mut j = DMatrix::zeros(at.len(), N_PARAMS);
    for c in 0..N_PARAMS {
        let h = if c < 6 { 1e-5 } else { 1e-7 };
        let (mut a, mut b) = (theta.clone(), theta.clone());
        a[c] += h;
        b[c] -= h;
        j.set_column(c, &((f(&a) - f(&b)) / (2.0 * h)));
    }
    j
}

impl Estimate {
    /// The screen's outward normal (away from the glass, towards the pen) in
    /// the base frame.
    pub fn outward_normal(&self) -> Vector3<f64> {
        self.screen.rotation * -Vector3::z()
    }

    /// The base-frame point of the page point (x, y) CSS px.
    pub fn page_to_base(&self, x: f64, y: f64) -> Point3<f64> {
        let k = self.mm_per_css_px;
        self.screen * Point3::new(k * x, k * y, 0.0)
    }

    /// The page point (CSS px) under a base-frame point, and its height above
    /// the glass, mm.
    pub fn base_to_page(&self, p: &Point3<f64>) -> (f64, f64, f64) {
        let q = self.screen.inverse() * p;
        (q.x / self.mm_per_css_px, q.y / self.mm_per_css_px, -q.z)
    }

    /// The hand pose with orientation `rotation` that puts the pen tip
    /// `height` mm above the page point (x, y) (negative: below the glass).
    pub fn hand_for(&self, x: f64, y: f64, rotation: &Rotation3<f64>, height: f64) -> DensoPose {
        let tip = self.page_to_base(x, y) + self.outward_normal() * height;
        let hand = tip - rotation * self.pen_tip;
        let iso = Isometry3::from_parts(
            Translation3::from(hand.coords),
            UnitQuaternion::from_rotation_matrix(rotation),
        );
        DensoPose::from_isometry(&iso)
    }

    /// Where the pen tip is at `hand`: the page point under it and its height
    /// above the glass.
    pub fn tip_on_page(&self, hand: &DensoPose) -> (f64, f64, f64) {
        self.base_to_page(&(hand.to_isometry() * Point3::from(self.pen_tip)))
    }

    /// One σ of the predicted tip height above the glass at `hand` (the
    /// parameters' uncertainty propagated, mm).
    pub fn height_sigma_mm(&self, hand: &DensoPose) -> f64 {
        let f = |e: &Estimate| e.tip_on_page(hand).2;
        self.propagate(f).sqrt()
    }

    /// One σ of the predicted contact point at `hand`, mm on the glass (the
    /// larger of the two in-plane directions' σ).
    pub fn contact_sigma_mm(&self, hand: &DensoPose) -> f64 {
        let k = self.mm_per_css_px;
        let fx = |e: &Estimate| e.tip_on_page(hand).0 * k;
        let fy = |e: &Estimate| e.tip_on_page(hand).1 * k;
        self.propagate(fx).max(self.propagate(fy)).sqrt()
    }

    /// Variance of `f(estimate)` by first-order propagation.
    fn propagate(&self, f: impl Fn(&Estimate) -> f64) -> f64 {
        let base = f(self);
        let mut grad = DVector::zeros(N_PARAMS);
        for c in 0..N_PARAMS {
            let h = if c < 6 { 1e-4 } else { 1e-6 };
            let mut e = self.clone();
            match c {
                0..=2 => e.pen_tip[c] += h,
                3..=5 => e.screen.translation.vector[c - 3] += h,
                _ => {
                    let mut d = Vector3::zeros();
                    d[c - 6] = h;
                    e.screen.rotation = UnitQuaternion::from_scaled_axis(d) * e.screen.rotation;
                }
            }
            grad[c] = (f(&e) - base) / h;
        }
        (grad.transpose() * &self.covariance * &grad)[(0, 0)].max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cell of its own: the pen tip in the hand, the screen's pose, mm per
    /// CSS px (a screen turned and slightly tilted, a pen 22 mm off axis).
    struct Truth {
        pen: Vector3<f64>,
        screen: Isometry3<f64>,
        k: f64,
    }

    fn truth() -> Truth {
        let rotation = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.03)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.6)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        Truth {
            pen: Vector3::new(-0.5, -22.3, 150.0),
            screen: Isometry3::from_parts(Translation3::new(250.0, -60.0, 40.0), rotation),
            k: 0.0951,
        }
    }

    impl Truth {
        /// The hand pose touching page (x, y) with yaw φ, leaned `tilt_deg`.
        fn touch(&self, x: f64, y: f64, phi_deg: f64, tilt_deg: f64) -> ContactSample {
            let lean = Rotation3::from_axis_angle(&Vector3::x_axis(), tilt_deg.to_radians());
            let r = lean * DensoPose::downward(0.0, 0.0, 0.0, phi_deg).rotation();
            let tip = self.screen * Point3::new(self.k * x, self.k * y, 0.0);
            let hand = tip - r * self.pen;
            let iso = Isometry3::from_parts(
                Translation3::from(hand.coords),
                UnitQuaternion::from_rotation_matrix(&r),
            );
            ContactSample {
                hand: DensoPose::from_isometry(&iso),
                contact: [x, y],
            }
        }

        /// The rough prior: the pen 20 mm long, on the flange's axis; the
        /// screen level, 25° off in its plane, 15 mm too low.
        fn prior(&self) -> Prior {
            let level = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.6 + 0.45)
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
            let mut t = self.screen.translation;
            t.vector.z -= 15.0;
            Prior {
                pen_tip: [0.0, 0.0, self.pen.z + 20.0],
                pen_sigma_mm: 20.0,
                screen: Isometry3::from_parts(t, level),
                screen_height_sigma_mm: 30.0,
                screen_tilt_sigma_rad: 0.25,
                mm_per_css_px: self.k,
                contact_sigma_mm: 0.2,
            }
        }

        /// Four bootstrap-like touches near the middle, then a spread of
        /// straight and leaned ones.
        fn touches(&self) -> Vec<ContactSample> {
            let mut v = vec![
                self.touch(690.0, 630.0, 0.0, 0.0),
                self.touch(575.0, 530.0, 90.0, 0.0),
                self.touch(810.0, 515.0, -90.0, 0.0),
                self.touch(720.0, 600.0, 45.0, 0.0),
            ];
            for i in 0..14 {
                let (x, y) = (
                    360.0 + 110.0 * f64::from(i % 6),
                    120.0 + 110.0 * f64::from(i / 6),
                );
                let phi = -90.0 + 180.0 * ((f64::from(i) + 0.5) * 0.618).fract();
                let tilt = if i % 2 == 1 { 8.0 } else { 0.0 };
                v.push(self.touch(x, y, phi, tilt));
            }
            v
        }

        /// How far `e` puts the tip of a hand touching page (x, y), mm
        /// (in the plane and in height).
        fn miss(&self, e: &Estimate, x: f64, y: f64, phi: f64, tilt: f64) -> f64 {
            let lean = Rotation3::from_axis_angle(&Vector3::x_axis(), tilt.to_radians());
            let r = lean * DensoPose::downward(0.0, 0.0, 0.0, phi).rotation();
            let hand = e.hand_for(x, y, &r, 0.0).to_isometry();
            let tip = hand * Point3::from(self.pen);
            let aimed = self.screen * Point3::new(self.k * x, self.k * y, 0.0);
            (tip - aimed).norm()
        }
    }

    #[test]
    fn each_fit_from_the_last_one_stays_with_the_truth_and_drops_nothing_good() {
        let t = truth();
        let prior = t.prior();
        let samples = t.touches();
        let mut last: Option<Estimate> = None;
        for n in 1..=samples.len() {
            let e = fit_from(&prior, &samples[..n], last.as_ref());
            assert!(e.dropped.is_empty(), "{n}: {:?}", e.dropped);
            assert_eq!(e.touches, n);
            assert!(e.rms_mm < 0.05, "{n}: {e:?}");
            if n >= 4 {
                // Straight down anywhere on the screen: right to well under
                // a millimetre (the pen's length may still be the prior's).
                let m = t.miss(&e, 400.0, 200.0, 30.0, 0.0);
                assert!(m < 0.5, "{n} touches: {m} mm");
            }
            last = Some(e);
        }
        // The leaned touches pinned the pen, the same from either start.
        let e = last.unwrap();
        assert!((e.pen_tip - t.pen).norm() < 0.05, "{e:?}");
        let cold = fit(&prior, &samples);
        assert!((cold.pen_tip - t.pen).norm() < 0.05, "{cold:?}");
    }

    #[test]
    fn a_contact_read_two_millimetres_early_is_left_out_and_named() {
        let t = truth();
        let prior = t.prior();
        let mut samples = t.touches();
        // Touch 11's hand pose was read with the pen 2 mm short of the glass
        // (the pen pulled out of its holder, say).
        let bad = 11;
        samples[bad].hand.z += 2.0;
        let e = fit_from(&prior, &samples, None);
        assert_eq!(e.dropped.len(), 1, "{:?}", e.dropped);
        assert_eq!(e.dropped[0].index, bad);
        assert!(e.dropped[0].misfit_mm > 1.0, "{:?}", e.dropped);
        assert_eq!(e.touches, samples.len() - 1);
        assert!(e.rms_mm < 0.05, "{e:?}");
        assert!((e.pen_tip - t.pen).norm() < 0.05, "{e:?}");
        assert!(t.miss(&e, 900.0, 300.0, -45.0, 8.0) < 0.1);
        // Kept in, it would have cost the rest: the plain least squares
        // with every contact (more than the 5 σ allowed) is what is avoided.
        let everything = levenberg_marquardt(&prior, &samples, prior.theta()).0;
        let (pen, _) = unpack(&everything, &prior.screen.rotation);
        assert!((pen - t.pen).norm() > 0.08, "{pen}");
    }

    #[test]
    fn too_few_contacts_to_tell_which_is_wrong_drop_nothing() {
        let t = truth();
        let prior = t.prior();
        let mut samples: Vec<ContactSample> = t.touches().into_iter().take(8).collect();
        samples[6].hand.z += 2.0;
        let e = fit_from(&prior, &samples, None);
        assert!(e.dropped.is_empty(), "{:?}", e.dropped);
        assert_eq!(e.touches, 8);
        // One more good one, and it is found.
        samples.push(t.touch(1000.0, 600.0, 10.0, 0.0));
        let e = fit_from(&prior, &samples, None);
        assert_eq!(e.dropped.len(), 1, "{:?}", e.dropped);
        assert_eq!(e.dropped[0].index, 6);
    }
}
