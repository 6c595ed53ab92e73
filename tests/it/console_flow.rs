//! Issue 19: the console page as a new operator meets it, in headless
//! Chromium through the page's own buttons: each step's panel shows only the
//! open session; "Go to capture pose" makes a capture possible again after a
//! check; a restarted daemon refreshes the page by itself and the header is
//! red while it is down; a double-clicked Record keeps one sample; refusals
//! are said in the section whose button was pressed. Screenshots of every
//! step at 1440×900 and 1024×768 go to the test output folder
//! (`$TABLETCAL_SAVE_SCREENSHOTS`, else `target/tmp/screenshots`).

use std::path::PathBuf;
use std::time::Duration;

use harness::browser::Browser;
use harness::daemon::TestDaemon;
use harness::within;
use protocol::bcap::message::fid;
use serde_json::json;
use tabletcal::daemon::Config;
use tabletcal::robot::{Robot, Speed, Workspace};
use tabletcal::session::SessionStore;

use crate::console::{LIMIT, Rig, console_page, ready_for_check, tablet_box, temp_dir};

pub(crate) const WAIT: Duration = Duration::from_secs(20);
/// The viewports every step is photographed at.
const SIZES: [(u32, u32); 2] = [(1440, 900), (1024, 768)];
/// The page's sections, in order, and the calibrate step's long parts (its
/// plots, its quality report): one screenshot each.
const STEPS: [&str; 10] = [
    "sessions",
    "capture",
    "record",
    "calibrate",
    "plots",
    "quality-result",
    "check",
    "pen",
    "drift",
    "export",
];

/// Where screenshots go.
pub(crate) fn screenshot_dir() -> PathBuf {
    let dir = std::env::var_os("TABLETCAL_SAVE_SCREENSHOTS").map_or_else(
        || PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("screenshots"),
        PathBuf::from,
    );
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Photographs every step of the page at both sizes as
/// `console-{name}-{w}x{h}-{n}-{step}.png`, each section scrolled to just
/// below the sticky header; and checks that no section is wider than the
/// page (nothing clipped at the right edge).
pub(crate) async fn shoot_steps(b: &mut Browser, name: &str) {
    let dir = screenshot_dir();
    for (w, h) in SIZES {
        b.call(
            "Emulation.setDeviceMetricsOverride",
            json!({ "width": w, "height": h, "deviceScaleFactor": 1, "mobile": false }),
        )
        .await
        .unwrap();
        let overflow = b
            .eval(
                "[...document.querySelectorAll('main section, main section *')]
                   .filter((el) => el.getBoundingClientRect().right > document.documentElement.clientWidth + 1)
                   .map((el) => el.id || el.tagName).slice(0, 5)",
            )
            .await
            .unwrap();
        assert_eq!(overflow, json!([]), "wider than the {w}px page in {name}");
        for (n, step) in STEPS.iter().enumerate() {
            b.eval(&format!(
                "(() => {{ const top = document.getElementById('top').getBoundingClientRect().height;
                   const s = document.getElementById('{step}');
                   window.scrollTo(0, s.getBoundingClientRect().top + window.scrollY - top - 8); }})()"
            ))
            .await
            .unwrap();
            // Images (overlay, plots) finish loading before the shot.
            b.wait_for(
                "[...document.images].every((i) => i.hidden || i.complete)",
                WAIT,
            )
            .await
            .unwrap();
            let shot = b.screenshot().await.unwrap();
            shot.save(dir.join(format!("console-{name}-{w}x{h}-{n}-{step}.png")))
                .unwrap();
        }
    }
    b.eval("window.scrollTo(0, 0)").await.unwrap();
}

pub(crate) fn text_of(id: &str) -> String {
    format!("document.getElementById('{id}').textContent")
}

/// A section's own status line.
fn note_of(section: &str) -> String {
    format!("document.querySelector('#{section} .note')")
}

/// Waits until `section`'s status line is of `kind` ("bad", "ok", "busy")
/// and starts with `text`; returns its text.
pub(crate) async fn wait_note(
    b: &mut Browser,
    section: &str,
    kind: &str,
    text: &str,
    limit: Duration,
) -> String {
    let n = note_of(section);
    let cond = format!(
        "{n}.className === 'note {kind}' && {n}.textContent.startsWith({})",
        serde_json::to_string(text).unwrap()
    );
    b.wait_for(&cond, limit).await.unwrap();
    let shown = b.eval(&format!("{n}.textContent")).await.unwrap();
    shown.as_str().unwrap().to_owned()
}

/// The console page on a rig with no session yet, once it shows that and the
/// robot connected.
pub(crate) async fn fresh_console(rig: &Rig) -> Browser {
    let mut b = console_page(rig).await;
    b.wait_for(
        "document.getElementById('session-none').hidden === false && \
         document.getElementById('dev-robot').textContent === 'robot: connected'",
        WAIT,
    )
    .await
    .unwrap();
    b
}

pub(crate) async fn click(b: &mut Browser, id: &str) {
    b.eval(&format!("document.getElementById('{id}').click()"))
        .await
        .unwrap();
}

/// Acceptance: switching sessions shows only that session. Session 001 has
/// a capture, touches, a calibration with its quality report, a check and a
/// drift check; a new session shows none of it, and 001 shows it all again.
#[tokio::test]
async fn switching_sessions_shows_only_that_sessions_panels() {
    let rig = Rig::start(None).await;
    let (id, mut console) = ready_for_check(&rig).await;
    rig.check(&id, None, &mut console).await;
    let (s, d) = rig
        .post(&format!("/api/sessions/{id}/drift"), json!({"touches": 3}))
        .await;
    assert_eq!(s, 200, "{d}");
    let mut b = console_page(&rig).await;
    let full = format!(
        "document.getElementById('session-list').value === '{id}' && \
         {}.includes('9 landmarks found') && \
         !document.getElementById('capture-overlay').hidden && \
         {}.startsWith('Calibration 1') && \
         document.querySelectorAll('#plots img').length === 3 && \
         document.getElementById('quality-advice') !== null && \
         {}.startsWith('Check 1') && \
         document.getElementById('drift-verdict') !== null && \
         {}.startsWith('9 of 9')",
        text_of("capture-result"),
        text_of("calibration-result"),
        text_of("check-result"),
        text_of("record-count"),
    );
    b.wait_for(&full, WAIT).await.unwrap();
    shoot_steps(&mut b, "full-session").await;

    click(&mut b, "session-new").await;
    b.wait_for(
        &format!(
            "document.getElementById('session-list').value === '002' && \
             {} === 'No capture yet in this session.' && \
             document.getElementById('capture-overlay').hidden && \
             {} === 'Not calibrated yet.' && \
             document.getElementById('plots').children.length === 0 && \
             document.getElementById('quality-result').textContent === '' && \
             document.getElementById('check-result').textContent === '' && \
             document.getElementById('drift-result').textContent === '' && \
             {}.startsWith('0 of 9') && \
             document.getElementById('export-dataset').href.endsWith('/api/sessions/002/dataset.json')",
            text_of("capture-result"),
            text_of("calibration-result"),
            text_of("record-count"),
        ),
        WAIT,
    )
    .await
    .unwrap();
    // Calibrate on the empty session: the reason, in the calibrate section.
    click(&mut b, "calibrate-btn").await;
    let shown = wait_note(
        &mut b,
        "calibrate",
        "bad",
        "no usable capture yet: take one in the capture step",
        WAIT,
    )
    .await;
    assert!(!shown.contains("export"), "{shown}");
    shoot_steps(&mut b, "empty-session").await;

    // Back to 001 through the list: all of it again.
    b.eval(&format!(
        "(() => {{ const s = document.getElementById('session-list'); s.value = '{id}'; \
           s.dispatchEvent(new Event('change')); }})()"
    ))
    .await
    .unwrap();
    b.wait_for(&full, WAIT).await.unwrap();
    b.close().await.unwrap();
}

/// The motion guard's box around the tablet, grown to hold the capture pose
/// (as `serve --simulate`'s box does).
fn box_with_capture_pose(rig_cell: &tabletcal::sim::cell::Cell) -> Workspace {
    let mut ws = tablet_box(rig_cell);
    let p = rig_cell.capture_pose;
    for (i, v) in [p.x, p.y, p.z].into_iter().enumerate() {
        ws.min[i] = ws.min[i].min(v - 20.0);
        ws.max[i] = ws.max[i].max(v + 20.0);
    }
    ws
}

/// Acceptance: "Go to capture pose" then Capture succeeds after a check
/// (where capturing from the check's last pose does not find the page).
#[tokio::test]
async fn go_to_capture_pose_then_capture_succeeds_after_a_check() {
    let cell = tabletcal::sim::cell::Cell::paper();
    let rig = Rig::start(Some(box_with_capture_pose(&cell))).await;
    let (id, mut console) = ready_for_check(&rig).await;
    rig.check(&id, None, &mut console).await;
    let mut b = console_page(&rig).await;
    b.wait_for(
        &format!("{}.startsWith('Check 1')", text_of("check-result")),
        WAIT,
    )
    .await
    .unwrap();
    // Where the check left the arm, the capture misses the page.
    click(&mut b, "capture-btn").await;
    wait_note(&mut b, "capture", "bad", "Capture kept, but:", WAIT).await;
    // The note comes first, the capture's panel with the session's view.
    let kept = format!(
        "{}.includes('Capture 1 stays the one used')",
        text_of("capture-result")
    );
    if b.wait_for(&kept, WAIT).await.is_err() {
        let result = b.eval(&text_of("capture-result")).await.unwrap();
        panic!("the capture's panel says {result}");
    }
    shoot_steps(&mut b, "rejected-capture").await;
    click(&mut b, "capture-pose-btn").await;
    wait_note(
        &mut b,
        "capture",
        "ok",
        "At the capture pose",
        Duration::from_secs(60),
    )
    .await;
    let here = rig.sim.current_pose();
    let want = rig.cell.capture_pose;
    for (a, w) in here.to_array().into_iter().zip(want.to_array()) {
        assert!(
            (a - w).abs() < 1e-3,
            "{here:?} is not the capture pose {want:?}"
        );
    }
    click(&mut b, "capture-btn").await;
    let said = wait_note(&mut b, "capture", "ok", "Capture 3:", WAIT).await;
    assert_eq!(said, "Capture 3: every landmark found.");
    b.wait_for(
        &format!(
            "{}.startsWith('Capture 3: 9 landmarks found')",
            text_of("capture-result")
        ),
        WAIT,
    )
    .await
    .unwrap();
    b.close().await.unwrap();
}

/// The return to the capture pose goes through the motion guard: outside
/// its box nothing is sent and the refusal says so; without a capture there
/// is no pose to return to, in words.
#[tokio::test]
async fn the_capture_pose_move_is_guarded_and_needs_a_capture() {
    // A box that ends 10 mm below the capture pose.
    let cell = tabletcal::sim::cell::Cell::paper();
    let mut ws = tablet_box(&cell);
    ws.max[2] = cell.capture_pose.z - 10.0;
    let rig = Rig::start(Some(ws)).await;
    let (s, info) = rig.post("/api/sessions", json!({})).await;
    assert_eq!(s, 201, "{info}");
    let path = format!(
        "/api/sessions/{}/capture-pose",
        info["id"].as_str().unwrap()
    );
    let (s, v) = rig.post(&path, json!({})).await;
    assert_eq!(s, 409, "{v}");
    assert!(
        v["error"]
            .as_str()
            .unwrap()
            .starts_with("this session has no capture yet"),
        "{v}"
    );
    rig.capture(info["id"].as_str().unwrap()).await;
    let moves = rig.sim.requests_received(fid::ROBOT_MOVE);
    let (s, v) = rig.post(&path, json!({})).await;
    assert_eq!(s, 409, "{v}");
    let why = v["error"].as_str().unwrap();
    assert!(
        why.starts_with("cannot go to the capture pose:")
            && why.ends_with("nothing was sent to the robot"),
        "{v}"
    );
    assert_eq!(rig.sim.requests_received(fid::ROBOT_MOVE), moves);
}

/// Acceptance: a daemon restart refreshes the console by itself, and the
/// header is red while the daemon is down.
#[tokio::test]
async fn a_restarted_daemon_refreshes_the_console_and_the_header_is_red_meanwhile() {
    let data = temp_dir("restart");
    let config = || Config {
        data_dir: Some(data.clone()),
        ..Config::default()
    };
    let mut first = TestDaemon::start(config()).await.unwrap();
    let addr = first.addr;
    let http = reqwest::Client::new();
    let (s, _) = crate::console::post(
        &http,
        &first.http("/api/sessions"),
        json!({"label": "before"}),
    )
    .await;
    assert_eq!(s, 201);
    let mut b = within(LIMIT, "Chromium to start", Browser::launch())
        .await
        .unwrap();
    b.call("Page.enable", json!({})).await.unwrap();
    b.call("Page.navigate", json!({ "url": first.http("/") }))
        .await
        .unwrap();
    b.wait_for(
        "document.getElementById('session-list').options.length === 1 && \
         document.getElementById('dev-robot').textContent === 'robot: not connected'",
        WAIT,
    )
    .await
    .unwrap();
    first.shutdown.cancel();
    within(LIMIT, "the first daemon to stop", &mut first.task)
        .await
        .unwrap()
        .unwrap();
    b.wait_for(
        "document.getElementById('dev-robot').textContent === 'robot: unknown (daemon unreachable)' && \
         document.getElementById('dev-robot').className === 'bad' && \
         document.getElementById('dev-tablet').className === 'bad' && \
         document.body.dataset.daemon === 'down'",
        WAIT,
    )
    .await
    .unwrap();
    let red = b
        .eval("getComputedStyle(document.querySelector('header')).backgroundColor")
        .await
        .unwrap();
    assert_eq!(red, "rgb(90, 29, 23)", "the header itself turns red");
    // While it is down a session appears in its data directory (another
    // console, a restored backup): the page must show it without a reload.
    let d = Config::default();
    SessionStore::open(&data)
        .unwrap()
        .create(Some("while down".into()), d.layout, d.screen, 0)
        .unwrap();
    let second = TestDaemon::start_on(addr, config()).await.unwrap();
    b.wait_for(
        "document.getElementById('session-list').options.length === 2 && \
         document.getElementById('session-list').value === '001' && \
         document.getElementById('dev-robot').textContent === 'robot: not connected' && \
         document.body.dataset.daemon === 'up' && \
         document.getElementById('message').hidden",
        WAIT,
    )
    .await
    .unwrap();
    drop(second);
    b.close().await.unwrap();
}

/// Issue 17: the camera check from the console, through its button and
/// before any session exists: the verdict in words, the lines behind it and
/// the frame with the detection drawn over it; the overlay is served only
/// after a check. A daemon without a camera says so in a sentence.
#[tokio::test]
async fn the_camera_check_button_judges_one_frame_in_words_with_its_overlay() {
    let rig = Rig::start(None).await;
    let (s, v) = rig.get("/api/camera-check/overlay.png").await;
    assert_eq!(s, 404, "{v}");
    assert!(
        v["error"]
            .as_str()
            .is_some_and(|e| e.contains("no camera check yet")),
        "{v}"
    );
    let mut b = console_page(&rig).await;
    b.call(
        "Emulation.setDeviceMetricsOverride",
        json!({ "width": 1440, "height": 900, "deviceScaleFactor": 1, "mobile": false }),
    )
    .await
    .unwrap();
    b.wait_for(
        "document.getElementById('session-none').hidden === false && \
         document.getElementById('dev-camera').className === 'ok' && \
         !document.getElementById('camera-check-btn').disabled",
        WAIT,
    )
    .await
    .unwrap();
    click(&mut b, "camera-check-btn").await;
    // The simulated cell's camera at the capture pose sees all nine.
    b.wait_for(
        "document.getElementById('camera-check-verdict').textContent === \
           'Camera check: ready: all 9 landmarks found with depth and good contrast' && \
         document.getElementById('camera-check-verdict').className === 'ok' && \
         document.getElementById('camera-check-lines').textContent.includes('landmarks: 9 of 9 found with depth') && \
         document.getElementById('camera-check-overlay').complete && \
         document.getElementById('camera-check-overlay').naturalWidth === 640",
        WAIT,
    )
    .await
    .unwrap();
    b.eval(
        "document.getElementById('capture').scrollIntoView(); \
         window.scrollBy(0, -document.getElementById('top').getBoundingClientRect().height - 8); true",
    )
    .await
    .unwrap();
    let shot = b.screenshot().await.unwrap();
    shot.save(crate::console_flow::screenshot_dir().join("console-camera-check-1440x900.png"))
        .unwrap();
    // Nothing was kept: still no session.
    let (_, list) = rig.get("/api/sessions").await;
    assert_eq!(list, json!([]), "{list}");
    let (s, png) = rig.get_text("/api/camera-check/overlay.png").await;
    assert_eq!(s, 200);
    assert!(png.len() > 1000);
    b.close().await.unwrap();

    let d = TestDaemon::start(Config::default()).await.unwrap();
    let (s, v) = crate::console::post(
        &reqwest::Client::new(),
        &d.http("/api/camera-check"),
        json!({}),
    )
    .await;
    assert_eq!(s, 503, "{v}");
    assert!(
        v["error"]
            .as_str()
            .is_some_and(|e| e.starts_with("camera not connected: start the daemon with --camera")),
        "{v}"
    );
}

/// A request the network drops (a daemon restarting, a kept-alive socket
/// closed as it is reused: seen as "Failed to fetch" in 3 of about 110
/// restarts on a loaded machine) costs a GET nothing, it is tried again; a
/// POST is never repeated and says in words that the daemon was not reached.
#[tokio::test]
async fn a_dropped_request_is_retried_if_a_get_and_named_if_not() {
    let rig = Rig::start(None).await;
    let mut b = fresh_console(&rig).await;
    let (s, v) = rig.post("/api/sessions", json!({"label": "net"})).await;
    assert_eq!(s, 201, "{v}");
    // The next two fetches fail as a dropped connection does.
    b.eval(
        "window.__drops = 2; window.__fetch = window.fetch; \
         window.fetch = (...a) => window.__drops-- > 0 \
           ? Promise.reject(new TypeError('Failed to fetch')) : window.__fetch(...a); true",
    )
    .await
    .unwrap();
    // Re-reading the session list (a GET, through the dropped fetches).
    b.eval("import('/console/sessions.js').then((m) => m.loadSessions()).then(() => true)")
        .await
        .unwrap();
    b.wait_for(
        "document.getElementById('session-list').value === '001' && \
         document.getElementById('message').hidden && window.__drops < 0",
        WAIT,
    )
    .await
    .unwrap();
    // A POST dropped once is not sent again: it says so.
    b.eval("window.__drops = 1; true").await.unwrap();
    click(&mut b, "session-new").await;
    b.wait_for(
        "document.getElementById('message').textContent.startsWith(\
           'Cannot reach the daemon (POST /api/sessions): Failed to fetch')",
        WAIT,
    )
    .await
    .unwrap();
    let (s, list) = rig.get("/api/sessions").await;
    assert_eq!(s, 200, "{list}");
    assert_eq!(
        list.as_array().map(Vec::len),
        Some(1),
        "nothing was created: {list}"
    );
    b.close().await.unwrap();
}

/// Acceptance: a double-clicked Record stores one sample (the button and
/// the daemon both); `trials = 0` is refused, not replaced; a refused drift
/// check says why in its own section; no session is a sentence.
#[tokio::test]
async fn a_double_clicked_record_stores_one_sample_and_refusals_say_why() {
    let rig = Rig::start(None).await;
    let mut b = fresh_console(&rig).await;
    click(&mut b, "capture-btn").await;
    wait_note(
        &mut b,
        "capture",
        "bad",
        "no session is open: create one",
        WAIT,
    )
    .await;
    click(&mut b, "session-new").await;
    b.wait_for(
        "document.getElementById('session-list').value === '001'",
        WAIT,
    )
    .await
    .unwrap();
    click(&mut b, "capture-btn").await;
    b.wait_for(
        &format!(
            "{}.includes('9 landmarks found')",
            text_of("capture-result")
        ),
        WAIT,
    )
    .await
    .unwrap();
    b.eval("document.querySelector('#landmarks tbody tr button').click()")
        .await
        .unwrap();
    b.wait_for("!document.getElementById('record-btn').disabled", WAIT)
        .await
        .unwrap();
    let l = rig.cell.layout.landmarks[0];
    rig.robot
        .move_to(
            rig.touching(l.x, l.y, 0, 2.0),
            Speed::percent(20.0).unwrap(),
        )
        .await
        .unwrap();
    rig.robot
        .move_to(
            rig.touching(l.x, l.y, 0, -0.02),
            Speed::percent(1.0).unwrap(),
        )
        .await
        .unwrap();
    b.wait_for(
        &format!("{}.includes('from landmark 0')", text_of("touch")),
        WAIT,
    )
    .await
    .unwrap();
    b.eval(
        "(() => { const r = document.getElementById('record-btn'); \
           r.dispatchEvent(new MouseEvent('click', { detail: 1 })); \
           r.dispatchEvent(new MouseEvent('click', { detail: 2 })); \
           r.dispatchEvent(new MouseEvent('dblclick', { detail: 2 })); })()",
    )
    .await
    .unwrap();
    b.wait_for(
        &format!("{}.startsWith('1 of 9')", text_of("record-count")),
        WAIT,
    )
    .await
    .unwrap();
    // The daemon too: the same contact recorded twice at once is one sample.
    let rec = rig.url("/api/sessions/001/record");
    let body = json!({"landmark_id": l.id});
    let (one, two) = tokio::join!(
        crate::console::post(&rig.http, &rec, body.clone()),
        crate::console::post(&rig.http, &rec, body.clone()),
    );
    assert_eq!((one.0, two.0), (200, 200), "{one:?} {two:?}");
    assert_eq!(one.1["n"], two.1["n"]);
    let (_, view) = rig.get("/api/sessions/001").await;
    assert_eq!(view["touch_history"].as_array().unwrap().len(), 1, "{view}");
    assert_eq!(one.1["n"], view["touch_history"][0]["n"]);

    // trials = 0: refused in words in the check section, nothing started.
    b.eval("document.getElementById('trials').value = '0'")
        .await
        .unwrap();
    click(&mut b, "check-btn").await;
    let said = wait_note(&mut b, "check", "bad", "trials must be", WAIT).await;
    assert_eq!(
        said,
        "trials must be a whole number from 1 to 100, not \"0\""
    );
    // A refused drift check says why where its button is, not "running".
    click(&mut b, "drift-btn").await;
    let why = wait_note(&mut b, "drift", "bad", "", WAIT).await;
    let why = why.as_str();
    assert!(
        !why.contains("running") && why.contains("calibration"),
        "{why}"
    );
    assert_eq!(
        b.eval(text_of("message").as_str())
            .await
            .unwrap()
            .as_str()
            .unwrap(),
        why
    );
    b.close().await.unwrap();
}
