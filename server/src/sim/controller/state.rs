//! The simulated DENSO controller as a pure state machine: [`SimController`]
//! maps `(connection, Request, now)` to an [`Outcome`], holding per-connection
//! handles, arm ownership, motor, speeds and timed motion. No I/O and no clock
//! of its own: the caller passes the current time, so tests drive it without
//! sleeping. The accept loop in [`super::server`] is the only caller on a socket.
//!
//! Where the spec leaves the real controller's codes open (§10.3) this
//! simulator picks: E_ACCESSDENIED for a move without TakeArm (or TakeArm while
//! another connection holds the arm), E_FAIL for a move with the motor off,
//! E_ACCESSDENIED also for Motor without TakeArm,
//! E_HANDLE for a bad handle, E_INVALID_CMD_NAME for an unknown command.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use protocol::bcap::message::{ServiceOptions, fid, split_options};
use protocol::bcap::{Array, HResult, MovePose, PoseKind, Request, Variant};

use crate::geometry::DensoPose;

/// Identifies one client connection.
pub type ConnId = u64;

/// What the simulated arm is and how fast it moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Where the arm starts.
    pub initial_pose: DensoPose,
    /// Linear speed at Speed=100 and ExtSpeed=100, mm/s. Orientation changes
    /// at the same number in deg/s.
    pub max_speed_mm_s: f64,
    /// The FIG value CurPos reports.
    pub fig: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            initial_pose: crate::sim::cell::Cell::paper().capture_pose,
            max_speed_mm_s: 250.0,
            fig: 5.0,
        }
    }
}

/// What the accept loop must do with a request.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Reply now with this HRESULT and value.
    Reply(HResult, Option<Variant>),
    /// A blocking Robot_Move: send S_EXECUTING every WDT while
    /// [`SimController::is_moving`], then reply S_OK (argc 0).
    Blocking,
}

#[derive(Debug, Clone, PartialEq)]
enum Object {
    Controller,
    Robot,
    /// A variable: robot-level (`@…`) or controller-level (`I1`, `P1`…).
    Variable {
        name: String,
        robot: bool,
    },
}

#[derive(Debug, Default)]
struct Session {
    options: ServiceOptions,
    objects: HashMap<i32, Object>,
    next_handle: i32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Motion {
    from: DensoPose,
    to: DensoPose,
    start: Instant,
    duration: Duration,
}

/// The simulated controller: one arm shared by every connection, handles per
/// connection.
#[derive(Debug)]
pub struct SimController {
    config: SimConfig,
    pose: DensoPose,
    motion: Option<Motion>,
    owner: Option<ConnId>,
    motor: bool,
    /// Internal speed, % (Speed= option or Robot_Speed).
    speed: f64,
    /// External speed, % (ExtSpeed).
    ext_speed: f64,
    sessions: HashMap<ConnId, Session>,
    variables: HashMap<String, Variant>,
    next_conn: ConnId,
    moves_accepted: u64,
}

impl SimController {
    /// A controller at rest at `config.initial_pose`, motor off, arm free.
    pub fn new(config: SimConfig) -> Self {
        Self {
            config,
            pose: config.initial_pose,
            motion: None,
            owner: None,
            motor: false,
            speed: 100.0,
            ext_speed: 100.0,
            sessions: HashMap::new(),
            variables: HashMap::new(),
            next_conn: 1,
            moves_accepted: 0,
        }
    }

    /// Registers a new connection.
    pub fn connect(&mut self) -> ConnId {
        let id = self.next_conn;
        self.next_conn += 1;
        self.sessions.insert(
            id,
            Session {
                next_handle: 1,
                ..Session::default()
            },
        );
        id
    }

    /// A connection ended: release its objects as the reference server does,
    /// newest first. If it held the arm, the arm is given back and any motion
    /// it commanded is halted (a dropped link must not leave the arm moving).
    pub fn disconnect(&mut self, conn: ConnId, now: Instant) {
        self.sessions.remove(&conn);
        if self.owner == Some(conn) {
            self.halt(now);
            self.owner = None;
        }
    }

    /// The Service_Start options of a connection (WDT, InvokeTimeout).
    pub fn options(&self, conn: ConnId) -> ServiceOptions {
        self.sessions
            .get(&conn)
            .map(|s| s.options)
            .unwrap_or_default()
    }

    /// The flange pose at `now`, interpolated during motion.
    pub fn current_pose(&self, now: Instant) -> DensoPose {
        match self.motion {
            Some(m) => interpolate(&m, now),
            None => self.pose,
        }
    }

    /// True while a commanded motion is still under way at `now`.
    pub fn is_moving(&self, now: Instant) -> bool {
        self.motion
            .is_some_and(|m| now.saturating_duration_since(m.start) < m.duration)
    }

    /// True if the motor is on.
    pub fn motor_on(&self) -> bool {
        self.motor
    }

    /// The connection holding the arm, if any.
    pub fn arm_owner(&self) -> Option<ConnId> {
        self.owner
    }

    /// How many Robot_Move commands were accepted since start.
    pub fn moves_accepted(&self) -> u64 {
        self.moves_accepted
    }

    fn settle(&mut self, now: Instant) {
        if let Some(m) = self.motion
            && !self.is_moving(now)
        {
            self.pose = m.to;
            self.motion = None;
        }
    }

    fn halt(&mut self, now: Instant) {
        self.pose = self.current_pose(now);
        self.motion = None;
    }

    /// Handles one request from `conn` at `now`.
    pub fn handle(&mut self, conn: ConnId, req: &Request, now: Instant) -> Outcome {
        self.settle(now);
        match self.dispatch(conn, req, now) {
            Ok(o) => o,
            Err(h) => Outcome::Reply(h, None),
        }
    }

    fn session(&mut self, conn: ConnId) -> Result<&mut Session, HResult> {
        self.sessions.get_mut(&conn).ok_or(HResult::E_NOT_CONNECTED)
    }

    fn object(&mut self, conn: ConnId, handle: i32) -> Result<Object, HResult> {
        self.session(conn)?
            .objects
            .get(&handle)
            .cloned()
            .ok_or(HResult::E_HANDLE)
    }

    fn expect(&mut self, conn: ConnId, handle: i32, want: &Object) -> Result<(), HResult> {
        let got = self.object(conn, handle)?;
        if std::mem::discriminant(&got) == std::mem::discriminant(want) {
            Ok(())
        } else {
            Err(HResult::E_HANDLE)
        }
    }

    fn create(&mut self, conn: ConnId, obj: Object) -> Result<Outcome, HResult> {
        let s = self.session(conn)?;
        // The reference server's per-connection object limit.
        if s.objects.len() >= 1000 {
            return Err(HResult::E_MAX_OBJECT);
        }
        let h = s.next_handle;
        s.next_handle = s.next_handle.checked_add(1).unwrap_or(1);
        s.objects.insert(h, obj);
        Ok(Outcome::Reply(HResult::S_OK, Some(Variant::I4(h))))
    }

    fn release(&mut self, conn: ConnId, handle: i32, want: &Object) -> Result<Outcome, HResult> {
        self.expect(conn, handle, want)?;
        self.session(conn)?.objects.remove(&handle);
        Ok(ok_none())
    }

    fn dispatch(&mut self, conn: ConnId, req: &Request, now: Instant) -> Result<Outcome, HResult> {
        match req {
            Request::ServiceStart { option } => {
                let options = ServiceOptions::parse(option).map_err(|_| HResult::E_INVALIDARG)?;
                self.session(conn)?.options = options;
                Ok(ok_none())
            }
            Request::ServiceStop => {
                let s = self.session(conn)?;
                s.objects.clear();
                s.options = ServiceOptions::default();
                if self.owner == Some(conn) {
                    self.owner = None;
                }
                Ok(ok_none())
            }
            Request::ControllerConnect { provider, .. } => {
                let p = provider.to_ascii_lowercase();
                if !matches!(
                    p.as_str(),
                    "caoprov.denso.vrc"
                        | "caoprov.denso.vrc9"
                        | "caoprov.denso.rc8"
                        | "caoprov.denso.rc9"
                ) {
                    return Err(HResult::E_CAO_PROV_INVALID);
                }
                self.create(conn, Object::Controller)
            }
            Request::ControllerDisconnect { controller } => {
                self.release(conn, *controller, &Object::Controller)
            }
            Request::ControllerGetRobot { controller, .. } => {
                self.expect(conn, *controller, &Object::Controller)?;
                self.create(conn, Object::Robot)
            }
            Request::ControllerGetVariable {
                controller, name, ..
            } => {
                self.expect(conn, *controller, &Object::Controller)?;
                self.create(
                    conn,
                    Object::Variable {
                        name: name.clone(),
                        robot: false,
                    },
                )
            }
            Request::ControllerExecute {
                controller,
                command,
                ..
            } => {
                self.expect(conn, *controller, &Object::Controller)?;
                match command.to_ascii_lowercase().as_str() {
                    "clearerror" => Ok(empty()),
                    "getcurerrorcount" => Ok(Outcome::Reply(HResult::S_OK, Some(Variant::I4(0)))),
                    _ => Err(HResult::E_INVALID_CMD_NAME),
                }
            }
            Request::RobotGetVariable { robot, name, .. } => {
                self.expect(conn, *robot, &Object::Robot)?;
                let upper = name.to_ascii_uppercase();
                if !ROBOT_VARIABLES.contains(&upper.as_str()) {
                    return Err(HResult::E_CAO_OBJECT_NOTFOUND);
                }
                self.create(
                    conn,
                    Object::Variable {
                        name: upper,
                        robot: true,
                    },
                )
            }
            Request::RobotExecute {
                robot,
                command,
                param,
            } => {
                self.expect(conn, *robot, &Object::Robot)?;
                self.execute(conn, command, param, now)
            }
            Request::RobotMove {
                robot,
                pose,
                option,
                ..
            } => {
                self.expect(conn, *robot, &Object::Robot)?;
                self.start_move(conn, pose, option, now)
            }
            Request::RobotHalt { robot, .. } => {
                self.expect(conn, *robot, &Object::Robot)?;
                self.halt(now);
                Ok(ok_none())
            }
            Request::RobotSpeed { robot, speed, .. } => {
                self.expect(conn, *robot, &Object::Robot)?;
                let s = f64::from(*speed);
                if !(s > 0.0 && s <= 100.0) {
                    return Err(HResult::E_INVALIDARG);
                }
                self.speed = s;
                Ok(ok_none())
            }
            Request::RobotRelease { robot } => {
                self.release(conn, *robot, &Object::Robot)?;
                Ok(ok_none())
            }
            Request::VariableGetValue { variable } => {
                let Object::Variable { name, robot } = self.object(conn, *variable)? else {
                    return Err(HResult::E_HANDLE);
                };
                let v = self.read_variable(&name, robot, now);
                Ok(Outcome::Reply(HResult::S_OK, Some(v)))
            }
            Request::VariablePutValue { variable, value } => {
                let Object::Variable { name, robot } = self.object(conn, *variable)? else {
                    return Err(HResult::E_HANDLE);
                };
                self.write_variable(&name, robot, value)?;
                Ok(ok_none())
            }
            Request::VariableRelease { variable } => self.release(
                conn,
                *variable,
                &Object::Variable {
                    name: String::new(),
                    robot: false,
                },
            ),
            Request::Other { function, .. } => {
                if *function <= 0 || *function > fid::MAX {
                    Err(HResult::E_INVALIDARG)
                } else {
                    Err(HResult::E_NOTIMPL)
                }
            }
        }
    }

    fn execute(
        &mut self,
        conn: ConnId,
        command: &str,
        param: &Variant,
        now: Instant,
    ) -> Result<Outcome, HResult> {
        let nums = || param.as_f64_vec().ok_or(HResult::DISP_E_TYPEMISMATCH);
        match command.to_ascii_lowercase().as_str() {
            "curpos" => Ok(Outcome::Reply(
                HResult::S_OK,
                Some(self.position_variant(now)),
            )),
            "takearm" => match self.owner {
                Some(other) if other != conn => Err(HResult::E_ACCESSDENIED),
                _ => {
                    self.owner = Some(conn);
                    Ok(empty())
                }
            },
            "givearm" => {
                if self.owner == Some(conn) {
                    self.owner = None;
                }
                Ok(empty())
            }
            "motor" => {
                let on = nums()?.first().copied().ok_or(HResult::E_INVALIDARG)?;
                self.set_motor(conn, on != 0.0, now)?;
                Ok(empty())
            }
            "extspeed" => {
                let s = nums()?.first().copied().ok_or(HResult::E_INVALIDARG)?;
                if !(s > 0.0 && s <= 100.0) {
                    return Err(HResult::E_INVALIDARG);
                }
                self.ext_speed = s;
                Ok(empty())
            }
            _ => Err(HResult::E_INVALID_CMD_NAME),
        }
    }

    fn set_motor(&mut self, conn: ConnId, on: bool, now: Instant) -> Result<(), HResult> {
        // Like motion, the motor needs arm authority (TakeArm) first.
        if self.owner != Some(conn) {
            return Err(HResult::E_ACCESSDENIED);
        }
        if !on {
            self.halt(now);
        }
        self.motor = on;
        Ok(())
    }

    fn position_variant(&self, now: Instant) -> Variant {
        let mut v = self.current_pose(now).to_array().to_vec();
        v.push(self.config.fig);
        Variant::Array(Array::R8(v))
    }

    fn start_move(
        &mut self,
        conn: ConnId,
        pose: &Variant,
        option: &str,
        now: Instant,
    ) -> Result<Outcome, HResult> {
        if self.owner != Some(conn) {
            return Err(HResult::E_ACCESSDENIED);
        }
        if !self.motor {
            return Err(HResult::E_FAIL);
        }
        let target = MovePose::from_variant(pose).map_err(|_| HResult::E_INVALIDARG)?;
        if target.kind != PoseKind::P || target.values.len() < 6 {
            return Err(HResult::E_NOTIMPL);
        }
        if target.values.iter().any(|v| !v.is_finite()) {
            return Err(HResult::E_INVALIDARG);
        }
        let mut speed = self.speed;
        let mut next = false;
        for item in split_options(option) {
            let lower = item.to_ascii_lowercase();
            if lower == "next" {
                next = true;
            } else if let Some(v) = lower.strip_prefix("speed=") {
                // "SPEED=F2"-style speed names are not simulated.
                if let Ok(s) = v.trim().parse::<f64>() {
                    if !(s > 0.0 && s <= 100.0) {
                        return Err(HResult::E_INVALIDARG);
                    }
                    speed = s;
                }
            }
        }
        let v = &target.values;
        let to = DensoPose::new(v[0], v[1], v[2], v[3], v[4], v[5]);
        let from = self.current_pose(now);
        let rate = self.config.max_speed_mm_s * speed / 100.0 * self.ext_speed / 100.0;
        let linear =
            ((to.x - from.x).powi(2) + (to.y - from.y).powi(2) + (to.z - from.z).powi(2)).sqrt();
        let angular = [(to.rx, from.rx), (to.ry, from.ry), (to.rz, from.rz)]
            .iter()
            .map(|(a, b)| wrap_deg(a - b).abs())
            .fold(0.0, f64::max);
        // A finite but absurd target (1e300 mm) overflows the distance or the
        // duration: refuse it rather than panic on a client's numbers.
        let duration = Duration::try_from_secs_f64(linear.max(angular) / rate)
            .map_err(|_| HResult::E_INVALIDARG)?;
        self.motion = Some(Motion {
            from,
            to,
            start: now,
            duration,
        });
        self.moves_accepted += 1;
        self.settle(now);
        if next {
            Ok(ok_none())
        } else {
            Ok(Outcome::Blocking)
        }
    }

    fn read_variable(&mut self, name: &str, robot: bool, now: Instant) -> Variant {
        if robot {
            match name {
                "@CURRENT_POSITION" => self.position_variant(now),
                "@SERVO_ON" => Variant::Bool(self.motor),
                "@BUSY_STATUS" => Variant::Bool(self.is_moving(now)),
                "@EXTSPEED" => Variant::R4(self.ext_speed as f32),
                "@SPEED" => Variant::R4(self.speed as f32),
                _ => Variant::Empty,
            }
        } else {
            self.variables
                .get(&name.to_ascii_uppercase())
                .cloned()
                .unwrap_or_else(|| default_global(name))
        }
    }

    fn write_variable(&mut self, name: &str, robot: bool, value: &Variant) -> Result<(), HResult> {
        if robot {
            match name {
                "@SERVO_ON" => {
                    let on = value.as_f64().ok_or(HResult::DISP_E_TYPEMISMATCH)?;
                    self.motor = on != 0.0;
                    Ok(())
                }
                "@EXTSPEED" => {
                    let s = value.as_f64().ok_or(HResult::DISP_E_TYPEMISMATCH)?;
                    if !(s > 0.0 && s <= 100.0) {
                        return Err(HResult::E_INVALIDARG);
                    }
                    self.ext_speed = s;
                    Ok(())
                }
                _ => Err(HResult::E_CAO_NOT_WRITABLE),
            }
        } else {
            self.variables
                .insert(name.to_ascii_uppercase(), value.clone());
            Ok(())
        }
    }
}

/// Robot variables the simulator knows (`@BUSY_STATUS` is what the client
/// polls to learn that a NEXT move has finished).
const ROBOT_VARIABLES: &[&str] = &[
    "@CURRENT_POSITION",
    "@SERVO_ON",
    "@BUSY_STATUS",
    "@EXTSPEED",
    "@SPEED",
];

/// The zero value of a global variable by its name's type letter (§5.3).
fn default_global(name: &str) -> Variant {
    let upper = name.to_ascii_uppercase();
    if upper.starts_with("IO") {
        Variant::Bool(false)
    } else {
        match upper.chars().next() {
            Some('I') => Variant::I4(0),
            Some('F') => Variant::R4(0.0),
            Some('D') => Variant::R8(0.0),
            Some('S') => Variant::bstr(""),
            Some('P') => Variant::Array(Array::R4(vec![0.0; 7])),
            Some('J') => Variant::Array(Array::R4(vec![0.0; 8])),
            Some('T') => Variant::Array(Array::R4(vec![0.0; 10])),
            Some('V') => Variant::Array(Array::R4(vec![0.0; 3])),
            _ => Variant::Empty,
        }
    }
}

fn ok_none() -> Outcome {
    Outcome::Reply(HResult::S_OK, None)
}

/// Execute-type success: argc 1 with VT_EMPTY, as the reference server sends it.
fn empty() -> Outcome {
    Outcome::Reply(HResult::S_OK, Some(Variant::Empty))
}

fn wrap_deg(d: f64) -> f64 {
    (d + 180.0).rem_euclid(360.0) - 180.0
}

fn interpolate(m: &Motion, now: Instant) -> DensoPose {
    if m.duration.is_zero() {
        return m.to;
    }
    let t = (now.saturating_duration_since(m.start).as_secs_f64() / m.duration.as_secs_f64())
        .clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64| a + (b - a) * t;
    let alerp = |a: f64, b: f64| wrap_deg(a + wrap_deg(b - a) * t);
    let (a, b) = (m.from, m.to);
    if t >= 1.0 {
        return b;
    }
    DensoPose::new(
        lerp(a.x, b.x),
        lerp(a.y, b.y),
        lerp(a.z, b.z),
        alerp(a.rx, b.rx),
        alerp(a.ry, b.ry),
        alerp(a.rz, b.rz),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::bcap::Pass;

    fn session(c: &mut SimController, now: Instant) -> (ConnId, i32) {
        let conn = c.connect();
        let reply = |o| match o {
            Outcome::Reply(HResult::S_OK, Some(Variant::I4(h))) => h,
            other => panic!("expected a handle, got {other:?}"),
        };
        let ctrl = reply(c.handle(
            conn,
            &Request::ControllerConnect {
                name: "b-CAP".into(),
                provider: "CaoProv.DENSO.VRC".into(),
                machine: "localhost".into(),
                option: String::new(),
            },
            now,
        ));
        let robot = reply(c.handle(
            conn,
            &Request::ControllerGetRobot {
                controller: ctrl,
                name: "Arm".into(),
                option: String::new(),
            },
            now,
        ));
        (conn, robot)
    }

    fn exec(
        c: &mut SimController,
        conn: ConnId,
        robot: i32,
        cmd: &str,
        p: Variant,
        now: Instant,
    ) -> Outcome {
        c.handle(
            conn,
            &Request::RobotExecute {
                robot,
                command: cmd.into(),
                param: p,
            },
            now,
        )
    }

    /// A controller at (0, 0, 300) with `max_speed_mm_s`, a session that holds
    /// the arm with the motor on, and the time it was set up.
    fn armed(max_speed_mm_s: f64) -> (SimController, ConnId, i32, Instant) {
        let mut c = SimController::new(SimConfig {
            initial_pose: DensoPose::new(0.0, 0.0, 300.0, 180.0, 0.0, 180.0),
            max_speed_mm_s,
            fig: 5.0,
        });
        let t0 = Instant::now();
        let (conn, robot) = session(&mut c, t0);
        assert_eq!(
            exec(&mut c, conn, robot, "TakeArm", Variant::Empty, t0),
            empty()
        );
        let on = Variant::Array(Array::I4(vec![1, 0]));
        assert_eq!(exec(&mut c, conn, robot, "Motor", on, t0), empty());
        (c, conn, robot, t0)
    }

    fn mv(target: [f64; 6], option: &str, robot: i32) -> Request {
        Request::RobotMove {
            robot,
            comp: 2,
            pose: Variant::bstr(MovePose::p(target, Pass::Encoder).to_pac_string()),
            option: option.into(),
        }
    }

    #[test]
    fn a_target_too_far_to_time_is_refused_not_a_panic() {
        let (mut c, conn, robot, t0) = armed(200.0);
        for x in [1e300, 1e30] {
            let r = c.handle(
                conn,
                &mv([x, 0.0, 300.0, 180.0, 0.0, 180.0], "NEXT", robot),
                t0,
            );
            assert_eq!(r, Outcome::Reply(HResult::E_INVALIDARG, None), "x = {x}");
        }
        assert!(!c.is_moving(t0));
        assert_eq!(c.moves_accepted(), 0);
    }

    #[test]
    fn motion_is_timed_at_the_commanded_speed_and_interpolated() {
        let config = SimConfig {
            initial_pose: DensoPose::new(0.0, 0.0, 300.0, 180.0, 0.0, 180.0),
            max_speed_mm_s: 200.0,
            fig: 5.0,
        };
        let mut c = SimController::new(config);
        let t0 = Instant::now();
        let (conn, robot) = session(&mut c, t0);
        let on = Variant::Array(Array::I4(vec![1, 0]));
        assert_eq!(
            exec(&mut c, conn, robot, "Motor", on.clone(), t0),
            Outcome::Reply(HResult::E_ACCESSDENIED, None)
        );
        exec(&mut c, conn, robot, "TakeArm", Variant::Empty, t0);
        assert_eq!(exec(&mut c, conn, robot, "Motor", on, t0), empty());
        // 100 mm at 50 % of 200 mm/s = 1 s.
        let r = c.handle(
            conn,
            &mv(
                [100.0, 0.0, 300.0, 180.0, 0.0, 180.0],
                "Speed=50,NEXT",
                robot,
            ),
            t0,
        );
        assert_eq!(r, ok_none());
        let half = t0 + Duration::from_millis(500);
        assert!(c.is_moving(half));
        let p = c.current_pose(half);
        assert!((p.x - 50.0).abs() < 1e-9, "{p:?}");
        assert!(!c.is_moving(t0 + Duration::from_millis(1001)));
        assert_eq!(c.current_pose(t0 + Duration::from_secs(2)).x, 100.0);
        // Without NEXT the move blocks.
        let t1 = t0 + Duration::from_secs(2);
        assert_eq!(
            c.handle(
                conn,
                &mv([0.0, 0.0, 300.0, 180.0, 0.0, 180.0], "", robot),
                t1
            ),
            Outcome::Blocking
        );
    }

    #[test]
    fn halt_stops_the_arm_where_it_is() {
        let (mut c, conn, robot, t0) = armed(100.0);
        c.handle(
            conn,
            &mv([0.0, 0.0, 200.0, 180.0, 0.0, 180.0], "NEXT", robot),
            t0,
        );
        let t = t0 + Duration::from_millis(250);
        assert_eq!(
            c.handle(
                conn,
                &Request::RobotHalt {
                    robot,
                    option: String::new()
                },
                t
            ),
            ok_none()
        );
        assert!(!c.is_moving(t + Duration::from_secs(5)));
        let z = c.current_pose(t + Duration::from_secs(5)).z;
        assert!((z - 275.0).abs() < 1e-9, "{z}");
    }

    #[test]
    fn handles_are_per_connection_and_checked() {
        let mut c = SimController::new(SimConfig::default());
        let t = Instant::now();
        let (_a, robot) = session(&mut c, t);
        let b = c.connect();
        assert_eq!(
            c.handle(b, &Request::RobotRelease { robot }, t),
            Outcome::Reply(HResult::E_HANDLE, None)
        );
        assert_eq!(
            c.handle(
                b,
                &Request::Other {
                    function: 0,
                    args: vec![]
                },
                t
            ),
            Outcome::Reply(HResult::E_INVALIDARG, None)
        );
        assert_eq!(
            c.handle(
                b,
                &Request::Other {
                    function: 65,
                    args: vec![]
                },
                t
            ),
            Outcome::Reply(HResult::E_NOTIMPL, None)
        );
    }

    #[test]
    fn a_dropped_connection_gives_the_arm_back_and_stops_its_motion() {
        let mut c = SimController::new(SimConfig::default());
        let t0 = Instant::now();
        let (conn, robot) = session(&mut c, t0);
        exec(&mut c, conn, robot, "TakeArm", Variant::Empty, t0);
        exec(&mut c, conn, robot, "Motor", Variant::I4(1), t0);
        let p = c.current_pose(t0);
        c.handle(
            conn,
            &mv([p.x + 100.0, p.y, p.z, p.rx, p.ry, p.rz], "NEXT", robot),
            t0,
        );
        c.disconnect(conn, t0 + Duration::from_millis(10));
        assert_eq!(c.arm_owner(), None);
        assert!(!c.is_moving(t0 + Duration::from_millis(20)));
    }
}
