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
