//! Issue 15, the robot collects the touches itself: the pen's hover through
//! the real tablet protocol (the simulated tablet and its digitiser on a
//! daemon's WebSocket), and the automatic collection on the simulated cell
//! (b-CAP to the simulated controller, the motion guard, the daemon's tablet
//! hub).

use std::sync::Arc;
use std::time::Duration;

use harness::daemon::TestDaemon;
use harness::within;
use protocol::bcap::message::fid;
use protocol::tablet::{DaemonMessage, ErrorCode, PageMessage, Phase};
use tabletcal::autotouch::driver::{self, RunConfig, RunError, RunEvent, Start};
use tabletcal::autotouch::plan::PageBox;
use tabletcal::daemon::Config;
use tabletcal::robot::{MotionGuard, Robot, Speed};
use tabletcal::sim::cell::Cell;
use tabletcal::sim::controller::SimEventKind;
use tabletcal::sim::noise::NoiseConfig;
use tabletcal::sim::recording::{SURFACE_PRO_7_PAGE, view_box};
use tabletcal::sim::tablet::SimTablet;
use tabletcal::sim::world::{SimWorld, WorldConfig};
use tokio_util::sync::CancellationToken;

const LIMIT: Duration = Duration::from_secs(10);
/// A whole (short) run, or a point in one: descents are slow in real time.
const RUN_LIMIT: Duration = Duration::from_secs(120);

#[tokio::test]
async fn a_hovering_pen_is_seen_until_it_leaves_touches_or_its_tablet_goes() {
    let d = TestDaemon::start(Config::default()).await.unwrap();
    let mut t = within(
        LIMIT,
        "the tablet",
        SimTablet::connect(&d.ws("/ws/tablet"), SimTablet::surface_pro_7_hello()),
    )
    .await
    .unwrap();
    let mut hover = d.hub.watch_hover();
    assert_eq!(*hover.borrow_and_update(), None);

    t.hover(Some((600.5, 300.25))).await.unwrap();
    let seen = within(LIMIT, "the hover", hover.wait_for(Option::is_some))
        .await
        .unwrap()
        .expect("in range");
    assert_eq!((seen.point.x, seen.point.y), (600.5, 300.25));
    assert_eq!(seen.point.pressure, 0.0);
    assert_eq!(seen.tablet_id, t.welcome().tablet_id);

    t.hover(None).await.unwrap();
    within(LIMIT, "out of range", hover.wait_for(Option::is_none))
        .await
        .unwrap();

    // A touch ends the hover.
    t.hover(Some((10.0, 20.0))).await.unwrap();
    within(LIMIT, "the hover", hover.wait_for(Option::is_some))
        .await
        .unwrap();
    d.hub.set_phase(Phase::Touch);
    within(LIMIT, "the ack", t.touch(10.0, 20.0)).await.unwrap();
    assert_eq!(*hover.borrow_and_update(), None);

    // An implausible position is refused by name, and changes nothing.
    t.send_text(
        r#"{"type":"hover","pointer_type":"pen","point":{"x":1e9,"y":2,"pressure":0,"timestamp_ms":1}}"#,
    )
    .await
    .unwrap();
    let e = within(
        LIMIT,
        "the refusal",
        t.recv_until("an error", |m| matches!(m, DaemonMessage::Error(_))),
    )
    .await
    .unwrap();
    let DaemonMessage::Error(e) = e else {
        unreachable!()
    };
    assert_eq!(e.code, ErrorCode::Malformed);
    assert!(e.message.contains("hover.point.x"), "{}", e.message);
    assert_eq!(*hover.borrow_and_update(), None);

    // A lost tablet takes its hover with it.
    t.hover(Some((30.0, 40.0))).await.unwrap();
    within(LIMIT, "the hover", hover.wait_for(Option::is_some))
        .await
        .unwrap();
    t.close().await.unwrap();
    within(LIMIT, "the hover to end", hover.wait_for(Option::is_none))
        .await
        .unwrap();
    let _ = PageMessage::decode(include_str!("../../fixtures/tablet/hover.json")).unwrap();
}

#[tokio::test]
async fn the_simulated_pen_hovers_within_its_range_and_touches_on_the_glass() {
    let cell = Cell::paper();
    let shutdown = CancellationToken::new();
    let world = SimWorld::start(
        WorldConfig {
            noise: NoiseConfig::none(),
            max_speed_mm_s: 1000.0,
            ..WorldConfig::new(cell.clone())
        },
        shutdown.child_token(),
    )
    .await
    .unwrap();
    let d = TestDaemon::start(Config::default()).await.unwrap();
    d.hub.set_phase(Phase::Touch);
    within(
        LIMIT,
        "the tablet",
        world.attach_tablet(&d.ws("/ws/tablet")),
    )
    .await
    .unwrap();
    let robot = world.robot();
    let fast = Speed::percent(50.0).unwrap();
    let mut hover = d.hub.watch_hover();
    let mut touches = d.hub.subscribe();
    let (x, y) = (500.0, 400.0);

    // 15 mm above the glass: out of range.
    let at = |h: f64| cell.hand_pose_touching(x, y, 30.0, h);
    within(LIMIT, "the move", robot.move_to(at(15.0), fast))
        .await
        .unwrap();
    assert_eq!(*hover.borrow_and_update(), None);
    // 6 mm: in range, right above the point.
    within(LIMIT, "the move", robot.move_to(at(6.0), fast))
        .await
        .unwrap();
    let h = within(LIMIT, "the hover", hover.wait_for(Option::is_some))
        .await
        .unwrap()
        .expect("in range");
    assert!(
        (h.point.x - x).abs() < 1e-6 && (h.point.y - y).abs() < 1e-6,
        "{h:?}"
    );
    // Back up to 12 mm: out of range again.
    within(LIMIT, "the move", robot.move_to(at(12.0), fast))
        .await
        .unwrap();
    within(LIMIT, "out of range", hover.wait_for(Option::is_none))
        .await
        .unwrap();
    // Down onto the glass: a contact at the point, no hover.
    within(LIMIT, "the move", robot.move_to(at(-0.5), fast))
        .await
        .unwrap();
    let touch = within(LIMIT, "the contact", touches.recv()).await.unwrap();
    assert!((touch.contact.x - x).abs() < 1e-6 && (touch.contact.y - y).abs() < 1e-6);
    assert_eq!(*hover.borrow_and_update(), None);
    world.shutdown().await;
}

/// A simulated cell with a daemon, its tablet attached, and the guarded arm.
struct Cellrig {
    world: SimWorld,
    daemon: TestDaemon,
    robot: Arc<dyn Robot>,
}

const RIG_MAX_MM_S: f64 = 1000.0;

async fn cellrig(cell: Cell, noise: NoiseConfig) -> Cellrig {
    cellrig_in(WorldConfig {
        noise,
        // A fast arm for travel; the descents stay slow in mm/s.
        max_speed_mm_s: RIG_MAX_MM_S,
        ..WorldConfig::new(cell)
    })
    .await
}

/// [`cellrig`] for any world configuration.
async fn cellrig_in(config: WorldConfig) -> Cellrig {
    let cell = config.cell.clone();
    let world = SimWorld::start(config, CancellationToken::new())
        .await
        .unwrap();
    let daemon = TestDaemon::start(Config {
        layout: cell.layout.clone(),
        screen: cell.screen,
        ..Config::default()
    })
    .await
    .unwrap();
    daemon.hub.set_phase(Phase::Touch);
    within(
        LIMIT,
        "the tablet",
        world.attach_tablet(&daemon.ws("/ws/tablet")),
    )
    .await
    .unwrap();
    let robot: Arc<dyn Robot> = Arc::new(MotionGuard::new(
        world.robot(),
        world.workspace(),
        Speed::percent(100.0).unwrap(),
    ));
    Cellrig {
        world,
        daemon,
        robot,
    }
}

/// The run's settings on `cell`: the pen length given `pen_error_mm` wrong,
/// `n` touches over the area the capture pose sees.
fn run_config(cell: &Cell, pen_error_mm: f64, n: usize) -> RunConfig {
    let ([x0, x1], [y0, y1]) =
        view_box(cell, &cell.capture_pose, 0.7, SURFACE_PRO_7_PAGE).expect("in view");
    let mut c = RunConfig::new(
        Start::PenLength {
            length_mm: cell.pen_tip[2] + pen_error_mm,
            sigma_mm: 20.0,
        },
        cell.capture_pose,
        cell.screen.mm_per_css_px(),
        [SURFACE_PRO_7_PAGE.width, SURFACE_PRO_7_PAGE.height],
        PageBox {
            x: [x0, x1],
            y: [y0, y1],
        },
        RIG_MAX_MM_S,
    );
    c.plan.touches = n;
    c.screen_distance_mm = Some(170.0);
    c
}

#[tokio::test]
async fn the_arm_finds_the_screen_and_collects_touches_with_a_pen_20_mm_wrong() {
    let cell = Cell::paper();
    let rig = cellrig(cell.clone(), NoiseConfig::default()).await;
    let config = run_config(&cell, 20.0, 6);
    let stop = CancellationToken::new();
    let mut events = Vec::new();
    let report = within(
        RUN_LIMIT,
        "the run",
        driver::run(rig.robot.clone(), &rig.daemon.hub, &config, &stop, |e| {
            events.push(e.clone());
            Ok(())
        }),
    )
    .await
    .expect("the run finishes");
    assert_eq!(report.missed, 0, "{events:?}");
    assert_eq!(report.touches.len(), 4 + 6);
    // Each touch's hand pose really had the pen on the glass at its contact.
    for t in &report.touches {
        let hand = rig.world.arm().physical(&t.hand);
        let s = cell.base_to_page(&cell.pen_tip_in_base(&hand));
        assert!(s.height.abs() < 0.3, "{t:?}: {s:?}");
        let k = cell.screen.mm_per_css_px();
        assert!(
            k * (s.x - t.contact[0]).hypot(s.y - t.contact[1]) < 1.0,
            "{t:?}: {s:?}"
        );
    }
    // The collection's touches land near their aims (the estimate is good).
    for t in report.touches.iter().filter(|t| !t.bootstrap) {
        let miss = (t.contact[0] - t.aim.page[0]).hypot(t.contact[1] - t.aim.page[1]);
        assert!(miss < 10.0, "{t:?}");
    }
    let e = &report.estimate;
    assert!((e.pen_tip.x - cell.pen_tip[0]).abs() < 1.0, "{e:?}");
    assert!((e.pen_tip.y - cell.pen_tip[1]).abs() < 1.0, "{e:?}");
    // Progress: one event per touch, counting up to the plan's size.
    let done: Vec<usize> = events
        .iter()
        .filter_map(|e| match e {
            RunEvent::Touch { done, of, .. } => Some(*done * 100 + *of),
            _ => None,
        })
        .collect();
    assert_eq!(done, (1..=10).map(|d| d * 100 + 10).collect::<Vec<_>>());
    eprintln!(
        "{} touches in {:.1} s, {:.2} s per collected touch (arm at {RIG_MAX_MM_S} mm/s)",
        report.touches.len(),
        report.elapsed_s,
        report.per_touch_s
    );
    rig.world.shutdown().await;
}

/// The controller's log after `since`: the functions received, in order.
fn received_after(world: &SimWorld, since: std::time::Instant) -> Vec<i32> {
    world
        .controller()
        .events()
        .into_iter()
        .filter(|e| e.at >= since && e.kind == SimEventKind::Received)
        .map(|e| e.function)
        .collect()
}

#[tokio::test]
async fn a_tablet_lost_mid_descent_halts_the_arm_and_stops_the_run() {
    let cell = Cell::paper();
    let rig = cellrig(cell.clone(), NoiseConfig::none()).await;
    // A passive pen: the first descent is slow all the way, long enough to
    // lose the tablet in the middle of it.
    let mut config = run_config(&cell, 20.0, 3);
    config.hover = false;
    let stop = CancellationToken::new();
    let start_z = cell.capture_pose.z;
    let world = &rig.world;
    let pull = async {
        // Once the arm is well into the descent, the tablet goes.
        let mut poses = world.controller().pose_watch();
        within(
            RUN_LIMIT,
            "the descent",
            poses.wait_for(|p| p.z < start_z - 20.0),
        )
        .await
        .unwrap();
        world.detach_tablet();
    };
    let (result, ()) = tokio::join!(
        within(
            RUN_LIMIT,
            "the run",
            driver::run(rig.robot.clone(), &rig.daemon.hub, &config, &stop, |_| Ok(
                ()
            )),
        ),
        pull
    );
    let err = result.expect_err("the run stops");
    assert!(matches!(err, RunError::TabletLost), "{err}");
    assert!(err.to_string().contains("halted"), "{err}");
    let halted_at = std::time::Instant::now();
    assert!(!rig.world.controller().is_moving(), "the arm was halted");
    assert!(
        rig.world.controller().requests_received(fid::ROBOT_HALT) >= 1,
        "a halt was sent"
    );
    // It stopped above the glass, and nothing moves it afterwards.
    let hand = rig.world.arm().pose();
    let s = cell.base_to_page(&cell.pen_tip_in_base(&hand));
    assert!(s.height > 0.0, "{s:?}");
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(!received_after(&rig.world, halted_at).contains(&fid::ROBOT_MOVE));
    rig.world.shutdown().await;
}

#[tokio::test]
async fn a_descent_that_meets_nothing_lifts_reports_and_is_replanned() {
    let cell = Cell::paper();
    let rig = cellrig(cell.clone(), NoiseConfig::none()).await;
    let config = run_config(&cell, 20.0, 5);
    let stop = CancellationToken::new();
    let mut events: Vec<RunEvent> = Vec::new();
    let world = &rig.world;
    let [px, py, pz] = cell.pen_tip;
    let report = within(
        RUN_LIMIT,
        "the run",
        driver::run(rig.robot.clone(), &rig.daemon.hub, &config, &stop, |e| {
            // Two touches after the bootstrap the pen slips 10 mm up its
            // holder: the next descent, sized for the pen as learnt (a few
            // mm below the glass at most by then), ends above the glass.
            // The operator pushes it back at the report.
            if matches!(e, RunEvent::Touch { done: 6, .. }) {
                world.change_pen([px, py, pz - 10.0]);
            }
            if matches!(e, RunEvent::Missed { .. }) {
                world.change_pen([px, py, pz]);
            }
            events.push(e.clone());
            Ok(())
        }),
    )
    .await
    .expect("the run goes on");
    let misses: Vec<&RunEvent> = events
        .iter()
        .filter(|e| matches!(e, RunEvent::Missed { .. }))
        .collect();
    assert_eq!(misses.len(), 1, "{events:?}");
    assert_eq!(report.missed, 1);
    // Reported as retried, and the retry touched: every planned touch is in.
    let RunEvent::Missed { aim, retried, .. } = misses[0] else {
        unreachable!()
    };
    assert!(retried, "{events:?}");
    assert_eq!(report.touches.len(), 4 + 5, "{events:?}");
    let last = report.touches.last().unwrap();
    assert_eq!(last.aim, *aim, "the missed aim is touched last");
    assert!(report.dropped.is_empty(), "{events:?}");
    // The arm ends clear of the glass (each descent lifted).
    let hand = rig.world.arm().pose();
    let s = rig
        .world
        .truth()
        .base_to_page(&rig.world.truth().pen_tip_in_base(&hand));
    assert!(s.height > 1.0, "{s:?}");
    rig.world.shutdown().await;
}

#[tokio::test]
async fn a_contact_made_with_the_pen_pulled_out_is_left_out_and_the_run_goes_on() {
    let cell = Cell::paper();
    let rig = cellrig(cell.clone(), NoiseConfig::default()).await;
    let config = run_config(&cell, 20.0, 10);
    let stop = CancellationToken::new();
    let mut events: Vec<RunEvent> = Vec::new();
    let world = &rig.world;
    let [px, py, pz] = cell.pen_tip;
    let report = within(
        RUN_LIMIT,
        "the run",
        driver::run(rig.robot.clone(), &rig.daemon.hub, &config, &stop, |e| {
            // For touch 11 only, the pen sticks out 2 mm further: the arm
            // halts on a contact 2 mm early, a hand pose that disagrees with
            // every other touch.
            if matches!(e, RunEvent::Touch { done: 10, .. }) {
                world.change_pen([px, py, pz + 2.0]);
            }
            if matches!(e, RunEvent::Touch { done: 11, .. }) {
                world.change_pen([px, py, pz]);
            }
            events.push(e.clone());
            Ok(())
        }),
    )
    .await
    .expect("the run goes on");
    let dropped: Vec<(usize, f64)> = events
        .iter()
        .filter_map(|e| match e {
            RunEvent::Dropped { n, misfit_mm } => Some((*n, *misfit_mm)),
            _ => None,
        })
        .collect();
    assert_eq!(dropped.len(), 1, "{events:?}");
    assert_eq!(dropped[0].0, 11);
    assert!(dropped[0].1 > 1.0, "{dropped:?}");
    assert_eq!(report.dropped, [11]);
    // Recorded all the same, and the fit without it is the truth.
    assert_eq!(report.touches.len(), 14);
    let e = &report.estimate;
    assert_eq!(e.touches, 13);
    assert!(e.rms_mm < 0.1, "{e:?}");
    for i in 0..3 {
        assert!((e.pen_tip[i] - cell.pen_tip[i]).abs() < 0.3, "{e:?}");
    }
    // The touches after it landed where they were aimed.
    for t in report.touches.iter().filter(|t| t.n > 11) {
        let miss = (t.contact[0] - t.aim.page[0]).hypot(t.contact[1] - t.aim.page[1]);
        assert!(miss < 5.0, "{t:?}");
    }
    assert_eq!(report.missed, 0, "{events:?}");
    rig.world.shutdown().await;
}

#[tokio::test]
async fn stop_mid_run_halts_and_no_motion_command_follows() {
    let cell = Cell::paper();
    let rig = cellrig(cell.clone(), NoiseConfig::none()).await;
    let config = run_config(&cell, 20.0, 6);
    let stop = CancellationToken::new();
    let world = &rig.world;
    let press_stop = async {
        // STOP once the second contact is in: mid-run, the arm busy.
        let mut contacts = world.contacts();
        within(
            RUN_LIMIT,
            "two contacts",
            contacts.wait_for(|c| c.count >= 2),
        )
        .await
        .unwrap();
        stop.cancel();
    };
    let (result, ()) = tokio::join!(
        within(
            RUN_LIMIT,
            "the run",
            driver::run(rig.robot.clone(), &rig.daemon.hub, &config, &stop, |_| Ok(
                ()
            )),
        ),
        press_stop
    );
    let err = result.expect_err("stopped");
    assert!(matches!(err, RunError::Stopped), "{err}");
    let after = std::time::Instant::now();
    let halts = rig.world.controller().requests_received(fid::ROBOT_HALT);
    assert!(halts >= 1);
    assert!(!rig.world.controller().is_moving());
    let moves = rig.world.controller().requests_received(fid::ROBOT_MOVE);
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(
        rig.world.controller().requests_received(fid::ROBOT_MOVE),
        moves,
        "no motion command after STOP"
    );
    assert!(!received_after(&rig.world, after).contains(&fid::ROBOT_MOVE));
    // And the log shows the halt as the last motion-related request.
    let log = rig.world.controller().events();
    let last_halt = log
        .iter()
        .rposition(|e| e.function == fid::ROBOT_HALT && e.kind == SimEventKind::Received)
        .unwrap();
    assert!(
        !log[last_halt..]
            .iter()
            .any(|e| e.function == fid::ROBOT_MOVE && e.kind == SimEventKind::Received),
        "a move after the halt"
    );
    rig.world.shutdown().await;
}

/// One cell's run in a study: what the collection did and how the fit from
/// its touches does on points it never saw.
struct StudyRow {
    name: String,
    four_axis: bool,
    touches: usize,
    missed: usize,
    dropped: Vec<usize>,
    per_touch_s: f64,
    elapsed_s: f64,
    /// The held-out touching error of the fit from the automatic touches,
    /// of the true parameters, and of the fit from the recorder's manual
    /// touches instead, mm.
    auto_mm: f64,
    truth_mm: f64,
    manual_mm: f64,
}

/// The cells of a study: the two built-in ones (the alternative as a
/// four-axis arm: no tilt) and `random` seeded random ones (every other one
/// four-axis).
fn study_cells(random: u64) -> Vec<(String, Cell, bool)> {
    let mut cells: Vec<(String, Cell, bool)> = vec![
        ("paper".into(), Cell::paper(), false),
        ("alternative".into(), Cell::alternative(), true),
    ];
    cells.extend((0..random).map(|s| (format!("random {s}"), Cell::random(2000 + s), s % 2 == 0)));
    cells
}

/// On each cell at once (the simulated motion is in real time), from the
/// capture pose with the pen length given 20 mm wrong (alternately too long
/// and too short): `touches` automatic touches with an arm whose 100 % is
/// `max_mm_s` (the descents at the default 20 and 4 mm/s whatever it is);
/// then the capture set → those touches → the 3-D fit started from the
/// contacts' estimate → targets from two poses the fit never saw, against
/// the true parameters' targets from the same measurements.
async fn study(
    cells: &[(String, Cell, bool)],
    touches: usize,
    max_mm_s: f64,
) -> Vec<Result<StudyRow, String>> {
    use crate::rigid::{held_out, recorder, target_errors, truth};
    use tabletcal::autotouch::start::rigid_start;
    use tabletcal::calibration::rigid;
    use tabletcal::dataset::PagePoint;
    use tabletcal::dataset::v2::TouchRecord;
    use tabletcal::sim::recording::RecordingNoise;

    let runs = cells
        .iter()
        .enumerate()
        .map(|(i, (name, cell, four_axis))| async move {
            let rig = cellrig_in(WorldConfig {
                noise: NoiseConfig {
                    seed: 300 + i as u64,
                    ..NoiseConfig::default()
                },
                max_speed_mm_s: max_mm_s,
                ..WorldConfig::new(cell.clone())
            })
            .await;
            let error = if i % 2 == 0 { 20.0 } else { -20.0 };
            let mut config = run_config(cell, error, touches);
            config.speeds = driver::Speeds::for_max(max_mm_s);
            if *four_axis {
                config.plan.max_tilt_deg = 0.0;
            }
            let mut missed = 0;
            let report = within(
                RUN_LIMIT * 3,
                "the run",
                driver::run(
                    rig.robot.clone(),
                    &rig.daemon.hub,
                    &config,
                    &CancellationToken::new(),
                    |e| {
                        if matches!(e, RunEvent::Missed { .. }) {
                            missed += 1;
                        }
                        Ok(())
                    },
                ),
            )
            .await;
            rig.world.shutdown().await;
            let report = report.map_err(|e| format!("{name}: the run failed: {e}"))?;
            let mut ds = recorder(cell, *four_axis)
                .record(cell, &RecordingNoise::DEFAULT, 700 + i as u64)
                .unwrap();
            let manual = ds.clone();
            ds.touches = report
                .touches
                .iter()
                .map(|t| TouchRecord {
                    hand: t.hand,
                    contact: PagePoint {
                        x: t.contact[0],
                        y: t.contact[1],
                    },
                    landmark: None,
                })
                .collect();
            let held = held_out(cell, *four_axis)
                .record(cell, &RecordingNoise::DEFAULT, 900 + i as u64)
                .unwrap();
            let start = rigid_start(&report.estimate, &ds).map_err(|e| format!("{name}: {e}"))?;
            let fit = rigid::fit(&rigid::Problem3d::new(&ds), &start)
                .map_err(|e| format!("{name}: the 3-D fit: {e}"))?;
            let by_hand = rigid::calibrate(&manual, 1).unwrap().0.params;
            Ok(StudyRow {
                name: name.clone(),
                four_axis: *four_axis,
                touches: report.touches.len(),
                missed,
                dropped: report.dropped.clone(),
                per_touch_s: report.per_touch_s,
                elapsed_s: report.elapsed_s,
                auto_mm: target_errors(cell, &held, &fit.params)[0],
                truth_mm: target_errors(cell, &held, &truth(cell))[0],
                manual_mm: target_errors(cell, &held, &by_hand)[0],
            })
        });
    futures_util::future::join_all(runs).await
}

/// Prints a study's rows and returns what falls short of issue 15's
/// acceptance: every touch collected, no descent meeting nothing, nothing
/// left out, a held-out error within 1.10 × the true parameters'.
fn judge(rows: &[Result<StudyRow, String>], touches: usize, max_mm_s: f64) -> Vec<String> {
    let mut failures = Vec::new();
    let (mut ratios, mut manual, mut paces) = (Vec::new(), Vec::new(), Vec::new());
    for row in rows {
        let r = match row {
            Ok(r) => r,
            Err(e) => {
                eprintln!("{e}");
                failures.push(e.clone());
                continue;
            }
        };
        let (ratio, by_hand) = (r.auto_mm / r.truth_mm, r.manual_mm / r.truth_mm);
        eprintln!(
            "{:12} four_axis {:5}: {} touches, {} missed, left out {:?}, {:.2} s per touch ({:.0} s in all); \
             held-out {:.3} mm vs truth {:.3} mm: ratio {ratio:.3} (9 manual touches: {by_hand:.3})",
            r.name,
            r.four_axis,
            r.touches,
            r.missed,
            r.dropped,
            r.per_touch_s,
            r.elapsed_s,
            r.auto_mm,
            r.truth_mm
        );
        if r.touches != 4 + touches {
            failures.push(format!(
                "{}: {} touches, not {}",
                r.name,
                r.touches,
                4 + touches
            ));
        }
        if r.missed > 0 {
            failures.push(format!("{}: {} descents met nothing", r.name, r.missed));
        }
        if !r.dropped.is_empty() {
            failures.push(format!(
                "{}: touches {:?} left out of the fit",
                r.name, r.dropped
            ));
        }
        if ratio > 1.10 {
            failures.push(format!("{}: held-out ratio {ratio:.3} > 1.10", r.name));
        }
        // The recorder's nine landmark touches in place of the automatic
        // ones, the same fit: measured 0.996–1.042 on the twelve cells.
        if by_hand > 1.10 {
            failures.push(format!(
                "{}: held-out ratio with 9 manual touches {by_hand:.3} > 1.10",
                r.name
            ));
        }
        ratios.push(ratio);
        manual.push(by_hand);
        paces.push(r.per_touch_s);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let worst = |v: &[f64]| v.iter().copied().fold(f64::MIN, f64::max);
    eprintln!(
        "{} cells, {touches} touches, arm at {max_mm_s} mm/s: ratio mean {:.3}, worst {:.3} (target ≤ 1.10); \
         9 manual touches: mean {:.3}, worst {:.3}; {:.2} s per touch on average, slowest {:.2} s (target ≤ 6 s)",
        ratios.len(),
        mean(&ratios),
        worst(&ratios),
        mean(&manual),
        worst(&manual),
        mean(&paces),
        worst(&paces)
    );
    failures
}

/// Issue 15's acceptance on a few cells, short enough to run every time: the
/// two built-in cells and two random ones, 12 automatic touches each with a
/// fast arm (the descents at their default speeds), then the 3-D fit from
/// them alone against the truth on held-out points.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn automatic_touches_alone_calibrate_as_well_as_the_truth_on_four_cells() {
    let cells = study_cells(2);
    let rows = study(&cells, 12, RIG_MAX_MM_S).await;
    let failures = judge(&rows, 12, RIG_MAX_MM_S);
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Issue 15's acceptance figures (run with `--ignored --nocapture`): on both
/// built-in cells and ten seeded random ones, 30 automatic touches at the
/// default speeds (a 250 mm/s arm, 4 mm/s touch-down), then the 3-D fit from
/// them alone against the truth on held-out points. Prints the figures.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a study: about two minutes of simulated motion on twelve cells at once; prints figures"]
async fn study_automatic_touches_then_calibrate_on_many_cells() {
    let cells = study_cells(10);
    let rows = study(&cells, 30, 250.0).await;
    let failures = judge(&rows, 30, 250.0);
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn sim_autotouch_keeps_every_touch_in_the_session_log() {
    use tabletcal::session::SessionStore;
    let dir = std::env::temp_dir().join(format!("tabletcal-it-autotouch-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (code, text) = harness::cli(&[
        "sim-autotouch",
        "--touches",
        "2",
        "--sim-speed",
        "1000",
        "--pen-error",
        "-20",
        "--data-dir",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{text}");
    assert!(text.contains("touch  6 of 6"), "{text}");
    assert!(text.contains("0 descents met nothing"), "{text}");
    // The log, read back as a restarted daemon reads it.
    let store = SessionStore::open(&dir).unwrap();
    let s = store.open_session("001").unwrap();
    let touches: Vec<_> = s.auto_touches().collect();
    assert_eq!(touches.len(), 6);
    assert_eq!(touches.iter().filter(|t| t.bootstrap).count(), 4);
    assert_eq!(
        touches.iter().map(|t| t.n).collect::<Vec<_>>(),
        [1, 2, 3, 4, 5, 6]
    );
    let cell = Cell::paper();
    for t in &touches {
        // The contact is where the real pen tip met the glass, to the arm's
        // positioning error (default noise).
        let s = cell.base_to_page(&cell.pen_tip_in_base(&t.hand));
        let k = cell.screen.mm_per_css_px();
        assert!(
            k * (s.x - t.contact.x).hypot(s.y - t.contact.y) < 2.0,
            "{t:?}"
        );
    }
    assert_eq!(s.next_auto_touch_no(), (7, 2));
}

/// A session as the console leaves it after the capture and record steps on
/// `cell`: one capture seeing every landmark from the capture pose, and each
/// landmark touched (exactly: this test is about where the automatic touches
/// go, not about the operator).
fn session_with_landmark_touches(dir: &std::path::Path, cell: &Cell) -> String {
    use protocol::tablet::Delta;
    use tabletcal::dataset::BlobQuality;
    use tabletcal::session::{CaptureRecord, Entry, SeenLandmark, SessionStore, TouchRecord};
    let store = SessionStore::open(dir).unwrap();
    let mut s = store
        .create(
            Some("capture and landmarks".into()),
            cell.layout.clone(),
            cell.screen,
            1,
        )
        .unwrap();
    let landmarks = cell
        .layout
        .landmarks
        .iter()
        .map(|l| {
            let (u, v, depth_mm) = cell.image_of_page_point(l.x, l.y).expect("in view");
            SeenLandmark {
                id: l.id,
                u,
                v,
                depth_mm,
                blob: BlobQuality {
                    area_px: 9.0,
                    contrast: 0.8,
                    depth_spread_mm: 0.3,
                },
            }
        })
        .collect();
    s.append(Entry::Capture(CaptureRecord {
        n: 1,
        dir: "captures/001".into(),
        capture_pose: cell.capture_pose,
        intrinsics: cell.intrinsics,
        landmarks,
        problems: vec![],
        fit_residual_px: Some(0.1),
        captured_at_unix_ms: 2,
    }))
    .unwrap();
    for (i, l) in cell.layout.landmarks.iter().enumerate() {
        let phi = [-60.0, 0.0, 60.0][i % 3];
        s.append(Entry::Touch(TouchRecord {
            n: i as u32 + 1,
            landmark_id: l.id,
            phi_deg: phi,
            hand: cell.hand_pose_touching(l.x, l.y, phi, 0.0),
            delta: Delta {
                landmark_id: l.id,
                dx: 0.0,
                dy: 0.0,
                dx_mm: 0.0,
                dy_mm: 0.0,
            },
            tablet_id: 1,
            touch_seq: i as u64 + 1,
            recorded_at_unix_ms: 3 + i as u64,
        }))
        .unwrap();
    }
    s.info().id.clone()
}

#[test]
fn automatic_touches_join_the_sessions_export_and_tabletcal_calibrate_fits_them() {
    use tabletcal::dataset::v2::DatasetV2;
    use tabletcal::session::SessionStore;
    let dir = std::env::temp_dir().join(format!(
        "tabletcal-it-autotouch-export-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    let cell = Cell::paper();
    let id = session_with_landmark_touches(&dir, &cell);
    // The arm collects 4 + 4 touches into that session, through a daemon's
    // tablet hub and the session log, as `sim-autotouch` does.
    let (code, text) = harness::cli(&[
        "sim-autotouch",
        "--touches",
        "4",
        "--sim-speed",
        "1000",
        "--data-dir",
        dir.to_str().unwrap(),
        "--session",
        &id,
    ]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{text}");
    assert!(text.contains("0 descents met nothing"), "{text}");
    // The export carries both: a version-2 dataset, the landmark touches
    // first, then the automatic ones aimed at no landmark.
    let s = SessionStore::open(&dir).unwrap().open_session(&id).unwrap();
    let exported = s.export().unwrap();
    let ds = DatasetV2::from_json(&exported).unwrap();
    let n = cell.layout.landmarks.len();
    assert_eq!(ds.touches.len(), n + 8);
    assert!(ds.touches[..n].iter().all(|t| t.landmark.is_some()));
    assert!(ds.touches[n..].iter().all(|t| t.landmark.is_none()));
    // `tabletcal calibrate` fits the 3-D model to every touch, and the pen
    // it finds is the cell's.
    let file = dir.join(&id).join("dataset.json");
    let (code, out) = harness::cli(&["calibrate", file.to_str().unwrap(), "--json"]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{out}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let fit = &v["calibration3d"]["fit"];
    assert_eq!(fit["counts"][1], serde_json::json!(n + 8), "{fit}");
    let pen: Vec<f64> = serde_json::from_value(fit["params"]["pen_tip"].clone()).unwrap();
    for (got, truth) in pen.iter().zip(cell.pen_tip) {
        assert!(
            (got - truth).abs() < 0.5,
            "pen {pen:?} vs {:?}",
            cell.pen_tip
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn the_real_page_reports_a_hovering_pen_and_not_a_mouse() {
    use serde_json::json;
    let d = TestDaemon::start(Config::default()).await.unwrap();
    let mut b = crate::browser::open_page(&d).await;
    let mut hover = d.hub.watch_hover();
    let mut touches = d.hub.subscribe();
    d.hub.set_phase(Phase::Touch);
    let moved = |x: f64, y: f64, pointer: &str| json!({ "type": "mouseMoved", "x": x, "y": y, "buttons": 0, "pointerType": pointer });
    // A mouse moving over the page is no pen in range.
    b.call("Input.dispatchMouseEvent", moved(300.0, 200.0, "mouse"))
        .await
        .unwrap();
    b.call("Input.dispatchMouseEvent", moved(600.5, 300.25, "pen"))
        .await
        .unwrap();
    let h = within(LIMIT, "the hover", hover.wait_for(Option::is_some))
        .await
        .unwrap()
        .expect("in range");
    assert_eq!((h.point.x, h.point.y), (600.5, 300.25), "{h:?}");
    assert_eq!(h.point.pressure, 0.0);
    // The pen comes down: a contact, and no more hover.
    b.tap(600.5, 300.25, "pen").await.unwrap();
    let t = within(LIMIT, "the contact", touches.recv()).await.unwrap();
    assert_eq!((t.contact.x, t.contact.y), (600.5, 300.25));
    assert_eq!(*hover.borrow_and_update(), None);
    b.close().await.unwrap();
}
