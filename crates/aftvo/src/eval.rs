//! `aftvo eval`: loading the pair, running the metric, printing a table or one JSON object.

use crate::{
    AlignArg, ApeArgs, AssocArgs, DeltaUnitArg, FormatArg, KittiArgs, ReadArgs, RelationArg,
    RpeArgs,
};
use aftvo_core::Trajectory;
use aftvo_core::align::Alignment;
use aftvo_core::eval::{EvalOptions, PreparedPair, evaluate_ape, evaluate_rpe, prepare};
use aftvo_core::formats::{Format, read_trajectory};
use aftvo_core::metrics::{
    DeltaUnit, KittiMetric, MetricResult, PoseRelation, RpeOptions, kitti_metric,
};
use aftvo_core::sync::SyncOptions;
use anyhow::Result;
use std::path::Path;

impl From<FormatArg> for Format {
    fn from(f: FormatArg) -> Self {
        match f {
            FormatArg::Tum => Format::Tum,
            FormatArg::Kitti => Format::Kitti,
            FormatArg::Euroc => Format::Euroc,
        }
    }
}

impl From<AlignArg> for Alignment {
    fn from(a: AlignArg) -> Self {
        match a {
            AlignArg::None => Alignment::None,
            AlignArg::Se3 => Alignment::Se3,
            AlignArg::Sim3 => Alignment::Sim3,
            AlignArg::Scale => Alignment::Scale,
            AlignArg::Origin => Alignment::Origin,
        }
    }
}

impl From<RelationArg> for PoseRelation {
    fn from(r: RelationArg) -> Self {
        match r {
            RelationArg::Trans => PoseRelation::Translation,
            RelationArg::RotDeg => PoseRelation::RotationAngleDeg,
            RelationArg::RotRad => PoseRelation::RotationAngleRad,
            RelationArg::RotPart => PoseRelation::RotationPart,
            RelationArg::Full => PoseRelation::Full,
            RelationArg::PointDistance => PoseRelation::PointDistance,
            RelationArg::PointDistanceErrorRatio => PoseRelation::PointDistanceErrorRatio,
        }
    }
}

impl From<DeltaUnitArg> for DeltaUnit {
    fn from(u: DeltaUnitArg) -> Self {
        match u {
            DeltaUnitArg::Frames => DeltaUnit::Frames,
            DeltaUnitArg::M => DeltaUnit::Meters,
            DeltaUnitArg::Deg => DeltaUnit::Degrees,
            DeltaUnitArg::Rad => DeltaUnit::Radians,
        }
    }
}

/// Reads the ground truth with the ground-truth format and times options.
pub fn load_gt(path: &Path, read: &ReadArgs) -> Result<Trajectory> {
    let fmt = read.format.or(read.gt_format).map(Format::from);
    Ok(read_trajectory(path, fmt, read.gt_times.as_deref())?)
}

/// Reads an estimate with the estimate format and times options.
pub fn load_est(path: &Path, read: &ReadArgs) -> Result<Trajectory> {
    let fmt = read.format.or(read.est_format).map(Format::from);
    Ok(read_trajectory(path, fmt, read.est_times.as_deref())?)
}

/// Association/alignment options of the CLI as the library's.
pub fn eval_options(a: &AssocArgs) -> Result<EvalOptions> {
    anyhow::ensure!(
        a.max_diff.is_finite() && a.max_diff >= 0.0,
        "--max-diff must be a non-negative number of seconds, got {}",
        a.max_diff
    );
    anyhow::ensure!(
        a.offset.is_finite(),
        "--offset must be a finite number of seconds"
    );
    Ok(EvalOptions {
        sync: SyncOptions {
            max_diff_s: a.max_diff,
            offset_s: a.offset,
        },
        alignment: a.align.into(),
        n_to_align: a.n_to_align,
    })
}

fn alignment_note(a: Alignment) -> &'static str {
    match a {
        Alignment::None => "(not aligned)",
        Alignment::Se3 => "(with SE(3) Umeyama alignment)",
        Alignment::Sim3 => "(with Sim(3) Umeyama alignment)",
        Alignment::Scale => "(scale corrected)",
        Alignment::Origin => "(with origin alignment)",
    }
}

/// The one JSON object of `eval rpe|ape --json`, fields in their documented order.
#[derive(serde::Serialize)]
struct StatsJson<'a> {
    metric: &'a str,
    relation: &'a str,
    n: usize,
    rmse: f64,
    mean: f64,
    median: f64,
    std: f64,
    min: f64,
    max: f64,
    sse: f64,
}

fn print_json(metric: &str, relation: PoseRelation, r: &MetricResult) -> Result<()> {
    let s = &r.stats;
    let v = StatsJson {
        metric,
        relation: relation.cli_name(),
        n: s.n,
        rmse: s.rmse,
        mean: s.mean,
        median: s.median,
        std: s.std,
        min: s.min,
        max: s.max,
        sse: s.sse,
    };
    println!("{}", serde_json::to_string(&v)?);
    Ok(())
}

fn print_table(title: &str, pair: &PreparedPair, r: &MetricResult) {
    println!("{title}");
    println!(
        "reference: {} · estimate: {} · {} {}\n",
        pair.reference.name,
        pair.estimate.name,
        r.stats.n,
        if pair.associated {
            "values (associated by timestamp)"
        } else {
            "values (matched by index)"
        }
    );
    // evo prints the statistics in alphabetical order.
    let mut named = r.stats.named();
    named.sort_by_key(|(k, _)| *k);
    for (k, v) in named {
        println!("{k:>10}\t{v:.6}");
    }
}

/// `aftvo eval rpe`.
pub fn rpe(o: &RpeArgs) -> Result<()> {
    let pair = &o.pair;
    let gt = load_gt(&pair.gt, &pair.read)?;
    let est = load_est(&pair.est, &pair.read)?;
    let opts = eval_options(&pair.assoc)?;
    let rpe_opts = RpeOptions {
        relation: o.relation.into(),
        delta: o.delta,
        delta_unit: o.delta_unit.into(),
        rel_delta_tol: o.delta_tol,
        all_pairs: o.all_pairs,
        pairs_from_reference: o.pairs_from_reference,
    };
    let (prepared, result) = evaluate_rpe(&gt, &est, &opts, &rpe_opts)?;
    if o.json {
        return print_json("rpe", rpe_opts.relation, &result);
    }
    let title = format!(
        "RPE w.r.t. {} ({})\nfor delta = {} ({}) using {}\n{}",
        rpe_opts.relation.description(),
        rpe_opts.relation.unit(),
        o.delta,
        rpe_opts.delta_unit.cli_name(),
        if o.all_pairs {
            "all pairs"
        } else {
            "consecutive pairs"
        },
        alignment_note(opts.alignment)
    );
    print_table(&title, &prepared, &result);
    Ok(())
}

/// `aftvo eval ape`.
pub fn ape(a: &ApeArgs) -> Result<()> {
    let pair = &a.pair;
    let gt = load_gt(&pair.gt, &pair.read)?;
    let est = load_est(&pair.est, &pair.read)?;
    let opts = eval_options(&pair.assoc)?;
    let relation: PoseRelation = a.relation.into();
    let (prepared, result) = evaluate_ape(&gt, &est, &opts, relation)?;
    if a.json {
        return print_json("ape", relation, &result);
    }
    let title = format!(
        "APE w.r.t. {} ({})\n{}",
        relation.description(),
        relation.unit(),
        alignment_note(opts.alignment)
    );
    print_table(&title, &prepared, &result);
    Ok(())
}

/// `aftvo eval kitti`.
pub fn kitti(a: &KittiArgs) -> Result<()> {
    let pair = &a.pair;
    let gt = load_gt(&pair.gt, &pair.read)?;
    let est = load_est(&pair.est, &pair.read)?;
    let prepared = prepare(&gt, &est, &eval_options(&pair.assoc)?)?;
    let m: KittiMetric = kitti_metric(&prepared.reference, &prepared.estimate)?;
    if a.json {
        println!("{}", serde_json::to_string(&m)?);
        return Ok(());
    }
    println!("KITTI odometry metric ({} segments)", m.n);
    println!(
        "reference: {} · estimate: {}\n",
        prepared.reference.name, prepared.estimate.name
    );
    println!(
        "{:>10}  {:>6}  {:>10}  {:>14}",
        "length m", "n", "t_err %", "r_err deg/100m"
    );
    for s in &m.segments {
        println!(
            "{:>10.0}  {:>6}  {:>10.4}  {:>14.4}",
            s.length_m, s.n, s.t_err_pct, s.r_err_deg_per_100m
        );
    }
    println!(
        "{:>10}  {:>6}  {:>10.4}  {:>14.4}",
        "all", m.n, m.t_err_pct, m.r_err_deg_per_100m
    );
    Ok(())
}
