//! SVG line charts: the plot of `bicql run`'s report (one panel) and the paper-style figures of
//! `bicql figures` (one panel per task, side by side). Hand-written SVG: a few lines of text
//! that any browser or LaTeX toolchain opens, with no plotting dependency.

use std::fmt::Write as _;

/// A line of a panel.
pub struct Series<'a> {
    /// The legend's text.
    pub label: &'a str,
    /// An SVG colour for the line, its band and its legend entry, e.g. `#1f77b4` (written into
    /// the attributes as is).
    pub color: &'a str,
    /// `(x, y)` points in drawing order: env steps and true return; for a reference line, one
    /// point whose `y` is the level.
    pub points: Vec<(f64, f64)>,
    /// Dashed horizontal reference line (expert, random, an offline baseline) rather than a curve.
    pub reference: bool,
    /// A shaded band around the curve: `(x, low, high)` (e.g. the range over seeds); empty for none.
    pub band: Vec<(f64, f64, f64)>,
}

impl<'a> Series<'a> {
    /// A curve of `(env steps, return)` points.
    pub fn curve(label: &'a str, color: &'a str, points: Vec<(f64, f64)>) -> Self {
        Series { label, color, points, reference: false, band: Vec::new() }
    }

    /// A dashed horizontal line at `y` across the panel.
    pub fn level(label: &'a str, color: &'a str, y: f64) -> Self {
        Series { label, color, points: vec![(0.0, y)], reference: true, band: Vec::new() }
    }
}

/// One chart: a title and its series (x: env steps, y: true return).
pub struct Panel<'a> {
    /// The panel's title, drawn centred at its top.
    pub title: String,
    /// The lines, drawn in order (later ones on top).
    pub series: Vec<Series<'a>>,
}

/// A one-panel chart with its legend on the right (the report of `bicql run`).
pub fn svg_plot(title: &str, series: &[Series<'_>]) -> String {
    let (w, h, legend) = (780.0, 420.0, 190.0);
    let mut s = header(w, h);
    draw_panel(&mut s, (0.0, 0.0, w - legend, h), title, series, true);
    draw_legend(&mut s, w - legend + 10.0, 48.0, &series.iter().collect::<Vec<_>>(), Layout::Column);
    s.push_str("</svg>\n");
    s
}

/// Panels side by side (`columns` per row) under a title and a subtitle, with one legend (the
/// labels of every panel, first seen first) below them: the layout of the paper's figures.
pub fn svg_figure(title: &str, subtitle: &str, panels: &[Panel<'_>], columns: usize) -> String {
    let columns = columns.clamp(1, panels.len().max(1));
    let rows = panels.len().div_ceil(columns).max(1);
    let (pw, ph, top, legend) = (360.0, 300.0, 52.0, 36.0);
    // At least wide enough for the titles and the legend; the panels are centred.
    let w = (pw * columns as f64).max(720.0);
    let (h, margin) = (top + ph * rows as f64 + legend, (w - pw * columns as f64) / 2.0);
    let mut s = header(w, h);
    let _ = writeln!(s, r#"<text x="{}" y="22" font-size="16" text-anchor="middle">{}</text>"#, w / 2.0, escape(title));
    let _ =
        writeln!(s, r##"<text x="{}" y="42" fill="#444" text-anchor="middle">{}</text>"##, w / 2.0, escape(subtitle));
    for (k, panel) in panels.iter().enumerate() {
        let (x0, y0) = (margin + pw * (k % columns) as f64, top + ph * (k / columns) as f64);
        draw_panel(&mut s, (x0, y0, pw, ph), &panel.title, &panel.series, k % columns == 0);
    }
    let mut seen: Vec<&Series<'_>> = Vec::new();
    for series in panels.iter().flat_map(|p| &p.series) {
        if !seen.iter().any(|s| s.label == series.label) {
            seen.push(series);
        }
    }
    draw_legend(&mut s, 20.0, h - legend / 2.0, &seen, Layout::Row);
    s.push_str("</svg>\n");
    s
}

fn header(w: f64, h: f64) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    s
}

/// Draws one chart into the box `(x0, y0, width, height)`.
fn draw_panel(s: &mut String, (x0, y0, w, h): (f64, f64, f64, f64), title: &str, series: &[Series<'_>], y_label: bool) {
    let (left, right, top, bottom) = (x0 + 70.0, x0 + w - 16.0, y0 + 40.0, y0 + h - 50.0);
    let xs = series.iter().filter(|s| !s.reference).flat_map(|s| s.points.iter().map(|p| p.0));
    let x_max = xs.fold(1.0f64, f64::max);
    let ys: Vec<f64> = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1).chain(s.band.iter().flat_map(|b| [b.1, b.2])))
        .filter(|y| y.is_finite())
        .collect();
    let (mut y_min, mut y_max) =
        (ys.iter().copied().fold(f64::INFINITY, f64::min), ys.iter().copied().fold(f64::NEG_INFINITY, f64::max));
    if !y_min.is_finite() || !y_max.is_finite() {
        (y_min, y_max) = (0.0, 1.0);
    }
    if y_max - y_min < 1e-9 {
        y_max = y_min + 1.0;
    }
    let pad = 0.05 * (y_max - y_min);
    let (y_min, y_max) = (y_min - pad, y_max + pad);
    let px = |x: f64| left + (x / x_max) * (right - left);
    let py = |y: f64| top + (1.0 - (y - y_min) / (y_max - y_min)) * (bottom - top);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" font-size="14" text-anchor="middle">{}</text>"#,
        (left + right) / 2.0,
        y0 + 24.0,
        escape(title)
    );
    // Axes, ticks and grid.
    let _ = writeln!(s, r#"<line x1="{left}" y1="{bottom}" x2="{right}" y2="{bottom}" stroke="black"/>"#);
    let _ = writeln!(s, r#"<line x1="{left}" y1="{top}" x2="{left}" y2="{bottom}" stroke="black"/>"#);
    for i in 0..=5 {
        let x = x_max * i as f64 / 5.0;
        let _ = writeln!(s, r#"<text x="{:.1}" y="{}" text-anchor="middle">{}</text>"#, px(x), bottom + 18.0, human(x));
    }
    // Round y ticks (1, 2 or 5 times a power of ten apart), about five of them.
    // Counted, not accumulated: a range narrower than the float spacing of its values (1e8 and
    // the next float) would otherwise never pass y_max. At most a dozen.
    let step = nice_step((y_max - y_min) / 5.0);
    let first = (y_min / step).ceil() * step;
    for k in 0..12 {
        let y = first + k as f64 * step;
        if y.partial_cmp(&y_max).is_none_or(|o| o.is_gt()) {
            break;
        }
        let _ =
            writeln!(s, r#"<text x="{}" y="{:.1}" text-anchor="end">{}</text>"#, left - 6.0, py(y) + 4.0, human_y(y));
        let _ = writeln!(s, r##"<line x1="{left}" y1="{:.1}" x2="{right}" y2="{:.1}" stroke="#eee"/>"##, py(y), py(y));
    }
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">env steps</text>"#,
        (left + right) / 2.0,
        y0 + h - 12.0
    );
    if y_label {
        let mid = (top + bottom) / 2.0;
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{mid}" text-anchor="middle" transform="rotate(-90 {} {mid})">true return</text>"#,
            x0 + 16.0,
            x0 + 16.0
        );
    }
    for series in series {
        if !series.band.is_empty() {
            let upper = series.band.iter().map(|&(x, _, hi)| format!("{:.1},{:.1}", px(x), py(hi)));
            let lower = series.band.iter().rev().map(|&(x, lo, _)| format!("{:.1},{:.1}", px(x), py(lo)));
            let _ = writeln!(
                s,
                r#"<polygon fill="{}" fill-opacity="0.18" stroke="none" points="{}"/>"#,
                series.color,
                upper.chain(lower).collect::<Vec<_>>().join(" ")
            );
        }
        let points: Vec<String> = if series.reference {
            let y = series.points.first().map_or(0.0, |p| p.1);
            vec![format!("{:.1},{:.1}", px(0.0), py(y)), format!("{:.1},{:.1}", px(x_max), py(y))]
        } else {
            series.points.iter().map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y))).collect()
        };
        let dash = if series.reference { r#" stroke-dasharray="6 4""# } else { "" };
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{}" stroke-width="2"{dash} points="{}"/>"#,
            series.color,
            points.join(" ")
        );
    }
}

/// How a legend's entries follow each other.
#[derive(Clone, Copy, PartialEq)]
enum Layout {
    Column,
    Row,
}

/// A legend starting at `(x, y)`: a line sample and the label of each series.
fn draw_legend(s: &mut String, x: f64, y: f64, series: &[&Series<'_>], layout: Layout) {
    let (mut x, mut y) = (x, y);
    for series in series {
        let dash = if series.reference { r#" stroke-dasharray="6 4""# } else { "" };
        let _ = writeln!(
            s,
            r#"<line x1="{x}" y1="{y}" x2="{}" y2="{y}" stroke="{}" stroke-width="2"{dash}/>"#,
            x + 24.0,
            series.color
        );
        let _ = writeln!(s, r#"<text x="{}" y="{}">{}</text>"#, x + 30.0, y + 4.0, escape(series.label));
        match layout {
            Layout::Column => y += 16.0,
            Layout::Row => x += 50.0 + 7.0 * series.label.chars().count() as f64,
        }
    }
}

/// The round number (1, 2 or 5 × 10^k) nearest above `raw`.
fn nice_step(raw: f64) -> f64 {
    let power = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0].into_iter().map(|m| m * power).find(|&s| s >= raw).unwrap_or(10.0 * power)
}

fn human_y(y: f64) -> String {
    // -0 and float residue (2.9999…e3) print as the round number they are.
    let rounded = (y * 1e6).round() / 1e6;
    if rounded == 0.0 {
        "0".into()
    } else {
        format!("{rounded}")
    }
}

fn human(x: f64) -> String {
    if x >= 1e6 {
        format!("{:.1}M", x / 1e6)
    } else if x >= 1e3 {
        format!("{:.0}k", x / 1e3)
    } else {
        format!("{x:.0}")
    }
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plot_has_every_series_and_its_label() {
        let svg = svg_plot(
            "Hopper <test>",
            &[
                Series::curve("SAC on r_θ", "#1f77b4", vec![(0.0, 10.0), (5000.0, 900.0)]),
                Series::level("expert", "#2ca02c", 3000.0),
            ],
        );
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains("SAC on r_θ") && svg.contains("Hopper &lt;test&gt;") && svg.contains("5k"));
    }

    #[test]
    fn a_range_narrower_than_its_float_spacing_still_ends() {
        // 1e8 and the next float: the tick step is below the spacing, so y += step never moved.
        let next = f64::from_bits(1e8f64.to_bits() + 1);
        let svg = svg_plot("flat", &[Series::curve("r", "#000", vec![(0.0, 1e8), (1.0, next)])]);
        assert!(svg.trim_end().ends_with("</svg>") && svg.matches("stroke=\"#eee\"").count() <= 12);
        let svg = svg_plot("nan", &[Series::curve("r", "#000", vec![(0.0, f64::NAN), (1.0, 1.0)])]);
        assert!(svg.trim_end().ends_with("</svg>"));
    }

    #[test]
    fn a_figure_has_one_panel_per_task_one_band_per_banded_curve_and_one_legend() {
        let panel = |title: &str| Panel {
            title: title.into(),
            series: vec![
                Series {
                    band: vec![(0.0, 0.0, 20.0), (1e5, 800.0, 1200.0)],
                    ..Series::curve("BiCQL-ML", "#1f77b4", vec![(0.0, 10.0), (1e5, 1000.0)])
                },
                Series::level("expert", "#2ca02c", 3000.0),
            ],
        };
        let panels = [panel("Hopper-v4"), panel("Walker2d-v4"), panel("Ant-v4")];
        let svg = svg_figure("1 expert trajectory", "mean over seeds", &panels, 4);
        assert_eq!(svg.matches("<polyline").count(), 6);
        assert_eq!(svg.matches("<polygon").count(), 3);
        assert!(svg.contains("Walker2d-v4") && svg.contains("100k"));
        assert!(svg.contains(">1000</text>") && svg.contains(">2000</text>"), "round y ticks");
        // The legend names each label once, however many panels use it.
        assert_eq!(svg.matches(">BiCQL-ML</text>").count(), 1);
        assert!(svg.contains(r#"width="1080""#), "three panels of 360 side by side");
    }
}
