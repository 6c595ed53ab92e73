//! The operator console over real sockets: the simulated cell of
//! `sim::world` (the DENSO controller on b-CAP at 127.0.0.1:0 driven through
//! `BcapRobot`, the camera rendering from the arm's real pose, the tablet
//! whose pen contacts come from the arm's pose, the simulated operator), the
//! daemon's REST API and the console WebSocket. The cell is noise-free here
//! (`NoiseConfig::none`): these tests are about the console's behaviour; the
//! workflow tests measure the calibration under noise.
//!
//! Also the helpers `sessions` uses (a simulated controller, a console client).

use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use harness::within;
use protocol::bcap::message::fid;
use serde_json::{Value, json};
use tabletcal::daemon::{Config, Daemon};
use tabletcal::devices::default_phi_deg;
use tabletcal::geometry::DensoPose;
use tabletcal::robot::{BcapConfig, BcapRobot, Robot, Speed, Workspace};
use tabletcal::sim::cell::Cell;
use tabletcal::sim::controller::{SimConfig, SimRobot};
use tabletcal::sim::noise::NoiseConfig;
use tabletcal::sim::world::{SimWorld, WorldConfig};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};
use tokio_util::sync::CancellationToken;

pub(crate) const LIMIT: Duration = Duration::from_secs(20);
/// The simulated arm's speed at 100 %: fast, so the tests are.
pub(crate) const SIM_MAX_MM_S: f64 = 2000.0;
/// Longest wait for an answer that includes a fit (and its held-out refits).
const FIT_LIMIT: Duration = Duration::from_secs(300);

/// A fresh, empty folder under the system temp dir.
pub(crate) fn temp_dir(name: &str) -> PathBuf {
    static N: AtomicU32 = AtomicU32::new(0);
    let d = std::env::temp_dir().join(format!(
        "tabletcal-it-{name}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The simulated controller at the cell's capture pose and a b-CAP client to
/// it (for tests that run the daemon as a child process).
pub(crate) async fn sim_robot(cell: &Cell) -> (SimRobot, BcapRobot) {
    let sim = SimRobot::bind(
        "127.0.0.1:0",
        SimConfig {
            initial_pose: cell.capture_pose,
            max_speed_mm_s: SIM_MAX_MM_S,
            fig: 5.0,
        },
        CancellationToken::new(),
    )
    .await
    .unwrap();
    let mut c = BcapConfig::new(sim.local_addr().to_string());
    c.poll_interval = Duration::from_millis(2);
    let robot = within(LIMIT, "b-CAP connect", BcapRobot::connect(c))
        .await
        .unwrap();
    robot.take_arm().await.unwrap();
    robot.set_motor(true).await.unwrap();
    (sim, robot)
}

/// The box above the tablet: every page point ± 40 mm, 0–40 mm above it.
pub(crate) fn tablet_box(cell: &Cell) -> Workspace {
    let mut min = [f64::INFINITY; 3];
    let mut max = [f64::NEG_INFINITY; 3];
    for l in &cell.layout.landmarks {
        for h in [0.0, 40.0] {
            let p = cell.hand_pose_touching(l.x, l.y, 90.0, h);
            let q = cell.hand_pose_touching(l.x, l.y, -90.0, h);
            for pose in [p, q] {
                for (i, v) in [pose.x, pose.y, pose.z].into_iter().enumerate() {
                    min[i] = min[i].min(v);
                    max[i] = max[i].max(v);
                }
            }
        }
    }
    Workspace {
        min: min.map(|v| v - 40.0),
        max: max.map(|v| v + 40.0),
    }
}

/// A running daemon over the simulated cell: the one set-up every test here
/// shares.
pub(crate) struct Rig {
    pub cell: Cell,
    pub world: SimWorld,
    pub sim: SimRobot,
    pub robot: BcapRobot,
    pub addr: std::net::SocketAddr,
    pub shutdown: CancellationToken,
    pub http: reqwest::Client,
    pub data_dir: PathBuf,
}

impl Rig {
    /// The paper's cell, noise-free, with the motion guard's box `workspace`
    /// (default: [`tablet_box`]).
    pub(crate) async fn start(workspace: Option<Workspace>) -> Rig {
        let cell = Cell::paper();
        let shutdown = CancellationToken::new();
        let world = within(
            LIMIT,
            "the simulated cell",
            SimWorld::start(
                WorldConfig {
                    noise: NoiseConfig::none(),
                    max_speed_mm_s: SIM_MAX_MM_S,
                    ..WorldConfig::new(cell.clone())
                },
                shutdown.child_token(),
            ),
        )
        .await
        .unwrap();
        let mut devices = world.devices(Speed::percent(50.0).unwrap());
        devices.workspace = workspace.unwrap_or_else(|| tablet_box(&cell));
        let data_dir = temp_dir("console");
        let config = Config {
            data_dir: Some(data_dir.clone()),
            ..Config::default()
        };
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let daemon = Daemon::with_devices(config, devices, shutdown.clone()).unwrap();
        tokio::spawn(daemon.serve(listener));
        within(
            LIMIT,
            "the tablet connects",
            world.attach_tablet(&format!("ws://{addr}/ws/tablet")),
        )
        .await
        .unwrap();
        Rig {
            cell,
            sim: world.controller().clone(),
            robot: world.robot(),
            world,
            addr,
            shutdown,
            http: reqwest::Client::new(),
            data_dir,
        }
    }

    pub(crate) fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    pub(crate) async fn post(&self, path: &str, body: Value) -> (u16, Value) {
        post(&self.http, &self.url(path), body).await
    }

    pub(crate) async fn get(&self, path: &str) -> (u16, Value) {
        let res = within(LIMIT, path, self.http.get(self.url(path)).send())
            .await
            .unwrap();
        let status = res.status().as_u16();
        (status, res.json().await.unwrap_or(Value::Null))
    }

    pub(crate) async fn get_text(&self, path: &str) -> (u16, String) {
        let res = within(LIMIT, path, self.http.get(self.url(path)).send())
            .await
            .unwrap();
        let status = res.status().as_u16();
        (status, res.text().await.unwrap_or_default())
    }

    pub(crate) async fn console(&self) -> ConsoleClient {
        ConsoleClient::connect(&format!("ws://{}/ws/console", self.addr)).await
    }

    /// The hand pose that puts the pen `height` mm above page point (x, y)
    /// at landmark index `m`'s yaw.
    pub(crate) fn touching(&self, x: f64, y: f64, m: usize, height: f64) -> DensoPose {
        self.cell
            .hand_pose_touching(x, y, default_phi_deg(m, self.cell.layout.len()), height)
    }

    /// A new session with a capture.
    pub(crate) async fn session_with_capture(&self) -> String {
        let (s, info) = self.post("/api/sessions", json!({"label": "it"})).await;
        assert_eq!(s, 201, "{info}");
        let id = info["id"].as_str().unwrap().to_owned();
        self.capture(&id).await;
        id
    }

    /// A capture (the arm where it is), every landmark found.
    pub(crate) async fn capture(&self, id: &str) -> Value {
        let (s, cap) = self
            .post(&format!("/api/sessions/{id}/capture"), json!({}))
            .await;
        assert_eq!(s, 200, "{cap}");
        assert_eq!(cap["problems"], json!([]), "{cap}");
        cap
    }

    /// Records every landmark the way an operator would: select it, jog the
    /// pen onto it (a small, landmark-dependent error), wait for the touch,
    /// record.
    pub(crate) async fn record_all(&self, id: &str, console: &mut ConsoleClient) {
        let layout = self.cell.layout.clone();
        for (m, l) in layout.landmarks.iter().enumerate() {
            let (s, v) = self
                .post(
                    &format!("/api/sessions/{id}/landmark"),
                    json!({"landmark_id": l.id}),
                )
                .await;
            assert_eq!(s, 200, "{v}");
            let err = (f64::from(l.id % 3) - 1.0, f64::from(l.id % 2) * 2.0 - 1.0);
            let (x, y) = (l.x + err.0, l.y + err.1);
            self.robot
                .move_to(self.touching(x, y, m, 2.0), Speed::percent(20.0).unwrap())
                .await
                .unwrap();
            self.robot
                .move_to(self.touching(x, y, m, -0.02), Speed::percent(1.0).unwrap())
                .await
                .unwrap();
            console
                .until(|e| e["type"] == "touch" && e["touch"]["delta"]["landmark_id"] == l.id)
                .await;
            let (s, v) = self
                .post(
                    &format!("/api/sessions/{id}/record"),
                    json!({"landmark_id": l.id}),
                )
                .await;
            assert_eq!(s, 200, "record {}: {v}", l.id);
            self.robot
                .move_to(self.touching(x, y, m, 5.0), Speed::percent(20.0).unwrap())
                .await
                .unwrap();
        }
        self.to_capture_pose().await;
    }

    /// Back up high at the capture pose, as after a session of jogging.
    pub(crate) async fn to_capture_pose(&self) {
        self.robot
            .move_to(self.cell.capture_pose, Speed::percent(50.0).unwrap())
            .await
            .unwrap();
    }

    /// Fits (seed 7); the quality report's refits take one seed each here,
    /// to keep the tests that only need a calibration quick.
    pub(crate) async fn calibrate(&self, id: &str) -> Value {
        self.calibrate_with(id, json!({"seed": 7, "quality_restarts": 1}))
            .await
    }

    /// Fits with the request body `body`.
    pub(crate) async fn calibrate_with(&self, id: &str, body: Value) -> Value {
        let (s, v) = within(
            FIT_LIMIT,
            "the fit",
            self.post(&format!("/api/sessions/{id}/calibrate"), body),
        )
        .await;
        assert_eq!(s, 200, "{v}");
        v
    }

    /// Runs a touch-error check of calibration `n` (`None`: the latest) with
    /// one trial per landmark; returns its report.
    pub(crate) async fn check(
        &self,
        id: &str,
        n: Option<u32>,
        console: &mut ConsoleClient,
    ) -> Value {
        let (s, v) = self
            .post(
                &format!("/api/sessions/{id}/check"),
                json!({"calibration": n, "settings": {"trials": 1, "safe_height_mm": 3.0, "descent_speed_percent": 0.5}}),
            )
            .await;
        assert_eq!(s, 202, "{v}");
        let done = within(
            Duration::from_secs(60),
            "the check",
            console.until(|e| e["type"] == "check_done"),
        )
        .await;
        done["report"].clone()
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.shutdown.cancel();
    }
}

pub(crate) async fn post(http: &reqwest::Client, url: &str, body: Value) -> (u16, Value) {
    // Generous: a fit answers when it is done.
    let res = within(FIT_LIMIT, url, http.post(url).json(&body).send())
        .await
        .unwrap();
    let status = res.status().as_u16();
    (status, res.json().await.unwrap_or(Value::Null))
}

/// A console WebSocket client.
pub(crate) struct ConsoleClient {
    ws: WebSocketStream<MaybeTlsStream<TcpStream>>,
}

impl ConsoleClient {
    pub(crate) async fn connect(url: &str) -> Self {
        let (ws, _) = within(
            LIMIT,
            "the console websocket",
            tokio_tungstenite::connect_async(url),
        )
        .await
        .unwrap();
        let mut c = Self { ws };
        c.until(|e| e["type"] == "hello").await;
        c
    }

    /// The next event matching `pred` (others are skipped).
    pub(crate) async fn until(&mut self, pred: impl Fn(&Value) -> bool) -> Value {
        within(LIMIT, "a console event", async {
            loop {
                match self.ws.next().await {
                    Some(Ok(Message::Text(t))) => {
                        let v: Value = serde_json::from_str(&t).unwrap();
                        if pred(&v) {
                            return v;
                        }
                    }
                    Some(Ok(_)) => {}
                    other => panic!("the console websocket ended: {other:?}"),
                }
            }
        })
        .await
    }

    pub(crate) async fn close(mut self) {
        let _ = self.ws.send(Message::Close(None)).await;
    }
}

/// Capture and "Go to capture pose" take no fields: a body with any is a
/// client bug, refused in words before the camera or the arm is used; a
/// calibration's job parameters are bounded; STOP halts whatever it is sent.
#[tokio::test]
async fn bodies_out_of_place_or_range_are_refused_and_stop_takes_any() {
    let rig = Rig::start(None).await;
    let (s, info) = rig.post("/api/sessions", json!({"label": "it"})).await;
    assert_eq!(s, 201, "{info}");
    let id = info["id"].as_str().unwrap().to_owned();
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/capture"),
            json!({"exposure": 9}),
        )
        .await;
    assert_eq!(s, 400, "{v}");
    assert!(message(&v).contains("unknown field `exposure`"), "{v}");
    let (s, view) = rig.get(&format!("/api/sessions/{id}")).await;
    assert_eq!(s, 200, "{view}");
    assert_eq!(view["captures"], json!([]), "nothing was captured: {view}");
    rig.capture(&id).await;
    let moves = rig.sim.requests_received(fid::ROBOT_MOVE);
    let (s, v) = rig
        .post(&format!("/api/sessions/{id}/capture-pose"), json!({"z": 0}))
        .await;
    assert_eq!(s, 400, "{v}");
    assert!(message(&v).contains("unknown field `z`"), "{v}");
    assert_eq!(
        rig.sim.requests_received(fid::ROBOT_MOVE),
        moves,
        "no motion"
    );
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/calibrate"),
            json!({"quality_restarts": 1_000_000}),
        )
        .await;
    assert_eq!(s, 400, "{v}");
    assert!(message(&v).contains("quality_restarts is 1000000"), "{v}");
    let (s, v) = rig.post("/api/stop", json!({"anything": [1, 2]})).await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["halted"], true, "{v}");
}

/// Issue 18: with a tablet connected the console's capture is a coded one
/// (blank page, every landmark, the coded groups; detection on the
/// differences): its pages are kept beside the frame, and `tabletcal detect`
/// on the capture folder finds every landmark where the capture did.
#[tokio::test]
async fn the_console_capture_is_coded_and_detects_offline_as_it_did() {
    let rig = Rig::start(None).await;
    let id = rig.session_with_capture().await;
    let (s, view) = rig.get(&format!("/api/sessions/{id}")).await;
    assert_eq!(s, 200, "{view}");
    let cap = &view["captures"][0];
    assert_eq!(cap["problems"], json!([]), "{cap}");
    let dir = rig.data_dir.join(&id).join(cap["dir"].as_str().unwrap());
    let list: Value =
        serde_json::from_slice(&std::fs::read(dir.join("pages.json")).unwrap()).unwrap();
    // "blank", "all", then {"bit": k} and "parity".
    let roles: Vec<String> = list["pages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            p["role"]
                .as_str()
                .map_or_else(|| p["role"].to_string(), str::to_owned)
        })
        .collect();
    assert!(
        roles.iter().any(|r| r == "blank") && roles.iter().any(|r| r == "all") && roles.len() >= 4,
        "blank, all and the code pages: {roles:?}"
    );
    let (code, out) = harness::cli(&["detect", dir.to_str().unwrap(), "--no-overlay", "--json"]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{out}");
    let offline: Vec<Value> = serde_json::from_str(&out).unwrap();
    let seen = cap["landmarks"].as_array().unwrap();
    assert_eq!(offline.len(), seen.len(), "{out}");
    for l in seen {
        let o = offline
            .iter()
            .find(|o| o["id"] == l["id"])
            .unwrap_or_else(|| panic!("landmark {} offline: {out}", l["id"]));
        for k in ["u", "v"] {
            let (a, b) = (o[k].as_f64().unwrap(), l[k].as_f64().unwrap());
            assert!((a - b).abs() < 1e-9, "landmark {} {k}: {a} vs {b}", l["id"]);
        }
    }
}

/// The console's "robot: connected" follows the controller's answers, not
/// the configuration: the controller gone, the status says so.
#[tokio::test]
async fn the_console_status_says_when_the_robot_stops_answering() {
    let rig = Rig::start(None).await;
    let (s, v) = rig.get("/api/console/status").await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(
        (&v["robot_configured"], &v["robot_connected"]),
        (&json!(true), &json!(true)),
        "{v}"
    );
    rig.sim.shutdown().await;
    within(LIMIT, "robot_connected to turn false", async {
        loop {
            let (_, v) = rig.get("/api/console/status").await;
            if v["robot_connected"] == json!(false) {
                assert_eq!(v["robot_configured"], true, "{v}");
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await;
}

#[tokio::test]
async fn record_refuses_in_words_then_keeps_the_touch_durably() {
    let rig = Rig::start(None).await;
    let mut console = rig.console().await;
    let id = rig.session_with_capture().await;
    let l = rig.cell.layout.landmarks[0];
    let rec = format!("/api/sessions/{id}/record");
    let (s, v) = rig.post(&rec, json!({"landmark_id": l.id})).await;
    assert_eq!(s, 409);
    assert!(
        v["error"]
            .as_str()
            .unwrap()
            .contains("not the one being recorded"),
        "{v}"
    );
    rig.post(
        &format!("/api/sessions/{id}/landmark"),
        json!({"landmark_id": l.id}),
    )
    .await;
    let (s, v) = rig.post(&rec, json!({"landmark_id": l.id})).await;
    assert_eq!(s, 409);
    assert!(
        v["error"]
            .as_str()
            .unwrap()
            .contains("no touch on landmark 0"),
        "{v}"
    );
    // A touch 40 px off: too far.
    rig.robot
        .move_to(
            rig.touching(l.x + 40.0, l.y, 0, 2.0),
            Speed::percent(20.0).unwrap(),
        )
        .await
        .unwrap();
    rig.robot
        .move_to(
            rig.touching(l.x + 40.0, l.y, 0, -0.02),
            Speed::percent(1.0).unwrap(),
        )
        .await
        .unwrap();
    console.until(|e| e["type"] == "touch").await;
    let (s, v) = rig.post(&rec, json!({"landmark_id": l.id})).await;
    assert_eq!(s, 409);
    assert!(
        v["error"].as_str().unwrap().contains("touch too far"),
        "{v}"
    );
    // Lift, come down close to it: recorded, with the pose read from the robot.
    rig.robot
        .move_to(
            rig.touching(l.x + 1.0, l.y, 0, 2.0),
            Speed::percent(20.0).unwrap(),
        )
        .await
        .unwrap();
    rig.robot
        .move_to(
            rig.touching(l.x + 1.0, l.y, 0, -0.02),
            Speed::percent(1.0).unwrap(),
        )
        .await
        .unwrap();
    let touch = console.until(|e| e["type"] == "touch").await;
    let dx = touch["touch"]["delta"]["dx"].as_f64().unwrap();
    assert!((dx - 1.0).abs() < 0.2, "{touch}");
    let (s, v) = rig.post(&rec, json!({"landmark_id": l.id})).await;
    assert_eq!(s, 200, "{v}");
    let pose = rig.sim.current_pose();
    assert!(
        (v["hand"]["x"].as_f64().unwrap() - pose.x).abs() < 1e-6,
        "{v}"
    );
    assert_eq!(v["phi_deg"], 90.0);
    let ev = console.until(|e| e["type"] == "recorded").await;
    assert_eq!(ev["touch"]["n"], 1);
    // Already on disk, in the session's log.
    let log = std::fs::read_to_string(rig.data_dir.join(&id).join("log.jsonl")).unwrap();
    assert_eq!(
        log.lines()
            .filter(|l| l.contains("\"kind\":\"touch\""))
            .count(),
        1
    );
    // The capture's frame files are beside it.
    for f in ["colour.png", "depth.png", "camera.json", "overlay.png"] {
        assert!(
            rig.data_dir.join(&id).join("captures/001").join(f).exists(),
            "{f}"
        );
    }
}

#[tokio::test]
async fn the_check_sends_no_motion_for_a_target_outside_the_guard_box() {
    // A box that covers the recorded area but not its right-hand column.
    let cell = Cell::paper();
    let mut ws = tablet_box(&cell);
    let max_x = cell
        .layout
        .landmarks
        .iter()
        .enumerate()
        .map(|(m, l)| {
            let phi = default_phi_deg(m, cell.layout.len());
            cell.hand_pose_touching(l.x, l.y, phi, 0.0).x
        })
        .fold(f64::NEG_INFINITY, f64::max);
    // The landmark(s) farthest along +X lie outside.
    ws.max[0] = max_x - 5.0;
    let rig = Rig::start(Some(ws)).await;
    // Record inside a generous box first: the guard applies to autonomous moves only.
    let mut console = rig.console().await;
    let id = rig.session_with_capture().await;
    rig.record_all(&id, &mut console).await;
    rig.calibrate(&id).await;
    let moves_before = rig.sim.requests_received(fid::ROBOT_MOVE);
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/check"),
            json!({"settings": {"trials": 1, "safe_height_mm": 3.0}}),
        )
        .await;
    assert_eq!(s, 409, "{v}");
    let msg = v["error"].as_str().unwrap();
    assert!(msg.contains("nothing was sent to the robot"), "{msg}");
    assert!(msg.contains("outside the workspace"), "{msg}");
    assert_eq!(rig.sim.requests_received(fid::ROBOT_MOVE), moves_before);
    assert!(!rig.sim.is_moving());
}

pub(crate) async fn ready_for_check(rig: &Rig) -> (String, ConsoleClient) {
    let mut console = rig.console().await;
    let id = rig.session_with_capture().await;
    rig.record_all(&id, &mut console).await;
    rig.calibrate(&id).await;
    (id, console)
}

#[tokio::test]
async fn the_check_touches_every_landmark_and_reports_the_error() {
    let rig = Rig::start(None).await;
    let (id, mut console) = ready_for_check(&rig).await;
    let report = &rig.check(&id, None, &mut console).await;
    assert_eq!(report["complete"], true, "{report}");
    let n = rig.cell.layout.len();
    assert_eq!(report["trials"].as_array().unwrap().len(), n);
    assert_eq!(report["landmarks"].as_array().unwrap().len(), n);
    let mean_px = report["mean_px"].as_f64().unwrap();
    println!(
        "check on the simulated cell: mean touching error {mean_px:.3} px = {:.4} mm over {n} landmarks",
        report["mean_mm"].as_f64().unwrap()
    );
    // Noise-free cell: what is left is the camera image's sub-pixel
    // detection error carried through the fit (measured 0.057 px, 0.011 mm,
    // over the nine landmarks); the bound is 3.5 times that.
    assert!(
        mean_px < 0.2,
        "the simulated cell is noise-free: {mean_px} px"
    );
    // Kept: the report reads back from the session.
    let (s, back) = rig.get(&format!("/api/sessions/{id}/checks/latest")).await;
    assert_eq!(s, 200);
    assert_eq!(&back, report);
}

#[tokio::test]
async fn stop_mid_descent_leaves_the_arm_halted_and_the_trial_incomplete() {
    let rig = Rig::start(None).await;
    let (id, mut console) = ready_for_check(&rig).await;
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/check"),
            json!({"settings": {"trials": 2, "safe_height_mm": 10.0, "descent_speed_percent": 0.1}}),
        )
        .await;
    assert_eq!(s, 202, "{v}");
    let above_z = v["targets"][0]["above"]["z"].as_f64().unwrap();
    let contact_z = v["targets"][0]["contact_z"].as_f64().unwrap();
    // Wait until the arm is on its way down, well above the screen.
    let mut poses = rig.sim.pose_watch();
    within(LIMIT, "the descent", async {
        loop {
            let z = poses.borrow_and_update().z;
            if z < above_z - 2.0 && z > contact_z + 2.0 {
                return;
            }
            poses.changed().await.unwrap();
        }
    })
    .await;
    let (s, v) = rig.post("/api/stop", json!({})).await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["check_stopped"], true);
    let done = console.until(|e| e["type"] == "check_done").await;
    let report = &done["report"];
    assert_eq!(report["complete"], false);
    let trials = report["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 1, "{report}");
    assert_eq!(trials[0]["outcome"]["status"], "incomplete");
    assert_eq!(trials[0]["outcome"]["reason"], "stopped by the operator");
    assert!(!rig.sim.is_moving());
    let halted = rig.sim.current_pose();
    assert!(
        halted.z > contact_z + 1.0,
        "halted above the screen: {halted:?}"
    );
    // It stays there: no lift, no further trial.
    let again = rig.robot.current_pose().await.unwrap();
    assert!((again.z - halted.z).abs() < 1e-9);
    let (_, status) = rig.get("/api/console/status").await;
    assert_eq!(status["job"], Value::Null);
}

#[tokio::test]
async fn losing_the_console_mid_check_halts_the_arm() {
    let rig = Rig::start(None).await;
    let (id, console) = ready_for_check(&rig).await;
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/check"),
            json!({"settings": {"trials": 1, "safe_height_mm": 10.0, "descent_speed_percent": 0.1}}),
        )
        .await;
    assert_eq!(s, 202, "{v}");
    let above_z = v["targets"][0]["above"]["z"].as_f64().unwrap();
    let mut poses = rig.sim.pose_watch();
    within(LIMIT, "the descent", async {
        loop {
            if poses.borrow_and_update().z < above_z - 2.0 {
                return;
            }
            poses.changed().await.unwrap();
        }
    })
    .await;
    console.close().await;
    let report = within(LIMIT, "the check to stop", async {
        loop {
            let (_, r) = rig.get(&format!("/api/sessions/{id}/checks/latest")).await;
            if !r["trials"].as_array().is_none_or(Vec::is_empty) {
                return r;
            }
            tokio::task::yield_now().await;
        }
    })
    .await;
    assert_eq!(report["complete"], false);
    assert_eq!(
        report["trials"][0]["outcome"]["reason"],
        "the console disconnected"
    );
    within(LIMIT, "the arm to be still", async {
        while rig.sim.is_moving() {
            tokio::task::yield_now().await;
        }
    })
    .await;
}

#[tokio::test]
async fn losing_the_tablet_mid_check_halts_the_arm() {
    let rig = Rig::start(None).await;
    let (id, mut console) = ready_for_check(&rig).await;
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/check"),
            json!({"settings": {"trials": 1, "safe_height_mm": 10.0, "descent_speed_percent": 0.1}}),
        )
        .await;
    assert_eq!(s, 202, "{v}");
    let above_z = v["targets"][0]["above"]["z"].as_f64().unwrap();
    let mut poses = rig.sim.pose_watch();
    within(LIMIT, "the descent", async {
        loop {
            if poses.borrow_and_update().z < above_z - 2.0 {
                return;
            }
            poses.changed().await.unwrap();
        }
    })
    .await;
    // The tablet's connection goes.
    rig.world.detach_tablet();
    let done = console.until(|e| e["type"] == "check_done").await;
    let report = &done["report"];
    assert_eq!(report["complete"], false);
    assert_eq!(
        report["trials"][0]["outcome"]["reason"],
        "the tablet disconnected"
    );
    assert!(!rig.sim.is_moving());
    // Without a tablet the next check is refused before anything moves.
    let moves = rig.sim.requests_received(fid::ROBOT_MOVE);
    let (s, v) = rig
        .post(&format!("/api/sessions/{id}/check"), json!({}))
        .await;
    assert_eq!(s, 503, "{v}");
    assert!(
        v["error"]
            .as_str()
            .unwrap()
            .contains("tablet not connected"),
        "{v}"
    );
    assert_eq!(rig.sim.requests_received(fid::ROBOT_MOVE), moves);
}

/// Headless Chromium on the rig's console page.
pub(crate) async fn console_page(rig: &Rig) -> harness::browser::Browser {
    let mut b = within(
        LIMIT,
        "Chromium to start",
        harness::browser::Browser::launch(),
    )
    .await
    .expect("headless Chromium starts (see harness::browser for how to install it)");
    b.call("Page.enable", json!({})).await.unwrap();
    b.call("Page.navigate", json!({ "url": rig.url("/") }))
        .await
        .unwrap();
    b
}

/// The real console page in headless Chromium: it shows the devices, and its
/// buttons create a session, capture, select a landmark, show the live Δ and
/// record.
#[tokio::test]
async fn the_console_page_walks_through_capture_and_record() {
    let rig = Rig::start(None).await;
    let mut b = console_page(&rig).await;
    let wait = Duration::from_secs(15);
    b.wait_for(
        "document.getElementById('dev-robot').textContent === 'robot: connected' && \
         document.getElementById('dev-tablet').textContent === 'tablet: 1 connected' && \
         document.getElementById('dev-pose').textContent.startsWith('hand: x ')",
        wait,
    )
    .await
    .unwrap();
    b.eval("document.getElementById('session-new').click()")
        .await
        .unwrap();
    b.wait_for(
        "document.getElementById('session-list').value === '001'",
        wait,
    )
    .await
    .unwrap();
    b.eval("document.getElementById('capture-btn').click()")
        .await
        .unwrap();
    b.wait_for(
        "document.getElementById('capture-result').textContent.includes('9 landmarks found') && \
         !document.getElementById('capture-overlay').hidden",
        wait,
    )
    .await
    .unwrap();
    // Select landmark 0 from its row, jog onto it, watch Δ, record.
    b.eval("document.querySelector('#landmarks tbody tr button').click()")
        .await
        .unwrap();
    b.wait_for(
        "document.getElementById('active').textContent.includes('Landmark 0 (m = 0)') && \
         !document.getElementById('record-btn').disabled",
        wait,
    )
    .await
    .unwrap();
    let l = rig.cell.layout.landmarks[0];
    rig.robot
        .move_to(
            rig.touching(l.x - 2.0, l.y, 0, 2.0),
            Speed::percent(20.0).unwrap(),
        )
        .await
        .unwrap();
    rig.robot
        .move_to(
            rig.touching(l.x - 2.0, l.y, 0, -0.02),
            Speed::percent(1.0).unwrap(),
        )
        .await
        .unwrap();
    b.wait_for(
        "document.getElementById('touch').textContent.includes('from landmark 0')",
        wait,
    )
    .await
    .unwrap();
    b.eval("document.getElementById('record-btn').click()")
        .await
        .unwrap();
    b.wait_for(
        "document.getElementById('message').textContent.includes('Recorded landmark 0')",
        wait,
    )
    .await
    .unwrap();
    let (_, view) = rig.get("/api/sessions/001").await;
    assert_eq!(view["touches"].as_array().unwrap().len(), 1);
    // A refusal is shown in words.
    b.eval("document.getElementById('calibrate-btn').click()")
        .await
        .unwrap();
    b.wait_for(
        "document.getElementById('message').textContent.includes('too few')",
        wait,
    )
    .await
    .unwrap();
    b.close().await.unwrap();
}

fn message(v: &Value) -> &str {
    v["error"].as_str().unwrap_or_default()
}

/// Issue 8: the calibrate step answers with the quality report, keeps it
/// beside the calibration, and its held-out error is what `assess_fitted`
/// says on the exported dataset.
#[tokio::test]
async fn the_calibrate_step_keeps_a_quality_report_equal_to_assess_fitted_on_the_export() {
    use tabletcal::calibration::Calibration;
    use tabletcal::calibration::quality::{self, DEFAULT_RESTARTS, Options, QualityReport};

    let rig = Rig::start(None).await;
    let mut console = rig.console().await;
    let id = rig.session_with_capture().await;
    rig.record_all(&id, &mut console).await;
    // Nothing to aim with yet; the fit makes its calibration the target's.
    let (s, none) = rig.get("/api/target/calibration").await;
    assert_eq!(s, 409, "{none}");
    // The default request: the quality report with its default restarts.
    let v = rig.calibrate_with(&id, json!({"seed": 7})).await;
    let (s, aimed) = rig.get("/api/target/calibration").await;
    assert_eq!(s, 200, "{aimed}");
    let pen = [
        &v["calibration"]["stage1"]["kinematics"]["pen"][0],
        &v["calibration"]["stage1"]["kinematics"]["pen"][1],
    ];
    assert!(pen.iter().all(|p| p.is_f64()), "{v}");
    assert_eq!([&aimed["pen_mm"][0], &aimed["pen_mm"][1]], pen, "{aimed}");
    console
        .until(|e| e["type"] == "assessing" && e["calibration_n"] == 1)
        .await;
    let q = &v["quality"];
    assert!(q.is_object(), "{v}");
    let report: QualityReport = serde_json::from_value(q["report"].clone()).unwrap();
    let h = &report.hold_out;
    let s2 = h.stage2.expect("stage 2 ran");
    println!(
        "quality on the simulated cell: held-out stage 1 {:.4} mm ({:.3} px), stages 1+2 {:.4} mm ({:.3} px); in-sample {:.4} mm",
        h.stage1.mm,
        h.stage1.px,
        s2.mm,
        s2.px,
        q["in_sample_mm"].as_f64().unwrap()
    );
    assert!(
        q["advice"]
            .as_str()
            .unwrap()
            .starts_with("Trust the held-out"),
        "{q}"
    );
    assert_eq!(h.landmarks.len(), rig.cell.layout.len());
    // On disk beside the calibration, and in the log.
    let dir = rig.data_dir.join(&id);
    let on_disk: QualityReport =
        serde_json::from_slice(&std::fs::read(dir.join("quality-001.json")).unwrap()).unwrap();
    assert_eq!(on_disk, report);
    let svg = std::fs::read_to_string(dir.join("quality-001-map.svg")).unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..80.min(svg.len())]);
    let log = std::fs::read_to_string(dir.join("log.jsonl")).unwrap();
    assert_eq!(log.matches("\"kind\":\"quality\"").count(), 1);
    // Over the API.
    let (s, back) = rig
        .get(&format!("/api/sessions/{id}/calibrations/1/quality"))
        .await;
    assert_eq!(s, 200, "{back}");
    assert_eq!(back["report"], q["report"]);
    let (s, served) = rig
        .get_text(&format!(
            "/api/sessions/{id}/calibrations/latest/quality/map.svg"
        ))
        .await;
    assert_eq!((s, served.as_str()), (200, svg.as_str()));
    // Independently, from the exported dataset and the kept calibration.
    let (s, _) = rig.get(&format!("/api/sessions/{id}/dataset.json")).await;
    assert_eq!(s, 200);
    let ds = tabletcal::dataset::load(&dir.join("dataset.json")).unwrap();
    let cal: Calibration = serde_json::from_value(v["calibration"].clone()).unwrap();
    let expected = tokio::task::spawn_blocking(move || {
        quality::assess_fitted(
            &ds.problem(),
            &ds.intrinsics,
            &cal.settings,
            &cal,
            0.0,
            &Options {
                restarts: DEFAULT_RESTARTS,
                ..Options::default()
            },
        )
        .unwrap()
    })
    .await
    .unwrap();
    let e = &expected.hold_out;
    assert!((e.stage1.mm - h.stage1.mm).abs() < 1e-9, "{e:?} vs {h:?}");
    assert!((e.stage2.unwrap().mm - s2.mm).abs() < 1e-9);
    for (a, b) in e.landmarks.iter().zip(&h.landmarks) {
        assert_eq!(a.id, b.id);
        assert!((a.stage1_mm - b.stage1_mm).abs() < 1e-9, "{a:?} vs {b:?}");
    }
    assert_eq!(expected.stage1_uncertainty, report.stage1_uncertainty);
}

/// Issue 20: a daemon shutting down while the quality report is computed
/// stops the report's refits (they used to run to the end, keeping the
/// daemon up): the fit is kept, and the answer says why there is no report.
#[tokio::test]
async fn shutdown_during_the_quality_report_stops_it_and_keeps_the_fit() {
    let rig = Rig::start(None).await;
    let mut console = rig.console().await;
    let id = rig.session_with_capture().await;
    rig.record_all(&id, &mut console).await;
    // Twenty seeds per refit: minutes of work, unless the report stops.
    let url = rig.url(&format!("/api/sessions/{id}/calibrate"));
    let http = rig.http.clone();
    let answer =
        tokio::spawn(
            async move { post(&http, &url, json!({"seed": 7, "quality_restarts": 20})).await },
        );
    within(
        FIT_LIMIT,
        "the quality report to begin",
        console.until(|e| e["type"] == "assessing"),
    )
    .await;
    rig.shutdown.cancel();
    let (s, v) = within(FIT_LIMIT, "the calibrate answer", answer)
        .await
        .unwrap();
    assert_eq!(s, 200, "{v}");
    assert!(v["quality"].is_null(), "no report: {v}");
    let why = v["quality_error"].as_str().unwrap_or_default();
    assert!(why.contains("the daemon is shutting down"), "{v}");
    assert!(why.contains("the calibration is kept"), "{v}");
    let session = tabletcal::session::SessionStore::open(&rig.data_dir)
        .unwrap()
        .open_session(&id)
        .unwrap();
    assert_eq!(session.calibrations().count(), 1, "the fit is kept");
    assert_eq!(session.qualities().count(), 0, "no half report is kept");
}

/// Runs the steps of the latest pen re-calibration with the simulated
/// operator: select, jog at the step's yaw, wait for the touch, record.
async fn touch_pen_steps(rig: &Rig, id: &str, steps: &[Value], console: &mut ConsoleClient) {
    for (k, st) in steps.iter().enumerate() {
        let landmark = st["landmark_id"].clone();
        let (s, v) = rig
            .post(&format!("/api/sessions/{id}/pen/jog"), json!({"step": k}))
            .await;
        assert_eq!(s, 200, "jog step {k}: {v}");
        assert_eq!(v["phi_deg"], st["phi_deg"]);
        console
            .until(|e| e["type"] == "touch" && e["touch"]["delta"]["landmark_id"] == landmark)
            .await;
        let (s, v) = rig
            .post(
                &format!("/api/sessions/{id}/pen/record"),
                json!({"step": k}),
            )
            .await;
        assert_eq!(s, 200, "record step {k}: {v}");
    }
}

/// Issue 9: after a tool change the pen alone is re-fitted from three
/// touches at different yaws; the new calibration checks about as well on
/// the new pen as the full calibration did on the old one. One touch, or
/// touches all at one yaw, are refused in words.
#[tokio::test]
async fn a_new_pen_is_refitted_from_three_touches_and_checks_like_the_original() {
    let rig = Rig::start(None).await;
    let (id, mut console) = ready_for_check(&rig).await;
    let original = rig.check(&id, Some(1), &mut console).await;
    assert_eq!(original["complete"], true, "{original}");
    let original_mm = original["mean_mm"].as_f64().unwrap();
    // The tool change: the tip moves 4 mm and −3 mm in the hand frame.
    let old_tip = rig.world.truth().pen_tip;
    rig.world
        .change_pen([old_tip[0] + 4.0, old_tip[1] - 3.0, old_tip[2]]);
    let base = format!("/api/sessions/{id}");
    let (s, v) = rig
        .post(&format!("{base}/pen/start"), json!({"touches": 1}))
        .await;
    assert_eq!(s, 400, "{v}");
    assert!(message(&v).contains("at least 2 touches"), "{v}");
    // All at one yaw: recorded, then refused at the fit.
    let one_yaw = json!([
        {"landmark_id": 0, "phi_deg": 90.0},
        {"landmark_id": 8, "phi_deg": 90.0},
        {"landmark_id": 4, "phi_deg": 90.0},
    ]);
    let (s, start) = rig
        .post(&format!("{base}/pen/start"), json!({"steps": one_yaw}))
        .await;
    assert_eq!(s, 200, "{start}");
    touch_pen_steps(&rig, &id, start["steps"].as_array().unwrap(), &mut console).await;
    let (s, v) = rig.post(&format!("{base}/pen/fit"), json!({})).await;
    assert_eq!(s, 409, "{v}");
    assert!(message(&v).contains("yaws span only 0.0°"), "{v}");
    // The planned flow: 3 touches at 90°, −90°, 0°; a fit after the first is refused.
    let (s, start) = rig
        .post(&format!("{base}/pen/start"), json!({"calibration": 1}))
        .await;
    assert_eq!(s, 200, "{start}");
    assert_eq!(start["pen_no"], 2);
    let steps = start["steps"].as_array().unwrap().clone();
    assert_eq!(steps.len(), 3);
    let yaws: Vec<f64> = steps
        .iter()
        .map(|s| s["phi_deg"].as_f64().unwrap())
        .collect();
    assert_eq!(yaws, [90.0, -90.0, 0.0]);
    touch_pen_steps(&rig, &id, &steps[..1], &mut console).await;
    let (s, v) = rig.post(&format!("{base}/pen/fit"), json!({})).await;
    assert_eq!(s, 409, "{v}");
    assert!(message(&v).contains("1 touch(es) are too few"), "{v}");
    touch_pen_steps(&rig, &id, &steps, &mut console).await;
    let (s, fitted) = rig.post(&format!("{base}/pen/fit"), json!({})).await;
    assert_eq!(s, 200, "{fitted}");
    let fit = &fitted["record"]["fit"];
    let n = fitted["calibration"]["n"].as_u64().unwrap();
    assert_eq!(fitted["calibration"]["origin"]["kind"], "pen_refit");
    let pen = |v: &Value, i: usize| v[i].as_f64().unwrap();
    let moved = [
        pen(&fit["pen"], 0) - pen(&fit["previous_pen"], 0),
        pen(&fit["pen"], 1) - pen(&fit["previous_pen"], 1),
    ];
    println!(
        "pen re-calibration: pen ({:.3}, {:.3}) mm, was ({:.3}, {:.3}); moved ({:+.3}, {:+.3}) for a true (+4, −3); residual {:.4} mm",
        pen(&fit["pen"], 0),
        pen(&fit["pen"], 1),
        pen(&fit["previous_pen"], 0),
        pen(&fit["previous_pen"], 1),
        moved[0],
        moved[1],
        fit["mean_mm"].as_f64().unwrap()
    );
    assert!(
        (moved[0] - 4.0).abs() < 0.3 && (moved[1] + 3.0).abs() < 0.3,
        "{moved:?}"
    );
    // The old calibration misses with the new pen; the new one does not.
    let stale = rig.check(&id, Some(1), &mut console).await;
    let refit = rig.check(&id, Some(n as u32), &mut console).await;
    assert_eq!(refit["complete"], true, "{refit}");
    let stale_mm = stale["mean_mm"].as_f64().unwrap();
    let refit_mm = refit["mean_mm"].as_f64().unwrap();
    println!(
        "check: full calibration on the old pen {original_mm:.4} mm; old calibration on the new pen {stale_mm:.4} mm; \
         pen re-calibration on the new pen {refit_mm:.4} mm"
    );
    assert!(
        stale_mm > 3.0,
        "the old pen offset misses by ~5 mm: {stale_mm}"
    );
    assert!(
        refit_mm <= 1.1 * original_mm + PEN_MARGIN_MM,
        "{refit_mm} mm vs {original_mm} mm"
    );
    // The calibration to re-fit may also come from a file or another
    // session: it is copied in first.
    let (_, file) = rig.get(&format!("{base}/calibrations/1")).await;
    let (s, start) = rig
        .post(
            &format!("{base}/pen/start"),
            json!({"calibration_json": file["calibration"]}),
        )
        .await;
    assert_eq!(s, 200, "{start}");
    let (_, view) = rig.get(&base).await;
    let copied = view["calibrations"]
        .as_array()
        .unwrap()
        .last()
        .unwrap()
        .clone();
    assert_eq!(copied["origin"], json!({"kind": "imported"}));
    assert_eq!(start["base_calibration_n"], copied["n"]);
    let (s, other) = rig.post("/api/sessions", json!({"label": "new pen"})).await;
    assert_eq!(s, 201, "{other}");
    let other = other["id"].as_str().unwrap();
    let (s, start) = rig
        .post(
            &format!("/api/sessions/{other}/pen/start"),
            json!({"session": id, "calibration": 1}),
        )
        .await;
    assert_eq!(s, 200, "{start}");
    assert_eq!(start["base_calibration_n"], 1);
    let (_, c) = rig
        .get(&format!("/api/sessions/{other}/calibrations/1"))
        .await;
    assert_eq!(
        c["record"]["origin"],
        json!({"kind": "imported", "session": id, "calibration_n": 1})
    );
    assert_eq!(c["calibration"], file["calibration"]);
}

/// The pen check's allowance beyond 10 % of the original's error, mm. On the
/// noise-free cell both errors are about a hundredth of a mm (measured: 0.0112
/// mm for the full calibration on the old pen, 0.0152 mm for the pen
/// re-calibration on the new one, against 5.05 mm for the old calibration on
/// the new pen), so 10 % alone is 0.001 mm: finer than anything the
/// re-calibration claims. The noisy cell's figures are in the usage tests.
const PEN_MARGIN_MM: f64 = 0.01;

/// Issue 9: the drift check is quiet when nothing changed and names a 1 mm
/// tablet shift as the tablet (not the camera, not the pen).
#[tokio::test]
async fn the_drift_check_is_quiet_without_changes_and_names_a_moved_tablet() {
    let rig = Rig::start(None).await;
    let (id, mut console) = ready_for_check(&rig).await;
    let drift = format!("/api/sessions/{id}/drift");
    let (s, quiet) = rig.post(&drift, json!({})).await;
    assert_eq!(s, 200, "{quiet}");
    let r = &quiet["report"];
    assert_eq!(r["holds"], true, "{quiet}");
    assert_eq!(quiet["trials"].as_array().unwrap().len(), 3);
    let norm = |v: &Value| v[0].as_f64().unwrap().hypot(v[1].as_f64().unwrap());
    println!(
        "drift, nothing moved: tablet {:.3} mm, tool {:.3} mm; per touch {:?} mm; {}",
        norm(&r["tablet_shift_mm"]),
        norm(&r["tool_change_mm"]),
        quiet["trials"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t["outcome"]["error_mm"].as_f64().unwrap())
            .collect::<Vec<_>>(),
        r["verdict"][0]
    );
    let ev = console.until(|e| e["type"] == "drift_done").await;
    assert_eq!(ev["record"], quiet);
    // Knock the tablet 1 mm along the base's x; capture again (the camera
    // is checked too), run the check again.
    rig.world.move_tablet(1.0, 0.0);
    rig.to_capture_pose().await;
    rig.capture(&id).await;
    let (s, moved) = rig.post(&drift, json!({})).await;
    assert_eq!(s, 200, "{moved}");
    let r = &moved["report"];
    println!(
        "drift, tablet moved 1 mm: tablet ({:+.3}, {:+.3}) mm, tool {:.3} mm, camera tilt {:.3}° roll {:.3}°; {:?}",
        r["tablet_shift_mm"][0].as_f64().unwrap(),
        r["tablet_shift_mm"][1].as_f64().unwrap(),
        norm(&r["tool_change_mm"]),
        r["camera"]["tilt_deg"].as_f64().unwrap(),
        r["camera"]["roll_deg"].as_f64().unwrap(),
        r["verdict"]
    );
    assert_eq!(moved["capture_n"], 2, "{moved}");
    assert_eq!(r["holds"], false);
    assert_eq!(r["tablet_moved"], true);
    assert_eq!(r["tool_changed"], false);
    assert_eq!(r["camera"]["moved"], false);
    assert!(
        (r["tablet_shift_mm"][0].as_f64().unwrap() - 1.0).abs() < 0.2,
        "{r}"
    );
    assert!(r["tablet_shift_mm"][1].as_f64().unwrap().abs() < 0.2, "{r}");
    assert!(
        r["verdict"][0]
            .as_str()
            .unwrap()
            .starts_with("tablet moved")
    );
    // Kept in the session.
    let (_, view) = rig.get(&format!("/api/sessions/{id}")).await;
    assert_eq!(view["drifts"].as_array().unwrap().len(), 2);
    let (_, back) = rig.get(&format!("/api/sessions/{id}/drifts/latest")).await;
    assert_eq!(back, moved);
}

/// The console page shows the calibrate step's quality report and runs the
/// drift check from its button in headless Chromium.
#[tokio::test]
async fn the_console_page_shows_the_quality_report_and_runs_the_drift_check() {
    let rig = Rig::start(None).await;
    let (id, _console) = ready_for_check(&rig).await;
    let mut b = console_page(&rig).await;
    let wait = Duration::from_secs(20);
    b.wait_for(
        &format!(
            "document.getElementById('session-list').value === '{id}' && \
             document.getElementById('quality-advice') !== null && \
             document.getElementById('quality-advice').textContent.startsWith('Trust the held-out') && \
             document.querySelectorAll('.quality-se tbody tr').length === 12 && \
             document.getElementById('quality-map') !== null"
        ),
        wait,
    )
    .await
    .unwrap();
    b.eval("document.getElementById('drift-btn').click()")
        .await
        .unwrap();
    b.wait_for(
        "document.getElementById('drift-verdict') !== null && \
         document.getElementById('drift-verdict').textContent === 'The calibration holds.' && \
         document.querySelectorAll('#drift-result tbody tr').length === 3",
        Duration::from_secs(60),
    )
    .await
    .unwrap();
    // The pen flow's controls are there and wired: start plans three steps.
    b.eval("document.getElementById('pen-start-btn').click()")
        .await
        .unwrap();
    b.wait_for(
        "document.querySelectorAll('#pen-steps tbody tr').length === 3 && \
         document.querySelectorAll('#pen-steps .pen-select').length === 3",
        wait,
    )
    .await
    .unwrap();
    b.close().await.unwrap();
}

/// Every console is told when the one long job begins and ends, whichever
/// console started it: a page that did not start a fit still shows it
/// running (and waits with its own Calibrate). The fit's events name the
/// page that asked for it, by the number it gave (`console`).
#[tokio::test]
async fn every_console_is_told_when_a_job_begins_and_ends() {
    let rig = Rig::start(None).await;
    let mut console = rig.console().await;
    let id = rig.session_with_capture().await;
    rig.record_all(&id, &mut console).await;
    let mut other = rig.console().await;
    let watch = async {
        let began = other.until(|e| e["type"] == "job").await;
        let mut between = Vec::new();
        loop {
            let e = other.until(|_| true).await;
            if e["type"] == "job" {
                return (began, between, e);
            }
            between.push(e["type"].as_str().unwrap_or("").to_owned());
        }
    };
    let fit = rig.calibrate_with(
        &id,
        json!({"seed": 7, "quality_restarts": 1, "console": 41}),
    );
    let (_, (began, between, ended)) = tokio::join!(fit, watch);
    assert_eq!(began["job"], json!("calibrating"), "{began}");
    assert_eq!(began["console"], json!(41), "{began}");
    assert!(between.iter().any(|t| t == "progress"), "{between:?}");
    assert!(between.iter().any(|t| t == "calibrated"), "{between:?}");
    assert_eq!(ended["job"], Value::Null, "{ended}");
    assert_eq!(ended["console"], Value::Null, "{ended}");
    let (s, status) = rig.get("/api/console/status").await;
    assert_eq!(s, 200, "{status}");
    assert_eq!(status["job"], Value::Null, "{status}");
    assert_eq!(status["job_console"], Value::Null, "{status}");
}
