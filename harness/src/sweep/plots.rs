//! Success-rate plots as SVG and PNG, headless: plotters with a font bundled in the binary, so
//! no system fonts are needed.

use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bundled font is valid; if registration failed, text would be missing, not wrong.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One curve: points `(x, rate, low, high)` with the rate and its interval in [0, 1].
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64, f64, f64)>,
}

/// One chart of a figure.
#[derive(Debug, Clone)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub series: Vec<Series>,
}

const COLOURS: [RGBColor; 4] =
    [RGBColor(31, 119, 180), RGBColor(255, 127, 14), RGBColor(44, 160, 44), RGBColor(214, 39, 40)];

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel) -> Result<()>
where
    DB::ErrorType: 'static,
{
    // Ticks at the demo counts themselves: a log axis's own ticks skip 2 and 5, and a single
    // count (the ablation's) would get none.
    let mut ticks: Vec<f64> = panel.series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).collect();
    ticks.sort_by(f64::total_cmp);
    ticks.dedup();
    let (lo, hi) = ticks.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    let (lo, hi) = if lo.is_finite() { (lo.max(0.5) * 0.8, hi * 1.25) } else { (0.5, 2.0) };
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing a plot: {e}");
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d((lo..hi).log_scale().with_key_points(ticks), 0.0..100.0)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(&panel.x_label)
        .y_desc("success rate (%)")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    for (i, series) in panel.series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let mut band: Vec<(f64, f64)> = series.points.iter().map(|p| (p.0, 100.0 * p.3)).collect();
        band.extend(series.points.iter().rev().map(|p| (p.0, 100.0 * p.2)));
        chart.draw_series(std::iter::once(Polygon::new(band, colour.mix(0.15)))).map_err(err)?;
        for p in &series.points {
            let bar = vec![(p.0, 100.0 * p.2), (p.0, 100.0 * p.3)];
            chart.draw_series(std::iter::once(PathElement::new(bar, colour.mix(0.6)))).map_err(err)?;
        }
        let line: Vec<(f64, f64)> = series.points.iter().map(|p| (p.0, 100.0 * p.1)).collect();
        chart
            .draw_series(LineSeries::new(line.clone(), colour.stroke_width(2)))
            .map_err(err)?
            .label(&series.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
        chart.draw_series(line.into_iter().map(|p| Circle::new(p, 4, colour.filled()))).map_err(err)?;
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperLeft, 14)
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, panels: &[Panel]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow!("drawing a plot: {e}"))?;
    let areas = root.split_evenly((1, panels.len().max(1)));
    for (area, panel) in areas.iter().zip(panels) {
        draw_panel(area, panel)?;
    }
    root.present().map_err(|e| anyhow!("drawing a plot: {e}"))?;
    Ok(())
}

/// Writes `panels` side by side to `<stem>.svg` and `<stem>.png`.
pub fn write_figure(stem: &Path, panels: &[Panel]) -> Result<()> {
    register_font();
    let (w, h) = (560 * panels.len().max(1) as u32, 420);
    let mut svg = String::new();
    draw(SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area(), panels)?;
    scenarios::write_atomically(&stem.with_extension("svg"), svg.as_bytes())?;
    let mut pixels = vec![0u8; (w * h * 3) as usize];
    draw(BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area(), panels)?;
    let image = sim::RgbImage { width: w as usize, height: h as usize, pixels };
    scenarios::write_atomically(&stem.with_extension("png"), &image.to_png())?;
    Ok(())
}

/// A titled panel of labelled point groups.
pub type ScatterPanel = (String, Vec<(String, Vec<(f64, f64)>)>);

/// A scatter plot of labelled 2D points, one colour per label, as a PNG.
pub fn write_scatter(path: &Path, panels: &[ScatterPanel]) -> Result<()> {
    write_scatter_grid(path, &[panels])
}

/// Rows of scatter panels, as one PNG.
pub fn write_scatter_grid<R: AsRef<[ScatterPanel]>>(path: &Path, rows: &[R]) -> Result<()> {
    let palette: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
    ];
    write_png_grid(path, (560, 480), rows, |area, (title, groups)| {
        let err = |e: DrawingAreaErrorKind<_>| anyhow!("drawing a plot: {e}");
        let all = groups.iter().flat_map(|g| g.1.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, y) in all {
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (-1.0, 1.0, -1.0, 1.0);
        }
        let (mx, my) = (((x1 - x0) * 0.08).max(1e-6), ((y1 - y0) * 0.08).max(1e-6));
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(30)
            .y_label_area_size(40)
            .build_cartesian_2d(x0 - mx..x1 + mx, y0 - my..y1 + my)
            .map_err(err)?;
        chart.configure_mesh().x_desc("PC 1").y_desc("PC 2").label_style(("sans-serif", 12)).draw().map_err(err)?;
        for (i, (label, points)) in groups.iter().enumerate() {
            let colour = palette[i % palette.len()];
            chart
                .draw_series(points.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                .map_err(err)?
                .label(label)
                .legend(move |(x, y)| Circle::new((x + 6, y), 4, colour.filled()));
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight, 13)
    })
}

/// The series' labels, boxed, at `position`.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
    font_size: u32,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", font_size))
        .draw()
        .map_err(|e| anyhow!("drawing a plot: {e}"))
}

/// Panels side by side, each `size` pixels and drawn by `draw`, as a PNG.
fn write_png_panels<P>(
    path: &Path,
    size: (u32, u32),
    panels: &[P],
    draw: impl Fn(&DrawingArea<BitMapBackend, Shift>, &P) -> Result<()>,
) -> Result<()> {
    write_png_grid(path, size, &[panels], draw)
}

/// Rows of panels, each `size` pixels and drawn by `draw`, as a PNG.
fn write_png_grid<P, R: AsRef<[P]>>(
    path: &Path,
    (w, h): (u32, u32),
    rows: &[R],
    draw: impl Fn(&DrawingArea<BitMapBackend, Shift>, &P) -> Result<()>,
) -> Result<()> {
    register_font();
    let columns = rows.iter().map(|row| row.as_ref().len()).max().unwrap_or(1).max(1);
    let (w, h) = (w * columns as u32, h * rows.len().max(1) as u32);
    let mut pixels = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        let err = |e: DrawingAreaErrorKind<_>| anyhow!("drawing a plot: {e}");
        root.fill(&WHITE).map_err(err)?;
        let areas = root.split_evenly((rows.len().max(1), columns));
        for (r, row) in rows.iter().enumerate() {
            for (c, panel) in row.as_ref().iter().enumerate() {
                draw(&areas[r * columns + c], panel)?;
            }
        }
        root.present().map_err(err)?;
    }
    let image = sim::RgbImage { width: w as usize, height: h as usize, pixels };
    scenarios::write_atomically(path, &image.to_png())?;
    Ok(())
}

/// A chart of lines over training steps, with a log-scaled y axis (losses and errors).
#[derive(Debug, Clone)]
pub struct LinePanel {
    pub title: String,
    pub y_label: String,
    /// Named lines of `(step, value)` points; values must be positive to be drawn.
    pub lines: Vec<(String, Vec<(f64, f64)>)>,
}

/// Line charts side by side, as a PNG.
pub fn write_lines(path: &Path, panels: &[LinePanel]) -> Result<()> {
    write_png_panels(path, (520, 400), panels, |area, panel| {
        let err = |e: DrawingAreaErrorKind<_>| anyhow!("drawing a plot: {e}");
        let points = || panel.lines.iter().flat_map(|l| l.1.iter()).filter(|p| p.1 > 0.0 && p.1.is_finite());
        let x1 = points().map(|p| p.0).fold(1.0, f64::max);
        let (y0, y1) = points().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
        let (y0, y1) = if y0.is_finite() { (y0 * 0.8, y1 * 1.25) } else { (0.1, 1.0) };
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..x1, (y0..y1).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("optimiser step")
            .y_desc(&panel.y_label)
            .y_label_formatter(&|y| format!("{y:.3}"))
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(err)?;
        for (i, (name, line)) in panel.lines.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            let line: Vec<(f64, f64)> = line.iter().copied().filter(|p| p.1 > 0.0 && p.1.is_finite()).collect();
            chart
                .draw_series(LineSeries::new(line, colour.stroke_width(2)))
                .map_err(err)?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight, 13)
    })
}
