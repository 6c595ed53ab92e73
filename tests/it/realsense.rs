//! Through librealsense itself (cargo feature `realsense`): synthetic frames
//! are recorded by the SDK's own recorder from a software device
//! (`server/realsense/make_bag.py`) and played back through the SDK's
//! playback device, so stream set-up, depth-to-colour alignment, intrinsics
//! and depth scale all come from librealsense. The capture folder's
//! `camera.json` and depth are checked against what was fed in, with the
//! alignment's geometry (a nearer box shifted by the baseline, its shadow)
//! predicted from the scene; the shipped Python grabber must give the same
//! frame; the camera check finds the landmarks of a simulated tablet view
//! recorded the same way. Needs the SDK: `eval "$(server/realsense/sdk.sh --env)"`.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::sync::OnceLock;

use serde_json::Value;
use tabletcal::camera::exec::{ExecSettings, ExecSource};
use tabletcal::camera::realsense::RealSense;
use tabletcal::camera::realsense_settings::{
    Emitter, Exposure, RealSenseDevice, RealSenseSettings,
};
use tabletcal::camera::{self, CameraError, FrameSource};
use tabletcal::sim::camera::{SimCameraConfig, render};
use tabletcal::sim::cell::Cell;

use crate::console::{LIMIT, temp_dir};

/// The Python with pyrealsense2 (`sdk.sh --env` sets it).
fn python() -> String {
    std::env::var("TABLETCAL_REALSENSE_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn tool(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .join("server/realsense")
        .join(name)
}

fn run_python(args: &[&str]) -> String {
    let out = Command::new(python())
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{}: {e} (set TABLETCAL_REALSENSE_PYTHON)", python()));
    assert!(
        out.status.success(),
        "{} {args:?} failed (is pyrealsense2 installed? eval \"$(server/realsense/sdk.sh --env)\"): {}",
        python(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// The synthetic scene (`make_bag.py --describe`).
fn scene() -> &'static Value {
    static SCENE: OnceLock<Value> = OnceLock::new();
    SCENE.get_or_init(|| {
        serde_json::from_str(&run_python(&[
            tool("make_bag.py").to_str().unwrap(),
            "--describe",
        ]))
        .unwrap()
    })
}

/// The recording of the synthetic scene, made once per test run.
fn recording() -> &'static Path {
    static BAG: OnceLock<PathBuf> = OnceLock::new();
    BAG.get_or_init(|| {
        let bag = temp_dir("rs-bag").join("synthetic.bag");
        run_python(&[
            tool("make_bag.py").to_str().unwrap(),
            bag.to_str().unwrap(),
            "--frames",
            "3",
        ]);
        bag
    })
}

fn playback(bag: &Path) -> RealSenseSettings {
    RealSenseSettings {
        device: RealSenseDevice::Recording(bag.to_path_buf()),
        frame_timeout: LIMIT,
        ..RealSenseSettings::default()
    }
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

/// Where the colour camera sees depth pixel column `x` (its left edge, −0.5)
/// of a surface at `z_mm`: back-projected through the depth intrinsics,
/// moved by the baseline, projected through the colour intrinsics.
fn colour_u(x: f64, z_mm: f64) -> f64 {
    let s = scene();
    let (c, d) = (&s["colour"], &s["depth"]);
    let tx_mm = f(&s["translation_m"][0]) * 1000.0;
    f(&c["fx"]) * ((x - 0.5 - f(&d["ppx"])) / f(&d["fx"]) + tx_mm / z_mm) + f(&c["ppx"])
}

/// Where the colour camera sees depth pixel row `y` (its top edge): the
/// baseline is along x, so rows keep their direction at every depth.
fn colour_v(y: f64) -> f64 {
    let s = scene();
    let (c, d) = (&s["colour"], &s["depth"]);
    f(&c["fy"]) * ((y - 0.5 - f(&d["ppy"])) / f(&d["fy"])) + f(&c["ppy"])
}

/// Checks a capture folder against the scene fed to the recorder.
fn check_against_scene(dir: &Path) {
    let s = scene();
    let camera: Value =
        serde_json::from_slice(&std::fs::read(dir.join("camera.json")).unwrap()).unwrap();
    let k = &camera["intrinsics"];
    assert_eq!(k["width"], s["width"]);
    assert_eq!(k["height"], s["height"]);
    for (ours, fed) in [("fx", "fx"), ("fy", "fy"), ("cx", "ppx"), ("cy", "ppy")] {
        assert_eq!(
            f(&k[ours]),
            f(&s["colour"][fed]),
            "{ours}: the colour stream's"
        );
    }
    let scale = f(&camera["depth_scale_mm"]);
    let fed_scale = f(&s["depth_units_m"]) * 1000.0;
    assert!(
        (scale - fed_scale).abs() < 1e-6,
        "depth scale {scale} mm, fed {fed_scale}"
    );

    let frame = camera::file::load(dir).unwrap();
    let (plane, b) = (f(&s["plane_mm"]), &s["box"]);
    let near = f(&b["mm"]);
    let depth = |u: f64, v: f64| frame.depth_mm(u.round() as u32, v.round() as u32);
    let close = |got: Option<f64>, want: f64, what: &str| {
        let got = got.unwrap_or_else(|| panic!("{what}: no depth"));
        assert!((got - want).abs() < 0.5, "{what}: {got} mm, want {want} mm");
    };
    // The box, shifted by the baseline for its own depth.
    let (left, right) = (colour_u(f(&b["x0"]), near), colour_u(f(&b["x1"]), near));
    let (top, bottom) = (colour_v(f(&b["y0"])), colour_v(f(&b["y1"])));
    let (mid_u, mid_v) = ((left + right) / 2.0, (top + bottom) / 2.0);
    close(depth(mid_u, mid_v), near, "the box's centre");
    close(depth(left + 2.0, mid_v), near, "inside the box's left edge");
    close(
        depth(right - 2.0, mid_v),
        near,
        "inside the box's right edge",
    );
    close(depth(mid_u, top + 2.0), near, "inside the box's top edge");
    close(
        depth(mid_u, bottom - 2.0),
        near,
        "inside the box's bottom edge",
    );
    close(depth(mid_u, top - 3.0), plane, "above the box");
    close(depth(right + 3.0, mid_v), plane, "right of the box");
    close(depth(40.0, 40.0), plane, "the plane");
    close(depth(600.0, 440.0), plane, "the plane");
    // Left of the box the colour camera sees plane that the depth camera's
    // view of it is hidden behind the box: no depth (the shadow).
    let shadow_start = colour_u(f(&b["x0"]), plane);
    assert!(shadow_start + 3.0 < left - 3.0, "the scene has a shadow");
    assert_eq!(
        depth((shadow_start + left) / 2.0, mid_v),
        None,
        "the shadow"
    );
    close(
        depth(shadow_start - 3.0, mid_v),
        plane,
        "left of the shadow",
    );
    // Colour passes through untouched: the generator's gradient.
    for (x, y) in [(0u32, 0u32), (321, 238), (639, 479), (100, 400)] {
        let want = [
            (x * 255 / 639) as u8,
            (y * 255 / 479) as u8,
            ((x + 2 * y) % 256) as u8,
        ];
        assert_eq!(frame.colour.get_pixel(x, y).0, want, "colour at ({x}, {y})");
    }
}

#[test]
fn a_recording_played_through_the_sdk_gives_the_fed_intrinsics_and_aligned_depth_every_time_round()
{
    let mut camera = RealSense::open(&playback(recording())).unwrap();
    assert!(
        camera.describe().contains("tabletcal-synthetic"),
        "{}",
        camera.describe()
    );
    // More captures than the recording's three frame sets: it has played to
    // its end at the recorded rate, and is started again from its first.
    for _ in 0..5 {
        let frame = camera.capture().unwrap();
        let dir = temp_dir("rs-capture");
        camera::file::save(&frame, &dir).unwrap();
        check_against_scene(&dir);
    }
}

#[test]
fn the_shipped_grabber_gives_the_same_frame_through_the_sdk() {
    let bag = recording();
    let mut ours = RealSense::open(&playback(bag)).unwrap();
    let ours = ours.capture().unwrap();
    let command = format!(
        "{} {} --playback {}",
        python(),
        tool("grab.py").display(),
        bag.display()
    );
    let mut grabber = ExecSource::new(
        ExecSettings {
            command,
            timeout: LIMIT,
        },
        temp_dir("rs-grab"),
    )
    .unwrap();
    let theirs = grabber.capture().unwrap();
    let dir = temp_dir("rs-grab-out");
    camera::file::save(&theirs, &dir).unwrap();
    check_against_scene(&dir);
    assert_eq!(theirs.colour, ours.colour);
    assert_eq!(theirs.depth, ours.depth);
    assert_eq!(theirs.intrinsics, ours.intrinsics);
    assert!((theirs.depth_scale_mm - ours.depth_scale_mm).abs() < 1e-9);
}

#[test]
fn camera_check_finds_the_landmarks_of_a_tablet_view_recorded_by_the_sdk() {
    // The simulated camera's view of the paper's tablet page, as the colour stream.
    let cell = Cell::paper();
    let view = render(&cell, &SimCameraConfig::default(), 11);
    assert_eq!(view.colour.dimensions(), (640, 480));
    let dir = temp_dir("rs-view");
    let raw = dir.join("view.rgb");
    std::fs::write(&raw, view.colour.as_raw()).unwrap();
    let bag = dir.join("view.bag");
    run_python(&[
        tool("make_bag.py").to_str().unwrap(),
        bag.to_str().unwrap(),
        "--frames",
        "2",
        "--colour-rgb",
        raw.to_str().unwrap(),
    ]);
    let out = dir.join("check");
    let (code, text) = harness::cli(&[
        "camera-check",
        "--camera",
        &format!("bag:{}", bag.display()),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    assert!(text.contains("tabletcal-synthetic"), "{text}");
    assert!(
        text.contains("fx 615.0 fy 615.5 cx 321.5 cy 238.2"),
        "{text}"
    );
    assert!(
        text.contains("landmarks: 9 of 9 found with depth"),
        "{text}"
    );
    assert!(text.contains("verdict: ready"), "{text}");
    assert_eq!(camera::file::load(&out).unwrap().colour, view.colour);
}

#[test]
fn no_device_a_broken_recording_and_settings_a_recording_cannot_take_are_refused_in_words() {
    // No RealSense is plugged into the machines the tests run on.
    for device in [
        RealSenseDevice::First,
        RealSenseDevice::Serial("817612070123".into()),
    ] {
        let settings = RealSenseSettings {
            device,
            ..RealSenseSettings::default()
        };
        match RealSense::open(&settings) {
            Err(CameraError::NotConnected(e)) => {
                assert!(e.starts_with("no RealSense camera found"), "{e}")
            }
            Err(e) => panic!("not 'not connected': {e}"),
            Ok(c) => panic!("a camera is plugged in: {}", c.describe()),
        }
    }
    let dir = temp_dir("rs-broken");
    let junk = dir.join("junk.bag");
    std::fs::write(&junk, b"not a rosbag").unwrap();
    let err = RealSense::open(&playback(&junk)).unwrap_err().to_string();
    assert!(err.contains("junk.bag"), "{err}");
    let err = RealSense::open(&playback(&dir.join("missing.bag")))
        .unwrap_err()
        .to_string();
    assert!(err.contains("missing.bag"), "{err}");
    let settings = RealSenseSettings {
        exposure: Exposure::Manual(100.0),
        emitter: Emitter::Off,
        ..playback(recording())
    };
    let err = RealSense::open(&settings).unwrap_err().to_string();
    assert!(err.contains("as recorded"), "{err}");
}
