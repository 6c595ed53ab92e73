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
use tabletcal::calibration::{Calibration, FitSettings, Model, calibrate};
use tabletcal::camera::FrameSource;
use tabletcal::check::{
    Aim, CheckJob, CheckReport, CheckSettings, StopSignal, Trial, TrialOutcome,
};
use tabletcal::daemon::Config;
use tabletcal::dataset::{
    BlobQuality, Dataset, Delta, ImagePoint, LandmarkRecord, PagePoint, Touch,
};
use tabletcal::robot::{BoxFuture, MotionGuard, Robot, Speed};
use tabletcal::sim::cell::{Cell, SixDof};
use tabletcal::sim::noise::NoiseConfig;
use tabletcal::sim::operator::landmark_yaw;
use tabletcal::sim::world::{SimWorld, WorldConfig};
use tabletcal::tablet::TabletHub;
use tabletcal::vision::{self, DetectorConfig, LandmarkObservation};
use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;

/// Check trials per landmark (the paper's five).
const TRIALS: u32 = 5;

fn speed(p: f64) -> Speed {
    Speed::percent(p).expect("a valid speed")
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

/// The same calibration with stage-1 parameters `p` and no stage 2: with the
/// truth's parameters, the oracle (what the check achieves when the model is
/// exactly right and only the observations are noisy).
fn with_parameters(cal: &Calibration, p: &[f64; 12]) -> Calibration {
    let mut c = cal.clone();
    c.stage1.vector = p.to_vec();
    c.stage1.kinematics = Model::HTM.kinematics(&c.capture, p);
    c.stage2 = None;
    c
}

/// The touch-error check (the console's `check::plan` and `check::run`): for
/// every landmark and trial the robot goes above the target, descends slowly
/// until the tablet reports the touch (or the depth limit), halts, records Δ
/// and lifts.
async fn check(rig: &Rig, ds: &Dataset, cal: &Calibration) -> anyhow::Result<CheckReport> {
    let n = ds.landmarks.len();
    let aims: Vec<Aim> = ds
        .landmarks
        .iter()
        .enumerate()
        .map(|(m, l)| Aim {
            landmark_id: l.id,
            u: l.image.u,
            v: l.image.v,
            depth_mm: l.depth_mm,
            phi_deg: landmark_yaw(m, n),
            touched_hand: l.touch.hand,
        })
        .collect();
    let settings = CheckSettings {
        trials: TRIALS,
        travel_speed_percent: 50.0,
        ..CheckSettings::default()
    };
    let plan = tabletcal::check::plan(cal, &aims, &settings, &rig.world.workspace())?;
    let job = CheckJob {
        robot: rig.robot.clone(),
        hub: rig.hub(),
        plan: &plan,
        settings: &settings,
        max_speed: speed(100.0),
        check_no: 1,
    };
    let keep =
        |_trial: Trial| -> BoxFuture<'static, Result<(), String>> { Box::pin(async { Ok(()) }) };
    let report = tabletcal::check::run(job, &StopSignal::new(), &keep).await?;
    Ok(report)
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

    let t = truth_vector(&truth);
    let fitted_report = within(
        Duration::from_secs(300),
        "the check",
        check(&rig, &ds, &cal),
    )
    .await
    .expect("the check runs");
    let oracle_report = within(
        Duration::from_secs(300),
        "the oracle check",
        check(&rig, &ds, &with_parameters(&cal, &t)),
    )
    .await
    .expect("the oracle check runs");
    for r in [&fitted_report, &oracle_report] {
        assert!(r.complete, "every trial touched: {:?}", r.trials);
        assert_eq!(r.trials.len(), TRIALS as usize * ds.landmarks.len());
        assert!(
            r.trials
                .iter()
                .all(|t| matches!(t.outcome, TrialOutcome::Touched { .. }))
        );
    }

    // The report: per landmark and mean, as the paper's Tables 9 and 12.
    println!("landmark  fitted mm  oracle mm  fitted px");
    for (f, o) in fitted_report.landmarks.iter().zip(&oracle_report.landmarks) {
        assert_eq!(f.touched, TRIALS);
        println!(
            "{:8}  {:9.3}  {:9.3}  {:9.2}",
            f.landmark_id,
            f.mean_mm.unwrap_or(f64::NAN),
            o.mean_mm.unwrap_or(f64::NAN),
            f.mean_px.unwrap_or(f64::NAN)
        );
    }
    let fitted_mm = fitted_report.mean_mm.expect("touches");
    let oracle_mm = oracle_report.mean_mm.expect("touches");
    println!(
        "mean      {fitted_mm:9.3}  {oracle_mm:9.3}   (stage-1 f2 {:.3} mm, {} trials)",
        cal.stage1.score.f2, TRIALS
    );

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

/// A writer that forwards what `serve --simulate` prints, line by line.
struct Lines(tokio::sync::mpsc::UnboundedSender<String>, Vec<u8>);

impl std::io::Write for Lines {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.1.extend_from_slice(buf);
        while let Some(i) = self.1.iter().position(|&b| b == b'\n') {
            let line: Vec<u8> = self.1.drain(..=i).collect();
            let _ = self
                .0
                .send(String::from_utf8_lossy(&line).trim_end().to_owned());
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_simulate_brings_up_the_cell_and_prints_where_to_go() {
    use clap::Parser;
    use tabletcal::cli::{Cli, Command};

    let cli = Cli::try_parse_from([
        "tabletcal",
        "serve",
        "--simulate",
        "--sim-cell",
        "alternative",
        "--sim-seed",
        "3",
    ])
    .expect("the flags parse");
    let Command::Serve(args) = cli.command else {
        panic!("not serve")
    };
    let world = args.sim.world_config().expect("a valid simulated cell");
    assert_eq!(world.noise.seed, 3);
    let mut config = args.to_config().expect("a valid configuration");
    config.layout = world.cell.layout.clone();
    config.screen = world.cell.screen;
    let data = std::env::temp_dir().join(format!("tabletcal-it-simulate-{}", std::process::id()));
    config.data_dir = Some(data.clone());
    std::fs::create_dir_all(&data).unwrap();

    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let base = format!("http://{addr}");
    let shutdown = CancellationToken::new();
    let (tx, mut lines) = tokio::sync::mpsc::unbounded_channel();
    let mut out = Lines(tx, Vec::new());
    let serve = tabletcal::cli::serve::simulate(
        &args.sim,
        config,
        listener,
        &base,
        shutdown.clone(),
        &mut out,
    );
    let probe = async {
        let mut printed = Vec::new();
        let console = within(Duration::from_secs(20), "the console URL", async {
            loop {
                let line = lines.recv().await.expect("serve prints");
                printed.push(line.clone());
                if let Some(url) = line.trim().strip_prefix("console:") {
                    return url.trim().to_owned();
                }
            }
        })
        .await;
        assert_eq!(console, format!("{base}/"));
        assert!(
            printed
                .iter()
                .any(|l| l.contains("16 landmarks") && l.contains("b-CAP")),
            "{printed:?}"
        );
        // By the time the console URL is printed, the simulated tablet is in.
        let status: serde_json::Value = reqwest::get(format!("{base}/api/status"))
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(
            status["tablets"].as_array().map(Vec::len),
            Some(1),
            "{status}"
        );
        assert_eq!(
            status["show"]["layout"]["landmarks"]
                .as_array()
                .map(Vec::len),
            Some(16)
        );
        shutdown.cancel();
    };
    let (served, ()) = within(Duration::from_secs(30), "serve --simulate", async {
        tokio::join!(serve, probe)
    })
    .await;
    served.expect("serve --simulate stops cleanly");
    let _ = std::fs::remove_dir_all(&data);
}
