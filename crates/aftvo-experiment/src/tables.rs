//! The paper's tables and the studies beyond it, one function each: every one trains (or
//! reuses) what it needs, runs the methods on the test split, writes their trajectories and
//! plots, and returns typed rows. [`crate::report`] turns them into markdown.

use crate::error::{Context, Result};
use crate::methods::{Estimator, Method, default_single_camera, tune_ekf};
use crate::plot::{AXIS_NAMES, Figure, Plane, Series, plane_axes, render, series_of};
use crate::results::{Row, RpeErrors, Table};
use crate::runs::{TrainedRun, ensure_run};
use aftvo_core::Trajectory;
use aftvo_core::dataset::{Condition, Dataset, SequenceData, Split};
use aftvo_core::eval::whole_trajectory;
use aftvo_filter::ekf::EkfConfig;
use aftvo_filter::tune::{Grid, GridPoint};
use aftvo_nn::Device;
use aftvo_nn::config::{AftConfig, TimeEncoding};
use aftvo_nn::fuse::{Fusion, PoseOutput};
use aftvo_nn::run::RunDir;
use std::path::{Path, PathBuf};

/// The paper's camera names → nuScenes channels.
pub const SHORT: [(&str, &str); 6] = [
    ("F", "CAM_FRONT"),
    ("FR", "CAM_FRONT_RIGHT"),
    ("FL", "CAM_FRONT_LEFT"),
    ("B", "CAM_BACK"),
    ("BR", "CAM_BACK_RIGHT"),
    ("BL", "CAM_BACK_LEFT"),
];

/// Table I's camera sets, in the paper's order.
pub const TABLE1: [&str; 6] = ["F", "F+FR+FL", "F+BR+BL", "F+B", "F+FR+FL+B", "All"];

/// The channels of a set such as `F+FR+FL` (empty for `All`: every camera).
pub fn cameras_of(set: &str) -> Vec<String> {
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

/// The paper's short name of a channel (the channel itself when it has none).
pub fn short_of(camera: &str) -> String {
    SHORT
        .iter()
        .find(|(_, c)| *c == camera)
        .map(|(k, _)| k.to_string())
        .unwrap_or_else(|| camera.to_string())
}

/// Copies of the sequences keeping only the measurements of `cameras` (all when empty); see
/// [`SequenceData::restrict_to`].
pub fn restrict(seqs: &[SequenceData], cameras: &[String]) -> Result<Vec<SequenceData>> {
    seqs.iter()
        .map(|s| {
            let mut s = s.clone();
            s.restrict_to(cameras)?;
            Ok(s)
        })
        .collect()
}

/// Where an experiment writes and how it runs models.
pub struct Experiment {
    /// The report folder.
    pub out: PathBuf,
    /// The dataset.
    pub data: PathBuf,
    /// The AFT configuration every variant starts from.
    pub base: AftConfig,
    /// Where models run.
    pub dev: Device,
    /// Length of the AFT's sliding windows at test time, s.
    pub window_s: f64,
    /// Every run trained or reused so far.
    pub runs: Vec<TrainedRun>,
    /// Training seeds of every AFT variant of the tables (the first is `base`'s; one seed for
    /// one run per variant).
    pub seeds: Vec<u64>,
}

/// A variant's run (or trajectory folder) for the `i`-th training seed: the plain name for the
/// first, `<name>-seed<s>` for the others.
pub fn seed_name(name: &str, i: usize, seed: u64) -> String {
    if i == 0 {
        name.to_string()
    } else {
        format!("{name}-seed{seed}")
    }
}

/// The row of a method trained with several seeds, from each seed's errors.
pub fn seed_row(
    errors: &[RpeErrors],
    table: Table,
    row: &str,
    method: Method,
    cameras: &str,
    condition: Option<Condition>,
) -> Row {
    let rows: Vec<Row> = errors
        .iter()
        .map(|e| e.row(table, row, method, cameras, condition))
        .collect();
    Row::over_seeds(&rows)
        .unwrap_or_else(|| RpeErrors::default().row(table, row, method, cameras, condition))
}

impl Experiment {
    /// `out/traj/<method>`.
    pub fn traj_dir(&self, method: &str) -> PathBuf {
        self.out.join("traj").join(method)
    }

    /// Trains (or reuses, or resumes) the variant `name` of the configuration `cfg` on `data`.
    pub fn run(&mut self, name: &str, data: &Path, cfg: &AftConfig) -> Result<RunDir> {
        let (run, summary) = ensure_run(&self.out.join("runs"), name, data, cfg, &self.dev)?;
        self.runs.push(summary);
        Ok(run)
    }

    /// [`Experiment::run`] once per training seed (runs named by [`seed_name`]).
    pub fn run_seeds(&mut self, name: &str, data: &Path, cfg: &AftConfig) -> Result<Vec<RunDir>> {
        let seeds = self.seeds.clone();
        let mut runs = Vec::with_capacity(seeds.len());
        for (i, &seed) in seeds.iter().enumerate() {
            let mut cfg = cfg.clone();
            cfg.train.seed = seed;
            runs.push(self.run(&seed_name(name, i, seed), data, &cfg)?);
        }
        Ok(runs)
    }

    /// Runs `fuse(run, trajectory folder name)` for every seed's run and scores each on `seqs`:
    /// the first seed's trajectories (for plots) and every seed's errors.
    pub fn per_seed(
        &self,
        runs: &[RunDir],
        seqs: &[SequenceData],
        method: &str,
        fuse: impl Fn(&RunDir, &str) -> Result<Vec<Trajectory>>,
    ) -> Result<(Vec<Trajectory>, Vec<RpeErrors>)> {
        let (mut first, mut errors) = (Vec::new(), Vec::new());
        for (i, (run, &seed)) in runs.iter().zip(&self.seeds).enumerate() {
            let t = fuse(run, &seed_name(method, i, seed))?;
            errors.push(RpeErrors::of(seqs, &t)?);
            if i == 0 {
                first = t;
            }
        }
        Ok((first, errors))
    }

    /// Fuses every sequence with a run, windows ending every `stride_s`, and writes the
    /// trajectories to `traj/<method>`.
    pub fn fuse(
        &self,
        run: &RunDir,
        seqs: &[SequenceData],
        method: &str,
        stride_s: f64,
    ) -> Result<Vec<Trajectory>> {
        let fusion = Fusion::load(run, &self.dev)?;
        Estimator::Aft {
            fusion: &fusion,
            window_s: self.window_s,
            stride_s,
        }
        .run_all(
            seqs,
            Some(&self.traj_dir(method)),
            &format!("fusing ({method})"),
        )
    }

    /// Fuses with a window ending `lag_s` after every query, each sequence in one inference
    /// read through every output of `outputs` (`None`: the run's choice;
    /// [`aftvo_nn::fuse::StreamFuser::with_shadows`]), and writes output k's trajectories to
    /// `traj/<outputs[k].0>`. Returns them per output.
    pub fn fuse_lagged_outputs(
        &self,
        run: &RunDir,
        seqs: &[SequenceData],
        lag_s: f64,
        outputs: &[(String, Option<PoseOutput>)],
    ) -> Result<Vec<Vec<Trajectory>>> {
        use aftvo_nn::fuse::{Queries, StreamFuser, fuse_recorded_all};
        let fusion = Fusion::load(run, &self.dev)?;
        let resolved: Vec<PoseOutput> = outputs
            .iter()
            .map(|(_, o)| o.unwrap_or(fusion.poses))
            .collect();
        let dirs: Vec<PathBuf> = outputs.iter().map(|(m, _)| self.traj_dir(m)).collect();
        for dir in &dirs {
            std::fs::create_dir_all(dir).map_err(|e| aftvo_core::Error::io(dir, e))?;
        }
        let names: Vec<&str> = outputs.iter().map(|(m, _)| m.as_str()).collect();
        let b = crate::progress::bar(seqs.len(), &format!("fusing ({})", names.join(", ")));
        let mut out: Vec<Vec<Trajectory>> = vec![Vec::with_capacity(seqs.len()); outputs.len()];
        for s in seqs {
            let trajs = StreamFuser::new(&fusion, self.window_s, Queries::Times(s.queries_us()))
                .map(|f| {
                    f.with_lag(lag_s)
                        .with_extrapolate(crate::methods::extrapolate_s(self.window_s))
                        .with_output(resolved[0])
                        .with_shadows(&resolved[1..])
                })
                .and_then(|f| fuse_recorded_all(f, &s.measurements))
                .within(|| format!("AFT on {}", s.entry.name))?;
            for ((t, dir), o) in trajs.into_iter().zip(&dirs).zip(&mut out) {
                s.write_estimate(dir, &t)?;
                o.push(t);
            }
            b.inc(1);
        }
        b.finish_and_clear();
        Ok(out)
    }

    /// [`Experiment::fuse`] with the default stride, half a window.
    pub fn fuse_default(
        &self,
        run: &RunDir,
        seqs: &[SequenceData],
        method: &str,
    ) -> Result<Vec<Trajectory>> {
        self.fuse(run, seqs, method, self.window_s / 2.0)
    }

    /// Runs a baseline on every sequence and writes the trajectories to `traj/<method>`.
    pub fn baseline(
        &self,
        e: Estimator<'_>,
        seqs: &[SequenceData],
        method: &str,
    ) -> Result<Vec<Trajectory>> {
        e.run_all(seqs, Some(&self.traj_dir(method)), method)
    }
}

/// What every table shares: the splits, the tuned EKF and the full model's results.
pub struct Shared {
    /// The test split.
    pub test: Vec<SequenceData>,
    /// The train split.
    pub train: Vec<SequenceData>,
    /// The dataset's cameras.
    pub cameras: Vec<String>,
    /// Whether they are the nuScenes rig's six (Table I needs them).
    pub nuscenes_rig: bool,
    /// The EKF chosen on the train split.
    pub ekf: EkfConfig,
    /// Its grid search, best first.
    pub ekf_points: Vec<GridPoint>,
    /// The full model (every camera, every module) of every training seed.
    pub full_runs: Vec<RunDir>,
    /// Its test trajectories (first seed).
    pub aft: Vec<Trajectory>,
    /// The EKF's test trajectories.
    pub ekf_trajs: Vec<Trajectory>,
    /// The full model's errors, per training seed.
    pub e_aft: Vec<RpeErrors>,
    /// The EKF's errors.
    pub e_ekf: RpeErrors,
}

impl Shared {
    /// The full model of the first training seed (the camera-loss study's).
    pub fn full_run(&self) -> &RunDir {
        &self.full_runs[0]
    }
}

/// Loads the splits, tunes the EKF on train, trains the full model and runs both on test.
pub fn prepare(x: &mut Experiment, ds: &Dataset) -> Result<Shared> {
    let test = ds.load_split(Split::Test, &[])?;
    let train = ds.load_split(Split::Train, &[])?;
    let cameras = test[0].meta.camera_names();
    let nuscenes_rig = SHORT.iter().all(|(_, c)| cameras.iter().any(|d| d == c));
    eprintln!("· EKF: grid search of the process noise on the train split");
    let (ekf, ekf_points) = tune_ekf(&train, &Grid::default(), &x.out.join("ekf"))?;
    let data = x.data.clone();
    let base = x.base.clone();
    let full_runs = x.run_seeds("all", &data, &base)?;
    let (aft, e_aft) = x.per_seed(&full_runs, &test, "aft", |r, m| x.fuse_default(r, &test, m))?;
    let ekf_trajs = x.baseline(Estimator::Ekf(&ekf), &test, "ekf")?;
    let e_ekf = RpeErrors::of(&test, &ekf_trajs)?;
    Ok(Shared {
        test,
        train,
        cameras,
        nuscenes_rig,
        ekf,
        ekf_points,
        full_runs,
        aft,
        ekf_trajs,
        e_aft,
        e_ekf,
    })
}

/// Table I: each camera set trained and tested alone (AFT), and the EKF tuned for it. Two rows
/// per set, AFT then EKF. Needs the nuScenes rig.
pub fn table1(x: &mut Experiment, sh: &Shared) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    for set in TABLE1 {
        if set == "All" {
            rows.push(seed_row(&sh.e_aft, Table::I, set, Method::Aft, set, None));
            rows.push(sh.e_ekf.row(Table::I, set, Method::Ekf, set, None));
            continue;
        }
        let cams = cameras_of(set);
        let seqs = restrict(&sh.test, &cams)?;
        let name = set.replace('+', "-");
        let mut cfg = x.base.clone();
        cfg.train.cameras = cams.clone();
        let data = x.data.clone();
        let runs = x.run_seeds(&format!("cams-{name}"), &data, &cfg)?;
        let (_, e) = x.per_seed(&runs, &seqs, &format!("aft-{name}"), |r, m| {
            x.fuse_default(r, &seqs, m)
        })?;
        rows.push(seed_row(&e, Table::I, set, Method::Aft, set, None));
        // The EKF tuned for these cameras, like the AFT trained for them.
        let dir = x.out.join(format!("ekf-{name}"));
        let (cfg_sub, _) = tune_ekf(&restrict(&sh.train, &cams)?, &Grid::default(), &dir)?;
        let e = Estimator::Ekf(&cfg_sub).run_all(&seqs, None, "EKF")?;
        rows.push(RpeErrors::of(&seqs, &e)?.row(Table::I, set, Method::Ekf, set, None));
    }
    Ok(rows)
}

/// Table II's variants: label, run name, time encoding (None: the base's), Source Encoding.
pub const TABLE2: [(&str, &str, Option<TimeEncoding>, bool); 4] = [
    ("AFT-VO (full)", "all", None, true),
    ("−D-Equi", "d-equi", Some(TimeEncoding::Equidistant), true),
    ("−D-None", "d-none", Some(TimeEncoding::None), true),
    ("−SE", "no-se", None, false),
];

/// Table II: the module ablations, one row each (the full model first).
pub fn table2(x: &mut Experiment, sh: &Shared) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    for (label, name, te, se) in TABLE2 {
        if name == "all" {
            rows.push(seed_row(
                &sh.e_aft,
                Table::II,
                label,
                Method::Aft,
                "All",
                None,
            ));
            continue;
        }
        let mut cfg = x.base.clone();
        if let Some(te) = te {
            cfg.model.time_encoding = te;
        }
        cfg.model.source_encoding = se;
        let data = x.data.clone();
        let runs = x.run_seeds(name, &data, &cfg)?;
        let (_, e) = x.per_seed(&runs, &sh.test, &format!("aft-{name}"), |r, m| {
            x.fuse_default(r, &sh.test, m)
        })?;
        rows.push(seed_row(&e, Table::II, label, Method::Aft, "All", None));
    }
    Ok(rows)
}

/// Table III's results.
pub struct Table3 {
    /// Per method (single, EKF, interpolation, AFT, low-latency AFT): a row per condition, then
    /// one over all.
    pub rows: Vec<Row>,
    /// The single camera.
    pub single_camera: String,
    /// The conditions of the test split with their sequence counts.
    pub conditions: Vec<(Condition, usize)>,
    /// The trajectory plots: (title, file name in the report folder).
    pub plots: Vec<(String, String)>,
    /// How the full model's causal fusion reads its windows, and why (`run.json: causal_poses`).
    pub causal_poses: String,
}

/// Table III's methods, in order: the causal ones (look-ahead 0), then those that look ahead.
pub const TABLE3: [Method; 9] = [
    Method::SingleCamera,
    Method::Ekf,
    Method::SmootherCausal,
    Method::AftCausalSteps,
    Method::AftCausal,
    Method::Interpolation,
    Method::Smoother,
    Method::AftLag,
    Method::Aft,
];

/// Table III: every method per condition, and a trajectory plot per condition.
pub fn table3(x: &mut Experiment, sh: &Shared) -> Result<Table3> {
    let single_camera = default_single_camera(&sh.cameras);
    let single = x.baseline(
        Estimator::Single {
            camera: &single_camera,
        },
        &sh.test,
        "single",
    )?;
    let interp = x.baseline(Estimator::Interpolation, &sh.test, "interp")?;
    // Equal look-ahead: the default fusion decides a query up to one stride (1 s) after it, so
    // it is set beside the smoother with a 1 s lag; the same model deciding every query at its
    // time (windows ending at the queries) beside the EKF and the causal smoother.
    let smoother0 = x.baseline(
        Estimator::Smoother(&sh.ekf, 0.0),
        &sh.test,
        "smoother-causal",
    )?;
    let smoother = x.baseline(
        Estimator::Smoother(&sh.ekf, Method::Aft.look_ahead_s()),
        &sh.test,
        "smoother",
    )?;
    // The AFT's rows average its training seeds; the other methods train nothing.
    // Causal: one inference per seed read as the steps and as the run's choice.
    let (mut aft_steps, mut aft_causal) = (Vec::new(), Vec::new());
    for (i, (run, &seed)) in sh.full_runs.iter().zip(&x.seeds).enumerate() {
        let outputs = [
            (
                seed_name("aft-causal-steps", i, seed),
                Some(PoseOutput::Steps),
            ),
            (seed_name("aft-causal", i, seed), None),
        ];
        let t = x.fuse_lagged_outputs(run, &sh.test, 0.0, &outputs)?;
        aft_steps.push(RpeErrors::of(&sh.test, &t[0])?);
        aft_causal.push(RpeErrors::of(&sh.test, &t[1])?);
    }
    let (_, aft_lag) = x.per_seed(&sh.full_runs, &sh.test, "aft-lag", |r, m| {
        let lag_s = Method::AftLag.look_ahead_s();
        x.fuse_lagged_outputs(r, &sh.test, lag_s, &[(m.to_string(), None)])
            .map(|mut t| t.remove(0))
    })?;
    let one = |t: &[Trajectory]| RpeErrors::of(&sh.test, t).map(|e| vec![e]);
    let errors = [
        one(&single)?,
        vec![sh.e_ekf.clone()],
        one(&smoother0)?,
        aft_steps,
        aft_causal,
        one(&interp)?,
        one(&smoother)?,
        aft_lag,
        sh.e_aft.clone(),
    ];
    let conditions: Vec<(Condition, usize)> = Condition::ALL
        .into_iter()
        .map(|c| (c, sh.test.iter().filter(|s| s.entry.condition == c).count()))
        .filter(|(_, n)| *n > 0)
        .collect();
    let mut rows = Vec::new();
    for (method, e) in TABLE3.iter().zip(&errors) {
        for (c, _) in &conditions {
            rows.push(seed_row(
                e,
                Table::III,
                method.name(),
                *method,
                "",
                Some(*c),
            ));
        }
        rows.push(seed_row(e, Table::III, method.name(), *method, "", None));
    }
    let plots = trajectory_plots(x, sh, &single_camera, &single)?;
    let mut choices = Vec::new();
    for (i, (run, seed)) in sh.full_runs.iter().zip(&x.seeds).enumerate() {
        let choice = match run.state()?.and_then(|s| s.causal_poses) {
            Some(c) => c.describe(),
            None => "causal poses: steps (the run made no choice)".into(),
        };
        choices.push(if sh.full_runs.len() > 1 {
            format!("{} (seed {seed}): {choice}", seed_name("all", i, *seed))
        } else {
            choice
        });
    }
    let causal_poses = choices.join("; ");
    Ok(Table3 {
        rows,
        single_camera,
        conditions,
        plots,
        causal_poses,
    })
}

/// One top view per condition (its first test sequence): ground truth, single camera, EKF and
/// AFT, each estimate placed at the ground truth's pose at its first stamp.
fn trajectory_plots(
    x: &Experiment,
    sh: &Shared,
    single_camera: &str,
    single: &[Trajectory],
) -> Result<Vec<(String, String)>> {
    let mut plots = Vec::new();
    for c in Condition::ALL {
        let Some(k) = sh.test.iter().position(|s| s.entry.condition == c) else {
            continue;
        };
        let s = &sh.test[k];
        let axes = plane_axes(Plane::Auto, &s.gt);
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
        // Each legend entry carries the trajectory's whole-sequence figures.
        let label = |name: &str, t: &Trajectory| match whole_trajectory(&s.gt, t) {
            Ok(w) => format!(
                "{name}: APE {:.2} m, heading {:.1}°, path {:+.1} %",
                w.ape_m,
                w.heading_deg,
                100.0 * (w.path_ratio - 1.0)
            ),
            Err(_) => name.to_string(),
        };
        let single_name = format!("single ({})", short_of(single_camera));
        let estimates = [
            series_of(
                &label(&single_name, &single[k]),
                &anchored(&single[k]),
                axes,
            ),
            series_of(
                &label("EKF", &sh.ekf_trajs[k]),
                &anchored(&sh.ekf_trajs[k]),
                axes,
            ),
            series_of(&label("AFT-VO", &sh.aft[k]), &anchored(&sh.aft[k]), axes),
        ];
        let file = format!("traj_{}.png", c.name());
        let title = format!("{} — {}", s.entry.name, c.name());
        render(
            &x.out.join(&file),
            &Figure::TopView {
                title: &title,
                axes: (AXIS_NAMES[axes.0], AXIS_NAMES[axes.1]),
                reference: &reference,
                estimates: &estimates,
            },
        )?;
        plots.push((title, file));
    }
    Ok(plots)
}

/// The removals of the camera-loss study: (cameras kept, the sets of cameras removed in turn).
pub fn removals(sh: &Shared) -> Vec<(usize, Vec<Vec<String>>)> {
    let all_but = |keep: &[&str]| -> Vec<String> {
        SHORT
            .iter()
            .map(|(_, c)| c.to_string())
            .filter(|c| !keep.contains(&c.as_str()))
            .collect()
    };
    if sh.nuscenes_rig {
        let pairs = [
            ("CAM_FRONT", "CAM_BACK"),
            ("CAM_FRONT_LEFT", "CAM_BACK_RIGHT"),
            ("CAM_FRONT_RIGHT", "CAM_BACK_LEFT"),
        ];
        vec![
            (6, vec![vec![]]),
            (5, SHORT.iter().map(|(_, c)| vec![c.to_string()]).collect()),
            (
                4,
                pairs
                    .iter()
                    .map(|(a, b)| vec![a.to_string(), b.to_string()])
                    .collect(),
            ),
            (2, vec![all_but(&["CAM_FRONT", "CAM_BACK"])]),
            (1, vec![all_but(&["CAM_FRONT"])]),
        ]
    } else {
        let all = sh.cameras.len();
        let mut v = vec![(all, vec![vec![]])];
        if all > 1 {
            v.push((
                all - 1,
                sh.cameras.iter().map(|c| vec![c.clone()]).collect(),
            ));
        }
        v
    }
}

/// The camera-loss study's results.
pub struct Degradation {
    /// Per number of cameras kept: the AFT's row, then the EKF's.
    pub rows: Vec<Row>,
    /// The plot's file name in the report folder.
    pub plot: String,
}

/// The full model (trained with every camera) and the EKF with cameras removed at test time.
pub fn degradation(x: &Experiment, sh: &Shared) -> Result<Degradation> {
    let fusion = Fusion::load(sh.full_run(), &x.dev)?;
    let aft = Estimator::Aft {
        fusion: &fusion,
        window_s: x.window_s,
        stride_s: x.window_s / 2.0,
    };
    let ekf = Estimator::Ekf(&sh.ekf);
    let (mut rows, mut curve_aft, mut curve_ekf) = (Vec::new(), Vec::new(), Vec::new());
    for (kept, sets) in removals(sh) {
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
        for removed in &sets {
            let keep: Vec<String> = sh
                .cameras
                .iter()
                .filter(|c| !removed.contains(c))
                .cloned()
                .collect();
            let seqs = restrict(&sh.test, &keep)?;
            if removed.is_empty() {
                // Every camera: the full model's and the EKF's test trajectories as they are.
                aft_t.extend(sh.aft.iter().cloned());
                ekf_t.extend(sh.ekf_trajs.iter().cloned());
            } else {
                aft_t.extend(aft.run_all(&seqs, None, &format!("{kept} cameras, AFT"))?);
                ekf_t.extend(ekf.run_all(&seqs, None, &format!("{kept} cameras, EKF"))?);
            }
            seqs_all.extend(seqs);
        }
        let (name, cams) = (format!("{kept} cameras"), label.join(", "));
        let ra = RpeErrors::of(&seqs_all, &aft_t)?.row(
            Table::Degradation,
            &name,
            Method::Aft,
            &cams,
            None,
        );
        let re = RpeErrors::of(&seqs_all, &ekf_t)?.row(
            Table::Degradation,
            &name,
            Method::Ekf,
            &cams,
            None,
        );
        curve_aft.push((kept as f64, ra.rmse));
        curve_ekf.push((kept as f64, re.rmse));
        rows.push(ra);
        rows.push(re);
    }
    let plot = "degradation.png".to_string();
    render(
        &x.out.join(&plot),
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
    Ok(Degradation { rows, plot })
}

/// The `ideal`-preset comparison's results.
pub struct Ideal {
    /// Single camera, EKF, interpolation, AFT.
    pub rows: Vec<Row>,
    /// The EKF chosen on the ideal train split.
    pub ekf: EkfConfig,
    /// Its train RPE, m.
    pub ekf_train_rmse: f64,
    /// Sequences of the ideal dataset.
    pub sequences: usize,
}

/// Generates the `ideal` preset like the dataset (same count, length and seed) in
/// `out/data-ideal` if it is not there, and compares every method on it.
pub fn ideal(x: &mut Experiment, sh: &Shared, ds: &Dataset) -> Result<Ideal> {
    let ideal_dir = x.out.join("data-ideal");
    if !ideal_dir.join("dataset.json").exists() {
        let seconds = sh.test[0]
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
        crate::paper::synthesise(
            aftvo_sim::synth::Preset::Ideal,
            ds.index.sequences.len(),
            seconds,
            ds.index.seed,
            &ideal_dir,
        )?;
    }
    let ids = Dataset::open(&ideal_dir)?;
    let itest = ids.load_split(Split::Test, &[])?;
    let itrain = ids.load_split(Split::Train, &[])?;
    eprintln!("· EKF grid search on the ideal preset");
    let (icfg, ipoints) = tune_ekf(&itrain, &Grid::default(), &x.out.join("ekf-ideal"))?;
    let base = x.base.clone();
    let irun = x.run("ideal-all", &ideal_dir, &base)?;
    let aft = x.fuse_default(&irun, &itest, "ideal-aft")?;
    let ekf = x.baseline(Estimator::Ekf(&icfg), &itest, "ideal-ekf")?;
    let interp = Estimator::Interpolation.run_all(&itest, None, "interpolation")?;
    let camera = default_single_camera(&sh.cameras);
    let single = Estimator::Single { camera: &camera }.run_all(&itest, None, "single camera")?;
    let mut rows = Vec::new();
    for (method, t) in [
        (Method::SingleCamera, &single),
        (Method::Ekf, &ekf),
        (Method::Interpolation, &interp),
        (Method::Aft, &aft),
    ] {
        rows.push(RpeErrors::of(&itest, t)?.row(Table::Ideal, method.name(), method, "All", None));
    }
    Ok(Ideal {
        rows,
        ekf: icfg,
        ekf_train_rmse: ipoints[0].rmse,
        sequences: ids.index.sequences.len(),
    })
}
