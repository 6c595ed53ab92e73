//! Issue 20 through the real sockets: connection hygiene (idle and slow
//! sockets cannot lock anyone out, STOP included), the same-origin rules
//! (cross-site requests, DNS rebinding, foreign WebSocket upgrades), and
//! hostile request headers. Every loop is bounded and every wait has a
//! deadline; the peers are loopback addresses (127.0.0.x).

use std::net::{IpAddr, SocketAddr};
use std::time::Duration;

use harness::daemon::TestDaemon;
use harness::within;
use protocol::bcap::message::fid;
use tabletcal::daemon::Config;
use tabletcal::http::Limits;
use tabletcal::robot::{Robot, Speed};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};

use crate::console::Rig;

const LIMIT: Duration = Duration::from_secs(20);

/// A TCP connection to `to` from loopback address 127.0.0.`peer`.
pub(crate) async fn connect_from(peer: u8, to: SocketAddr) -> TcpStream {
    let socket = TcpSocket::new_v4().unwrap();
    socket
        .bind(SocketAddr::new(IpAddr::from([127, 0, 0, peer]), 0))
        .unwrap();
    within(LIMIT, "a TCP connect", socket.connect(to))
        .await
        .unwrap()
}

/// Sends `head` (request line and headers, without the blank line), `body`,
/// on a fresh connection from 127.0.0.`peer`; the status and the body.
async fn raw(peer: u8, to: SocketAddr, head: &str, body: &str) -> (u16, String) {
    let mut s = connect_from(peer, to).await;
    let req = format!(
        "{head}\r\nConnection: close\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut out = Vec::new();
    within(LIMIT, "the answer", s.read_to_end(&mut out))
        .await
        .unwrap();
    let text = String::from_utf8_lossy(&out).into_owned();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("not an HTTP answer: {text:?}"));
    let body = text.split_once("\r\n\r\n").map(|(_, b)| b).unwrap_or("");
    (status, body.to_owned())
}

/// A slow move the arm is still making when the test looks.
async fn start_slow_move(rig: &Rig) {
    let mut target = rig.sim.current_pose();
    target.z += 30.0;
    rig.robot
        .start_move(target, Speed::percent(0.1).unwrap())
        .await
        .unwrap();
    assert!(rig.sim.is_moving());
}

#[tokio::test]
async fn idle_sockets_filling_every_cap_cannot_lock_out_stop() {
    let rig = Rig::start(None).await;
    let limits = Limits::default();
    start_slow_move(&rig).await;
    // The cap's worth of sockets that never send a byte: the whole
    // per-peer cap from the peer that will press STOP, the rest of the
    // total from three others.
    let mut idle = Vec::new();
    let per_peer = limits.max_connections_per_peer;
    for i in 0..limits.max_connections {
        let peer = 1 + u8::try_from(i / per_peer).unwrap();
        idle.push(connect_from(peer, rig.addr).await);
    }
    let (status, body) = raw(
        1,
        rig.addr,
        &format!("POST /api/stop HTTP/1.1\r\nHost: {}", rig.addr),
        "",
    )
    .await;
    assert_eq!(status, 200, "{body}");
    assert!(!rig.sim.is_moving(), "the arm still moves after STOP");
    // Another peer is served too, with every cap still full.
    let (status, _) = raw(
        9,
        rig.addr,
        &format!("GET /api/console/status HTTP/1.1\r\nHost: {}", rig.addr),
        "",
    )
    .await;
    assert_eq!(status, 200);
    drop(idle);
}

/// Reads until the daemon closes the connection (EOF or reset).
pub(crate) async fn until_closed(s: &mut TcpStream) {
    let mut buf = [0u8; 512];
    loop {
        match s.read(&mut buf).await {
            Ok(0) | Err(_) => return,
            Ok(_) => {}
        }
    }
}

#[tokio::test]
async fn silent_and_slow_header_connections_are_closed() {
    let config = Config {
        limits: Limits {
            header_timeout: Duration::from_millis(500),
            ..Limits::default()
        },
        ..Config::default()
    };
    let d = TestDaemon::start(config).await.unwrap();
    let mut silent = connect_from(1, d.addr).await;
    within(
        LIMIT,
        "the silent socket to be closed",
        until_closed(&mut silent),
    )
    .await;
    // A header sent a byte at a time, never finished.
    let mut slow = connect_from(1, d.addr).await;
    slow.write_all(b"GET / HTTP/1.1\r\n").await.unwrap();
    let drip = async {
        for _ in 0..400 {
            if slow.write_all(b"X").await.is_err() {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        panic!("a header dripped for 20 s was still being read");
    };
    within(LIMIT, "the slow header to be cut off", drip).await;
    // An idle keep-alive connection after a request is closed too.
    let mut kept = connect_from(1, d.addr).await;
    kept.write_all(format!("GET /api/status HTTP/1.1\r\nHost: {}\r\n\r\n", d.addr).as_bytes())
        .await
        .unwrap();
    within(
        LIMIT,
        "the idle keep-alive to be closed",
        until_closed(&mut kept),
    )
    .await;
}

#[tokio::test]
async fn cross_site_requests_cannot_move_the_arm() {
    let rig = Rig::start(None).await;
    let (s, info) = rig
        .post("/api/sessions", serde_json::json!({"label": "x"}))
        .await;
    assert_eq!(s, 201, "{info}");
    let id = info["id"].as_str().unwrap().to_owned();
    let host = rig.addr.to_string();
    let jog = format!("POST /api/sessions/{id}/jog HTTP/1.1\r\nHost: {host}");
    let moves = || rig.sim.requests_received(fid::ROBOT_MOVE);
    let before = moves();
    // The issue's reproduction: a page elsewhere posts a "simple" request.
    let (s, body) = raw(
        1,
        rig.addr,
        &format!("{jog}\r\nContent-Type: text/plain\r\nOrigin: http://evil.example"),
        r#"{"landmark_id":4}"#,
    )
    .await;
    assert_eq!(s, 403, "{body}");
    assert!(body.contains("Origin"), "{body}");
    // Without its Origin (stripped by a proxy or an old browser): a form's
    // content type is still refused.
    for ctype in ["text/plain", "application/x-www-form-urlencoded"] {
        let (s, body) = raw(
            1,
            rig.addr,
            &format!("{jog}\r\nContent-Type: {ctype}"),
            r#"{"landmark_id":4}"#,
        )
        .await;
        assert_eq!(s, 415, "{ctype}: {body}");
    }
    // DNS rebinding: the right address under another name.
    let (s, body) = raw(
        1,
        rig.addr,
        &format!(
            "POST /api/sessions/{id}/jog HTTP/1.1\r\nHost: evil.example:{}\r\nContent-Type: application/json",
            rig.addr.port()
        ),
        r#"{"landmark_id":4}"#,
    )
    .await;
    assert_eq!(s, 421, "{body}");
    assert_eq!(moves(), before, "a refused request moved the arm");
    // The console's own requests still work.
    let (s, body) = raw(
        1,
        rig.addr,
        &format!("{jog}\r\nContent-Type: application/json\r\nOrigin: http://{host}"),
        r#"{"landmark_id":4}"#,
    )
    .await;
    assert_eq!(s, 200, "{body}");
    assert!(moves() > before);
}

#[tokio::test]
async fn websocket_upgrades_from_another_origin_are_refused() {
    let rig = Rig::start(None).await;
    let host = rig.addr.to_string();
    for path in ["/ws/console", "/ws/tablet"] {
        let upgrade = |origin: &str| {
            format!(
                "GET {path} HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
                 Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nOrigin: {origin}\r\n\r\n"
            )
        };
        for (origin, want) in [
            ("http://evil.example", "403"),
            (&*format!("http://{host}"), "101"),
        ] {
            let mut s = connect_from(1, rig.addr).await;
            s.write_all(upgrade(origin).as_bytes()).await.unwrap();
            let mut buf = [0u8; 12];
            within(LIMIT, "the upgrade's answer", s.read_exact(&mut buf))
                .await
                .unwrap();
            let line = String::from_utf8_lossy(&buf);
            assert!(line.ends_with(want), "{path} from {origin}: {line}");
        }
    }
}

#[tokio::test]
async fn a_huge_host_header_is_refused_in_words() {
    let rig = Rig::start(None).await;
    let host = "h".repeat(5000);
    let (s, body) = raw(
        1,
        rig.addr,
        &format!("GET /api/console/tablet-qr.svg HTTP/1.1\r\nHost: {host}"),
        "",
    )
    .await;
    assert_eq!(s, 421, "{body}");
    assert!(body.contains("does not name this daemon"), "{body}");
    let (s, _) = raw(
        1,
        rig.addr,
        &format!(
            "GET /api/console/tablet-qr.svg HTTP/1.1\r\nHost: {}",
            rig.addr
        ),
        "",
    )
    .await;
    assert_eq!(s, 200);
}

// ---- Hostile datasets -------------------------------------------------------

/// `fixtures/sato2023.json` with the number at `path` (a JSON pointer) set to `v`.
fn edited(pointer: &str, v: f64) -> String {
    let text = std::fs::read_to_string(harness::fixture("sato2023.json")).unwrap();
    let mut doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    *doc.pointer_mut(pointer)
        .unwrap_or_else(|| panic!("{pointer}")) = v.into();
    serde_json::to_string_pretty(&doc).unwrap()
}

/// The JSON path the validator names for a JSON pointer.
fn json_path(pointer: &str) -> String {
    let mut out = String::new();
    for part in pointer.trim_start_matches('/').split('/') {
        match part.parse::<usize>() {
            Ok(i) => out.push_str(&format!("[{i}]")),
            Err(_) if out.is_empty() => out.push_str(part),
            Err(_) => out.push_str(&format!(".{part}")),
        }
    }
    out
}

#[test]
fn huge_and_tiny_finite_numbers_are_refused_naming_the_field() {
    use std::process::ExitCode;
    use tabletcal::cli::EXIT_BAD_INPUT;
    use tabletcal::dataset::Dataset;
    let mut pointers: Vec<String> = [
        "/screen/ppi",
        "/screen/device_pixel_ratio",
        "/intrinsics/fx",
        "/intrinsics/fy",
        "/intrinsics/cx",
        "/intrinsics/cy",
        "/capture_pose/x",
        "/capture_pose/rz",
        "/bounds/htm/xc/0",
        "/bounds/htm/xc/1",
        "/bounds/stage2/Sx1/1",
        "/bounds/dh/a1t/1",
    ]
    .map(str::to_owned)
    .to_vec();
    for field in [
        "page/x",
        "page/y",
        "image/u",
        "image/v",
        "depth_mm",
        "touch/hand/x",
        "touch/hand/y",
        "touch/hand/z",
        "touch/hand/rx",
        "touch/hand/ry",
        "touch/hand/rz",
        "touch/delta/dx",
        "touch/delta/dy",
    ] {
        pointers.push(format!("/landmarks/2/{field}"));
    }
    let dir = crate::console::temp_dir("hostile-datasets");
    let mut cases = 0;
    let mut slowest = Duration::ZERO;
    for pointer in &pointers {
        for v in [1e308, -1e308, 1e-320, 1e-300] {
            let text = edited(pointer, v);
            let err = match Dataset::from_json(&text) {
                Err(e) => e,
                // A tiny value can be plausible (an offset of 1e-300 px is 0).
                Ok(_) if v.abs() < 1.0 => continue,
                Ok(_) => panic!("{pointer} = {v} was accepted"),
            };
            let want = json_path(pointer);
            assert!(
                err.path().len() > 1 && want.starts_with(err.path()),
                "{pointer} = {v}: the error names {:?}: {err}",
                err.path()
            );
            let file = dir.join(format!("case-{cases}.json"));
            std::fs::write(&file, &text).unwrap();
            for command in ["calibrate", "quality"] {
                let started = std::time::Instant::now();
                let (code, _) = harness::cli(&[command, file.to_str().unwrap()]);
                slowest = slowest.max(started.elapsed());
                assert_eq!(
                    code,
                    ExitCode::from(EXIT_BAD_INPUT),
                    "{command} {pointer} = {v}"
                );
            }
            cases += 1;
        }
    }
    assert!(cases >= 62, "only {cases} hostile datasets");
    println!("{cases} hostile datasets refused by calibrate and quality; slowest {slowest:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn malformed_documents_are_refused_in_words() {
    use tabletcal::dataset::Dataset;
    let text = std::fs::read_to_string(harness::fixture("sato2023.json")).unwrap();
    let msg = |t: &str| Dataset::from_json(t).unwrap_err().to_string();
    let trailing = msg(&format!("{text}\nnot json"));
    assert!(
        trailing.contains("text after the JSON document"),
        "{trailing}"
    );
    let two = msg(&format!("{text}{text}"));
    assert!(two.contains("text after the JSON document"), "{two}");
    let mut doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    doc["bounds"] = serde_json::json!([]);
    let e = Dataset::from_json(&doc.to_string()).unwrap_err();
    assert_eq!(e.path(), "bounds", "{e}");
    // Another version's shape: the version is what is wrong, said generically.
    let mut v2 = doc.clone();
    v2["version"] = 99.into();
    v2["captures"] = serde_json::json!([]);
    let e = Dataset::from_json(&v2.to_string()).unwrap_err();
    assert_eq!(e.path(), "version", "{e}");
    assert!(
        e.to_string()
            .contains("version 99 is not supported by this build"),
        "{e}"
    );
}

/// Data that pass validation but allow no data-derived bounds say why and
/// which fields to look at, in the fit's error as in `calibrate`'s.
#[test]
fn degenerate_data_name_the_fields_to_look_at() {
    use std::ops::ControlFlow;
    use tabletcal::calibration::bounds::{Degenerate, data_bounds};
    use tabletcal::calibration::{FitSettings, Model, ModelKind, calibrate};
    use tabletcal::dataset::Dataset;
    // A capture pose turned 90° about x: the hand's x–y plane is edge-on.
    let ds = Dataset::from_json(&edited("/capture_pose/rx", 90.0)).unwrap();
    let problem = ds.problem();
    assert_eq!(
        data_bounds(&problem, ModelKind::Htm),
        Err(Degenerate::CapturePose)
    );
    let err = calibrate(
        &problem,
        &ds.intrinsics,
        &FitSettings::fast(Model::HTM, 1),
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("`capture_pose` rx, ry, rz"), "{err}");
    // The paper's dataset itself is not degenerate.
    let paper = Dataset::from_json(&edited("/capture_pose/rx", 180.0)).unwrap();
    assert!(data_bounds(&paper.problem(), ModelKind::Htm).is_ok());
    // Three landmarks: too few, said with the count.
    let text = std::fs::read_to_string(harness::fixture("sato2023.json")).unwrap();
    let mut doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    doc["landmarks"].as_array_mut().unwrap().truncate(3);
    if let Ok(three) = Dataset::from_json(&doc.to_string()) {
        let e = data_bounds(&three.problem(), ModelKind::Htm).unwrap_err();
        assert_eq!(e, Degenerate::TooFewLandmarks(3));
        assert!(e.to_string().contains("3 landmarks"), "{e}");
    }
}

#[test]
fn a_fifo_or_a_device_is_refused_without_blocking() {
    use tabletcal::dataset;
    let dir = crate::console::temp_dir("fifo");
    let fifo = dir.join("dataset.json");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if made.is_ok_and(|s| s.success()) {
        // No writer: opening it would block for ever.
        let e = dataset::load(&fifo).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
    }
    let e = dataset::load(std::path::Path::new("/dev/zero")).unwrap_err();
    assert!(e.to_string().contains("not a regular file"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

// ---- The halt path ------------------------------------------------------------

use tabletcal::sim::controller::{Fault, SimEvent, SimEventKind, SimRobot};

/// When the controller's log shows `function` arriving (after `from`).
fn received(events: &[SimEvent], function: i32, from: usize) -> Option<&SimEvent> {
    events[from..]
        .iter()
        .find(|e| e.function == function && e.kind == SimEventKind::Received)
}

/// Waits (bounded) until the controller has received `function` after log
/// entry `from`.
async fn until_received(sim: &SimRobot, function: i32, from: usize) -> SimEvent {
    within(LIMIT, "the request at the controller", async {
        loop {
            if let Some(e) = received(&sim.events(), function, from) {
                return *e;
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    })
    .await
}

/// A halt while a CurPos is held up by the controller (keep-alives, or
/// stale-serial replies): the halt must reach the controller and stop the arm
/// while that call is still in flight.
async fn halt_under_a_stalled_call(stale: bool) {
    let sim = crate::bcap::sim(100.0).await;
    let r = crate::bcap::armed(&sim).await;
    let mut target = crate::bcap::HOME;
    target.z -= 300.0; // 300 mm at 1 mm/s.
    r.start_move(target, Speed::percent(1.0).unwrap())
        .await
        .unwrap();
    let from = sim.events().len();
    sim.inject(Fault::Stall {
        function: Some(fid::ROBOT_EXECUTE),
        delay: Duration::from_secs(8),
        stale,
    });
    let stalled = tokio::spawn({
        let r = r.clone();
        async move { r.current_pose().await }
    });
    let curpos = until_received(&sim, fid::ROBOT_EXECUTE, from).await;
    let asked = std::time::Instant::now();
    within(LIMIT, "the halt", r.halt()).await.unwrap();
    assert!(!sim.is_moving(), "the arm still moves");
    let events = sim.events();
    let halt = received(&events, fid::ROBOT_HALT, from).expect("the halt reached the controller");
    let curpos_replied = events[from..].iter().find(|e| {
        e.conn == curpos.conn && e.function == fid::ROBOT_EXECUTE && e.kind == SimEventKind::Replied
    });
    assert!(
        curpos_replied.is_none_or(|c| c.at > halt.at),
        "the halt waited for the stalled call: {events:?}"
    );
    assert_ne!(halt.conn, curpos.conn, "the halt went on its own session");
    println!(
        "halt under a stalled CurPos ({}): at the controller {:?} after it was asked",
        if stale {
            "stale replies"
        } else {
            "keep-alives"
        },
        halt.at.saturating_duration_since(asked)
    );
    // The stalled call still completes.
    within(LIMIT, "the stalled call", stalled)
        .await
        .unwrap()
        .unwrap();
}

#[tokio::test]
async fn a_halt_does_not_wait_for_a_call_kept_alive_by_the_controller() {
    halt_under_a_stalled_call(false).await;
}

#[tokio::test]
async fn a_halt_does_not_wait_for_a_call_answered_with_stale_serials() {
    halt_under_a_stalled_call(true).await;
}

#[tokio::test]
async fn a_link_lost_mid_move_is_halted_before_the_arm_is_taken_again() {
    let sim = crate::bcap::sim(100.0).await;
    let r = crate::bcap::armed(&sim).await;
    let mut target = crate::bcap::HOME;
    target.z -= 300.0;
    r.start_move(target, Speed::percent(1.0).unwrap())
        .await
        .unwrap();
    let from = sim.events().len();
    sim.inject(Fault::DropLink {
        function: Some(fid::VARIABLE_GET_VALUE),
        after_execute: false,
    });
    // The move's wait loses the link and reconnects (its query is re-sent).
    let _ = within(LIMIT, "wait_idle", r.wait_idle()).await;
    within(LIMIT, "a pose after the drop", r.current_pose())
        .await
        .unwrap();
    let events = sim.events();
    // The new main session is the one that takes the arm again.
    let conn = received(&events, fid::ROBOT_EXECUTE, from)
        .expect("TakeArm on a new session")
        .conn;
    let on_new: Vec<i32> = events[from..]
        .iter()
        .filter(|e| e.conn == conn && e.kind == SimEventKind::Received)
        .map(|e| e.function)
        .collect();
    let halt = on_new.iter().position(|&f| f == fid::ROBOT_HALT);
    let take = on_new
        .iter()
        .position(|&f| f == fid::ROBOT_EXECUTE)
        .expect("TakeArm on the new session");
    assert!(
        halt.is_some_and(|h| h < take),
        "no halt before TakeArm on the new session: {on_new:?}"
    );
    assert!(!sim.is_moving());
}

#[tokio::test]
async fn robot_connected_follows_the_last_round_trip() {
    let shutdown = tokio_util::sync::CancellationToken::new();
    let sim = SimRobot::bind(
        "127.0.0.1:0",
        tabletcal::sim::controller::SimConfig::default(),
        shutdown.clone(),
    )
    .await
    .unwrap();
    let mut c = crate::bcap::config(&sim);
    c.heartbeat = Duration::from_millis(100);
    let r = within(LIMIT, "connect", tabletcal::robot::BcapRobot::connect(c))
        .await
        .unwrap();
    assert!(r.is_connected());
    // The controller goes away: no round trip works, and it says so.
    sim.shutdown().await;
    within(LIMIT, "robot_connected to turn false", async {
        while r.is_connected() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
}

#[tokio::test]
async fn a_controller_that_stalls_at_start_holds_nothing_up() {
    let sim = crate::bcap::sim(100.0).await;
    // Every reply held back 30 s, kept alive: a session never opens.
    sim.set_reply_delay(Duration::from_secs(30));
    let c = crate::bcap::config(&sim);
    let started = std::time::Instant::now();
    let r = tabletcal::robot::BcapRobot::start(c);
    assert!(started.elapsed() < Duration::from_secs(5));
    assert!(!r.is_connected());
    // A move is refused at once rather than sent when the stall ends.
    let err = within(
        LIMIT,
        "a move while connecting",
        r.start_move(crate::bcap::HOME, Speed::percent(1.0).unwrap()),
    )
    .await
    .unwrap_err();
    // Refused busy, or failed for want of a session: never sent late.
    assert!(
        matches!(
            err,
            tabletcal::robot::RobotError::Busy { .. } | tabletcal::robot::RobotError::Link { .. }
        ),
        "{err}"
    );
    assert_eq!(sim.requests_received(fid::ROBOT_MOVE), 0, "a move went out");
}
