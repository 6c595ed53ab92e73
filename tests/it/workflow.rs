//! The whole calibration workflow on the simulated cell, through real sockets:
//! b-CAP over TCP to the simulated controller, the tablet WebSocket to the
//! daemon, frames from the simulated camera at the arm's real pose. Capture →
//! record every landmark (the simulated operator jogs, the tablet reports Δ) →
//! calibrate → five check trials in which the robot touches every landmark by
//! itself → a report, compared with the same check run with the true
//! parameters (the oracle) and with the ground truth.
//!
//! The same code runs on the paper's cell and on a second cell that differs in
//! every respect the calibration must find.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::time::Duration;

use harness::daemon::TestDaemon;
use harness::within;
use protocol::tablet::Phase;
use tabletcal::calibration::{Calibration, FitSettings, HandOrientation, Model, calibrate};
use tabletcal::camera::FrameSource;
use tabletcal::daemon::Config;
use tabletcal::dataset::{
    BlobQuality, Dataset, Delta, ImagePoint, LandmarkRecord, PagePoint, Touch,
};
use tabletcal::geometry::DensoPose;
use tabletcal::robot::{MotionGuard, Robot, Speed};
use tabletcal::sim::cell::{Cell, SixDof};
use tabletcal::sim::noise::NoiseConfig;
use tabletcal::sim::operator::landmark_yaw;
use tabletcal::sim::world::{SimWorld, WorldConfig};
use tabletcal::tablet::TabletHub;
use tabletcal::vision::{self, DetectorConfig, LandmarkObservation};
use tokio::sync::broadcast;

/// Check trials per landmark.
const TRIALS: usize = 5;
/// The check approaches each target this far above the recorded touch height, mm.
const CHECK_APPROACH_MM: f64 = 4.0;
/// … and gives up this far below it (the depth limit), mm.
const CHECK_DEPTH_LIMIT_MM: f64 = 4.0;

fn speed(p: f64) -> Speed {
    Speed::percent(p).expect("a valid speed")
}

/// One landmark's check result over the trials, mm.
#[derive(Debug, Clone)]
struct LandmarkCheck {
    id: u32,
    errors_mm: Vec<f64>,
}

impl LandmarkCheck {
    fn mean(&self) -> f64 {
        self.errors_mm.iter().sum::<f64>() / self.errors_mm.len() as f64
    }
}

fn mean_of(checks: &[LandmarkCheck]) -> f64 {
    let all: Vec<f64> = checks.iter().flat_map(|c| c.errors_mm.clone()).collect();
    all.iter().sum::<f64>() / all.len() as f64
}

/// The cell, running: daemon, simulated world, the guarded robot the workflow
/// drives.
struct Rig {
    daemon: TestDaemon,
    world: SimWorld,
    robot: Arc<dyn Robot>,
}

impl Rig {
    async fn start(cell: Cell, noise: NoiseConfig) -> anyhow::Result<Self> {
        let config = Config {
            layout: cell.layout.clone(),
            screen: cell.screen,
            ..Config::default()
        };
        let daemon = TestDaemon::start(config).await?;
        let world = SimWorld::start(
            WorldConfig {
                noise,
                // A fast arm keeps the test short; motion is still timed and
                // interpolated, and the slow descents stay slow in mm/s.
                max_speed_mm_s: 2000.0,
                ..WorldConfig::new(cell)
            },
            daemon.shutdown.child_token(),
        )
        .await?;
        within(
            Duration::from_secs(10),
            "the simulated tablet to join",
            world.attach_tablet(&daemon.ws("/ws/tablet")),
        )
        .await?;
        let robot: Arc<dyn Robot> = Arc::new(MotionGuard::new(
            world.robot(),
            world.workspace(),
            speed(100.0),
        ));
        Ok(Self {
            daemon,
            world,
            robot,
        })
    }

    fn hub(&self) -> &TabletHub {
        &self.daemon.hub
    }
}

/// Capture: the arm at the capture pose, one frame, the landmarks detected.
async fn capture(rig: &Rig) -> anyhow::Result<Vec<LandmarkObservation>> {
    let cell = rig.world.cell().clone();
    rig.hub().set_phase(Phase::Capture);
    rig.robot.move_to(cell.capture_pose, speed(50.0)).await?;
    let mut camera = rig.world.camera();
    let layout = cell.layout.clone();
    let detection = tokio::task::spawn_blocking(move || {
        let frame = camera.capture()?;
        anyhow::Ok(vision::detect(&frame, &layout, &DetectorConfig::default())?)
    })
    .await??;
    Ok(detection.landmarks)
}

/// Waits for the next touch on the hub that carries a Δ.
async fn next_delta(
    touches: &mut broadcast::Receiver<tabletcal::tablet::Touch>,
) -> anyhow::Result<protocol::tablet::Delta> {
    loop {
        let t = touches.recv().await?;
        if let Some(d) = t.delta {
            return Ok(d);
        }
    }
}

/// Record: the operator jogs to every landmark in order; the tablet's Δ and
/// the controller's hand pose make the landmark's record.
async fn record(rig: &Rig, seen: &[LandmarkObservation]) -> anyhow::Result<Dataset> {
    let cell = rig.world.cell().clone();
    let operator = rig.world.operator(rig.robot.clone());
    rig.hub().set_phase(Phase::Touch);
    let n = cell.layout.len();
    let mut landmarks = Vec::new();
    for (m, l) in cell.layout.landmarks.iter().enumerate() {
        rig.hub().set_active_landmark(Some(l.id))?;
        let mut touches = rig.hub().subscribe();
        let jog = within(
            Duration::from_secs(20),
            "the operator's jog",
            operator.jog_to(l.id, landmark_yaw(m, n)),
        )
        .await?;
        let delta = within(
            Duration::from_secs(5),
            "the touch on the hub",
            next_delta(&mut touches),
        )
        .await?;
        assert_eq!(delta.landmark_id, l.id);
        let hand = rig.robot.current_pose().await?;
        assert_eq!(hand, jog.hand, "the arm stays put after the touch");
        let obs = seen
            .iter()
            .find(|o| o.id == l.id)
            .ok_or_else(|| anyhow::anyhow!("landmark {} was not detected", l.id))?;
        landmarks.push(LandmarkRecord {
            id: l.id,
            page: PagePoint { x: l.x, y: l.y },
            image: ImagePoint { u: obs.u, v: obs.v },
            depth_mm: obs.depth_mm,
            blob: Some(BlobQuality {
                area_px: f64::from(obs.quality.area_px),
                contrast: obs.quality.contrast,
                depth_spread_mm: obs.quality.depth_spread_mm,
            }),
            touch: Touch {
                hand,
                delta: Delta {
                    dx: delta.dx,
                    dy: delta.dy,
                },
            },
        });
    }
    operator.lift().await?;
    let ds = Dataset {
        format: tabletcal::dataset::FORMAT.into(),
        version: tabletcal::dataset::VERSION,
        screen: cell.screen,
        intrinsics: cell.intrinsics,
        capture_pose: cell.capture_pose,
        landmarks,
        bounds: None,
        meta: Some(serde_json::json!({"source": "tests/it/workflow.rs"})),
    };
    ds.validate()?;
    // What the daemon would write is what `tabletcal calibrate` reads.
    let ds = Dataset::from_json(&ds.to_json())?;
    Ok(ds)
}

/// Where the hand must be, looking down at yaw `phi`, for the pen to touch
/// what the camera saw at (u, v, depth).
type Targeting = dyn Fn(&LandmarkRecord, f64) -> [f64; 2] + Send + Sync;

/// The fitted calibration's targets.
fn fitted(cal: Calibration) -> Box<Targeting> {
    Box::new(move |l, phi| {
        cal.hand_target(l.image.u, l.image.v, l.depth_mm, &HandOrientation::Yaw(phi))
    })
}

/// The ground truth's targets for the same observations (the oracle).
fn oracle(cell: Cell) -> Box<Targeting> {
    Box::new(move |l, phi| {
        let t = cell.intrinsics.deproject(l.image.u, l.image.v, l.depth_mm);
        let p = cell.base_to_camera(&cell.capture_pose) * t;
        let s = cell.base_to_page(&p);
        let hand = cell.hand_pose_touching(s.x, s.y, phi, 0.0);
        [hand.x, hand.y]
    })
}

/// The touch-error check: for every trial and landmark, the robot goes above
/// the target, descends slowly until the tablet reports the touch (or the depth
/// limit), records Δ and lifts.
async fn check(rig: &Rig, ds: &Dataset, target: &Targeting) -> anyhow::Result<Vec<LandmarkCheck>> {
    rig.hub().set_phase(Phase::Check);
    let n = ds.landmarks.len();
    let mut results: Vec<LandmarkCheck> = ds
        .landmarks
        .iter()
        .map(|l| LandmarkCheck {
            id: l.id,
            errors_mm: Vec::new(),
        })
        .collect();
    for _trial in 0..TRIALS {
        for (m, l) in ds.landmarks.iter().enumerate() {
            let phi = landmark_yaw(m, n);
            let [x, y] = target(l, phi);
            let z = l.touch.hand.z;
            rig.hub().set_active_landmark(Some(l.id))?;
            let above = DensoPose::downward(x, y, z + 25.0, phi);
            let approach = DensoPose::downward(x, y, z + CHECK_APPROACH_MM, phi);
            let limit = DensoPose::downward(x, y, z - CHECK_DEPTH_LIMIT_MM, phi);
            rig.robot.move_to(above, speed(50.0)).await?;
            rig.robot.move_to(approach, speed(50.0)).await?;
            let mut touches = rig.hub().subscribe();
            rig.robot.start_move(limit, speed(1.0)).await?;
            let delta = tokio::select! {
                d = next_delta(&mut touches) => Some(d?),
                idle = rig.robot.wait_idle() => { idle?; None }
            };
            rig.robot.halt().await?;
            rig.robot.wait_idle().await?;
            let delta = delta.ok_or_else(|| {
                anyhow::anyhow!("landmark {}: no touch down to the depth limit", l.id)
            })?;
            assert_eq!(delta.landmark_id, l.id);
            results[m].errors_mm.push(delta.dx_mm.hypot(delta.dy_mm));
            rig.robot.move_to(above, speed(50.0)).await?;
        }
    }
    rig.hub().set_active_landmark(None)?;
    Ok(results)
}

/// The ground truth's six-DoF parameters in the calibration's order.
fn truth_vector(p: &SixDof) -> [f64; 12] {
    [
        p.xc, p.yc, p.ac, p.bc, p.gc, p.xp, p.yp, p.at, p.bt, p.gt, p.xt, p.yt,
    ]
}

/// Standard deviations of the fitted parameters that the observation noise
/// implies: σ² (JᵀJ)⁻¹ with J the numerical Jacobian of the stage-1 residuals
/// at the truth and σ the RMS of the residuals' noise per axis.
fn parameter_sigmas(ds: &Dataset, truth: &[f64; 12], sigma_mm: f64) -> Vec<f64> {
    let problem = ds.problem();
    let model = Model::HTM;
    let mut r0 = Vec::new();
    problem.pair_residuals(&model, truth, &mut r0);
    let rows = r0.len() * 2;
    let mut j = nalgebra::DMatrix::<f64>::zeros(rows, 12);
    for c in 0..12 {
        let h = 1e-5;
        let mut p = *truth;
        p[c] += h;
        let mut r = Vec::new();
        problem.pair_residuals(&model, &p, &mut r);
        for (i, (a, b)) in r.iter().zip(&r0).enumerate() {
            j[(2 * i, c)] = (a[0] - b[0]) / h;
            j[(2 * i + 1, c)] = (a[1] - b[1]) / h;
        }
    }
    let jtj = j.transpose() * &j;
    let cov = jtj
        .pseudo_inverse(1e-12)
        .expect("a pseudo-inverse always exists");
    (0..12)
        .map(|i| sigma_mm * cov[(i, i)].max(0.0).sqrt())
        .collect()
}

/// How far the observations are from the truth, per axis, in base mm: what the
/// configured noise did to this capture and these touches.
fn observation_noise_mm(cell: &Cell, ds: &Dataset) -> f64 {
    let mut sq = 0.0;
    let mut n = 0.0;
    for l in &ds.landmarks {
        let t = cell.intrinsics.deproject(l.image.u, l.image.v, l.depth_mm);
        let seen = cell.base_to_camera(&cell.capture_pose) * t;
        let truth = cell.page_to_base(l.page.x, l.page.y);
        sq += (seen.x - truth.x).powi(2) + (seen.y - truth.y).powi(2);
        n += 2.0;
    }
    (sq / n).sqrt()
}

/// Everything the workflow measured.
#[derive(Debug)]
struct Report {
    fitted_mm: f64,
    oracle_mm: f64,
    stage1_f2: f64,
    parameters: Vec<(String, f64, f64, f64)>,
}

async fn workflow(cell: Cell, truth: SixDof, noise: NoiseConfig, seed: u64) -> Report {
    let rig = Rig::start(cell.clone(), noise)
        .await
        .expect("the simulated cell starts");
    let seen = within(Duration::from_secs(60), "the capture", capture(&rig))
        .await
        .expect("every landmark is detected");
    assert_eq!(seen.len(), cell.layout.len());
    let ds = within(Duration::from_secs(300), "recording", record(&rig, &seen))
        .await
        .expect("every landmark is recorded");

    let problem = ds.problem();
    let intrinsics = ds.intrinsics;
    let cal = within(
        Duration::from_secs(300),
        "the calibration",
        tokio::task::spawn_blocking(move || {
            calibrate(
                &problem,
                &intrinsics,
                &FitSettings::fast(Model::HTM, seed),
                &mut |_| ControlFlow::Continue(()),
            )
        }),
    )
    .await
    .expect("the fit task ends")
    .expect("the fit succeeds");

    let fitted_checks = within(
        Duration::from_secs(300),
        "the check",
        check(&rig, &ds, &*fitted(cal.clone())),
    )
    .await
    .expect("the check touches every landmark");
    let oracle_checks = within(
        Duration::from_secs(300),
        "the oracle check",
        check(&rig, &ds, &*oracle(cell.clone())),
    )
    .await
    .expect("the oracle check touches every landmark");

    // The report: per landmark and mean, as the paper's Tables 9 and 12.
    println!("landmark  fitted mm  oracle mm");
    for (f, o) in fitted_checks.iter().zip(&oracle_checks) {
        assert_eq!(f.errors_mm.len(), TRIALS);
        println!("{:8}  {:9.3}  {:9.3}", f.id, f.mean(), o.mean());
    }
    let fitted_mm = mean_of(&fitted_checks);
    let oracle_mm = mean_of(&oracle_checks);
    println!(
        "mean      {fitted_mm:9.3}  {oracle_mm:9.3}   (stage-1 f2 {:.3} mm, {} trials)",
        cal.stage1.score.f2, TRIALS
    );

    let t = truth_vector(&truth);
    let sigma = observation_noise_mm(&cell, &ds);
    let sigmas = parameter_sigmas(&ds, &t, sigma);
    println!("observation noise {sigma:.4} mm per axis");
    println!("param      fitted      truth    noise σ");
    let mut fitted: Vec<f64> = cal.stage1.parameters.iter().map(|p| p.value).collect();
    // The planar model sees the tablet's rotation only through the top-left
    // 2×2 block of Rz(γt)·Ry(βt)·Rx(αt), which (αt, βt) → (−αt, −βt) leaves
    // unchanged: compare on the truth's branch.
    const AT: usize = 7;
    const BT: usize = 8;
    if fitted[BT].signum() != t[BT].signum() {
        fitted[AT] = -fitted[AT];
        fitted[BT] = -fitted[BT];
    }
    let mut parameters = Vec::new();
    for (i, p) in cal.stage1.parameters.iter().enumerate() {
        println!(
            "{:5} {:11.4} {:10.4} {:10.4}",
            p.name, fitted[i], t[i], sigmas[i]
        );
        parameters.push((p.name.clone(), fitted[i], t[i], sigmas[i]));
    }
    rig.world.shutdown().await;
    Report {
        fitted_mm,
        oracle_mm,
        stage1_f2: cal.stage1.score.f2,
        parameters,
    }
}

fn assert_report(report: &Report) {
    // The calibration is as good as knowing the truth: at most 10 % above the
    // oracle's mean touching error (the same observations, the true
    // parameters). It may come out below: the fit has seen these landmarks'
    // noise and partly absorbed it, the truth cannot.
    assert!(
        report.fitted_mm > 0.0 && report.fitted_mm <= 1.1 * report.oracle_mm,
        "check error {:.4} mm vs oracle {:.4} mm",
        report.fitted_mm,
        report.oracle_mm
    );
    assert!(report.stage1_f2 < 1.0, "stage-1 f2 {}", report.stage1_f2);
    // Each parameter within 5 σ of the truth, σ from the noise (with a floor for
    // the numerical noise of the fit itself).
    for (name, fitted, truth, sigma) in &report.parameters {
        let tol = 5.0 * sigma + 1e-3;
        assert!(
            (fitted - truth).abs() <= tol,
            "{name}: fitted {fitted:.4}, truth {truth:.4}, tolerance {tol:.4}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn whole_workflow_on_the_papers_cell_matches_the_oracle_and_the_truth() {
    let report = workflow(
        Cell::paper(),
        SixDof::PAPER_OPTIMUM,
        NoiseConfig::default(),
        1,
    )
    .await;
    assert_report(&report);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn whole_workflow_on_a_different_cell_passes_unchanged() {
    let report = workflow(
        Cell::alternative(),
        Cell::ALTERNATIVE_SIX_DOF,
        NoiseConfig::default(),
        1,
    )
    .await;
    assert_report(&report);
}
