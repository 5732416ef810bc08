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
    finite_result("RPE", &pair, &result)?;
    Ok((pair, result))
}

/// A metric over no pair, or with a NaN or infinite error value, is refused: a result that
/// reads `"rmse": null` (or NaN in a table) is not a number anyone can use.
fn finite_result(metric: &str, pair: &PreparedPair, r: &MetricResult) -> Result<()> {
    let names = || {
        format!(
            "{} of {} against {}",
            metric, pair.estimate.name, pair.reference.name
        )
    };
    if r.errors.is_empty() {
        return Err(crate::Error::Metric(format!(
            "{}: no pose pair to evaluate ({} associated poses); use a smaller --delta or longer trajectories",
            names(),
            pair.reference.len()
        )));
    }
    if let Some(i) = r.errors.iter().position(|e| !e.is_finite()) {
        return Err(crate::Error::NonFinite {
            what: names(),
            detail: format!(
                "the error of value {} (pose {}) is {}: the poses hold values too large (or not finite) to compare",
                i + 1,
                r.ids.get(i).copied().unwrap_or(i) + 1,
                r.errors[i]
            ),
        });
    }
    Ok(())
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
    finite_result("APE", &pair, &result)?;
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

/// Whole-trajectory figures of one estimate, the ones a user sees on a plot (beside the paper's
/// per-step RPE, which is blind to a small bias that accumulates).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct WholeTrajectory {
    /// APE translation RMSE after SE(3) Umeyama alignment (evo `ape -a`), m.
    pub ape_m: f64,
    /// RPE translation RMSE over 50 m of path, origin-aligned (evo `rpe --delta 50
    /// --delta_unit m --align_origin`), m; NaN for a path shorter than 50 m.
    pub rpe_50m_m: f64,
    /// Heading drift: |change of heading from the first to the last associated pose, estimate −
    /// reference|, degrees; heading is the rotation about the vertical, taken as the axis along
    /// which the reference extends least (z in a vehicle's world, y in KITTI's camera frame).
    pub heading_deg: f64,
    /// Path length of the estimate / of the reference over the associated poses.
    pub path_ratio: f64,
}

fn path_length(t: &Trajectory) -> f64 {
    t.poses
        .windows(2)
        .map(|p| (p[1].translation - p[0].translation).norm())
        .sum()
}

/// [`WholeTrajectory`] of `est` against `reference` (associated by timestamps when both have
/// them).
pub fn whole_trajectory(reference: &Trajectory, est: &Trajectory) -> Result<WholeTrajectory> {
    let se3 = EvalOptions {
        alignment: Alignment::Se3,
        ..EvalOptions::default()
    };
    // A straight path cannot be Umeyama-aligned (degenerate): its APE is NaN, the rest stands.
    let ape_m = match evaluate_ape(reference, est, &se3, PoseRelation::Translation) {
        Ok((_, r)) => r.stats.rmse,
        Err(crate::Error::Alignment(_)) => f64::NAN,
        Err(e) => return Err(e),
    };
    let pair = prepare(reference, est, &EvalOptions::default())?;
    let origin = EvalOptions {
        alignment: Alignment::Origin,
        ..EvalOptions::default()
    };
    let d50 = RpeOptions {
        delta: 50.0,
        delta_unit: crate::metrics::DeltaUnit::Meters,
        ..RpeOptions::default()
    };
    let rpe_50m_m = match evaluate_rpe(reference, est, &origin, &d50) {
        Ok((_, r)) if !r.errors.is_empty() => r.stats.rmse,
        _ => f64::NAN,
    };
    let (g, e) = (&pair.reference.poses, &pair.estimate.poses);
    // The vertical is the axis along which the reference extends least (z for a vehicle's
    // world, y for KITTI's camera frame); heading is the rotation about it.
    let up = {
        let n = g.len().max(1) as f64;
        let mean = g
            .iter()
            .map(|p| p.translation)
            .sum::<nalgebra::Vector3<f64>>()
            / n;
        let var = g
            .iter()
            .map(|p| (p.translation - mean).map(|x| x * x))
            .sum::<nalgebra::Vector3<f64>>();
        var.imin()
    };
    let yaw = |p: &crate::geometry::Pose| {
        let r = &p.rotation;
        match up {
            0 => r[(2, 1)].atan2(r[(1, 1)]),
            1 => r[(0, 2)].atan2(r[(0, 0)]),
            _ => r[(1, 0)].atan2(r[(0, 0)]),
        }
    };
    let (heading_deg, path_ratio) = match (g.first(), g.last(), e.first(), e.last()) {
        (Some(g0), Some(g1), Some(e0), Some(e1)) => {
            let err = (yaw(e1) - yaw(e0)) - (yaw(g1) - yaw(g0));
            let wrapped = (err + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            let truth = path_length(&pair.reference);
            (
                wrapped.abs().to_degrees(),
                path_length(&pair.estimate) / truth.max(1e-12),
            )
        }
        _ => (f64::NAN, f64::NAN),
    };
    Ok(WholeTrajectory {
        ape_m,
        rpe_50m_m,
        heading_deg,
        path_ratio,
    })
}

#[cfg(test)]
mod whole_tests {
    use super::*;
    use crate::geometry::Pose;
    use nalgebra::Vector6;

    /// 200 m at 1 m per stamp on a gentle curve (0.2° per step); the estimate turns by
    /// `yaw_per_step` more and scales by `scale` each step.
    fn pair(yaw_per_step: f64, scale: f64) -> (Trajectory, Trajectory) {
        let mut g = Pose::identity();
        let mut e = Pose::identity();
        let (mut gs, mut es) = (vec![g], vec![e]);
        for _ in 0..200 {
            let turn = 0.2f64.to_radians();
            g = g.compose(&Pose::from_vec6(&Vector6::new(
                1.0, 0.0, 0.0, 0.0, 0.0, turn,
            )));
            e = e.compose(&Pose::from_vec6(&Vector6::new(
                scale,
                0.0,
                0.0,
                0.0,
                0.0,
                turn + yaw_per_step,
            )));
            gs.push(g);
            es.push(e);
        }
        let t: Vec<f64> = (0..=200).map(|i| i as f64 * 0.1).collect();
        (
            Trajectory::from_stamped("gt", t.clone(), gs),
            Trajectory::from_stamped("est", t, es),
        )
    }

    #[test]
    fn drift_shows_in_heading_path_and_ape_but_not_in_a_perfect_estimate() {
        let (g, e) = pair(0.0, 1.0);
        let w = whole_trajectory(&g, &e).unwrap();
        assert!(
            w.ape_m < 1e-9 && w.rpe_50m_m < 1e-9 && w.heading_deg < 1e-6,
            "{w:?}"
        );
        assert!((w.path_ratio - 1.0).abs() < 1e-12);
        // 0.05° per step over 200 steps: 10° of heading drift; per-step error stays tiny.
        let (g, e) = pair(0.05f64.to_radians(), 1.0);
        let w = whole_trajectory(&g, &e).unwrap();
        assert!((w.heading_deg - 10.0).abs() < 1e-6, "{}", w.heading_deg);
        assert!(w.ape_m > 1.0 && w.rpe_50m_m > 1.0, "{w:?}");
        let (g, e) = pair(0.0, 0.95);
        let w = whole_trajectory(&g, &e).unwrap();
        assert!((w.path_ratio - 0.95).abs() < 1e-9, "{}", w.path_ratio);
    }
}
