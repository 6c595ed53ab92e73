//! The b-CAP link to a controller, below the robot handle: how to reach it
//! ([`BcapConfig`]), opening a session up to Controller_GetRobot
//! ([`open_robot`]), one call as a [`RobotError`] ([`call`]), and when the
//! main link last completed a round trip ([`LinkState`]). The connection task
//! ([`super::actor`]) and the halt session ([`super::halt`]) both stand on it.

use std::sync::Mutex;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use protocol::bcap::{Request, ServiceOptions, Variant};
use tokio::net::TcpStream;

use super::RobotError;
use super::client::{CallError, Client};

/// How to reach and talk to the controller.
#[derive(Debug, Clone)]
pub struct BcapConfig {
    /// `host:port` of the controller (default port 5007).
    pub addr: String,
    /// Provider for Controller_Connect: `CaoProv.DENSO.VRC` (RC8/RC8A/COBOTTA)
    /// or `CaoProv.DENSO.VRC9` (RC9).
    pub provider: String,
    /// Robot name for Controller_GetRobot (any label).
    pub robot_name: String,
    /// Longest wait for any packet (reply or keep-alive); DENSO's ROS driver
    /// uses 3 s.
    pub read_timeout: Duration,
    /// Longest a single call may take in total.
    pub call_timeout: Duration,
    /// Keep-alive interval asked of the controller (Service_Start WDT).
    pub wdt: Option<Duration>,
    /// First reconnect delay; doubles up to `max_backoff`.
    pub initial_backoff: Duration,
    /// Largest reconnect delay.
    pub max_backoff: Duration,
    /// Give up reconnecting (and fail the command) after this long.
    pub reconnect_deadline: Duration,
    /// How often [`super::Robot::wait_idle`] asks whether the arm still moves.
    pub poll_interval: Duration,
    /// Longest [`super::Robot::wait_idle`] waits.
    pub motion_timeout: Duration,
    /// Round trip made while idle, to keep [`super::Robot::is_connected`] true to
    /// the link (and the halt session open).
    pub heartbeat: Duration,
    /// Longest the opening of one session (connect, Service_Start,
    /// Controller_Connect, GetRobot, …) may take in all: a controller that
    /// stalls there cannot hold the daemon up.
    pub session_timeout: Duration,
}

impl BcapConfig {
    /// Defaults for a controller at `addr` (DENSO ROS timeouts: 3 s read,
    /// WDT 400 ms).
    pub fn new(addr: impl Into<String>) -> Self {
        Self {
            addr: addr.into(),
            provider: "CaoProv.DENSO.VRC".into(),
            robot_name: "Arm".into(),
            read_timeout: Duration::from_secs(3),
            call_timeout: Duration::from_secs(30),
            wdt: Some(Duration::from_millis(400)),
            initial_backoff: Duration::from_millis(50),
            max_backoff: Duration::from_secs(2),
            reconnect_deadline: Duration::from_secs(10),
            poll_interval: Duration::from_millis(10),
            motion_timeout: Duration::from_secs(120),
            heartbeat: Duration::from_secs(1),
            session_timeout: Duration::from_secs(5),
        }
    }
}

/// When the main link last completed a round trip, shared by the handles
/// and the task.
#[derive(Debug)]
pub(super) struct LinkState {
    last_ok: Mutex<Option<Instant>>,
    /// How old the last round trip may be and still count as connected.
    fresh: Duration,
    /// A move was sent and not yet seen finished or halted.
    pub(super) motion_possible: AtomicBool,
}

impl LinkState {
    pub(super) fn new(config: &BcapConfig) -> Self {
        Self {
            last_ok: Mutex::new(None),
            fresh: (config.heartbeat * 3).max(Duration::from_secs(2)),
            motion_possible: AtomicBool::new(false),
        }
    }

    pub(super) fn round_trip(&self, ok: bool) {
        *self.last_ok.lock().unwrap_or_else(|p| p.into_inner()) = ok.then(Instant::now);
    }

    pub(super) fn is_connected(&self) -> bool {
        self.last_ok
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .is_some_and(|t| t.elapsed() <= self.fresh)
    }
}

/// A b-CAP session as far as the robot handle: the start of both the main
/// session and the halt session.
#[derive(Debug)]
pub(super) struct RobotSession {
    pub(super) client: Client<TcpStream>,
    pub(super) controller: i32,
    pub(super) robot: i32,
}

/// Connects to `c.addr` and opens a session up to Controller_GetRobot, with
/// the client's per-read and per-call timeouts.
pub(super) async fn open_robot(
    c: &BcapConfig,
    read_timeout: Duration,
    call_timeout: Duration,
) -> Result<RobotSession, RobotError> {
    let link = |reason: String| RobotError::Link {
        addr: c.addr.clone(),
        reason,
    };
    let stream = tokio::time::timeout(read_timeout, TcpStream::connect(&c.addr))
        .await
        .map_err(|_| link(format!("connect timed out after {read_timeout:?}")))?
        .map_err(|e| link(format!("connect: {e}")))?;
    let _ = stream.set_nodelay(true);
    let mut client = Client::new(stream, c.addr.clone(), read_timeout, call_timeout);
    let options = ServiceOptions {
        wdt: c.wdt,
        ..ServiceOptions::default()
    };
    call(
        &mut client,
        Request::ServiceStart {
            option: options.to_option_string(),
        },
    )
    .await?;
    let controller = vt_i4_handle(
        call(
            &mut client,
            Request::ControllerConnect {
                name: "tabletcal".into(),
                provider: c.provider.clone(),
                machine: "localhost".into(),
                option: String::new(),
            },
        )
        .await?,
        "Controller_Connect",
    )?;
    let robot = vt_i4_handle(
        call(
            &mut client,
            Request::ControllerGetRobot {
                controller,
                name: c.robot_name.clone(),
                option: String::new(),
            },
        )
        .await?,
        "Controller_GetRobot",
    )?;
    Ok(RobotSession {
        client,
        controller,
        robot,
    })
}

/// One call; any failure as a [`RobotError`].
pub(super) async fn call(
    client: &mut Client<TcpStream>,
    req: Request,
) -> Result<Option<Variant>, RobotError> {
    match client.call(&req).await {
        Ok(v) => Ok(v),
        Err(CallError::Answered(e) | CallError::Link { error: e, .. }) => Err(e),
    }
}

pub(super) fn vt_i4_handle(v: Option<Variant>, function: &'static str) -> Result<i32, RobotError> {
    v.as_ref()
        .and_then(Variant::as_i64)
        .and_then(|h| i32::try_from(h).ok())
        .ok_or(RobotError::BadReply {
            function,
            reason: format!("expected a VT_I4 handle, got {v:?}"),
        })
}
