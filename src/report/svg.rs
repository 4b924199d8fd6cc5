//! A line chart as a standalone SVG document, written by hand: a title, axes with tick
//! labels at round values, grid lines, one polyline per series (broken at non-finite
//! values, with markers when there are few points) and a legend beside the plot.
use std::fmt::Write as _;

/// Width and height of the whole chart, in pixels.
const WIDTH: f64 = 880.0;
const HEIGHT: f64 = 460.0;
/// The plot area: left, top, right, bottom edges.
const LEFT: f64 = 86.0;
const TOP: f64 = 52.0;
const RIGHT: f64 = 640.0;
const BOTTOM: f64 = 396.0;
/// Series with at most this many points get a marker on each.
const MARKERS_UP_TO: usize = 60;
/// About this many ticks per axis.
const TICKS: f64 = 6.0;

/// Line colours, in series order (distinguishable, also in grey scale by dash).
const COLORS: [&str; 8] = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#17becf", "#7f7f7f"];

/// One curve of a chart.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Series {
    /// The legend's entry.
    pub(crate) name: String,
    /// (x, y) in order of x; non-finite values break the line.
    pub(crate) points: Vec<(f64, f64)>,
    /// Drawn dashed (a reference, or the second of a pair).
    pub(crate) dashed: bool,
}

/// A chart: what it shows and its curves.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Chart {
    /// Above the plot.
    pub(crate) title: String,
    /// Under the x axis, with its unit.
    pub(crate) x_label: String,
    /// Beside the y axis, with its unit.
    pub(crate) y_label: String,
    /// The curves, in legend order.
    pub(crate) series: Vec<Series>,
}

impl Chart {
    /// Whether any series has a finite point to draw.
    pub(crate) fn has_data(&self) -> bool {
        self.series.iter().flat_map(|s| &s.points).any(|(x, y)| x.is_finite() && y.is_finite())
    }

    /// The chart as an SVG document.
    pub(crate) fn to_svg(&self) -> String {
        let finite: Vec<(f64, f64)> = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        let x_axis = Axis::spanning(finite.iter().map(|p| p.0));
        let y_axis = Axis::spanning(finite.iter().map(|p| p.1));
        let px = |x: f64| LEFT + (x - x_axis.lo) / (x_axis.hi - x_axis.lo) * (RIGHT - LEFT);
        let py = |y: f64| BOTTOM - (y - y_axis.lo) / (y_axis.hi - y_axis.lo) * (BOTTOM - TOP);

        let mut s = String::new();
        let _ = writeln!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" viewBox="0 0 {WIDTH} {HEIGHT}" font-family="sans-serif" font-size="12">"#
        );
        let _ = writeln!(s, r#"<rect width="{WIDTH}" height="{HEIGHT}" fill="white"/>"#);
        let _ = writeln!(
            s,
            r#"<text x="{}" y="28" font-size="16" text-anchor="middle">{}</text>"#,
            (LEFT + RIGHT) / 2.0,
            escape(&self.title)
        );
        // Grid and tick labels.
        for &t in &x_axis.ticks {
            let x = px(t);
            let _ = writeln!(s, r##"<line x1="{x:.2}" y1="{TOP}" x2="{x:.2}" y2="{BOTTOM}" stroke="#e4e4e4"/>"##);
            let _ = writeln!(
                s,
                r#"<text x="{x:.2}" y="{}" text-anchor="middle">{}</text>"#,
                BOTTOM + 18.0,
                x_axis.label(t)
            );
        }
        for &t in &y_axis.ticks {
            let y = py(t);
            let _ = writeln!(s, r##"<line x1="{LEFT}" y1="{y:.2}" x2="{RIGHT}" y2="{y:.2}" stroke="#e4e4e4"/>"##);
            let _ = writeln!(
                s,
                r#"<text x="{}" y="{:.2}" text-anchor="end">{}</text>"#,
                LEFT - 6.0,
                y + 4.0,
                y_axis.label(t)
            );
        }
        let _ = writeln!(
            s,
            r#"<rect x="{LEFT}" y="{TOP}" width="{}" height="{}" fill="none" stroke="black"/>"#,
            RIGHT - LEFT,
            BOTTOM - TOP
        );
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
            (LEFT + RIGHT) / 2.0,
            BOTTOM + 44.0,
            escape(&self.x_label)
        );
        let (yx, yy) = (20.0, (TOP + BOTTOM) / 2.0);
        let _ = writeln!(
            s,
            r#"<text x="{yx}" y="{yy}" text-anchor="middle" transform="rotate(-90 {yx} {yy})">{}</text>"#,
            escape(&self.y_label)
        );
        if !self.has_data() {
            let _ = writeln!(
                s,
                r##"<text x="{}" y="{}" font-size="14" fill="#777" text-anchor="middle">no data in this run yet</text>"##,
                (LEFT + RIGHT) / 2.0,
                (TOP + BOTTOM) / 2.0
            );
        }
        // Curves.
        for (i, series) in self.series.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            let dash = if series.dashed { r#" stroke-dasharray="7 4""# } else { "" };
            for run in finite_runs(&series.points) {
                if run.len() >= 2 {
                    let points: Vec<String> = run.iter().map(|&(x, y)| format!("{:.2},{:.2}", px(x), py(y))).collect();
                    let _ = writeln!(
                        s,
                        r#"<polyline fill="none" stroke="{color}" stroke-width="2"{dash} points="{}"/>"#,
                        points.join(" ")
                    );
                }
                if run.len() == 1 || series.points.len() <= MARKERS_UP_TO {
                    for &(x, y) in run {
                        let _ = writeln!(s, r#"<circle cx="{:.2}" cy="{:.2}" r="2.5" fill="{color}"/>"#, px(x), py(y));
                    }
                }
            }
            // Legend entry.
            let ly = TOP + 10.0 + 20.0 * i as f64;
            let _ = writeln!(
                s,
                r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{color}" stroke-width="2"{dash}/>"#,
                RIGHT + 16.0,
                RIGHT + 44.0
            );
            let _ = writeln!(s, r#"<text x="{}" y="{}">{}</text>"#, RIGHT + 50.0, ly + 4.0, escape(&series.name));
        }
        s.push_str("</svg>\n");
        s
    }
}

/// The maximal runs of consecutive finite points.
fn finite_runs(points: &[(f64, f64)]) -> impl Iterator<Item = &[(f64, f64)]> {
    points.split(|(x, y)| !(x.is_finite() && y.is_finite())).filter(|r| !r.is_empty())
}

/// One axis: its range, rounded out to whole ticks, and the ticks.
#[derive(Debug, Clone, PartialEq)]
struct Axis {
    lo: f64,
    hi: f64,
    step: f64,
    ticks: Vec<f64>,
}

impl Axis {
    /// The axis over `values` (finite ones), widened when they are all one value.
    fn spanning(values: impl Iterator<Item = f64>) -> Axis {
        let (mut lo, mut hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
        if !(lo.is_finite() && hi.is_finite()) {
            (lo, hi) = (0.0, 1.0);
        }
        if hi - lo <= f64::EPSILON * lo.abs().max(hi.abs()).max(f64::MIN_POSITIVE) {
            let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
            (lo, hi) = (lo - pad, hi + pad);
        }
        let step = nice_step((hi - lo) / TICKS);
        let (first, last) = ((lo / step).floor(), (hi / step).ceil());
        let ticks = (0..=(last - first) as usize).map(|k| (first + k as f64) * step).collect();
        Axis { lo: first * step, hi: last * step, step, ticks }
    }

    /// A tick's label, with as many decimals as the step needs.
    fn label(&self, v: f64) -> String {
        let v = if v.abs() < self.step * 1e-9 { 0.0 } else { v };
        let magnitude = self.lo.abs().max(self.hi.abs());
        if magnitude >= 1e6 || (self.step < 1e-4 && magnitude < 1e-3) {
            return format!("{v:.2e}");
        }
        let decimals = (-self.step.log10().floor()).max(0.0) as usize;
        format!("{v:.decimals$}")
    }
}

/// The round step (1, 2 or 5 times a power of ten) nearest above `raw`.
fn nice_step(raw: f64) -> f64 {
    let power = 10f64.powf(raw.log10().floor());
    let fraction = raw / power;
    let nice = if fraction <= 1.0 {
        1.0
    } else if fraction <= 2.0 {
        2.0
    } else if fraction <= 5.0 {
        5.0
    } else {
        10.0
    };
    nice * power
}

/// `text` safe inside an XML (or HTML) element or attribute.
pub(super) fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c if c.is_control() && c != '\n' && c != '\t' => {}
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chart(points: Vec<(f64, f64)>) -> Chart {
        Chart {
            title: "a <b> & c".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![Series { name: "s".into(), points, dashed: false }],
        }
    }

    #[test]
    fn ticks_are_round_and_cover_the_data() {
        let a = Axis::spanning([0.13, 9.7].into_iter());
        assert_eq!((a.lo, a.hi, a.step), (0.0, 10.0, 2.0));
        assert_eq!(a.ticks, [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(a.label(4.0), "4");
        let b = Axis::spanning([-0.031, 0.012].into_iter());
        assert!(b.lo <= -0.031 && b.hi >= 0.012 && b.step == 0.01, "{b:?}");
        assert_eq!(b.label(-0.03), "-0.03");
        // One value: widened around it.
        let c = Axis::spanning([5.0, 5.0].into_iter());
        assert!(c.lo < 5.0 && c.hi > 5.0, "{c:?}");
        let d = Axis::spanning(std::iter::empty());
        assert_eq!((d.lo, d.hi), (0.0, 1.0));
        assert_eq!(Axis::spanning([0.0, 3e7].into_iter()).label(1e7), "1.00e7");
    }

    #[test]
    fn a_chart_escapes_its_text_and_breaks_lines_at_missing_values() {
        let svg =
            chart(vec![(0.0, 1.0), (1.0, 2.0), (2.0, f64::NAN), (3.0, 1.5), (4.0, 1.0), (5.0, f64::NAN), (6.0, 0.0)])
                .to_svg();
        assert!(svg.contains("a &lt;b&gt; &amp; c"), "{svg}");
        assert_eq!(svg.matches("<polyline").count(), 2, "{svg}");
        // Few points: a marker on each finite one, the lone last point included.
        assert_eq!(svg.matches("<circle").count(), 5);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(!svg.contains("NaN"));
    }

    #[test]
    fn only_finite_points_are_data_and_a_chart_without_any_says_so() {
        assert!(chart(vec![(0.0, f64::NAN)]).to_svg().contains("no data"));
        assert!(!chart(vec![(0.0, 1.0)]).to_svg().contains("no data"));
        assert!(!chart(vec![(0.0, f64::NAN), (f64::INFINITY, 1.0)]).has_data());
        assert!(chart(vec![(0.0, 1.0)]).has_data());
        assert!(!chart(vec![]).has_data());
    }
}
