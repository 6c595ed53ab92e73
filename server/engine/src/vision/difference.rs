//! Detection on a coded capture ([`super::pages::Pages`]): spots found in the
//! difference blank − every landmark, identified by the code the coded pages
//! spell at each, centred on all the pages together, checked against the
//! layout's geometry. Pure.
//!
//! 1. The blank pages' mean minus the page with every landmark: the screen's
//!    structure, its moiré, vignetting, glare, dust, reflections — everything
//!    the pages share — cancels; what is left is the landmarks and the noise.
//!    That the two blank pages agree (to their noise) shows nothing moved.
//! 2. Spots as in a single frame ([`super::blobs::find_in`]): matched filter,
//!    threshold from the difference's measured noise, fitted centres.
//! 3. Each spot's strength on each coded page, relative to the page with every
//!    landmark: ≈ 1 where its landmark was drawn, ≈ 0 where not. A ratio
//!    within [`BIT_TOLERANCE`] of one of them and at least [`BIT_SIGMAS`]
//!    standard errors from the other is a bit; the bits spell a layout index
//!    ([`super::coded::Plan::decode`]) or the spot is a stray.
//! 4. Each identified landmark's centre is fitted again on the mean of the
//!    pages without it minus the mean of those with it: every frame of the
//!    capture counts, half the noise of the first difference.
//! 5. A homography from page to image through the identified landmarks names
//!    one drawn off its place (misplaced) and predicts where a missing one
//!    should be (out of view, covered by something dark on the blank page, or
//!    simply not there). A landmark seen where the blank page is dark is
//!    covered too: seen through the pen's shadow, dimmed and cut by its edge.

use protocol::layout::Layout;

use super::blobs::{self, depth_at};
use super::coded::{PageRole, Plan};
use super::pages::Pages;
use super::plane::{Plane, robust_sigma};
use super::spot::{self, Spot};
use super::{
    Analysis, BlobQuality, DetectorConfig, LandmarkObservation, LandmarkReport, Method, Problem,
    Stray, StrayReason, VisionError, assign, check_layout, robust_model,
};

/// A coded page's ratio this close to 0 or 1 reads as a bit.
pub const BIT_TOLERANCE: f64 = 0.35;
/// … and this many standard errors away from the other value.
pub const BIT_SIGMAS: f64 = 3.0;
/// The blank pages may differ by this many times their expected noise (RMS)
/// before the capture is refused (the arm, the camera or the tablet moved).
/// Pages of a still scene differ by 0.95 × it on the simulated cell; the
/// camera moved 0.3 mm (about a pixel) between them, by 1.75 ×.
const MOVED_RATIO: f64 = 1.4;
/// Below this fraction of the screen's level, the blank page is dark at a
/// missing landmark's place: something covers it.
const COVERED_LEVEL: f32 = 0.6;

/// Detects the layout's landmarks in a coded capture.
///
/// # Errors
/// See [`VisionError`]: every per-landmark failure names the landmark id.
pub fn detect_pages(
    pages: &Pages,
    layout: &Layout,
    config: &DetectorConfig,
) -> Result<super::Detection, VisionError> {
    analyse_pages(pages, layout, config).detection()
}

/// Runs the whole coded pipeline and keeps everything it found, for the
/// overlay and for [`Analysis::detection`]. Never panics on any pages.
pub fn analyse_pages(pages: &Pages, layout: &Layout, config: &DetectorConfig) -> Analysis {
    let coded = Method::Coded;
    if let Err(e) = check_layout(layout) {
        return Analysis::failed(coded, Vec::new(), e);
    }
    let plan = Plan::for_layout(layout);
    if let Err(why) = check_pages(pages, &plan) {
        return Analysis::failed(coded, Vec::new(), VisionError::InvalidPages(why));
    }
    let ids: Vec<u32> = plan.ids().to_vec();
    let blanks = pages.with_role(PageRole::Blank);
    let all_page = pages.with_role(PageRole::All)[0];
    let blank = pages.grey_of(&blanks);
    let mut sample: Vec<f32> = blank.data.iter().step_by(37).copied().collect();
    let mid = sample.len() / 2;
    let screen_level = f64::from(*sample.select_nth_unstable_by(mid, f32::total_cmp).1);
    if screen_level < config.min_screen_level {
        return Analysis::failed(
            coded,
            Vec::new(),
            VisionError::NoScreen {
                level: screen_level,
                needed: config.min_screen_level,
            },
        );
    }
    let difference = blank.minus(&pages.grey(all_page));

    // Per-frame noise of the grey, from the difference (mostly noise: the
    // landmarks are a few hundred of its pixels).
    let frames = |ps: &[usize]| f64::from(ps.iter().map(|&p| pages.frames(p)).sum::<u32>());
    let spread = |plane: &Plane| {
        let mut s: Vec<f32> = plane.data.iter().step_by(7).copied().collect();
        robust_sigma(&mut s)
    };
    let per_frame =
        spread(&difference) / (1.0 / frames(&blanks) + 1.0 / frames(&[all_page])).sqrt();
    if let [first, .., last] = blanks[..] {
        let changed = pages.grey(last).minus(&pages.grey(first));
        let expected = per_frame * (1.0 / frames(&[first]) + 1.0 / frames(&[last])).sqrt();
        // The RMS, not a robust spread: a move shows where the picture has
        // structure (the page's border, a landmark's surroundings, the
        // moiré), a small part of the pixels that a robust spread ignores.
        let n = changed.data.len().max(1) as f64;
        let rms = (changed
            .data
            .iter()
            .map(|&d| f64::from(d) * f64::from(d))
            .sum::<f64>()
            / n)
            .sqrt();
        let ratio = rms / expected.max(1e-6);
        if ratio > MOVED_RATIO {
            let mut a = Analysis::failed(coded, Vec::new(), VisionError::SceneMoved { ratio });
            a.difference = Some(difference);
            return a;
        }
    }

    let found = match blobs::find_in(&difference, &blank, screen_level, config, false) {
        Ok(found) => found,
        Err(e) => return Analysis::failed(coded, Vec::new(), e),
    };
    let all = found.blobs;
    let accepted: Vec<usize> = (0..all.len())
        .filter(|&i| all[i].rejected.is_none())
        .collect();
    let failed = |all: Vec<_>, e, difference| {
        let mut a = Analysis::failed(coded, all, e);
        a.difference = Some(difference);
        a
    };
    if accepted.is_empty() {
        return failed(all, VisionError::NoBlobs { ids }, difference);
    }
    if accepted.len() > config.max_blobs {
        let found = accepted.len();
        let e = VisionError::TooManyBlobs {
            found,
            limit: config.max_blobs,
        };
        return failed(all, e, difference);
    }

    // Read each spot's code.
    let limits = blobs::fit_limits(config, false);
    let coded_pages: Vec<usize> = (0..plan.pages.len())
        .filter(|&p| matches!(plan.pages[p].role, PageRole::Bit(_) | PageRole::Parity))
        .collect();
    let page_differences: Vec<Plane> = coded_pages
        .iter()
        .map(|&p| blank.minus(&pages.grey(p)))
        .collect();
    let blank_change = match blanks[..] {
        [first, .., last] => Some(pages.grey(last).minus(&pages.grey(first))),
        _ => None,
    };
    let mut identified: Vec<Vec<usize>> = vec![Vec::new(); plan.ids().len()];
    let mut strays = Vec::new();
    for &i in &accepted {
        let b = &all[i];
        let spot = Spot {
            u: b.u,
            v: b.v,
            width: b.width_px,
            volume: b.volume,
            background: 0.0,
            residual_rms: 0.0,
        };
        match read_code(
            &spot,
            &plan,
            pages,
            &coded_pages,
            &page_differences,
            blank_change.as_ref(),
            (&blanks, per_frame),
            limits.radius,
        ) {
            Ok(k) => identified[k].push(i),
            Err(reason) => strays.push(Stray { blob: i, reason }),
        }
    }
    if identified.iter().all(Vec::is_empty) {
        let spots = accepted.len();
        let mut a = failed(all, VisionError::NoCode { spots, ids }, difference);
        a.strays = strays;
        a.unassigned = accepted;
        return a;
    }

    // Centre each on every page of the capture.
    let mut centres: Vec<Option<Spot>> = vec![None; plan.ids().len()];
    for (k, blobs_k) in identified.iter().enumerate() {
        if let [only] = blobs_k[..] {
            let b = &all[only];
            centres[k] = Some(refine(pages, &plan, k, b, &limits).unwrap_or(Spot {
                u: b.u,
                v: b.v,
                width: b.width_px,
                volume: b.volume,
                background: 0.0,
                residual_rms: 0.0,
            }));
        }
    }

    // The layout's geometry: a homography through the identified landmarks.
    let page: Vec<(f64, f64)> = layout.landmarks.iter().map(|l| (l.x, l.y)).collect();
    let image: Vec<(f64, f64)> = centres
        .iter()
        .map(|c| c.map_or((f64::NAN, f64::NAN), |s| (s.u, s.v)))
        .collect();
    let matches: Vec<Option<usize>> = (0..page.len()).map(|k| centres[k].map(|_| k)).collect();
    let (src, dst): (Vec<_>, Vec<_>) = matches
        .iter()
        .enumerate()
        .filter_map(|(k, m)| m.map(|m| (page[k], image[m])))
        .unzip();
    let model = assign::fit(&src, &dst)
        .map(|start| robust_model(&start, &matches, &page, &image, config.max_residual_px));
    let depth = pages.depth();
    let (w, h) = (pages.width, pages.height);
    let mut residuals = Vec::new();
    let mut reports = Vec::with_capacity(layout.len());
    for (k, landmark) in layout.landmarks.iter().enumerate() {
        let predicted = model.and_then(|m| assign::apply(&m, page[k]));
        let mut report = LandmarkReport {
            id: landmark.id,
            predicted,
            observation: None,
            problem: None,
        };
        match (&identified[k][..], centres[k]) {
            ([_, _, ..], _) => {
                // Two spots with one landmark's code: the stronger is chosen.
                let mut by_strength = identified[k].clone();
                by_strength.sort_by(|&a, &b| all[b].volume.total_cmp(&all[a].volume));
                let at = |i: usize| (all[i].u, all[i].v);
                report.problem = Some(Problem::Ambiguous {
                    chosen: at(by_strength[0]),
                    others: by_strength[1..].iter().map(|&i| at(i)).collect(),
                });
            }
            (&[i], Some(c)) => {
                let at = (c.u, c.v);
                let residual = predicted.map_or(0.0, |p| (at.0 - p.0).hypot(at.1 - p.1));
                let d = depth_at(&depth, pages.depth_scale_mm, at, config.depth_radius_px);
                if let Some(covered) = covered_at(&blank, screen_level, at, (w, h)) {
                    // Seen through something dark (a pen's shadow, a hand):
                    // dimmed, and cut where its edge crosses the spot.
                    report.problem = Some(covered);
                } else if residual > config.max_residual_px {
                    report.problem = Some(Problem::Misplaced {
                        at,
                        residual_px: residual,
                    });
                } else if d.valid < config.min_depth_pixels {
                    report.problem = Some(Problem::DepthHole {
                        at,
                        valid: d.valid,
                        needed: config.min_depth_pixels,
                    });
                } else {
                    residuals.push(residual);
                    let level = f64::from(blank.at(at.0.round() as usize, at.1.round() as usize));
                    report.observation = Some(LandmarkObservation {
                        id: landmark.id,
                        u: at.0,
                        v: at.1,
                        depth_mm: d.median_mm,
                        quality: BlobQuality {
                            area_px: all[i].area_px,
                            contrast: c.peak() / level.max(1.0),
                            depth_spread_mm: d.spread_mm,
                        },
                    });
                }
            }
            _ => {
                report.problem = Some(match predicted {
                    None => Problem::Missing {
                        predicted: (f64::NAN, f64::NAN),
                    },
                    Some(p) => explain_missing(&blank, screen_level, p, (w, h)),
                });
            }
        }
        reports.push(report);
    }
    let fit_residual_px = (!residuals.is_empty())
        .then(|| (residuals.iter().map(|r| r * r).sum::<f64>() / residuals.len() as f64).sqrt());
    Analysis {
        method: coded,
        unassigned: strays.iter().map(|s| s.blob).collect(),
        blobs: all,
        landmarks: reports,
        strays,
        fit_residual_px,
        noise_grey: Some(found.noise_sigma),
        difference: Some(difference),
        fatal: None,
    }
}

/// The pages fit the plan: the same roles and drawings in the same order, and
/// frames on each.
fn check_pages(pages: &Pages, plan: &Plan) -> Result<(), String> {
    if pages.pages.len() != plan.pages.len() {
        return Err(format!(
            "{} pages, but this layout's capture has {}",
            pages.pages.len(),
            plan.pages.len()
        ));
    }
    for (i, (got, want)) in pages.pages.iter().zip(&plan.pages).enumerate() {
        if got.role != want.role || got.draw != want.draw {
            return Err(format!(
                "page {} is the {} page of another layout (this layout's is the {} page)",
                i + 1,
                got.role,
                want.role
            ));
        }
        if got.frames == 0 {
            return Err(format!("page {} ({}) has no frame", i + 1, got.role));
        }
    }
    Ok(())
}

/// The layout index whose code a spot shows, or why it shows none.
#[allow(clippy::too_many_arguments)]
fn read_code(
    spot: &Spot,
    plan: &Plan,
    pages: &Pages,
    coded_pages: &[usize],
    page_differences: &[Plane],
    blank_change: Option<&Plane>,
    (blanks, per_frame): (&[usize], f64),
    radius: usize,
) -> Result<usize, StrayReason> {
    let blank_frames: u32 = blanks.iter().map(|&p| pages.frames(p)).sum();
    let mut on = Vec::with_capacity(coded_pages.len());
    for (&p, diff) in coded_pages.iter().zip(page_differences) {
        let sigma =
            per_frame * (1.0 / f64::from(blank_frames) + 1.0 / f64::from(pages.frames(p))).sqrt();
        let Some((volume, se)) = spot::volume_at(diff, spot, radius, sigma) else {
            return Err(StrayReason::NoCode);
        };
        let ratio = volume / spot.volume;
        let sigma_ratio = se / spot.volume;
        let bit = ratio > 0.5;
        let near = (ratio - f64::from(u8::from(bit))).abs();
        let far = (ratio - f64::from(u8::from(!bit))).abs();
        if near > BIT_TOLERANCE || far < BIT_SIGMAS * sigma_ratio {
            return Err(StrayReason::Unreadable {
                page: plan.pages[p].role,
                ratio,
            });
        }
        on.push(bit);
    }
    if let (Some(change), [first, .., last]) = (blank_change, blanks) {
        let sigma = per_frame
            * (1.0 / f64::from(pages.frames(*first)) + 1.0 / f64::from(pages.frames(*last))).sqrt();
        if let Some((volume, se)) = spot::volume_at(change, spot, radius, sigma)
            && (volume / spot.volume).abs() > BIT_TOLERANCE.max(BIT_SIGMAS * se / spot.volume)
        {
            return Err(StrayReason::Changed);
        }
    }
    plan.decode(&on).ok_or(StrayReason::NoCode)
}

/// Landmark index `k`'s centre fitted on the mean of the pages without it
/// minus the mean of the pages with it (every frame of the capture).
fn refine(
    pages: &Pages,
    plan: &Plan,
    k: usize,
    blob: &super::Blob,
    limits: &spot::FitLimits,
) -> Option<Spot> {
    let r = limits.radius + 1;
    let (cx, cy) = (blob.u.round() as i64, blob.v.round() as i64);
    let (w, h) = (pages.width as i64, pages.height as i64);
    if cx - r as i64 <= 0 || cy - r as i64 <= 0 || cx + r as i64 >= w - 1 || cy + r as i64 >= h - 1
    {
        return None;
    }
    let (x0, y0) = ((cx - r as i64) as usize, (cy - r as i64) as usize);
    let side = 2 * r + 1;
    let (on, off): (Vec<usize>, Vec<usize>) =
        (0..plan.pages.len()).partition(|&p| plan.drawn(p, k));
    let patch = pages
        .grey_patch(&off, (x0, y0), (side, side))
        .minus(&pages.grey_patch(&on, (x0, y0), (side, side)));
    let start = (blob.u - x0 as f64, blob.v - y0 as f64);
    let s = spot::fit(&patch, start, blob.width_px, limits).ok()?;
    Some(Spot {
        u: s.u + x0 as f64,
        v: s.v + y0 as f64,
        ..s
    })
}

/// Why no landmark's code shows where the others put it.
fn explain_missing(blank: &Plane, screen_level: f64, p: (f64, f64), (w, h): (u32, u32)) -> Problem {
    let inside = p.0 >= -0.5 && p.1 >= -0.5 && p.0 < f64::from(w) - 0.5 && p.1 < f64::from(h) - 0.5;
    if !inside {
        return Problem::OutOfView { predicted: p };
    }
    covered_at(blank, screen_level, p, (w, h)).unwrap_or(Problem::Missing { predicted: p })
}

/// Something dark on the blank page at `p` (the pen, a hand, a shadow) covers
/// it: [`Problem::Covered`] with the dark pixels counted in a window around
/// the place; `None` where the screen is lit (or `p` is out of view).
fn covered_at(
    blank: &Plane,
    screen_level: f64,
    p: (f64, f64),
    (w, h): (u32, u32),
) -> Option<Problem> {
    let inside = p.0 >= -0.5 && p.1 >= -0.5 && p.0 < f64::from(w) - 0.5 && p.1 < f64::from(h) - 0.5;
    if !inside {
        return None;
    }
    let (x, y) = (p.0.round() as usize, p.1.round() as usize);
    let dark = (screen_level as f32) * COVERED_LEVEL;
    if blank.at(x, y) >= dark {
        return None;
    }
    let r = 20usize;
    let area = (y.saturating_sub(r)..(y + r + 1).min(h as usize))
        .flat_map(|yy| (x.saturating_sub(r)..(x + r + 1).min(w as usize)).map(move |xx| (xx, yy)))
        .filter(|&(xx, yy)| blank.at(xx, yy) < dark)
        .count();
    Some(Problem::Covered {
        predicted: p,
        area_px: area as u32,
    })
}
