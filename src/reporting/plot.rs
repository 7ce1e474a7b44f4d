//! Figures, drawn with `plotters` into SVG and PNG from one description: lines against episode
//! (raw values faint, the 100-episode moving average bold, as the paper's figures; several runs
//! on one game side by side) and the evaluation matrix as a heatmap. Text is DejaVu Sans,
//! embedded, so no system font library is needed.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// One line of a plot.
pub struct Series {
    pub label: String,
    pub values: Vec<f64>,
    /// CSS colour (`#rrggbb`).
    pub colour: String,
    /// Thin, light line (raw values) rather than a thick one (averages).
    pub faint: bool,
    /// A shaded interval around the line (low, high at each point), such as a confidence band.
    pub band: Option<Vec<(f64, f64)>>,
}

/// Colours for runs laid side by side (matplotlib's first six).
pub const PALETTE: [&str; 6] = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"];

const LINE_SIZE: (u32, u32) = (800, 450);
const FONT: &str = "sans-serif";
/// Room between text and a figure's edges, on each side (and a line figure's chart margin).
const MARGIN: i32 = 12;

/// Registers the embedded font once; every drawing calls it first.
fn fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is embedded and known to parse: a failure here is a build defect.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
    });
}

fn rgb(css: &str) -> RGBColor {
    let hex = css.trim_start_matches('#');
    let byte = |i: usize| u8::from_str_radix(hex.get(i..i + 2).unwrap_or("00"), 16).unwrap_or(0);
    RGBColor(byte(0), byte(2), byte(4))
}

/// What both kinds of line figure draw: points, an optional band `(x, low, high)` under them.
struct Line {
    label: String,
    points: Vec<(f64, f64)>,
    band: Option<Vec<(f64, f64, f64)>>,
    colour: RGBColor,
    faint: bool,
    /// Marks at the points (evaluation points), not just the line through them.
    dots: bool,
}

impl Line {
    /// A [`Series`] against episode (1, 2, ...), non-finite values left out.
    fn from_series(s: &Series) -> Self {
        let finite = |v: f64| v.is_finite();
        let x = |i: usize| i as f64 + 1.0;
        Self {
            label: s.label.clone(),
            points: s
                .values
                .iter()
                .enumerate()
                .filter(|(_, v)| finite(**v))
                .map(|(i, &v)| (x(i), v))
                .collect(),
            band: s.band.as_ref().map(|b| {
                b.iter()
                    .enumerate()
                    .filter(|(_, (l, h))| finite(*l) && finite(*h))
                    .map(|(i, &(l, h))| (x(i), l, h))
                    .collect()
            }),
            colour: rgb(&s.colour),
            faint: s.faint,
            dots: false,
        }
    }

    fn from_xy(s: &XySeries) -> Self {
        Self {
            label: s.label.clone(),
            points: s.points.clone(),
            band: s
                .band
                .as_ref()
                .map(|b| s.points.iter().zip(b).map(|(p, &(l, h))| (p.0, l, h)).collect()),
            colour: rgb(&s.colour),
            faint: false,
            dots: true,
        }
    }
}

/// The range of `values`, padded by 5% (a flat line gets a unit range, nothing finite 0..1).
fn padded_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| (l.min(v), h.max(v)));
    if lo > hi {
        return (0.0, 1.0);
    }
    let pad = if hi > lo { (hi - lo) * 0.05 } else { 0.5 };
    (lo - pad, hi + pad)
}

/// How many x ticks: ten at most, no more than the whole numbers in the range.
fn x_ticks((lo, hi): (f64, f64)) -> usize {
    (hi.floor() - lo.ceil() + 1.0).clamp(2.0, 10.0) as usize
}

/// Decimals a y tick needs: the ticks (about ten, on steps of 1, 2 or 5 times a power of ten)
/// step by 1 or more over a range of 10, by 0.1 or more over a range of 1.
fn y_digits(range: f64) -> usize {
    if range >= 10.0 {
        0
    } else if range >= 1.0 {
        1
    } else {
        2
    }
}

/// The largest title size, 20 down to 12, at which `title` fits a figure `width` pixels wide
/// (a transfer figure's title names two stages and can be long).
fn caption_size(title: &str, width: u32) -> u32 {
    (12..=20).rev().find(|&size| text_line(title, size) <= width as i32).unwrap_or(12)
}

/// One line figure: the styled mesh, dashed vertical `marks`, every band under every line,
/// a legend entry per labelled line (an empty label: none, so one entry can stand for several
/// lines).
fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    axes: (&str, &str),
    x_range: (f64, f64),
    lines: &[Line],
    marks: &[f64],
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let ys = lines.iter().flat_map(|l| {
        let band = l.band.iter().flatten().flat_map(|&(_, lo, hi)| [lo, hi]);
        l.points.iter().map(|p| p.1).chain(band).collect::<Vec<f64>>()
    });
    let (lo, hi) = padded_range(ys);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, caption_size(title, root.dim_in_pixel().0)))
        .margin(MARGIN as u32)
        .x_label_area_size(42)
        .y_label_area_size(64)
        .build_cartesian_2d(x_range.0..x_range.1, lo..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(axes.0)
        .y_desc(axes.1)
        // Ticks on whole numbers (episodes, steps): a short run's axis would repeat "1 1 1 2 2".
        .x_labels(x_ticks(x_range))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| {
            // Rounded first: a tick a hair below zero reads 0, not -0.00.
            let digits = y_digits(hi - lo);
            let unit = 10f64.powi(-(digits as i32));
            let y = (y / unit).round() * unit + 0.0;
            format!("{y:.digits$}")
        })
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .light_line_style(TRANSPARENT)
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()
        .map_err(err)?;
    for &m in marks {
        let dash = RGBColor(120, 120, 120).stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new(vec![(m, lo), (m, hi)], 6, 4, dash))
            .map_err(err)?;
    }
    for l in lines {
        let Some(band) = &l.band else { continue };
        let mut outline: Vec<(f64, f64)> = band.iter().map(|&(x, _, h)| (x, h)).collect();
        outline.extend(band.iter().rev().map(|&(x, lo, _)| (x, lo)));
        chart
            .draw_series(std::iter::once(Polygon::new(outline, l.colour.mix(0.2).filled())))
            .map_err(err)?;
    }
    for l in lines {
        let colour = l.colour;
        let style = if l.faint { colour.mix(0.35).stroke_width(1) } else { colour.stroke_width(2) };
        let series = LineSeries::new(l.points.iter().copied(), style);
        // A line through one point draws nothing: mark it.
        let dots = l.dots || l.points.len() == 1;
        let series = if dots { series.point_size(3) } else { series };
        let drawn = chart.draw_series(series).map_err(err)?;
        if !l.label.is_empty() {
            let band = l.band.is_some();
            drawn.label(l.label.clone()).legend(move |(x, y)| {
                let fill = if band { colour.mix(0.2).filled() } else { WHITE.mix(0.0).filled() };
                EmptyElement::at((x, y))
                    + Rectangle::new([(0, -5), (22, 5)], fill)
                    + PathElement::new(vec![(0, 0), (22, 0)], style)
            });
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(190, 190, 190))
        .draw()
        .map_err(err)?;
    root.present().map_err(err)
}

/// The figure as SVG text and PNG bytes.
fn render(
    title: &str,
    axes: (&str, &str),
    x_range: (f64, f64),
    lines: &[Line],
    marks: &[f64],
) -> (String, Vec<u8>) {
    fonts();
    let mut svg = String::new();
    let area = SVGBackend::with_string(&mut svg, LINE_SIZE).into_drawing_area();
    let drawn = draw(area, title, axes, x_range, lines, marks);
    let svg = drawn.map(|_| svg).unwrap_or_else(|e| failed_svg(&e));
    let (w, h) = LINE_SIZE;
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    let area = BitMapBackend::with_buffer(&mut rgb, LINE_SIZE).into_drawing_area();
    let _ = draw(area, title, axes, x_range, lines, marks);
    (svg, encode_png(&rgb, w, h))
}

/// Lines against episode, as SVG text and PNG bytes.
pub fn line_plot(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> (String, Vec<u8>) {
    let n = series.iter().map(|s| s.values.len()).max().unwrap_or(0).max(2) as f64;
    let lines: Vec<Line> = series.iter().map(Line::from_series).collect();
    // A few episodes: half an episode either side, so the first and last are not on the frame.
    let x_range = if n < 10.0 { (0.5, n + 0.5) } else { (1.0, n) };
    render(title, (x_label, y_label), x_range, &lines, &[])
}

/// A table of numbers as coloured cells: rows down, columns across, each cell coloured by a
/// value in [-1, 1] (blue above 0, red below, white at 0; `None`: grey) with its text written
/// in it.
pub struct Heatmap {
    pub title: String,
    /// What the colour means, written under the title.
    pub subtitle: String,
    pub rows: Vec<String>,
    pub columns: Vec<String>,
    pub colour: Vec<Vec<Option<f64>>>,
    pub text: Vec<Vec<String>>,
}

const CELL: (i32, i32) = (130, 44);

/// Pixels `s` takes in the embedded font at `size` (0 if it cannot be measured), with
/// [`MARGIN`] either side: the width a line of text needs.
fn text_line(s: &str, size: u32) -> i32 {
    fonts();
    (FONT, size).into_font().box_size(s).map_or(0, |(w, _)| w as i32) + 2 * MARGIN
}

/// The row labels' column at least; wider where a label needs it.
const ROW_LABELS: i32 = 260;
const HEAD: i32 = 110;

impl Heatmap {
    /// Where the cells start: after the longest row label.
    fn cells_x(&self) -> i32 {
        self.rows.iter().map(|r| text_line(r, 14)).fold(ROW_LABELS, i32::max)
    }

    fn size(&self) -> (u32, u32) {
        let cells = self.cells_x() + CELL.0 * self.columns.len() as i32 + 20;
        // A matrix of one or two games is narrower than its title and subtitle: fit those too.
        let w = cells.max(text_line(&self.title, 20)).max(text_line(&self.subtitle, 13)).max(420);
        let h = HEAD + CELL.1 * self.rows.len() as i32 + 20;
        (w as u32, h as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        root.fill(&WHITE).map_err(err)?;
        let text = |s: &str, size: u32, at: (i32, i32), pos: Pos, colour: RGBColor| {
            Text::new(s.to_string(), at, (FONT, size).into_font().color(&colour).pos(pos))
        };
        let left = Pos::new(HPos::Left, VPos::Center);
        let centre = Pos::new(HPos::Center, VPos::Center);
        root.draw(&text(&self.title, 20, (MARGIN, 22), left, BLACK)).map_err(err)?;
        root.draw(&text(&self.subtitle, 13, (MARGIN, 48), left, RGBColor(90, 90, 90)))
            .map_err(err)?;
        let cells_x = self.cells_x();
        for (c, name) in self.columns.iter().enumerate() {
            let x = cells_x + CELL.0 * c as i32 + CELL.0 / 2;
            root.draw(&text(name, 14, (x, HEAD - 18), centre, BLACK)).map_err(err)?;
        }
        for (r, name) in self.rows.iter().enumerate() {
            let y0 = HEAD + CELL.1 * r as i32;
            root.draw(&text(name, 14, (MARGIN, y0 + CELL.1 / 2), left, BLACK)).map_err(err)?;
            for c in 0..self.columns.len() {
                let x0 = cells_x + CELL.0 * c as i32;
                let value = self.colour.get(r).and_then(|row| row.get(c)).copied().flatten();
                let fill = cell_colour(value);
                root.draw(&Rectangle::new([(x0, y0), (x0 + CELL.0, y0 + CELL.1)], fill.filled()))
                    .map_err(err)?;
                root.draw(&Rectangle::new(
                    [(x0, y0), (x0 + CELL.0, y0 + CELL.1)],
                    WHITE.stroke_width(2),
                ))
                .map_err(err)?;
                let ink = if value.is_some_and(|v| v.abs() > 0.55) { WHITE } else { BLACK };
                let label =
                    self.text.get(r).and_then(|row| row.get(c)).map(String::as_str).unwrap_or("");
                root.draw(&text(label, 14, (x0 + CELL.0 / 2, y0 + CELL.1 / 2), centre, ink))
                    .map_err(err)?;
            }
        }
        root.present().map_err(err)
    }

    pub fn svg(&self) -> String {
        fonts();
        let mut svg = String::new();
        let drawn = self.draw(SVGBackend::with_string(&mut svg, self.size()).into_drawing_area());
        drawn.map(|_| svg).unwrap_or_else(|e| failed_svg(&e))
    }

    pub fn png(&self) -> Vec<u8> {
        fonts();
        let (w, h) = self.size();
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        let _ = self.draw(BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area());
        encode_png(&rgb, w, h)
    }
}

/// Diverging blue (1) - white (0) - red (-1); grey where there is no value.
fn cell_colour(v: Option<f64>) -> RGBColor {
    let Some(v) = v.filter(|v| v.is_finite()) else { return RGBColor(225, 225, 225) };
    let t = v.clamp(-1.0, 1.0);
    let (end, t) = if t >= 0.0 { ((33.0, 102.0, 172.0), t) } else { ((178.0, 24.0, 43.0), -t) };
    let mix = |e: f64| (247.0 + (e - 247.0) * t).round() as u8;
    RGBColor(mix(end.0), mix(end.1), mix(end.2))
}

fn failed_svg(reason: &str) -> String {
    let reason = reason.replace('&', "&amp;").replace('<', "&lt;");
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"400\" height=\"40\"><text x=\"8\" y=\"24\">figure failed: {reason}</text></svg>"
    )
}

fn encode_png(rgb: &[u8], w: u32, h: u32) -> Vec<u8> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    // Writing to memory cannot fail but for a size mismatch, which the buffer rules out.
    if let Ok(mut writer) = encoder.write_header() {
        let _ = writer.write_image_data(rgb);
    }
    out
}

/// One line of an x-y plot, with an optional band (`low`, `high` per point) around it.
pub struct XySeries {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub band: Option<Vec<(f64, f64)>>,
    pub colour: String,
}

/// An x-y plot with vertical dashed marks at `marks` (stage boundaries), as SVG and PNG.
pub fn xy_plot(
    title: &str,
    axes: (&str, &str),
    series: &[XySeries],
    marks: &[f64],
) -> (String, Vec<u8>) {
    let xs = series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).chain(marks.iter().copied());
    let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| (l.min(x), h.max(x)));
    // 2% of room on the right: the last stage end's dots and dashed line clear of the frame.
    let x_range = if x0 < x1 { (x0.min(0.0), x1 + (x1 - x0.min(0.0)) * 0.02) } else { (0.0, 1.0) };
    let lines: Vec<Line> = series.iter().map(Line::from_xy).collect();
    render(title, axes, x_range, &lines, marks)
}

#[cfg(test)]
mod tests {
    use super::Heatmap;

    /// (width, RGB rows) of a PNG.
    fn decode(png: &[u8]) -> (usize, Vec<u8>) {
        let mut reader = png::Decoder::new(std::io::Cursor::new(png)).read_info().unwrap();
        let mut rgb = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut rgb).unwrap();
        (info.width as usize, rgb)
    }

    /// Each line of text is drawn inside the figure: the subtitle, too wide for one game's
    /// cells, and a row label longer than the labels' column.
    #[test]
    fn a_heatmap_is_wide_enough_for_its_text() {
        let label = "after 3. transfer_from_space_invaders_rehearsal/Phoenix";
        let map = Heatmap {
            title: "one game: evaluation after every stage".into(),
            subtitle: "mean raw score; colour: human-normalized score, or score / the column's \
                       largest |score| (blue above 0, red below)"
                .into(),
            rows: vec![label.into()],
            columns: vec!["ToyCatch".into()],
            colour: vec![vec![None]],
            text: vec![vec![String::new()]],
        };
        let (w, rgb) = decode(&map.png());
        let ink = |x: usize, y: usize| rgb[(y * w + x) * 3..][..3] != [255, 255, 255];
        // The subtitle's line (drawn at y = 48): ink in it, none in the right margin.
        let band = 38..58;
        assert!(band.clone().any(|y| (0..w).any(|x| ink(x, y))), "the subtitle is drawn");
        assert!(
            band.clone().all(|y| (w - 8..w).all(|x| !ink(x, y))),
            "the subtitle runs off the right edge of a {w}-pixel figure"
        );
        // The row's line (the cell from x0 on, 110..154): the label's ink ends before the cell.
        let x0 = map.cells_x() as usize;
        let row = 112..152;
        let last = (0..x0).rev().find(|&x| row.clone().any(|y| ink(x, y))).unwrap();
        assert!(last + 4 < x0, "the label reaches x = {last}, its cell starts at {x0}");
        assert!(last > 260, "the label is longer than the column it had");
    }

    #[test]
    fn a_one_episode_curve_is_drawn_and_its_axis_counts_whole_episodes() {
        let series = super::Series {
            label: "reward".into(),
            values: vec![180.0],
            colour: "#d62728".into(),
            faint: false,
            band: None,
        };
        let (svg, png) = super::line_plot("one episode", "episode", "raw return", &[series]);
        let (w, rgb) = decode(&png);
        let red = rgb.chunks(3).enumerate().filter(|(_, p)| p == &[214, 39, 40]);
        // The legend's sample (top left) is red too: the point is the red below it, mid-height,
        // clear of the axis.
        let (x, y) = red.map(|(i, _)| (i % w, i / w)).find(|&(_, y)| y > 150).expect("a point");
        assert!(x > 120 && y < 300, "the single point at ({x}, {y})");
        assert_eq!(super::x_ticks((1.0, 2.0)), 2);
        assert_eq!(super::x_ticks((1.0, 500.0)), 10);
        let texts: Vec<&str> =
            svg.split("</text>").filter_map(|t| t.rsplit('>').next()).map(str::trim).collect();
        let count = |label: &str| texts.iter().filter(|t| **t == label).count();
        assert_eq!((count("1"), count("2")), (1, 1), "episodes 1 and 2 labelled once: {texts:?}");
    }

    /// A long title is set smaller to fit the figure (at 20 px it ran off both edges), and a
    /// y axis from 2 to 20 reads whole numbers, not "20.00".
    #[test]
    fn a_long_title_fits_and_the_y_axis_has_the_decimals_it_needs() {
        let title = "MinAtar/SpaceInvaders: space_invaders_within_frozen against \
                     space_invaders_scratch, moving average (74), 95% band";
        let series = super::Series {
            label: String::new(),
            values: (0..300).map(|i| 2.0 + 18.0 * i as f64 / 299.0).collect(),
            colour: "#1f77b4".into(),
            faint: false,
            band: None,
        };
        let (svg, png) = super::line_plot(title, "episode", "raw return", &[series]);
        let (w, rgb) = decode(&png);
        let ink = |x: usize, y: usize| rgb[(y * w + x) * 3..][..3] != [255, 255, 255];
        // The caption's line, above the plotting area: drawn, and clear of both edges.
        let band = 4..34;
        assert!(band.clone().any(|y| (0..w).any(|x| ink(x, y))), "the title is drawn");
        let edges = |y: usize| (0..6).chain(w - 6..w).all(|x| !ink(x, y));
        assert!(band.clone().all(edges), "the title runs off the {w}-pixel figure");
        assert!(super::caption_size(title, 800) < 20);
        assert_eq!(super::caption_size("short", 800), 20);
        let texts: Vec<&str> =
            svg.split("</text>").filter_map(|t| t.rsplit('>').next()).map(str::trim).collect();
        assert!(texts.contains(&"20"), "a tick at 20 reads 20: {texts:?}");
        assert!(!texts.iter().any(|t| t.ends_with(".00")), "{texts:?}");
        assert_eq!((super::y_digits(0.5), super::y_digits(5.0), super::y_digits(50.0)), (2, 1, 0));
    }
}
