//! The charts of `vknerf-bench quality`, drawn with plotters into memory and
//! written atomically as PNG and SVG: held-out PSNR against training time
//! (one line per run) and a stacked bar chart of device time per step by stage.
//!
//! Text is rasterised with ab_glyph from a TrueType font read at run time
//! (DejaVu Sans from Debian's fonts-dejavu-core, which tools/setup.sh
//! installs; `VKNERF_FONT` names another), so no font-kit / fontconfig
//! libraries are linked.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::error::{Error, Result};

/// Where the chart font is looked for, after `VKNERF_FONT`.
pub const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers the font once as plotters' "sans-serif".
fn ensure_font() -> Result<()> {
    static FONT: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let candidates: Vec<PathBuf> = std::env::var_os("VKNERF_FONT")
            .map(PathBuf::from)
            .into_iter()
            .chain(FONT_PATHS.iter().map(PathBuf::from))
            .collect();
        let path = candidates.iter().find(|p| p.is_file()).ok_or_else(|| {
            format!(
                "no chart font: none of {} exists; install fonts-dejavu-core (tools/setup.sh) \
                 or set VKNERF_FONT to a .ttf file",
                candidates
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })?;
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{}: not a TrueType font", path.display()))
    })
    .clone()
    .map_err(Error::Invalid)
}

/// One line of the PSNR chart: (seconds, PSNR dB) points.
#[derive(Debug, Clone)]
pub struct Line {
    /// Legend label.
    pub label: String,
    /// (x, y) points in order.
    pub points: Vec<(f64, f64)>,
}

/// One bar of the stage chart: stage name and milliseconds per step.
#[derive(Debug, Clone)]
pub struct Bar {
    /// Axis label.
    pub label: String,
    /// (stage, ms) segments, bottom first.
    pub segments: Vec<(String, f64)>,
}

fn chart_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("chart {}: {e}", path.display()))
}

/// A chart that draws on any plotters backend.
trait Draw {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String>;
}

/// Draws `chart` into a PNG at `png` and an SVG at `svg`, both `size` pixels.
fn render_both(png: &Path, svg: &Path, size: (u32, u32), chart: &impl Draw) -> Result<()> {
    ensure_font()?;
    let mut pixels = vec![0u8; 3 * size.0 as usize * size.1 as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area();
        chart.draw(&root).map_err(|e| chart_err(png, e))?;
        root.present().map_err(|e| chart_err(png, e))?;
    }
    let img = image::RgbImage::from_raw(size.0, size.1, pixels)
        .ok_or_else(|| chart_err(png, "pixel buffer size"))?;
    let mut encoded = std::io::Cursor::new(Vec::new());
    img.write_to(&mut encoded, image::ImageFormat::Png)
        .map_err(|e| chart_err(png, e))?;
    crate::io::write_atomic(png, encoded.get_ref())?;
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
        chart.draw(&root).map_err(|e| chart_err(svg, e))?;
        root.present().map_err(|e| chart_err(svg, e))?;
    }
    crate::io::write_atomic(svg, text.as_bytes())
}

/// Lines of (x, y) points with labelled axes.
struct LineChart<'a> {
    title: &'a str,
    x_desc: &'a str,
    y_desc: &'a str,
    lines: &'a [Line],
    /// A dot at every point (few points: PSNR checkpoints).
    dots: bool,
    /// The y axis from 0 (memory, loss), or around the data +- 1 (PSNR).
    y_from_zero: bool,
    legend: SeriesLabelPosition,
}

impl Draw for LineChart<'_> {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        line_draw(root, self)
    }
}

struct StageChart<'a> {
    title: &'a str,
    bars: &'a [Bar],
}

impl Draw for StageChart<'_> {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        stages_draw(root, self.title, self.bars)
    }
}

/// A palette that stays apart in print and on screen (also `fit_image`'s):
/// series `i`'s colour, as (r, g, b).
pub fn series_rgb(i: usize) -> (u8, u8, u8) {
    color(i).rgb()
}

pub(crate) fn color(i: usize) -> RGBColor {
    const P: [RGBColor; 14] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
        RGBColor(0, 0, 128),
        RGBColor(128, 0, 0),
        RGBColor(0, 100, 60),
        RGBColor(60, 60, 60),
    ];
    P[i % P.len()]
}

/// Generic over the backend (plotters' error types differ per backend).
fn line_draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &LineChart,
) -> std::result::Result<(), String> {
    let (title, lines) = (c.title, c.lines);
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let pts = lines.iter().flat_map(|l| l.points.iter());
    let x_max = pts.clone().map(|p| p.0).fold(1.0f64, f64::max) * 1.05;
    let y_min = pts.clone().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let y_max = pts.map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    let (y_min, y_max) = match (y_min.is_finite(), c.y_from_zero) {
        (true, false) => ((y_min - 1.0).floor(), (y_max + 1.0).ceil()),
        (true, true) => (0.0, (y_max * 1.15).max(1e-9)),
        (false, _) => (0.0, 40.0),
    };
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(72)
        .build_cartesian_2d(0.0..x_max, y_min..y_max)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(c.x_desc)
        .y_desc(c.y_desc)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(e)?;
    let (dots, legend) = (c.dots, c.legend.clone());
    for (i, l) in lines.iter().enumerate() {
        let c = color(i);
        if let [p] = l.points[..] {
            // A single figure (a peer's): a large outlined triangle, which
            // a line of one point would leave as a dot among the others.
            // (plotters fills its markers: a black one under the colour
            // draws the outline.)
            chart
                .draw_series([TriangleMarker::new(p, 12, BLACK.filled())])
                .map_err(e)?;
            chart
                .draw_series([TriangleMarker::new(p, 9, c.filled())])
                .map_err(e)?
                .label(l.label.clone())
                .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 6, c.filled()));
            continue;
        }
        chart
            .draw_series(LineSeries::new(l.points.iter().copied(), c.stroke_width(2)))
            .map_err(e)?
            .label(l.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        if dots {
            chart
                .draw_series(l.points.iter().map(|&p| Circle::new(p, 4, c.filled())))
                .map_err(e)?;
        }
    }
    chart
        .configure_series_labels()
        .position(legend)
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    Ok(())
}

fn stages_draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    bars: &[Bar],
) -> std::result::Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    // Stage names in first-seen order, one colour each.
    let mut stages: Vec<String> = Vec::new();
    for b in bars {
        for (s, _) in &b.segments {
            if !stages.contains(s) {
                stages.push(s.clone());
            }
        }
    }
    // Headroom above the tallest bar for its label's three lines.
    let y_max = bars
        .iter()
        .map(|b| b.segments.iter().map(|s| s.1).sum::<f64>())
        .fold(1.0f64, f64::max)
        * 1.2;
    let n = bars.len().max(1);
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(72)
        .right_y_label_area_size(0)
        // Room on the right for the legend (about as wide as two bars and a half).
        .build_cartesian_2d(0.0..(2.5 * n as f64 + 1.0), 0.0..y_max)
        .map_err(e)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_label_formatter(&|_| String::new())
        .y_desc("device ms per training step")
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(e)?;
    for (k, stage) in stages.iter().enumerate() {
        let c = color(k);
        let rects: Vec<Rectangle<(f64, f64)>> = bars
            .iter()
            .enumerate()
            .filter_map(|(i, b)| {
                let below: f64 = b
                    .segments
                    .iter()
                    .take_while(|s| &s.0 != stage)
                    .map(|s| s.1)
                    .sum();
                let ms = b.segments.iter().find(|s| &s.0 == stage)?.1;
                let x = i as f64 + 0.5;
                Some(Rectangle::new(
                    [(x - 0.3, below), (x + 0.3, below + ms)],
                    c.filled(),
                ))
            })
            .collect();
        chart
            .draw_series(rects)
            .map_err(e)?
            .label(stage.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], c.filled()));
    }
    // Each bar's label centred above it, a word a line (a label on one line
    // is wider than a bar's spacing), then its total.
    let label_style = ("sans-serif", 14)
        .into_font()
        .into_text_style(root)
        .pos(Pos::new(HPos::Center, VPos::Bottom));
    let line = 0.035 * y_max;
    chart
        .draw_series(bars.iter().enumerate().flat_map(|(i, b)| {
            let total: f64 = b.segments.iter().map(|s| s.1).sum();
            let mut lines: Vec<String> = b.label.split_whitespace().map(String::from).collect();
            lines.push(format!("{total:.0} ms"));
            let n_lines = lines.len();
            let style = label_style.clone();
            lines.into_iter().enumerate().map(move |(k, text)| {
                let y = total + 0.01 * y_max + (n_lines - 1 - k) as f64 * line;
                Text::new(text, (i as f64 + 0.5, y), style.clone())
            })
        }))
        .map_err(e)?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    Ok(())
}

/// PSNR against training time, one line per run, as `stem.png` and `stem.svg`.
pub fn psnr_chart(stem: &Path, title: &str, lines: &[Line]) -> Result<(PathBuf, PathBuf)> {
    let (png, svg) = (stem.with_extension("png"), stem.with_extension("svg"));
    let chart = LineChart {
        title,
        x_desc: "training time (s, evaluation excluded)",
        y_desc: "held-out PSNR (dB)",
        lines,
        dots: true,
        y_from_zero: false,
        legend: SeriesLabelPosition::LowerRight,
    };
    render_both(&png, &svg, (900, 560), &chart)?;
    Ok((png, svg))
}

/// A plain line chart (y from 0, no dots: many points, such as a training
/// log's), as `stem.png` and `stem.svg`.
pub fn line_chart(
    stem: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    lines: &[Line],
) -> Result<(PathBuf, PathBuf)> {
    let (png, svg) = (stem.with_extension("png"), stem.with_extension("svg"));
    let chart = LineChart {
        title,
        x_desc,
        y_desc,
        lines,
        dots: false,
        y_from_zero: true,
        legend: SeriesLabelPosition::LowerRight,
    };
    render_both(&png, &svg, (900, 480), &chart)?;
    Ok((png, svg))
}

/// `stem` with `_suffix` added to its file name (`out/lego` and `psnr_time`:
/// `out/lego_psnr_time`), the stem of one of a bench's charts.
pub fn suffixed(stem: &Path, suffix: &str) -> PathBuf {
    let file = format!(
        "{}_{suffix}",
        stem.file_name()
            .map(|f| f.to_string_lossy())
            .unwrap_or_default()
    );
    stem.with_file_name(file)
}

/// How a point of [`scatter_chart`] is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mark {
    /// A measured configuration: a dot.
    Run,
    /// The configuration a rule chose: a larger ring around its dot.
    Chosen,
    /// A figure from elsewhere (a peer's): a grey triangle.
    Peer,
}

/// One labelled point of [`scatter_chart`].
#[derive(Debug, Clone)]
pub struct Scatter {
    /// The label drawn beside it.
    pub label: String,
    /// Its x (positive: the axis is logarithmic).
    pub x: f64,
    /// Its y.
    pub y: f64,
    /// How it is drawn.
    pub mark: Mark,
}

/// Labelled points over a logarithmic x axis, with a front (points joined
/// in x order, e.g. a Pareto front) drawn as a line, as `stem.png` and
/// `stem.svg`.
pub fn scatter_chart(
    stem: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    points: &[Scatter],
    front: &[(f64, f64)],
) -> Result<(PathBuf, PathBuf)> {
    let (png, svg) = (stem.with_extension("png"), stem.with_extension("svg"));
    if let Some(p) = points.iter().find(|p| !(p.x > 0.0 && p.x.is_finite())) {
        return Err(chart_err(
            &png,
            format!("'{}' has x = {} (the axis is logarithmic)", p.label, p.x),
        ));
    }
    let chart = ScatterChart {
        title,
        x_desc,
        y_desc,
        points,
        front,
    };
    render_both(&png, &svg, (900, 560), &chart)?;
    Ok((png, svg))
}

struct ScatterChart<'a> {
    title: &'a str,
    x_desc: &'a str,
    y_desc: &'a str,
    points: &'a [Scatter],
    front: &'a [(f64, f64)],
}

impl Draw for ScatterChart<'_> {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        scatter_draw(root, self)
    }
}

fn scatter_draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &ScatterChart,
) -> std::result::Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let xs = c.points.iter().map(|p| p.x);
    let (x_lo, x_hi) = (
        xs.clone().fold(f64::INFINITY, f64::min),
        xs.fold(0.0f64, f64::max),
    );
    // plotters' log axis puts its ticks (and so its labels) at the decades
    // and at steps above each decade inside the range, none below the
    // first: the range starts at a decade, so a sweep within one decade
    // (fox's 11 to 33 s renders) still gets labels.
    let (x_lo, x_hi) = if x_lo.is_finite() {
        (10f64.powf((0.9 * x_lo).log10().floor()), x_hi * 2.0)
    } else {
        (1.0, 10.0)
    };
    let ys = c.points.iter().map(|p| p.y);
    let (y_lo, y_hi) = (
        ys.clone().fold(f64::INFINITY, f64::min),
        ys.fold(f64::NEG_INFINITY, f64::max),
    );
    let (y_lo, y_hi) = if y_lo.is_finite() {
        ((y_lo - 1.0).floor(), (y_hi + 1.0).ceil())
    } else {
        (0.0, 40.0)
    };
    let mut chart = ChartBuilder::on(root)
        .caption(c.title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(72)
        .build_cartesian_2d((x_lo..x_hi).log_scale(), y_lo..y_hi)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(c.x_desc)
        .y_desc(c.y_desc)
        .x_label_formatter(&|v| {
            // The log axis ticks every digit of a decade; labelling 1, 2
            // and 5 of each keeps the labels apart ("9M10M" otherwise).
            let lead = *v / 10f64.powf(v.log10().floor());
            if ![1.0, 2.0, 5.0].iter().any(|d| (lead - d).abs() < 0.05) {
                String::new()
            } else if *v >= 1e6 {
                format!("{:.0}M", v / 1e6)
            } else if *v >= 1e3 {
                format!("{:.0}k", v / 1e3)
            } else {
                format!("{v:.0}")
            }
        })
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(e)?;
    if c.front.len() > 1 {
        let black = RGBColor(40, 40, 40);
        chart
            .draw_series(LineSeries::new(
                c.front.iter().copied(),
                black.stroke_width(1),
            ))
            .map_err(e)?
            .label("Pareto front")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], black));
    }
    let text = ("sans-serif", 13)
        .into_font()
        .into_text_style(root)
        .pos(Pos::new(HPos::Left, VPos::Center));
    for (i, p) in c.points.iter().enumerate() {
        let at = (p.x, p.y);
        match p.mark {
            Mark::Peer => {
                let grey = RGBColor(110, 110, 110);
                chart
                    .draw_series(std::iter::once(TriangleMarker::new(at, 7, grey.filled())))
                    .map_err(e)?;
            }
            Mark::Run | Mark::Chosen => {
                let col = color(i);
                chart
                    .draw_series(std::iter::once(Circle::new(at, 5, col.filled())))
                    .map_err(e)?;
                if p.mark == Mark::Chosen {
                    chart
                        .draw_series(std::iter::once(Circle::new(
                            at,
                            10,
                            RGBColor(214, 39, 40).stroke_width(2),
                        )))
                        .map_err(e)?;
                }
            }
        }
        chart
            .draw_series(std::iter::once(Text::new(
                format!("  {}", p.label),
                at,
                text.clone(),
            )))
            .map_err(e)?;
    }
    if c.front.len() > 1 {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font(("sans-serif", 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
    }
    Ok(())
}

/// Device time per step by stage, one stacked bar per run, as `stem.png` and `stem.svg`.
pub fn stage_chart(stem: &Path, title: &str, bars: &[Bar]) -> Result<(PathBuf, PathBuf)> {
    let (png, svg) = (stem.with_extension("png"), stem.with_extension("svg"));
    render_both(&png, &svg, (900, 560), &StageChart { title, bars })?;
    Ok((png, svg))
}

/// One panel of [`panel_chart`]: a value per category for each series
/// (`None`: no point there).
#[derive(Debug, Clone)]
pub struct Panel {
    /// The panel's title.
    pub title: String,
    /// The x axis' categories, in order.
    pub categories: Vec<String>,
    /// (legend label, one value per category).
    pub series: Vec<(String, Vec<Option<f64>>)>,
}

struct PanelChart<'a> {
    title: &'a str,
    y_desc: &'a str,
    panels: &'a [Panel],
}

impl Draw for PanelChart<'_> {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        panels_draw(root, self)
    }
}

fn panels_draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &PanelChart,
) -> std::result::Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(c.title, ("sans-serif", 20)).map_err(e)?;
    // One y range for every panel, so the panels compare.
    let values = c
        .panels
        .iter()
        .flat_map(|p| p.series.iter().flat_map(|s| s.1.iter().flatten()));
    let y_min = values.clone().copied().fold(f64::INFINITY, f64::min);
    let y_max = values.copied().fold(f64::NEG_INFINITY, f64::max);
    let (y_min, y_max) = if y_min.is_finite() {
        ((y_min - 1.0).floor(), (y_max + 1.0).ceil())
    } else {
        (0.0, 40.0)
    };
    // Each panel as wide as its categories need (panel_chart's widths).
    let widths: Vec<u32> = c
        .panels
        .iter()
        .map(|p| 90 + 62 * p.categories.len().max(1) as u32)
        .collect();
    let total: u32 = widths.iter().sum::<u32>().max(1);
    let (w, _) = root.dim_in_pixel();
    let mut cuts = Vec::new();
    let mut acc = 0;
    for wi in widths.iter().take(widths.len().saturating_sub(1)) {
        acc += wi;
        cuts.push((acc as u64 * w as u64 / total as u64) as i32);
    }
    let areas = root.split_by_breakpoints(&cuts, &[] as &[i32]);
    for (k, (p, area)) in c.panels.iter().zip(&areas).enumerate() {
        let n = p.categories.len().max(1);
        let cats = p.categories.clone();
        let mut chart = ChartBuilder::on(area)
            .caption(&p.title, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(40)
            .y_label_area_size(if k == 0 { 60 } else { 30 })
            .build_cartesian_2d(-0.5..(n as f64 - 0.5), y_min..y_max)
            .map_err(e)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&|x: &f64| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 {
                    cats.get(i as usize).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_desc(if k == 0 { c.y_desc } else { "" })
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        for (i, (label, vals)) in p.series.iter().enumerate() {
            let col = color(i);
            let pts: Vec<(f64, f64)> = vals
                .iter()
                .enumerate()
                .filter_map(|(x, v)| v.map(|v| (x as f64, v)))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), col.stroke_width(2)))
                .map_err(e)?
                .label(label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
                });
            chart
                .draw_series(pts.iter().map(|&q| Circle::new(q, 4, col.filled())))
                .map_err(e)?;
        }
        if k == 0 {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerLeft)
                .label_font(("sans-serif", 13))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(e)?;
        }
    }
    Ok(())
}

/// Panels side by side sharing one y axis range (a line with dots per
/// series over each panel's categories), as `stem.png` and `stem.svg`.
pub fn panel_chart(
    stem: &Path,
    title: &str,
    y_desc: &str,
    panels: &[Panel],
) -> Result<(PathBuf, PathBuf)> {
    let (png, svg) = (stem.with_extension("png"), stem.with_extension("svg"));
    // Room for each category's label (a few characters).
    let width: u32 = panels
        .iter()
        .map(|p| 90 + 62 * p.categories.len().max(1) as u32)
        .sum::<u32>()
        .max(600);
    render_both(
        &png,
        &svg,
        (width, 560),
        &PanelChart {
            title,
            y_desc,
            panels,
        },
    )?;
    Ok((png, svg))
}
