//! b-CAP over loopback TCP: the robot client against the simulated DENSO
//! controller, and DENSO's own captured packets replayed against the simulator.

use std::time::{Duration, Instant};

use harness::{fixture, within};
use protocol::bcap::message::fid;
use protocol::bcap::{HResult, Packet, Request, Response, Variant};
use tabletcal::geometry::DensoPose;
use tabletcal::robot::client::{CallError, Client};
use tabletcal::robot::connection::Connection;
use tabletcal::robot::{
    BcapConfig, BcapRobot, GuardError, MotionGuard, Robot, RobotError, Speed, Workspace,
};
use tabletcal::sim::controller::{Fault, SimConfig, SimEventKind, SimRobot};
use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;
use tokio_util::sync::CancellationToken;

const LIMIT: Duration = Duration::from_secs(10);

/// The pose of the captured CurPos reply, so replayed replies match bytes.
pub(crate) const HOME: DensoPose = DensoPose::new(350.0, 0.0, 400.0, 180.0, 0.0, 180.0);

/// The next packet on `conn` within [`LIMIT`]; a closed link or a timeout
/// fails the test, naming `what` was awaited.
async fn next_packet(conn: &mut Connection<TcpStream>, what: &str) -> Packet {
    within(LIMIT, what, conn.read_packet())
        .await
        .unwrap()
        .unwrap_or_else(|| panic!("{what}: the link closed"))
}

pub(crate) async fn sim(max_speed_mm_s: f64) -> SimRobot {
    let config = SimConfig {
        initial_pose: HOME,
        max_speed_mm_s,
        fig: 5.0,
    };
    SimRobot::bind("127.0.0.1:0", config, CancellationToken::new())
        .await
        .expect("bind the simulator on port 0")
}

pub(crate) fn config(sim: &SimRobot) -> BcapConfig {
    let mut c = BcapConfig::new(sim.local_addr().to_string());
    c.read_timeout = Duration::from_millis(500);
    c.wdt = Some(Duration::from_millis(100));
    c.reconnect_deadline = Duration::from_secs(3);
    c.poll_interval = Duration::from_millis(5);
    c
}

pub(crate) async fn robot(sim: &SimRobot) -> BcapRobot {
    within(LIMIT, "client connect", BcapRobot::connect(config(sim)))
        .await
        .expect("connect to the simulator")
}

pub(crate) async fn armed(sim: &SimRobot) -> BcapRobot {
    let r = robot(sim).await;
    r.take_arm().await.unwrap();
    r.set_motor(true).await.unwrap();
    r
}

fn close(a: &DensoPose, b: &DensoPose) -> bool {
    a.to_array()
        .iter()
        .zip(b.to_array())
        .all(|(x, y)| (x - y).abs() < 1e-6)
}

fn slow() -> Speed {
    Speed::percent(10.0).unwrap()
}

#[tokio::test]
async fn captured_official_client_session_gets_the_replies_it_accepted() {
    // DENSO's Python client's exact requests (serials 1..17), replayed raw.
    let text = std::fs::read_to_string(fixture("bcap/packets.json")).unwrap();
    let packets: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text).unwrap();
    let sim = sim(5000.0).await;
    let stream = TcpStream::connect(sim.local_addr()).await.unwrap();
    let mut conn = Connection::new(stream);
    let unhex = |s: &str| -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    };
    let session = [
        "Service_Start",
        "Controller_Connect",
        "Controller_GetRobot",
        "Robot_Execute_CurPos",
        "Robot_Execute_TakeArm",
        "Robot_Execute_Motor_On",
        "Robot_Execute_ExtSpeed",
        "Robot_Move",
        "Robot_Move_VariantPose",
        "Robot_Speed",
        "Robot_GetVariable_CurrentPosition",
        "Variable_GetValue",
        "Variable_Release",
        "Robot_Execute_GiveArm",
        "Robot_Release",
        "Controller_Disconnect",
        "Service_Stop",
    ];
    for (i, name) in session.into_iter().enumerate() {
        assert_eq!(
            packets[name]["serial"].as_u64(),
            Some(i as u64 + 1),
            "{name}"
        );
        let req = unhex(packets[name]["hex"].as_str().unwrap());
        conn.get_mut().write_all(&req).await.unwrap();
        let reply = next_packet(&mut conn, name).await;
        let expected = unhex(packets[&format!("{name}_reply")]["hex"].as_str().unwrap());
        if name == "Variable_GetValue" {
            // The arm has moved to (300, 0, 300) by now; the capture's fake
            // server still reported its fixed pose.
            assert_eq!(
                reply.args,
                vec![Variant::Array(protocol::bcap::Array::R8(vec![
                    300.0, 0.0, 300.0, 180.0, 0.0, 180.0, 5.0
                ]))]
            );
        } else {
            assert_eq!(reply.to_bytes().as_ref(), expected.as_slice(), "{name}");
        }
    }
    assert!(!sim.arm_taken());
}

#[tokio::test]
async fn full_standard_session_moves_the_arm_and_gives_it_back_on_shutdown() {
    let sim = sim(1000.0).await;
    let r = robot(&sim).await;
    let start = r.current_pose().await.unwrap();
    assert!(close(&start, &HOME), "{start:?}");
    r.take_arm().await.unwrap();
    r.set_motor(true).await.unwrap();
    assert!(sim.arm_taken() && sim.motor_on());
    let target = DensoPose::new(300.0, 20.0, 350.0, 180.0, 0.0, 170.0);
    within(
        LIMIT,
        "move",
        r.move_to(target, Speed::percent(50.0).unwrap()),
    )
    .await
    .unwrap();
    assert!(close(&r.current_pose().await.unwrap(), &target));
    assert!(close(&sim.current_pose(), &target));
    r.shutdown().await;
    assert!(!sim.arm_taken(), "shutdown must give the arm back");
    assert_eq!(sim.requests_received(fid::SERVICE_STOP), 1);
    assert_eq!(sim.requests_received(fid::ROBOT_RELEASE), 1);
    assert!(matches!(r.current_pose().await, Err(RobotError::Stopped)));
}

#[tokio::test]
async fn a_move_that_outlasts_the_read_timeout_survives_through_keepalives() {
    // A blocking Robot_Move (no NEXT) of about 1 s against a 500 ms read
    // timeout: only the S_EXECUTING keep-alives every WDT keep it alive.
    let sim = sim(100.0).await;
    let run = async |wdt: &str| -> (Result<Option<Variant>, CallError>, Duration) {
        let stream = TcpStream::connect(sim.local_addr()).await.unwrap();
        let mut c = Client::new(
            stream,
            "sim".into(),
            Duration::from_millis(500),
            Duration::from_secs(5),
        );
        let ok = |r: Result<Option<Variant>, CallError>| r.map_err(|e| format!("{e:?}")).unwrap();
        ok(c.call(&Request::ServiceStart { option: wdt.into() }).await);
        let h = |v: Option<Variant>| v.and_then(|v| v.as_i64()).unwrap() as i32;
        let ctrl = h(ok(c
            .call(&Request::ControllerConnect {
                name: String::new(),
                provider: "CaoProv.DENSO.VRC".into(),
                machine: "localhost".into(),
                option: String::new(),
            })
            .await));
        let robot = h(ok(c
            .call(&Request::ControllerGetRobot {
                controller: ctrl,
                name: "Arm".into(),
                option: String::new(),
            })
            .await));
        for (cmd, p) in [("TakeArm", Variant::Empty), ("Motor", Variant::I4(1))] {
            ok(c.call(&Request::RobotExecute {
                robot,
                command: cmd.into(),
                param: p,
            })
            .await);
        }
        let here = sim.current_pose();
        let pose = format!(
            "@E P({},{},{},180,0,180,-1)",
            here.x,
            here.y,
            here.z - 100.0
        );
        let t = Instant::now();
        let r = c
            .call(&Request::RobotMove {
                robot,
                comp: 2,
                pose: Variant::bstr(pose),
                option: "Speed=100".into(),
            })
            .await;
        (r, t.elapsed())
    };
    let (r, took) = within(LIMIT, "blocking move with WDT", run(",WDT=100")).await;
    assert_eq!(r.map_err(|e| format!("{e:?}")).unwrap(), None);
    assert!(
        took >= Duration::from_millis(900),
        "the move took only {took:?}"
    );
    // The same move without keep-alives times out: the test can fail.
    let (r, _) = within(LIMIT, "blocking move without WDT", run("")).await;
    assert!(
        matches!(
            r,
            Err(CallError::Link {
                error: RobotError::Timeout { .. },
                ..
            })
        ),
        "{r:?}"
    );
}

#[tokio::test]
async fn client_reconnects_after_the_controller_drops_the_link_and_carries_on() {
    let sim = sim(1000.0).await;
    let r = robot(&sim).await;
    r.take_arm().await.unwrap();
    sim.inject(Fault::DropLink {
        function: Some(fid::ROBOT_EXECUTE),
        after_execute: false,
    });
    let pose = within(LIMIT, "pose after a drop", r.current_pose())
        .await
        .unwrap();
    assert!(close(&pose, &HOME));
    assert_eq!(
        sim.requests_received(fid::SERVICE_START),
        2,
        "one reconnect"
    );
    assert!(sim.arm_taken(), "the arm is taken again on the new session");
    r.set_motor(true).await.unwrap();
    let target = DensoPose { z: 380.0, ..HOME };
    within(LIMIT, "move after reconnect", r.move_to(target, slow()))
        .await
        .unwrap();
    assert!(close(&sim.current_pose(), &target));
}

#[tokio::test]
async fn a_motion_command_lost_with_the_link_is_never_sent_again() {
    let sim = sim(1000.0).await;
    let r = armed(&sim).await;
    sim.inject(Fault::DropLink {
        function: Some(fid::ROBOT_MOVE),
        after_execute: true,
    });
    let err = r
        .start_move(DensoPose { z: 300.0, ..HOME }, slow())
        .await
        .unwrap_err();
    assert!(
        matches!(
            err,
            RobotError::MotionOutcomeUnknown {
                function: "Robot_Move"
            }
        ),
        "{err}"
    );
    // The client carries on, and the move went out exactly once.
    r.current_pose().await.unwrap();
    assert_eq!(sim.requests_received(fid::ROBOT_MOVE), 1);
}

#[tokio::test]
async fn an_error_hresult_surfaces_as_a_typed_error() {
    let sim = sim(1000.0).await;
    let r = robot(&sim).await;
    let code = HResult(0x8320_1483_u32 as i32);
    sim.inject(Fault::Fail {
        function: Some(fid::ROBOT_EXECUTE),
        hresult: code,
    });
    match r.current_pose().await {
        Err(RobotError::Remote {
            function: "Robot_Execute",
            hresult,
        }) => assert_eq!(hresult, code),
        other => panic!("{other:?}"),
    }
    // A refusal by the controller itself: moving without TakeArm.
    match r.start_move(HOME, slow()).await {
        Err(RobotError::Remote {
            hresult: HResult::E_ACCESSDENIED,
            ..
        }) => {}
        other => panic!("{other:?}"),
    }
    // A busy controller is an error too, and the link survives it.
    sim.inject(Fault::Busy { function: None });
    assert!(matches!(
        r.current_pose().await,
        Err(RobotError::Remote {
            hresult: HResult::E_BUSY_PROC,
            ..
        })
    ));
    r.current_pose().await.unwrap();
    assert_eq!(sim.requests_received(fid::SERVICE_START), 1);
}

#[tokio::test]
async fn two_callers_at_once_are_serialised_never_interleaved_on_the_wire() {
    let sim = sim(1000.0).await;
    // With a reply delay, any request pipelined behind another would be
    // answered E_BUSY_PROC and counted.
    sim.set_reply_delay(Duration::from_millis(2));
    let r = robot(&sim).await;
    let before = sim.requests_received(fid::ROBOT_EXECUTE);
    let caller = |r: BcapRobot| async move {
        for _ in 0..20 {
            r.current_pose().await.unwrap();
        }
    };
    let (a, b) = within(LIMIT, "two callers", async {
        tokio::join!(
            tokio::spawn(caller(r.clone())),
            tokio::spawn(caller(r.clone()))
        )
    })
    .await;
    a.unwrap();
    b.unwrap();
    assert_eq!(sim.requests_received(fid::ROBOT_EXECUTE) - before, 40);
    assert_eq!(sim.busy_replies(), 0);
}

#[tokio::test]
async fn the_simulator_answers_a_pipelined_request_busy() {
    // The check above can fail: pipelining on the raw wire is detected.
    let sim = sim(1000.0).await;
    sim.set_reply_delay(Duration::from_millis(200));
    let mut conn = Connection::new(TcpStream::connect(sim.local_addr()).await.unwrap());
    for serial in [1, 2] {
        let p = Request::ServiceStart {
            option: String::new(),
        }
        .to_packet(serial);
        conn.get_mut().write_all(&p.to_bytes()).await.unwrap();
    }
    let first = next_packet(&mut conn, "busy reply").await;
    assert_eq!(
        Response::from_packet(first).unwrap(),
        Response::error(2, HResult::E_BUSY_PROC)
    );
    let second = next_packet(&mut conn, "real reply").await;
    assert_eq!(
        Response::from_packet(second).unwrap(),
        Response::ok(1, None)
    );
    assert_eq!(sim.busy_replies(), 1);
}

#[tokio::test]
async fn the_guard_rejects_an_out_of_box_target_before_any_packet_is_sent() {
    let sim = sim(1000.0).await;
    let guard = MotionGuard::new(
        armed(&sim).await,
        Workspace {
            min: [200.0, -200.0, 250.0],
            max: [500.0, 200.0, 450.0],
        },
        Speed::percent(20.0).unwrap(),
    );
    let sent_before: u64 = [fid::ROBOT_MOVE, fid::ROBOT_EXECUTE, fid::VARIABLE_GET_VALUE]
        .iter()
        .map(|&f| sim.requests_received(f))
        .sum();
    let err = guard
        .start_move(DensoPose { z: 100.0, ..HOME }, slow())
        .await
        .unwrap_err();
    assert!(
        matches!(
            err,
            RobotError::Guard(GuardError::OutsideWorkspace { axis: "Z", .. })
        ),
        "{err}"
    );
    assert!(err.to_string().contains("nothing was sent"), "{err}");
    let err = guard
        .start_move(HOME, Speed::percent(90.0).unwrap())
        .await
        .unwrap_err();
    assert!(
        matches!(err, RobotError::Guard(GuardError::TooFast { .. })),
        "{err}"
    );
    let sent_after: u64 = [fid::ROBOT_MOVE, fid::ROBOT_EXECUTE, fid::VARIABLE_GET_VALUE]
        .iter()
        .map(|&f| sim.requests_received(f))
        .sum();
    assert_eq!(
        sent_after, sent_before,
        "no packet may reach the controller"
    );
    // An in-box move goes through, as a trait object.
    let guarded: std::sync::Arc<dyn Robot> = std::sync::Arc::new(guard);
    let target = DensoPose { z: 300.0, ..HOME };
    within(LIMIT, "guarded move", guarded.move_to(target, slow()))
        .await
        .unwrap();
    assert_eq!(sim.requests_received(fid::ROBOT_MOVE), 1);
    assert!(close(&sim.current_pose(), &target));
}

#[tokio::test]
async fn a_halt_stops_a_move_in_progress_where_the_arm_is() {
    // Issue 6 descends until the tablet reports a touch, then halts at once.
    let sim = sim(100.0).await;
    let r = armed(&sim).await;
    let target = DensoPose { z: 100.0, ..HOME }; // 300 mm at 10 mm/s: 30 s.
    r.start_move(target, slow()).await.unwrap();
    assert!(r.is_moving().await.unwrap());
    let mut watch = sim.pose_watch();
    within(
        LIMIT,
        "the arm to descend 5 mm",
        watch.wait_for(|p| p.z < HOME.z - 5.0),
    )
    .await
    .unwrap();
    let at_halt = sim.current_pose();
    r.halt().await.unwrap();
    within(LIMIT, "idle after halt", r.wait_idle())
        .await
        .unwrap();
    // Where it was when the halt went out, not where the move was going: at
    // 10 mm/s the arm covers 10 mm in a second, however slow the machine is
    // it stops far short of the target 300 mm down. The controller's log,
    // not a clock, says the halt arrived while the move ran.
    let stopped = sim.current_pose();
    assert!(
        stopped.z < at_halt.z + 0.01 && stopped.z > target.z + 250.0,
        "halt at {at_halt:?}, stopped at {stopped:?}"
    );
    assert!(!sim.is_moving());
    assert_eq!(sim.requests_received(fid::ROBOT_HALT), 1);
}

#[tokio::test]
async fn an_undecodable_frame_closes_the_connection() {
    let sim = sim(1000.0).await;
    let mut conn = Connection::new(TcpStream::connect(sim.local_addr()).await.unwrap());
    conn.get_mut()
        .write_all(b"\x01\x05\x00\x00\x00garbage")
        .await
        .unwrap();
    let r = within(LIMIT, "close", conn.read_packet()).await;
    assert!(matches!(r, Ok(None)), "{r:?}");
    // A well-framed packet with wrong arguments gets an error reply instead.
    let mut conn = Connection::new(TcpStream::connect(sim.local_addr()).await.unwrap());
    let bad = Packet {
        serial: 9,
        reserved: 0,
        code: fid::ROBOT_RELEASE,
        args: vec![],
    };
    conn.get_mut().write_all(&bad.to_bytes()).await.unwrap();
    let reply = next_packet(&mut conn, "error reply").await;
    assert_eq!(
        Response::from_packet(reply).unwrap(),
        Response::error(9, HResult::E_INVALIDARG)
    );
}

#[tokio::test]
async fn connecting_to_nothing_fails_with_a_clear_error_in_bounded_time() {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    drop(listener);
    let mut c = BcapConfig::new(addr.to_string());
    c.reconnect_deadline = Duration::from_millis(300);
    let err = within(LIMIT, "failed connect", BcapRobot::connect(c))
        .await
        .unwrap_err();
    let text = err.to_string();
    assert!(
        matches!(err, RobotError::Link { .. }) && text.contains(&addr.to_string()),
        "{text}"
    );
}

#[test]
fn sim_robot_command_rejects_a_bad_speed_with_exit_status_2() {
    use clap::Parser;
    let cli = tabletcal::cli::Cli::try_parse_from([
        "tabletcal",
        "sim-robot",
        "--listen",
        "127.0.0.1:0",
        "--sim-speed",
        "0",
    ])
    .unwrap();
    let code = tabletcal::cli::run(cli, &mut Vec::new());
    assert_eq!(
        code,
        std::process::ExitCode::from(tabletcal::cli::EXIT_BAD_INPUT)
    );
    let help = tabletcal::cli::Cli::try_parse_from(["tabletcal", "sim-robot", "--help"])
        .unwrap_err()
        .to_string();
    assert!(help.contains("--listen") && help.contains("5007"), "{help}");
}

#[tokio::test]
async fn a_halt_jumps_the_queue_of_waiting_requests() {
    let sim = sim(100.0).await;
    let r = armed(&sim).await;
    r.start_move(DensoPose { z: 100.0, ..HOME }, slow())
        .await
        .unwrap();
    // Ten queries queued behind one another, 200 ms each.
    sim.set_reply_delay(Duration::from_millis(200));
    let before = sim.requests_received(fid::ROBOT_EXECUTE);
    let queued: Vec<_> = (0..10)
        .map(|_| {
            let r = r.clone();
            tokio::spawn(async move { r.current_pose().await })
        })
        .collect();
    within(LIMIT, "the first query in flight", async {
        while sim.requests_received(fid::ROBOT_EXECUTE) == before {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    })
    .await;
    r.halt().await.unwrap();
    assert!(!sim.is_moving());
    // The halt goes out on a connection of its own (the halt session): behind
    // the queue it would reach the controller after all ten queries; ahead of
    // it, while some are still waiting (each reply takes 200 ms: 2 s for the
    // queue, against the few round trips of opening the halt session). The
    // controller's log, not a clock, says which.
    let log = sim.events();
    let halt_at = log
        .iter()
        .position(|e| e.function == fid::ROBOT_HALT && e.kind == SimEventKind::Received)
        .expect("the halt reached the controller");
    let queries_before_halt = log[..halt_at]
        .iter()
        .filter(|e| e.function == fid::ROBOT_EXECUTE && e.kind == SimEventKind::Received)
        .count() as u64
        - before;
    assert!(
        queries_before_halt < 10,
        "all {queries_before_halt} queued queries reached the controller before the halt"
    );
    for q in queued {
        q.await.unwrap().unwrap();
    }
}

/// Starts a pose query and returns once the simulator has received it (its
/// reply held back by the simulator's reply delay).
async fn query_in_flight(
    sim: &SimRobot,
    r: &BcapRobot,
) -> tokio::task::JoinHandle<Result<DensoPose, RobotError>> {
    let before = sim.requests_received(fid::ROBOT_EXECUTE);
    let query = tokio::spawn({
        let r = r.clone();
        async move { r.current_pose().await }
    });
    within(LIMIT, "the query in flight", async {
        while sim.requests_received(fid::ROBOT_EXECUTE) == before {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    })
    .await;
    query
}

#[tokio::test]
async fn a_move_while_another_request_is_pending_fails_fast_as_busy() {
    // House style B3: UI-driven motion must not queue behind other requests.
    let sim = sim(100.0).await;
    let r = armed(&sim).await;
    sim.set_reply_delay(Duration::from_millis(300));
    let query = query_in_flight(&sim, &r).await;
    let err = r
        .start_move(DensoPose { z: 300.0, ..HOME }, slow())
        .await
        .unwrap_err();
    // Refused because the query's reply was still outstanding (`ahead: 1`
    // is the link's own count of it), not after waiting for it.
    assert!(matches!(err, RobotError::Busy { ahead: 1, .. }), "{err:?}");
    assert!(err.to_string().starts_with("robot busy"), "{err}");
    within(LIMIT, "the query", query).await.unwrap().unwrap();
    assert_eq!(sim.requests_received(fid::ROBOT_MOVE), 0);
    assert!(!sim.is_moving());
    // Once the query has been answered, a move is accepted again.
    sim.set_reply_delay(Duration::ZERO);
    within(
        LIMIT,
        "the move",
        r.start_move(DensoPose { z: 398.0, ..HOME }, slow()),
    )
    .await
    .unwrap();
    assert_eq!(sim.requests_received(fid::ROBOT_MOVE), 1);
    within(LIMIT, "idle", r.wait_idle()).await.unwrap();
}

#[tokio::test]
async fn a_move_behind_a_quick_query_waits_for_it() {
    // A live-pose poll (the console's) in flight must not make a move fail:
    // the move waits its short grace for the reply, then goes out.
    let sim = sim(100.0).await;
    let r = armed(&sim).await;
    sim.set_reply_delay(Duration::from_millis(20));
    let from = sim.events().len();
    let query = query_in_flight(&sim, &r).await;
    within(
        LIMIT,
        "the move",
        r.start_move(DensoPose { z: 398.0, ..HOME }, slow()),
    )
    .await
    .unwrap();
    within(LIMIT, "the query", query).await.unwrap().unwrap();
    // The controller's log: the query answered, then the move arrived.
    let log = &sim.events()[from..];
    let at = |function: i32, kind: SimEventKind| {
        log.iter()
            .position(|e| e.function == function && e.kind == kind)
            .unwrap_or_else(|| panic!("no {kind:?} of function {function} in {log:?}"))
    };
    assert!(
        at(fid::ROBOT_EXECUTE, SimEventKind::Replied) < at(fid::ROBOT_MOVE, SimEventKind::Received),
        "the move went out before the query's reply: {log:?}"
    );
    assert_eq!(sim.requests_received(fid::ROBOT_MOVE), 1);
    sim.set_reply_delay(Duration::ZERO);
    within(LIMIT, "idle", r.wait_idle()).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_move_right_after_a_reply_is_never_busy() {
    // A caller that has its reply no longer counts as pending, even when the
    // connection task runs on another thread.
    let sim = sim(1000.0).await;
    let r = armed(&sim).await;
    for i in 0..100 {
        within(LIMIT, "a query", r.current_pose()).await.unwrap();
        within(LIMIT, "a move", r.start_move(HOME, slow()))
            .await
            .unwrap_or_else(|e| panic!("move {i}: {e}"));
    }
    assert_eq!(sim.requests_received(fid::ROBOT_MOVE), 100);
}

#[tokio::test]
async fn a_simulated_cell_releases_its_b_cap_session_before_its_controller_stops() {
    use tabletcal::sim::cell::Cell;
    use tabletcal::sim::world::{SimWorld, WorldConfig};

    let world = within(
        LIMIT,
        "the simulated cell",
        SimWorld::start(WorldConfig::new(Cell::paper()), CancellationToken::new()),
    )
    .await
    .unwrap();
    let robot = world.robot();
    within(LIMIT, "taking the arm", robot.take_arm())
        .await
        .unwrap();
    within(LIMIT, "the orderly shutdown", world.shutdown()).await;
    let log = world.controller().events();
    let replied = |function: i32| {
        log.iter()
            .position(|e| e.function == function && e.kind == SimEventKind::Replied)
            .unwrap_or_else(|| panic!("no reply to function {function}: {log:?}"))
    };
    // GiveArm (a Robot_Execute after the TakeArm), then every release, in
    // order, each answered: no step met a closed link.
    let give_arm = log
        .iter()
        .rposition(|e| e.function == fid::ROBOT_EXECUTE && e.kind == SimEventKind::Replied)
        .unwrap();
    let order = [
        give_arm,
        replied(fid::VARIABLE_RELEASE),
        replied(fid::ROBOT_RELEASE),
        replied(fid::CONTROLLER_DISCONNECT),
        replied(fid::SERVICE_STOP),
    ];
    assert!(order.is_sorted(), "{order:?} in {log:?}");
}

/// README: the simulated controller follows the daemon's connection rules:
/// at most 16 connections from one address and 20 in all, a connection
/// beyond a cap taking the place of the longest-idle one at once (never
/// waiting), and a connection that sends no complete packet closed after
/// the idle timeout (60 s by default, shortened here).
#[tokio::test]
async fn the_simulated_controller_makes_room_by_closing_the_longest_idle_connection() {
    use crate::security::{connect_from, until_closed};
    use tabletcal::sim::controller::{IDLE_TIMEOUT, MAX_CONNECTIONS, MAX_PER_PEER};

    assert_eq!((MAX_CONNECTIONS, MAX_PER_PEER), (20, 16));
    assert_eq!(IDLE_TIMEOUT, Duration::from_secs(60));
    let sim = sim(2000.0).await;
    let addr = sim.local_addr();
    // The per-peer cap of silent sockets from 127.0.0.2, then one more: the
    // oldest of them is closed to make room.
    let mut two = Vec::new();
    for _ in 0..MAX_PER_PEER {
        two.push(connect_from(2, addr).await);
    }
    let _newest = connect_from(2, addr).await;
    within(
        LIMIT,
        "peer 2's oldest socket closed",
        until_closed(&mut two[0]),
    )
    .await;
    // The rest of the total cap from 127.0.0.3; then a real client from
    // 127.0.0.1 is served, and the longest-idle socket of all goes.
    let mut three = Vec::new();
    for _ in 0..MAX_CONNECTIONS - MAX_PER_PEER {
        three.push(connect_from(3, addr).await);
    }
    let r = robot(&sim).await;
    within(LIMIT, "the pose", r.current_pose())
        .await
        .expect("the client is served with every cap full");
    within(
        LIMIT,
        "the longest-idle socket closed",
        until_closed(&mut two[1]),
    )
    .await;
    // A silent connection is closed once the idle timeout passes.
    sim.set_idle_timeout(Duration::from_millis(200));
    let mut silent = connect_from(4, addr).await;
    within(LIMIT, "a silent socket closed", until_closed(&mut silent)).await;
    drop((two, three));
}
