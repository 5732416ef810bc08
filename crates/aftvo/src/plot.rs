//! `aftvo plot`: trajectory top views and error curves (the drawing is in
//! `aftvo_experiment::plot`).

use crate::args::{MetricArg, PlotErrorArgs, PlotTrajArgs, XAxisArg};
use crate::eval::{eval_options, load_est, load_gt};
use aftvo_core::eval::{evaluate_ape, evaluate_rpe, prepare};
use aftvo_core::metrics::{PoseRelation, RpeOptions};
use aftvo_experiment::plot::{
    AXIS_NAMES, Figure, Series, error_series, plane_axes, render, series_of,
};
use anyhow::Result;
use std::path::Path;

fn label_for(labels: &[String], k: usize, path: &Path) -> String {
    labels.get(k).cloned().unwrap_or_else(|| {
        path.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    })
}

/// `aftvo plot traj`.
pub fn traj(o: &PlotTrajArgs) -> Result<()> {
    let gt = load_gt(&o.input.gt, &o.input.read)?;
    let opts = eval_options(&o.input.assoc)?;
    let axes = plane_axes(o.plane.into(), &gt);
    let names = AXIS_NAMES;
    let mut estimates = Vec::new();
    for (k, path) in o.input.est.iter().enumerate() {
        let est = load_est(path, &o.input.read)?;
        // Only the alignment matters for drawing; associate just to compute it.
        let aligned = if opts.alignment == aftvo_core::align::Alignment::None {
            est
        } else {
            prepare(&gt, &est, &opts)?.estimate
        };
        estimates.push(series_of(
            &label_for(&o.input.label, k, path),
            &aligned,
            axes,
        ));
    }
    let reference = series_of("ground truth", &gt, axes);
    let title = o
        .input
        .title
        .clone()
        .unwrap_or_else(|| format!("trajectory ({}{} plane)", names[axes.0], names[axes.1]));
    let ax = (names[axes.0], names[axes.1]);
    render(
        &o.input.out,
        &Figure::TopView {
            title: &title,
            axes: ax,
            reference: &reference,
            estimates: &estimates,
        },
    )?;
    eprintln!("wrote {}", o.input.out.display());
    Ok(())
}

/// `aftvo plot error`.
pub fn error(o: &PlotErrorArgs) -> Result<()> {
    let gt = load_gt(&o.input.gt, &o.input.read)?;
    let opts = eval_options(&o.input.assoc)?;
    let relation: PoseRelation = o.relation.into();
    let mut results = Vec::new();
    for path in &o.input.est {
        let est = load_est(path, &o.input.read)?;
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
            let label = label_for(&o.input.label, k, &o.input.est[k]);
            let label = format!(
                "{label} (rmse {:.4} {})",
                result.stats.rmse,
                relation.unit()
            );
            error_series(&label, pair, result, timed)
        })
        .collect();
    let metric = match o.metric {
        MetricArg::Ape => "APE",
        MetricArg::Rpe => "RPE",
    };
    let title = o
        .input
        .title
        .clone()
        .unwrap_or_else(|| format!("{metric} w.r.t. {}", relation.description()));
    let x_desc = if timed { "t (s)" } else { "index" };
    let y_desc = format!("{metric} ({})", relation.unit());
    render(
        &o.input.out,
        &Figure::Curves {
            title: &title,
            x_desc,
            y_desc: &y_desc,
            curves: &curves,
        },
    )?;
    eprintln!("wrote {}", o.input.out.display());
    Ok(())
}
