//! Plots with plotters, PNG or SVG: trajectory top views and curves (errors, losses,
//! degradation).
//!
//! Text is drawn with the DejaVu Sans font embedded in the binary, so plots look the same on every
//! machine and need no system fonts.

use crate::error::{ExperimentError, Result};
use aftvo_core::Trajectory;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

/// What a drawing step returns: plotters' errors as text.
type Drawn = std::result::Result<(), String>;

/// Plane of a top view.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Default)]
pub enum Plane {
    /// The two axes along which the reference extends most.
    #[default]
    Auto,
    /// x right, y up (TUM, EuRoC, vehicle body frames: z up).
    Xy,
    /// x right, z up (KITTI camera frame: y points down).
    Xz,
    /// y right, z up.
    Yz,
}

/// The axis names.
pub const AXIS_NAMES: [&str; 3] = ["x", "y", "z"];

const WIDTH: u32 = 1000;
const HEIGHT: u32 = 800;
const MARGIN: u32 = 20;
const X_LABEL_AREA: u32 = 50;
const Y_LABEL_AREA: u32 = 70;
const CAPTION: u32 = 40;

/// Colours of the estimates (ground truth is black).
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0x8c, 0x56, 0x4b),
];

fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font is valid; a failure here would only mean text is not drawn.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// A named polyline in metres.
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points.
    pub points: Vec<(f64, f64)>,
}

/// Output kind from the file extension.
enum Kind {
    Png,
    Svg,
}

fn kind_of(out: &Path) -> Result<Kind> {
    let reason = "the output must end in .png or .svg".to_string();
    match out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("png") => Ok(Kind::Png),
        Some("svg") => Ok(Kind::Svg),
        _ => Err(ExperimentError::Plot {
            path: out.to_path_buf(),
            reason,
        }),
    }
}

/// What a plot shows; drawn on any plotters backend.
pub enum Figure<'a> {
    /// A top view with equal axes.
    TopView {
        /// Title.
        title: &'a str,
        /// Axis names.
        axes: (&'a str, &'a str),
        /// The ground truth.
        reference: &'a Series,
        /// The estimates.
        estimates: &'a [Series],
    },
    /// Error curves.
    Curves {
        /// Title.
        title: &'a str,
        /// X axis label.
        x_desc: &'a str,
        /// Y axis label.
        y_desc: &'a str,
        /// One curve per estimate.
        curves: &'a [Series],
    },
}

impl Figure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static,
    {
        match *self {
            Figure::TopView {
                title,
                axes,
                reference,
                estimates,
            } => draw_top_view(root, title, axes, reference, estimates),
            Figure::Curves {
                title,
                x_desc,
                y_desc,
                curves,
            } => draw_curves(root, title, x_desc, y_desc, curves),
        }
    }
}

/// Draws `figure` to a PNG or SVG file chosen by the extension of `out`.
pub fn render(out: &Path, figure: &Figure<'_>) -> Result<()> {
    register_fonts();
    let kind = kind_of(out)?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| aftvo_core::Error::io(dir, e))?;
    }
    match kind {
        Kind::Png => figure.draw(BitMapBackend::new(out, (WIDTH, HEIGHT)).into_drawing_area()),
        Kind::Svg => figure.draw(SVGBackend::new(out, (WIDTH, HEIGHT)).into_drawing_area()),
    }
    .map_err(|reason| ExperimentError::Plot {
        path: out.to_path_buf(),
        reason,
    })
}

fn pe<E: std::error::Error + Send + Sync + 'static>(e: DrawingAreaErrorKind<E>) -> String {
    format!("plotting failed: {e}")
}

/// Largest coordinate a plot draws: beyond it the axis arithmetic overflows (and no trajectory
/// is that long).
const MAX_COORD: f64 = 1e12;

/// Refuses points that cannot be drawn (NaN, infinite or beyond ±[`MAX_COORD`]), naming the
/// series and the value.
fn drawable<'a>(series: impl IntoIterator<Item = &'a Series>) -> Result<(), String> {
    for s in series {
        if let Some(&(x, y)) = s
            .points
            .iter()
            .find(|(x, y)| !(x.abs() <= MAX_COORD && y.abs() <= MAX_COORD))
        {
            return Err(format!(
                "{}: a point at ({x:e}, {y:e}) cannot be drawn; expected finite values within ±{MAX_COORD:e}",
                s.label
            ));
        }
    }
    Ok(())
}

/// Pads a range so that an empty or tiny extent still draws.
fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let span = (hi - lo).max(1e-6);
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// A top view with equal scales on both axes.
pub fn draw_top_view<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    axes: (&str, &str),
    reference: &Series,
    estimates: &[Series],
) -> Drawn
where
    DB::ErrorType: 'static,
{
    drawable(std::iter::once(reference).chain(estimates))?;
    root.fill(&WHITE).map_err(pe)?;
    let all = reference
        .points
        .iter()
        .chain(estimates.iter().flat_map(|s| s.points.iter()));
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        return Err("nothing to plot".into());
    }
    let (x0, x1) = padded(x0, x1);
    let (y0, y1) = padded(y0, y1);
    // Equal axes: widen the range whose metres-per-pixel is smaller.
    let plot_w = f64::from(WIDTH - 2 * MARGIN - Y_LABEL_AREA);
    let plot_h = f64::from(HEIGHT - 2 * MARGIN - X_LABEL_AREA - CAPTION);
    let mpp = ((x1 - x0) / plot_w).max((y1 - y0) / plot_h);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let (hx, hy) = (mpp * plot_w / 2.0, mpp * plot_h / 2.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(cx - hx..cx + hx, cy - hy..cy + hy)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .x_desc(format!("{} (m)", axes.0))
        .y_desc(format!("{} (m)", axes.1))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(pe)?;
    chart
        .draw_series(LineSeries::new(
            reference.points.iter().copied(),
            BLACK.stroke_width(2),
        ))
        .map_err(pe)?
        .label(reference.label.clone())
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    for (k, s) in estimates.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied(),
                color.stroke_width(2),
            ))
            .map_err(pe)?
            .label(s.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    if let (Some(first), Some(_)) = (reference.points.first(), reference.points.last()) {
        chart
            .draw_series(std::iter::once(Circle::new(*first, 5, BLACK.filled())))
            .map_err(pe)?;
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 16))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(pe)?;
    root.present().map_err(pe)?;
    Ok(())
}

/// Error curves (x, error) of several estimates.
pub fn draw_curves<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    curves: &[Series],
) -> Drawn
where
    DB::ErrorType: 'static,
{
    drawable(curves)?;
    root.fill(&WHITE).map_err(pe)?;
    let pts = || curves.iter().flat_map(|s| s.points.iter());
    let x0 = pts().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let x1 = pts().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let y1 = pts().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    if !x0.is_finite() || !y1.is_finite() {
        return Err("nothing to plot".into());
    }
    let (x0, x1) = padded(x0, x1);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x0..x1, 0.0..(y1 * 1.05).max(1e-9))
        .map_err(pe)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(pe)?;
    for (k, s) in curves.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied(),
                color.stroke_width(1),
            ))
            .map_err(pe)?
            .label(s.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 16))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(pe)?;
    root.present().map_err(pe)?;
    Ok(())
}

/// Axis indices of a plane; `Auto` picks the two axes of largest extent of `t`.
pub fn plane_axes(plane: Plane, t: &Trajectory) -> (usize, usize) {
    match plane {
        Plane::Xy => (0, 1),
        Plane::Xz => (0, 2),
        Plane::Yz => (1, 2),
        Plane::Auto => {
            let mut ext = [0.0f64; 3];
            for (k, e) in ext.iter_mut().enumerate() {
                let lo = t
                    .poses
                    .iter()
                    .map(|p| p.translation[k])
                    .fold(f64::INFINITY, f64::min);
                let hi = t
                    .poses
                    .iter()
                    .map(|p| p.translation[k])
                    .fold(f64::NEG_INFINITY, f64::max);
                *e = hi - lo;
            }
            // Drop the axis of smallest extent, keep the other two in order.
            let drop = (0..3)
                .min_by(|&a, &b| ext[a].total_cmp(&ext[b]))
                .unwrap_or(2);
            let keep: Vec<usize> = (0..3).filter(|&k| k != drop).collect();
            (keep[0], keep[1])
        }
    }
}

/// A trajectory's points on two axes as a plot series.
pub fn series_of(label: &str, t: &Trajectory, axes: (usize, usize)) -> Series {
    Series {
        label: label.to_string(),
        points: t
            .poses
            .iter()
            .map(|p| (p.translation[axes.0], p.translation[axes.1]))
            .collect(),
    }
}

/// An error curve of a metric's result: error against seconds from the reference's first pose
/// when `timed` (and the reference has stamps), else against pose index.
pub fn error_series(
    label: &str,
    pair: &aftvo_core::eval::PreparedPair,
    result: &aftvo_core::metrics::MetricResult,
    timed: bool,
) -> Series {
    let stamps = pair.reference.stamps_s.as_ref().filter(|_| timed);
    let t0 = stamps.and_then(|s| s.first().copied());
    let points = result
        .ids
        .iter()
        .zip(&result.errors)
        .map(|(&i, &e)| match (stamps, t0) {
            (Some(s), Some(t0)) => (s[i] - t0, e),
            _ => (i as f64, e),
        })
        .collect();
    Series {
        label: label.to_string(),
        points,
    }
}
