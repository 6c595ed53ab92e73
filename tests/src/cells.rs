//! Datasets and simulated cells shared by the calibration, quality and usage
//! tests: the paper fixture, fit settings with its bounds, and cells a little
//! different from the paper's (known truth for coverage checks).

use std::ops::ControlFlow;

use tabletcal::calibration::{Calibration, FitSettings, Model, calibrate};
use tabletcal::dataset::Dataset;
use tabletcal::sim::cell::{Cell, SixDof};

use crate::fixture;

/// The paper's dataset (`fixtures/sato2023.json`).
pub fn paper() -> Dataset {
    tabletcal::dataset::load(&fixture("sato2023.json")).expect("the paper fixture is valid")
}

/// The fast settings for `model` and `seed` with the dataset's own bounds
/// (stage 1 and stage 2).
pub fn settings(ds: &Dataset, model: Model, seed: u64) -> FitSettings {
    let mut s = FitSettings::fast(model, seed);
    s.bounds = ds.stage1_bounds(model.kind, false);
    s.stage2_bounds = ds.stage2_bounds();
    s
}

/// One fit of `ds` with [`settings`].
pub fn fit(ds: &Dataset, model: Model, seed: u64) -> Calibration {
    calibrate(
        &ds.problem(),
        &ds.intrinsics,
        &settings(ds, model, seed),
        &mut |_| ControlFlow::Continue(()),
    )
    .expect("the fit runs")
}

/// A cell a little different from the paper's (camera, pen and tablet moved
/// by seeded normal amounts: 2 mm / 2° and 5 mm / 5°), with its true six-DoF
/// parameters.
pub fn varied_cell(seed: u64) -> (Cell, SixDof) {
    let mut g = tabletcal::numeric::Gaussian::new(seed);
    let p0 = SixDof::PAPER_OPTIMUM;
    let p = SixDof {
        xc: p0.xc + 2.0 * g.normal(),
        yc: p0.yc + 2.0 * g.normal(),
        gc: p0.gc + 2.0 * g.normal(),
        xp: p0.xp + 2.0 * g.normal(),
        yp: p0.yp + 2.0 * g.normal(),
        gt: p0.gt + 5.0 * g.normal(),
        xt: p0.xt + 5.0 * g.normal(),
        yt: p0.yt + 5.0 * g.normal(),
        ..p0
    };
    let paper = Cell::paper();
    let cell = Cell::from_six_dof(
        &p,
        paper.capture_pose,
        paper.intrinsics,
        paper.screen,
        paper.layout.clone(),
        (
            Cell::PAPER_CAMERA_Z,
            Cell::PAPER_PEN_Z,
            Cell::PAPER_CENTRE_DEPTH,
        ),
    );
    (cell, p)
}
