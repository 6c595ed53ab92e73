//! The whole calibration workflow on the simulated cell, through real sockets:
//! b-CAP over TCP to the simulated controller, the console's HTTP API and event
//! WebSocket, the tablet WebSocket (the simulated tablet reports the pen's
//! touches), frames from the simulated camera at the arm's real pose. Capture →
//! record every landmark (the console's jog: the simulated operator) →
//! calibrate → a check of five trials per landmark in which the robot touches
//! every landmark by itself → the report. The same check run with the true
//! parameters (the oracle) and the ground truth judge the result.
//!
//! The same code runs on the paper's cell and on a second cell that differs in
//! every respect the calibration must find.

use std::sync::Arc;
use std::time::Duration;

use futures_util::StreamExt;
use harness::within;
use serde_json::{Value, json};
use tabletcal::calibration::{Calibration, Model};
use tabletcal::check::{
    CheckJob, CheckLandmark, CheckReport, CheckSettings, StopSignal, Trial, TrialOutcome,
};
use tabletcal::daemon::{Config, Daemon};
use tabletcal::dataset::Dataset;
use tabletcal::devices::default_phi_deg;
use tabletcal::robot::{BoxFuture, Robot, Speed};
use tabletcal::sim::cell::{Cell, SixDof};
use tabletcal::sim::noise::NoiseConfig;
use tabletcal::sim::world::{SimWorld, WorldConfig};
use tabletcal::tablet::TabletHub;
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};
use tokio_util::sync::CancellationToken;

/// Check trials per landmark (the paper's five).
const TRIALS: u32 = 5;
/// Longest wait for one HTTP answer (a fit answers when it is done).
const HTTP_LIMIT: Duration = Duration::from_secs(300);

fn speed(p: f64) -> Speed {
    Speed::percent(p).expect("a valid speed")
}

/// The check's settings, for the console and the oracle alike: the default
/// 3 mm depth limit holds on both cells because the contact height comes from
/// a plane through the pen tips (not the hand positions) at the recorded
/// touches.
fn check_settings() -> CheckSettings {
    CheckSettings {
        trials: TRIALS,
        travel_speed_percent: 50.0,
        safe_height_mm: 12.0,
        ..CheckSettings::default()
    }
}

/// The cell, running: the daemon driving the simulated world, an HTTP client
/// and the console's event WebSocket.
struct Rig {
    base: String,
    hub: TabletHub,
    world: SimWorld,
    robot: Arc<dyn Robot>,
    http: reqwest::Client,
    events: WebSocketStream<MaybeTlsStream<TcpStream>>,
    shutdown: CancellationToken,
    data_dir: std::path::PathBuf,
}

impl Rig {
    async fn start(cell: Cell, noise: NoiseConfig, name: &str) -> anyhow::Result<Self> {
        let data_dir = std::env::temp_dir().join(format!(
            "tabletcal-it-workflow-{name}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&data_dir);
        std::fs::create_dir_all(&data_dir)?;
        let config = Config {
            layout: cell.layout.clone(),
            screen: cell.screen,
            data_dir: Some(data_dir.clone()),
            ..Config::default()
        };
        let shutdown = CancellationToken::new();
        let world = SimWorld::start(
            WorldConfig {
                noise,
                // `serve --simulate --sim-speed 2000` (the default is 250): a
                // fast arm keeps the test short; motion is still timed and
                // interpolated, and the descents stay slow in mm/s.
                max_speed_mm_s: 2000.0,
                ..WorldConfig::new(cell)
            },
            shutdown.child_token(),
        )
        .await?;
        let devices = world.devices(speed(100.0));
        let robot = devices.robot.clone().expect("the world has a robot");
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let daemon = Daemon::with_devices(config, devices, shutdown.clone())?;
        let hub = daemon.hub();
        tokio::spawn(daemon.serve(listener));
        within(
            Duration::from_secs(10),
            "the simulated tablet to join",
            world.attach_tablet(&format!("ws://{addr}/ws/tablet")),
        )
        .await?;
        let (events, _) = within(
            Duration::from_secs(10),
            "the console WebSocket",
            tokio_tungstenite::connect_async(format!("ws://{addr}/ws/console")),
        )
        .await?;
        let mut rig = Self {
            base: format!("http://{addr}"),
            hub,
            world,
            robot,
            http: reqwest::Client::new(),
            events,
            shutdown,
            data_dir,
        };
        rig.event(|e| e["type"] == "hello").await;
        Ok(rig)
    }

    async fn send(&self, req: reqwest::RequestBuilder, what: &str) -> (u16, Value) {
        let res = within(HTTP_LIMIT, what, req.send())
            .await
            .unwrap_or_else(|e| panic!("{what}: {e}"));
        let status = res.status().as_u16();
        (status, res.json().await.unwrap_or(Value::Null))
    }

    /// POSTs `body` to `path`, expecting `want`; returns the answer.
    async fn post(&self, path: &str, body: Value, want: u16) -> Value {
        let req = self.http.post(format!("{}{path}", self.base)).json(&body);
        let (status, v) = self.send(req, path).await;
        assert_eq!(status, want, "POST {path}: {v}");
        v
    }

    async fn get(&self, path: &str) -> Value {
        let req = self.http.get(format!("{}{path}", self.base));
        let (status, v) = self.send(req, path).await;
        assert_eq!(status, 200, "GET {path}: {v}");
        v
    }

    /// The next console event that satisfies `want` (others are skipped).
    async fn event(&mut self, want: impl Fn(&Value) -> bool) -> Value {
        within(HTTP_LIMIT, "a console event", async {
            loop {
                match self.events.next().await {
                    Some(Ok(Message::Text(t))) => {
                        let v: Value = serde_json::from_str(&t).expect("events are JSON");
                        if want(&v) {
                            return v;
                        }
                    }
                    Some(Ok(_)) => {}
                    other => panic!("the console WebSocket ended: {other:?}"),
                }
            }
        })
        .await
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.shutdown.cancel();
        let _ = std::fs::remove_dir_all(&self.data_dir);
    }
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

/// The check with calibration `cal` run in-process with the console's own
/// code (`check::plan`, `check::run`) on the same arm, tablet and recorded
/// landmarks: used for the oracle, whose calibration the console cannot be
/// given.
async fn check_in_process(
    rig: &Rig,
    ds: &Dataset,
    cal: &Calibration,
) -> anyhow::Result<CheckReport> {
    let aims: Vec<CheckLandmark> = ds
        .landmarks
        .iter()
        .enumerate()
        .map(|(m, l)| CheckLandmark {
            landmark_id: l.id,
            u: l.image.u,
            v: l.image.v,
            depth_mm: l.depth_mm,
            phi_deg: default_phi_deg(m, ds.landmarks.len()),
            touched_hand: l.touch.hand,
        })
        .collect();
    let settings = check_settings();
    let plan = tabletcal::check::plan(cal, &aims, &settings, &rig.world.workspace())?;
    let job = CheckJob {
        robot: rig.robot.clone(),
        hub: &rig.hub,
        plan: &plan,
        settings: &settings,
        max_speed: speed(100.0),
        check_no: 1,
    };
    let keep =
        |_trial: Trial| -> BoxFuture<'static, Result<(), String>> { Box::pin(async { Ok(()) }) };
    Ok(tabletcal::check::run(job, &StopSignal::new(), &keep).await?)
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
    /// The standard error of `fitted_mm − oracle_mm` from the landmarks'
    /// paired differences (the two checks' means are means of per-landmark
    /// means, so their difference is the mean of these differences).
    paired_se_mm: f64,
    stage1_f2: f64,
    parameters: Vec<(String, f64, f64, f64)>,
}

/// A new session on the rig: capture at the capture pose, the simulated
/// operator's jog and a record for each landmark, then calibrate with the request `calibrate`.
/// Returns the session's API path, its calibration and its exported dataset.
async fn record_and_calibrate(
    rig: &mut Rig,
    cell: &Cell,
    calibrate: Value,
    name: &str,
) -> (String, Calibration, Dataset) {
    let session = rig.post("/api/sessions", json!({"label": name}), 201).await;
    let id = session["id"].as_str().expect("a session id").to_owned();
    let s = format!("/api/sessions/{id}");

    // Capture: the arm starts at the capture pose.
    let capture = rig.post(&format!("{s}/capture"), json!({}), 200).await;
    assert_eq!(capture["problems"], json!([]), "{capture}");

    // Record: the console's jog (the simulated operator) puts the pen on each
    // landmark; the tablet's touch arrives on the event socket; record.
    for l in &cell.layout.landmarks {
        let body = json!({"landmark_id": l.id});
        rig.post(&format!("{s}/jog"), body.clone(), 200).await;
        let touch = rig
            .event(|e| e["type"] == "touch" && e["touch"]["delta"]["landmark_id"] == l.id)
            .await;
        let dx = touch["touch"]["delta"]["dx"].as_f64().expect("Δx");
        assert!(dx.abs() < 15.0, "a human-like jog error, not {dx} px");
        rig.post(&format!("{s}/record"), body, 200).await;
    }

    // Calibrate.
    rig.post(&format!("{s}/calibrate"), calibrate, 200).await;
    let cal: Calibration = serde_json::from_value(rig.get(&format!("{s}/calibration.json")).await)
        .expect("the calibration file parses");
    let ds = Dataset::from_json(&rig.get(&format!("{s}/dataset.json")).await.to_string())
        .expect("the exported dataset is valid");
    assert_eq!(ds.landmarks.len(), cell.layout.len());
    (s, cal, ds)
}

async fn workflow(cell: Cell, truth: SixDof, noise: NoiseConfig, seed: u64, name: &str) -> Report {
    let mut rig = Rig::start(cell.clone(), noise, name)
        .await
        .expect("the simulated cell starts");
    let (s, cal, ds) = record_and_calibrate(&mut rig, &cell, json!({"seed": seed}), name).await;

    // Check: five trials per landmark, the robot alone.
    let settings = serde_json::to_value(check_settings()).expect("settings serialise");
    rig.post(&format!("{s}/check"), json!({"settings": settings}), 202)
        .await;
    let done = rig.event(|e| e["type"] == "check_done").await;
    let fitted_report: CheckReport =
        serde_json::from_value(done["report"].clone()).expect("a check report");
    // Kept in the session (compared to the last bits serde_json's default
    // float parsing keeps).
    let kept: CheckReport = serde_json::from_value(rig.get(&format!("{s}/checks/latest")).await)
        .expect("the kept report parses");
    assert_eq!(kept.trials.len(), fitted_report.trials.len());
    let (a, b) = (
        kept.mean_mm.unwrap_or(0.0),
        fitted_report.mean_mm.unwrap_or(1.0),
    );
    assert!((a - b).abs() < 1e-9, "kept {a} vs announced {b}");

    // The oracle: the same check with the true parameters.
    let t = truth_vector(&truth);
    let oracle_report = within(
        Duration::from_secs(300),
        "the oracle check",
        check_in_process(&rig, &ds, &with_parameters(&cal, &t)),
    )
    .await
    .expect("the oracle check runs");
    for r in [&fitted_report, &oracle_report] {
        assert!(r.complete, "every trial touched: {:?}", r.trials);
        assert_eq!(r.trials.len(), TRIALS as usize * ds.landmarks.len());
        for t in &r.trials {
            assert!(
                matches!(t.outcome, TrialOutcome::Touched { .. }),
                "landmark {} trial {}: {:?}, stopped at {:?}, target {:?}",
                t.landmark_id,
                t.trial,
                t.outcome,
                t.stopped_at,
                t.target
            );
        }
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
    let differences: Vec<f64> = fitted_report
        .landmarks
        .iter()
        .zip(&oracle_report.landmarks)
        .map(|(f, o)| {
            assert_eq!(f.landmark_id, o.landmark_id, "both checks in one order");
            f.mean_mm.expect("touches") - o.mean_mm.expect("touches")
        })
        .collect();
    let n = differences.len() as f64;
    let mean_difference = differences.iter().sum::<f64>() / n;
    let variance = differences
        .iter()
        .map(|d| (d - mean_difference).powi(2))
        .sum::<f64>()
        / (n - 1.0);
    let paired_se_mm = (variance / n).sqrt();
    println!(
        "mean      {fitted_mm:9.4}  {oracle_mm:9.4}   (stage-1 f2 {:.3} mm, {} trials; difference {:.4} ± {paired_se_mm:.4} mm)",
        cal.stage1.score.f2,
        TRIALS,
        fitted_mm - oracle_mm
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
        paired_se_mm,
        stage1_f2: cal.stage1.score.f2,
        parameters,
    }
}

fn assert_report(report: &Report) {
    // The calibration is as good as knowing the truth: at most 10 % above the
    // oracle's mean touching error (the same observations, the true
    // parameters), give or take two standard errors of the difference, and
    // never more than 25 % above. Each check has its own settling errors and
    // tablet readings, and their floor differs by landmark (0.014–0.09 mm on
    // the other cell): the difference of the two means has a standard error
    // of 0.0025–0.01 mm, as much as the 10 % (0.004–0.005 mm) or more. (The
    // recording itself differs between runs too: the capture discards
    // frames until one ended a settling time after its page was shown, and
    // each frame takes the camera stream's next noise seed. A check at
    // 1.114× the oracle, 0.0046 mm above it, failed the bare 10 %.) It may
    // come out below: the fit has seen these landmarks' noise and partly
    // absorbed it, the truth cannot.
    let allowed = (0.1 * report.oracle_mm + 2.0 * report.paired_se_mm).min(0.25 * report.oracle_mm);
    assert!(
        report.fitted_mm > 0.0 && report.fitted_mm - report.oracle_mm <= allowed,
        "check error {:.4} mm vs oracle {:.4} mm: {:.4} mm above it, {allowed:.4} mm allowed (10 % + 2 × {:.4} mm standard error, at most 25 %)",
        report.fitted_mm,
        report.oracle_mm,
        report.fitted_mm - report.oracle_mm,
        report.paired_se_mm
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
        "paper",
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
        "alternative",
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

/// `tabletcal serve --simulate FLAGS…` as the command line parses it.
fn serve_simulate(flags: &[&str]) -> tabletcal::cli::serve::Args {
    use clap::Parser;
    use tabletcal::cli::{Cli, Command};
    let argv = ["tabletcal", "serve", "--simulate"].iter().chain(flags);
    let cli = Cli::try_parse_from(argv).expect("the flags parse");
    let Command::Serve(args) = cli.command else {
        panic!("not serve")
    };
    args
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_simulate_brings_up_the_cell_and_prints_where_to_go() {
    let args = serve_simulate(&["--sim-cell", "alternative", "--sim-seed", "3"]);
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
        tabletcal::cli::serve::SimGuard {
            workspace: None,
            max_speed: speed(10.0),
        },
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

/// `serve --simulate --sim-systematic` puts errors in the cell that stage 1's
/// model does not contain (a depth scale off by 0.5 %, radial distortion, a
/// smooth positioning error of the arm): the same recording as without them,
/// same seeds, fits far worse at stage 1, and stage 2's affine corrections
/// take back a good part of it, where without them there is nothing for
/// stage 2 to take.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn systematic_errors_give_stage_two_something_to_correct() {
    let mut scores = Vec::new();
    for systematic in [false, true] {
        let mut flags = vec!["--sim-seed", "7"];
        if systematic {
            flags.push("--sim-systematic");
        }
        let world = serve_simulate(&flags)
            .sim
            .world_config()
            .expect("a valid simulated cell");
        let name = format!("systematic-{systematic}");
        let mut rig = Rig::start(world.cell.clone(), world.noise, &name)
            .await
            .expect("the simulated cell starts");
        let (_, cal, _) = record_and_calibrate(
            &mut rig,
            &world.cell,
            json!({"seed": 1, "stage2": true, "quality": false}),
            &name,
        )
        .await;
        let stage2 = cal.stage2.as_ref().expect("stage 2 ran").score.total;
        scores.push((cal.stage1.score.total, stage2));
        rig.world.shutdown().await;
    }
    let [(f1, f2), (g1, g2)] = scores[..] else {
        unreachable!("two recordings")
    };
    println!("plain: F1 {f1:.4} F2 {f2:.4} mm; systematic: F1 {g1:.4} F2 {g2:.4} mm");
    // Measured on noise seeds 7, 8 and 9 (seed 7 twice): F¹ 0.056–0.070 mm plain and
    // 0.515–0.581 mm with the systematic errors (8–9×); stage 2 takes
    // 0–2.3 % of the plain F¹ and 31–39 % of the systematic one.
    assert!(
        g1 > 5.0 * f1,
        "the systematic errors show at stage 1: {g1:.4} vs {f1:.4} mm"
    );
    assert!(
        f1 - f2 < 0.05 * f1,
        "nothing for stage 2 without them: {f1:.4} → {f2:.4} mm"
    );
    assert!(
        g1 - g2 > 0.2 * g1,
        "stage 2 corrects a part of them: {g1:.4} → {g2:.4} mm"
    );
}
