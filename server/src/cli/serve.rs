//! `tabletcal serve`: runs the daemon (tablet page and its WebSocket so far; the
//! console, robot and camera come with later issues). Parses flags into a
//! [`Config`], binds the listener, prints where to point the tablet, and stops
//! cleanly on Ctrl-C or SIGTERM.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use protocol::layout::{GridOrder, Layout, Screen};
use protocol::tablet::{InputFilter, LandmarkSize};
use tokio_util::sync::CancellationToken;

use super::EXIT_BAD_INPUT;
use crate::daemon::{self, Config};
use crate::http::{Access, Limits, Tokens};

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
            data_dir: None,
        })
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
        daemon::run(config, listener, shutdown).await?;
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
