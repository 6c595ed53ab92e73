//! `tabletcal sim-robot`: runs the simulated DENSO controller on its own, so
//! the daemon or any b-CAP client (DENSO's Python or C client included) can be
//! pointed at it by hand.

use std::io::Write;
use std::process::ExitCode;

use anyhow::Context;
use tokio_util::sync::CancellationToken;

use crate::sim::controller::{SimConfig, SimRobot};

/// Arguments of `tabletcal sim-robot`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address to serve b-CAP on (TCP). Port 5007 is DENSO's default; port 0
    /// picks a free one (printed on start).
    #[arg(long, default_value = "127.0.0.1:5007")]
    pub listen: String,

    /// Linear speed of the simulated arm at Speed=100 and ExtSpeed=100, in
    /// mm/s (orientation moves at the same number in deg/s).
    /// (`serve --sim-speed` is the same setting; `serve --max-speed` is the
    /// motion guard's cap in %.)
    #[arg(
        long = "sim-speed",
        alias = "max-speed",
        value_name = "MM_PER_S",
        default_value_t = 250.0
    )]
    pub max_speed: f64,
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    if !(args.max_speed.is_finite() && args.max_speed > 0.0) {
        eprintln!("tabletcal: error: --sim-speed must be a positive number of mm/s");
        return Ok(ExitCode::from(super::EXIT_BAD_INPUT));
    }
    let runtime = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    runtime.block_on(async {
        let shutdown = CancellationToken::new();
        let config = SimConfig {
            max_speed_mm_s: args.max_speed,
            ..SimConfig::default()
        };
        let sim = SimRobot::bind(&args.listen, config, shutdown.clone())
            .await
            .with_context(|| format!("cannot listen on {}", args.listen))?;
        let p = sim.current_pose();
        writeln!(
            out,
            "simulated DENSO controller (b-CAP over TCP) listening on {}",
            sim.local_addr()
        )?;
        writeln!(
            out,
            "arm at X {:.3} Y {:.3} Z {:.3} RX {:.3} RY {:.3} RZ {:.3}; provider CaoProv.DENSO.VRC; Ctrl-C stops",
            p.x, p.y, p.z, p.rx, p.ry, p.rz
        )?;
        out.flush()?;
        tokio::signal::ctrl_c().await.context("waiting for Ctrl-C")?;
        sim.shutdown().await;
        Ok(ExitCode::SUCCESS)
    })
}
