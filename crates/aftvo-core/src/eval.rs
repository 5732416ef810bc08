//! The evaluation pipeline of `evo_rpe` / `evo_ape`: associate by timestamps (when both
//! trajectories have them), align, then compute the metric.

use crate::align::{Alignment, Sim3, align_trajectory};
use crate::error::Result;
use crate::metrics::{MetricResult, PoseRelation, RpeOptions, ape, rpe};
use crate::sync::{SyncOptions, associate};
use crate::trajectory::Trajectory;

/// Options shared by RPE and APE evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EvalOptions {
    /// Timestamp association.
    pub sync: SyncOptions,
    /// Alignment of the estimate to the reference.
    pub alignment: Alignment,
    /// Use only the first n poses to compute the alignment.
    pub n_to_align: Option<usize>,
}

/// A reference/estimate pair ready for a metric.
#[derive(Debug, Clone)]
pub struct PreparedPair {
    /// The reference, reduced to the associated poses.
    pub reference: Trajectory,
    /// The estimate, associated and aligned.
    pub estimate: Trajectory,
    /// The alignment applied to the estimate.
    pub alignment: Option<Sim3>,
    /// Whether the pair was associated by timestamps (else by index).
    pub associated: bool,
}

/// Associates (if both are stamped) and aligns `est` to `reference`.
pub fn prepare(
    reference: &Trajectory,
    est: &Trajectory,
    opts: &EvalOptions,
) -> Result<PreparedPair> {
    let associated = reference.stamps_s.is_some() && est.stamps_s.is_some();
    let (reference, mut estimate) = if associated {
        associate(reference, est, opts.sync)?
    } else {
        (reference.clone(), est.clone())
    };
    let alignment = align_trajectory(&mut estimate, &reference, opts.alignment, opts.n_to_align)?;
    Ok(PreparedPair {
        reference,
        estimate,
        alignment,
        associated,
    })
}

/// `evo_rpe`: association, alignment, RPE.
pub fn evaluate_rpe(
    reference: &Trajectory,
    est: &Trajectory,
    opts: &EvalOptions,
    rpe_opts: &RpeOptions,
) -> Result<(PreparedPair, MetricResult)> {
    let pair = prepare(reference, est, opts)?;
    let result = rpe(&pair.reference, &pair.estimate, rpe_opts)?;
    Ok((pair, result))
}

/// `evo_ape`: association, alignment, APE.
pub fn evaluate_ape(
    reference: &Trajectory,
    est: &Trajectory,
    opts: &EvalOptions,
    relation: PoseRelation,
) -> Result<(PreparedPair, MetricResult)> {
    let pair = prepare(reference, est, opts)?;
    let result = ape(&pair.reference, &pair.estimate, relation)?;
    Ok((pair, result))
}

/// How evo words an alignment in its result titles.
pub fn alignment_note(a: Alignment) -> &'static str {
    match a {
        Alignment::None => "(not aligned)",
        Alignment::Se3 => "(with SE(3) Umeyama alignment)",
        Alignment::Sim3 => "(with Sim(3) Umeyama alignment)",
        Alignment::Scale => "(scale corrected)",
        Alignment::Origin => "(with origin alignment)",
    }
}

/// The one JSON object of `aftvo eval rpe|ape --json`, fields in their documented order.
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

/// A result as one JSON object: `{"metric", "relation", "n", "rmse", "mean", "median", "std",
/// "min", "max", "sse"}`.
pub fn result_json(metric: &str, relation: PoseRelation, r: &MetricResult) -> String {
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
    // Plain numbers and strings: serialising cannot fail.
    serde_json::to_string(&v).unwrap_or_default()
}

/// A result as evo prints it: the title, what was compared, the statistics in alphabetical order.
pub fn result_table(title: &str, pair: &PreparedPair, r: &MetricResult) -> String {
    let how = if pair.associated {
        "values (associated by timestamp)"
    } else {
        "values (matched by index)"
    };
    let mut out = format!(
        "{title}\nreference: {} · estimate: {} · {} {how}\n\n",
        pair.reference.name, pair.estimate.name, r.stats.n
    );
    let mut named = r.stats.named();
    named.sort_by_key(|(k, _)| *k);
    for (k, v) in named {
        out += &format!("{k:>10}\t{v:.6}\n");
    }
    out
}
