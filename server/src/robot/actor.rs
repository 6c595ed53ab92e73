//! [`BcapRobot`]: the cloneable handle to the one task that owns the b-CAP
//! connection (Ryhl's actor pattern, mini-redis `buffered_client`).
//!
//! Callers send commands over a bounded channel and get replies on a
//! oneshot, so requests are serialised and never interleave on the wire. The
//! task always reads the reply to what it sent, even if the caller has gone.
//! When the link drops it reconnects with exponential backoff and rebuilds the
//! session (Service_Start, Controller_Connect, GetRobot, TakeArm if the arm
//! was held). A query that was lost with the link is sent again on the new
//! link; a motion command never is ([`RobotError::MotionOutcomeUnknown`]).
//! On shutdown the arm is given back and the session closed.
//!
//! Halts do not queue: a second session, [`HaltLink`], serves
//! nothing but Robot_Halt, so a halt reaches the controller while the main
//! link is stuck in a call (a controller that keeps a CurPos alive with
//! keep-alives for as long as it likes). The main link is the fallback. When
//! the main link is lost while the arm may be moving, the halt link halts it
//! at once, and the reconnected session halts it again before TakeArm.
//!
//! While idle the task makes a round trip every [`BcapConfig::heartbeat`]
//! (`@BUSY_STATUS`), so [`Robot::is_connected`] says whether the *last round
//! trip* succeeded lately, not merely that a controller was configured, and a
//! dead link is found (and re-opened) before anyone needs it.
//!
//! Motion commands never queue (house style B3: a stale move is a safety
//! problem): [`Robot::start_move`] waits at most [`MOVE_GRACE`] for the
//! requests ahead of it (a live-pose query from the console takes a round trip
//! of well under a millisecond) and otherwise fails with [`RobotError::Busy`]
//! instead of waiting its turn behind a stalled link or another move.
//! Queries and halts queue as before.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use tokio::sync::Notify;

use protocol::bcap::message::name_of;
use protocol::bcap::{Array, MovePose, Pass, Request, Variant};
use tokio::net::TcpStream;
use tokio::sync::{mpsc, oneshot};

use super::client::{CallError, Client};
use super::halt::HaltLink;
use super::link::{BcapConfig, LinkState, RobotSession, call, open_robot, vt_i4_handle};
use super::{BoxFuture, Robot, RobotError, Speed};
use crate::geometry::DensoPose;

#[derive(Debug, Clone, Copy)]
enum Op {
    CurrentPose,
    StartMove(DensoPose, Speed),
    IsMoving,
    Halt,
    TakeArm,
    GiveArm,
    Motor(bool),
}

#[derive(Debug)]
enum Msg {
    /// The [`Pending`] token lives as long as the request: the task drops it
    /// just before sending the reply, or with the unread message when it
    /// stops.
    Op(
        Op,
        oneshot::Sender<Result<Option<Variant>, RobotError>>,
        Pending,
    ),
    Shutdown(oneshot::Sender<()>),
}

/// How long a motion command may wait for the requests ahead of it before it
/// is refused as [`RobotError::Busy`]: long enough for a few queries on a
/// healthy link, far too short for a move to go out stale.
pub const MOVE_GRACE: Duration = Duration::from_millis(100);

/// The requests queued or in flight over all clones of a handle, and a
/// notification whenever one of them is done.
#[derive(Debug, Default)]
struct Outstanding {
    count: AtomicUsize,
    done: Notify,
}

/// One request queued or in flight; counts itself in [`Outstanding`] for as
/// long as it lives.
#[derive(Debug)]
struct Pending(Arc<Outstanding>);

impl Pending {
    /// Counts a request that may wait behind others (queries, halts).
    fn queue(outstanding: &Arc<Outstanding>) -> Self {
        outstanding.count.fetch_add(1, Ordering::AcqRel);
        Self(Arc::clone(outstanding))
    }

    /// Counts a motion command once nothing is ahead of it, waiting at most
    /// `grace`; otherwise returns how many requests are still ahead.
    async fn alone(outstanding: &Arc<Outstanding>, grace: Duration) -> Result<Self, usize> {
        let deadline = tokio::time::Instant::now() + grace;
        loop {
            // Register for the next "done" before looking, so none is missed.
            let done = outstanding.done.notified();
            tokio::pin!(done);
            done.as_mut().enable();
            match outstanding
                .count
                .compare_exchange(0, 1, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => return Ok(Self(Arc::clone(outstanding))),
                Err(ahead) => {
                    if tokio::time::timeout_at(deadline, done).await.is_err() {
                        return Err(ahead);
                    }
                }
            }
        }
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        self.0.count.fetch_sub(1, Ordering::AcqRel);
        self.0.done.notify_waiters();
    }
}

/// A b-CAP robot: a cloneable handle to the connection task.
#[derive(Debug, Clone)]
pub struct BcapRobot {
    tx: mpsc::Sender<Msg>,
    /// Fallback halts jump the queue: the actor serves this channel first.
    halt_tx: mpsc::Sender<Msg>,
    /// The second session, for halts only.
    halt_link: HaltLink,
    /// Requests queued or in flight, over all clones (see [`Pending`]).
    pending: Arc<Outstanding>,
    link: Arc<LinkState>,
    poll_interval: Duration,
    motion_timeout: Duration,
}

impl BcapRobot {
    /// Connects, opens the session (so a wrong address fails here, within
    /// `reconnect_deadline`) and spawns the connection task.
    ///
    /// # Errors
    /// [`RobotError::Link`] when no session could be opened in time.
    pub async fn connect(config: BcapConfig) -> Result<Self, RobotError> {
        let link = Arc::new(LinkState::new(&config));
        let halt_link = HaltLink::spawn(config.clone(), link.clone());
        let mut actor = Actor::new(config, link, halt_link.clone());
        actor.ensure_session().await?;
        Ok(Self::spawn(actor, halt_link))
    }

    /// Starts the connection task and returns at once: the session is opened
    /// in the background (the daemon serves meanwhile, and says "robot not
    /// connected" until it is). Moves fail busy while it opens.
    pub fn start(config: BcapConfig) -> Self {
        let link = Arc::new(LinkState::new(&config));
        let halt_link = HaltLink::spawn(config.clone(), link.clone());
        let actor = Actor::new(config, link, halt_link.clone());
        Self::spawn(actor, halt_link)
    }

    fn spawn(actor: Actor, halt_link: HaltLink) -> Self {
        let (tx, rx) = mpsc::channel(32);
        let (halt_tx, halt_rx) = mpsc::channel(4);
        let pending = Arc::new(Outstanding::default());
        let robot = Self {
            tx,
            halt_tx,
            halt_link,
            pending: pending.clone(),
            link: actor.link.clone(),
            poll_interval: actor.config.poll_interval,
            motion_timeout: actor.config.motion_timeout,
        };
        tokio::spawn(actor.run(rx, halt_rx, pending));
        robot
    }

    async fn op(&self, op: Op) -> Result<Option<Variant>, RobotError> {
        let (tx, rx) = oneshot::channel();
        if let Op::StartMove(..) = op {
            let busy = |ahead| RobotError::Busy {
                function: "Robot_Move",
                ahead,
            };
            let pending = Pending::alone(&self.pending, MOVE_GRACE)
                .await
                .map_err(busy)?;
            // Nothing else is queued, so the channel has room; `try_send`
            // keeps the promise never to wait even if it had not.
            self.tx
                .try_send(Msg::Op(op, tx, pending))
                .map_err(|e| match e {
                    mpsc::error::TrySendError::Full(_) => busy(1),
                    mpsc::error::TrySendError::Closed(_) => RobotError::Stopped,
                })?;
        } else {
            let queue = if matches!(op, Op::Halt) {
                &self.halt_tx
            } else {
                &self.tx
            };
            queue
                .send(Msg::Op(op, tx, Pending::queue(&self.pending)))
                .await
                .map_err(|_| RobotError::Stopped)?;
        }
        rx.await.map_err(|_| RobotError::Stopped)?
    }

    /// True while the arm moves (`@BUSY_STATUS`).
    pub async fn is_moving(&self) -> Result<bool, RobotError> {
        match self.op(Op::IsMoving).await? {
            Some(v) => v.as_f64().map(|b| b != 0.0).ok_or(RobotError::BadReply {
                function: "Variable_GetValue(@BUSY_STATUS)",
                reason: format!("expected a BOOL, got VARIANT type 0x{:04x}", v.vt()),
            }),
            None => Err(RobotError::BadReply {
                function: "Variable_GetValue(@BUSY_STATUS)",
                reason: "no value".into(),
            }),
        }
    }

    /// Gives the arm back, closes the session and stops the task. Further
    /// calls fail with [`RobotError::Stopped`].
    pub async fn shutdown(&self) {
        let (tx, rx) = oneshot::channel();
        if self.tx.send(Msg::Shutdown(tx)).await.is_ok() {
            let _ = rx.await;
        }
    }
}

fn unit(r: Result<Option<Variant>, RobotError>) -> Result<(), RobotError> {
    r.map(|_| ())
}

impl Robot for BcapRobot {
    fn current_pose(&self) -> BoxFuture<'_, Result<DensoPose, RobotError>> {
        Box::pin(async move {
            let v = self.op(Op::CurrentPose).await?;
            let nums = v.as_ref().and_then(Variant::as_f64_vec);
            match nums {
                Some(n) if n.len() >= 6 => Ok(DensoPose::new(n[0], n[1], n[2], n[3], n[4], n[5])),
                _ => Err(RobotError::BadReply {
                    function: "Robot_Execute(CurPos)",
                    reason: format!("expected at least 6 numbers (X, Y, Z, RX, RY, RZ), got {v:?}"),
                }),
            }
        })
    }

    fn start_move(&self, target: DensoPose, speed: Speed) -> BoxFuture<'_, Result<(), RobotError>> {
        Box::pin(async move { unit(self.op(Op::StartMove(target, speed)).await) })
    }

    fn wait_idle(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        Box::pin(async move {
            let deadline = tokio::time::Instant::now() + self.motion_timeout;
            while self.is_moving().await? {
                if tokio::time::Instant::now() >= deadline {
                    return Err(RobotError::MotionTimeout(self.motion_timeout));
                }
                tokio::time::sleep(self.poll_interval).await;
            }
            Ok(())
        })
    }

    fn halt(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        Box::pin(async move {
            match self.halt_link.halt().await {
                Ok(()) => Ok(()),
                Err(e) => {
                    tracing::warn!(cause = %e, "halt session failed; halting on the main link");
                    unit(self.op(Op::Halt).await)
                }
            }
        })
    }

    fn take_arm(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        Box::pin(async move { unit(self.op(Op::TakeArm).await) })
    }

    fn give_arm(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        Box::pin(async move { unit(self.op(Op::GiveArm).await) })
    }

    fn set_motor(&self, on: bool) -> BoxFuture<'_, Result<(), RobotError>> {
        Box::pin(async move { unit(self.op(Op::Motor(on)).await) })
    }

    fn is_connected(&self) -> bool {
        self.link.is_connected()
    }
}

#[derive(Debug)]
struct Session {
    client: Client<TcpStream>,
    controller: i32,
    robot: i32,
    busy: i32,
}

#[derive(Debug)]
struct Actor {
    config: BcapConfig,
    session: Option<Session>,
    /// The arm was taken and not given back: re-take it after a reconnect.
    arm_wanted: bool,
    /// The link was lost while the arm may have been moving: the next
    /// session halts it before anything else.
    halt_on_reconnect: bool,
    link: Arc<LinkState>,
    halt_link: HaltLink,
}

impl Actor {
    fn new(config: BcapConfig, link: Arc<LinkState>, halt_link: HaltLink) -> Self {
        Self {
            config,
            session: None,
            arm_wanted: false,
            halt_on_reconnect: false,
            link,
            halt_link,
        }
    }

    async fn run(
        mut self,
        mut rx: mpsc::Receiver<Msg>,
        mut halt_rx: mpsc::Receiver<Msg>,
        pending: Arc<Outstanding>,
    ) {
        if self.session.is_none() {
            // Started in the background (`BcapRobot::start`): open now.
            let _pending = Pending::queue(&pending);
            self.heartbeat().await;
        }
        loop {
            // `biased`: a queued halt goes out before any queued query or
            // move, so it waits for at most the one request in flight.
            let msg = tokio::select! {
                biased;
                Some(m) = halt_rx.recv() => m,
                m = rx.recv() => match m {
                    Some(m) => m,
                    None => break,
                },
                () = tokio::time::sleep(self.config.heartbeat) => {
                    // Counted like a request, so that a move arriving now
                    // is refused busy rather than sent after a stall.
                    let _pending = Pending::queue(&pending);
                    self.heartbeat().await;
                    continue;
                }
            };
            match msg {
                Msg::Op(op, reply, pending) => {
                    let result = self.run_op(op).await;
                    // Uncount the request before its caller can see the
                    // reply: a caller's next move must not find it still
                    // pending and fail busy.
                    drop(pending);
                    // The caller may have given up; the reply was read anyway.
                    let _ = reply.send(result);
                }
                Msg::Shutdown(done) => {
                    self.close().await;
                    let _ = done.send(());
                    return;
                }
            }
        }
        // Every handle dropped: leave the controller tidy.
        self.close().await;
    }
}

/// The b-CAP request for `op` on session `s`.
fn request(op: Op, s: &Session) -> Request {
    {
        let exec = |command: &str, param: Variant| Request::RobotExecute {
            robot: s.robot,
            command: command.into(),
            param,
        };
        match op {
            Op::CurrentPose => exec("CurPos", Variant::bstr("")),
            Op::StartMove(t, speed) => Request::RobotMove {
                robot: s.robot,
                comp: 2, // MOVE L: a straight line, what a descent to the tablet needs.
                pose: Variant::bstr(MovePose::p(t.to_array(), Pass::Encoder).to_pac_string()),
                option: format!("Speed={},NEXT", speed.as_percent()),
            },
            Op::IsMoving => Request::VariableGetValue { variable: s.busy },
            Op::Halt => Request::RobotHalt {
                robot: s.robot,
                option: String::new(),
            },
            Op::TakeArm => exec("TakeArm", Variant::Array(Array::I4(vec![0, 0]))),
            Op::GiveArm => exec("GiveArm", Variant::Empty),
            Op::Motor(on) => exec("Motor", Variant::Array(Array::I4(vec![i32::from(on), 0]))),
        }
    }
}

impl Actor {
    /// One round trip while idle (or one attempt to open the session).
    async fn heartbeat(&mut self) {
        if self.session.is_none() {
            if let Ok(s) = self.open_session_in_time().await {
                tracing::info!(addr = %self.config.addr, "b-CAP session open");
                self.session = Some(s);
                self.halt_on_reconnect = false;
            }
            return;
        }
        let session = self.session.as_mut().expect("checked above");
        let req = request(Op::IsMoving, session);
        match session.client.call(&req).await {
            Ok(v) => {
                self.link.round_trip(true);
                if v.as_ref().and_then(Variant::as_f64) == Some(0.0) {
                    self.link.motion_possible.store(false, Ordering::Release);
                }
            }
            Err(CallError::Answered(_)) => self.link.round_trip(true),
            Err(CallError::Link { error, .. }) => self.link_lost(&error),
        }
    }

    /// The main link is gone: forget the session; if the arm may be moving,
    /// halt it now on the halt session (the reconnect halts it again).
    fn link_lost(&mut self, error: &RobotError) {
        tracing::warn!(cause = %error, "b-CAP link lost; will reconnect");
        self.session = None;
        self.link.round_trip(false);
        if self.link.motion_possible.load(Ordering::Acquire) {
            self.halt_on_reconnect = true;
            let halt = self.halt_link.clone();
            tokio::spawn(async move {
                if let Err(e) = halt.halt().await {
                    tracing::warn!(cause = %e, "halt after the lost link failed");
                }
            });
        }
    }

    async fn run_op(&mut self, op: Op) -> Result<Option<Variant>, RobotError> {
        // At most two attempts: the second only for a query lost with the link.
        for attempt in 0..2 {
            self.ensure_session().await?;
            let session = self.session.as_mut().expect("ensure_session succeeded");
            let req = request(op, session);
            if let Op::StartMove(..) = op {
                self.link.motion_possible.store(true, Ordering::Release);
            }
            match session.client.call(&req).await {
                Ok(v) => {
                    self.link.round_trip(true);
                    match op {
                        Op::TakeArm => self.arm_wanted = true,
                        Op::GiveArm => self.arm_wanted = false,
                        Op::Halt => self.link.motion_possible.store(false, Ordering::Release),
                        Op::IsMoving if v.as_ref().and_then(Variant::as_f64) == Some(0.0) => {
                            self.link.motion_possible.store(false, Ordering::Release);
                        }
                        _ => {}
                    }
                    return Ok(v);
                }
                Err(CallError::Answered(e)) => {
                    self.link.round_trip(true);
                    return Err(e);
                }
                Err(CallError::Link { sent, error }) => {
                    self.link_lost(&error);
                    if sent && req.is_motion() {
                        return Err(RobotError::MotionOutcomeUnknown {
                            function: name_of(req.function_id()),
                        });
                    }
                    if attempt == 1 {
                        return Err(error);
                    }
                }
            }
        }
        unreachable!("the loop returns on its second attempt")
    }

    /// Opens a session if there is none, retrying with backoff until
    /// `reconnect_deadline`.
    async fn ensure_session(&mut self) -> Result<(), RobotError> {
        if self.session.is_some() {
            return Ok(());
        }
        let give_up = tokio::time::Instant::now() + self.config.reconnect_deadline;
        let mut backoff = self.config.initial_backoff;
        loop {
            match self.open_session_in_time().await {
                Ok(s) => {
                    tracing::info!(addr = %self.config.addr, "b-CAP session open");
                    self.session = Some(s);
                    self.halt_on_reconnect = false;
                    return Ok(());
                }
                Err(e) => {
                    if tokio::time::Instant::now() + backoff > give_up {
                        return Err(RobotError::Link {
                            addr: self.config.addr.clone(),
                            reason: format!(
                                "no session after {:?}: {e}",
                                self.config.reconnect_deadline
                            ),
                        });
                    }
                    tracing::debug!(cause = %e, ?backoff, "b-CAP connect failed; retrying");
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(self.config.max_backoff);
                }
            }
        }
    }

    /// [`Actor::open_session`] within `session_timeout`.
    async fn open_session_in_time(&self) -> Result<Session, RobotError> {
        let limit = self.config.session_timeout;
        match tokio::time::timeout(limit, self.open_session()).await {
            Ok(r) => r,
            Err(_) => Err(RobotError::Link {
                addr: self.config.addr.clone(),
                reason: format!("the controller did not open a session within {limit:?}"),
            }),
        }
    }

    async fn open_session(&self) -> Result<Session, RobotError> {
        let c = &self.config;
        let RobotSession {
            mut client,
            controller,
            robot,
        } = open_robot(c, c.read_timeout, c.call_timeout).await?;
        let mut call = async |req: Request| call(&mut client, req).await;
        let busy = vt_i4_handle(
            call(Request::RobotGetVariable {
                robot,
                name: "@BUSY_STATUS".into(),
                option: String::new(),
            })
            .await?,
            "Robot_GetVariable(@BUSY_STATUS)",
        )?;
        if self.halt_on_reconnect {
            // The link was lost while the arm may have been moving: halt it
            // before anything else on this session.
            call(Request::RobotHalt {
                robot,
                option: String::new(),
            })
            .await?;
        }
        if self.arm_wanted {
            call(Request::RobotExecute {
                robot,
                command: "TakeArm".into(),
                param: Variant::Array(Array::I4(vec![0, 0])),
            })
            .await?;
        }
        self.link.round_trip(true);
        Ok(Session {
            client,
            controller,
            robot,
            busy,
        })
    }

    /// GiveArm (if held), release the objects, close the session and the link.
    async fn close(&mut self) {
        let Some(mut s) = self.session.take() else {
            return;
        };
        let mut steps = vec![
            Request::VariableRelease { variable: s.busy },
            Request::RobotRelease { robot: s.robot },
            Request::ControllerDisconnect {
                controller: s.controller,
            },
            Request::ServiceStop,
        ];
        if self.arm_wanted {
            steps.insert(
                0,
                Request::RobotExecute {
                    robot: s.robot,
                    command: "GiveArm".into(),
                    param: Variant::Empty,
                },
            );
        }
        for req in steps {
            match s.client.call(&req).await {
                Ok(_) => {}
                Err(CallError::Answered(e)) => {
                    tracing::warn!(cause = %e, "b-CAP shutdown step failed");
                }
                // The link is gone: nothing further can be sent, and the
                // controller releases a closed session's objects itself.
                Err(CallError::Link { error, .. }) => {
                    tracing::warn!(cause = %error, "b-CAP link closed before the session was");
                    break;
                }
            }
        }
        self.arm_wanted = false;
        use tokio::io::AsyncWriteExt;
        let _ = s.client.connection().get_mut().shutdown().await;
    }
}
