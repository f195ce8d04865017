//! Plots as inline SVG, drawn here: no scripts, no fonts or files from elsewhere.

use std::fmt::Write;

use super::Histogram;

const W: f64 = 520.0;
const H: f64 = 220.0;
const LEFT: f64 = 44.0;
const BOTTOM: f64 = 64.0;
const TOP: f64 = 22.0;

pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

fn nice_max(v: f64) -> f64 {
    if v <= 0.0 {
        return 1.0;
    }
    let p = 10f64.powf(v.log10().floor());
    for m in [1.0, 2.0, 2.5, 5.0, 10.0] {
        if m * p >= v {
            return m * p;
        }
    }
    10.0 * p
}

fn fmt_num(v: f64) -> String {
    if v == v.trunc() && v.abs() < 1e9 {
        format!("{}", v as i64)
    } else {
        format!("{v:.2}")
    }
}

/// The opening of a plot: the `svg` element with its class and accessible title, and the title drawn.
fn open_plot(class: &str, title: &str) -> String {
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg class="plot {class}" viewBox="0 0 {W} {H}" width="{W}" height="{H}" role="img" aria-label="{t}"><title>{t}</title>"#,
        t = escape(title)
    );
    let _ = write!(s, r##"<text x="{LEFT}" y="14" class="t">{}</text>"##, escape(title));
    s
}

/// A horizontal grid line at image row `y` with its value's label at the left.
fn gridline(s: &mut String, y: f64, label: &str) {
    let _ = write!(
        s,
        r##"<line x1="{LEFT}" x2="{}" y1="{y:.1}" y2="{y:.1}" class="g"/><text x="{}" y="{:.1}" class="a" text-anchor="end">{label}</text>"##,
        W - 10.0,
        LEFT - 4.0,
        y + 3.0
    );
}

/// The axes' titles (the y title turned upright along the axis), and the end of the plot.
fn close_plot(mut s: String, x_label: &str, y_label: &str) -> String {
    let (plot_w, plot_h) = (W - LEFT - 10.0, H - TOP - BOTTOM);
    let _ = write!(s, r##"<text class="a" x="{:.1}" y="{}" text-anchor="middle">{}</text>"##, LEFT + plot_w / 2.0, H - 30.0, escape(x_label));
    let _ = write!(
        s,
        r##"<text class="a" x="10" y="{:.1}" transform="rotate(-90 10 {:.1})" text-anchor="middle">{}</text></svg>"##,
        TOP + plot_h / 2.0,
        TOP + plot_h / 2.0,
        escape(y_label)
    );
    s
}

/// Vertical bars, one per label. `class` names the plot for the page and its tests.
pub fn bars(class: &str, title: &str, labels: &[String], values: &[f64], x_label: &str) -> String {
    let n = labels.len().max(1);
    let max = nice_max(values.iter().copied().fold(0.0, f64::max));
    let plot_w = W - LEFT - 10.0;
    let plot_h = H - TOP - BOTTOM;
    let bw = plot_w / n as f64;
    let mut s = open_plot(class, title);
    for k in 0..=4 {
        let y = TOP + plot_h * (1.0 - k as f64 / 4.0);
        gridline(&mut s, y, &fmt_num(max * k as f64 / 4.0));
    }
    // Labels that would not fit under their bar are drawn slanted.
    let rotate = n > 8 || labels.iter().any(|l| l.chars().count() as f64 * 5.5 > bw);
    for (i, (l, v)) in labels.iter().zip(values).enumerate() {
        let h = if max > 0.0 { plot_h * v / max } else { 0.0 };
        let x = LEFT + bw * i as f64;
        let _ = write!(
            s,
            r##"<rect class="bar" x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}"><title>{}: {}</title></rect>"##,
            x + bw * 0.1,
            TOP + plot_h - h,
            (bw * 0.8).max(1.0),
            h.max(0.0),
            escape(l),
            fmt_num(*v)
        );
        let lx = x + bw / 2.0;
        let ly = TOP + plot_h + 12.0;
        if rotate {
            if i % n.div_ceil(12) == 0 {
                let _ =
                    write!(s, r##"<text class="a" x="{lx:.1}" y="{ly:.1}" text-anchor="end" transform="rotate(-40 {lx:.1} {ly:.1})">{}</text>"##, escape(l));
            }
        } else {
            let _ = write!(s, r##"<text class="a" x="{lx:.1}" y="{ly:.1}" text-anchor="middle">{}</text>"##, escape(l));
        }
    }
    let _ = write!(s, r##"<text class="a" x="{:.1}" y="{}" text-anchor="middle">{}</text></svg>"##, LEFT + plot_w / 2.0, H - 4.0, escape(x_label));
    s
}

pub fn histogram(class: &str, title: &str, h: &Histogram, x_label: &str) -> String {
    let labels: Vec<String> =
        h.edges.windows(2).enumerate().map(|(i, e)| if i + 1 == h.counts.len() { format!("≥{}", fmt_num(e[0])) } else { fmt_num(e[0]) }).collect();
    let values: Vec<f64> = h.counts.iter().map(|c| *c as f64).collect();
    bars(class, title, &labels, &values, x_label)
}

/// Horizontal bars with their values, for the funnel.
pub fn funnel(class: &str, title: &str, steps: &[(String, u64)]) -> String {
    let max = steps.iter().map(|s| s.1).max().unwrap_or(0).max(1) as f64;
    let row = 26.0;
    let h = TOP + row * steps.len() as f64 + 8.0;
    let label_w = 150.0;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg class="plot {class}" viewBox="0 0 {W} {h}" width="{W}" height="{h}" role="img" aria-label="{t}"><title>{t}</title>"#,
        t = escape(title)
    );
    let _ = write!(s, r##"<text x="4" y="14" class="t">{}</text>"##, escape(title));
    for (i, (name, v)) in steps.iter().enumerate() {
        let y = TOP + row * i as f64;
        let w = (W - label_w - 70.0) * *v as f64 / max;
        let _ = write!(
            s,
            r##"<text class="a" x="{:.1}" y="{:.1}" text-anchor="end">{}</text><rect class="bar" x="{label_w}" y="{y:.1}" width="{:.1}" height="{:.1}"><title>{}: {v}</title></rect><text class="a" x="{:.1}" y="{:.1}">{v}</text>"##,
            label_w - 6.0,
            y + 15.0,
            escape(name),
            w.max(1.0),
            row - 6.0,
            escape(name),
            label_w + w + 6.0,
            y + 15.0
        );
    }
    s.push_str("</svg>");
    s
}

/// A line of a scatter plot: its label, its css class, its points.
pub type Curve<'a> = (&'a str, &'a str, &'a [(f64, f64)]);

/// Points with lines through them.
pub fn scatter(class: &str, title: &str, points: &[(f64, f64)], curves: &[Curve], x_label: &str, y_label: &str) -> String {
    let all = points.iter().chain(curves.iter().flat_map(|c| c.2.iter()));
    let (mut x1, mut y0, mut y1) = (0.0f64, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in all {
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let x1 = nice_max(x1);
    if !y0.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    let (y0, y1) = (y0.floor(), y1.ceil().max(y0.floor() + 1.0));
    let plot_w = W - LEFT - 10.0;
    let plot_h = H - TOP - BOTTOM;
    let px = |x: f64| LEFT + plot_w * x / x1;
    // Image rows grow downward, as in the image.
    let py = |y: f64| TOP + plot_h * (y - y0) / (y1 - y0);
    let mut s = open_plot(class, title);
    for k in 0..=4 {
        let y = y0 + (y1 - y0) * k as f64 / 4.0;
        gridline(&mut s, py(y), &fmt_num(y.round()));
        let x = x1 * k as f64 / 4.0;
        let _ = write!(s, r##"<text x="{:.1}" y="{:.1}" class="a" text-anchor="middle">{}</text>"##, px(x), TOP + plot_h + 12.0, fmt_num(x));
    }
    for &(x, y) in points {
        let _ = write!(s, r##"<circle class="pt" cx="{:.1}" cy="{:.1}" r="2"/>"##, px(x), py(y));
    }
    for (i, (label, css, pts)) in curves.iter().enumerate() {
        if pts.is_empty() {
            continue;
        }
        let path: Vec<String> = pts.iter().map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y))).collect();
        let _ = write!(s, r##"<polyline class="{css}" fill="none" points="{}"><title>{}</title></polyline>"##, path.join(" "), escape(label));
        let _ = write!(s, r##"<text class="a {css}" x="{}" y="{}" text-anchor="end">{}</text>"##, W - 12.0, TOP + 12.0 + 12.0 * i as f64, escape(label));
    }
    close_plot(s, x_label, y_label)
}

/// A tick label with as many decimals as the step between ticks needs (0.005, 0.25, 2).
fn tick_label(v: f64, step: f64) -> String {
    let digits = (0..6).find(|d| {
        let scaled = step * 10f64.powi(*d);
        (scaled - scaled.round()).abs() < 1e-6 * scaled.max(1.0)
    });
    format!("{v:.*}", digits.unwrap_or(6) as usize)
}

/// Values against a count from 1 to `slots` (epochs), on a scale from 0 up: one line with its
/// points, each point in the middle of its count's slot, and `marks` drawn as dashed levels (a
/// chance level, a target) with their labels.
pub fn lines(class: &str, title: &str, slots: usize, points: &[(f64, f64)], marks: &[(&str, f64)], x_label: &str, y_label: &str) -> String {
    let x1 = points.iter().map(|p| p.0).fold(slots.max(1) as f64, f64::max);
    let y1 = nice_max(points.iter().map(|p| p.1).chain(marks.iter().map(|m| m.1)).fold(0.0, f64::max));
    let plot_w = W - LEFT - 10.0;
    let plot_h = H - TOP - BOTTOM;
    let px = |x: f64| LEFT + plot_w * (x - 0.5) / x1;
    let py = |y: f64| TOP + plot_h * (1.0 - y / y1);
    let mut s = open_plot(class, title);
    for k in 0..=4 {
        let y = y1 * k as f64 / 4.0;
        gridline(&mut s, py(y), &tick_label(y, y1 / 4.0));
    }
    let step = (x1 / 8.0).ceil().max(1.0);
    let mut x = 1.0;
    while x <= x1 {
        let _ = write!(s, r##"<text x="{:.1}" y="{:.1}" class="a" text-anchor="middle">{}</text>"##, px(x), TOP + plot_h + 12.0, fmt_num(x));
        x += step;
    }
    for (label, y) in marks {
        let _ = write!(
            s,
            r##"<line class="mark" x1="{LEFT}" x2="{}" y1="{:.1}" y2="{:.1}" stroke-dasharray="4 3"/><text class="a" x="{}" y="{:.1}" text-anchor="end">{}</text>"##,
            W - 10.0,
            py(*y),
            py(*y),
            W - 12.0,
            py(*y) - 3.0,
            escape(label)
        );
    }
    if !points.is_empty() {
        let path: Vec<String> = points.iter().map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y))).collect();
        let _ = write!(s, r##"<polyline class="line" fill="none" points="{}"/>"##, path.join(" "));
    }
    for &(x, y) in points {
        let _ = write!(s, r##"<circle class="pt" cx="{:.1}" cy="{:.1}" r="2.5"><title>{}: {y:.4}</title></circle>"##, px(x), py(y), fmt_num(x));
    }
    close_plot(s, x_label, y_label)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The value of `attr` on each element that starts with `open` (for example `<rect class="bar"`).
    fn attrs(svg: &str, open: &str, attr: &str) -> Vec<f64> {
        svg.match_indices(open)
            .map(|(at, _)| {
                let tag = &svg[at..at + svg[at..].find('>').expect("a closed tag")];
                let key = format!(" {attr}=\"");
                let from = tag.find(&key).expect("the attribute") + key.len();
                tag[from..from + tag[from..].find('"').expect("a quoted value")].parse().expect("a number")
            })
            .collect()
    }

    #[test]
    fn text_from_a_dataset_is_escaped_everywhere_it_is_drawn() {
        let hostile = r#"<script>alert("x")</script> & co"#;
        let plots = [
            bars("c", hostile, &[hostile.to_owned()], &[1.0], hostile),
            funnel("c", hostile, &[(hostile.to_owned(), 3)]),
            scatter("c", hostile, &[(1.0, 2.0)], &[(hostile, "line", &[(0.0, 1.0), (1.0, 2.0)])], hostile, hostile),
            lines("c", hostile, 1, &[(1.0, 2.0)], &[(hostile, 0.5)], hostile, hostile),
        ];
        for svg in plots {
            assert!(!svg.contains("<script") && !svg.contains("\"x\""), "{svg}");
            assert!(svg.contains("&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; co"));
            assert_eq!(svg.matches("<svg").count(), 1);
            assert!(svg.ends_with("</svg>"));
        }
    }

    #[test]
    fn bars_stand_in_proportion_on_a_round_scale() {
        let labels: Vec<String> = ["a", "b", "c"].iter().map(|s| s.to_string()).collect();
        let svg = bars("c", "t", &labels, &[10.0, 5.0, 0.0], "x");
        let heights = attrs(&svg, r#"<rect class="bar""#, "height");
        assert_eq!(heights.len(), 3);
        assert!((heights[0] - 2.0 * heights[1]).abs() < 0.11 && heights[2] == 0.0, "{heights:?}");
        // 10 is a round maximum: the tallest bar fills the plot.
        assert!((heights[0] - (H - TOP - BOTTOM)).abs() < 0.06, "{heights:?}");
        for (v, scale) in [(0.0, 1.0), (7.0, 10.0), (23.0, 25.0), (101.0, 200.0), (0.3, 0.5)] {
            assert!((nice_max(v) - scale).abs() < 1e-9, "{v} -> {}", nice_max(v));
        }
        // Nothing to draw is still a plot, without dividing by zero.
        let empty = bars("c", "t", &[], &[], "x");
        assert!(attrs(&empty, r#"<rect class="bar""#, "height").is_empty() && !empty.contains("NaN"));
    }

    #[test]
    fn the_funnel_s_bars_follow_their_counts_and_a_scatter_of_nothing_draws() {
        let steps = [("frames".to_owned(), 40), ("relevant".to_owned(), 10), ("none".to_owned(), 0)];
        let widths = attrs(&funnel("f", "t", &steps), r#"<rect class="bar""#, "width");
        assert!((widths[0] - 4.0 * widths[1]).abs() < 0.21 && widths[2] == 1.0, "{widths:?}");
        let svg = scatter("s", "t", &[], &[], "x", "y");
        assert!(!svg.contains("NaN") && !svg.contains("inf") && svg.ends_with("</svg>"), "{svg}");
    }

    #[test]
    fn lines_rise_with_their_values_from_zero() {
        let svg = lines("l", "t", 3, &[(1.0, 0.5), (2.0, 1.0), (3.0, 0.0)], &[("chance", 0.5)], "epoch", "loss");
        let ys = attrs(&svg, r#"<circle class="pt""#, "cy");
        let bottom = H - BOTTOM;
        // 1.0 is a round maximum: it is drawn at the top, 0 at the bottom, 0.5 halfway.
        assert!((ys[1] - TOP).abs() < 0.06 && (ys[2] - bottom).abs() < 0.06 && (ys[0] - (TOP + bottom) / 2.0).abs() < 0.06, "{ys:?}");
        let xs = attrs(&svg, r#"<circle class="pt""#, "cx");
        assert!(xs[0] < xs[1] && xs[1] < xs[2], "{xs:?}");
        let mark = attrs(&svg, r#"<line class="mark""#, "y1");
        assert!((mark[0] - ys[0]).abs() < 0.06, "{mark:?}");
        // One point stands in the middle, not at an edge.
        let one = attrs(&lines("l", "t", 1, &[(1.0, 1.0)], &[], "x", "y"), r#"<circle class="pt""#, "cx");
        assert!((one[0] - (LEFT + (W - LEFT - 10.0) / 2.0)).abs() < 0.06, "{one:?}");
        // Curves of one run share their axis: the first of four slots is an eighth of the way.
        let first = attrs(&lines("l", "t", 4, &[(1.0, 1.0)], &[], "x", "y"), r#"<circle class="pt""#, "cx");
        assert!((first[0] - (LEFT + (W - LEFT - 10.0) / 8.0)).abs() < 0.06, "{first:?}");
        assert_eq!([tick_label(0.005, 0.005), tick_label(0.75, 0.25), tick_label(2.0, 0.5)], ["0.005", "0.75", "2.0"]);
        let empty = lines("l", "t", 0, &[], &[], "x", "y");
        assert!(!empty.contains("NaN") && !empty.contains("inf") && !empty.contains("polyline"), "{empty}");
    }
}
