//! Durable sessions: the real `tabletcal serve` (run as a child process by
//! re-executing this test binary) is killed with SIGKILL right after every
//! acknowledged record; after each restart every acknowledged sample is
//! there, none twice, and the final export is byte-identical to that of a run
//! that was never interrupted.

use std::path::Path;
use std::process::Stdio;

use clap::Parser;
use harness::within;
use serde_json::{Value, json};
use tabletcal::camera::{self, FrameSource};
use tabletcal::devices::default_phi_deg;
use tabletcal::robot::{BcapRobot, Robot, Speed};
use tabletcal::sim::camera::{SimCamera, SimCameraConfig};
use tabletcal::sim::cell::Cell;
use tabletcal::sim::controller::SimRobot;
use tabletcal::sim::tablet::SimTablet;
use tokio::io::{AsyncBufReadExt, BufReader};

use crate::console::{ConsoleClient, LIMIT, post, sim_robot, temp_dir};

/// The environment variable that turns [`daemon_child`] into a daemon.
const CHILD_ENV: &str = "TABLETCAL_IT_DAEMON_ARGS";

/// The daemon child process: `tabletcal <args>` from [`CHILD_ENV`].
#[test]
#[ignore = "the daemon child of the SIGKILL test: it runs this, with TABLETCAL_IT_DAEMON_ARGS set"]
fn daemon_child() {
    let args: Vec<String> =
        serde_json::from_str(&std::env::var(CHILD_ENV).expect("run by the SIGKILL test only"))
            .unwrap();
    let cli = tabletcal::cli::Cli::try_parse_from(args).unwrap();
    let code = tabletcal::cli::run(cli, &mut std::io::stdout());
    assert_eq!(code, std::process::ExitCode::SUCCESS);
}

/// Starts `tabletcal <args>` (a JSON array, "tabletcal" first) as a child
/// process (this test binary re-executed) and the lines of its stdout.
pub(crate) fn spawn_daemon_child(
    args: &Value,
) -> (
    tokio::process::Child,
    tokio::io::Lines<BufReader<tokio::process::ChildStdout>>,
) {
    let mut process = tokio::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "sessions::daemon_child",
            "--exact",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, args.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let stdout = process.stdout.take().unwrap();
    (process, BufReader::new(stdout).lines())
}

/// A daemon child process and where it listens.
struct Child {
    process: tokio::process::Child,
    base: String,
    console: ConsoleClient,
    tablet: SimTablet,
}

impl Child {
    async fn spawn(robot: &SimRobot, frames: &Path, data: &Path) -> Child {
        let args = json!([
            "tabletcal",
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--robot",
            robot.local_addr().to_string(),
            "--camera",
            format!("files:{}", frames.display()),
            "--data-dir",
            data.display().to_string(),
        ]);
        let (process, mut lines) = spawn_daemon_child(&args);
        // The daemon prints its address once it listens.
        let base = within(LIMIT, "the daemon child to listen", async {
            loop {
                let line = lines.next_line().await.unwrap().expect("the child ended");
                if let Some(rest) = line.split("serving on ").nth(1) {
                    return rest.split_whitespace().next().unwrap().to_owned();
                }
            }
        })
        .await;
        // Keep draining so the child never blocks on a full pipe.
        tokio::spawn(async move { while let Ok(Some(_)) = lines.next_line().await {} });
        let ws = base.replacen("http", "ws", 1);
        let console = ConsoleClient::connect(&format!("{ws}/ws/console")).await;
        let tablet = within(
            LIMIT,
            "the tablet to connect",
            SimTablet::connect(&format!("{ws}/ws/tablet"), SimTablet::surface_pro_7_hello()),
        )
        .await
        .unwrap();
        Child {
            process,
            base,
            console,
            tablet,
        }
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn sigkill(mut self) {
        // tokio's kill is SIGKILL on Unix: no shutdown, no flush, nothing.
        self.process.start_kill().unwrap();
        within(LIMIT, "the child to die", self.process.wait())
            .await
            .unwrap();
    }
}

async fn get(http: &reqwest::Client, url: &str) -> (u16, String) {
    let res = within(LIMIT, url, http.get(url).send()).await.unwrap();
    (res.status().as_u16(), res.text().await.unwrap())
}

/// Records landmark index `m` on daemon `d`: select, jog (the test's own
/// robot handle), touch at the pen tip's exact page point, record.
async fn record(
    d: &mut Child,
    http: &reqwest::Client,
    cell: &Cell,
    sim: &SimRobot,
    robot: &BcapRobot,
    id: &str,
    m: usize,
) -> Value {
    let l = cell.layout.landmarks[m];
    let (s, v) = post(
        http,
        &d.url(&format!("/api/sessions/{id}/landmark")),
        json!({"landmark_id": l.id}),
    )
    .await;
    assert_eq!(s, 200, "{v}");
    let phi = default_phi_deg(m, cell.layout.len());
    let (x, y) = (l.x + 1.5 - (m % 3) as f64, l.y - 1.0 + (m % 2) as f64);
    robot
        .move_to(
            cell.hand_pose_touching(x, y, phi, 2.0),
            Speed::percent(30.0).unwrap(),
        )
        .await
        .unwrap();
    robot
        .move_to(
            cell.hand_pose_touching(x, y, phi, -0.02),
            Speed::percent(5.0).unwrap(),
        )
        .await
        .unwrap();
    // The tablet sees the pen where the arm stopped: deterministic Δ.
    let at = cell.base_to_page(&cell.pen_tip_in_base(&sim.current_pose()));
    d.tablet.touch(at.x, at.y).await.unwrap();
    d.console
        .until(|e| e["type"] == "touch" && e["touch"]["delta"]["landmark_id"] == l.id)
        .await;
    let (s, v) = post(
        http,
        &d.url(&format!("/api/sessions/{id}/record")),
        json!({"landmark_id": l.id}),
    )
    .await;
    assert_eq!(s, 200, "record landmark {}: {v}", l.id);
    v
}

async fn new_session_with_capture(
    d: &Child,
    http: &reqwest::Client,
    cell: &Cell,
    robot: &BcapRobot,
) -> String {
    robot
        .move_to(cell.capture_pose, Speed::percent(50.0).unwrap())
        .await
        .unwrap();
    let (s, v) = post(http, &d.url("/api/sessions"), json!({"label": "kill -9"})).await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_str().unwrap().to_owned();
    let (s, v) = post(
        http,
        &d.url(&format!("/api/sessions/{id}/capture")),
        json!({}),
    )
    .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["problems"], json!([]), "{v}");
    id
}

/// The landmark ids of the session's touch history, in order.
async fn history(d: &Child, http: &reqwest::Client, id: &str) -> Vec<u64> {
    let (s, text) = get(http, &d.url(&format!("/api/sessions/{id}"))).await;
    assert_eq!(s, 200, "{text}");
    let v: Value = serde_json::from_str(&text).unwrap();
    v["touch_history"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["landmark_id"].as_u64().unwrap())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acknowledged_records_survive_sigkill_and_export_identically() {
    let cell = Cell::paper();
    let (sim, robot) = sim_robot(&cell).await;
    let frames = temp_dir("frames");
    let frame = SimCamera::new(cell.clone(), SimCameraConfig::default())
        .capture()
        .unwrap();
    camera::file::save(&frame, &frames).unwrap();
    let http = reqwest::Client::new();
    let n = cell.layout.len();

    // The uninterrupted run.
    let data_a = temp_dir("uninterrupted");
    let mut d = Child::spawn(&sim, &frames, &data_a).await;
    let id = new_session_with_capture(&d, &http, &cell, &robot).await;
    for m in 0..n {
        record(&mut d, &http, &cell, &sim, &robot, &id, m).await;
    }
    let (s, export_a) = get(&http, &d.url(&format!("/api/sessions/{id}/dataset.json"))).await;
    assert_eq!(s, 200, "{export_a}");
    d.sigkill().await;

    // The same records, SIGKILL after each acknowledgement.
    let data_b = temp_dir("killed");
    let d = Child::spawn(&sim, &frames, &data_b).await;
    let id_b = new_session_with_capture(&d, &http, &cell, &robot).await;
    assert_eq!(id_b, id);
    d.sigkill().await;
    let mut acked: Vec<u64> = Vec::new();
    for m in 0..n {
        let mut d = Child::spawn(&sim, &frames, &data_b).await;
        assert_eq!(history(&d, &http, &id).await, acked, "after restart {m}");
        let v = record(&mut d, &http, &cell, &sim, &robot, &id, m).await;
        acked.push(v["landmark_id"].as_u64().unwrap());
        d.sigkill().await;
    }
    let d = Child::spawn(&sim, &frames, &data_b).await;
    assert_eq!(history(&d, &http, &id).await, acked);
    let (s, export_b) = get(&http, &d.url(&format!("/api/sessions/{id}/dataset.json"))).await;
    assert_eq!(s, 200, "{export_b}");
    assert_eq!(export_b, export_a, "the export after nine SIGKILLs differs");
    // And it is the file `tabletcal calibrate` reads, beside the frames.
    let on_disk = std::fs::read_to_string(data_b.join(&id).join("dataset.json")).unwrap();
    assert_eq!(on_disk, export_b);
    let ds = tabletcal::dataset::Dataset::from_json(&on_disk).unwrap();
    assert_eq!(ds.landmarks.len(), n);
    assert!(data_b.join(&id).join("captures/001/overlay.png").exists());
    d.sigkill().await;
}

#[tokio::test]
async fn a_redo_supersedes_and_keeps_the_history() {
    let cell = Cell::paper();
    let (sim, robot) = sim_robot(&cell).await;
    let frames = temp_dir("frames-redo");
    let frame = SimCamera::new(cell.clone(), SimCameraConfig::default())
        .capture()
        .unwrap();
    camera::file::save(&frame, &frames).unwrap();
    let http = reqwest::Client::new();
    let data = temp_dir("redo");
    let mut d = Child::spawn(&sim, &frames, &data).await;
    let id = new_session_with_capture(&d, &http, &cell, &robot).await;
    let first = record(&mut d, &http, &cell, &sim, &robot, &id, 0).await;
    record(&mut d, &http, &cell, &sim, &robot, &id, 1).await;
    let redo = record(&mut d, &http, &cell, &sim, &robot, &id, 0).await;
    assert_eq!(
        (first["n"].as_u64(), redo["n"].as_u64()),
        (Some(1), Some(3))
    );
    let (_, text) = get(&http, &d.url(&format!("/api/sessions/{id}"))).await;
    let v: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["touch_history"].as_array().unwrap().len(), 3);
    let current: Vec<u64> = v["touches"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["n"].as_u64().unwrap())
        .collect();
    assert_eq!(current, [3, 2], "layout order, the redo in force");
    let (_, export) = get(&http, &d.url(&format!("/api/sessions/{id}/dataset.json"))).await;
    // Two landmarks are too few to fit, but the export keeps them.
    let ds: Value = serde_json::from_str(&export).unwrap();
    let ids: Vec<u64> = ds["landmarks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, [0, 1]);
    let hand_x = ds["landmarks"][0]["touch"]["hand"]["x"].as_f64().unwrap();
    assert!((hand_x - redo["hand"]["x"].as_f64().unwrap()).abs() < 1e-12);
    d.sigkill().await;
}
