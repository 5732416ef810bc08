//! Result rows: what every table reports, typed, and their CSV and JSON forms.

use crate::error::{Context, Result};
use crate::methods::Method;
use aftvo_core::Trajectory;
use aftvo_core::dataset::{Condition, SequenceData};
use aftvo_core::eval::{EvalOptions, WholeTrajectory, evaluate_rpe, whole_trajectory};
use aftvo_core::metrics::{PoseRelation, RpeOptions, Statistics};
use serde::{Serialize, Serializer};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// The tables of a report.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Table {
    /// Table I: camera sets.
    I,
    /// Table II: module ablations.
    II,
    /// Table III: conditions against the baselines.
    III,
    /// Cameras lost at test time.
    Degradation,
    /// The `ideal` preset.
    Ideal,
}

impl Table {
    /// The name in `results.csv`.
    pub fn name(self) -> &'static str {
        match self {
            Table::I => "I",
            Table::II => "II",
            Table::III => "III",
            Table::Degradation => "degradation",
            Table::Ideal => "ideal",
        }
    }
}

impl Serialize for Table {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

fn condition_name(c: &Option<Condition>) -> &'static str {
    c.map_or("all", Condition::name)
}

fn serialize_condition<S: Serializer>(
    c: &Option<Condition>,
    s: S,
) -> std::result::Result<S::Ok, S::Error> {
    s.serialize_str(condition_name(c))
}

/// One line of the results (also a row of results.csv): RPE of evo (translation, delta 1
/// query, no alignment) pooled over every pair of the sequences it covers.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// The table.
    pub table: Table,
    /// Row label (a camera set, an ablation, a method, a number of cameras).
    pub row: String,
    /// The method.
    pub method: Method,
    /// Cameras used at test time.
    pub cameras: String,
    /// The condition, or every condition (`all`).
    #[serde(serialize_with = "serialize_condition")]
    pub condition: Option<Condition>,
    /// Test sequences.
    pub sequences: usize,
    /// RPE pairs.
    pub n: usize,
    /// RPE translation RMSE, m.
    pub rmse: f64,
    /// Max, m.
    pub max: f64,
    /// Mean, m.
    pub mean: f64,
    /// Std, m.
    pub std: f64,
    /// RPE rotation-angle RMSE, degrees.
    pub rot_rmse_deg: f64,
    /// Whole trajectories, mean over sequences: APE (SE(3)-aligned) RMSE, m.
    pub ape_m: f64,
    /// RPE translation RMSE over 50 m of path (origin-aligned), m.
    pub rpe_50m_m: f64,
    /// Heading drift first → last pose, degrees.
    pub heading_deg: f64,
    /// Path-length error |estimate / reference − 1|, %.
    pub path_err_pct: f64,
    /// Training seeds the row averages (1: one run, or a method that trains nothing).
    pub seeds: usize,
    /// The spread over those seeds (sample standard deviations; zeros for one seed).
    pub spread: Spread,
}

/// Sample standard deviations over training seeds of a row's headline figures.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Spread {
    /// Of the RPE translation RMSE, m.
    pub rmse: f64,
    /// Of the APE, m.
    pub ape_m: f64,
    /// Of the RPE over 50 m, m.
    pub rpe_50m_m: f64,
    /// Of the heading drift, degrees.
    pub heading_deg: f64,
    /// Of the path-length error, %.
    pub path_err_pct: f64,
}

/// Sample standard deviation (n − 1); 0 for fewer than two values.
pub fn sample_std(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

impl Row {
    /// The row of one method trained with several seeds: every figure the mean of the seeds'
    /// (counts from the first), and their spread. `None` for no rows.
    pub fn over_seeds(rows: &[Row]) -> Option<Row> {
        let first = rows.first()?;
        let k = rows.len() as f64;
        let figure = |f: fn(&Row) -> f64| -> (f64, f64) {
            let v: Vec<f64> = rows.iter().map(f).collect();
            (v.iter().sum::<f64>() / k, sample_std(&v))
        };
        let (rmse, rmse_sd) = figure(|r| r.rmse);
        let (ape_m, ape_sd) = figure(|r| r.ape_m);
        let (rpe_50m_m, rpe50_sd) = figure(|r| r.rpe_50m_m);
        let (heading_deg, heading_sd) = figure(|r| r.heading_deg);
        let (path_err_pct, path_sd) = figure(|r| r.path_err_pct);
        Some(Row {
            rmse,
            max: figure(|r| r.max).0,
            mean: figure(|r| r.mean).0,
            std: figure(|r| r.std).0,
            rot_rmse_deg: figure(|r| r.rot_rmse_deg).0,
            ape_m,
            rpe_50m_m,
            heading_deg,
            path_err_pct,
            seeds: rows.len(),
            spread: Spread {
                rmse: rmse_sd,
                ape_m: ape_sd,
                rpe_50m_m: rpe50_sd,
                heading_deg: heading_sd,
                path_err_pct: path_sd,
            },
            ..first.clone()
        })
    }
}

/// The header of `results.csv`.
pub const CSV_HEADER: &str = "table,row,method,cameras,condition,sequences,n,rmse_m,max_m,mean_m,std_m,rot_rmse_deg,\
     ape_m,rpe_50m_m,heading_deg,path_err_pct,seeds,rmse_sd_m,ape_sd_m,rpe_50m_sd_m,heading_sd_deg,path_err_sd_pct\n";

/// A CSV field in double quotes (inner quotes doubled, RFC 4180).
fn quoted(text: &str) -> String {
    format!("\"{}\"", text.replace('"', "\"\""))
}

/// The rows as `results.csv` (text fields quoted: labels hold commas).
pub fn to_csv(rows: &[Row]) -> String {
    let mut csv = String::from(CSV_HEADER);
    for r in rows {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.4},{:.4},{},{:.6},{:.6},{:.6},{:.4},{:.4}",
            r.table.name(),
            quoted(&r.row),
            quoted(r.method.name()),
            quoted(&r.cameras),
            condition_name(&r.condition),
            r.sequences,
            r.n,
            r.rmse,
            r.max,
            r.mean,
            r.std,
            r.rot_rmse_deg,
            r.ape_m,
            r.rpe_50m_m,
            r.heading_deg,
            r.path_err_pct,
            r.seeds,
            r.spread.rmse,
            r.spread.ape_m,
            r.spread.rpe_50m_m,
            r.spread.heading_deg,
            r.spread.path_err_pct
        );
    }
    csv
}

/// The first row of `table` for `method` over every condition whose label is `row` (any label
/// when `None`).
pub fn find<'a>(
    rows: &'a [Row],
    table: Table,
    method: Method,
    row: Option<&str>,
) -> Option<&'a Row> {
    rows.iter().find(|r| {
        r.table == table
            && r.method == method
            && r.condition.is_none()
            && row.is_none_or(|l| r.row == l)
    })
}

/// Every RPE pair's error of one method over a set of sequences, per condition.
#[derive(Default, Debug, Clone)]
pub struct RpeErrors {
    trans: BTreeMap<Option<Condition>, Vec<f64>>,
    rot: BTreeMap<Option<Condition>, Vec<f64>>,
    seqs: BTreeMap<Option<Condition>, usize>,
    whole: BTreeMap<Option<Condition>, Vec<WholeTrajectory>>,
}

fn mean_of(v: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = v
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

impl RpeErrors {
    /// The errors of `trajs` (one per sequence, in order) against the sequences' ground truth.
    pub fn of(seqs: &[SequenceData], trajs: &[Trajectory]) -> Result<RpeErrors> {
        let mut e = RpeErrors::default();
        let rot = RpeOptions {
            relation: PoseRelation::RotationAngleDeg,
            ..RpeOptions::default()
        };
        for (s, t) in seqs.iter().zip(trajs) {
            let what = || format!("RPE of {}", s.entry.name);
            let (_, tr) = evaluate_rpe(&s.gt, t, &EvalOptions::default(), &RpeOptions::default())
                .within(what)?;
            let (_, rr) = evaluate_rpe(&s.gt, t, &EvalOptions::default(), &rot).within(what)?;
            let w = whole_trajectory(&s.gt, t).within(what)?;
            for key in [None, Some(s.entry.condition)] {
                e.whole.entry(key).or_default().push(w);
                e.trans.entry(key).or_default().extend(&tr.errors);
                e.rot.entry(key).or_default().extend(&rr.errors);
                *e.seqs.entry(key).or_default() += 1;
            }
        }
        Ok(e)
    }

    fn errors(map: &BTreeMap<Option<Condition>, Vec<f64>>, c: Option<Condition>) -> &[f64] {
        map.get(&c).map_or(&[][..], |v| &v[..])
    }

    /// RPE translation RMSE of a condition (or all, `None`).
    pub fn rmse(&self, condition: Option<Condition>) -> f64 {
        Statistics::of(Self::errors(&self.trans, condition)).rmse
    }

    /// The mean whole-trajectory figures of a condition (or all, `None`).
    pub fn whole(&self, condition: Option<Condition>) -> WholeTrajectory {
        let w = self.whole.get(&condition).map_or(&[][..], |v| &v[..]);
        WholeTrajectory {
            ape_m: mean_of(w.iter().map(|x| x.ape_m)),
            rpe_50m_m: mean_of(w.iter().map(|x| x.rpe_50m_m)),
            heading_deg: mean_of(w.iter().map(|x| x.heading_deg)),
            path_ratio: mean_of(w.iter().map(|x| x.path_ratio)),
        }
    }

    /// The mean path-length error |ratio − 1| of a condition, %.
    pub fn path_err_pct(&self, condition: Option<Condition>) -> f64 {
        let w = self.whole.get(&condition).map_or(&[][..], |v| &v[..]);
        100.0 * mean_of(w.iter().map(|x| (x.path_ratio - 1.0).abs()))
    }

    /// The result row of these errors.
    pub fn row(
        &self,
        table: Table,
        row: &str,
        method: Method,
        cameras: &str,
        condition: Option<Condition>,
    ) -> Row {
        let t = Statistics::of(Self::errors(&self.trans, condition));
        let r = Statistics::of(Self::errors(&self.rot, condition));
        let w = self.whole(condition);
        Row {
            table,
            row: row.into(),
            method,
            cameras: cameras.into(),
            condition,
            sequences: self.seqs.get(&condition).copied().unwrap_or(0),
            n: t.n,
            rmse: t.rmse,
            max: t.max,
            mean: t.mean,
            std: t.std,
            rot_rmse_deg: r.rmse,
            ape_m: w.ape_m,
            rpe_50m_m: w.rpe_50m_m,
            heading_deg: w.heading_deg,
            path_err_pct: self.path_err_pct(condition),
            seeds: 1,
            spread: Spread::default(),
        }
    }
}
