//! The console's guided flow in headless Chromium, through the page's own
//! buttons: the stepper at the top (session → capture → touches →
//! calibrate → check → use) says which steps are done, which is next and
//! why a later one is not yet possible; the sticky status line says what
//! to do next; the fit and the check show as running while they run, the
//! check with its progress (n of N trials) and its button disabled; the
//! fit's one figure, the expected touching error over the area (held-out),
//! is named the same in the calibrate and check steps.

use std::time::Duration;

use harness::browser::Browser;
use serde_json::json;
use tabletcal::devices::default_phi_deg;
use tabletcal::robot::{Robot, Speed};

use crate::console::{Rig, console_page, ready_for_check};
use crate::console_flow::{WAIT, click, fresh_console, screenshot_dir, shoot_steps, text_of};

/// A fit with its quality report, and a check, on two shared cores.
const LONG: Duration = Duration::from_secs(300);

const STATES: &str = "Object.fromEntries([...document.querySelectorAll('#stepper li')]
     .map((l) => [l.dataset.step, l.dataset.state]))";

/// Waits until the stepper shows exactly `want` (step → state); on a
/// timeout, says what it shows instead.
async fn wait_states(b: &mut Browser, want: &[(&str, &str)], limit: Duration) {
    let checks: Vec<String> = want
        .iter()
        .map(|(k, v)| format!("s.{k} === '{v}'"))
        .collect();
    let cond = format!(
        "(() => {{ const s = {STATES}; return Object.keys(s).length === {} && {}; }})()",
        want.len(),
        checks.join(" && ")
    );
    if b.wait_for(&cond, limit).await.is_err() {
        let shown = b.eval(STATES).await.unwrap();
        let line = b.eval(&text_of("next-step")).await.unwrap();
        panic!("the stepper shows {shown} ({line}), not {want:?}");
    }
}

/// The text of step `id`'s box and its title (the longer why).
async fn step_text(b: &mut Browser, id: &str) -> (String, String) {
    let v = b
        .eval(&format!(
            "(() => {{ const a = document.querySelector('#stepper li[data-step={id}] a');
               return [a.textContent, a.title]; }})()"
        ))
        .await
        .unwrap();
    (
        v[0].as_str().unwrap().to_owned(),
        v[1].as_str().unwrap().to_owned(),
    )
}

async fn next_step(b: &mut Browser) -> String {
    let v = b.eval(&text_of("next-step")).await.unwrap();
    v.as_str().unwrap().to_owned()
}

/// Acceptance: the stepper's states change as the flow advances through the
/// buttons (create session → capture → record touches → calibrate →
/// check), a not-yet-possible step says why, and the long steps show as
/// running (the check with n of N trials, its button disabled meanwhile).
#[tokio::test]
async fn the_stepper_follows_the_flow_through_the_buttons() {
    let rig = Rig::start(None).await;
    let mut b = console_page(&rig).await;
    b.wait_for(
        "document.getElementById('dev-robot').textContent === 'robot: connected' && \
         !document.getElementById('jog-btn').hidden",
        WAIT,
    )
    .await
    .unwrap();
    wait_states(
        &mut b,
        &[
            ("sessions", "next"),
            ("capture", "blocked"),
            ("record", "blocked"),
            ("calibrate", "blocked"),
            ("check", "blocked"),
            ("export", "blocked"),
        ],
        WAIT,
    )
    .await;
    let (text, why) = step_text(&mut b, "capture").await;
    assert_eq!(text, "Captureneeds a session");
    assert!(why.contains("open or create a session first"), "{why}");
    assert!(
        next_step(&mut b)
            .await
            .starts_with("Next: session: create a session"),
        "{}",
        next_step(&mut b).await
    );

    click(&mut b, "session-new").await;
    wait_states(
        &mut b,
        &[
            ("sessions", "done"),
            ("capture", "next"),
            ("record", "blocked"),
            ("calibrate", "blocked"),
            ("check", "blocked"),
            ("export", "blocked"),
        ],
        WAIT,
    )
    .await;
    let (text, _) = step_text(&mut b, "record").await;
    assert_eq!(text, "Touchesneeds a usable capture");
    let (text, why) = step_text(&mut b, "calibrate").await;
    assert_eq!(text, "Calibrateneeds 4 touches (0 so far)");
    assert!(why.contains("at least 4 recorded touches"), "{why}");
    assert!(
        next_step(&mut b)
            .await
            .starts_with("Session 001 · Next: capture:")
    );

    click(&mut b, "capture-btn").await;
    wait_states(
        &mut b,
        &[
            ("sessions", "done"),
            ("capture", "done"),
            ("record", "next"),
            ("calibrate", "blocked"),
            ("check", "blocked"),
            ("export", "blocked"),
        ],
        WAIT,
    )
    .await;

    // Every landmark through its row's Select, the simulated Jog and Record.
    let layout = rig.cell.layout.clone();
    for (i, l) in layout.landmarks.iter().enumerate() {
        b.eval(&format!(
            "document.querySelectorAll('#landmarks tbody tr button')[{i}].click()"
        ))
        .await
        .unwrap();
        b.wait_for(
            &format!(
                "{}.startsWith('Landmark {} (m = {i})') && !document.getElementById('record-btn').disabled",
                text_of("active"),
                l.id
            ),
            WAIT,
        )
        .await
        .unwrap();
        click(&mut b, "jog-btn").await;
        b.wait_for(
            &format!("{}.includes('from landmark {}')", text_of("touch"), l.id),
            Duration::from_secs(60),
        )
        .await
        .unwrap();
        click(&mut b, "record-btn").await;
        b.wait_for(
            &format!("{}.startsWith('{} of 9')", text_of("record-count"), i + 1),
            WAIT,
        )
        .await
        .unwrap();
        let (text, _) = step_text(&mut b, "record").await;
        assert_eq!(text, format!("Touches{} of 9 recorded", i + 1));
        if i == 3 {
            // Four touches make a fit possible; the touches are still next.
            wait_states(
                &mut b,
                &[
                    ("sessions", "done"),
                    ("capture", "done"),
                    ("record", "next"),
                    ("calibrate", "ready"),
                    ("check", "blocked"),
                    ("export", "blocked"),
                ],
                WAIT,
            )
            .await;
        }
    }
    wait_states(
        &mut b,
        &[
            ("sessions", "done"),
            ("capture", "done"),
            ("record", "done"),
            ("calibrate", "next"),
            ("check", "blocked"),
            ("export", "blocked"),
        ],
        WAIT,
    )
    .await;
    let (text, why) = step_text(&mut b, "check").await;
    assert_eq!(text, "Checkneeds a calibration");
    assert!(why.contains("calibrate first"), "{why}");

    // Every state the stepper and the check's controls pass through, as the
    // page renders them (no sampling: a mutation observer sees each one).
    b.eval(
        "(() => { window.seen = []; const note = () => { const s = document.querySelector('#stepper');
           const st = (id) => s.querySelector(`li[data-step=${id}]`).dataset.state;
           window.seen.push({ calibrate: st('calibrate'), check: st('check'),
             button: document.getElementById('check-btn').disabled,
             progress: document.getElementById('check-progress-text').textContent,
             line: document.getElementById('next-step').textContent }); };
           new MutationObserver(note).observe(document.getElementById('top'), { subtree: true, childList: true, characterData: true, attributes: true });
           new MutationObserver(note).observe(document.getElementById('check'), { subtree: true, childList: true, characterData: true, attributes: true }); })()",
    )
    .await
    .unwrap();
    click(&mut b, "calibrate-btn").await;
    wait_states(
        &mut b,
        &[
            ("sessions", "done"),
            ("capture", "done"),
            ("record", "done"),
            ("calibrate", "done"),
            ("check", "next"),
            ("export", "ready"),
        ],
        LONG,
    )
    .await;
    let ran = b
        .eval("window.seen.some((s) => s.calibrate === 'running' && s.line.includes('Running: the fit'))")
        .await
        .unwrap();
    assert_eq!(ran, json!(true), "the fit showed as running");
    // The one figure, named the same in the calibrate step and the stepper.
    b.wait_for(
        "document.getElementById('expected-error') !== null && !document.getElementById('expected-headline').hidden",
        LONG,
    )
    .await
    .unwrap();
    let head = b.eval(&text_of("expected-headline")).await.unwrap();
    let head = head.as_str().unwrap();
    assert!(
        head.starts_with("Calibration 1: expected touching error over the area (held-out) "),
        "{head}"
    );
    let (text, why) = step_text(&mut b, "calibrate").await;
    assert!(text.ends_with("mm expected"), "{text}");
    assert_eq!(why, "expected touching error over the area (held-out)");
    // A noise-free cell's fit is not poor: no warning, in either step.
    let quiet = b
        .eval(
            "document.getElementById('fit-warnings') === null && document.getElementById('check-warning').hidden",
        )
        .await
        .unwrap();
    assert_eq!(quiet, json!(true));
    assert!(
        next_step(&mut b)
            .await
            .starts_with("Session 001 · Next: check: press Run check")
    );

    b.eval("document.getElementById('trials').value = '1'")
        .await
        .unwrap();
    click(&mut b, "check-btn").await;
    // A look at the check while it runs, if it still does (no assertion: a
    // fast check may be over by now).
    b.wait_for(
        "!document.getElementById('check-progress').hidden || \
         document.querySelector('#stepper li[data-step=check]').dataset.state === 'done'",
        LONG,
    )
    .await
    .unwrap();
    b.call(
        "Emulation.setDeviceMetricsOverride",
        json!({ "width": 1024, "height": 768, "deviceScaleFactor": 1, "mobile": false }),
    )
    .await
    .unwrap();
    b.eval(
        "(() => { const top = document.getElementById('top').getBoundingClientRect().height;
           const s = document.getElementById('check');
           window.scrollTo(0, s.getBoundingClientRect().top + window.scrollY - top - 8); })()",
    )
    .await
    .unwrap();
    let shot = b.screenshot().await.unwrap();
    shot.save(screenshot_dir().join("console-check-running-1024x768.png"))
        .unwrap();
    wait_states(
        &mut b,
        &[
            ("sessions", "done"),
            ("capture", "done"),
            ("record", "done"),
            ("calibrate", "done"),
            ("check", "done"),
            ("export", "next"),
        ],
        LONG,
    )
    .await;
    let seen = b
        .eval("window.seen.filter((s) => s.check === 'running')")
        .await
        .unwrap();
    let seen = seen.as_array().unwrap();
    assert!(!seen.is_empty(), "the check showed as running");
    assert!(
        seen.iter().all(|s| s["button"] == json!(true)),
        "Run check stays disabled while the check runs: {seen:?}"
    );
    for n in 1..9 {
        let want = format!("{n} of 9 trials");
        assert!(
            seen.iter().any(|s| s["progress"]
                .as_str()
                .unwrap()
                .starts_with(&format!("{want}, about "))
                && s["line"].as_str().unwrap().contains(&want)),
            "the check's progress said {want} in its panel and the status line: {seen:?}"
        );
    }
    let result = b.eval(&text_of("check-result")).await.unwrap();
    let result = result.as_str().unwrap();
    assert!(
        result.contains("the fit's expected touching error over the area (held-out) "),
        "{result}"
    );
    let (text, _) = step_text(&mut b, "check").await;
    assert!(
        text.starts_with("Check") && text.ends_with("mm measured"),
        "{text}"
    );
    assert!(
        next_step(&mut b)
            .await
            .starts_with("Session 001 · Next: use: download calibration.json"),
        "{}",
        next_step(&mut b).await
    );
    // The report to keep: a link in the calibrate and export steps.
    let links = b
        .eval(
            "[document.getElementById('calibrate-report').href, document.getElementById('export-report').href]",
        )
        .await
        .unwrap();
    assert!(
        links[0]
            .as_str()
            .unwrap()
            .ends_with("/api/sessions/001/calibrations/1/report.html")
            && links[1]
                .as_str()
                .unwrap()
                .ends_with("/api/sessions/001/calibrations/latest/report.html"),
        "{links}"
    );
    let button = b
        .eval("document.getElementById('check-btn').disabled")
        .await
        .unwrap();
    assert_eq!(button, json!(false));
    shoot_steps(&mut b, "flow-done").await;
    b.close().await.unwrap();
}

/// How far the tablet is knocked mid-record, mm.
const KNOCK_MM: f64 = 8.0;

/// Acceptance: a poor fit is said before it is trusted. The tablet is
/// knocked 8 mm along the base's x between the fifth and the sixth touch
/// (the operator touches the landmarks where they now are), so the touches
/// disagree with the capture; after the fit the calibrate step, the
/// stepper and the check step (before Run check) all warn, and the report
/// to keep lists the warnings.
#[tokio::test]
async fn a_poor_fit_is_warned_about_in_the_calibrate_and_check_steps() {
    let rig = Rig::start(None).await;
    let mut console = rig.console().await;
    let id = rig.session_with_capture().await;
    let layout = rig.cell.layout.clone();
    // The cell as it is after the knock, to touch the landmarks where they
    // now are.
    let mut knocked = rig.cell.clone();
    knocked.base_to_tablet.x += KNOCK_MM;
    let n = layout.len();
    for (m, l) in layout.landmarks.iter().enumerate() {
        if m == 5 {
            rig.world.move_tablet(KNOCK_MM, 0.0);
        }
        let cell = if m < 5 { &rig.cell } else { &knocked };
        let at = |h: f64| cell.hand_pose_touching(l.x, l.y, default_phi_deg(m, n), h);
        let (s, v) = rig
            .post(
                &format!("/api/sessions/{id}/landmark"),
                json!({"landmark_id": l.id}),
            )
            .await;
        assert_eq!(s, 200, "{v}");
        rig.robot
            .move_to(at(2.0), Speed::percent(20.0).unwrap())
            .await
            .unwrap();
        rig.robot
            .move_to(at(-0.02), Speed::percent(1.0).unwrap())
            .await
            .unwrap();
        console
            .until(|e| e["type"] == "touch" && e["touch"]["delta"]["landmark_id"] == l.id)
            .await;
        let (s, v) = rig
            .post(
                &format!("/api/sessions/{id}/record"),
                json!({"landmark_id": l.id}),
            )
            .await;
        assert_eq!(s, 200, "record {}: {v}", l.id);
        rig.robot
            .move_to(at(5.0), Speed::percent(20.0).unwrap())
            .await
            .unwrap();
    }
    let fit = rig.calibrate(&id).await;
    let warnings = fit["quality"]["fit_warnings"].as_array().unwrap().clone();
    println!(
        "tablet knocked mid-record: expected {:.3} mm, in-sample {:.3} mm; {warnings:?}",
        fit["quality"]["expected_mm"].as_f64().unwrap(),
        fit["quality"]["in_sample_mm"].as_f64().unwrap()
    );
    assert!(!warnings.is_empty(), "{}", fit["quality"]);

    let mut b = console_page(&rig).await;
    b.wait_for(
        "document.querySelectorAll('#fit-warnings li').length > 0 && \
         !document.getElementById('check-warning').hidden && \
         document.querySelector('#stepper li[data-step=calibrate]').dataset.warn === 'true'",
        WAIT,
    )
    .await
    .unwrap();
    let shown = b
        .eval("[...document.querySelectorAll('#fit-warnings li')].map((l) => l.textContent)")
        .await
        .unwrap();
    assert_eq!(shown, json!(warnings));
    let head = b.eval(&text_of("expected-headline")).await.unwrap();
    assert!(
        head.as_str()
            .unwrap()
            .ends_with("poor fit: see the warnings in its quality report"),
        "{head}"
    );
    let before = b.eval(&text_of("check-warning")).await.unwrap();
    let before = before.as_str().unwrap();
    assert!(
        before.starts_with("Calibration 1 is a poor fit:")
            && before.contains(warnings[0].as_str().unwrap()),
        "{before}"
    );
    let (text, why) = step_text(&mut b, "calibrate").await;
    assert!(text.starts_with("Calibratepoor fit: "), "{text}");
    assert!(why.contains(warnings[0].as_str().unwrap()), "{why}");
    shoot_steps(&mut b, "poor-fit").await;
    b.close().await.unwrap();

    let (s, html) = rig
        .get_text(&format!(
            "/api/sessions/{id}/calibrations/latest/report.html"
        ))
        .await;
    assert_eq!(s, 200);
    assert!(html.contains("<ul class=\"warn\" id=\"warnings\">"));
    for w in &warnings {
        let w = w.as_str().unwrap().replace('>', "&gt;");
        assert!(html.contains(&w), "the report lacks {w}");
    }
}

/// A check this page did not start (another console, or the page reloaded
/// meanwhile) shows as running from its trials alone: the stepper, the
/// status line and the check's panel count them, Run check stays disabled
/// until it ends, and then the step is done.
#[tokio::test]
async fn a_check_started_elsewhere_shows_as_running_from_its_trials() {
    let rig = Rig::start(None).await;
    let (id, _console) = ready_for_check(&rig).await;
    let mut b = console_page(&rig).await;
    b.wait_for(
        "document.querySelector('#stepper li[data-step=check]')?.dataset.state === 'next'",
        WAIT,
    )
    .await
    .unwrap();
    b.eval(
        "(() => { window.seen = []; const note = () => window.seen.push({
             check: document.querySelector('#stepper li[data-step=check]').dataset.state,
             short: document.querySelector('#stepper li[data-step=check] span').textContent,
             button: document.getElementById('check-btn').disabled,
             progress: document.getElementById('check-progress-text').textContent });
           new MutationObserver(note).observe(document.body, { subtree: true, childList: true, characterData: true, attributes: true }); })()",
    )
    .await
    .unwrap();
    let (s, v) = rig
        .post(
            &format!("/api/sessions/{id}/check"),
            json!({"settings": {"trials": 1, "safe_height_mm": 3.0}}),
        )
        .await;
    assert_eq!(s, 202, "{v}");
    b.wait_for(
        "document.querySelector('#stepper li[data-step=check]').dataset.state === 'done' && \
         !document.getElementById('check-btn').disabled",
        LONG,
    )
    .await
    .unwrap();
    let seen = b
        .eval("window.seen.filter((s) => s.check === 'running')")
        .await
        .unwrap();
    let seen = seen.as_array().unwrap();
    assert!(!seen.is_empty(), "the check showed as running");
    assert!(seen.iter().all(|s| s["button"] == json!(true)), "{seen:?}");
    for n in 1..=9 {
        let want = format!("{n} trials so far");
        assert!(
            seen.iter()
                .any(|s| s["short"] == json!(want) && s["progress"] == json!(want)),
            "{want}: {seen:?}"
        );
    }
    b.close().await.unwrap();
}

/// A fit refused at once (the session has no capture) keeps its refusal in
/// the calibrate panel when the fit's job events reach the page only after
/// the answer (on a busy machine they can: they come over the WebSocket,
/// the answer over HTTP): the events name this page, so they are not taken
/// for another console's fit, whose end would clear the panel. The same
/// events naming another page still show that console's fit, and its end
/// clears the panel.
#[tokio::test]
async fn a_refused_fits_late_job_events_leave_the_refusal_in_place() {
    let rig = Rig::start(None).await;
    let mut b = fresh_console(&rig).await;
    click(&mut b, "session-new").await;
    b.wait_for(
        "document.getElementById('session-list').value !== '' && \
         document.getElementById('record-count').textContent.startsWith('0 of')",
        WAIT,
    )
    .await
    .unwrap();
    click(&mut b, "calibrate-btn").await;
    let refusal = "no usable capture yet: take one in the capture step";
    b.wait_for(
        &format!(
            "document.querySelector('#calibrate .note').className === 'note bad' && \
             document.querySelector('#calibrate .note').textContent.startsWith({})",
            json!(refusal)
        ),
        WAIT,
    )
    .await
    .unwrap();
    // The page's own modules (the same instances main.js imported): the job's
    // two events, delivered now, after the answer.
    let deliver = |console: &str| {
        format!(
            "(async () => {{ const api = await import('/console/api.js');
               const panel = () => ({{ kind: document.querySelector('#calibrate .note').className,
                 text: document.querySelector('#calibrate .note').textContent,
                 button: document.getElementById('calibrate-btn').disabled }});
               api.emit({{ type: 'job', job: 'calibrating', console: {console} }});
               const running = panel();
               api.emit({{ type: 'job', job: null, console: null }});
               return {{ running, ended: panel() }}; }})()"
        )
    };
    let own = b.eval(&deliver("api.CONSOLE_ID")).await.unwrap();
    for at in ["running", "ended"] {
        assert_eq!(own[at]["kind"], json!("note bad"), "{at}: {own}");
        assert!(
            own[at]["text"].as_str().unwrap().starts_with(refusal),
            "{at}: {own}"
        );
        assert_eq!(own[at]["button"], json!(false), "{at}: {own}");
    }
    let other = b.eval(&deliver("api.CONSOLE_ID + 1")).await.unwrap();
    assert_eq!(other["running"]["kind"], json!("note busy"), "{other}");
    assert!(
        other["running"]["text"]
            .as_str()
            .unwrap()
            .contains("another console"),
        "{other}"
    );
    assert_eq!(other["running"]["button"], json!(true), "{other}");
    assert_eq!(other["ended"]["kind"], json!("note"), "{other}");
    assert_eq!(other["ended"]["text"], json!(""), "{other}");
    assert_eq!(other["ended"]["button"], json!(false), "{other}");
    b.close().await.unwrap();
}

/// A fit this page did not start (another console's, or the page reloaded
/// meanwhile) shows as running: the stepper and the calibrate panel say so
/// and Calibrate waits until it ends; then the step is done.
#[tokio::test]
async fn a_fit_started_elsewhere_shows_as_running_and_calibrate_waits() {
    let rig = Rig::start(None).await;
    let mut console = rig.console().await;
    let id = rig.session_with_capture().await;
    rig.record_all(&id, &mut console).await;
    let mut b = console_page(&rig).await;
    b.wait_for(
        "document.querySelector('#stepper li[data-step=calibrate]')?.dataset.state === 'next'",
        WAIT,
    )
    .await
    .unwrap();
    b.eval(
        "(() => { window.seen = []; const note = () => window.seen.push({
             step: document.querySelector('#stepper li[data-step=calibrate]').dataset.state,
             button: document.getElementById('calibrate-btn').disabled,
             status: document.querySelector('#calibrate .note').textContent });
           new MutationObserver(note).observe(document.body, { subtree: true, childList: true, characterData: true, attributes: true }); })()",
    )
    .await
    .unwrap();
    // While it runs, the picture (the calibrate step under the sticky header).
    let shoot = async {
        b.wait_for(
            "document.querySelector('#stepper li[data-step=calibrate]').dataset.state === 'running'",
            LONG,
        )
        .await
        .unwrap();
        b.eval(
            "(() => { const top = document.getElementById('top').getBoundingClientRect().height;
               const s = document.getElementById('calibrate');
               window.scrollTo(0, s.getBoundingClientRect().top + window.scrollY - top - 8); })()",
        )
        .await
        .unwrap();
        let shot = b.screenshot().await.unwrap();
        shot.save(screenshot_dir().join("console-fit-elsewhere-running.png"))
            .unwrap();
    };
    tokio::join!(rig.calibrate(&id), shoot);
    b.wait_for(
        "document.querySelector('#stepper li[data-step=calibrate]').dataset.state === 'done' && \
         !document.getElementById('calibrate-btn').disabled",
        LONG,
    )
    .await
    .unwrap();
    let seen = b
        .eval("window.seen.filter((s) => s.step === 'running')")
        .await
        .unwrap();
    let seen = seen.as_array().unwrap();
    assert!(!seen.is_empty(), "the fit showed as running");
    assert!(seen.iter().all(|s| s["button"] == json!(true)), "{seen:?}");
    assert!(
        seen.iter()
            .any(|s| s["status"].as_str().unwrap().contains("another console")),
        "{seen:?}"
    );
    b.close().await.unwrap();
}
