//! Dataset files through the command line: version 2 (several captures,
//! touches anywhere) recorded from the simulated cell and fitted, version 1
//! read as version 2, and bad version-2 files refused with exit status 2 and
//! one sentence naming the field.

use std::process::ExitCode;

use harness::{cli, fixture};
use tabletcal::calibration::capture_set::CaptureSetPlan;
use tabletcal::cli::EXIT_BAD_INPUT;
use tabletcal::dataset::DatasetV2;
use tabletcal::sim::cell::Cell;
use tabletcal::sim::recording::{
    PlannedTouch, Recorder, RecordingNoise, SURFACE_PRO_7_PAGE, dense_grid, with_layout,
    yaw_touches,
};

/// A capture set of the paper's cell: the capture pose and three more, a 7×5
/// grid with the layout, one touch per landmark and one aimed at nothing.
fn recorded(seed: u64) -> DatasetV2 {
    let cell = Cell::paper();
    let grid =
        dense_grid(&cell, (7, 5), 0.7, 100, SURFACE_PRO_7_PAGE).expect("the grid is in view");
    let mut touches = yaw_touches(&cell.layout);
    touches.push(PlannedTouch {
        aim: tabletcal::dataset::PagePoint { x: 600.0, y: 420.0 },
        landmark: None,
        orientation: [180.0, 0.0, 150.0],
    });
    Recorder {
        captures: CaptureSetPlan::DEFAULT.poses(&cell.capture_pose),
        grid: with_layout(&cell, &grid),
        touches,
        page: SURFACE_PRO_7_PAGE,
        border_px: 8.0,
    }
    .record(&cell, &RecordingNoise::DEFAULT, seed)
    .expect("every capture sees the grid")
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("tabletcal-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn a_recorded_version_2_dataset_fits_with_the_planar_models_on_its_first_capture() {
    let ds = recorded(4);
    assert_eq!(ds.captures.len(), 4);
    assert_eq!(
        ds.tilted_captures(1.0).len(),
        3,
        "the extra captures are tilted"
    );
    let dir = temp_dir("v2");
    let path = dir.join("v2.json");
    std::fs::write(&path, ds.to_json()).unwrap();
    let any = tabletcal::dataset::load_any(&path).unwrap();
    assert_eq!(any.version(), 2);
    assert_eq!(any.to_v2(), ds);
    let (code, text) = cli(&[
        "calibrate",
        path.to_str().unwrap(),
        "--model",
        "htm",
        "--seed",
        "1",
        "--json",
    ]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let residuals = v["runs"][0]["stage1"]["residuals"].as_array().unwrap();
    assert_eq!(
        residuals.len(),
        9,
        "the nine touched landmarks of the first capture"
    );
    let f2 = v["runs"][0]["stage1"]["score"]["f2"].as_f64().unwrap();
    assert!(f2 < 0.5, "a simulated cell fits to its noise: f2 {f2}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_paper_fixture_reads_as_version_1_and_converts_to_one_capture() {
    let any = tabletcal::dataset::load_any(&fixture("sato2023.json")).unwrap();
    assert_eq!(any.version(), 1);
    let v2 = any.to_v2();
    v2.validate().unwrap();
    assert_eq!((v2.captures.len(), v2.touches.len()), (1, 9));
    assert!(v2.touches.iter().all(|t| t.landmark.is_some()));
}

#[test]
fn bad_version_2_datasets_exit_2_with_one_sentence_naming_the_field() {
    let dir = temp_dir("v2-bad");
    let good: serde_json::Value = serde_json::from_str(&recorded(5).to_json()).unwrap();
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(&str, &str, Edit)> = vec![
        (
            "few-landmarks",
            "captures[2].landmarks",
            Box::new(|v| {
                v["captures"][2]["landmarks"]
                    .as_array_mut()
                    .unwrap()
                    .truncate(3);
            }),
        ),
        (
            "off-screen",
            "touches[3].contact",
            Box::new(|v| v["touches"][3]["contact"]["x"] = 2000.0.into()),
        ),
        (
            "one-pose",
            "touches",
            Box::new(|v| {
                let first = v["touches"][0]["hand"].clone();
                for t in v["touches"].as_array_mut().unwrap() {
                    t["hand"] = first.clone();
                }
            }),
        ),
        (
            "version-3",
            "version",
            Box::new(|v| v["version"] = 3.into()),
        ),
    ];
    for (name, field, edit) in cases {
        let mut v = good.clone();
        edit(&mut v);
        let path = dir.join(format!("{name}.json"));
        std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
        let (code, _) = cli(&["calibrate", path.to_str().unwrap(), "--seed", "1"]);
        assert_eq!(code, ExitCode::from(EXIT_BAD_INPUT), "case {name}");
        // What the CLI prints after the file name: one sentence at the field.
        let msg = tabletcal::dataset::load_any(&path).unwrap_err().to_string();
        assert!(
            msg.starts_with(&format!("at {field}: ")),
            "case {name}: {msg}"
        );
        assert!(
            !msg.contains('\n') && !msg.trim_end_matches('.').contains(". "),
            "case {name}: {msg}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// README's "at most 1,000 landmarks": the paper's nine landmarks repeated
/// (fresh ids, the same numbers) to exactly 1,000 read and validate; one more
/// is refused in one sentence naming the field and the limit, and
/// `calibrate` exits 2 on it.
#[test]
fn a_dataset_holds_at_most_a_thousand_landmarks() {
    let dir = temp_dir("v1-landmarks");
    let paper: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("sato2023.json")).unwrap()).unwrap();
    let nine = paper["landmarks"].as_array().unwrap().clone();
    let with = |n: usize| {
        let mut v = paper.clone();
        v["landmarks"] = (0..n)
            .map(|i| {
                let mut l = nine[i % nine.len()].clone();
                l["id"] = i.into();
                l
            })
            .collect::<Vec<_>>()
            .into();
        let path = dir.join(format!("landmarks-{n}.json"));
        std::fs::write(&path, serde_json::to_string(&v).unwrap()).unwrap();
        path
    };
    let fits = tabletcal::dataset::load_any(&with(1000)).expect("1,000 landmarks are allowed");
    assert_eq!(fits.to_v2().touches.len(), 1000);
    let over = with(1001);
    let msg = tabletcal::dataset::load_any(&over).unwrap_err().to_string();
    assert!(
        msg.contains("landmarks") && msg.contains("1001") && msg.contains("(1000)"),
        "{msg}"
    );
    let (code, _) = cli(&["calibrate", over.to_str().unwrap(), "--seed", "1"]);
    assert_eq!(code, ExitCode::from(EXIT_BAD_INPUT));
}
