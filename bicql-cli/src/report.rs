//! The report of `bicql run`: a markdown summary and an SVG plot of true return vs env steps.

use std::fmt::Write as _;

/// A line of the plot.
pub struct Series<'a> {
    pub label: &'a str,
    pub color: &'a str,
    pub points: Vec<(f64, f64)>,
    /// Dashed horizontal reference line (expert, random) rather than a curve.
    pub reference: bool,
}

/// An SVG line chart of `series` (x: env steps, y: true return).
pub fn svg_plot(title: &str, series: &[Series<'_>]) -> String {
    let (w, h, left, right, top, bottom) = (780.0, 420.0, 70.0, 190.0, 40.0, 50.0);
    let xs = series.iter().filter(|s| !s.reference).flat_map(|s| s.points.iter().map(|p| p.0));
    let x_max = xs.fold(1.0f64, f64::max);
    let ys: Vec<f64> = series.iter().flat_map(|s| s.points.iter().map(|p| p.1)).collect();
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
    let px = |x: f64| left + (x / x_max) * (w - left - right);
    let py = |y: f64| top + (1.0 - (y - y_min) / (y_max - y_min)) * (h - top - bottom);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="22" font-size="15" text-anchor="middle">{}</text>"#,
        (left + w - right) / 2.0,
        escape(title)
    );
    // Axes and ticks.
    let _ =
        writeln!(s, r#"<line x1="{left}" y1="{}" x2="{}" y2="{}" stroke="black"/>"#, h - bottom, w - right, h - bottom);
    let _ = writeln!(s, r#"<line x1="{left}" y1="{top}" x2="{left}" y2="{}" stroke="black"/>"#, h - bottom);
    for i in 0..=5 {
        let x = x_max * i as f64 / 5.0;
        let y = y_min + (y_max - y_min) * i as f64 / 5.0;
        let _ =
            writeln!(s, r#"<text x="{:.1}" y="{}" text-anchor="middle">{}</text>"#, px(x), h - bottom + 18.0, human(x));
        let _ = writeln!(s, r#"<text x="{}" y="{:.1}" text-anchor="end">{:.0}</text>"#, left - 6.0, py(y) + 4.0, y);
        let _ = writeln!(
            s,
            r##"<line x1="{left}" y1="{:.1}" x2="{}" y2="{:.1}" stroke="#eee"/>"##,
            py(y),
            w - right,
            py(y)
        );
    }
    let _ =
        writeln!(s, r#"<text x="{}" y="{}" text-anchor="middle">env steps</text>"#, (left + w - right) / 2.0, h - 12.0);
    let _ = writeln!(
        s,
        r#"<text x="16" y="{}" text-anchor="middle" transform="rotate(-90 16 {})">true return</text>"#,
        (top + h - bottom) / 2.0,
        (top + h - bottom) / 2.0
    );
    for (k, series) in series.iter().enumerate() {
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
        let ly = top + 16.0 * k as f64 + 8.0;
        let _ = writeln!(
            s,
            r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{}" stroke-width="2"{dash}/>"#,
            w - right + 10.0,
            w - right + 34.0,
            series.color
        );
        let _ = writeln!(s, r#"<text x="{}" y="{}">{}</text>"#, w - right + 40.0, ly + 4.0, escape(series.label));
    }
    s.push_str("</svg>\n");
    s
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
                Series {
                    label: "SAC on r_θ",
                    color: "#1f77b4",
                    points: vec![(0.0, 10.0), (5000.0, 900.0)],
                    reference: false,
                },
                Series { label: "expert", color: "#2ca02c", points: vec![(0.0, 3000.0)], reference: true },
            ],
        );
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains("SAC on r_θ") && svg.contains("Hopper &lt;test&gt;") && svg.contains("5k"));
    }
}
