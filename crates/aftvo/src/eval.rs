//! `aftvo eval`: loading the pair, running the metric, printing a table or one JSON object.

use crate::args::{ApeArgs, AssocArgs, KittiArgs, ReadArgs, RpeArgs};
use aftvo_core::Trajectory;
use aftvo_core::eval::{
    EvalOptions, alignment_note, evaluate_ape, evaluate_rpe, prepare, result_json, result_table,
};
use aftvo_core::formats::{Format, read_trajectory};
use aftvo_core::metrics::{KittiMetric, PoseRelation, RpeOptions, kitti_metric};
use aftvo_core::sync::SyncOptions;
use anyhow::Result;
use std::path::Path;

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
    Ok(EvalOptions {
        sync: SyncOptions::new(a.max_diff, a.offset)?,
        alignment: a.align.into(),
        n_to_align: a.n_to_align,
    })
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
        println!("{}", result_json("rpe", rpe_opts.relation, &result));
        return Ok(());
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
    print!("{}", result_table(&title, &prepared, &result));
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
        println!("{}", result_json("ape", relation, &result));
        return Ok(());
    }
    let title = format!(
        "APE w.r.t. {} ({})\n{}",
        relation.description(),
        relation.unit(),
        alignment_note(opts.alignment)
    );
    print!("{}", result_table(&title, &prepared, &result));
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
    print!(
        "{}",
        m.table(&prepared.reference.name, &prepared.estimate.name)
    );
    Ok(())
}

/// `aftvo eval whole`.
pub fn whole(a: &KittiArgs) -> Result<()> {
    let pair = &a.pair;
    let gt = load_gt(&pair.gt, &pair.read)?;
    let est = load_est(&pair.est, &pair.read)?;
    let w = aftvo_core::eval::whole_trajectory(&gt, &est)?;
    if a.json {
        println!("{}", serde_json::to_string(&w)?);
        return Ok(());
    }
    println!(
        "APE (SE(3)-aligned) {:.4} m · RPE over 50 m {:.4} m · heading drift {:.3}° · path length {:.4} × the reference's",
        w.ape_m, w.rpe_50m_m, w.heading_deg, w.path_ratio
    );
    Ok(())
}
