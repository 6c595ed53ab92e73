//! Camera sources without a camera: the `exec:` grabber source against fake
//! grabbers (success, time-out, bad output, missing files, failure), the
//! camera check on simulated captures, and `serve --camera realsense` with no
//! camera plugged in (it says so in one sentence and keeps serving).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use harness::within;
use serde_json::{Value, json};
use tabletcal::camera::exec::{ExecSettings, ExecSource};
use tabletcal::camera::{self, CameraError, Frame, FrameSource};
use tabletcal::sim::camera::{DepthHole, SimCameraConfig, render};
use tabletcal::sim::cell::Cell;
use tabletcal::vision::{self, DetectorConfig};

use crate::console::{LIMIT, temp_dir};

/// A capture folder with the simulated camera's frame; the frame.
fn sim_capture(name: &str, config: &SimCameraConfig) -> (PathBuf, Frame) {
    let dir = temp_dir(name);
    let frame = render(&Cell::paper(), config, 3);
    camera::file::save(&frame, &dir).unwrap();
    let loaded = camera::file::load(&dir).unwrap();
    (dir, loaded)
}

/// An executable shell script `name` in `dir` with `body`.
fn script(dir: &Path, name: &str, body: &str) -> String {
    use std::os::unix::fs::PermissionsExt;
    let path = dir.join(name);
    std::fs::write(&path, format!("#!/bin/sh\n{body}\n")).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    path.display().to_string()
}

fn exec(command: &str, timeout: Duration, work: &Path) -> ExecSource {
    ExecSource::new(
        ExecSettings {
            command: command.to_owned(),
            timeout,
        },
        work.to_path_buf(),
    )
    .unwrap()
}

fn grabber_error(source: &mut ExecSource) -> String {
    match source.capture() {
        Err(e @ CameraError::Grabber(_)) => e.to_string(),
        Err(e) => panic!("not a grabber error: {e}"),
        Ok(_) => panic!("the capture succeeded"),
    }
}

#[test]
fn an_exec_grabber_that_writes_a_capture_gives_that_frame_every_time() {
    let (src, frame) = sim_capture("exec-src", &SimCameraConfig::default());
    let dir = temp_dir("exec-ok");
    // The folder comes as the last argument and in TABLETCAL_CAPTURE_DIR.
    let grab = script(
        &dir,
        "grab.sh",
        &format!(
            "[ \"$2\" = \"$TABLETCAL_CAPTURE_DIR\" ] || exit 9\ncp {0}/colour.png {0}/depth.png {0}/camera.json \"$2\"",
            src.display()
        ),
    );
    let mut source = exec(&format!("{grab} --fast"), LIMIT, &dir.join("work"));
    for _ in 0..2 {
        assert_eq!(source.capture().unwrap(), frame);
    }
    assert!(source.describe().contains("grab.sh --fast"));
    // A good capture's folder is not left behind.
    let left: Vec<_> = std::fs::read_dir(dir.join("work")).unwrap().collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn an_exec_grabber_past_its_time_limit_is_stopped_with_what_it_started() {
    let dir = temp_dir("exec-slow");
    let pid_file = dir.join("sleeper.pid");
    let grab = script(
        &dir,
        "slow.sh",
        &format!(
            "echo warming up >&2\nsleep 60 &\necho $! > {}\nwait",
            pid_file.display()
        ),
    );
    let mut source = exec(&grab, Duration::from_millis(500), &dir.join("work"));
    let err = grabber_error(&mut source);
    assert!(err.contains("did not finish within 0.5 s"), "{err}");
    assert!(err.contains("--camera-timeout"), "{err}");
    assert!(err.contains("warming up"), "{err}");
    // The grandchild (`sleep 60`) went with the grabber's process group.
    let pid = std::fs::read_to_string(&pid_file).unwrap();
    let stat = PathBuf::from(format!("/proc/{}/stat", pid.trim()));
    let deadline = std::time::Instant::now() + LIMIT;
    loop {
        let gone = std::fs::read_to_string(&stat)
            .map(|s| s.split_whitespace().nth(2) == Some("Z"))
            .unwrap_or(true);
        if gone {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the grabber's child {} still runs",
            pid.trim()
        );
        std::thread::yield_now();
    }
}

#[test]
fn an_exec_grabber_that_writes_garbage_or_too_little_or_fails_is_named() {
    let (src, _) = sim_capture("exec-src2", &SimCameraConfig::default());
    let dir = temp_dir("exec-bad");
    let work = dir.join("work");

    let garbage = script(
        &dir,
        "garbage.sh",
        &format!(
            "cp {0}/depth.png {0}/camera.json \"$1\"\necho 'not a png' > \"$1/colour.png\"",
            src.display()
        ),
    );
    let err = grabber_error(&mut exec(&garbage, LIMIT, &work));
    assert!(err.contains("does not load"), "{err}");
    assert!(err.contains("colour.png"), "{err}");

    let partial = script(
        &dir,
        "partial.sh",
        &format!("cp {}/colour.png \"$1\"", src.display()),
    );
    let err = grabber_error(&mut exec(&partial, LIMIT, &work));
    assert!(
        err.contains("did not write depth.png, camera.json"),
        "{err}"
    );

    let failing = script(
        &dir,
        "failing.sh",
        "echo 'no camera with serial 42' >&2\nexit 3",
    );
    let err = grabber_error(&mut exec(&failing, LIMIT, &work));
    assert!(err.contains("exit status 3"), "{err}");
    assert!(err.contains("no camera with serial 42"), "{err}");

    let err = grabber_error(&mut exec("/no/such/grabber", LIMIT, &work));
    assert!(err.contains("command not found"), "{err}");
}

#[test]
fn camera_check_passes_a_good_capture_and_saves_it_with_its_overlay() {
    let (src, frame) = sim_capture("check-good", &SimCameraConfig::default());
    let out = temp_dir("check-good-out");
    let camera = format!("files:{}", src.display());
    let out_arg = out.display().to_string();
    let (code, text) = harness::cli(&["camera-check", "--camera", &camera, "--out", &out_arg]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    assert!(
        text.contains("landmarks: 9 of 9 found with depth"),
        "{text}"
    );
    assert!(text.contains("contrast: median"), "{text}");
    assert!(text.contains("verdict: ready"), "{text}");
    assert_eq!(camera::file::load(&out).unwrap().colour, frame.colour);
    let overlay = image::open(out.join("overlay.png")).unwrap();
    assert_eq!(
        (overlay.width(), overlay.height()),
        frame.colour.dimensions()
    );
    assert_ne!(overlay.to_rgb8(), frame.colour, "the detection is drawn");

    let (code, json_text) = harness::cli(&[
        "camera-check",
        "--camera",
        &camera,
        "--out",
        &out_arg,
        "--json",
    ]);
    assert_eq!(code, ExitCode::SUCCESS);
    let v: Value = serde_json::from_str(&json_text).unwrap();
    assert_eq!(
        (v["found"].as_u64(), v["total"].as_u64()),
        (Some(9), Some(9))
    );
    assert_eq!(v["ready"], json!(true));
}

#[test]
fn camera_check_names_the_landmark_without_depth_and_where_depth_is_missing() {
    // Where landmark 5 is, from a clean capture.
    let cell = Cell::paper();
    let clean = render(&cell, &SimCameraConfig::default(), 3);
    let analysis = vision::analyse(&clean, &cell.layout, &DetectorConfig::default());
    let five = analysis.detection().unwrap().get(5).copied().unwrap();
    let config = SimCameraConfig {
        depth_holes: vec![DepthHole {
            u: five.u,
            v: five.v,
            radius_px: 60.0,
        }],
        ..SimCameraConfig::default()
    };
    let (src, _) = sim_capture("check-hole", &config);
    let out = temp_dir("check-hole-out");
    let (code, text) = harness::cli(&[
        "camera-check",
        "--camera",
        &format!("files:{}", src.display()),
        "--out",
        &out.display().to_string(),
    ]);
    assert_eq!(code, ExitCode::from(1), "{text}");
    assert!(text.contains("landmarks: 8 of 9 found"), "{text}");
    assert!(text.contains("landmark 5: depth hole"), "{text}");
    assert!(text.contains("no depth at landmark 5"), "{text}");
    assert!(
        text.contains("verdict: NOT ready: 1 of 9 landmarks not found"),
        "{text}"
    );
    // The hole (radius 60 px) is named by the ninth of the image it is in.
    let line = text.lines().find(|l| l.starts_with("depth:")).unwrap();
    assert!(line.contains('%') && line.contains('('), "{line}");
}

#[test]
fn camera_check_without_a_camera_or_with_a_failing_one_says_so() {
    let (code, _) = harness::cli(&["camera-check"]);
    assert_eq!(code, ExitCode::from(2));
    let (code, text) = harness::cli(&[
        "camera-check",
        "--camera",
        "exec:exit 4",
        "--out",
        &temp_dir("check-fail").display().to_string(),
    ]);
    assert_eq!(code, ExitCode::FAILURE, "{text}");
}

/// What `serve` says about an absent RealSense in this build.
fn expected_absent_camera() -> &'static str {
    if cfg!(feature = "realsense") {
        "no RealSense camera found"
    } else {
        "built without RealSense support"
    }
}

#[tokio::test]
async fn serve_with_no_realsense_plugged_in_says_so_in_one_sentence_and_keeps_serving() {
    let data = temp_dir("serve-norealsense");
    // A robot, so that a capture gets as far as the camera.
    let (robot, _client) = crate::console::sim_robot(&Cell::paper()).await;
    let args = json!([
        "tabletcal",
        "serve",
        "--listen",
        "127.0.0.1:0",
        "--robot",
        robot.local_addr().to_string(),
        "--camera",
        "realsense",
        "--data-dir",
        data.display().to_string(),
    ]);
    let (mut process, mut lines) = crate::sessions::spawn_daemon_child(&args);
    let (base, camera) = within(LIMIT, "the daemon to start", async {
        let mut base = None;
        loop {
            let line = lines.next_line().await.unwrap().expect("the daemon ended");
            if let Some(rest) = line.split("serving on ").nth(1) {
                base = Some(rest.split_whitespace().next().unwrap().to_owned());
            }
            if let Some(rest) = line.trim_start().strip_prefix("camera:") {
                return (
                    base.expect("the address comes first"),
                    rest.trim().to_owned(),
                );
            }
        }
    })
    .await;
    tokio::spawn(async move { while let Ok(Some(_)) = lines.next_line().await {} });
    assert!(camera.starts_with("NOT connected: "), "{camera}");
    assert!(camera.contains(expected_absent_camera()), "{camera}");
    // One sentence: no full stop before its end.
    let sentence = camera.trim_end_matches('.');
    assert!(!sentence.contains(". "), "more than one sentence: {camera}");

    let http = reqwest::Client::new();
    let status: Value = within(LIMIT, "status", async {
        http.get(format!("{base}/api/console/status"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap()
    })
    .await;
    let described = status["camera"].as_str().unwrap();
    assert!(described.contains("not connected"), "{described}");
    let (s, session) = crate::console::post(
        &http,
        &format!("{base}/api/sessions"),
        json!({"label": "no camera"}),
    )
    .await;
    assert_eq!(s, 201, "{session}");
    let id = session["id"].as_str().unwrap();
    let (s, body) = crate::console::post(
        &http,
        &format!("{base}/api/sessions/{id}/capture"),
        json!({}),
    )
    .await;
    assert_eq!(s, 503, "{body}");
    assert!(
        body.to_string().contains(expected_absent_camera()),
        "{body}"
    );
    process.start_kill().unwrap();
    within(LIMIT, "the daemon to stop", process.wait())
        .await
        .unwrap();
}
