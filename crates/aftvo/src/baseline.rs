//! `aftvo baseline single|ekf|interp|smoother`: the classical baselines over a dataset's measurements.

use crate::args::{CommonArgs, EkfArgs, InterpArgs, SingleArgs, SmootherArgs};
use aftvo_core::dataset::{Dataset, SequenceData};
use aftvo_experiment::methods::{Estimator, read_ekf_config, tune_ekf};
use aftvo_filter::tune::Grid;
use anyhow::{Context, Result};

fn open(c: &CommonArgs) -> Result<Dataset> {
    let ds = Dataset::open(&c.data)?;
    std::fs::create_dir_all(&c.out).with_context(|| format!("creating {}", c.out.display()))?;
    Ok(ds)
}

/// Runs `e` on every sequence, writes OUT/<sequence>.tum, says how many.
fn write_all(c: &CommonArgs, seqs: &[SequenceData], e: Estimator<'_>, what: &str) -> Result<()> {
    let mut n = 0;
    for s in seqs {
        if let Some(t) = e.estimate(s)? {
            s.write_estimate(&c.out, &t)?;
            n += 1;
        }
    }
    eprintln!(
        "wrote {n} {} {what} trajectories to {}",
        c.split.name(),
        c.out.display()
    );
    Ok(())
}

/// `aftvo baseline single`.
pub fn single(a: &SingleArgs) -> Result<()> {
    let ds = open(&a.common)?;
    let seqs = ds.load_split(a.common.split, &[])?;
    let e = Estimator::Single { camera: &a.camera };
    write_all(&a.common, &seqs, e, &a.camera)
}

/// `aftvo baseline ekf`.
pub fn ekf(a: &EkfArgs) -> Result<()> {
    let ds = open(&a.common)?;
    let cfg = match &a.config {
        Some(path) => read_ekf_config(path)?,
        None => {
            let seqs = ds.load_split(a.tune_split, &a.cameras)?;
            let (best, points) = tune_ekf(&seqs, &Grid::default(), &a.common.out)?;
            eprintln!(
                "EKF grid search on {} {} sequences: best of {} is q_linear {} m²/s³, q_angular {} rad²/s³, \
                 stamp {}, gate {} (RPE {:.5} m); saved to {}",
                seqs.len(),
                a.tune_split.name(),
                points.len(),
                best.q_linear,
                best.q_angular,
                best.stamp.name(),
                best.gate,
                points[0].rmse,
                a.common.out.join("ekf.toml").display()
            );
            best
        }
    };
    let seqs = ds.load_split(a.common.split, &a.cameras)?;
    write_all(&a.common, &seqs, Estimator::Ekf(&cfg), "EKF")
}

/// `aftvo baseline interp`.
pub fn interp(a: &InterpArgs) -> Result<()> {
    let ds = open(&a.common)?;
    let seqs = ds.load_split(a.common.split, &a.cameras)?;
    write_all(
        &a.common,
        &seqs,
        Estimator::Interpolation,
        "interpolation-fusion",
    )
}

/// `aftvo baseline smoother`.
pub fn smoother(a: &SmootherArgs) -> Result<()> {
    let ds = open(&a.common)?;
    let cfg = match &a.config {
        Some(path) => read_ekf_config(path)?,
        None => aftvo_filter::ekf::EkfConfig::default(),
    };
    let seqs = ds.load_split(a.common.split, &a.cameras)?;
    write_all(
        &a.common,
        &seqs,
        Estimator::Smoother(&cfg, a.lag),
        &format!("smoother ({} s lag)", a.lag),
    )
}
