//! Line plots as SVG and PNG, drawn by our own code: reward, duration and loss against episode
//! with the 100-episode moving average (the paper's figures), and several runs on one game side
//! by side. One layout feeds both renderers; the PNG's text uses a built-in 5x7 pixel font.

use std::fmt::Write;

/// One line of a plot.
pub struct Series {
    pub label: String,
    pub values: Vec<f64>,
    /// CSS colour.
    pub colour: String,
    /// Thin, light line (raw values) rather than a thick one (averages).
    pub faint: bool,
}

const W: f64 = 720.0;
const H: f64 = 400.0;
const L: f64 = 70.0;
const R: f64 = 20.0;
const T: f64 = 40.0;
const B: f64 = 50.0;

/// Colours for runs laid side by side.
pub const PALETTE: [&str; 6] = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"];

fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-9);
    let raw = span / n as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| span / s <= n as f64)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + 1e-9 {
        out.push(t);
        t += step;
    }
    out
}

/// Where everything goes, in pixels; shared by the SVG and PNG renderers.
struct Layout {
    /// `(label, y)` of horizontal grid lines.
    y_ticks: Vec<(String, f64)>,
    /// `(label, x)` of x-axis labels.
    x_ticks: Vec<(String, f64)>,
    /// Per series: points in pixels.
    lines: Vec<Vec<(f64, f64)>>,
}

fn layout(series: &[Series]) -> Layout {
    let finite = series.iter().flat_map(|s| s.values.iter().copied()).filter(|v| v.is_finite());
    let (mut lo, mut hi) =
        finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        lo -= 1.0;
        hi += 1.0;
    }
    let n = series.iter().map(|s| s.values.len()).max().unwrap_or(1).max(2);
    let x = |i: usize| L + (W - L - R) * i as f64 / (n - 1) as f64;
    let y = |v: f64| T + (H - T - B) * (1.0 - (v - lo) / (hi - lo));
    Layout {
        y_ticks: nice_ticks(lo, hi, 6).into_iter().map(|t| (fmt_tick(t), y(t))).collect(),
        x_ticks: nice_ticks(1.0, n as f64, 8)
            .into_iter()
            .map(|t| (fmt_tick(t), x(t as usize - 1)))
            .collect(),
        lines: series
            .iter()
            .map(|s| {
                s.values
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| v.is_finite())
                    .map(|(i, &v)| (x(i), y(v)))
                    .collect()
            })
            .collect(),
    }
}

/// An SVG line plot of `series` against their index (episode 1, 2, ...).
pub fn line_plot(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> String {
    let lay = layout(series);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{W}" height="{H}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="22" text-anchor="middle" font-size="15">{}</text>"#,
        W / 2.0,
        esc(title)
    );
    for (label, yy) in &lay.y_ticks {
        let _ = writeln!(
            s,
            r##"<line x1="{L}" y1="{yy:.1}" x2="{}" y2="{yy:.1}" stroke="#e5e5e5"/><text x="{}" y="{:.1}" text-anchor="end">{label}</text>"##,
            W - R,
            L - 6.0,
            yy + 4.0
        );
    }
    for (label, xx) in &lay.x_ticks {
        let _ = writeln!(
            s,
            r#"<text x="{xx:.1}" y="{}" text-anchor="middle">{label}</text>"#,
            H - B + 18.0
        );
    }
    let _ = writeln!(
        s,
        r#"<rect x="{L}" y="{T}" width="{}" height="{}" fill="none" stroke="black"/>"#,
        W - L - R,
        H - T - B
    );
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
        (L + W - R) / 2.0,
        H - 10.0,
        esc(x_label)
    );
    let _ = writeln!(
        s,
        r#"<text x="16" y="{}" text-anchor="middle" transform="rotate(-90 16 {})">{}</text>"#,
        (T + H - B) / 2.0,
        (T + H - B) / 2.0,
        esc(y_label)
    );
    for (k, (ser, pts)) in series.iter().zip(&lay.lines).enumerate() {
        let pts: Vec<String> = pts.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
        let (width, opacity) = if ser.faint { (1.0, 0.35) } else { (2.0, 1.0) };
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{}" stroke-width="{width}" stroke-opacity="{opacity}" points="{}"/>"#,
            ser.colour,
            pts.join(" ")
        );
        let ly = T + 14.0 + 16.0 * k as f64;
        let _ = writeln!(
            s,
            r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{}" stroke-width="2" stroke-opacity="{opacity}"/><text x="{}" y="{}">{}</text>"#,
            L + 10.0,
            L + 30.0,
            ser.colour,
            L + 36.0,
            ly + 4.0,
            esc(&ser.label)
        );
    }
    s.push_str("</svg>\n");
    s
}

/// 5x7 glyphs, one row of 5 bits each (high bit left); lowercase letters draw as uppercase.
const FONT: &[(char, [u8; 7])] = &[
    ('A', [14, 17, 17, 31, 17, 17, 17]),
    ('B', [30, 17, 17, 30, 17, 17, 30]),
    ('C', [14, 17, 16, 16, 16, 17, 14]),
    ('D', [30, 17, 17, 17, 17, 17, 30]),
    ('E', [31, 16, 16, 30, 16, 16, 31]),
    ('F', [31, 16, 16, 30, 16, 16, 16]),
    ('G', [14, 17, 16, 23, 17, 17, 15]),
    ('H', [17, 17, 17, 31, 17, 17, 17]),
    ('I', [14, 4, 4, 4, 4, 4, 14]),
    ('J', [7, 2, 2, 2, 2, 18, 12]),
    ('K', [17, 18, 20, 24, 20, 18, 17]),
    ('L', [16, 16, 16, 16, 16, 16, 31]),
    ('M', [17, 27, 21, 21, 17, 17, 17]),
    ('N', [17, 25, 21, 19, 17, 17, 17]),
    ('O', [14, 17, 17, 17, 17, 17, 14]),
    ('P', [30, 17, 17, 30, 16, 16, 16]),
    ('Q', [14, 17, 17, 17, 21, 18, 13]),
    ('R', [30, 17, 17, 30, 20, 18, 17]),
    ('S', [15, 16, 16, 14, 1, 1, 30]),
    ('T', [31, 4, 4, 4, 4, 4, 4]),
    ('U', [17, 17, 17, 17, 17, 17, 14]),
    ('V', [17, 17, 17, 17, 17, 10, 4]),
    ('W', [17, 17, 17, 21, 21, 21, 10]),
    ('X', [17, 17, 10, 4, 10, 17, 17]),
    ('Y', [17, 17, 10, 4, 4, 4, 4]),
    ('Z', [31, 1, 2, 4, 8, 16, 31]),
    ('0', [14, 17, 19, 21, 25, 17, 14]),
    ('1', [4, 12, 4, 4, 4, 4, 14]),
    ('2', [14, 17, 1, 2, 4, 8, 31]),
    ('3', [31, 2, 4, 2, 1, 17, 14]),
    ('4', [2, 6, 10, 18, 31, 2, 2]),
    ('5', [31, 16, 30, 1, 1, 17, 14]),
    ('6', [6, 8, 16, 30, 17, 17, 14]),
    ('7', [31, 1, 2, 4, 8, 8, 8]),
    ('8', [14, 17, 17, 14, 17, 17, 14]),
    ('9', [14, 17, 17, 15, 1, 2, 12]),
    ('.', [0, 0, 0, 0, 0, 12, 12]),
    ('-', [0, 0, 0, 31, 0, 0, 0]),
    ('+', [0, 4, 4, 31, 4, 4, 0]),
    ('(', [2, 4, 8, 8, 8, 4, 2]),
    (')', [8, 4, 2, 2, 2, 4, 8]),
    (':', [0, 12, 12, 0, 12, 12, 0]),
    ('/', [0, 1, 2, 4, 8, 16, 0]),
    ('_', [0, 0, 0, 0, 0, 0, 31]),
    ('%', [24, 25, 2, 4, 8, 19, 3]),
    (',', [0, 0, 0, 0, 12, 4, 8]),
    ('=', [0, 0, 31, 0, 31, 0, 0]),
    ('k', [16, 16, 18, 20, 24, 20, 18]),
];

struct Canvas {
    w: usize,
    h: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn blend(&mut self, x: i64, y: i64, c: [u8; 3], alpha: f32) {
        if x < 0 || y < 0 || x as usize >= self.w || y as usize >= self.h {
            return;
        }
        let i = (y as usize * self.w + x as usize) * 3;
        for (dst, &src) in self.rgb[i..i + 3].iter_mut().zip(&c) {
            *dst = (*dst as f32 * (1.0 - alpha) + src as f32 * alpha).round() as u8;
        }
    }
    fn line(
        &mut self,
        (x0, y0): (f64, f64),
        (x1, y1): (f64, f64),
        c: [u8; 3],
        alpha: f32,
        width: i64,
    ) {
        let steps = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as usize;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (x, y) = ((x0 + (x1 - x0) * t).round() as i64, (y0 + (y1 - y0) * t).round() as i64);
            for d in 0..width {
                self.blend(x, y + d, c, alpha);
            }
        }
    }
    /// Text with its left edge at `x` and top at `y`, `scale` pixels per font pixel.
    fn text(&mut self, x: f64, y: f64, text: &str, scale: i64) {
        let mut cx = x.round() as i64;
        for ch in text.chars() {
            let up = ch.to_ascii_uppercase();
            if let Some((_, rows)) = FONT.iter().find(|(g, _)| *g == ch || *g == up) {
                for (r, bits) in rows.iter().enumerate() {
                    for col in 0..5 {
                        if bits & (16 >> col) != 0 {
                            for dy in 0..scale {
                                for dx in 0..scale {
                                    self.blend(
                                        cx + col * scale + dx,
                                        y.round() as i64 + r as i64 * scale + dy,
                                        [0, 0, 0],
                                        1.0,
                                    );
                                }
                            }
                        }
                    }
                }
            }
            cx += 6 * scale;
        }
    }
}

fn text_width(text: &str, scale: i64) -> f64 {
    (text.chars().count() as i64 * 6 * scale) as f64
}

fn hex_colour(c: &str) -> [u8; 3] {
    let v = u32::from_str_radix(c.trim_start_matches('#'), 16).unwrap_or(0);
    [(v >> 16) as u8, (v >> 8) as u8, v as u8]
}

/// The same plot as [`line_plot`], as PNG bytes.
pub fn line_plot_png(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> Vec<u8> {
    let lay = layout(series);
    let mut c =
        Canvas { w: W as usize, h: H as usize, rgb: vec![255; W as usize * H as usize * 3] };
    c.text((W - text_width(title, 2)) / 2.0, 8.0, title, 2);
    for (label, yy) in &lay.y_ticks {
        c.line((L, *yy), (W - R, *yy), [229, 229, 229], 1.0, 1);
        c.text(L - 6.0 - text_width(label, 1), yy - 3.0, label, 1);
    }
    for (label, xx) in &lay.x_ticks {
        c.text(xx - text_width(label, 1) / 2.0, H - B + 8.0, label, 1);
    }
    for (a, b) in [
        ((L, T), (W - R, T)),
        ((L, H - B), (W - R, H - B)),
        ((L, T), (L, H - B)),
        ((W - R, T), (W - R, H - B)),
    ] {
        c.line(a, b, [0, 0, 0], 1.0, 1);
    }
    c.text((L + W - R - text_width(x_label, 1)) / 2.0, H - 18.0, x_label, 1);
    c.text(4.0, T - 12.0, y_label, 1);
    for (k, (ser, pts)) in series.iter().zip(&lay.lines).enumerate() {
        let colour = hex_colour(&ser.colour);
        let (width, alpha) = if ser.faint { (1, 0.35) } else { (2, 1.0) };
        for w in pts.windows(2) {
            c.line(w[0], w[1], colour, alpha, width);
        }
        let ly = T + 14.0 + 16.0 * k as f64;
        c.line((L + 10.0, ly), (L + 30.0, ly), colour, alpha, 2);
        c.text(L + 36.0, ly - 3.0, &ser.label, 1);
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, W as u32, H as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().expect("in-memory PNG header");
        w.write_image_data(&c.rgb).expect("in-memory PNG data");
    }
    out
}

fn fmt_tick(t: f64) -> String {
    let t = if t.abs() < 1e-9 { 0.0 } else { t };
    if t.abs() >= 1e4 {
        format!("{:.0}k", t / 1e3)
    } else if t.fract().abs() < 1e-9 {
        format!("{t:.0}")
    } else {
        format!("{t:.2}")
    }
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}
