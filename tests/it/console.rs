//! The operator console over real sockets: the simulated DENSO controller
//! (b-CAP on 127.0.0.1:0) driven through `BcapRobot`, the simulated camera,
//! a simulated tablet whose pen contacts come from the simulated arm's pose,
//! the daemon's REST API and the console WebSocket.
//!
//! Also the helpers `sessions` uses (a simulated cell, a console client).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use harness::within;
use protocol::bcap::message::fid;
use serde_json::{Value, json};
use tabletcal::camera::FrameSource;
use tabletcal::daemon::{Config, Daemon};
use tabletcal::devices::{Devices, default_phi_deg};
use tabletcal::geometry::DensoPose;
use tabletcal::robot::{BcapConfig, BcapRobot, Robot, Speed, Workspace};
use tabletcal::sim::camera::{SimCamera, SimCameraConfig};
use tabletcal::sim::cell::Cell;
use tabletcal::sim::controller::{SimConfig, SimRobot};
use tabletcal::sim::tablet::SimTablet;
use tokio::net::TcpStream;
use tokio::task::JoinHandle;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};
use tokio_util::sync::CancellationToken;

pub(crate) const LIMIT: Duration = Duration::from_secs(20);
/// The simulated arm's speed at 100 %: fast, so the tests are.
pub(crate) const SIM_MAX_MM_S: f64 = 2000.0;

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

/// The simulated controller at the cell's capture pose and a b-CAP client to it.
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

/// A running daemon over a simulated cell.
pub(crate) struct Rig {
    pub cell: Cell,
    pub sim: SimRobot,
    pub robot: BcapRobot,
    pub addr: std::net::SocketAddr,
    pub shutdown: CancellationToken,
    pub contacts: JoinHandle<()>,
    pub http: reqwest::Client,
    pub data_dir: PathBuf,
}

impl Rig {
    pub(crate) async fn start(workspace: Option<Workspace>) -> Rig {
        let cell = Cell::paper();
        let (sim, robot) = sim_robot(&cell).await;
        let camera: Box<dyn FrameSource> =
            Box::new(SimCamera::new(cell.clone(), SimCameraConfig::default()));
        let devices = Devices {
            robot: Some(Arc::new(robot.clone())),
            camera: Some(Arc::new(std::sync::Mutex::new(camera))),
            operator: None,
            workspace: workspace.unwrap_or_else(|| tablet_box(&cell)),
            max_speed: Speed::percent(50.0).unwrap(),
        };
        let data_dir = temp_dir("console");
        let config = Config {
            data_dir: Some(data_dir.clone()),
            ..Config::default()
        };
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let shutdown = CancellationToken::new();
        let daemon = Daemon::with_devices(config, devices, shutdown.clone()).unwrap();
        tokio::spawn(daemon.serve(listener));
        let tablet = within(
            LIMIT,
            "the tablet connects",
            SimTablet::connect(
                &format!("ws://{addr}/ws/tablet"),
                SimTablet::surface_pro_7_hello(),
            ),
        )
        .await
        .unwrap();
        let contacts = tokio::spawn(pen_contacts(cell.clone(), sim.clone(), tablet));
        Rig {
            cell,
            sim,
            robot,
            addr,
            shutdown,
            contacts,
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

    pub(crate) async fn console(&self) -> ConsoleClient {
        ConsoleClient::connect(&format!("ws://{}/ws/console", self.addr)).await
    }

    /// The hand pose that puts the pen `height` mm above page point (x, y)
    /// at landmark index `m`'s yaw.
    pub(crate) fn touching(&self, x: f64, y: f64, m: usize, height: f64) -> DensoPose {
        self.cell
            .hand_pose_touching(x, y, default_phi_deg(m), height)
    }

    /// A new session with a capture.
    pub(crate) async fn session_with_capture(&self) -> String {
        let (s, info) = self.post("/api/sessions", json!({"label": "it"})).await;
        assert_eq!(s, 201, "{info}");
        let id = info["id"].as_str().unwrap().to_owned();
        let (s, cap) = self
            .post(&format!("/api/sessions/{id}/capture"), json!({}))
            .await;
        assert_eq!(s, 200, "{cap}");
        assert_eq!(cap["problems"], json!([]), "{cap}");
        id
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
        // Back up high, as after a session of jogging.
        self.robot
            .move_to(self.cell.capture_pose, Speed::percent(50.0).unwrap())
            .await
            .unwrap();
    }

    pub(crate) async fn calibrate(&self, id: &str) {
        let (s, v) = within(
            Duration::from_secs(120),
            "the fit",
            self.post(&format!("/api/sessions/{id}/calibrate"), json!({"seed": 7})),
        )
        .await;
        assert_eq!(s, 200, "{v}");
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.shutdown.cancel();
        self.contacts.abort();
    }
}

pub(crate) async fn post(http: &reqwest::Client, url: &str, body: Value) -> (u16, Value) {
    // Generous: a fit answers when it is done.
    let res = within(
        Duration::from_secs(120),
        url,
        http.post(url).json(&body).send(),
    )
    .await
    .unwrap();
    let status = res.status().as_u16();
    (status, res.json().await.unwrap_or(Value::Null))
}

/// The simulated tablet's pen sensor: reports a contact where the simulated
/// pen tip meets the screen (edge-triggered, re-armed when it lifts).
async fn pen_contacts(cell: Cell, sim: SimRobot, mut tablet: SimTablet) {
    let mut poses = sim.pose_watch();
    let mut down = false;
    loop {
        let pose = *poses.borrow_and_update();
        let at = cell.base_to_page(&cell.pen_tip_in_base(&pose));
        if at.height <= 0.0 && !down {
            down = true;
            if tablet.touch(at.x, at.y).await.is_err() {
                return;
            }
        } else if at.height > 0.05 {
            down = false;
        }
        if poses.changed().await.is_err() {
            return;
        }
    }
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
        .map(|(m, l)| cell.hand_pose_touching(l.x, l.y, default_phi_deg(m), 0.0).x)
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

async fn ready_for_check(rig: &Rig) -> (String, ConsoleClient) {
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
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/check"),
            json!({"settings": {"trials": 1, "safe_height_mm": 3.0, "descent_speed_percent": 0.5}}),
        )
        .await;
    assert_eq!(s, 202, "{v}");
    let done = within(
        Duration::from_secs(60),
        "the check",
        console.until(|e| e["type"] == "check_done"),
    )
    .await;
    let report = &done["report"];
    assert_eq!(report["complete"], true, "{report}");
    let n = rig.cell.layout.len();
    assert_eq!(report["trials"].as_array().unwrap().len(), n);
    assert_eq!(report["landmarks"].as_array().unwrap().len(), n);
    let mean_px = report["mean_px"].as_f64().unwrap();
    println!(
        "check on the simulated cell: mean touching error {mean_px:.3} px = {:.4} mm over {n} landmarks",
        report["mean_mm"].as_f64().unwrap()
    );
    assert!(
        mean_px < 3.0,
        "the simulated cell is noise-light: {mean_px} px"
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
    // The tablet's connection goes (its task owns the simulated tablet).
    rig.contacts.abort();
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

/// The real console page in headless Chromium: it shows the devices, and its
/// buttons create a session, capture, select a landmark, show the live Δ and
/// record.
#[tokio::test]
async fn the_console_page_walks_through_capture_and_record() {
    use harness::browser::Browser;
    let rig = Rig::start(None).await;
    let mut b = within(LIMIT, "Chromium to start", Browser::launch())
        .await
        .expect("headless Chromium starts (see harness::browser for how to install it)");
    b.call("Page.enable", json!({})).await.unwrap();
    b.call("Page.navigate", json!({ "url": rig.url("/") }))
        .await
        .unwrap();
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
