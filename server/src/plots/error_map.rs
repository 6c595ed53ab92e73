//! The predicted touching-error map over the page as an SVG: the grid of
//! [`ErrorMap`] coloured with viridis (over the grid's own range) on page axes in mm (from the page's
//! top-left corner, y down as on the screen), the landmarks labelled with
//! their predicted (and held-out) error, and a colour bar with its scale in
//! mm. Drawn with plotters' SVG backend; pure.

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::calibration::quality::map::{ErrorMap, escape};

/// The plot area's width, px (the colour bar comes on top).
const PLOT_WIDTH: u32 = 640;
/// The colour bar's strip, px.
const BAR_WIDTH: u32 = 130;

/// The map as a standalone SVG under `title`; empty when the grid has fewer
/// than two columns or rows.
pub fn svg(map: &ErrorMap, title: &str) -> String {
    let mut out = String::new();
    if map.xs.len() < 2 || map.ys.len() < 2 {
        return out;
    }
    if let Err(e) = draw(&mut out, map, title) {
        // Drawing into a string does not fail; should it, say so in the plot.
        out = format!(
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="600" height="40"><text x="10" y="25">{}</text></svg>"#,
            escape(&format!("no map: {e}"))
        );
    }
    out
}

/// Page coordinates of the map in mm, and whether they are mm (a map without
/// the screen's scale stays in CSS px).
fn scale(map: &ErrorMap) -> (f64, &'static str) {
    match map.mm_per_css_px {
        Some(k) if k.is_finite() && k > 0.0 => (k, "mm"),
        _ => (1.0, "CSS px"),
    }
}

fn draw(out: &mut String, map: &ErrorMap, title: &str) -> Result<(), Box<dyn std::error::Error>> {
    let (k, unit) = scale(map);
    let (nx, ny) = (map.xs.len(), map.ys.len());
    let (x0, x1) = (map.xs[0] * k, map.xs[nx - 1] * k);
    let (y0, y1) = (map.ys[0] * k, map.ys[ny - 1] * k);
    let (dx, dy) = ((x1 - x0) / (nx - 1) as f64, (y1 - y0) / (ny - 1) as f64);
    // The cells' outer edges: each grid value is the centre of its cell.
    let (ex0, ex1, ey0, ey1) = (x0 - dx / 2.0, x1 + dx / 2.0, y0 - dy / 2.0, y1 + dy / 2.0);
    let plot_h = ((ey1 - ey0) / (ex1 - ex0).max(1e-9) * f64::from(PLOT_WIDTH - 90)) as u32;
    let height = (plot_h + 110).clamp(260, 1400);
    // The colours span the grid's own range (contrast where the map varies
    // little); the bar gives the scale.
    let min = map
        .mm
        .iter()
        .flatten()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let max = map.max_mm().max(min + 1e-6);
    let shade = |v: f64| ViridisRGB::get_color(((v - min) / (max - min)).clamp(0.0, 1.0));
    let root = SVGBackend::with_string(out, (PLOT_WIDTH + BAR_WIDTH, height)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 17))?;
    let (plot, bar) = root.split_horizontally(PLOT_WIDTH);

    // The page's y runs down: plot −y, label y.
    let mut chart = ChartBuilder::on(&plot)
        .margin(10)
        .margin_bottom(30)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(ex0..ex1, -ey1..-ey0)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(format!("page x ({unit})"))
        .y_desc(format!("page y ({unit}, down)"))
        .y_label_formatter(&|v| format!("{:.0}", -v))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .label_style(("sans-serif", 14))
        .draw()?;
    chart.draw_series(map.mm.iter().enumerate().flat_map(|(r, row)| {
        row.iter().enumerate().map(move |(c, &v)| {
            let (cx, cy) = (map.xs[c] * k, map.ys[r] * k);
            Rectangle::new(
                [
                    (cx - dx / 2.0, -(cy - dy / 2.0)),
                    (cx + dx / 2.0, -(cy + dy / 2.0)),
                ],
                shade(v).filled(),
            )
        })
    }))?;
    // Labels under the dot: starting at it in the map's left third, ending
    // at it in the right third, centred between (so that none runs past an
    // edge); black on the bright end of the scale, white on the dark.
    let third = (ex1 - ex0) / 3.0;
    chart.draw_series(map.landmarks.iter().map(|l| {
        let label = match l.held_out_mm {
            Some(e) => format!("{}: {:.2} ({:.2})", l.id, l.predicted_mm, e),
            None => format!("{}: {:.2}", l.id, l.predicted_mm),
        };
        let x = l.x * k;
        let (h, dx) = if x < ex0 + third {
            (HPos::Left, -4)
        } else if x > ex1 - third {
            (HPos::Right, 4)
        } else {
            (HPos::Center, 0)
        };
        let ink = if (l.predicted_mm - min) / (max - min) > 0.55 {
            BLACK
        } else {
            WHITE
        };
        let font = ("sans-serif", 13)
            .into_font()
            .color(&ink)
            .pos(Pos::new(h, VPos::Top));
        EmptyElement::at((x, -(l.y * k)))
            + Circle::new((0, 0), 5, WHITE.filled())
            + Circle::new((0, 0), 5, BLACK.stroke_width(1))
            + Text::new(label, (dx, 8), font)
    }))?;
    // The key under the axis, outside the map (a legend box would hide
    // landmarks).
    let (_, plot_h) = plot.dim_in_pixel();
    plot.draw(&Text::new(
        "○ landmark id: predicted mm (held-out mm)",
        (66, plot_h as i32 - 18),
        ("sans-serif", 13),
    ))?;

    // The colour bar: the grid's range, its scale in mm.
    let mut scale_chart = ChartBuilder::on(&bar)
        .margin_top(10)
        .margin_bottom(70)
        .margin_right(10)
        .y_label_area_size(56)
        .caption("mm", ("sans-serif", 14))
        .build_cartesian_2d(0.0..1.0, min..max)?;
    scale_chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_label_formatter(&|v| format!("{v:.2}"))
        .label_style(("sans-serif", 13))
        .draw()?;
    const STEPS: usize = 64;
    scale_chart.draw_series((0..STEPS).map(|i| {
        let (a, b) = (i as f64 / STEPS as f64, (i + 1) as f64 / STEPS as f64);
        let at = |t: f64| min + t * (max - min);
        Rectangle::new(
            [(0.0, at(a)), (1.0, at(b))],
            shade(at((a + b) / 2.0)).filled(),
        )
    }))?;
    // The noise floor (the error with perfectly known parameters) on the bar.
    if (min..=max).contains(&map.floor_mm) {
        scale_chart.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, map.floor_mm), (1.0, map.floor_mm)],
            WHITE.stroke_width(2),
        )))?;
    }
    let (_, bar_h) = bar.dim_in_pixel();
    bar.draw(&Text::new(
        format!("noise floor {:.2}", map.floor_mm),
        (8, bar_h as i32 - 40),
        ("sans-serif", 13),
    ))?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::quality::map::MapLandmark;

    fn map(mm_per_css_px: Option<f64>) -> ErrorMap {
        let xs: Vec<f64> = (0..11).map(|i| 100.0 + 80.0 * f64::from(i)).collect();
        let ys: Vec<f64> = (0..7).map(|i| 100.0 + 80.0 * f64::from(i)).collect();
        let mm = ys
            .iter()
            .map(|y| {
                xs.iter()
                    .map(|x| 0.05 + (x - 500.0).abs() * 1e-4 + y * 1e-5)
                    .collect()
            })
            .collect();
        ErrorMap {
            landmarks: vec![
                MapLandmark {
                    id: 1,
                    x: 180.0,
                    y: 180.0,
                    predicted_mm: 0.07,
                    held_out_mm: Some(0.09),
                },
                MapLandmark {
                    id: 2,
                    x: 900.0,
                    y: 500.0,
                    predicted_mm: 0.11,
                    held_out_mm: None,
                },
            ],
            xs,
            ys,
            mm,
            floor_mm: 0.04,
            mean_at_landmarks_mm: 0.09,
            mm_per_css_px,
        }
    }

    #[test]
    fn the_map_has_mm_axes_a_colour_bar_and_every_landmark_labelled() {
        // (plotters puts each text on lines of its own.)
        let svg = svg(&map(Some(0.2)), "map <of> errors").replace('\n', "");
        assert!(svg.starts_with("<svg"), "{svg}");
        assert!(svg.contains("map &lt;of&gt; errors"), "the title, escaped");
        assert!(svg.contains("page x (mm)") && svg.contains("page y (mm, down)"));
        // Page x runs 100..900 CSS px = 20..180 mm: the ticks are mm.
        assert!(svg.contains(">100<") && !svg.contains(">900<"), "mm ticks");
        assert!(svg.contains(">1: 0.07 (0.09)<") && svg.contains(">2: 0.11<"));
        assert!(svg.contains("floor 0.04"));
        // 77 grid cells, 64 colour-bar steps, at least.
        assert!(
            svg.matches("<rect").count() >= 77 + 64,
            "{}",
            svg.matches("<rect").count()
        );
        // Nothing is drawn past the picture's right edge.
        let width = f64::from(PLOT_WIDTH + BAR_WIDTH);
        for x in svg.split(" x=\"").skip(1) {
            let v: f64 = x.split('"').next().unwrap().parse().unwrap();
            assert!(v <= width, "an element at x = {v}");
        }
    }

    #[test]
    fn a_map_without_the_screen_scale_stays_in_css_px() {
        let svg = svg(&map(None), "t");
        assert!(svg.contains("page x (CSS px)"), "{svg}");
    }

    #[test]
    fn a_grid_of_one_column_draws_nothing() {
        let mut m = map(Some(0.2));
        m.xs.truncate(1);
        assert_eq!(svg(&m, "t"), "");
    }
}
