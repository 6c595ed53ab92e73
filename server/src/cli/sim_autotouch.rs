//! `tabletcal sim-autotouch`: the robot collects its touches by itself on the
//! simulated cell: the simulated DENSO controller over b-CAP behind the
//! motion guard, the simulated tablet on a real daemon's WebSocket, the
//! driver of [`crate::autotouch`]; each touch is written to a session's log
//! as the console writes manual ones (fsynced before the arm moves on).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::Context;
use protocol::tablet::Phase;
use tokio_util::sync::CancellationToken;

use crate::autotouch::driver::{self, RunConfig, RunEvent, Start};
use crate::autotouch::plan::PageBox;
use crate::daemon::{Config, Daemon};
use crate::robot::{MotionGuard, Robot, Speed};
use crate::session::{Entry, SessionStore};
use crate::sim::cell::Cell;
use crate::sim::noise::NoiseConfig;
use crate::sim::recording::{SURFACE_PRO_7_PAGE, view_box};
use crate::sim::world::{SimWorld, WorldConfig};

/// Arguments of `tabletcal sim-autotouch`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Which built-in simulated cell: `paper` or `alternative`.
    #[arg(long, default_value = "paper")]
    pub cell: String,
    /// Touches to collect after the four that find the screen.
    #[arg(long, default_value_t = crate::autotouch::plan::DEFAULT_TOUCHES)]
    pub touches: usize,
    /// How wrong the pen length given to the arm is, mm (the operator's
    /// rough measurement).
    #[arg(long, default_value_t = 20.0, allow_hyphen_values = true)]
    pub pen_error: f64,
    /// The simulated cell's noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The simulated arm's speed at 100 %, mm/s (the descents stay slow in
    /// mm/s whatever it is; the same as `serve --sim-speed`).
    #[arg(
        long = "sim-speed",
        alias = "max-speed",
        value_name = "MM_PER_S",
        default_value_t = 250.0
    )]
    pub max_speed: f64,
    /// A passive stylus: no hover, the first descent slow all the way.
    #[arg(long)]
    pub no_hover: bool,
    /// Keep the touches in a new session under this data directory (the
    /// daemon's `--data-dir`).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Add the touches to this existing session of `--data-dir` (its capture
    /// and landmark touches stay; the export then carries both) instead of
    /// a new one.
    #[arg(long, requires = "data_dir")]
    pub session: Option<String>,
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let cell = match args.cell.as_str() {
        "paper" => Cell::paper(),
        "alternative" => Cell::alternative(),
        other => {
            eprintln!("tabletcal sim-autotouch: --cell {other:?}: use paper or alternative");
            return Ok(ExitCode::from(super::EXIT_BAD_INPUT));
        }
    };
    if !(args.max_speed.is_finite() && args.max_speed > 0.0 && args.pen_error.is_finite()) {
        eprintln!("tabletcal sim-autotouch: --sim-speed must be positive, --pen-error a number");
        return Ok(ExitCode::from(super::EXIT_BAD_INPUT));
    }
    let runtime = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    runtime.block_on(collect(args, cell, out))
}

async fn collect(args: &Args, cell: Cell, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let shutdown = CancellationToken::new();
    let noise = NoiseConfig {
        seed: args.seed,
        ..NoiseConfig::default()
    };
    let world = SimWorld::start(
        WorldConfig {
            noise,
            max_speed_mm_s: args.max_speed,
            hover_range_mm: if args.no_hover { 0.0 } else { 10.0 },
            ..WorldConfig::new(cell.clone())
        },
        shutdown.child_token(),
    )
    .await?;
    let config = Config {
        layout: cell.layout.clone(),
        screen: cell.screen,
        ..Config::default()
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let daemon = Daemon::new(config, shutdown.clone())?;
    let hub = daemon.hub();
    hub.set_phase(Phase::Touch);
    let serving = tokio::spawn(daemon.serve(listener));
    world
        .attach_tablet(&format!("ws://{addr}/ws/tablet"))
        .await?;
    let robot: Arc<dyn Robot> = Arc::new(MotionGuard::new(
        world.robot(),
        world.workspace(),
        Speed::percent(100.0).expect("100 % is a valid speed"),
    ));
    let mut session = match &args.data_dir {
        Some(dir) => {
            let store = SessionStore::open(dir)?;
            let s = match &args.session {
                Some(id) => store
                    .open_session(id)
                    .with_context(|| format!("--session {id} in {}", dir.display()))?,
                None => store.create(
                    Some("automatic touches (simulated)".into()),
                    cell.layout.clone(),
                    cell.screen,
                    now_ms(),
                )?,
            };
            writeln!(out, "session {} in {}", s.info().id, s.dir().display())?;
            Some(s)
        }
        None => None,
    };
    let ([x0, x1], [y0, y1]) = view_box(&cell, &cell.capture_pose, 0.7, SURFACE_PRO_7_PAGE)
        .context("the capture pose does not see the screen")?;
    let mut run = RunConfig::new(
        Start::PenLength {
            length_mm: cell.pen_tip[2] + args.pen_error,
            sigma_mm: 20.0,
        },
        cell.capture_pose,
        cell.screen.mm_per_css_px(),
        [SURFACE_PRO_7_PAGE.width, SURFACE_PRO_7_PAGE.height],
        PageBox {
            x: [x0, x1],
            y: [y0, y1],
        },
        args.max_speed,
    );
    run.plan.touches = args.touches;
    run.hover = !args.no_hover;
    writeln!(
        out,
        "collecting {} touches (4 to find the screen, then {}), pen length given {:+} mm wrong",
        4 + args.touches,
        args.touches,
        args.pen_error
    )?;
    let stop = CancellationToken::new();
    let ctrl_c = stop.clone();
    tokio::spawn(async move {
        if tokio::signal::ctrl_c().await.is_ok() {
            ctrl_c.cancel();
        }
    });
    let (mut no, run_no) = session.as_ref().map_or((1, 1), |s| s.next_auto_touch_no());
    let mut lines: Vec<String> = Vec::new();
    let result = driver::run(robot, &hub, &run, &stop, |e| {
        match e {
            RunEvent::Touch {
                touch,
                done,
                of,
                eta_s,
            } => {
                if let Some(s) = session.as_mut() {
                    s.append(Entry::AutoTouch(touch.record(no, run_no, now_ms())))
                        .map_err(|e| e.to_string())?;
                    no += 1;
                }
                lines.push(format!(
                    "  touch {done:2} of {of}: contact ({:7.1}, {:6.1}) CSS px, aimed ({:7.1}, {:6.1}), φ {:6.1}°, tilt {:.0}°; about {:.0} s left",
                    touch.contact[0],
                    touch.contact[1],
                    touch.aim.page[0],
                    touch.aim.page[1],
                    touch.aim.phi_deg,
                    touch.aim.tilt_deg,
                    eta_s
                ));
            }
            RunEvent::Missed {
                aim,
                depth_mm,
                retried,
            } => lines.push(format!(
                "  no contact at ({:.1}, {:.1}) down to {depth_mm:.1} mm below the expected glass{}",
                aim.page[0],
                aim.page[1],
                if *retried { "; retried later" } else { "" }
            )),
            RunEvent::Dropped { n, misfit_mm } => lines.push(format!(
                "  touch {n} left out of the fit: its contact is {misfit_mm:.2} mm off the others' fit"
            )),
        }
        Ok(())
    })
    .await;
    for l in &lines {
        writeln!(out, "{l}")?;
    }
    world.shutdown().await;
    shutdown.cancel();
    let _ = serving.await;
    let report = match result {
        Ok(r) => r,
        Err(e) => {
            writeln!(out, "stopped: {e}")?;
            return Ok(ExitCode::FAILURE);
        }
    };
    let e = &report.estimate;
    let [px, py, pz] = cell.pen_tip;
    writeln!(
        out,
        "{} touches, {} descents met nothing, {} left out of the fit, {:.1} s in all, {:.2} s per touch after the bootstrap",
        report.touches.len(),
        report.missed,
        report.dropped.len(),
        report.elapsed_s,
        report.per_touch_s
    )?;
    writeln!(
        out,
        "pen tip from the contacts: x {:.2} y {:.2} z {:.2} mm (truth {px:.2} {py:.2} {pz:.2}); contact RMS {:.3} mm",
        e.pen_tip.x, e.pen_tip.y, e.pen_tip.z, e.rms_mm
    )?;
    Ok(ExitCode::SUCCESS)
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}
