//! The thin accept loop around [`SimController`]: one task per b-CAP
//! connection, S_EXECUTING keep-alives every WDT during a blocking move,
//! E_BUSY_PROC for a request that arrives while one is executing, each reply
//! written in one piece, the connection closed on an undecodable frame.
//! Faults ([`Fault`]) are injected here, at the edge, so the state machine
//! stays pure; every request's arrival and reply is logged ([`SimEvent`]) so
//! tests can say what reached the controller in which order.
//!
//! Connection hygiene, as for the daemon ([`crate::admission`]):
//! every connection is accepted at once; at most [`MAX_CONNECTIONS`] in all
//! (the reference server's 20) and [`MAX_PER_PEER`] per address, the
//! longest-idle one that holds no arm and runs no request closing to make
//! room; a connection that delivers no complete packet for
//! [`SimRobot::set_idle_timeout`] (60 s by default; the daemon's client talks
//! every second) is closed. Idle sockets cannot lock a client out.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use protocol::bcap::{HResult, Packet, Request, Response};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::state::{ConnId, Outcome, SimConfig, SimController};
use crate::admission::{Activity, Admission};
use crate::geometry::DensoPose;
use crate::robot::connection::Connection;

/// The reference server's connection limit (spec §1.9).
pub const MAX_CONNECTIONS: usize = 20;
/// Connections one peer address may hold at once.
pub const MAX_PER_PEER: usize = 16;
/// Default longest wait for a complete packet on a connection.
pub const IDLE_TIMEOUT: Duration = Duration::from_secs(60);
/// Events kept in the log (the oldest go first).
const MAX_EVENTS: usize = 10_000;
/// How often the arm's pose is published while it moves.
const POSE_TICK: Duration = Duration::from_millis(5);

/// A fault to inject into the next matching request (`function: None`
/// matches any request).
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// Close the link when the request arrives. With `after_execute` the
    /// request runs first and only its reply is lost (the case where a client
    /// must not re-send a move).
    DropLink {
        /// Function ID to match.
        function: Option<i32>,
        /// Execute the request before dropping.
        after_execute: bool,
    },
    /// Answer with this HRESULT instead of executing.
    Fail {
        /// Function ID to match.
        function: Option<i32>,
        /// The HRESULT to send.
        hresult: HResult,
    },
    /// Answer E_BUSY_PROC instead of executing.
    Busy {
        /// Function ID to match.
        function: Option<i32>,
    },
    /// Execute, but hold the reply back for `delay`, sending every 100 ms
    /// either an S_EXECUTING keep-alive or (with `stale`) a reply carrying
    /// another serial: a stalling controller that never lets the client's
    /// per-read timeout fire.
    Stall {
        /// Function ID to match.
        function: Option<i32>,
        /// How long the reply is held back.
        delay: Duration,
        /// Stale-serial replies instead of keep-alives.
        stale: bool,
    },
}

/// What happened to a request, in the controller's log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimEventKind {
    /// The request arrived.
    Received,
    /// Its final reply was sent.
    Replied,
}

/// One entry of the controller's request log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimEvent {
    /// When.
    pub at: Instant,
    /// On which connection (ids count up from 1 in connection order).
    pub conn: ConnId,
    /// The b-CAP function ID.
    pub function: i32,
    /// Arrived or answered.
    pub kind: SimEventKind,
}

impl Fault {
    fn function(&self) -> Option<i32> {
        match self {
            Fault::DropLink { function, .. }
            | Fault::Fail { function, .. }
            | Fault::Busy { function }
            | Fault::Stall { function, .. } => *function,
        }
    }
}

#[derive(Debug)]
struct Shared {
    controller: SimController,
    faults: Vec<Fault>,
    reply_delay: Duration,
    /// Requests received, by function ID.
    requests: HashMap<i32, u64>,
    /// Requests answered E_BUSY_PROC because another was executing.
    busy_replies: u64,
    /// Arrivals and replies, oldest first.
    events: std::collections::VecDeque<SimEvent>,
    /// Longest wait for a complete packet.
    idle_timeout: Duration,
}

impl Shared {
    fn log(&mut self, conn: ConnId, function: i32, kind: SimEventKind) {
        if self.events.len() == MAX_EVENTS {
            self.events.pop_front();
        }
        self.events.push_back(SimEvent {
            at: Instant::now(),
            conn,
            function,
            kind,
        });
    }
}

/// A running simulated controller. Cheap to clone; all clones see one arm.
#[derive(Debug, Clone)]
pub struct SimRobot {
    addr: SocketAddr,
    shared: Arc<Mutex<Shared>>,
    pose: watch::Receiver<DensoPose>,
    shutdown: CancellationToken,
    tracker: TaskTracker,
}

impl SimRobot {
    /// Serves b-CAP on `listener` until `shutdown` is cancelled.
    pub fn start(
        listener: TcpListener,
        config: SimConfig,
        shutdown: CancellationToken,
    ) -> std::io::Result<Self> {
        let addr = listener.local_addr()?;
        let shared = Arc::new(Mutex::new(Shared {
            controller: SimController::new(config),
            faults: Vec::new(),
            reply_delay: Duration::ZERO,
            requests: HashMap::new(),
            busy_replies: 0,
            events: std::collections::VecDeque::new(),
            idle_timeout: IDLE_TIMEOUT,
        }));
        let (pose_tx, pose) = watch::channel(config.initial_pose);
        let tracker = TaskTracker::new();
        tracker.spawn(publish_pose(shared.clone(), pose_tx, shutdown.clone()));
        tracker.spawn(accept_loop(
            listener,
            shared.clone(),
            shutdown.clone(),
            tracker.clone(),
        ));
        tracker.close();
        Ok(Self {
            addr,
            shared,
            pose,
            shutdown,
            tracker,
        })
    }

    /// Binds `addr` (e.g. `127.0.0.1:0`) and starts serving.
    pub async fn bind(
        addr: &str,
        config: SimConfig,
        shutdown: CancellationToken,
    ) -> std::io::Result<Self> {
        Self::start(TcpListener::bind(addr).await?, config, shutdown)
    }

    /// Where it listens.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    fn lock(&self) -> MutexGuard<'_, Shared> {
        lock(&self.shared)
    }

    /// The arm's pose now (interpolated during motion).
    pub fn current_pose(&self) -> DensoPose {
        self.lock().controller.current_pose(Instant::now())
    }

    /// The arm's pose as a watch channel, updated every few ms during motion.
    pub fn pose_watch(&self) -> watch::Receiver<DensoPose> {
        self.pose.clone()
    }

    /// True while the arm moves.
    pub fn is_moving(&self) -> bool {
        self.lock().controller.is_moving(Instant::now())
    }

    /// True if the motor is on.
    pub fn motor_on(&self) -> bool {
        self.lock().controller.motor_on()
    }

    /// True if some connection holds the arm.
    pub fn arm_taken(&self) -> bool {
        self.lock().controller.arm_owner().is_some()
    }

    /// How many requests with this function ID arrived (faulted ones included).
    pub fn requests_received(&self, function: i32) -> u64 {
        self.lock().requests.get(&function).copied().unwrap_or(0)
    }

    /// How many requests were answered E_BUSY_PROC because they arrived while
    /// another request on the same connection was executing.
    pub fn busy_replies(&self) -> u64 {
        self.lock().busy_replies
    }

    /// The request log: every arrival and final reply, oldest first (the
    /// last 10,000).
    pub fn events(&self) -> Vec<SimEvent> {
        self.lock().events.iter().copied().collect()
    }

    /// Closes connections that deliver no complete packet for `timeout`
    /// (from the next packet on).
    pub fn set_idle_timeout(&self, timeout: Duration) {
        self.lock().idle_timeout = timeout;
    }

    /// Injects a one-shot fault for the next matching request.
    pub fn inject(&self, fault: Fault) {
        self.lock().faults.push(fault);
    }

    /// Delays every reply by `delay` (S_EXECUTING keep-alives still flow).
    pub fn set_reply_delay(&self, delay: Duration) {
        self.lock().reply_delay = delay;
    }

    /// Stops serving and waits for every connection task to end.
    pub async fn shutdown(&self) {
        self.shutdown.cancel();
        self.tracker.wait().await;
    }
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    // A panic while holding the lock cannot leave the state half-updated in a
    // way that matters more than the panic itself; keep serving.
    shared.lock().unwrap_or_else(|e| e.into_inner())
}

async fn publish_pose(
    shared: Arc<Mutex<Shared>>,
    tx: watch::Sender<DensoPose>,
    shutdown: CancellationToken,
) {
    let mut tick = tokio::time::interval(POSE_TICK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => return,
            _ = tick.tick() => {}
        }
        let pose = lock(&shared).controller.current_pose(Instant::now());
        tx.send_if_modified(|p| {
            let changed = *p != pose;
            *p = pose;
            changed
        });
    }
}

async fn accept_loop(
    listener: TcpListener,
    shared: Arc<Mutex<Shared>>,
    shutdown: CancellationToken,
    tracker: TaskTracker,
) {
    let admission = Admission::new(MAX_CONNECTIONS, MAX_PER_PEER);
    loop {
        let accepted = tokio::select! {
            _ = shutdown.cancelled() => return,
            a = listener.accept() => a,
        };
        match accepted {
            Ok((stream, peer)) => {
                let Some(slot) = admission.admit(peer.ip()) else {
                    tracing::warn!(%peer, "b-CAP connection refused: every connection is busy");
                    continue;
                };
                let _ = stream.set_nodelay(true);
                let shared = shared.clone();
                let shutdown = shutdown.clone();
                tracker.spawn(async move {
                    tracing::debug!(%peer, "b-CAP client connected");
                    let evicted = slot.evicted();
                    tokio::select! {
                        () = serve_connection(stream, shared, shutdown, slot.activity()) => {}
                        () = evicted.cancelled() => {
                            tracing::debug!(%peer, "idle b-CAP connection closed to make room");
                        }
                    }
                    tracing::debug!(%peer, "b-CAP client gone");
                    drop(slot);
                });
            }
            Err(err) => {
                tracing::warn!(cause = %err, "accept failed");
                tokio::select! {
                    _ = shutdown.cancelled() => return,
                    _ = tokio::time::sleep(Duration::from_millis(100)) => {}
                }
            }
        }
    }
}

/// Why a connection task stops.
enum Stop {
    Closed,
}

async fn serve_connection(
    stream: TcpStream,
    shared: Arc<Mutex<Shared>>,
    shutdown: CancellationToken,
    activity: Activity,
) {
    let conn_id = lock(&shared).controller.connect();
    // Cancelled with the task (evicted): the guard still releases the arm.
    struct Disconnect(Arc<Mutex<Shared>>, ConnId);
    impl Drop for Disconnect {
        fn drop(&mut self) {
            lock(&self.0).controller.disconnect(self.1, Instant::now());
        }
    }
    let _disconnect = Disconnect(shared.clone(), conn_id);
    let mut conn = Connection::new(stream);
    let _ = run_connection(&mut conn, conn_id, &shared, &shutdown, &activity).await;
}

async fn run_connection(
    conn: &mut Connection<TcpStream>,
    id: ConnId,
    shared: &Mutex<Shared>,
    shutdown: &CancellationToken,
    activity: &Activity,
) -> Result<(), Stop> {
    loop {
        let idle_timeout = lock(shared).idle_timeout;
        let packet = tokio::select! {
            _ = shutdown.cancelled() => return Err(Stop::Closed),
            () = tokio::time::sleep(idle_timeout) => {
                tracing::debug!(?idle_timeout, "closing an idle b-CAP connection");
                return Err(Stop::Closed);
            }
            p = conn.read_packet() => p,
        };
        let _busy = activity.begin_request();
        let packet = match packet {
            Ok(Some(p)) => p,
            Ok(None) => return Err(Stop::Closed),
            Err(err) => {
                // The reference server ends the connection on an undecodable
                // frame, without a reply (spec §1.7).
                tracing::warn!(cause = %err, "closing b-CAP connection on a bad frame");
                return Err(Stop::Closed);
            }
        };
        let serial = packet.serial;
        let function = packet.code;
        let fault = {
            let mut s = lock(shared);
            *s.requests.entry(packet.code).or_default() += 1;
            s.log(id, function, SimEventKind::Received);
            let at = s
                .faults
                .iter()
                .position(|f| f.function().is_none_or(|fid| fid == packet.code));
            at.map(|i| s.faults.remove(i))
        };
        let request = match Request::from_packet(&packet) {
            Ok(r) => r,
            Err(err) => {
                // Parseable frame, wrong arguments: an error reply, not a
                // close (the Python client spins forever on a close, §8.7).
                tracing::debug!(cause = %err, "bad b-CAP arguments");
                send(
                    conn,
                    &Response::error(serial, HResult::E_INVALIDARG).to_packet(),
                )
                .await?;
                continue;
            }
        };
        match fault {
            Some(Fault::DropLink {
                after_execute: false,
                ..
            }) => return Err(Stop::Closed),
            Some(Fault::Fail { hresult, .. }) => {
                let r = Response::error(serial, hresult);
                reply_after_delay(conn, id, shared, function, r).await?;
                continue;
            }
            Some(Fault::Busy { .. }) => {
                send(
                    conn,
                    &Response::error(serial, HResult::E_BUSY_PROC).to_packet(),
                )
                .await?;
                continue;
            }
            _ => {}
        }
        let outcome = {
            let mut s = lock(shared);
            let outcome = s.controller.handle(id, &request, Instant::now());
            // A session holding the arm is never closed to make room.
            activity.set_pinned(s.controller.arm_owner() == Some(id));
            outcome
        };
        if matches!(fault, Some(Fault::DropLink { .. })) {
            return Err(Stop::Closed);
        }
        match outcome {
            Outcome::Reply(hresult, value) => {
                let r = Response {
                    serial,
                    hresult,
                    value,
                };
                match fault {
                    Some(Fault::Stall { delay, stale, .. }) => {
                        let hold = Hold {
                            delay,
                            every: Some(STALL_TICK),
                            stale,
                        };
                        hold_then_reply(conn, id, shared, function, r, hold).await?;
                    }
                    _ => reply_after_delay(conn, id, shared, function, r).await?,
                }
            }
            Outcome::Blocking => {
                if wait_for_motion(conn, id, shared, serial).await? {
                    let r = Response::ok(serial, None);
                    reply_after_delay(conn, id, shared, function, r).await?;
                }
            }
        }
    }
}

async fn send(conn: &mut Connection<TcpStream>, p: &Packet) -> Result<(), Stop> {
    conn.write_packet(p).await.map_err(|_| Stop::Closed)
}

/// Reads a request that arrived while another executes and answers it
/// E_BUSY_PROC, as the reference server does.
async fn answer_busy(
    conn: &mut Connection<TcpStream>,
    shared: &Mutex<Shared>,
    read: Result<Option<Packet>, crate::robot::connection::ConnectionError>,
) -> Result<(), Stop> {
    match read {
        Ok(Some(p)) => {
            {
                let mut s = lock(shared);
                *s.requests.entry(p.code).or_default() += 1;
                s.busy_replies += 1;
            }
            send(
                conn,
                &Response::error(p.serial, HResult::E_BUSY_PROC).to_packet(),
            )
            .await
        }
        _ => Err(Stop::Closed),
    }
}

/// How often a [`Fault::Stall`] sends its keep-alive or stale reply.
const STALL_TICK: Duration = Duration::from_millis(100);

/// How a reply is held back.
#[derive(Debug, Clone, Copy)]
struct Hold {
    delay: Duration,
    /// Send something every this often meanwhile.
    every: Option<Duration>,
    /// That something is a stale-serial reply, not S_EXECUTING.
    stale: bool,
}

/// Waits the configured reply delay (answering intruding requests busy,
/// sending keep-alives if WDT is set), then sends `reply`.
async fn reply_after_delay(
    conn: &mut Connection<TcpStream>,
    id: ConnId,
    shared: &Mutex<Shared>,
    function: i32,
    reply: Response,
) -> Result<(), Stop> {
    let hold = {
        let s = lock(shared);
        Hold {
            delay: s.reply_delay,
            every: s.controller.options(id).wdt,
            stale: false,
        }
    };
    hold_then_reply(conn, id, shared, function, reply, hold).await
}

/// Holds `reply` back as `hold` says (answering intruding requests busy),
/// then sends and logs it.
async fn hold_then_reply(
    conn: &mut Connection<TcpStream>,
    id: ConnId,
    shared: &Mutex<Shared>,
    function: i32,
    reply: Response,
    hold: Hold,
) -> Result<(), Stop> {
    let serial = reply.serial;
    if !hold.delay.is_zero() {
        let until = tokio::time::Instant::now() + hold.delay;
        let mut keepalive = hold
            .every
            .map(|w| tokio::time::interval_at(tokio::time::Instant::now() + w, w));
        loop {
            tokio::select! {
                _ = tokio::time::sleep_until(until) => break,
                _ = tick(&mut keepalive) => {
                    let p = if hold.stale {
                        Response::ok(serial.wrapping_add(1000), None).to_packet()
                    } else {
                        Response::executing(serial).to_packet()
                    };
                    send(conn, &p).await?;
                }
                read = conn.read_packet() => answer_busy(conn, shared, read).await?,
            }
        }
    }
    send(conn, &reply.to_packet()).await?;
    lock(shared).log(id, function, SimEventKind::Replied);
    Ok(())
}

async fn tick(i: &mut Option<tokio::time::Interval>) {
    match i {
        Some(i) => {
            i.tick().await;
        }
        None => std::future::pending().await,
    }
}

/// Sends S_EXECUTING every WDT while the arm moves. Returns false if
/// InvokeTimeout expired (the reference server then sends no reply at all).
async fn wait_for_motion(
    conn: &mut Connection<TcpStream>,
    id: ConnId,
    shared: &Mutex<Shared>,
    serial: u16,
) -> Result<bool, Stop> {
    let options = lock(shared).controller.options(id);
    let give_up = tokio::time::Instant::now() + options.invoke_timeout;
    let mut keepalive = options
        .wdt
        .map(|w| tokio::time::interval_at(tokio::time::Instant::now() + w, w));
    let mut poll = tokio::time::interval(Duration::from_millis(2));
    loop {
        tokio::select! {
            _ = poll.tick() => {
                if !lock(shared).controller.is_moving(Instant::now()) {
                    return Ok(true);
                }
                if tokio::time::Instant::now() >= give_up {
                    tracing::warn!(serial, "InvokeTimeout expired; sending no reply, as the reference server does");
                    return Ok(false);
                }
            }
            _ = tick(&mut keepalive) => {
                send(conn, &Response::executing(serial).to_packet()).await?;
            }
            read = conn.read_packet() => answer_busy(conn, shared, read).await?,
        }
    }
}
