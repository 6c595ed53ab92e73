//! Benchmark of landmark detection on a simulated 640×480 frame (target: ≤ 5 ms
//! per frame on one core). Prints figures; asserts nothing about time.
//!
//! `cargo bench -p tabletcal --bench vision`

use std::hint::black_box;
use std::time::{Duration, Instant};

use protocol::layout::{GridOrder, Layout};
use tabletcal::sim::camera::{SimCameraConfig, render};
use tabletcal::sim::cell::Cell;
use tabletcal::vision::{DetectorConfig, blobs, detect};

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
        "{what:<44} median {:7.3} ms   p90 {:7.3} ms   min {:7.3} ms   ({iterations} runs)",
        ms(samples[iterations / 2]),
        ms(samples[iterations * 9 / 10]),
        ms(samples[0]),
    );
}

fn main() {
    let config = DetectorConfig::default();
    for (name, layout) in [
        ("3×3", Layout::paper()),
        (
            "5×5",
            Layout::even_grid(5, 5, (400.0, 1040.0), (150.0, 550.0), GridOrder::Snake),
        ),
    ] {
        let cell = Cell {
            layout,
            ..Cell::paper()
        };
        let frame = render(&cell, &SimCameraConfig::default(), 1);
        detect(&frame, &cell.layout, &config).expect("the benchmark frame is detectable");
        time(&format!("blobs::find, 640×480, {name}"), 200, || {
            black_box(blobs::find(black_box(&frame.colour), &config).unwrap());
        });
        time(
            &format!("detect (whole pipeline), 640×480, {name}"),
            200,
            || {
                black_box(detect(black_box(&frame), &cell.layout, &config).unwrap());
            },
        );
    }
}
