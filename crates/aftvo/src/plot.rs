//! `aftvo plot`: trajectory top views and error curves with plotters, PNG or SVG.
//!
//! Text is drawn with the DejaVu Sans font embedded in the binary, so plots look the same on every
//! machine and need no system fonts.

use crate::eval::{eval_options, load_est, load_gt};
use crate::{MetricArg, PlaneArg, PlotErrorArgs, PlotTrajArgs, XAxisArg};
use aftvo_core::Trajectory;
use aftvo_core::eval::{evaluate_ape, evaluate_rpe, prepare};
use aftvo_core::metrics::{PoseRelation, RpeOptions};
use anyhow::{Context, Result, bail};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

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
    match out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("png") => Ok(Kind::Png),
        Some("svg") => Ok(Kind::Svg),
        _ => bail!("{}: the output must end in .png or .svg", out.display()),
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
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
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
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    match kind_of(out)? {
        Kind::Png => figure.draw(BitMapBackend::new(out, (WIDTH, HEIGHT)).into_drawing_area()),
        Kind::Svg => figure.draw(SVGBackend::new(out, (WIDTH, HEIGHT)).into_drawing_area()),
    }
    .with_context(|| format!("writing {}", out.display()))
}

fn pe<E: std::error::Error + Send + Sync + 'static>(e: DrawingAreaErrorKind<E>) -> anyhow::Error {
    anyhow::anyhow!("plotting failed: {e}")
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
) -> Result<()>
where
    DB::ErrorType: 'static,
{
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
        bail!("nothing to plot");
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
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(pe)?;
    let pts = || curves.iter().flat_map(|s| s.points.iter());
    let x0 = pts().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let x1 = pts().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let y1 = pts().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    if !x0.is_finite() || !y1.is_finite() {
        bail!("nothing to plot");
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

/// Axis indices and names of a plane; `Auto` picks the two axes of largest extent of `t`.
pub fn plane_axes(plane: PlaneArg, t: &Trajectory) -> (usize, usize) {
    match plane {
        PlaneArg::Xy => (0, 1),
        PlaneArg::Xz => (0, 2),
        PlaneArg::Yz => (1, 2),
        PlaneArg::Auto => {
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

fn label_for(labels: &[String], k: usize, path: &Path) -> String {
    labels.get(k).cloned().unwrap_or_else(|| {
        path.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    })
}

/// `aftvo plot traj`.
pub fn traj(o: &PlotTrajArgs) -> Result<()> {
    let gt = load_gt(&o.gt, &o.read)?;
    let opts = eval_options(&o.assoc)?;
    let axes = plane_axes(o.plane, &gt);
    let names = ["x", "y", "z"];
    let mut estimates = Vec::new();
    for (k, path) in o.est.iter().enumerate() {
        let est = load_est(path, &o.read)?;
        // Only the alignment matters for drawing; associate just to compute it.
        let aligned = if opts.alignment == aftvo_core::align::Alignment::None {
            est
        } else {
            prepare(&gt, &est, &opts)?.estimate
        };
        estimates.push(series_of(&label_for(&o.label, k, path), &aligned, axes));
    }
    let reference = series_of("ground truth", &gt, axes);
    let title = o
        .title
        .clone()
        .unwrap_or_else(|| format!("trajectory ({}{} plane)", names[axes.0], names[axes.1]));
    let ax = (names[axes.0], names[axes.1]);
    render(
        &o.out,
        &Figure::TopView {
            title: &title,
            axes: ax,
            reference: &reference,
            estimates: &estimates,
        },
    )?;
    eprintln!("wrote {}", o.out.display());
    Ok(())
}

/// `aftvo plot error`.
pub fn error(o: &PlotErrorArgs) -> Result<()> {
    let gt = load_gt(&o.gt, &o.read)?;
    let opts = eval_options(&o.assoc)?;
    let relation: PoseRelation = o.relation.into();
    let mut results = Vec::new();
    for path in &o.est {
        let est = load_est(path, &o.read)?;
        results.push(match o.metric {
            MetricArg::Ape => evaluate_ape(&gt, &est, &opts, relation)?,
            MetricArg::Rpe => evaluate_rpe(
                &gt,
                &est,
                &opts,
                &RpeOptions {
                    relation,
                    ..Default::default()
                },
            )?,
        });
    }
    let timed =
        o.x == XAxisArg::Time && results.iter().all(|(p, _)| p.reference.stamps_s.is_some());
    if !timed && o.x == XAxisArg::Time {
        eprintln!("note: not every trajectory has timestamps; plotting against pose index");
    }
    let curves: Vec<Series> = results
        .iter()
        .enumerate()
        .map(|(k, (pair, result))| {
            let t0 = pair
                .reference
                .stamps_s
                .as_ref()
                .and_then(|s| s.first().copied());
            let points = result
                .ids
                .iter()
                .zip(&result.errors)
                .map(|(&i, &e)| match (&pair.reference.stamps_s, t0, timed) {
                    (Some(s), Some(t0), true) => (s[i] - t0, e),
                    _ => (i as f64, e),
                })
                .collect();
            Series {
                label: format!(
                    "{} (rmse {:.4} {})",
                    label_for(&o.label, k, &o.est[k]),
                    result.stats.rmse,
                    relation.unit()
                ),
                points,
            }
        })
        .collect();
    let metric = match o.metric {
        MetricArg::Ape => "APE",
        MetricArg::Rpe => "RPE",
    };
    let title = o
        .title
        .clone()
        .unwrap_or_else(|| format!("{metric} w.r.t. {}", relation.description()));
    let x_desc = if timed { "t (s)" } else { "index" };
    let y_desc = format!("{metric} ({})", relation.unit());
    render(
        &o.out,
        &Figure::Curves {
            title: &title,
            x_desc,
            y_desc: &y_desc,
            curves: &curves,
        },
    )?;
    eprintln!("wrote {}", o.out.display());
    Ok(())
}
