//! Typed b-CAP messages: [`Request`] (one variant per function a driver or a
//! simulator needs) and [`Response`], with `to_packet`/`from_packet`. Also the
//! Service_Start option string ([`ServiceOptions`]). Pure: no I/O.

use std::time::Duration;

use super::hresult::HResult;
use super::packet::Packet;
use super::variant::Variant;

/// Function IDs (spec §3, the table "All 137 IDs"; semantics in §3.1).
#[allow(missing_docs)]
pub mod fid {
    /// Spec §3 / §3.1: BSTR option (WDT, InvokeTimeout, §1.9).
    pub const SERVICE_START: i32 = 1;
    /// Spec §3: no arguments.
    pub const SERVICE_STOP: i32 = 2;
    /// Spec §3 / §5.1: name, provider, machine, option → VT_I4 handle.
    pub const CONTROLLER_CONNECT: i32 = 3;
    /// Spec §3: I4 controller.
    pub const CONTROLLER_DISCONNECT: i32 = 4;
    /// Spec §3: I4 controller, BSTR name, BSTR option → VT_I4 handle.
    pub const CONTROLLER_GET_ROBOT: i32 = 7;
    /// Spec §3: I4 controller, BSTR name, BSTR option → VT_I4 handle.
    pub const CONTROLLER_GET_VARIABLE: i32 = 9;
    /// Spec §3: I4 controller, BSTR command, VARIANT param → VARIANT.
    pub const CONTROLLER_EXECUTE: i32 = 17;
    /// Spec §3 / §5.3: I4 robot, BSTR name, BSTR option → VT_I4 handle.
    pub const ROBOT_GET_VARIABLE: i32 = 62;
    /// Spec §3 / §5.2: I4 robot, BSTR command, VARIANT param → VARIANT.
    pub const ROBOT_EXECUTE: i32 = 64;
    /// Spec §3.1: I4 robot, BSTR option.
    pub const ROBOT_HALT: i32 = 70;
    /// Spec §3 / §5.4: I4 robot, I4 comp, VARIANT pose, BSTR option.
    pub const ROBOT_MOVE: i32 = 72;
    /// Spec §3.1: I4 robot, I4 axis, R4 speed %.
    pub const ROBOT_SPEED: i32 = 74;
    /// Spec §3: I4 robot.
    pub const ROBOT_RELEASE: i32 = 84;
    /// Spec §3: I4 variable → VARIANT.
    pub const VARIABLE_GET_VALUE: i32 = 101;
    /// Spec §3: I4 variable, VARIANT value.
    pub const VARIABLE_PUT_VALUE: i32 = 102;
    /// Spec §3: I4 variable.
    pub const VARIABLE_RELEASE: i32 = 111;
    /// Highest valid function ID (§1.8: ≤ 0 or ≥ 138 is E_INVALIDARG).
    pub const MAX: i32 = 137;
}

/// A request to the controller. Handles are `i32` (sent as VT_I4).
#[derive(Debug, Clone, PartialEq)]
#[allow(missing_docs)]
pub enum Request {
    ServiceStart {
        option: String,
    },
    ServiceStop,
    ControllerConnect {
        name: String,
        provider: String,
        machine: String,
        option: String,
    },
    ControllerDisconnect {
        controller: i32,
    },
    ControllerGetRobot {
        controller: i32,
        name: String,
        option: String,
    },
    ControllerGetVariable {
        controller: i32,
        name: String,
        option: String,
    },
    ControllerExecute {
        controller: i32,
        command: String,
        param: Variant,
    },
    RobotGetVariable {
        robot: i32,
        name: String,
        option: String,
    },
    RobotExecute {
        robot: i32,
        command: String,
        param: Variant,
    },
    RobotHalt {
        robot: i32,
        option: String,
    },
    /// `pose` is a BSTR (`"@P P(…)"`) or a VARIANT array (see [`super::pose`]).
    RobotMove {
        robot: i32,
        comp: i32,
        pose: Variant,
        option: String,
    },
    RobotSpeed {
        robot: i32,
        axis: i32,
        speed: f32,
    },
    RobotRelease {
        robot: i32,
    },
    VariableGetValue {
        variable: i32,
    },
    VariablePutValue {
        variable: i32,
        value: Variant,
    },
    VariableRelease {
        variable: i32,
    },
    /// Any other function ID, arguments untyped (a simulator answers these
    /// with E_NOTIMPL or E_INVALIDARG).
    Other {
        function: i32,
        args: Vec<Variant>,
    },
}

/// Why a well-framed packet is not the request its function ID promises.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MessageError {
    /// Wrong number of arguments.
    #[error("{function}: expected {expected} arguments, got {got}")]
    ArgCount {
        /// The function's name.
        function: &'static str,
        /// How many it takes.
        expected: usize,
        /// How many came.
        got: usize,
    },
    /// An argument of the wrong type.
    #[error("{function}: argument {index} should be {expected}, got VARIANT type 0x{vt:04x}")]
    ArgType {
        /// The function's name.
        function: &'static str,
        /// Zero-based index.
        index: usize,
        /// What it should be.
        expected: &'static str,
        /// What it was.
        vt: u16,
    },
    /// A reply with more than one return value (DENSO's C client rejects it).
    #[error("reply carries {0} return values; b-CAP replies carry at most one")]
    TooManyValues(usize),
}

/// The outcome of a request: the HRESULT and the value, if any.
#[derive(Debug, Clone, PartialEq)]
pub struct Response {
    /// The request's serial.
    pub serial: u16,
    /// S_OK, another success code, S_EXECUTING (keep-alive) or a failure.
    pub hresult: HResult,
    /// The return value (argc 1), or `None` (argc 0).
    pub value: Option<Variant>,
}

impl Response {
    /// A success with a value.
    pub fn ok(serial: u16, value: Option<Variant>) -> Self {
        Self {
            serial,
            hresult: HResult::S_OK,
            value,
        }
    }

    /// A failure (argc 0, as the reference server sends it).
    pub fn error(serial: u16, hresult: HResult) -> Self {
        Self {
            serial,
            hresult,
            value: None,
        }
    }

    /// The S_EXECUTING keep-alive for `serial`.
    pub fn executing(serial: u16) -> Self {
        Self::error(serial, HResult::S_EXECUTING)
    }

    /// The packet to send.
    pub fn to_packet(&self) -> Packet {
        Packet {
            serial: self.serial,
            reserved: 0,
            code: self.hresult.0,
            args: self.value.iter().cloned().collect(),
        }
    }

    /// Reads a reply packet; more than one value is an error.
    pub fn from_packet(packet: Packet) -> Result<Self, MessageError> {
        if packet.args.len() > 1 {
            return Err(MessageError::TooManyValues(packet.args.len()));
        }
        Ok(Self {
            serial: packet.serial,
            hresult: HResult(packet.code),
            value: packet.args.into_iter().next(),
        })
    }
}

impl Request {
    /// The function ID.
    pub fn function_id(&self) -> i32 {
        match self {
            Request::ServiceStart { .. } => fid::SERVICE_START,
            Request::ServiceStop => fid::SERVICE_STOP,
            Request::ControllerConnect { .. } => fid::CONTROLLER_CONNECT,
            Request::ControllerDisconnect { .. } => fid::CONTROLLER_DISCONNECT,
            Request::ControllerGetRobot { .. } => fid::CONTROLLER_GET_ROBOT,
            Request::ControllerGetVariable { .. } => fid::CONTROLLER_GET_VARIABLE,
            Request::ControllerExecute { .. } => fid::CONTROLLER_EXECUTE,
            Request::RobotGetVariable { .. } => fid::ROBOT_GET_VARIABLE,
            Request::RobotExecute { .. } => fid::ROBOT_EXECUTE,
            Request::RobotHalt { .. } => fid::ROBOT_HALT,
            Request::RobotMove { .. } => fid::ROBOT_MOVE,
            Request::RobotSpeed { .. } => fid::ROBOT_SPEED,
            Request::RobotRelease { .. } => fid::ROBOT_RELEASE,
            Request::VariableGetValue { .. } => fid::VARIABLE_GET_VALUE,
            Request::VariablePutValue { .. } => fid::VARIABLE_PUT_VALUE,
            Request::VariableRelease { .. } => fid::VARIABLE_RELEASE,
            Request::Other { function, .. } => *function,
        }
    }

    /// True for requests that may move the arm: these are never re-sent
    /// after a lost link, because they may already have run.
    pub fn is_motion(&self) -> bool {
        match self {
            Request::RobotMove { .. } => true,
            Request::RobotExecute { command, .. } => {
                // Execute commands that move or change what motion does.
                !matches!(
                    command.to_ascii_lowercase().as_str(),
                    "curpos" | "curjnt" | "highcurjntex" | "takearm" | "givearm" | "getstatus"
                )
            }
            Request::Other { .. } | Request::ControllerExecute { .. } => true,
            _ => false,
        }
    }

    /// The packet to send with `serial`.
    pub fn to_packet(&self, serial: u16) -> Packet {
        let s = |v: &String| Variant::Bstr(v.clone());
        let args = match self {
            Request::ServiceStart { option } => vec![s(option)],
            Request::ServiceStop => vec![],
            Request::ControllerConnect {
                name,
                provider,
                machine,
                option,
            } => vec![s(name), s(provider), s(machine), s(option)],
            Request::ControllerDisconnect { controller } => vec![Variant::I4(*controller)],
            Request::ControllerGetRobot {
                controller,
                name,
                option,
            }
            | Request::ControllerGetVariable {
                controller,
                name,
                option,
            } => vec![Variant::I4(*controller), s(name), s(option)],
            Request::ControllerExecute {
                controller,
                command,
                param,
            } => vec![Variant::I4(*controller), s(command), param.clone()],
            Request::RobotGetVariable {
                robot,
                name,
                option,
            } => vec![Variant::I4(*robot), s(name), s(option)],
            Request::RobotExecute {
                robot,
                command,
                param,
            } => vec![Variant::I4(*robot), s(command), param.clone()],
            Request::RobotHalt { robot, option } => vec![Variant::I4(*robot), s(option)],
            Request::RobotMove {
                robot,
                comp,
                pose,
                option,
            } => vec![
                Variant::I4(*robot),
                Variant::I4(*comp),
                pose.clone(),
                s(option),
            ],
            Request::RobotSpeed { robot, axis, speed } => {
                vec![Variant::I4(*robot), Variant::I4(*axis), Variant::R4(*speed)]
            }
            Request::RobotRelease { robot } => vec![Variant::I4(*robot)],
            Request::VariableGetValue { variable } | Request::VariableRelease { variable } => {
                vec![Variant::I4(*variable)]
            }
            Request::VariablePutValue { variable, value } => {
                vec![Variant::I4(*variable), value.clone()]
            }
            Request::Other { args, .. } => args.clone(),
        };
        Packet {
            serial,
            reserved: 0,
            code: self.function_id(),
            args,
        }
    }

    /// Reads a request packet. Handles may be any integer VARIANT (DENSO's
    /// ROS2 driver sends VT_UI4); strings may be VT_EMPTY (read as `""`).
    pub fn from_packet(packet: &Packet) -> Result<Self, MessageError> {
        let a = Args {
            function: name_of(packet.code),
            args: &packet.args,
        };
        Ok(match packet.code {
            fid::SERVICE_START => {
                // The option is optional in practice: accept zero or one.
                if a.args.is_empty() {
                    Request::ServiceStart {
                        option: String::new(),
                    }
                } else {
                    a.count(1)?;
                    Request::ServiceStart { option: a.str(0)? }
                }
            }
            fid::SERVICE_STOP => Request::ServiceStop,
            fid::CONTROLLER_CONNECT => {
                a.count(4)?;
                Request::ControllerConnect {
                    name: a.str(0)?,
                    provider: a.str(1)?,
                    machine: a.str(2)?,
                    option: a.str(3)?,
                }
            }
            fid::CONTROLLER_DISCONNECT => {
                a.count(1)?;
                Request::ControllerDisconnect {
                    controller: a.handle(0)?,
                }
            }
            fid::CONTROLLER_GET_ROBOT | fid::CONTROLLER_GET_VARIABLE => {
                a.count(3)?;
                let (controller, name, option) = (a.handle(0)?, a.str(1)?, a.str(2)?);
                if packet.code == fid::CONTROLLER_GET_ROBOT {
                    Request::ControllerGetRobot {
                        controller,
                        name,
                        option,
                    }
                } else {
                    Request::ControllerGetVariable {
                        controller,
                        name,
                        option,
                    }
                }
            }
            fid::CONTROLLER_EXECUTE => {
                a.count(3)?;
                Request::ControllerExecute {
                    controller: a.handle(0)?,
                    command: a.str(1)?,
                    param: a.args[2].clone(),
                }
            }
            fid::ROBOT_GET_VARIABLE => {
                a.count(3)?;
                Request::RobotGetVariable {
                    robot: a.handle(0)?,
                    name: a.str(1)?,
                    option: a.str(2)?,
                }
            }
            fid::ROBOT_EXECUTE => {
                a.count(3)?;
                Request::RobotExecute {
                    robot: a.handle(0)?,
                    command: a.str(1)?,
                    param: a.args[2].clone(),
                }
            }
            fid::ROBOT_HALT => {
                a.count(2)?;
                Request::RobotHalt {
                    robot: a.handle(0)?,
                    option: a.str(1)?,
                }
            }
            fid::ROBOT_MOVE => {
                a.count(4)?;
                Request::RobotMove {
                    robot: a.handle(0)?,
                    comp: a.handle(1)?,
                    pose: a.args[2].clone(),
                    option: a.str(3)?,
                }
            }
            fid::ROBOT_SPEED => {
                a.count(3)?;
                Request::RobotSpeed {
                    robot: a.handle(0)?,
                    axis: a.handle(1)?,
                    speed: a.number(2)? as f32,
                }
            }
            fid::ROBOT_RELEASE => {
                a.count(1)?;
                Request::RobotRelease {
                    robot: a.handle(0)?,
                }
            }
            fid::VARIABLE_GET_VALUE | fid::VARIABLE_RELEASE => {
                a.count(1)?;
                let variable = a.handle(0)?;
                if packet.code == fid::VARIABLE_GET_VALUE {
                    Request::VariableGetValue { variable }
                } else {
                    Request::VariableRelease { variable }
                }
            }
            fid::VARIABLE_PUT_VALUE => {
                a.count(2)?;
                Request::VariablePutValue {
                    variable: a.handle(0)?,
                    value: a.args[1].clone(),
                }
            }
            function => Request::Other {
                function,
                args: packet.args.clone(),
            },
        })
    }
}

/// The name of a typed function ID (for error messages).
pub fn name_of(function: i32) -> &'static str {
    match function {
        fid::SERVICE_START => "Service_Start",
        fid::SERVICE_STOP => "Service_Stop",
        fid::CONTROLLER_CONNECT => "Controller_Connect",
        fid::CONTROLLER_DISCONNECT => "Controller_Disconnect",
        fid::CONTROLLER_GET_ROBOT => "Controller_GetRobot",
        fid::CONTROLLER_GET_VARIABLE => "Controller_GetVariable",
        fid::CONTROLLER_EXECUTE => "Controller_Execute",
        fid::ROBOT_GET_VARIABLE => "Robot_GetVariable",
        fid::ROBOT_EXECUTE => "Robot_Execute",
        fid::ROBOT_HALT => "Robot_Halt",
        fid::ROBOT_MOVE => "Robot_Move",
        fid::ROBOT_SPEED => "Robot_Speed",
        fid::ROBOT_RELEASE => "Robot_Release",
        fid::VARIABLE_GET_VALUE => "Variable_GetValue",
        fid::VARIABLE_PUT_VALUE => "Variable_PutValue",
        fid::VARIABLE_RELEASE => "Variable_Release",
        _ => "b-CAP function",
    }
}

struct Args<'a> {
    function: &'static str,
    args: &'a [Variant],
}

impl Args<'_> {
    fn count(&self, expected: usize) -> Result<(), MessageError> {
        if self.args.len() != expected {
            return Err(MessageError::ArgCount {
                function: self.function,
                expected,
                got: self.args.len(),
            });
        }
        Ok(())
    }
    fn wrong(&self, index: usize, expected: &'static str) -> MessageError {
        MessageError::ArgType {
            function: self.function,
            index,
            expected,
            vt: self.args[index].vt(),
        }
    }
    fn str(&self, index: usize) -> Result<String, MessageError> {
        match &self.args[index] {
            Variant::Bstr(s) => Ok(s.clone()),
            Variant::Empty => Ok(String::new()),
            _ => Err(self.wrong(index, "a BSTR")),
        }
    }
    fn handle(&self, index: usize) -> Result<i32, MessageError> {
        self.args[index]
            .as_i64()
            .and_then(|v| {
                i32::try_from(v)
                    .ok()
                    .or(u32::try_from(v).ok().map(|u| u as i32))
            })
            .ok_or_else(|| self.wrong(index, "an integer"))
    }
    fn number(&self, index: usize) -> Result<f64, MessageError> {
        self.args[index]
            .as_f64()
            .ok_or_else(|| self.wrong(index, "a number"))
    }
}

/// The Service_Start options this codec understands (spec §1.9).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceOptions {
    /// `WDT=<ms>`: keep-alive interval while a request executes; `None` = no
    /// keep-alives.
    pub wdt: Option<Duration>,
    /// `InvokeTimeout=<ms>`: the longest a request may execute (default 180 s).
    pub invoke_timeout: Duration,
}

/// A Service_Start option string that cannot be accepted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OptionError {
    /// A value that is not a whole number of milliseconds.
    #[error("Service_Start option {key}: {value:?} is not a number of milliseconds")]
    NotANumber {
        /// The key as written.
        key: String,
        /// The value as written.
        value: String,
    },
    /// WDT or InvokeTimeout below 80 ms (the reference server's floor).
    #[error("Service_Start option {key}={ms} is below the 80 ms minimum")]
    TooSmall {
        /// The key as written.
        key: String,
        /// The value.
        ms: u64,
    },
}

impl Default for ServiceOptions {
    fn default() -> Self {
        Self {
            wdt: None,
            invoke_timeout: Duration::from_millis(180_000),
        }
    }
}

impl ServiceOptions {
    /// Parses `",WDT=400,InvokeTimeout=180000"`-style strings: comma
    /// separated, keys case-insensitive, spaces trimmed, empty items and
    /// unknown keys ignored, values optionally bracketed.
    pub fn parse(option: &str) -> Result<Self, OptionError> {
        let mut out = Self::default();
        for item in split_options(option) {
            let Some((key, value)) = item.split_once('=') else {
                continue;
            };
            let key = key.trim();
            let value = unbracket(value.trim());
            let lower = key.to_ascii_lowercase();
            if lower != "wdt" && lower != "invoketimeout" {
                continue;
            }
            let ms: u64 = value.parse().map_err(|_| OptionError::NotANumber {
                key: key.to_owned(),
                value: value.to_owned(),
            })?;
            if ms < 80 {
                return Err(OptionError::TooSmall {
                    key: key.to_owned(),
                    ms,
                });
            }
            let d = Duration::from_millis(ms);
            if lower == "wdt" {
                out.wdt = Some(d);
            } else {
                out.invoke_timeout = d;
            }
        }
        Ok(out)
    }

    /// The option string a client sends for these options.
    pub fn to_option_string(&self) -> String {
        let mut s = String::new();
        if let Some(w) = self.wdt {
            s.push_str(&format!("WDT={}", w.as_millis()));
        }
        if !s.is_empty() {
            s.push(',');
        }
        s.push_str(&format!(
            "InvokeTimeout={}",
            self.invoke_timeout.as_millis()
        ));
        s
    }
}

/// Splits on commas outside brackets; trims; drops empty items.
pub fn split_options(option: &str) -> Vec<&str> {
    let mut items = Vec::new();
    let mut depth = 0i32;
    let mut start = 0;
    for (i, c) in option.char_indices() {
        match c {
            '(' | '[' | '{' | '<' => depth += 1,
            ')' | ']' | '}' | '>' => depth -= 1,
            ',' if depth <= 0 => {
                items.push(option[start..i].trim());
                start = i + 1;
            }
            _ => {}
        }
    }
    items.push(option[start..].trim());
    items.retain(|s| !s.is_empty());
    items
}

fn unbracket(v: &str) -> &str {
    let b = v.as_bytes();
    if b.len() >= 2
        && matches!(
            (b[0], b[b.len() - 1]),
            (b'(', b')') | (b'[', b']') | (b'{', b'}') | (b'<', b'>')
        )
    {
        v[1..v.len() - 1].trim()
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn service_options_follow_the_reference_server() {
        let o = ServiceOptions::parse(",WDT=400,InvokeTimeout=180000").unwrap();
        assert_eq!(o.wdt, Some(Duration::from_millis(400)));
        assert_eq!(o.invoke_timeout, Duration::from_secs(180));
        let o = ServiceOptions::parse(" wdt = [250] , , other=x").unwrap();
        assert_eq!(o.wdt, Some(Duration::from_millis(250)));
        assert_eq!(
            ServiceOptions::parse("").unwrap(),
            ServiceOptions::default()
        );
        assert!(matches!(
            ServiceOptions::parse("WDT=50"),
            Err(OptionError::TooSmall { ms: 50, .. })
        ));
        assert!(matches!(
            ServiceOptions::parse("InvokeTimeout=soon"),
            Err(OptionError::NotANumber { .. })
        ));
        let round = ServiceOptions::parse(&o.to_option_string()).unwrap();
        assert_eq!(round, o);
    }

    #[test]
    fn handles_are_accepted_from_any_integer_type() {
        let p = Packet {
            serial: 1,
            reserved: 0,
            code: fid::ROBOT_RELEASE,
            args: vec![Variant::Ui4(7)],
        };
        assert_eq!(
            Request::from_packet(&p).unwrap(),
            Request::RobotRelease { robot: 7 }
        );
        let bad = Packet {
            args: vec![Variant::bstr("seven")],
            ..p
        };
        assert!(matches!(
            Request::from_packet(&bad),
            Err(MessageError::ArgType { index: 0, .. })
        ));
    }

    #[test]
    fn replies_with_two_values_are_rejected() {
        let p = Packet {
            serial: 3,
            reserved: 0,
            code: 0,
            args: vec![Variant::I4(1), Variant::I4(2)],
        };
        assert_eq!(
            Response::from_packet(p),
            Err(MessageError::TooManyValues(2))
        );
    }
}
