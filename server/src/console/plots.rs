//! SVG plots of a calibration, like the paper's figures: landmark positions
//! in the robot base frame with residual arrows (Fig. 3: where the camera
//! puts each landmark vs where the tablet model puts it; Figs. 6 and 7: the
//! predicted hand position vs the recorded, touch-compensated one). Pure:
//! a calibration in, an SVG string out.

use std::fmt::Write;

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

fn render(title: &str, from_label: &str, to_label: &str, arrows: &[Arrow]) -> String {
    const W: f64 = 640.0;
    const H: f64 = 480.0;
    const PAD: f64 = 60.0;
    let pts = arrows.iter().flat_map(|a| [a.from, a.to]);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in pts {
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    if arrows.is_empty() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    let span = (x1 - x0).max(y1 - y0).max(1.0);
    let scale = (W - 2.0 * PAD).min(H - 2.0 * PAD) / span;
    // Robot base frame: x to the right, y up.
    let sx = |x: f64| PAD + (x - x0) * scale;
    let sy = |y: f64| H - PAD - (y - y0) * scale;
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
    let mut svg = String::new();
    let _ = write!(
        svg,
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {H}" width="{W}" height="{H}" font-family="sans-serif" font-size="12">
<defs><marker id="arrow" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="6" markerHeight="6" orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" fill="#c0392b"/></marker></defs>
<rect width="{W}" height="{H}" fill="white"/>
<text x="{tx}" y="20" text-anchor="middle" font-size="13">{title}</text>
<text x="{tx}" y="{by}" text-anchor="middle">base x (mm) →   ·   ● {from_label}   → {to_label} (arrows ×{gain})</text>
"##,
        tx = W / 2.0,
        by = H - 15.0,
        title = escape(title),
        from_label = escape(from_label),
        to_label = escape(to_label),
    );
    for a in arrows {
        let (fx, fy) = (sx(a.from[0]), sy(a.from[1]));
        let tx = sx(a.from[0] + gain * (a.to[0] - a.from[0]));
        let ty = sy(a.from[1] + gain * (a.to[1] - a.from[1]));
        let _ = writeln!(
            svg,
            r##"<circle cx="{fx:.1}" cy="{fy:.1}" r="4" fill="#2c3e50"/><line x1="{fx:.1}" y1="{fy:.1}" x2="{tx:.1}" y2="{ty:.1}" stroke="#c0392b" stroke-width="1.5" marker-end="url(#arrow)"/><text x="{lx:.1}" y="{ly:.1}">{id}</text>"##,
            lx = fx + 6.0,
            ly = fy - 6.0,
            id = a.id,
        );
    }
    svg.push_str("</svg>\n");
    svg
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
        assert_eq!(svg.matches("<circle").count(), 2);
        assert_eq!(svg.matches("marker-end").count(), 2);
        assert!(svg.contains(">7</text>"));
        assert!(svg.contains("arrows ×20"), "{svg}");
    }
}
