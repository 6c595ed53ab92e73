//! `tabletcal serve`: runs the daemon: the operator console at `/`, the tablet
//! page and its WebSocket, the robot (b-CAP), the camera and the session store.
//! Parses flags into a [`Config`] and [`Devices`], binds the listener, prints
//! where to point the browser and the tablet, and stops cleanly on Ctrl-C or
//! SIGTERM. With `--simulate` ([`SimulateArgs`], [`simulate`]) the daemon
//! drives the simulated cell (`crate::sim::world`) instead of real devices.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use protocol::layout::{GridOrder, Layout, Screen};
use protocol::tablet::{InputFilter, LandmarkSize};
use tokio_util::sync::CancellationToken;

use super::EXIT_BAD_INPUT;
use super::camera_args::CameraArgs;
use std::sync::{Arc, Mutex};

use crate::daemon::{Config, Daemon};
use crate::devices::{Devices, SharedCamera};
use crate::http::{Access, Limits, Tokens};
use crate::robot::{BcapConfig, BcapRobot, Robot, Speed, Workspace};
use crate::sim::cell::Cell;
use crate::sim::noise::NoiseConfig;
use crate::sim::world::{SimWorld, WorldConfig};

/// Arguments of `tabletcal serve`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address to listen on. The default is reachable from this machine only;
    /// `0.0.0.0:8080` serves a tablet on the LAN, and then every request needs
    /// the random token printed at start.
    #[arg(long, default_value = "127.0.0.1:8080", env = "TABLETCAL_LISTEN")]
    pub listen: SocketAddr,

    /// Host name or address to print in the tablet's URL (defaults to the
    /// listen address; set it to this machine's LAN address when listening on
    /// 0.0.0.0). Requests must name this daemon in their Host header: its
    /// address as reached, `localhost` on loopback, or this name.
    #[arg(long)]
    pub public_host: Option<String>,

    /// The tablet panel's physical pixels per inch (Surface Pro 7: 267).
    #[arg(long, default_value_t = 267.0)]
    pub tablet_ppi: f64,

    /// The tablet's devicePixelRatio (Windows display scaling: 2 at 200 %),
    /// used with the PPI to convert Δ to mm.
    #[arg(long, default_value_t = 2.0)]
    pub tablet_dpr: f64,

    /// A layout file (JSON: {"landmarks":[{"id":0,"x":400,"y":150},…]}, CSS px).
    /// Without it the grid flags apply (default: the paper's 3×3 grid).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["grid_x", "grid_y"])]
    pub layout: Option<PathBuf>,

    /// Grid column positions, CSS px, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "400,720,1040")]
    pub grid_x: Vec<f64>,

    /// Grid row positions, CSS px, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "150,350,550")]
    pub grid_y: Vec<f64>,

    /// Order of the grid's landmark ids: `snake` (the paper's; keeps the jog
    /// short) or `row-major`.
    #[arg(long, default_value = "snake")]
    pub grid_order: GridOrderArg,

    /// Draw each landmark as one device pixel instead of one CSS pixel (s×s
    /// device pixels, the paper's setup).
    #[arg(long)]
    pub device_pixel_landmarks: bool,

    /// Also count finger touches as contacts (off: palms rest on tablets).
    #[arg(long)]
    pub accept_touch: bool,

    /// Also count mouse presses as contacts (off by default; handy at a desk).
    #[arg(long)]
    pub accept_mouse: bool,

    /// Tablet connections served at once.
    #[arg(long, default_value_t = 4)]
    pub max_tablets: usize,

    /// Robot, camera, data directory and motion guard.
    #[command(flatten)]
    pub devices: Box<DeviceArgs>,

    /// The simulated cell (`--simulate` and its options).
    #[command(flatten)]
    pub sim: SimulateArgs,
}

/// The devices flags of `tabletcal serve` (boxed: they make `Args` large).
#[derive(Debug, Clone, clap::Args)]
pub struct DeviceArgs {
    /// The robot controller's b-CAP address, HOST:PORT (RC8: port 5007).
    /// Without it the console says "robot not connected" and cannot record,
    /// capture or check.
    #[arg(long, value_name = "ADDR", env = "TABLETCAL_ROBOT")]
    pub robot: Option<String>,

    /// The camera: `--camera SOURCE` and its settings.
    #[command(flatten)]
    pub camera: CameraArgs,

    /// Where sessions are kept: one folder per session with its log, frames,
    /// calibrations and exported dataset. Created if missing.
    #[arg(
        long,
        value_name = "DIR",
        default_value = "tabletcal-data",
        env = "TABLETCAL_DATA_DIR"
    )]
    pub data_dir: PathBuf,

    /// The box (robot base frame, mm) that every autonomous move of the
    /// check must stay in, as XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX. The check also
    /// never leaves the area of the recorded touches (plus a margin); without
    /// this flag that area is the only limit.
    #[arg(
        long,
        value_name = "BOX",
        value_delimiter = ',',
        allow_negative_numbers = true
    )]
    pub workspace: Option<Vec<f64>>,

    /// Speed cap of every autonomous move, % of the controller's maximum.
    #[arg(long, value_name = "PERCENT", default_value_t = 10.0)]
    pub max_speed: f64,

    /// The arm's linear speed at 100 % (Speed = ExtSpeed = 100), mm/s: the
    /// automatic touches set their slow descents in mm/s and are refused
    /// without it (the simulated cell knows its own).
    #[arg(long, value_name = "MM_PER_S")]
    pub arm_speed: Option<f64>,
}

/// `--grid-order` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GridOrderArg {
    /// Alternate direction row by row (the paper's order).
    Snake,
    /// Every row left to right.
    RowMajor,
}

impl Args {
    /// The daemon configuration these flags describe (without tokens: those
    /// are created when the listen address is known to be non-loopback).
    ///
    /// # Errors
    /// A sentence naming the bad flag or file.
    pub fn to_config(&self) -> anyhow::Result<Config> {
        if !(self.tablet_ppi.is_finite() && self.tablet_ppi > 0.0) {
            anyhow::bail!(
                "--tablet-ppi must be a positive number, not {}",
                self.tablet_ppi
            );
        }
        if !(self.tablet_dpr.is_finite() && self.tablet_dpr > 0.0) {
            anyhow::bail!(
                "--tablet-dpr must be a positive number, not {}",
                self.tablet_dpr
            );
        }
        if let Some(v) = self.devices.arm_speed {
            if !(v.is_finite() && v > 0.0) {
                anyhow::bail!("--arm-speed must be a positive number of mm/s, not {v}");
            }
        }
        if Speed::percent(self.devices.max_speed).is_none() {
            anyhow::bail!(
                "--max-speed must be in (0, 100] %, not {}",
                self.devices.max_speed
            );
        }
        if let Some(b) = &self.devices.workspace {
            if b.len() != 6 || b.iter().any(|v| !v.is_finite()) || (0..3).any(|i| b[i] >= b[i + 3])
            {
                anyhow::bail!(
                    "--workspace must be XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX with each minimum below its maximum"
                );
            }
        }
        if self.max_tablets == 0 {
            anyhow::bail!("--max-tablets must be at least 1");
        }
        let layout = match &self.layout {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read layout file {}", path.display()))?;
                serde_json::from_str::<Layout>(&text)
                    .with_context(|| format!("layout file {} is not a layout", path.display()))?
            }
            None => {
                let order = match self.grid_order {
                    GridOrderArg::Snake => GridOrder::Snake,
                    GridOrderArg::RowMajor => GridOrder::RowMajor,
                };
                Layout::grid(&self.grid_x, &self.grid_y, order)
            }
        };
        if layout.is_empty() {
            anyhow::bail!("the layout has no landmarks");
        }
        if let Some(id) = layout.duplicate_id() {
            anyhow::bail!("the layout has landmark id {id} twice");
        }
        if let Some(l) = layout
            .landmarks
            .iter()
            .find(|l| !(l.x.is_finite() && l.y.is_finite() && l.x >= 0.0 && l.y >= 0.0))
        {
            anyhow::bail!(
                "landmark {} at ({}, {}) is off the page: positions are CSS px from the top-left corner",
                l.id,
                l.x,
                l.y
            );
        }
        Ok(Config {
            layout,
            screen: Screen {
                ppi: self.tablet_ppi,
                device_pixel_ratio: self.tablet_dpr,
            },
            landmark_size: if self.device_pixel_landmarks {
                LandmarkSize::DevicePixel
            } else {
                LandmarkSize::CssPixel
            },
            input: InputFilter {
                pen: true,
                touch: self.accept_touch,
                mouse: self.accept_mouse,
            },
            access: Access::Open,
            limits: Limits {
                max_tablets: self.max_tablets,
                ..Limits::default()
            },
            // Set by `run` with the devices (like the tokens), so that the
            // flags' defaults stay `Config::default()`.
            data_dir: None,
            public_host: self.public_host.clone(),
        })
    }
}

impl Args {
    /// The guard box and speed cap these flags describe (no box: unbounded,
    /// so only the recorded touches' area limits the check).
    pub fn guard(&self) -> (Workspace, Speed) {
        let workspace = match &self.devices.workspace {
            // Unvalidated (to_config refuses it): refuse every move.
            Some(b) if b.len() != 6 => crate::devices::NO_WORKSPACE,
            Some(b) => Workspace {
                min: [b[0], b[1], b[2]],
                max: [b[3], b[4], b[5]],
            },
            None => Workspace {
                min: [f64::NEG_INFINITY; 3],
                max: [f64::INFINITY; 3],
            },
        };
        let speed =
            Speed::percent(self.devices.max_speed).unwrap_or(Speed::percent(10.0).expect("valid"));
        (workspace, speed)
    }

    /// Opens the camera these flags name. A RealSense that is not there is
    /// not an error: the second value says why in one sentence, and the
    /// source opens it at the first capture after it is plugged in.
    ///
    /// # Errors
    /// A sentence naming the bad flag or the folder that holds no capture.
    pub fn open_camera(&self) -> anyhow::Result<Option<(SharedCamera, Option<String>)>> {
        let Some(spec) = self.devices.camera.spec()? else {
            return Ok(None);
        };
        let (source, problem) = crate::camera::source::open(&spec, &self.devices.data_dir)?;
        Ok(Some((Arc::new(Mutex::new(source)), problem)))
    }
}

/// The controller at `addr`, connecting in the background: the daemon
/// serves at once (a controller that stalls cannot hold HTTP up), the console
/// says "robot not connected" until the first round trip, and the link keeps
/// trying.
fn connect_robot(addr: &str, out: &mut dyn Write) -> anyhow::Result<Option<Arc<dyn Robot>>> {
    writeln!(
        out,
        "  robot:       b-CAP controller at {addr} (the console shows when it answers)"
    )?;
    Ok(Some(Arc::new(BcapRobot::start(BcapConfig::new(addr)))))
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let mut config = match args.to_config() {
        Ok(c) => c,
        Err(err) => {
            eprintln!("tabletcal serve: {err:#}");
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    if args.sim.simulate {
        match args.sim.world_config() {
            Ok(world) => {
                // The simulated tablet shows the cell's layout on the cell's screen.
                config.layout = world.cell.layout.clone();
                config.screen = world.cell.screen;
            }
            Err(err) => {
                eprintln!("tabletcal serve: {err:#}");
                return Ok(ExitCode::from(EXIT_BAD_INPUT));
            }
        }
    }
    // The banner (where to go, what is connected) comes out in one block once
    // the devices are up, after their start-up log lines rather than among
    // them.
    let mut banner = AtFlush::new(out);
    let out: &mut dyn Write = &mut banner;
    let runtime = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(args.listen)
            .await
            .with_context(|| format!("cannot listen on {}", args.listen))?;
        let addr = listener.local_addr()?;
        let host = args.public_host.clone().unwrap_or_else(|| match addr {
            SocketAddr::V6(a) => format!("[{}]", a.ip()),
            SocketAddr::V4(a) => a.ip().to_string(),
        });
        let base = format!("http://{host}:{}", addr.port());
        if addr.ip().is_loopback() {
            writeln!(out, "tabletcal: serving on {base} (this machine only)")?;
            writeln!(out, "  tablet page: {base}/tablet")?;
        } else {
            let tokens = Tokens::generate()?;
            writeln!(
                out,
                "tabletcal: serving on {addr} (LAN mode: every request needs a token)"
            )?;
            writeln!(
                out,
                "  tablet page: {base}/tablet?token={}",
                tokens.tablet()
            )?;
            writeln!(out, "  operator:    {base}/?token={}", tokens.operator())?;
            if addr.ip().is_unspecified() && args.public_host.is_none() {
                writeln!(
                    out,
                    "  (replace {host} with this machine's LAN address, or pass --public-host)"
                )?;
            }
            config.access = Access::Tokens(tokens);
        }
        let shutdown = CancellationToken::new();
        let on_signal = shutdown.clone();
        // Ends with the shutdown, whatever gave it.
        tokio::spawn(async move {
            tokio::select! {
                () = shutdown_signal() => {
                    tracing::info!("shutting down");
                    on_signal.cancel();
                }
                () = on_signal.cancelled() => {}
            }
        });
        config.data_dir = Some(args.devices.data_dir.clone());
        let (workspace, max_speed) = args.guard();
        if args.sim.simulate {
            let workspace = args.devices.workspace.is_some().then_some(workspace);
            let guard = SimGuard {
                workspace,
                max_speed,
            };
            simulate(&args.sim, config, listener, &base, shutdown, guard, out).await?;
            return anyhow::Ok(());
        }
        let camera = match args.open_camera()? {
            Some((camera, None)) => {
                let d = camera.lock().map(|c| c.describe()).unwrap_or_default();
                writeln!(out, "  camera:      {d}")?;
                Some(camera)
            }
            Some((camera, Some(problem))) => {
                // The console still serves; each capture tries the camera again.
                writeln!(
                    out,
                    "  camera:      NOT connected: {problem}; each capture tries again"
                )?;
                Some(camera)
            }
            None => None,
        };
        let robot = match &args.devices.robot {
            Some(addr) => connect_robot(addr, out)?,
            None => None,
        };
        writeln!(out, "  sessions in: {}", args.devices.data_dir.display())?;
        out.flush()?;
        let devices = Devices {
            robot,
            camera,
            operator: None,
            workspace,
            max_speed,
            arm_mm_s: args.devices.arm_speed,
        };
        Daemon::with_devices(config, devices, shutdown)?
            .serve(listener)
            .await?;
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}

/// A writer that holds what it is given until it is flushed (or dropped).
struct AtFlush<'a> {
    held: Vec<u8>,
    out: &'a mut dyn Write,
}

impl<'a> AtFlush<'a> {
    fn new(out: &'a mut dyn Write) -> Self {
        Self {
            held: Vec::new(),
            out,
        }
    }
}

impl Write for AtFlush<'_> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.held.extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.out.write_all(&self.held)?;
        self.held.clear();
        self.out.flush()
    }
}

impl Drop for AtFlush<'_> {
    fn drop(&mut self) {
        // A start that failed half-way still shows what it had printed.
        let _ = self.flush();
    }
}

async fn shutdown_signal() {
    let ctrl_c = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {}
        () = term => {}
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::camera::realsense_settings::{Emitter, Exposure, RealSenseDevice};
    use crate::camera::source::{CameraSpec, SourceArg};
    use crate::cli::{Cli, Command};

    /// A terminal that can be read while a writer holds it.
    #[derive(Clone, Default)]
    struct Screen(std::rc::Rc<std::cell::RefCell<Vec<u8>>>);

    impl Write for Screen {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.borrow_mut().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Screen {
        fn text(&self) -> String {
            String::from_utf8(self.0.borrow().clone()).unwrap()
        }
    }

    #[test]
    fn the_banner_comes_out_in_one_block_at_the_flush() {
        let screen = Screen::default();
        let mut terminal = screen.clone();
        {
            let mut banner = AtFlush::new(&mut terminal);
            writeln!(banner, "serving on …").unwrap();
            writeln!(banner, "  console: …").unwrap();
            assert_eq!(screen.text(), "", "nothing before the flush");
            banner.flush().unwrap();
            assert_eq!(screen.text(), "serving on …\n  console: …\n");
            writeln!(banner, "  late line").unwrap();
        }
        // The drop gives what came after the flush.
        assert_eq!(screen.text(), "serving on …\n  console: …\n  late line\n");
    }

    fn args(flags: &[&str]) -> Result<Args, clap::Error> {
        let cli = Cli::try_parse_from(["tabletcal", "serve"].iter().chain(flags))?;
        match cli.command {
            Command::Serve(a) => Ok(a),
            other => panic!("not serve: {other:?}"),
        }
    }

    #[test]
    fn device_flags_parse_and_validate() {
        let a = args(&[]).unwrap();
        assert_eq!(a.devices.robot, None);
        assert_eq!(a.devices.camera.source, None);
        assert_eq!(a.devices.data_dir, PathBuf::from("tabletcal-data"));
        let (ws, speed) = a.guard();
        assert!(ws.contains([1e6, -1e6, 0.0]), "no --workspace: unbounded");
        assert_eq!(speed.as_percent(), 10.0);

        let a = args(&[
            "--robot",
            "192.168.0.1:5007",
            "--camera",
            "files:caps",
            "--data-dir",
            "/tmp/x",
            "--workspace",
            "100,-200,0,500,200,300",
            "--max-speed",
            "25",
        ])
        .unwrap();
        assert_eq!(a.devices.robot.as_deref(), Some("192.168.0.1:5007"));
        assert_eq!(
            a.devices.camera.source,
            Some(SourceArg::Files(PathBuf::from("caps")))
        );
        let (ws, speed) = a.guard();
        assert_eq!(ws.min, [100.0, -200.0, 0.0]);
        assert_eq!(ws.max, [500.0, 200.0, 300.0]);
        assert_eq!(speed.as_percent(), 25.0);
        assert_eq!(
            args(&["--camera", "realsense"])
                .unwrap()
                .devices
                .camera
                .source,
            Some(SourceArg::RealSense(RealSenseDevice::First))
        );
        let a = args(&[
            "--camera",
            "realsense:817612070123",
            "--exposure",
            "156",
            "--emitter",
            "off",
            "--camera-size",
            "848x480",
            "--camera-fps",
            "15",
        ])
        .unwrap();
        match a.devices.camera.spec().unwrap() {
            Some(CameraSpec::RealSense(s)) => {
                assert_eq!(s.device, RealSenseDevice::Serial("817612070123".into()));
                assert_eq!(s.exposure, Exposure::Manual(156.0));
                assert_eq!(s.emitter, Emitter::Off);
                assert_eq!((s.width, s.height, s.fps), (848, 480, 15));
            }
            other => panic!("not a RealSense: {other:?}"),
        }
        match args(&["--camera", "exec:grab --fast", "--camera-timeout", "2.5"])
            .unwrap()
            .devices
            .camera
            .spec()
            .unwrap()
        {
            Some(CameraSpec::Exec(e)) => {
                assert_eq!(e.command, "grab --fast");
                assert_eq!(e.timeout, std::time::Duration::from_millis(2500));
            }
            other => panic!("not exec: {other:?}"),
        }
        let err = args(&["--camera", "exec:x", "--camera-timeout", "0"])
            .unwrap()
            .devices
            .camera
            .spec()
            .unwrap_err()
            .to_string();
        assert!(err.contains("--camera-timeout"), "{err}");

        let err = args(&["--camera", "webcam"]).unwrap_err().to_string();
        assert!(err.contains(crate::camera::source::SYNTAX), "{err}");
        let err = args(&["--exposure", "bright"]).unwrap_err().to_string();
        assert!(err.contains("auto"), "{err}");
        let err = args(&["--workspace", "1,2,3"])
            .unwrap()
            .to_config()
            .unwrap_err()
            .to_string();
        assert!(err.contains("XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX"), "{err}");
        let err = args(&["--workspace", "5,0,0,1,1,1"])
            .unwrap()
            .to_config()
            .unwrap_err()
            .to_string();
        assert!(err.contains("each minimum below its maximum"), "{err}");
        let err = args(&["--max-speed", "150"])
            .unwrap()
            .to_config()
            .unwrap_err()
            .to_string();
        assert!(err.contains("--max-speed"), "{err}");
    }

    #[test]
    fn a_camera_folder_without_captures_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("tabletcal-nocaps-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = args(&["--camera", &format!("files:{}", dir.display())]).unwrap();
        let err = a.open_camera().err().unwrap().to_string();
        assert!(err.contains("no capture folder"), "{err}");
        let err = args(&["--camera", "files:/no/such/dir"])
            .unwrap()
            .open_camera()
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("cannot read the folder"), "{err}");
    }

    #[test]
    fn help_explains_every_device_flag() {
        let err = args(&["--help"]).unwrap_err().to_string();
        for flag in [
            "--robot",
            "--camera",
            "--data-dir",
            "--workspace",
            "--max-speed",
            "--listen",
            "--tablet-ppi",
        ] {
            assert!(err.contains(flag), "--help lacks {flag}:\n{err}");
        }
        assert!(err.contains("files:DIR"), "{err}");
        for flag in [
            "exec:COMMAND",
            "--exposure",
            "--emitter",
            "--camera-timeout",
        ] {
            assert!(err.contains(flag), "--help lacks {flag}:\n{err}");
        }
    }
}
/// `tabletcal serve --simulate` and its options.
#[derive(Debug, Clone, clap::Args)]
pub struct SimulateArgs {
    /// Run the whole cell simulated: a DENSO controller on a loopback b-CAP
    /// port, the hand camera, a tablet that reports the pen's touches, and an
    /// operator who jogs the arm to each landmark (the console's "jog"
    /// button). Nothing else is needed: open the console URL it prints, and
    /// the tablet URL in a second window to watch the touches land.
    #[arg(long, conflicts_with_all = ["robot", "camera"])]
    pub simulate: bool,

    /// Which simulated cell: `paper` (the paper's fitted cell, 3×3) or
    /// `alternative` (another camera and pen, tablet turned 24°, 4×4).
    #[arg(
        long,
        value_name = "CELL",
        default_value = "paper",
        requires = "simulate"
    )]
    pub sim_cell: SimCellArg,

    /// The simulated cell's error sources as JSON (any of: seed,
    /// depth_noise_mm, depth_dropout, sensor_noise_grey, blob_jitter_px,
    /// jog_error_css_px, repeatability_mm, depth_scale_bias, radial_k1,
    /// radial_k2, robot_error_mm, robot_error_wavelength_mm; the rest keep
    /// their defaults).
    #[arg(long, value_name = "FILE", requires = "simulate")]
    pub sim_noise: Option<PathBuf>,

    /// Turn on the systematic errors the models do not contain (+0.5 % depth
    /// scale, radial distortion k1 = 0.05, a 0.5 mm smooth positioning error).
    #[arg(long, requires = "simulate")]
    pub sim_systematic: bool,

    /// Seed of every random error source of the simulated cell.
    #[arg(long, value_name = "N", requires = "simulate")]
    pub sim_seed: Option<u64>,

    /// The simulated arm's speed at 100 %, mm/s.
    #[arg(
        long,
        value_name = "MM_PER_S",
        default_value_t = 250.0,
        requires = "simulate"
    )]
    pub sim_speed: f64,
}

/// `--sim-cell` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SimCellArg {
    /// The paper's fitted six-DoF cell, 3×3 layout.
    Paper,
    /// A different cell: camera, pen, tablet pose and a 4×4 layout.
    Alternative,
}

impl SimulateArgs {
    /// The simulated cell these flags describe.
    ///
    /// # Errors
    /// A sentence naming the bad flag or file.
    pub fn world_config(&self) -> anyhow::Result<WorldConfig> {
        let cell = match self.sim_cell {
            SimCellArg::Paper => Cell::paper(),
            SimCellArg::Alternative => Cell::alternative(),
        };
        let mut noise = match &self.sim_noise {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read noise file {}", path.display()))?;
                serde_json::from_str::<NoiseConfig>(&text).with_context(|| {
                    format!("noise file {} is not a noise configuration", path.display())
                })?
            }
            None if self.sim_systematic => NoiseConfig::with_systematic(),
            None => NoiseConfig::default(),
        };
        if self.sim_systematic && self.sim_noise.is_some() {
            let systematic = NoiseConfig::with_systematic();
            noise.depth_scale_bias = systematic.depth_scale_bias;
            noise.radial_k1 = systematic.radial_k1;
            noise.robot_error_mm = systematic.robot_error_mm;
        }
        if let Some(seed) = self.sim_seed {
            noise.seed = seed;
        }
        noise.validate().map_err(anyhow::Error::msg)?;
        if !(self.sim_speed.is_finite() && self.sim_speed > 0.0) {
            anyhow::bail!(
                "--sim-speed must be a positive number of mm/s, not {}",
                self.sim_speed
            );
        }
        Ok(WorldConfig {
            noise,
            max_speed_mm_s: self.sim_speed,
            ..WorldConfig::new(cell)
        })
    }
}

/// The motion guard of the simulated cell: `--max-speed`, and `--workspace`
/// when given (else a box around the simulated tablet).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimGuard {
    /// The box every autonomous move stays in; `None`: around the tablet.
    pub workspace: Option<Workspace>,
    /// The speed cap of autonomous moves.
    pub max_speed: Speed,
}

/// The `--simulate` path: the simulated cell, the daemon driving it on
/// `listener` (already bound; `base` is its URL as printed), the simulated
/// tablet on the daemon's own WebSocket; until `shutdown`. Prints the console
/// URL once the simulated tablet has joined.
///
/// # Errors
/// When the simulated cell, the data directory or the daemon fail.
pub async fn simulate(
    args: &SimulateArgs,
    mut config: Config,
    listener: tokio::net::TcpListener,
    base: &str,
    shutdown: CancellationToken,
    guard: SimGuard,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let world_config = args.world_config()?;
    if config.data_dir.is_none() {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let dir = std::env::temp_dir().join(format!("tabletcal-sim-{stamp}"));
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create the data directory {}", dir.display()))?;
        config.data_dir = Some(dir);
    }
    // The cell has its own token, cancelled once the daemon has stopped: the
    // daemon releases its b-CAP session while the controller still listens.
    let world = SimWorld::start(world_config, CancellationToken::new())
        .await
        .context("cannot start the simulated cell")?;
    let mut devices = world.devices(guard.max_speed);
    if let Some(w) = guard.workspace {
        devices.workspace = w;
    }
    let addr = listener.local_addr()?;
    let tablet_token = match &config.access {
        Access::Tokens(t) => format!("?token={}", t.tablet()),
        Access::Open => String::new(),
    };
    let operator_token = match &config.access {
        Access::Tokens(t) => format!("?token={}", t.operator()),
        Access::Open => String::new(),
    };
    let data_dir = config.data_dir.clone();
    let daemon = Daemon::with_devices(config, devices, shutdown.clone())?;
    let serving = tokio::spawn(daemon.serve(listener));
    // The simulated tablet joins over loopback whatever address is served.
    let ws = format!("ws://127.0.0.1:{}/ws/tablet{tablet_token}", addr.port());
    world
        .attach_tablet(&ws)
        .await
        .context("the simulated tablet could not join the daemon")?;
    let cell = world.cell();
    writeln!(
        out,
        "  simulated cell: {} landmarks, noise seed {}; DENSO controller (b-CAP) on {}",
        cell.layout.len(),
        world.config().noise.seed,
        world.controller().local_addr()
    )?;
    if let Some(dir) = &data_dir {
        writeln!(out, "  sessions in {}", dir.display())?;
    }
    writeln!(out, "  console:     {base}/{operator_token}")?;
    writeln!(
        out,
        "  capture → record (jog) ×{} → calibrate → check; Ctrl-C stops",
        cell.layout.len()
    )?;
    out.flush()?;
    let result = serving.await.context("the daemon task failed")?;
    world.shutdown().await;
    result?;
    Ok(())
}
