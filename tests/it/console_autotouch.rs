//! The console's "Collect touches automatically" through the real sockets:
//! the simulated controller over b-CAP behind the motion guard, the simulated
//! tablet on the daemon's WebSocket, the console's REST API and events.

use std::time::Duration;

use protocol::bcap::message::fid;
use serde_json::{Value, json};
use tabletcal::robot::Workspace;

use crate::console::{ConsoleClient, Rig, tablet_box};

/// Longest wait for a whole run's next event.
const RUN_LIMIT: Duration = Duration::from_secs(40);

/// The tablet box with room for the descents below the glass and the
/// bootstrap's yaws.
fn roomy(rig_cell: &tabletcal::sim::cell::Cell) -> Workspace {
    let b = tablet_box(rig_cell);
    Workspace {
        min: [b.min[0] - 60.0, b.min[1] - 60.0, b.min[2] - 30.0],
        max: [b.max[0] + 60.0, b.max[1] + 60.0, b.max[2] + 60.0],
    }
}

async fn rig() -> Rig {
    Rig::start(Some(roomy(&tabletcal::sim::cell::Cell::paper()))).await
}

/// The run's events up to its end (`done` or `stopped`), the last one last.
async fn until_end(console: &mut ConsoleClient) -> Vec<Value> {
    let mut seen = Vec::new();
    tokio::time::timeout(RUN_LIMIT, async {
        loop {
            let e = console.until(|e| e["type"] == "auto_touch").await;
            let kind = e["progress"]["kind"].as_str().unwrap().to_owned();
            seen.push(e);
            if kind == "done" || kind == "stopped" {
                return;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("the run did not end within {RUN_LIMIT:?}: {seen:?}"));
    seen
}

/// A new session with a capture, then an automatic collection of `touches`
/// (after the four that find the screen) from a pen length given 20 mm too
/// long, to its end: the session, the run's answer and its events.
async fn collect(
    rig: &Rig,
    console: &mut ConsoleClient,
    touches: u32,
) -> (String, Value, Vec<Value>) {
    let id = rig.session_with_capture().await;
    let pen = rig.cell.pen_tip[2] + 20.0;
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/autotouch"),
            json!({"pen_length_mm": pen, "touches": touches}),
        )
        .await;
    assert_eq!(s, 202, "{v}");
    let events = until_end(console).await;
    (id, v, events)
}

#[tokio::test]
async fn the_robot_collects_touches_from_the_console_and_each_is_kept() {
    let rig = rig().await;
    let mut console = rig.console().await;
    let (id, v, events) = collect(&rig, &mut console, 4).await;
    assert_eq!(v["planned"], json!(8), "{v}");
    let touches: Vec<&Value> = events
        .iter()
        .filter(|e| e["progress"]["kind"] == "touch")
        .collect();
    assert_eq!(touches.len(), 8, "{events:?}");
    let last = events.last().unwrap();
    assert_eq!(last["progress"]["kind"], "done", "{last}");
    assert_eq!(last["progress"]["missed"], json!(0), "{last}");
    // The pen tip from the contacts alone, though its length was given 20 mm wrong.
    let tip = &last["progress"]["pen_tip_mm"];
    for (k, truth) in rig.cell.pen_tip.iter().enumerate() {
        let got = tip[k].as_f64().unwrap();
        assert!((got - truth).abs() < 0.5, "pen tip {k}: {got} vs {truth}");
    }
    // Progress counts up to the plan.
    let done: Vec<u64> = touches
        .iter()
        .map(|e| e["progress"]["done"].as_u64().unwrap())
        .collect();
    assert_eq!(done, (1..=8).collect::<Vec<u64>>());
    // Every touch durable in the session's log and in its view, the
    // bootstrap's four first.
    let log = std::fs::read_to_string(rig.data_dir.join(&id).join("log.jsonl")).unwrap();
    assert_eq!(log.matches("\"kind\":\"auto_touch\"").count(), 8, "{log}");
    let (s, view) = rig.get(&format!("/api/sessions/{id}")).await;
    assert_eq!(s, 200, "{view}");
    let kept = view["auto_touches"].as_array().unwrap();
    assert_eq!(kept.len(), 8);
    let bootstrap: Vec<bool> = kept.iter().map(|t| t["bootstrap"] == true).collect();
    assert_eq!(
        bootstrap,
        [true, true, true, true, false, false, false, false]
    );
    // The job slot is free again.
    let (_, status) = rig.get("/api/console/status").await;
    assert_eq!(status["job"], Value::Null, "{status}");
    // The paper's planar model needs touches aimed at landmarks: asked for
    // it, the console says which fit to ask for instead.
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/calibrate"),
            json!({"fit": "planar"}),
        )
        .await;
    assert_eq!(s, 409, "{v}");
    assert!(
        v["error"]
            .as_str()
            .is_some_and(|e| e.contains("fit the 3-D model (\"fit\": \"3d\"")),
        "{v}"
    );
    // The session's export (no touch aims at a landmark) is fitted in 3-D by
    // `tabletcal calibrate`, from the touches alone.
    let (s, text) = rig
        .get_text(&format!("/api/sessions/{id}/dataset.json"))
        .await;
    assert_eq!(s, 200, "{text}");
    let file = crate::console::temp_dir("autotouch-export").join("dataset.json");
    std::fs::create_dir_all(file.parent().unwrap()).unwrap();
    std::fs::write(&file, &text).unwrap();
    let (code, out) = harness::cli(&["calibrate", file.to_str().unwrap(), "--json"]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{out}");
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["calibration3d"]["planar_start"], json!([]), "{out}");
    let tip = &v["calibration3d"]["fit"]["params"]["pen_tip"];
    for (k, truth) in rig.cell.pen_tip.iter().enumerate() {
        let got = tip[k].as_f64().unwrap();
        assert!(
            (got - truth).abs() < 0.5,
            "3-D fit's pen tip {k}: {got} vs {truth}"
        );
    }
}

#[tokio::test]
async fn stop_halts_the_collection_and_no_motion_follows() {
    let rig = rig().await;
    let mut console = rig.console().await;
    let id = rig.session_with_capture().await;
    let pen = rig.cell.pen_tip[2];
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/autotouch"),
            json!({"pen_length_mm": pen, "touches": 20}),
        )
        .await;
    assert_eq!(s, 202, "{v}");
    // Two touches, then STOP.
    for _ in 0..2 {
        console
            .until(|e| e["type"] == "auto_touch" && e["progress"]["kind"] == "touch")
            .await;
    }
    let (s, v) = rig.post("/api/stop", json!({})).await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["check_stopped"], true, "{v}");
    let events = until_end(&mut console).await;
    let last = events.last().unwrap();
    assert_eq!(last["progress"]["kind"], "stopped", "{last}");
    let reason = last["progress"]["reason"].as_str().unwrap();
    assert!(reason.contains("stopped by the operator"), "{reason}");
    // No motion command after the last halt the controller received.
    let log = rig.sim.events();
    let halt = log
        .iter()
        .rposition(|e| e.function == fid::ROBOT_HALT)
        .expect("a halt");
    assert!(
        !log[halt..].iter().any(|e| e.function == fid::ROBOT_MOVE),
        "a move after the halt"
    );
    // What was recorded before STOP stays.
    let (_, view) = rig.get(&format!("/api/sessions/{id}")).await;
    let kept = view["auto_touches"].as_array().unwrap().len();
    let seen = 2 + events
        .iter()
        .filter(|e| e["progress"]["kind"] == "touch")
        .count();
    assert_eq!(kept, seen, "{view}");
}

#[tokio::test]
async fn a_collection_that_cannot_start_says_why_and_moves_nothing() {
    let rig = rig().await;
    let _console = rig.console().await;
    let (s, info) = rig.post("/api/sessions", json!({"label": "it"})).await;
    assert_eq!(s, 201, "{info}");
    let id = info["id"].as_str().unwrap().to_owned();
    let moves = rig.sim.requests_received(fid::ROBOT_MOVE);
    let path = format!("/api/sessions/{id}/autotouch");
    // No capture yet.
    let (s, v) = rig.post(&path, json!({"pen_length_mm": 150})).await;
    assert_eq!(s, 409, "{v}");
    assert!(
        v["error"].as_str().unwrap().contains("no usable capture"),
        "{v}"
    );
    rig.capture(&id).await;
    // Neither a pen length nor a touch recorded by hand.
    let (s, v) = rig.post(&path, json!({})).await;
    assert_eq!(s, 409, "{v}");
    assert!(
        v["error"].as_str().unwrap().contains("pen_length_mm"),
        "{v}"
    );
    // Settings out of range, named.
    let (s, v) = rig
        .post(&path, json!({"pen_length_mm": 150, "touches": 0}))
        .await;
    assert_eq!(s, 400, "{v}");
    assert!(v["error"].as_str().unwrap().contains("touches is 0"), "{v}");
    let (s, v) = rig.post(&path, json!({"pen_length_mm": -3})).await;
    assert_eq!(s, 400, "{v}");
    assert!(
        v["error"].as_str().unwrap().contains("pen_length_mm is -3"),
        "{v}"
    );
    let (s, v) = rig.post(&path, json!({"speed": 3})).await;
    assert_eq!(s, 400, "{v}");
    assert_eq!(
        rig.sim.requests_received(fid::ROBOT_MOVE),
        moves,
        "no motion"
    );
}

/// Issue 15's workflow through the page's own buttons in Chromium, five
/// clicks from nothing: New session, Capture, then (the operator types the
/// pen's rough length, 15 mm short) "Collect touches automatically": the
/// progress counts up inline, the button waits, every touch lands on the map
/// and the result is said in words; Calibrate fits the 3-D model and says
/// so; Run check touches every landmark and the stepper shows the measured
/// error. Screenshots of the three sections at both sizes.
#[tokio::test]
async fn the_console_page_calibrates_and_checks_in_five_clicks_with_automatic_touches() {
    use crate::console::console_page;
    use crate::console_flow::{WAIT, click, wait_note};

    let rig = rig().await;
    let mut b = console_page(&rig).await;
    b.wait_for(
        "document.getElementById('dev-robot').textContent === 'robot: connected' && \
         document.getElementById('dev-tablet').textContent === 'tablet: 1 connected'",
        WAIT,
    )
    .await
    .unwrap();
    // The operator's clicks, counted: settings typed into fields are not.
    let mut clicks = 0;
    clicks += 1;
    click(&mut b, "session-new").await;
    b.wait_for(
        "document.querySelector('#stepper li[data-step=sessions] span')?.textContent === 'session 001'",
        WAIT,
    )
    .await
    .unwrap();
    clicks += 1;
    click(&mut b, "capture-btn").await;
    b.wait_for(
        "document.querySelector('#stepper li[data-step=capture]').dataset.state === 'done'",
        RUN_LIMIT,
    )
    .await
    .unwrap();
    b.eval(&format!(
        "(() => {{ document.getElementById('auto-pen').value = '{}';
           document.getElementById('auto-n').value = '6';
           window.seen = [];
           const note = () => window.seen.push({{
             button: document.getElementById('auto-btn').disabled,
             progress: document.getElementById('auto-progress-text').textContent,
             step: document.querySelector('#stepper li[data-step=record]').dataset.state }});
           new MutationObserver(note).observe(document.body, {{ subtree: true, childList: true, characterData: true, attributes: true }}); }})()",
        rig.cell.pen_tip[2] - 15.0
    ))
    .await
    .unwrap();
    clicks += 1;
    click(&mut b, "auto-btn").await;
    if let Err(e) = b
        .wait_for(
            "document.querySelector('#autotouch .note').classList.contains('ok')",
            RUN_LIMIT,
        )
        .await
    {
        let shown = b
            .eval("[document.querySelector('#autotouch .note').textContent, document.getElementById('banner')?.textContent, document.getElementById('auto-progress-text').textContent]")
            .await
            .unwrap();
        panic!("{e}: the page shows {shown}");
    }
    let note = b
        .eval("document.querySelector('#autotouch .note').textContent")
        .await
        .unwrap();
    let note = note.as_str().unwrap();
    assert!(note.starts_with("10 touches in"), "{note}");
    assert!(note.contains("0 descents met nothing"), "{note}");
    let dots = b
        .eval("document.querySelectorAll('#auto-map circle.contact').length")
        .await
        .unwrap();
    assert_eq!(dots, json!(10));
    let orange = b
        .eval("document.querySelectorAll('#auto-map circle.contact.bootstrap').length")
        .await
        .unwrap();
    assert_eq!(orange, json!(4));
    let seen = b.eval("window.seen").await.unwrap();
    let seen = seen.as_array().unwrap();
    for n in 1..=10 {
        let want = format!("{n} of 10 touches");
        assert!(
            seen.iter()
                .any(|s| s["progress"].as_str().unwrap().starts_with(&want)
                    && s["button"] == json!(true)
                    && s["step"] == json!("running")),
            "{want}: {seen:?}"
        );
    }
    let count = b
        .eval("document.getElementById('auto-count').textContent")
        .await
        .unwrap();
    assert_eq!(
        count,
        json!("10 automatic touches kept in this session (1 run).")
    );
    // The stepper counts them once the run is over.
    b.wait_for(
        "document.querySelector('#stepper li[data-step=record] span').textContent === '10 automatic'",
        WAIT,
    )
    .await
    .unwrap();
    let line = b
        .eval("document.getElementById('next-step').textContent")
        .await
        .unwrap();
    assert!(
        line.as_str()
            .unwrap()
            .contains("the 3-D model fits the automatic touches"),
        "{line}"
    );
    assert_eq!(
        b.eval("document.getElementById('auto-btn').disabled")
            .await
            .unwrap(),
        json!(false)
    );
    shoot_section(&mut b, "autotouch", "console-autotouch").await;
    // Calibrate: the 3-D model, said before and after.
    assert_eq!(
        b.eval("document.getElementById('fit-kind').hidden")
            .await
            .unwrap(),
        json!(false)
    );
    clicks += 1;
    click(&mut b, "calibrate-btn").await;
    wait_note(
        &mut b,
        "calibrate",
        "ok",
        "3-D calibration 1 kept.",
        RUN_LIMIT,
    )
    .await;
    b.wait_for(
        "document.getElementById('calibration-3d')?.textContent.includes('10 touches') && \
         document.querySelector('#stepper li[data-step=calibrate]').dataset.state === 'done' && \
         /^3-D, [0-9.]+ mm expected$/.test(document.querySelector('#stepper li[data-step=calibrate] span').textContent) && \
         !document.getElementById('expected-headline').hidden && \
         document.getElementById('check-stage').parentElement.hidden",
        WAIT,
    )
    .await
    .unwrap();
    // The quality report's figure is the record's, shown where the planar
    // one is.
    let shown = b
        .eval("document.getElementById('expected-error').textContent")
        .await
        .unwrap();
    let shown = shown.as_str().unwrap().to_owned();
    let view = b
        .eval(
            "fetch('/api/sessions/' + document.getElementById('session-list').value + (window.TABLETCAL_QUERY || ''))\
             .then((r) => r.json()).then((v) => v.calibrations_3d[0].quality)",
        )
        .await
        .unwrap();
    let expected = view["expected_touch_error_mm"].as_f64().unwrap();
    assert!(expected > 0.0 && expected < 0.5, "{view}");
    assert!(
        shown.contains(&format!("{expected:.3} mm")),
        "{shown} vs {expected}"
    );
    shoot_section(&mut b, "calibrate", "console-calibrate-3d").await;
    // Check: one trial per landmark, every landmark of the capture.
    b.eval("document.getElementById('trials').value = '1'")
        .await
        .unwrap();
    clicks += 1;
    click(&mut b, "check-btn").await;
    wait_note(&mut b, "check", "ok", "Check finished.", RUN_LIMIT).await;
    let n = rig.cell.layout.len();
    let rows = b
        .eval("document.querySelectorAll('#check-result tbody tr').length")
        .await
        .unwrap();
    assert_eq!(rows, json!(n));
    let step = b
        .eval("document.querySelector('#stepper li[data-step=check] span').textContent")
        .await
        .unwrap();
    let step = step.as_str().unwrap();
    let mm: f64 = step
        .strip_suffix(" mm measured")
        .unwrap_or_else(|| panic!("the check step says {step:?}"))
        .parse()
        .unwrap();
    assert!(mm < 0.5, "{step}");
    assert_eq!(clicks, 5, "the operator's part is at most five clicks");
    shoot_section(&mut b, "check", "console-check-3d").await;
    b.close().await.unwrap();
}

/// Section `id` at 1440×900 and 1024×768, scrolled to just below the sticky
/// header, saved as `{name}-{w}x{h}.png`.
async fn shoot_section(b: &mut harness::browser::Browser, id: &str, name: &str) {
    use crate::console_flow::screenshot_dir;
    for (w, h) in [(1440, 900), (1024, 768)] {
        b.call(
            "Emulation.setDeviceMetricsOverride",
            json!({ "width": w, "height": h, "deviceScaleFactor": 1, "mobile": false }),
        )
        .await
        .unwrap();
        b.eval(&format!(
            "(() => {{ const top = document.getElementById('top').getBoundingClientRect().height;
               const s = document.getElementById('{id}');
               window.scrollTo(0, s.getBoundingClientRect().top + window.scrollY - top - 8); }})()"
        ))
        .await
        .unwrap();
        let shot = b.screenshot().await.unwrap();
        shot.save(screenshot_dir().join(format!("{name}-{w}x{h}.png")))
            .unwrap();
    }
}

/// Issue 15's workflow through the console's API as its buttons send it:
/// capture, collect touches automatically (pen length given 20 mm wrong),
/// calibrate (the 3-D model, chosen because the touches are automatic),
/// check. The check aims at every landmark the capture found, none of which
/// any touch aimed at, at targets within 0.3 mm of the true parameters', and
/// the tablet measures it touching them.
#[tokio::test]
async fn capture_automatic_touches_calibrate_and_check_from_the_console_in_3d() {
    let rig = rig().await;
    let mut console = rig.console().await;
    let (id, _, events) = collect(&rig, &mut console, 8).await;
    assert_eq!(events.last().unwrap()["progress"]["kind"], "done");
    // Calibrate with the page's body: no `fit`, so the 3-D model.
    let (s, fitted) = rig
        .post(
            &format!("/api/sessions/{id}/calibrate"),
            json!({"model": "htm", "stage2": true, "seed": 1}),
        )
        .await;
    assert_eq!(s, 200, "{fitted}");
    assert_eq!(fitted["fit"], "3d", "{fitted}");
    let record = &fitted["record"];
    assert_eq!(record["n"], 1);
    assert_eq!(record["start"], "touches", "{record}");
    assert_eq!(record["counts"], json!([9, 12]), "{record}");
    let tip = &record["params"]["pen_tip"];
    for (k, truth) in rig.cell.pen_tip.iter().enumerate() {
        let got = tip[k].as_f64().unwrap();
        assert!((got - truth).abs() < 0.5, "pen tip {k}: {got} vs {truth}");
    }
    let (_, view) = rig.get(&format!("/api/sessions/{id}")).await;
    assert_eq!(view["calibrations"], json!([]), "{view}");
    assert_eq!(view["calibrations_3d"][0], *record);
    let file = rig
        .data_dir
        .join(&id)
        .join(record["file"].as_str().unwrap());
    assert!(file.exists(), "{}", file.display());
    // Step 8's calibration.json is now the 3-D calibration, which
    // `tabletcal target` aims with from any pose.
    let (s, text) = rig
        .get_text(&format!("/api/sessions/{id}/calibration.json"))
        .await;
    assert_eq!(s, 200, "{text}");
    let saved: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(saved["format"], "tabletcal-calibration-3d", "{text}");
    let path = crate::console::temp_dir("console-3d").join("calibration.json");
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(&path, &text).unwrap();
    // A point 250 mm in front of the camera is off the screen's plane:
    // refused, then aimed at when extrapolation is allowed.
    let args = [
        "target",
        path.to_str().unwrap(),
        "--uv",
        "320,240",
        "--depth",
        "250",
        "--json",
    ];
    let (code, _) = harness::cli(&args);
    assert_eq!(code, std::process::ExitCode::from(2));
    let (code, out) = harness::cli(&[&args[..], &["--allow-extrapolation"]].concat());
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{out}");
    let t: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(t["area"]["inside"], false, "{out}");
    assert!(
        t["uncertainty"]["with_sighting_mm"].as_f64().unwrap() > 0.0,
        "{out}"
    );
    // The fit is the one `/api/target` aims with, from any image pose: a
    // landmark seen from a pose 40 mm aside and turned 15° is aimed at where
    // the true parameters aim.
    let (s, loaded) = rig.get("/api/target/calibration").await;
    assert_eq!(s, 200, "{loaded}");
    assert_eq!(loaded["model"], "htm3d", "{loaded}");
    assert_eq!(loaded["any_pose"], true, "{loaded}");
    let capture_pose: tabletcal::geometry::DensoPose =
        serde_json::from_value(view["captures"][0]["capture_pose"].clone()).unwrap();
    let elsewhere = tabletcal::geometry::DensoPose {
        x: capture_pose.x + 40.0,
        rz: capture_pose.rz + 15.0,
        ..capture_pose
    };
    let truth = crate::rigid::truth(&rig.cell);
    let l = rig.cell.layout.landmarks[4];
    let seen = truth
        .base_to_camera(&elsewhere)
        .inverse_transform_point(&rig.cell.page_to_base(l.x, l.y));
    let (s, aimed) = rig
        .post(
            "/api/target",
            json!({"camera_point": [seen.x, seen.y, seen.z], "yaw": 30.0,
                   "image_pose": elsewhere.to_array()}),
        )
        .await;
    assert_eq!(s, 200, "{aimed}");
    let down = tabletcal::geometry::DensoPose::downward(0.0, 0.0, 0.0, 30.0);
    let want = truth.hand_pose_for_tip(
        &rig.cell.page_to_base(l.x, l.y),
        [down.rx, down.ry, down.rz],
    );
    let got: tabletcal::geometry::DensoPose =
        serde_json::from_value(aimed["pose"].clone()).unwrap();
    let off = (got.position() - want.position()).norm();
    assert!(
        off < 0.3,
        "aimed {off:.3} mm from the truth's target: {aimed}"
    );
    let (s, refused) = rig
        .post(
            "/api/target",
            json!({"uv": [320.0, 240.0], "depth": 250.0, "hand_z": 100.0}),
        )
        .await;
    assert_eq!(s, 400, "{refused}");
    assert!(
        refused["error"]
            .as_str()
            .unwrap()
            .starts_with("hand_z: a 3-D calibration"),
        "{refused}"
    );
    // The same point off the screen's plane as the command line refused
    // above: 422 from the endpoint, with how far off it lies (the camera
    // sees the screen at about 170 mm, so about 80 mm), then aimed at when
    // extrapolation is allowed.
    let (s, refused) = rig
        .post("/api/target", json!({"uv": [320.0, 240.0], "depth": 250.0}))
        .await;
    assert_eq!(s, 422, "{refused}");
    assert_eq!(refused["kind"], "outside_calibrated_area", "{refused}");
    assert!(
        refused["error"]
            .as_str()
            .unwrap()
            .contains("off the screen's plane"),
        "{refused}"
    );
    let off = refused["distance_mm"].as_f64().unwrap();
    assert!((40.0..120.0).contains(&off), "{refused}");
    let (s, aimed) = rig
        .post(
            "/api/target",
            json!({"uv": [320.0, 240.0], "depth": 250.0, "allow_extrapolation": true}),
        )
        .await;
    assert_eq!(s, 200, "{aimed}");
    assert_eq!(aimed["area"]["inside"], false, "{aimed}");

    // The check aims at every landmark the capture found.
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/check"),
            json!({"settings": {"trials": 1, "safe_height_mm": 3.0, "descent_speed_percent": 0.5}}),
        )
        .await;
    assert_eq!(s, 202, "{v}");
    let targets = v["targets"].as_array().unwrap();
    assert_eq!(targets.len(), rig.cell.layout.len(), "{v}");
    let truth = crate::rigid::truth(&rig.cell);
    let mut worst: f64 = 0.0;
    for (t, l) in targets.iter().zip(&rig.cell.layout.landmarks) {
        assert_eq!(t["landmark_id"], l.id);
        let phi = t["phi_deg"].as_f64().unwrap();
        let down = tabletcal::geometry::DensoPose::downward(0.0, 0.0, 0.0, phi);
        let want = truth.hand_pose_for_tip(
            &rig.cell.page_to_base(l.x, l.y),
            [down.rx, down.ry, down.rz],
        );
        let got = [0, 1].map(|i| t["xy"][i].as_f64().unwrap());
        let off = (got[0] - want.x).hypot(got[1] - want.y);
        let dz = t["contact_z"].as_f64().unwrap() - want.z;
        assert!(
            off < 0.3 && dz.abs() < 0.5,
            "landmark {}: aimed {off:.3} mm off the truth's target, {dz:.3} mm in height",
            l.id
        );
        worst = worst.max(off);
    }
    let done = harness::within(
        Duration::from_secs(90),
        "the check",
        console.until(|e| e["type"] == "check_done"),
    )
    .await;
    let report = &done["report"];
    assert_eq!(report["complete"], true, "{report}");
    let touched: Vec<u64> = report["landmarks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["touched"].as_u64().unwrap())
        .collect();
    assert_eq!(touched, vec![1; rig.cell.layout.len()], "{report}");
    let mean_mm = report["mean_mm"].as_f64().unwrap();
    println!(
        "3-D check from the console: {} landmarks, mean touching error {mean_mm:.3} mm; \
         targets at most {worst:.3} mm from the true parameters'",
        touched.len()
    );
    // Measured 0.011 mm (targets 0.031 mm off the truth's). The bounds here
    // and on the targets allow for the halt's latency on a loaded machine:
    // 0.1 s at the 4 mm/s touch-down leaves each automatic touch's hand
    // 0.4 mm low, ≈ 0.06 mm in x, y through this cell's 8.8° tablet tilt.
    assert!(mean_mm < 0.1, "mean touching error {mean_mm} mm");
    let (_, kept) = rig.get(&format!("/api/sessions/{id}/checks/latest")).await;
    assert_eq!(&kept, report);
}
