//! Top views of one recorded episode (the paper's Figs. 4-6): the arena with each UAV's
//! trajectory, the task points, the obstacles with their safety buffers and the base station;
//! PNG or SVG (plotters).

use std::path::Path;

use anyhow::{Context, Result, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::plot::{FONT, legend, plot_err, register_font};
use super::rollout::Episode;
use crate::env::EnvParams;
use crate::env::info;

/// The UAVs' trajectory colours: ten that differ from the tasks' orange and green and the crash
/// red; larger teams repeat them (and only the first ten are in the legend).
const UAV_COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(0, 0, 128),
    RGBColor(0, 128, 128),
    RGBColor(200, 0, 200),
];

/// Writes a square picture of `episode` (`size` x `size` pixels) to `path`, PNG or SVG by its
/// extension, under the title `title`; written under a temporary name and renamed.
pub fn render(path: &Path, p: &EnvParams, episode: &Episode, title: &str, size: u32) -> Result<()> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    let tmp = path.with_extension(format!("tmp.{ext}"));
    register_font();
    match ext.as_str() {
        "png" => draw(BitMapBackend::new(&tmp, (size, size)).into_drawing_area(), p, episode, title)?,
        "svg" => draw(SVGBackend::new(&tmp, (size, size)).into_drawing_area(), p, episode, title)?,
        _ => bail!("cannot render to {}: the file name must end in .png or .svg", path.display()),
    }
    std::fs::rename(&tmp, path).with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))
}

/// The same picture as [`render`] as RGB pixels, row-major `[size, size, 3]` (the Python
/// package's `render()`).
pub fn render_rgb(p: &EnvParams, episode: &Episode, title: &str, size: u32) -> Result<Vec<u8>> {
    let mut pixels = vec![0u8; size as usize * size as usize * 3];
    register_font();
    draw(BitMapBackend::with_buffer(&mut pixels, (size, size)).into_drawing_area(), p, episode, title)?;
    Ok(pixels)
}

/// Points of a circle in data coordinates.
fn circle(cx: f32, cy: f32, r: f32) -> Vec<(f64, f64)> {
    (0..=72)
        .map(|k| {
            let a = k as f64 / 72.0 * std::f64::consts::TAU;
            (f64::from(cx) + f64::from(r) * a.cos(), f64::from(cy) + f64::from(r) * a.sin())
        })
        .collect()
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, p: &EnvParams, ep: &Episode, title: &str) -> Result<()> {
    let err = plot_err::<DB::ErrorType>;
    root.fill(&WHITE).map_err(err)?;
    let l = f64::from(p.arena);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 18))
        .margin(14)
        .x_label_area_size(36)
        .y_label_area_size(52)
        .build_cartesian_2d(0.0..l, 0.0..l)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style((FONT, 13))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .light_line_style(RGBColor(245, 245, 245))
        .draw()
        .map_err(err)?;
    for o in &ep.layout.obstacles {
        let buffer = Polygon::new(circle(o[0], o[1], o[2] + p.buffer), RGBColor(255, 165, 0).mix(0.25).filled());
        chart.draw_series(std::iter::once(buffer)).map_err(err)?;
        let body = Polygon::new(circle(o[0], o[1], o[2]), RGBColor(90, 90, 90).filled());
        chart.draw_series(std::iter::once(body)).map_err(err)?;
    }
    chart
        .draw_series(std::iter::once(PathElement::new(vec![(0.0, 0.0)], TRANSPARENT)))
        .map_err(err)?
        .label("obstacle and safety buffer")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], RGBColor(255, 165, 0).mix(0.5).filled()));
    let last = ep.frames.last().context("an episode without frames")?;
    let [bx, by] = ep.layout.base;
    let base = (f64::from(bx), f64::from(by));
    chart
        .draw_series(std::iter::once(
            EmptyElement::at(base) + Rectangle::new([(-7, -7), (7, 7)], RGBColor(50, 50, 130).filled()),
        ))
        .map_err(err)?
        .label("base station")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], RGBColor(50, 50, 130).filled()));
    for (j, t) in ep.layout.tasks.iter().enumerate() {
        let done = !last.task_open[j];
        let c = if done { RGBColor(44, 160, 44) } else { RGBColor(255, 127, 14) };
        let at = (f64::from(t[0]), f64::from(t[1]));
        let radius = Polygon::new(circle(t[0], t[1], p.task_radius), c.mix(0.25).filled());
        chart.draw_series(std::iter::once(radius)).map_err(err)?;
        let label = Text::new(format!("T{j}"), (8, -16), (FONT, 13).into_font());
        chart
            .draw_series(std::iter::once(EmptyElement::at(at) + Cross::new((0, 0), 6, c.stroke_width(2)) + label))
            .map_err(err)?;
    }
    for i in 0..p.n_uavs {
        let c = UAV_COLOURS[i % UAV_COLOURS.len()];
        let path: Vec<(f64, f64)> =
            ep.frames.iter().map(|f| (f64::from(f.pos[i][0]), f64::from(f.pos[i][1]))).collect();
        let series = chart.draw_series(LineSeries::new(path.iter().copied(), c.stroke_width(2))).map_err(err)?;
        if i < UAV_COLOURS.len() {
            series
                .label(format!("UAV {i}"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        }
        chart.draw_series(path.iter().map(|&q| Circle::new(q, 2, c.filled()))).map_err(err)?;
        let start = path[0];
        chart.draw_series(std::iter::once(Circle::new(start, 6, c.stroke_width(2)))).map_err(err)?;
        let end = *path.last().expect("frames exist");
        if last.crashed[i] {
            let mark = EmptyElement::at(end) + Cross::new((0, 0), 8, RED.stroke_width(3));
            chart.draw_series(std::iter::once(mark)).map_err(err)?;
        } else {
            let mark = EmptyElement::at(end) + TriangleMarker::new((0, 0), 7, c.filled());
            chart.draw_series(std::iter::once(mark)).map_err(err)?;
        }
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present().map_err(err)
}

/// A title for an episode picture: what ran, and how the episode went.
pub fn title(what: &str, p: &EnvParams, ep: &Episode) -> String {
    let s = &ep.summary;
    format!(
        "{what}: {}/{} tasks, {} crashes, return {:.1}, {} steps",
        s[info::COMPLETED],
        p.n_tasks,
        s[info::CRASHES],
        s[info::RETURN],
        s[info::STEPS]
    )
}
