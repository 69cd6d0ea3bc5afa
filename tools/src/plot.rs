//! Every plot reed draws: learning curves (evaluation return against environment steps), one
//! run per line (`reed-report plot`) or a method's mean with a ±1 std band over seeds, one
//! panel per task and feedback amount (`reed-report report`). One chart layout, one font.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

/// DejaVu Sans (from matplotlib's wheel, `deploy/setup.sh`): plots lay text out and draw it
/// with this font whatever fonts the machine has. A build without it (a router host that
/// never ran the set-up) still builds; its plots fail with this message.
#[cfg(reed_plot_font)]
static FONT: Option<&[u8]> = Some(include_bytes!(env!("REED_PLOT_FONT")));
#[cfg(not(reed_plot_font))]
static FONT: Option<&[u8]> = None;

const NO_FONT: &str = "this reed-tools was built without its plot font (third_party/fonts/DejaVuSans.ttf): \
     run deploy/setup.sh, then build again";

/// Why a plot was not drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{NO_FONT}")]
    NoFont,
    /// The drawing backend's error (plotters' own type is generic over the backend).
    #[error("{0}")]
    Backend(String),
}

/// The backend's error as a [`PlotError`].
fn backend<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> PlotError {
    PlotError::Backend(e.to_string())
}

/// Makes the font plotters' "sans-serif"; every plot calls it first.
fn use_plot_font() -> Result<(), PlotError> {
    static ONCE: std::sync::Once = std::sync::Once::new();
    let font = FONT.ok_or(PlotError::NoFont)?;
    ONCE.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, font)
            .unwrap_or_else(|_| panic!("the embedded plot font is not a TrueType font"));
    });
    Ok(())
}

/// One line of a chart: `(step, mean, spread)` points, the band drawn where the spread is
/// above 0, and dots at the points for single runs.
pub struct Series {
    pub label: String,
    pub color: RGBColor,
    pub points: Vec<(u64, f64, f64)>,
    pub markers: bool,
}

/// One chart of return against steps in `area`, with `series` and a legend.
fn chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: (&str, u32),
    series: &[Series],
) -> Result<(), PlotError> {
    let max_step = series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).max().unwrap_or(1).max(1);
    let max_r = series.iter().flat_map(|s| s.points.iter().map(|p| p.1 + p.2)).fold(1.0f64, f64::max) * 1.05;
    let mut chart = ChartBuilder::on(area)
        .caption(caption.0, ("sans-serif", caption.1))
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(0u64..max_step, 0f64..max_r)
        .map_err(backend)?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc("evaluation return (true reward)")
        .draw()
        .map_err(backend)?;
    for s in series {
        let color = s.color;
        if s.points.iter().any(|p| p.2 > 0.0) {
            let mut outline: Vec<(u64, f64)> = s.points.iter().map(|p| (p.0, p.1 + p.2)).collect();
            outline.extend(s.points.iter().rev().map(|p| (p.0, (p.1 - p.2).max(0.0))));
            chart.draw_series(std::iter::once(Polygon::new(outline, color.mix(0.15)))).map_err(backend)?;
        }
        chart
            .draw_series(LineSeries::new(s.points.iter().map(|p| (p.0, p.1)), color.stroke_width(2)))
            .map_err(backend)?
            .label(s.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
        if s.markers {
            chart.draw_series(s.points.iter().map(|p| Circle::new((p.0, p.1), 3, color.filled()))).map_err(backend)?;
        }
    }
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE.mix(0.9))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(backend)?;
    Ok(())
}

/// The largest font size up to `size` (down to 10) at which `text` fits `area`'s width with a
/// margin: a long title shrinks rather than being cut at both edges.
fn fitted<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, text: &str, size: u32) -> u32 {
    let room = area.dim_in_pixel().0.saturating_sub(24);
    (10..=size)
        .rev()
        .find(|&s| {
            let style = TextStyle::from(("sans-serif", s).into_font());
            area.estimate_text_size(text, &style).is_ok_and(|(w, _)| w <= room)
        })
        .unwrap_or(10)
}

/// Panels of charts under one title, `cols` to a row.
fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    panels: &[(String, Vec<Series>)],
) -> Result<(), PlotError> {
    use_plot_font()?;
    root.fill(&WHITE).map_err(backend)?;
    if let [(caption, series)] = panels
        && caption.is_empty()
    {
        chart(&root, (title, fitted(&root, title, 24)), series)?;
    } else {
        let size = fitted(&root, title, 24);
        let root = root.titled(title, ("sans-serif", size)).map_err(backend)?;
        let (cols, _, _) = grid(panels.len());
        let rows = panels.len().div_ceil(cols);
        for (area, (caption, series)) in root.split_evenly((rows, cols)).iter().zip(panels) {
            chart(area, (caption, fitted(area, caption, 18)), series)?;
        }
    }
    root.present().map_err(backend)
}

/// Columns, width and height for `n` panels.
fn grid(n: usize) -> (usize, u32, u32) {
    let cols = n.clamp(1, 3);
    let rows = n.div_ceil(cols).max(1);
    (cols, 560 * cols as u32, 60 + 460 * rows as u32)
}

/// Writes `panels` to `out` as SVG, or as PNG when `out` ends in `.png`. One panel with an
/// empty caption is drawn as a single chart, 900 × 540.
pub fn write(panels: &[(String, Vec<Series>)], title: &str, out: &Path) -> Result<(), PlotError> {
    let single = matches!(panels, [(c, _)] if c.is_empty());
    let (_, w, h) = if single { (1, 900, 540) } else { grid(panels.len()) };
    if out.extension().is_some_and(|e| e == "png") {
        draw(BitMapBackend::new(out, (w, h)).into_drawing_area(), title, panels)
    } else {
        draw(SVGBackend::new(out, (w, h)).into_drawing_area(), title, panels)
    }
}

/// A distinct colour for the i-th of several runs.
pub fn pick(i: usize) -> RGBColor {
    let c = Palette99::pick(i).to_rgba();
    RGBColor(c.0, c.1, c.2)
}
