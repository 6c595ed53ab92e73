//! SVG plots of a calibration, like the paper's figures: landmark positions
//! in the robot base frame with residual arrows (Fig. 3: where the camera
//! puts each landmark vs where the tablet model puts it; Figs. 6 and 7: the
//! predicted hand position vs the recorded, touch-compensated one), drawn
//! with plotters' SVG backend on mm axes. Pure: a calibration in, an SVG
//! string out.

use crate::calibration::Calibration;
use crate::calibration::quality::map::escape;

/// Which plot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlotKind {
    /// x^bi (camera) vs x^bt (tablet), stage 1 (Fig. 3).
    CameraTablet,
    /// Predicted hand vs compensated recorded hand, stage 1 (Fig. 6).
    HandStage1,
    /// The same after stage 2 (Fig. 7); stage 1 when stage 2 did not run.
    HandStage2,
}

impl PlotKind {
    /// From the URL name: `camera-tablet`, `hand-stage1`, `hand-stage2`.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "camera-tablet" => Some(Self::CameraTablet),
            "hand-stage1" => Some(Self::HandStage1),
            "hand-stage2" => Some(Self::HandStage2),
            _ => None,
        }
    }
}

struct Arrow {
    id: u32,
    from: [f64; 2],
    to: [f64; 2],
}

/// The plot as a standalone SVG document. Arrows are magnified (the factor is
/// printed) so that sub-millimetre residuals are visible.
pub fn plot(c: &Calibration, kind: PlotKind) -> String {
    let s1 = &c.stage1.residuals;
    let (title, from_label, to_label, arrows): (String, &str, &str, Vec<Arrow>) = match kind {
        PlotKind::CameraTablet => (
            format!(
                "Landmarks in the base frame: camera vs tablet (stage 1, f1 = {:.3} mm)",
                c.stage1.score.f1
            ),
            "tablet model x^bt",
            "camera x^bi",
            s1.iter()
                .map(|r| Arrow {
                    id: r.id,
                    from: r.tablet_xy,
                    to: r.camera_xy,
                })
                .collect(),
        ),
        PlotKind::HandStage1 => (
            format!(
                "Hand positions: recorded (compensated) vs predicted (stage 1, f2 = {:.3} mm)",
                c.stage1.score.f2
            ),
            "recorded x^r'",
            "predicted x^bi'",
            s1.iter()
                .map(|r| Arrow {
                    id: r.id,
                    from: r.compensated_hand_xy,
                    to: r.predicted_hand_xy,
                })
                .collect(),
        ),
        PlotKind::HandStage2 => match &c.stage2 {
            Some(s2) => (
                format!(
                    "Hand positions: recorded (compensated) vs predicted (stage 2, f2 = {:.3} mm)",
                    s2.score.f2
                ),
                "recorded x^r'",
                "predicted A2(A1(x^bi) − x')",
                s1.iter()
                    .zip(&s2.residuals)
                    .map(|(r, r2)| Arrow {
                        id: r.id,
                        from: r.compensated_hand_xy,
                        to: r2.predicted_hand_xy,
                    })
                    .collect(),
            ),
            None => return plot(c, PlotKind::HandStage1),
        },
    };
    render(&title, from_label, to_label, &arrows)
}

/// The plot's frame: a square window in the base frame around the points
/// and the magnified arrows' tips (the same mm per pixel on both axes), its
/// half width, and the residuals' magnification.
fn frame(arrows: &[Arrow]) -> ([f64; 2], f64, f64) {
    let bounds = |pts: &mut dyn Iterator<Item = [f64; 2]>| {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in pts {
            (x0, x1) = (x0.min(p[0]), x1.max(p[0]));
            (y0, y1) = (y0.min(p[1]), y1.max(p[1]));
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        (
            [(x0 + x1) / 2.0, (y0 + y1) / 2.0],
            (x1 - x0).max(y1 - y0).max(1.0),
        )
    };
    let (_, span) = bounds(&mut arrows.iter().flat_map(|a| [a.from, a.to]));
    let longest = arrows
        .iter()
        .map(|a| (a.to[0] - a.from[0]).hypot(a.to[1] - a.from[1]))
        .fold(0.0, f64::max);
    // Magnify so the longest residual is about a fifth of the landmark spread.
    let gain = if longest > 0.0 {
        (0.2 * span / longest).clamp(1.0, 1000.0).round()
    } else {
        1.0
    };
    let (centre, reach) = bounds(&mut arrows.iter().flat_map(|a| {
        [
            a.from,
            [
                a.from[0] + gain * (a.to[0] - a.from[0]),
                a.from[1] + gain * (a.to[1] - a.from[1]),
            ],
        ]
    }));
    (centre, 0.58 * reach, gain)
}

/// The arrow head at `to`, coming from `from` (data coordinates): `len`
/// long, at most half the arrow.
fn head(from: (f64, f64), to: (f64, f64), len: f64) -> Option<Vec<(f64, f64)>> {
    let (dx, dy) = (to.0 - from.0, to.1 - from.1);
    let n = dx.hypot(dy);
    if n < 1e-12 {
        return None;
    }
    let len = len.min(0.5 * n);
    let (ux, uy) = (dx / n, dy / n);
    let (bx, by) = (to.0 - len * ux, to.1 - len * uy);
    let w = len * 0.4;
    Some(vec![
        to,
        (bx - w * uy, by + w * ux),
        (bx + w * uy, by - w * ux),
    ])
}

fn render(title: &str, from_label: &str, to_label: &str, arrows: &[Arrow]) -> String {
    let mut svg = String::new();
    if let Err(e) = draw(&mut svg, title, from_label, to_label, arrows) {
        // Drawing into a string does not fail; should it, say so in the plot.
        svg = format!(
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="600" height="40"><text x="10" y="25">{}</text></svg>"#,
            escape(&format!("no plot: {e}"))
        );
    }
    svg
}

/// Landmarks as dots, residuals as magnified arrows, on mm axes (plotters'
/// SVG backend: real ticks and labels instead of a hand-placed frame).
fn draw(
    svg: &mut String,
    title: &str,
    from_label: &str,
    to_label: &str,
    arrows: &[Arrow],
) -> Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    let ([cx, cy], half, gain) = frame(arrows);
    let red = RGBColor(0xc0, 0x39, 0x2b);
    let dot = RGBColor(0x2c, 0x3e, 0x50);
    let tip = |a: &Arrow| {
        (
            a.from[0] + gain * (a.to[0] - a.from[0]),
            a.from[1] + gain * (a.to[1] - a.from[1]),
        )
    };
    let root = SVGBackend::with_string(svg, (600, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)?;
    chart
        .configure_mesh()
        .x_desc("base x (mm)")
        .y_desc("base y (mm)")
        .label_style(("sans-serif", 15))
        .light_line_style(WHITE)
        .draw()?;
    chart
        .draw_series(
            arrows.iter().map(|a| {
                PathElement::new(vec![(a.from[0], a.from[1]), tip(a)], red.stroke_width(2))
            }),
        )?
        .label(format!("{to_label} (arrows ×{gain})"))
        .legend(move |(x, y)| PathElement::new(vec![(x - 8, y), (x + 8, y)], red.stroke_width(2)));
    chart.draw_series(
        arrows
            .iter()
            .filter_map(|a| head((a.from[0], a.from[1]), tip(a), 0.05 * half))
            .map(|p| Polygon::new(p, red.filled())),
    )?;
    chart
        .draw_series(arrows.iter().map(|a| {
            EmptyElement::at((a.from[0], a.from[1]))
                + Circle::new((0, 0), 4, dot.filled())
                + Text::new(a.id.to_string(), (6, -18), ("sans-serif", 16))
        }))?
        .label(from_label)
        .legend(move |(x, y)| Circle::new((x, y), 4, dot.filled()));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arrows_point_from_one_set_to_the_other_with_labels() {
        let arrows = [
            Arrow {
                id: 0,
                from: [0.0, 0.0],
                to: [1.0, 0.0],
            },
            Arrow {
                id: 7,
                from: [100.0, 50.0],
                to: [100.0, 51.0],
            },
        ];
        let svg = render("t <x>", "a", "b", &arrows);
        assert!(svg.starts_with("<svg"));
        assert!(svg.contains("t &lt;x&gt;"));
        // Two landmarks and the legend's dot; two arrows with their heads.
        assert_eq!(svg.matches("<circle").count(), 3, "{svg}");
        assert_eq!(svg.matches("<polygon").count(), 2, "{svg}");
        assert!(svg.contains(">\n7\n</text>"), "{svg}");
        assert!(svg.contains("arrows ×20"), "{svg}");
        assert!(svg.contains("base x (mm)") && svg.contains("base y (mm)"));
    }
}
