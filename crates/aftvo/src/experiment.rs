//! `aftvo experiment paper` (the paper's Tables I–III on a dataset, plus degradation and the
//! `ideal` preset) and `aftvo demo` (the same pipeline, small, on a generated set).
//!
//! Every step leaves its results on disk under the report folder — trained runs in `runs/`, the
//! EKF's grid search in `ekf/`, every estimated trajectory in `traj/<method>/<sequence>.tum` —
//! and a rerun reuses finished training runs and resumes unfinished ones, so a crash loses at
//! most one epoch.

use crate::baseline::{
    bar, ekf_trajectory, interp_trajectory, load_split, queries, single_trajectory, tune_ekf,
    write_sequence_trajectory,
};
use crate::nn_cli::{DeviceArg, device, named_config, train_with_progress};
use crate::plot::{Figure, Series, plane_axes, render, series_of};
use aftvo_core::Trajectory;
use aftvo_core::dataset::{Condition, Dataset, SequenceData, Split};
use aftvo_core::eval::{EvalOptions, evaluate_rpe};
use aftvo_core::metrics::{PoseRelation, RpeOptions, Statistics};
use aftvo_filter::ekf::EkfConfig;
use aftvo_filter::tune::Grid;
use aftvo_nn::config::{AftConfig, TimeEncoding};
use aftvo_nn::fuse::{Fusion, Queries, fuse_sequence, fuse_sequence_strided};
use aftvo_nn::run::{RunDir, RunState};
use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use clap::Args;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The paper's camera names → nuScenes channels.
const SHORT: [(&str, &str); 6] = [
    ("F", "CAM_FRONT"),
    ("FR", "CAM_FRONT_RIGHT"),
    ("FL", "CAM_FRONT_LEFT"),
    ("B", "CAM_BACK"),
    ("BR", "CAM_BACK_RIGHT"),
    ("BL", "CAM_BACK_LEFT"),
];

/// Table I's camera sets, in the paper's order.
const TABLE1: [&str; 6] = ["F", "F+FR+FL", "F+BR+BL", "F+B", "F+FR+FL+B", "All"];

fn cameras_of(set: &str) -> Vec<String> {
    if set == "All" {
        return Vec::new();
    }
    set.split('+')
        .filter_map(|s| {
            SHORT
                .iter()
                .find(|(k, _)| *k == s)
                .map(|(_, c)| c.to_string())
        })
        .collect()
}

fn short_of(camera: &str) -> String {
    SHORT
        .iter()
        .find(|(_, c)| *c == camera)
        .map(|(k, _)| k.to_string())
        .unwrap_or_else(|| camera.to_string())
}

/// `aftvo experiment paper`.
#[derive(Args, Debug)]
pub struct PaperArgs {
    /// Dataset directory (nuScenes preset or layout: six cameras for Table I).
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Report folder: REPORT.md, results.csv, results.json, *.png, runs/, traj/, ekf/.
    #[arg(long, value_name = "REPORT")]
    pub out: PathBuf,
    /// AFT configuration: `small`, `paper` or a TOML file.
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Epochs of every training run (default: the configuration's).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Seed of every training run (default: the configuration's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Which tables: 1 (cameras), 2 (modules), 3 (conditions, baselines).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    pub tables: Vec<u8>,
    /// Skip the `ideal`-preset comparison (it generates a dataset like --data and trains once more).
    #[arg(long)]
    pub no_ideal: bool,
    /// Skip the test-time camera-removal study.
    #[arg(long)]
    pub no_degradation: bool,
    /// Length of the AFT's sliding windows at test time, s.
    #[arg(long, default_value_t = 2.0)]
    pub window_seconds: f64,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: DeviceArg,
}

/// `aftvo demo`.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output folder (data/, runs/, REPORT.md, plots).
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// Sequences to generate (nuScenes preset).
    #[arg(long, default_value_t = 100)]
    pub sequences: usize,
    /// Length of each sequence, s.
    #[arg(long, default_value_t = 30.0)]
    pub seconds: f64,
    /// AFT configuration: `small`, `paper` or a TOML file.
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Training epochs.
    #[arg(long, default_value_t = 8)]
    pub epochs: usize,
    /// Training windows per epoch (8 × 1280 ≈ 2.7 min on 2 cores; the example report's
    /// 20 × 1280 halves the AFT's error).
    #[arg(long, default_value_t = 1280)]
    pub windows_per_epoch: usize,
    /// Seed of the data and the training.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// One line of the results (also a row of results.csv).
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// `I`, `II`, `III`, `degradation`, `ideal`.
    pub table: String,
    /// Row label.
    pub row: String,
    /// `AFT`, `EKF`, `interpolation`, `single`.
    pub method: String,
    /// Cameras used at test time.
    pub cameras: String,
    /// `all` or a condition.
    pub condition: String,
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
}

#[derive(Default)]
struct Errors {
    trans: BTreeMap<&'static str, Vec<f64>>,
    rot: BTreeMap<&'static str, Vec<f64>>,
    seqs: BTreeMap<&'static str, usize>,
}

impl Errors {
    fn of(seqs: &[SequenceData], trajs: &[Trajectory]) -> Result<Errors> {
        let mut e = Errors::default();
        let rot = RpeOptions {
            relation: PoseRelation::RotationAngleDeg,
            ..RpeOptions::default()
        };
        for (s, t) in seqs.iter().zip(trajs) {
            let (_, tr) = evaluate_rpe(&s.gt, t, &EvalOptions::default(), &RpeOptions::default())
                .with_context(|| format!("RPE of {}", s.entry.name))?;
            let (_, rr) = evaluate_rpe(&s.gt, t, &EvalOptions::default(), &rot)?;
            for key in ["all", s.entry.condition.name()] {
                e.trans.entry(key).or_default().extend(&tr.errors);
                e.rot.entry(key).or_default().extend(&rr.errors);
                *e.seqs.entry(key).or_default() += 1;
            }
        }
        Ok(e)
    }

    /// RPE translation RMSE of a condition (or `all`).
    fn rmse(&self, condition: &str) -> f64 {
        Statistics::of(self.trans.get(condition).map_or(&[][..], |v| &v[..])).rmse
    }

    fn row(&self, table: &str, row: &str, method: &str, cameras: &str, condition: &str) -> Row {
        let empty = Vec::new();
        let t = Statistics::of(self.trans.get(condition).unwrap_or(&empty));
        let r = Statistics::of(self.rot.get(condition).unwrap_or(&empty));
        Row {
            table: table.into(),
            row: row.into(),
            method: method.into(),
            cameras: cameras.into(),
            condition: condition.into(),
            sequences: self.seqs.get(condition).copied().unwrap_or(0),
            n: t.n,
            rmse: t.rmse,
            max: t.max,
            mean: t.mean,
            std: t.std,
            rot_rmse_deg: r.rmse,
        }
    }
}

/// A trained AFT variant.
#[derive(Debug, Clone, Serialize)]
struct TrainedRun {
    name: String,
    cameras: String,
    time_encoding: String,
    source_encoding: bool,
    epochs: usize,
    seed: u64,
    train_seconds: f64,
    best_val: f64,
    windows_per_s: f64,
    params: usize,
}

struct Ctx {
    out: PathBuf,
    dev: Device,
    window_s: f64,
    rows: Vec<Row>,
    runs: Vec<TrainedRun>,
    notes: Vec<String>,
}

impl Ctx {
    fn traj_dir(&self, method: &str) -> PathBuf {
        self.out.join("traj").join(method)
    }

    /// Trains (or reuses, or resumes) the variant `name` of the base configuration on `data`.
    fn ensure_run(&mut self, name: &str, data: &Path, cfg: &AftConfig) -> Result<RunDir> {
        let run = RunDir::new(self.out.join("runs").join(name));
        let existing = run.state()?;
        let state: RunState = match existing {
            Some(s) if s.history.len() >= cfg.train.epochs => {
                eprintln!(
                    "· {name}: reusing the finished run in {}",
                    run.dir.display()
                );
                s
            }
            other => {
                eprintln!(
                    "· training AFT {name} ({} epochs × {} windows){}",
                    cfg.train.epochs,
                    cfg.train.windows_per_epoch,
                    if other.is_some() { ", resuming" } else { "" }
                );
                train_with_progress(data, cfg, &run, other.is_some(), &self.dev)?
            }
        };
        let (model, _, _) = run.load_best(&self.dev)?;
        let last = state.history.last();
        self.runs.push(TrainedRun {
            name: name.into(),
            cameras: if cfg.train.cameras.is_empty() {
                "all".into()
            } else {
                cfg.train.cameras.join("+")
            },
            time_encoding: format!("{:?}", cfg.model.time_encoding).to_lowercase(),
            source_encoding: cfg.model.source_encoding,
            epochs: state.history.len(),
            seed: cfg.train.seed,
            train_seconds: state.history.iter().map(|r| r.seconds).sum(),
            best_val: state.best_val,
            windows_per_s: last.map(|r| r.windows_per_s).unwrap_or(f64::NAN),
            params: aftvo_nn::train::model_params(&model),
        });
        Ok(run)
    }

    /// Fuses every test sequence (measurements already restricted) with a run, windows every
    /// half window; writes the trajectories.
    fn fuse(&self, run: &RunDir, seqs: &[SequenceData], method: &str) -> Result<Vec<Trajectory>> {
        self.fuse_strided(run, seqs, method, self.window_s / 2.0)
    }

    /// [`Ctx::fuse`] with windows ending every `stride_s`.
    fn fuse_strided(
        &self,
        run: &RunDir,
        seqs: &[SequenceData],
        method: &str,
        stride_s: f64,
    ) -> Result<Vec<Trajectory>> {
        let fusion = Fusion::load(run, &self.dev)?;
        let dir = self.traj_dir(method);
        std::fs::create_dir_all(&dir)?;
        let b = bar(seqs.len(), &format!("fusing ({method})"));
        let mut out = Vec::new();
        for s in seqs {
            let t = fuse_sequence_strided(
                &fusion,
                &s.measurements,
                Queries::Times(queries(s)),
                self.window_s,
                stride_s,
            );
            write_sequence_trajectory(&dir, s, &t)?;
            out.push(t);
            b.inc(1);
        }
        b.finish_and_clear();
        Ok(out)
    }

    fn save(&self, seqs: &[SequenceData], method: &str, trajs: &[Trajectory]) -> Result<()> {
        let dir = self.traj_dir(method);
        std::fs::create_dir_all(&dir)?;
        for (s, t) in seqs.iter().zip(trajs) {
            write_sequence_trajectory(&dir, s, t)?;
        }
        Ok(())
    }
}

fn restrict(seqs: &[SequenceData], cameras: &[String]) -> Vec<SequenceData> {
    seqs.iter()
        .map(|s| {
            let mut s = s.clone();
            if !cameras.is_empty() {
                s.measurements.retain(|m| cameras.contains(&m.camera));
            }
            s
        })
        .collect()
}

fn ekf_all(seqs: &[SequenceData], cfg: &EkfConfig) -> Result<Vec<Trajectory>> {
    seqs.iter().map(|s| ekf_trajectory(s, cfg)).collect()
}

/// Single-camera trajectories; a sequence without the camera's measurements gets an empty one.
fn single_all(seqs: &[SequenceData], camera: &str) -> Result<Vec<Trajectory>> {
    seqs.iter()
        .map(|s| {
            Ok(single_trajectory(s, camera)?
                .unwrap_or_else(|| Trajectory::from_stamped(camera, Vec::new(), Vec::new())))
        })
        .collect()
}

struct Outcome {
    /// Every result row.
    rows: Vec<Row>,
}

/// Everything the pipeline needs.
struct Plan {
    data: PathBuf,
    out: PathBuf,
    base: AftConfig,
    config_name: String,
    tables: Vec<u8>,
    ideal: bool,
    degradation: bool,
    window_s: f64,
    device: DeviceArg,
    command: String,
}

fn fmt_row(r: &Row) -> String {
    format!(
        "{:.4} | {:.4} | {:.4} ± {:.4} | {:.3}",
        r.rmse, r.max, r.mean, r.std, r.rot_rmse_deg
    )
}

const TABLE_HEAD: &str = "RMSE (m) | Max (m) | Mean ± std (m) | rot RMSE (°)";

fn holds(ok: bool) -> &'static str {
    if ok { "**holds**" } else { "**does not hold**" }
}

fn run_plan(p: &Plan) -> Result<Outcome> {
    let started = Instant::now();
    std::fs::create_dir_all(&p.out).with_context(|| format!("creating {}", p.out.display()))?;
    let ds = Dataset::open(&p.data)?;
    let test = load_split(&ds, Split::Test, &[])?;
    let train = load_split(&ds, Split::Train, &[])?;
    let dataset_cameras: Vec<String> = test[0]
        .meta
        .cameras
        .iter()
        .map(|c| c.name.clone())
        .collect();
    let has_nuscenes_rig = SHORT
        .iter()
        .all(|(_, c)| dataset_cameras.iter().any(|d| d == c));
    let mut ctx = Ctx {
        out: p.out.clone(),
        dev: device(p.device)?,
        window_s: p.window_s,
        rows: Vec::new(),
        runs: Vec::new(),
        notes: Vec::new(),
    };
    let mut md = String::new();
    let n_split = |s: Split| ds.entries(Some(s)).count();
    let _ = writeln!(md, "# AFT-VO experiments on `{}`\n", p.data.display());
    let _ = writeln!(
        md,
        "Dataset: preset `{}`, seed {}, {} sequences (train {}, val {}, test {}); cameras {}.  ",
        ds.index.preset,
        ds.index.seed,
        ds.index.sequences.len(),
        n_split(Split::Train),
        n_split(Split::Val),
        n_split(Split::Test),
        dataset_cameras.join(", ")
    );
    let _ = writeln!(
        md,
        "AFT configuration `{}`: d_model {}, {}+{} layers, {} heads, d_ff {}; {} epochs × {} windows of {} s, batch {}, lr {}, seed {}.  ",
        p.config_name,
        p.base.model.d_model,
        p.base.model.encoder_layers,
        p.base.model.decoder_layers,
        p.base.model.n_heads,
        p.base.model.d_ff,
        p.base.train.epochs,
        p.base.train.windows_per_epoch,
        p.base.train.window_s,
        p.base.train.batch_size,
        p.base.train.lr,
        p.base.train.seed
    );
    let _ = writeln!(
        md,
        "Metric: RPE of evo (translation, delta 1 query = 0.1 s at the ground-truth stamps, no alignment), \
         pooled over every pair of the test split; rotation column: RPE rotation angle.  \nCommand: `{}`\n",
        p.command
    );

    // The EKF, tuned on the train split.
    eprintln!("· EKF: grid search of the process noise on the train split");
    let (ekf_cfg, points) = tune_ekf(&train, &Grid::default(), &p.out.join("ekf"))?;
    let _ = writeln!(
        md,
        "EKF: process noise grid-searched on the train split ({} filters, `ekf/tuning.csv`): q_linear {} m²/s³, \
         q_angular {} rad²/s³, stamp {}, gate {} (train RPE {:.4} m); `ekf/ekf.toml`.\n",
        points.len(),
        ekf_cfg.q_linear,
        ekf_cfg.q_angular,
        ekf_cfg.stamp.name(),
        ekf_cfg.gate,
        points[0].rmse
    );

    // The full model (Table I "All", Table II "full", Table III "AFT").
    let full_run = ctx.ensure_run("all", &p.data, &p.base)?;
    let aft_all = ctx.fuse(&full_run, &test, "aft")?;
    let e_aft = Errors::of(&test, &aft_all)?;
    let ekf = ekf_all(&test, &ekf_cfg)?;
    ctx.save(&test, "ekf", &ekf)?;
    let e_ekf = Errors::of(&test, &ekf)?;

    if p.tables.contains(&1) {
        if has_nuscenes_rig {
            let _ = writeln!(
                md,
                "## Table I — camera sets\n\nEach AFT row is a model trained and tested with those cameras; \
                 the EKF column fuses the same cameras, its process noise grid-searched for them (`ekf-<set>/`).\n"
            );
            let _ = writeln!(md, "| Cameras | AFT {TABLE_HEAD} | EKF RMSE (m) |");
            let _ = writeln!(md, "|---|---|---|---|---|---|");
            for set in TABLE1 {
                let cams = cameras_of(set);
                let seqs = restrict(&test, &cams);
                let owned;
                let e = if set == "All" {
                    &e_aft
                } else {
                    let mut cfg = p.base.clone();
                    cfg.train.cameras = cams.clone();
                    let name = set.replace('+', "-");
                    let run = ctx.ensure_run(&format!("cams-{name}"), &p.data, &cfg)?;
                    let t = ctx.fuse(&run, &seqs, &format!("aft-{name}"))?;
                    owned = Errors::of(&seqs, &t)?;
                    &owned
                };
                let r = e.row("I", set, "AFT", set, "all");
                let ek = if set == "All" {
                    e_ekf.row("I", set, "EKF", set, "all")
                } else {
                    // The EKF tuned for these cameras, like the AFT trained for them.
                    let sub_train = restrict(&train, &cams);
                    let dir = p.out.join(format!("ekf-{}", set.replace('+', "-")));
                    let (cfg_sub, _) = tune_ekf(&sub_train, &Grid::default(), &dir)?;
                    Errors::of(&seqs, &ekf_all(&seqs, &cfg_sub)?)?.row("I", set, "EKF", set, "all")
                };
                let _ = writeln!(md, "| {set} | {} | {:.4} |", fmt_row(&r), ek.rmse);
                ctx.rows.push(r);
                ctx.rows.push(ek);
            }
            let t1: Vec<&Row> = ctx
                .rows
                .iter()
                .filter(|r| r.table == "I" && r.method == "AFT")
                .collect();
            let by = |k: &str| {
                t1.iter()
                    .find(|r| r.row == k)
                    .map(|r| r.rmse)
                    .unwrap_or(f64::NAN)
            };
            let worst = t1
                .iter()
                .max_by(|a, b| a.rmse.total_cmp(&b.rmse))
                .map(|r| r.row.clone());
            let best = t1
                .iter()
                .min_by(|a, b| a.rmse.total_cmp(&b.rmse))
                .map(|r| r.row.clone());
            let _ = writeln!(
                md,
                "\nPaper: F alone is worst — {} (worst here: {}); All is best — {} (best here: {}); \
                 F+B beats F+FR+FL — {} ({:.4} vs {:.4} m).\n",
                holds(worst.as_deref() == Some("F")),
                worst.unwrap_or_default(),
                holds(best.as_deref() == Some("All")),
                best.unwrap_or_default(),
                holds(by("F+B") < by("F+FR+FL")),
                by("F+B"),
                by("F+FR+FL")
            );
        } else {
            ctx.notes.push(format!(
                "Table I needs the nuScenes rig's six cameras; this dataset has {}.",
                dataset_cameras.join(", ")
            ));
        }
    }

    if p.tables.contains(&2) {
        let _ = writeln!(
            md,
            "## Table II — modules\n\n−D-Equi: positional encoding by token order (cameras assumed equidistant); \
             −D-None: no time information; −SE: no source encoding.\n"
        );
        let _ = writeln!(md, "| Ablation | {TABLE_HEAD} |");
        let _ = writeln!(md, "|---|---|---|---|---|");
        let variants: [(&str, &str, Option<TimeEncoding>, bool); 4] = [
            ("AFT-VO (full)", "all", None, true),
            ("−D-Equi", "d-equi", Some(TimeEncoding::Equidistant), true),
            ("−D-None", "d-none", Some(TimeEncoding::None), true),
            ("−SE", "no-se", None, false),
        ];
        let mut t2 = Vec::new();
        for (label, name, te, se) in variants {
            let r = if name == "all" {
                e_aft.row("II", label, "AFT", "All", "all")
            } else {
                let mut cfg = p.base.clone();
                if let Some(te) = te {
                    cfg.model.time_encoding = te;
                }
                cfg.model.source_encoding = se;
                let run = ctx.ensure_run(name, &p.data, &cfg)?;
                let t = ctx.fuse(&run, &test, &format!("aft-{name}"))?;
                Errors::of(&test, &t)?.row("II", label, "AFT", "All", "all")
            };
            let _ = writeln!(md, "| {label} | {} |", fmt_row(&r));
            t2.push(r.rmse);
            ctx.rows.push(r);
        }
        let _ = writeln!(
            md,
            "\nPaper: the full model beats every ablation — {}; −D-None beats −D-Equi — {} ({:.4} vs {:.4} m); \
             −SE costs little (paper +3 %; here {:+.0} %).\n",
            holds(t2[0] < t2[1] && t2[0] < t2[2] && t2[0] < t2[3]),
            holds(t2[2] < t2[1]),
            t2[2],
            t2[1],
            100.0 * (t2[3] / t2[0] - 1.0)
        );
    }

    // Baselines of Table III.
    let single_cam = if dataset_cameras.iter().any(|c| c == "CAM_FRONT") {
        "CAM_FRONT".to_string()
    } else {
        dataset_cameras[0].clone()
    };
    let single = single_all(&test, &single_cam)?;
    ctx.save(&test, "single", &single)?;
    let e_single = Errors::of(&test, &single)?;
    let interp = test
        .iter()
        .map(interp_trajectory)
        .collect::<Result<Vec<_>>>()?;
    ctx.save(&test, "interp", &interp)?;
    let e_interp = Errors::of(&test, &interp)?;
    // The same model deciding every query at most 0.1 s after its time (windows every 0.1 s):
    // the default fusion decides a query up to one stride (half a window) after it, so it has
    // seen measurements from after the query, which the EKF never has.
    let aft_rt = ctx.fuse_strided(&full_run, &test, "aft-realtime", 0.1)?;
    let e_aft_rt = Errors::of(&test, &aft_rt)?;
    let conditions: Vec<Condition> = Condition::ALL
        .into_iter()
        .filter(|c| test.iter().any(|s| s.entry.condition == *c))
        .collect();
    if p.tables.contains(&3) {
        let _ = writeln!(
            md,
            "## Table III — conditions\n\nSingle camera: {single_cam}'s measurements dead-reckoned (the MDN-VO row); \
             EKF and interpolation fuse every camera; AFT is the full model. What each has seen when it outputs a pose: \
             the EKF only measurements up to the query (a causal filter); interpolation the camera frames on both sides \
             of it; AFT-VO, as `aftvo fuse` runs it (2 s windows every 1 s), up to 1 s after it (0.5 s on average); \
             the last row is the same model with windows every 0.1 s, so at most 0.1 s after it.\n"
        );
        let mut head = String::from("| Method |");
        let mut rule = String::from("|---|");
        for c in &conditions {
            let n = test.iter().filter(|s| s.entry.condition == *c).count();
            let _ = write!(head, " {} ({n} seq.) RMSE | Max | Mean ± std |", c.name());
            rule += "---|---|---|";
        }
        let _ = writeln!(md, "{head}\n{rule}");
        let methods: [(&str, &Errors); 5] = [
            ("Single camera", &e_single),
            ("EKF", &e_ekf),
            ("Interpolation", &e_interp),
            ("AFT-VO", &e_aft),
            ("AFT-VO, ≤ 0.1 s latency", &e_aft_rt),
        ];
        for (label, e) in methods {
            let mut line = format!("| {label} |");
            for c in &conditions {
                let r = e.row("III", label, label, "", c.name());
                let _ = write!(
                    line,
                    " {:.4} | {:.4} | {:.4} ± {:.4} |",
                    r.rmse, r.max, r.mean, r.std
                );
                ctx.rows.push(r);
            }
            let all = e.row("III", label, label, "", "all");
            ctx.rows.push(all);
            let _ = writeln!(md, "{line}");
        }
        let rm = |e: &Errors, c: Condition| e.rmse(c.name());
        let aft_best = conditions.iter().all(|&c| {
            rm(&e_aft, c) < rm(&e_ekf, c)
                && rm(&e_aft, c) < rm(&e_single, c)
                && rm(&e_aft, c) < rm(&e_interp, c)
        });
        let ekf_vs_single: Vec<String> = conditions
            .iter()
            .map(|&c| {
                format!(
                    "{} in {}",
                    if rm(&e_ekf, c) < rm(&e_single, c) {
                        "better"
                    } else {
                        "worse"
                    },
                    c.name()
                )
            })
            .collect();
        let _ = writeln!(
            md,
            "\nPaper: AFT-VO is best in every condition — {}; the EKF beats the single camera in daylight and rain \
             but not at night — here it is {}.\n",
            holds(aft_best),
            ekf_vs_single.join(", ")
        );
        let _ = writeln!(
            md,
            "Overall (all conditions):\n\n| Method | {TABLE_HEAD} |\n|---|---|---|---|---|"
        );
        for (label, e) in methods {
            let _ = writeln!(
                md,
                "| {label} | {} |",
                fmt_row(&e.row("III", label, label, "", "all"))
            );
        }
        let _ = writeln!(md);
        // One trajectory plot per condition (its first test sequence).
        let _ = writeln!(
            md,
            "### Trajectories (first test sequence of each condition)\n"
        );
        for c in &conditions {
            let Some(k) = test.iter().position(|s| s.entry.condition == *c) else {
                continue;
            };
            let s = &test[k];
            let axes = plane_axes(crate::PlaneArg::Auto, &s.gt);
            let anchored = |t: &Trajectory| -> Trajectory {
                let mut t = t.clone();
                if let Some(p0) = t
                    .stamps_s
                    .as_ref()
                    .and_then(|st| st.first())
                    .and_then(|&t0| s.gt.pose_at(t0))
                {
                    t.transform(&p0);
                }
                t
            };
            let reference = series_of("ground truth", &s.gt, axes);
            let estimates = [
                series_of(
                    &format!("single ({})", short_of(&single_cam)),
                    &anchored(&single[k]),
                    axes,
                ),
                series_of("EKF", &anchored(&ekf[k]), axes),
                series_of("AFT-VO", &anchored(&aft_all[k]), axes),
            ];
            let file = format!("traj_{}.png", c.name());
            let title = format!("{} — {}", s.entry.name, c.name());
            let names = ["x", "y", "z"];
            render(
                &p.out.join(&file),
                &Figure::TopView {
                    title: &title,
                    axes: (names[axes.0], names[axes.1]),
                    reference: &reference,
                    estimates: &estimates,
                },
            )?;
            let _ = writeln!(md, "![{title}]({file})\n");
        }
    }

    if p.degradation {
        let _ = writeln!(
            md,
            "## Beyond the paper — cameras lost at test time\n\nThe full model (trained with every camera) and the EKF, \
             tested with cameras removed from the test measurements; each row pools every removal of that size listed.\n"
        );
        let _ = writeln!(
            md,
            "| Cameras at test | removed (each in turn) | AFT RMSE (m) | AFT Max | EKF RMSE (m) | EKF Max |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|");
        let removals: Vec<(usize, Vec<Vec<String>>)> = if has_nuscenes_rig {
            vec![
                (6, vec![vec![]]),
                (5, SHORT.iter().map(|(_, c)| vec![c.to_string()]).collect()),
                (
                    4,
                    [
                        ("CAM_FRONT", "CAM_BACK"),
                        ("CAM_FRONT_LEFT", "CAM_BACK_RIGHT"),
                        ("CAM_FRONT_RIGHT", "CAM_BACK_LEFT"),
                    ]
                    .iter()
                    .map(|(a, b)| vec![a.to_string(), b.to_string()])
                    .collect(),
                ),
                (
                    2,
                    vec![
                        SHORT
                            .iter()
                            .map(|(_, c)| c.to_string())
                            .filter(|c| c != "CAM_FRONT" && c != "CAM_BACK")
                            .collect(),
                    ],
                ),
                (
                    1,
                    vec![
                        SHORT
                            .iter()
                            .map(|(_, c)| c.to_string())
                            .filter(|c| c != "CAM_FRONT")
                            .collect(),
                    ],
                ),
            ]
        } else {
            let all = dataset_cameras.len();
            let mut v = vec![(all, vec![vec![]])];
            if all > 1 {
                v.push((
                    all - 1,
                    dataset_cameras.iter().map(|c| vec![c.clone()]).collect(),
                ));
            }
            v
        };
        let fusion = Fusion::load(&full_run, &ctx.dev)?;
        let mut curve_aft = Vec::new();
        let mut curve_ekf = Vec::new();
        for (kept, sets) in &removals {
            let (mut aft_t, mut ekf_t, mut seqs_all) = (Vec::new(), Vec::new(), Vec::new());
            let label: Vec<String> = sets
                .iter()
                .map(|s| {
                    if s.is_empty() {
                        "none".into()
                    } else {
                        s.iter().map(|c| short_of(c)).collect::<Vec<_>>().join("+")
                    }
                })
                .collect();
            let b = bar(sets.len() * test.len(), &format!("{kept} cameras"));
            for removed in sets {
                let keep: Vec<String> = dataset_cameras
                    .iter()
                    .filter(|c| !removed.contains(c))
                    .cloned()
                    .collect();
                let seqs = restrict(&test, &keep);
                for (k, s) in seqs.iter().enumerate() {
                    aft_t.push(if removed.is_empty() {
                        aft_all[k].clone()
                    } else {
                        fuse_sequence(
                            &fusion,
                            &s.measurements,
                            Queries::Times(queries(s)),
                            p.window_s,
                        )
                    });
                    ekf_t.push(ekf_trajectory(s, &ekf_cfg)?);
                    seqs_all.push(s.clone());
                    b.inc(1);
                }
            }
            b.finish_and_clear();
            let ra = Errors::of(&seqs_all, &aft_t)?.row(
                "degradation",
                &format!("{kept} cameras"),
                "AFT",
                &label.join(", "),
                "all",
            );
            let re = Errors::of(&seqs_all, &ekf_t)?.row(
                "degradation",
                &format!("{kept} cameras"),
                "EKF",
                &label.join(", "),
                "all",
            );
            let _ = writeln!(
                md,
                "| {kept} | {} | {:.4} | {:.4} | {:.4} | {:.4} |",
                label.join(", "),
                ra.rmse,
                ra.max,
                re.rmse,
                re.max
            );
            curve_aft.push((*kept as f64, ra.rmse));
            curve_ekf.push((*kept as f64, re.rmse));
            ctx.rows.push(ra);
            ctx.rows.push(re);
        }
        render(
            &p.out.join("degradation.png"),
            &Figure::Curves {
                title: "RPE when cameras are lost at test time",
                x_desc: "cameras at test time",
                y_desc: "RPE translation RMSE (m)",
                curves: &[
                    Series {
                        label: "AFT-VO (trained with all)".into(),
                        points: curve_aft,
                    },
                    Series {
                        label: "EKF".into(),
                        points: curve_ekf,
                    },
                ],
            },
        )?;
        let _ = writeln!(md, "\n![degradation](degradation.png)\n");
    }

    if p.ideal {
        let ideal_dir = p.out.join("data-ideal");
        if !ideal_dir.join("dataset.json").exists() {
            let seconds = test[0]
                .gt
                .stamps_s
                .as_ref()
                .and_then(|s| Some(s.last()? - s.first()?))
                .map(|d| d.round().max(2.0))
                .unwrap_or(20.0);
            eprintln!(
                "· generating the ideal preset ({} × {seconds} s, seed {}) in {}",
                ds.index.sequences.len(),
                ds.index.seed,
                ideal_dir.display()
            );
            synthesise(
                aftvo_sim::synth::Preset::Ideal,
                ds.index.sequences.len(),
                seconds,
                ds.index.seed,
                &ideal_dir,
            )?;
        }
        let ids = Dataset::open(&ideal_dir)?;
        let itest = load_split(&ids, Split::Test, &[])?;
        let itrain = load_split(&ids, Split::Train, &[])?;
        eprintln!("· EKF grid search on the ideal preset");
        let (icfg, ipoints) = tune_ekf(&itrain, &Grid::default(), &p.out.join("ekf-ideal"))?;
        let irun = ctx.ensure_run("ideal-all", &ideal_dir, &p.base)?;
        let iaft = ctx.fuse(&irun, &itest, "ideal-aft")?;
        let iekf = ekf_all(&itest, &icfg)?;
        ctx.save(&itest, "ideal-ekf", &iekf)?;
        let iinterp = itest
            .iter()
            .map(interp_trajectory)
            .collect::<Result<Vec<_>>>()?;
        let isingle = single_all(&itest, &single_cam)?;
        let _ = writeln!(
            md,
            "## Beyond the paper — the `ideal` preset\n\nUnbiased, white, calibrated single-component measurements \
             (no failures), same rig and driving, {} sequences (`data-ideal/`). The EKF's model is nearly exact here; \
             its grid search chose q_linear {}, q_angular {}, gate {} (train RPE {:.4} m).\n",
            ids.index.sequences.len(),
            icfg.q_linear,
            icfg.q_angular,
            icfg.gate,
            ipoints[0].rmse
        );
        let _ = writeln!(md, "| Method | {TABLE_HEAD} |\n|---|---|---|---|---|");
        let mut ideal_rows = Vec::new();
        for (label, t) in [
            ("Single camera", &isingle),
            ("EKF", &iekf),
            ("Interpolation", &iinterp),
            ("AFT-VO", &iaft),
        ] {
            let r = Errors::of(&itest, t)?.row("ideal", label, label, "All", "all");
            let _ = writeln!(md, "| {label} | {} |", fmt_row(&r));
            ideal_rows.push(r.rmse);
            ctx.rows.push(r);
        }
        let _ = writeln!(
            md,
            "\nExpected: the EKF is close to optimal here, so the AFT should not beat it by much — AFT/EKF RMSE ratio {:.2} \
             (nuScenes preset: {:.2}).\n",
            ideal_rows[3] / ideal_rows[1],
            e_aft.rmse("all") / e_ekf.rmse("all")
        );
    }

    let _ = writeln!(
        md,
        "## Training runs\n\n| Run | Cameras | Time encoding | SE | Epochs | Seed | Training (s) | Windows/s | Best val loss | Parameters |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for r in &ctx.runs {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {:.0} | {:.1} | {:.5} | {} |",
            r.name,
            r.cameras,
            r.time_encoding,
            r.source_encoding,
            r.epochs,
            r.seed,
            r.train_seconds,
            r.windows_per_s,
            r.best_val,
            r.params
        );
    }
    for n in &ctx.notes {
        let _ = writeln!(md, "\nNote: {n}");
    }
    let _ = writeln!(
        md,
        "\nFiles: `results.csv` / `results.json` (every number above), `traj/<method>/<sequence>.tum` (every estimate; \
         `aftvo eval rpe --gt {}/<sequence>/gt.tum --est traj/aft/<sequence>.tum` reproduces a row), `runs/` (models), `ekf/`.\n\
         Wall time of this report: {:.0} s.",
        p.data.display(),
        started.elapsed().as_secs_f64()
    );

    // Files.
    let mut csv = String::from(
        "table,row,method,cameras,condition,sequences,n,rmse_m,max_m,mean_m,std_m,rot_rmse_deg\n",
    );
    for r in &ctx.rows {
        let _ = writeln!(
            csv,
            "{},\"{}\",{},\"{}\",{},{},{},{:.6},{:.6},{:.6},{:.6},{:.6}",
            r.table,
            r.row,
            r.method,
            r.cameras,
            r.condition,
            r.sequences,
            r.n,
            r.rmse,
            r.max,
            r.mean,
            r.std,
            r.rot_rmse_deg
        );
    }
    aftvo_core::formats::write_atomic(&p.out.join("results.csv"), csv.as_bytes())?;
    let json = serde_json::json!({
        "data": p.data.display().to_string(),
        "preset": ds.index.preset,
        "data_seed": ds.index.seed,
        "config": p.config_name,
        "aft": p.base,
        "ekf": ekf_cfg,
        "runs": ctx.runs,
        "rows": ctx.rows,
        "command": p.command,
        "seconds": started.elapsed().as_secs_f64(),
    });
    aftvo_core::formats::write_atomic(
        &p.out.join("results.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    aftvo_core::formats::write_atomic(&p.out.join("REPORT.md"), md.as_bytes())?;
    Ok(Outcome { rows: ctx.rows })
}

/// Generates a dataset with the CLI's defaults (as `aftvo synth`), with a progress bar.
fn synthesise(
    preset: aftvo_sim::synth::Preset,
    sequences: usize,
    seconds: f64,
    seed: u64,
    out: &Path,
) -> Result<()> {
    let opts = aftvo_sim::synth::SynthOptions::new(preset, sequences, seconds, seed);
    let b = bar(sequences, "generating");
    aftvo_sim::synth::generate(&opts, out, &|| b.inc(1))?;
    b.finish_and_clear();
    Ok(())
}

fn command_line() -> String {
    let args: Vec<String> = std::env::args().collect();
    let mut a = args;
    if let Some(first) = a.first_mut() {
        *first = "aftvo".into();
    }
    a.join(" ")
}

/// `aftvo experiment paper`.
pub fn paper(a: &PaperArgs) -> Result<()> {
    let mut base = named_config(&a.config)?;
    if let Some(e) = a.epochs {
        base.train.epochs = e;
    }
    if let Some(s) = a.seed {
        base.train.seed = s;
    }
    if a.tables.iter().any(|t| !(1..=3).contains(t)) {
        bail!("--tables takes 1, 2 and/or 3");
    }
    let plan = Plan {
        data: a.data.clone(),
        out: a.out.clone(),
        base,
        config_name: a.config.clone(),
        tables: a.tables.clone(),
        ideal: !a.no_ideal,
        degradation: !a.no_degradation,
        window_s: a.window_seconds,
        device: a.device,
        command: command_line(),
    };
    let o = run_plan(&plan)?;
    eprintln!(
        "\nwrote {} ({} result rows; results.csv, results.json, plots) — open it for the tables",
        a.out.join("REPORT.md").display(),
        o.rows.len()
    );
    Ok(())
}

/// `aftvo demo`: generate, train, fuse, compare, report.
pub fn demo(a: &DemoArgs) -> Result<()> {
    let started = Instant::now();
    let data = a.out.join("data");
    if !data.join("dataset.json").exists() {
        eprintln!(
            "· generating {} nuScenes-preset sequences × {} s (seed {}) in {}",
            a.sequences,
            a.seconds,
            a.seed,
            data.display()
        );
        synthesise(
            aftvo_sim::synth::Preset::Nuscenes,
            a.sequences,
            a.seconds,
            a.seed,
            &data,
        )?;
    }
    let mut base = named_config(&a.config)?;
    base.train.epochs = a.epochs;
    base.train.windows_per_epoch = a.windows_per_epoch;
    base.train.seed = a.seed;
    let plan = Plan {
        data: data.clone(),
        out: a.out.clone(),
        base,
        config_name: a.config.clone(),
        tables: vec![3],
        ideal: false,
        degradation: false,
        window_s: 2.0,
        device: DeviceArg::Cpu,
        command: command_line(),
    };
    let o = run_plan(&plan)?;
    let get = |m: &str| {
        o.rows
            .iter()
            .find(|r| r.table == "III" && r.method == m && r.condition == "all")
            .map(|r| r.rmse)
            .unwrap_or(f64::NAN)
    };
    eprintln!(
        "\ndone in {:.0} s. Test split, RPE translation RMSE per 0.1 s: AFT-VO {:.4} m, EKF {:.4} m, \
         interpolation {:.4} m, single camera (CAM_FRONT) {:.4} m.",
        started.elapsed().as_secs_f64(),
        get("AFT-VO"),
        get("EKF"),
        get("Interpolation"),
        get("Single camera")
    );
    let (aft, ekf, single) = (get("AFT-VO"), get("EKF"), get("Single camera"));
    eprintln!(
        "what it shows: against CAM_FRONT alone, the AFT's error is {:.2}× and the EKF's {:.2}×; \
         the AFT's is {:.2}× the tuned EKF's (below 1× is better; REPORT.md has it per condition, \
         and the AFT here had a short CPU training).",
        aft / single,
        ekf / single,
        aft / ekf
    );
    eprintln!(
        "report: {}  ·  plots: {}/traj_<condition>.png  ·  numbers: results.csv, results.json  ·  trajectories: {}/traj/",
        a.out.join("REPORT.md").display(),
        a.out.display(),
        a.out.display()
    );
    eprintln!(
        "next: `aftvo experiment paper --data {} --out report` runs all three tables (about 10 trainings).",
        data.display()
    );
    Ok(())
}
