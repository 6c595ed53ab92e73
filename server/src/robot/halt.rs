//! [`HaltLink`]: a second b-CAP session that carries nothing but
//! Robot_Halt, so that a halt never waits behind the call in flight on the
//! main link (a controller sending keep-alives or stale-serial
//! replies to a CurPos held STOP back for 24 s).
//!
//! One task owns the session. It opens it with the first halt (four short
//! round trips) and from then on keeps it open with a round trip every few
//! heartbeats; a halt that finds it closed opens it again first. Its calls use short timeouts (a halt that cannot go out within
//! [`HALT_DEADLINE`] fails, and [`super::BcapRobot`] falls back to the main
//! link).

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use protocol::bcap::{Request, Variant};
use tokio::sync::{mpsc, oneshot};

use super::RobotError;
use super::link::{BcapConfig, LinkState, RobotSession, call, open_robot};

/// Longest a halt may take on the halt session, opening it included.
pub const HALT_DEADLINE: Duration = Duration::from_secs(2);

type Reply = oneshot::Sender<Result<(), RobotError>>;

/// A handle to the halt session's task. Cheap to clone.
#[derive(Debug, Clone)]
pub struct HaltLink {
    tx: mpsc::Sender<Reply>,
}

impl HaltLink {
    /// Spawns the task (its session opens with the first halt).
    pub(super) fn spawn(config: BcapConfig, link: Arc<LinkState>) -> Self {
        let (tx, rx) = mpsc::channel(8);
        tokio::spawn(run(config, link, rx));
        Self { tx }
    }

    /// Halts the arm on the halt session.
    ///
    /// # Errors
    /// The session could not be opened, the controller refused, or no answer
    /// within [`HALT_DEADLINE`].
    pub async fn halt(&self) -> Result<(), RobotError> {
        let (reply, answer) = oneshot::channel();
        self.tx.send(reply).await.map_err(|_| RobotError::Stopped)?;
        answer.await.map_err(|_| RobotError::Stopped)?
    }
}

async fn run(config: BcapConfig, link: Arc<LinkState>, mut rx: mpsc::Receiver<Reply>) {
    // Per read and per call: a halt is one short round trip.
    let timeout = config.read_timeout.min(Duration::from_secs(1));
    let mut session: Option<RobotSession> = None;
    let keep_alive = config.heartbeat * 5;
    loop {
        let reply = tokio::select! {
            biased;
            r = rx.recv() => match r {
                Some(r) => r,
                None => break,
            },
            () = tokio::time::sleep(keep_alive), if session.is_some() => {
                keep_open(&mut session).await;
                continue;
            }
        };
        let result = tokio::time::timeout(HALT_DEADLINE, halt(&config, timeout, &mut session))
            .await
            .unwrap_or_else(|_| {
                session = None;
                Err(RobotError::Timeout {
                    function: "Robot_Halt",
                    after: HALT_DEADLINE,
                })
            });
        if result.is_ok() {
            link.motion_possible.store(false, Ordering::Release);
        }
        let _ = reply.send(result);
    }
    if let Some(mut s) = session {
        for req in [
            Request::RobotRelease { robot: s.robot },
            Request::ControllerDisconnect {
                controller: s.controller,
            },
            Request::ServiceStop,
        ] {
            let _ = call(&mut s.client, req).await;
        }
    }
}

async fn halt(
    config: &BcapConfig,
    timeout: Duration,
    session: &mut Option<RobotSession>,
) -> Result<(), RobotError> {
    if session.is_none() {
        *session = Some(open_robot(config, timeout, timeout).await?);
    }
    let s = session.as_mut().expect("opened above");
    let result = call(
        &mut s.client,
        Request::RobotHalt {
            robot: s.robot,
            option: String::new(),
        },
    )
    .await;
    if let Err(RobotError::Link { .. } | RobotError::Timeout { .. }) = &result {
        *session = None;
    }
    result.map(|_| ())
}

/// A round trip on an open session, so that a dead one is found before a
/// halt needs it and a controller that closes idle connections keeps it.
async fn keep_open(session: &mut Option<RobotSession>) {
    let Some(s) = session else {
        return;
    };
    let ping = Request::RobotExecute {
        robot: s.robot,
        command: "CurPos".into(),
        param: Variant::bstr(""),
    };
    if let Err(RobotError::Link { .. } | RobotError::Timeout { .. }) =
        call(&mut s.client, ping).await
    {
        *session = None;
    }
}
