//! The simulated cell through the public API and the CLI entry point.

use clap::Parser;
use tabletcal::cli::{Cli, run};
use tabletcal::sim::cell::Cell;

#[test]
fn sim_cell_command_prints_every_landmark() {
    let cli = Cli::try_parse_from(["tabletcal", "sim-cell"]).unwrap();
    let mut out = Vec::new();
    let code = run(cli, &mut out);
    assert_eq!(code, std::process::ExitCode::SUCCESS);
    let text = String::from_utf8(out).unwrap();
    let cell = Cell::paper();
    for l in &cell.layout.landmarks {
        let (u, v, _) = cell.image_of_page_point(l.x, l.y).unwrap();
        let row = format!("{:8} {:8.1} {:8.1} {:8.2} {:8.2}", l.id, l.x, l.y, u, v);
        assert!(text.contains(&row), "missing row {row:?} in\n{text}");
    }
}

#[test]
fn sim_cell_json_is_the_cell() {
    let cli = Cli::try_parse_from(["tabletcal", "sim-cell", "--json"]).unwrap();
    let mut out = Vec::new();
    assert_eq!(run(cli, &mut out), std::process::ExitCode::SUCCESS);
    let cell: Cell = serde_json::from_slice(&out).unwrap();
    assert_eq!(cell, Cell::paper());
}

/// README: the simulated camera renders what the hand camera sees from the
/// arm's pose, so a capture made elsewhere gives the landmarks elsewhere, as
/// on a real cell. A frame rendered with the hand 10 mm along base x from the
/// capture pose shows every landmark where the cell's geometry puts it from
/// there (asserted within 0.3 px), and about 36 px from where it is at
/// the capture pose (10 mm × 617.7 px / 170 mm): a fit from that capture,
/// told it was taken at the capture pose, would aim 10 mm off.
#[tokio::test]
async fn a_frame_taken_away_from_the_capture_pose_sees_the_landmarks_elsewhere() {
    use harness::within;
    use tabletcal::sim::world::{SimWorld, WorldConfig};
    use tabletcal::vision::{DetectorConfig, detect};
    use tokio_util::sync::CancellationToken;

    let cell = Cell::paper();
    let world = within(
        std::time::Duration::from_secs(20),
        "the simulated cell",
        SimWorld::start(WorldConfig::new(cell.clone()), CancellationToken::new()),
    )
    .await
    .unwrap();
    let mut camera = world.camera();
    let moved = tabletcal::geometry::DensoPose {
        x: cell.capture_pose.x + 10.0,
        ..cell.capture_pose
    };
    let frame = camera.render_at(&moved, 0, None);
    let seen = detect(&frame, &cell.layout, &DetectorConfig::default()).unwrap();
    for l in &cell.layout.landmarks {
        let o = seen.get(l.id).expect("every landmark seen");
        let (u, v, _) = cell.image_of_page_point_from(&moved, l.x, l.y).unwrap();
        let (u0, v0, _) = cell.image_of_page_point(l.x, l.y).unwrap();
        let here = (o.u - u).hypot(o.v - v);
        let there = (o.u - u0).hypot(o.v - v0);
        assert!(
            here < 0.3,
            "landmark {}: {here:.3} px from where it is seen from the hand's pose",
            l.id
        );
        assert!(
            (30.0..42.0).contains(&there),
            "landmark {}: {there:.1} px from where the capture pose sees it",
            l.id
        );
    }
    world.shutdown().await;
}

/// README's "one CSS px (0.19 mm): at 17 cm that is about 0.7 of a camera
/// pixel": on the paper's cell, from the capture pose, the image distance
/// between a landmark and the page point one CSS px beside it (along x and
/// along y). 0.19 mm × 617.7 px / 170 mm = 0.69 px at the centre landmark,
/// which lies at 169 mm; the tilted screen spans 155–184 mm over the grid.
#[test]
fn one_css_pixel_is_about_seven_tenths_of_a_camera_pixel() {
    let cell = Cell::paper();
    let centre = cell.layout.landmarks[cell.layout.len() / 2].id;
    let mut all = Vec::new();
    for l in &cell.layout.landmarks {
        let (u, v, _) = cell.image_of_page_point(l.x, l.y).expect("in view");
        for (dx, dy) in [(1.0, 0.0), (0.0, 1.0)] {
            let (u1, v1, _) = cell
                .image_of_page_point(l.x + dx, l.y + dy)
                .expect("in view");
            let px = (u1 - u).hypot(v1 - v);
            all.push(px);
            // Measured 0.683 and 0.694 px at the centre.
            if l.id == centre {
                assert!((0.65..0.75).contains(&px), "the centre: {px:.3} camera px");
            }
        }
    }
    // Measured 0.586–0.811 px over the nine landmarks.
    let (lo, hi) = (
        all.iter().copied().fold(f64::MAX, f64::min),
        all.iter().copied().fold(f64::MIN, f64::max),
    );
    assert!(
        lo > 0.55 && hi < 0.85,
        "one CSS px is {lo:.3}–{hi:.3} camera px"
    );
}
