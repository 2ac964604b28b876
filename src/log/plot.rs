//! Line charts as PNG or SVG (plotters): the training curve of one run (paper Fig. 3) and the
//! comparison of several algorithms with a band over seeds.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, Result, anyhow, bail};
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;

/// Font family the charts use; registered once from the embedded DejaVu Sans.
pub const FONT: &str = "sans-serif";

/// Registers the embedded font with plotters (idempotent).
pub fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in; a failure here would be a broken `dejavu` crate.
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
            .unwrap_or_else(|_| panic!("the embedded DejaVu Sans font is not a valid font"));
    });
}

/// The colours of successive series.
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// One line of a chart, with an optional band (e.g. a confidence interval over seeds).
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// Points `(x, y)`, in order of x.
    pub points: Vec<(f64, f64)>,
    /// Lower and upper edge of the band at each point's x, if any.
    pub band: Option<Vec<(f64, f64)>>,
}

/// One chart: axes, title and series.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Title above the chart.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// The lines; each gets the next colour of [`PALETTE`].
    pub series: Vec<Series>,
}

/// Writes `panels` stacked vertically into one picture, `width` x (`panel_height` x panels)
/// pixels; PNG or SVG by the extension of `path`. Written under a temporary name and renamed,
/// so a killed run never leaves a half-written picture.
pub fn save_panels(path: &Path, panels: &[Panel], width: u32, panel_height: u32) -> Result<()> {
    if panels.is_empty() {
        bail!("nothing to plot into {}", path.display());
    }
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    let tmp = path.with_extension(format!("tmp.{ext}"));
    let size = (width, panel_height * panels.len() as u32);
    register_font();
    match ext.as_str() {
        "png" => draw_panels(BitMapBackend::new(&tmp, size).into_drawing_area(), panels)?,
        "svg" => draw_panels(SVGBackend::new(&tmp, size).into_drawing_area(), panels)?,
        _ => bail!("cannot write a chart to {}: the file name must end in .png or .svg", path.display()),
    }
    std::fs::rename(&tmp, path).with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))
}

fn draw_panels<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, panels: &[Panel]) -> Result<()> {
    root.fill(&WHITE).map_err(plot_err)?;
    for (area, panel) in root.split_evenly((panels.len(), 1)).iter().zip(panels) {
        draw_panel(area, panel)?;
    }
    root.present().map_err(plot_err)
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel) -> Result<()> {
    let finite = |v: f64| v.is_finite();
    let mut xs = panel.series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).filter(|v| finite(*v));
    let Some(x0) = xs.next() else {
        bail!("panel '{}' has no points", panel.title);
    };
    let (x_min, x_max) = xs.fold((x0, x0), |(a, b), v| (a.min(v), b.max(v)));
    let ys = panel
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1).chain(s.band.iter().flatten().flat_map(|b| [b.0, b.1])));
    let (y_min, y_max) = ys.filter(|v| finite(*v)).fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    // No finite value (a log row before any episode ended): an empty chart on 0..1. The
    // reversed range of the fold would make the mesh's ticks run forever.
    let (y_min, y_max) = if y_min <= y_max { (y_min, y_max) } else { (0.0, 1.0) };
    let pad = ((y_max - y_min) * 0.05).max(1e-6);
    let x_range = if x_max > x_min { x_min..x_max } else { x_min - 0.5..x_max + 0.5 };
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT, 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(x_range, (y_min - pad)..(y_max + pad))
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .label_style((FONT, 14))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .axis_desc_style((FONT, 15))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(plot_err)?;
    for (i, s) in panel.series.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        if let Some(band) = &s.band {
            let upper = s.points.iter().zip(band).map(|(p, b)| (p.0, b.1));
            let lower = s.points.iter().zip(band).rev().map(|(p, b)| (p.0, b.0));
            let polygon: Vec<_> = upper.chain(lower).filter(|p| finite(p.1)).collect();
            chart.draw_series(std::iter::once(Polygon::new(polygon, color.mix(0.2).filled()))).map_err(plot_err)?;
        }
        let points = s.points.iter().copied().filter(|p| finite(p.0) && finite(p.1));
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))
            .map_err(plot_err)?
            .label(&s.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight)
}

/// Draws the legend of the labelled series of `chart` at `position`.
pub(crate) fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    position: SeriesLabelPosition,
) -> Result<()> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()
        .map_err(plot_err)
}

/// plotters' errors borrow the backend's error type; this flattens them into anyhow.
pub(crate) fn plot_err<E: std::error::Error + Send + Sync>(
    e: plotters::drawing::DrawingAreaErrorKind<E>,
) -> anyhow::Error {
    anyhow!("drawing failed: {e}")
}
