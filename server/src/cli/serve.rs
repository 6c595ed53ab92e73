//! `tabletcal serve`: runs the daemon: the operator console at `/`, the tablet
//! page and its WebSocket, the robot (b-CAP), the camera and the session store.
//! Parses flags into a [`Config`] and [`Devices`], binds the listener, prints
//! where to point the browser and the tablet, and stops cleanly on Ctrl-C or
//! SIGTERM.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use protocol::layout::{GridOrder, Layout, Screen};
use protocol::tablet::{InputFilter, LandmarkSize};
use tokio_util::sync::CancellationToken;

use super::EXIT_BAD_INPUT;
use std::sync::{Arc, Mutex};

use crate::camera::{FileSource, FrameSource};
use crate::daemon::{Config, Daemon};
use crate::devices::{Devices, SharedCamera};
use crate::http::{Access, Limits, Tokens};
use crate::robot::{BcapConfig, BcapRobot, Robot, Speed, Workspace};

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
    /// 0.0.0.0).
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
}

/// The devices flags of `tabletcal serve` (boxed: they make `Args` large).
#[derive(Debug, Clone, clap::Args)]
pub struct DeviceArgs {
    /// The robot controller's b-CAP address, HOST:PORT (RC8: port 5007).
    /// Without it the console says "robot not connected" and cannot record,
    /// capture or check.
    #[arg(long, value_name = "ADDR", env = "TABLETCAL_ROBOT")]
    pub robot: Option<String>,

    /// Where frames come from: `files:DIR` plays saved capture folders (DIR
    /// itself, or each of its subfolders in name order; the `camera` file
    /// layout: colour.png, depth.png, camera.json), `realsense` opens an Intel
    /// RealSense (needs a build with the `realsense` feature).
    #[arg(long, value_name = "SOURCE")]
    pub camera: Option<CameraArg>,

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
}

/// `--camera` values.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CameraArg {
    /// Saved capture folders.
    Files(PathBuf),
    /// An Intel RealSense.
    RealSense,
}

impl std::str::FromStr for CameraArg {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "realsense" {
            return Ok(Self::RealSense);
        }
        match s.strip_prefix("files:") {
            Some(dir) if !dir.is_empty() => Ok(Self::Files(PathBuf::from(dir))),
            _ => Err(format!(
                "{s:?} is not a camera source: use files:DIR or realsense"
            )),
        }
    }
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

    /// Opens the camera these flags name.
    ///
    /// # Errors
    /// A sentence naming the folder or device that failed.
    pub fn open_camera(&self) -> anyhow::Result<Option<SharedCamera>> {
        let source: Box<dyn FrameSource> = match &self.devices.camera {
            None => return Ok(None),
            Some(CameraArg::Files(dir)) => {
                let mut dirs: Vec<PathBuf> = if dir.join(crate::camera::file::CAMERA_FILE).exists()
                {
                    vec![dir.clone()]
                } else {
                    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
                        .with_context(|| {
                            format!("--camera files:{}: cannot read the folder", dir.display())
                        })?
                        .filter_map(Result::ok)
                        .map(|e| e.path())
                        .filter(|p| p.join(crate::camera::file::CAMERA_FILE).exists())
                        .collect();
                    v.sort();
                    v
                };
                if dirs.is_empty() {
                    anyhow::bail!(
                        "--camera files:{}: no capture folder (with camera.json) there",
                        dir.display()
                    );
                }
                dirs.dedup();
                Box::new(FileSource::new(dirs)?)
            }
            Some(CameraArg::RealSense) => open_realsense()?,
        };
        Ok(Some(Arc::new(Mutex::new(source))))
    }
}

#[cfg(feature = "realsense")]
fn open_realsense() -> anyhow::Result<Box<dyn FrameSource>> {
    Ok(Box::new(crate::camera::realsense::RealSense::open(
        640, 480,
    )?))
}

#[cfg(not(feature = "realsense"))]
fn open_realsense() -> anyhow::Result<Box<dyn FrameSource>> {
    anyhow::bail!(
        "--camera realsense: this tabletcal was built without RealSense support (cargo build --features realsense)"
    )
}

async fn connect_robot(addr: &str, out: &mut dyn Write) -> anyhow::Result<Option<Arc<dyn Robot>>> {
    match BcapRobot::connect(BcapConfig::new(addr)).await {
        Ok(r) => {
            writeln!(out, "  robot:       b-CAP controller at {addr}")?;
            Ok(Some(Arc::new(r)))
        }
        Err(e) => {
            // The console still serves (sessions, export); it says why.
            writeln!(
                out,
                "  robot:       NOT connected ({addr}: {e}); restart when the controller is reachable"
            )?;
            Ok(None)
        }
    }
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let mut config = match args.to_config() {
        Ok(c) => c,
        Err(err) => {
            eprintln!("tabletcal serve: {err:#}");
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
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
        out.flush()?;
        let shutdown = CancellationToken::new();
        let on_signal = shutdown.clone();
        tokio::spawn(async move {
            shutdown_signal().await;
            tracing::info!("shutting down");
            on_signal.cancel();
        });
        config.data_dir = Some(args.devices.data_dir.clone());
        let (workspace, max_speed) = args.guard();
        let camera = args.open_camera()?;
        if let Some(c) = &camera {
            let d = c.lock().map(|c| c.describe()).unwrap_or_default();
            writeln!(out, "  camera:      {d}")?;
        }
        let robot = match &args.devices.robot {
            Some(addr) => connect_robot(addr, out).await?,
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
        };
        Daemon::with_devices(config, devices, shutdown)?
            .serve(listener)
            .await?;
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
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
    use crate::cli::{Cli, Command};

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
        assert_eq!(a.devices.camera, None);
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
            a.devices.camera,
            Some(CameraArg::Files(PathBuf::from("caps")))
        );
        let (ws, speed) = a.guard();
        assert_eq!(ws.min, [100.0, -200.0, 0.0]);
        assert_eq!(ws.max, [500.0, 200.0, 300.0]);
        assert_eq!(speed.as_percent(), 25.0);
        assert_eq!(
            args(&["--camera", "realsense"]).unwrap().devices.camera,
            Some(CameraArg::RealSense)
        );

        let err = args(&["--camera", "webcam"]).unwrap_err().to_string();
        assert!(err.contains("files:DIR or realsense"), "{err}");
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
    }
}
