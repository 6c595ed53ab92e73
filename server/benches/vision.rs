//! Benchmarks of landmark detection and of a coded capture on the simulated
//! cell. Prints figures; asserts nothing about time.
//!
//! - detection from a single real-screen 640×480 frame (3×3, 7×5);
//! - detection on a coded capture's pages (target: ≤ 20 ms per capture);
//! - a whole coded capture on the simulated cell: the daemon shows each page
//!   on the simulated tablet over its WebSocket, waits for it to be painted,
//!   lets the camera settle and sums its frames at 30 fps (target: ≤ 2 s).
//!
//! `cargo bench -p tabletcal --bench vision`

use std::hint::black_box;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use protocol::layout::{GridOrder, Layout};
use tabletcal::daemon::{Config, Daemon};
use tabletcal::devices::SharedCamera;
use tabletcal::robot::Speed;
use tabletcal::sim::camera::{Scene, SimCameraConfig, coded_pages};
use tabletcal::sim::cell::Cell;
use tabletcal::sim::noise::NoiseConfig;
use tabletcal::sim::world::{SimWorld, WorldConfig};
use tabletcal::tablet::capture::{CaptureConfig, capture_pages};
use tabletcal::vision::{DetectorConfig, Plan, analyse_pages, detect, detect_pages};
use tokio_util::sync::CancellationToken;

fn time(what: &str, iterations: usize, mut f: impl FnMut()) {
    for _ in 0..iterations / 10 {
        f();
    }
    let mut samples: Vec<Duration> = (0..iterations)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed()
        })
        .collect();
    samples.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!(
        "{what:<48} median {:7.3} ms   p90 {:7.3} ms   min {:7.3} ms   ({iterations} runs)",
        ms(samples[iterations / 2]),
        ms(samples[iterations * 9 / 10]),
        ms(samples[0]),
    );
}

fn layouts() -> [(&'static str, Layout); 2] {
    [
        ("3×3", Layout::paper()),
        (
            "7×5",
            Layout::even_grid(7, 5, (400.0, 1000.0), (200.0, 600.0), GridOrder::Snake),
        ),
    ]
}

fn main() {
    let config = DetectorConfig::default();
    for (name, layout) in layouts() {
        let cell = Cell {
            layout,
            ..Cell::paper()
        };
        let scene = Scene::new(&cell, &SimCameraConfig::default(), &[]);
        let frame = scene.frame(&scene.all_drawn(), 1);
        detect(&frame, &cell.layout, &config).expect("the benchmark frame is detectable");
        time(&format!("single frame, 640×480, {name}"), 100, || {
            black_box(detect(black_box(&frame), &cell.layout, &config).unwrap());
        });
        let plan = Plan::for_layout(&cell.layout);
        let pages = coded_pages(&scene, &plan, 3, 1);
        detect_pages(&pages, &cell.layout, &config).expect("the benchmark capture is detectable");
        time(
            &format!("coded capture ({} pages × 3), {name}", plan.pages.len()),
            100,
            || {
                black_box(analyse_pages(black_box(&pages), &cell.layout, &config));
            },
        );
    }
    for (name, layout) in layouts() {
        whole_capture(name, layout);
    }
}

/// A coded capture through the daemon's hub, the simulated tablet's
/// WebSocket and the simulated camera at 30 fps, then its detection.
fn whole_capture(name: &str, layout: Layout) {
    let runtime = tokio::runtime::Runtime::new().expect("a tokio runtime");
    runtime.block_on(async {
        let cell = Cell {
            layout: layout.clone(),
            ..Cell::paper()
        };
        let shutdown = CancellationToken::new();
        let world = SimWorld::start(
            WorldConfig {
                noise: NoiseConfig::default(),
                ..WorldConfig::new(cell.clone())
            },
            shutdown.child_token(),
        )
        .await
        .expect("the simulated cell starts");
        let daemon = Daemon::with_devices(
            Config {
                layout: layout.clone(),
                ..Config::default()
            },
            world.devices(Speed::percent(10.0).expect("10 %")),
            shutdown.clone(),
        )
        .expect("the daemon builds");
        let hub = daemon.hub();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("a loopback port");
        let addr = listener.local_addr().expect("its address");
        tokio::spawn(daemon.serve(listener));
        world
            .attach_tablet(&format!("ws://{addr}/ws/tablet"))
            .await
            .expect("the simulated tablet connects");
        let camera: SharedCamera = Arc::new(Mutex::new(Box::new(world.camera())));
        let plan = Plan::for_layout(&layout);
        let capture = CaptureConfig::default();
        let detector = DetectorConfig::default();
        let mut samples = Vec::new();
        for _ in 0..6 {
            let start = Instant::now();
            let pages = capture_pages(&hub, &camera, &plan, &capture)
                .await
                .expect("the capture runs");
            let grabbed = start.elapsed();
            let detection = detect_pages(&pages, &layout, &detector);
            samples.push((grabbed, start.elapsed(), detection.is_ok()));
        }
        // The first one renders the scene.
        samples.remove(0);
        samples.sort_by_key(|s| s.1);
        let (grab, total, _) = samples[samples.len() / 2];
        println!(
            "{:<48} median {:7.1} ms   (pages {:.1} ms; {} pages × {} frames at {} fps; {} of {} detected)",
            format!("whole coded capture on the simulated cell, {name}"),
            total.as_secs_f64() * 1e3,
            grab.as_secs_f64() * 1e3,
            plan.pages.len(),
            capture.frames_per_page,
            SimCameraConfig::default().frame_rate_hz,
            samples.iter().filter(|s| s.2).count(),
            samples.len()
        );
        shutdown.cancel();
        world.shutdown().await;
    });
}
