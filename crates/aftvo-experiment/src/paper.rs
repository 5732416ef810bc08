//! `aftvo experiment paper` (the paper's Tables I–III on a dataset, plus camera loss and the
//! `ideal` preset) and `aftvo demo` (the same pipeline, small, on a generated set).
//!
//! Every step leaves its results on disk under the report folder — trained runs in `runs/`, the
//! EKF's grid search in `ekf/`, every estimated trajectory in `traj/<method>/<sequence>.tum` —
//! and a rerun reuses finished training runs and resumes unfinished ones, so a crash loses at
//! most one epoch.

use crate::error::{ExperimentError, Result};
use crate::methods::Method;
use crate::progress::bar;
use crate::results::{Row, Table, find, to_csv};
use crate::tables::{self, Experiment};
use crate::{report, runs::named_config};
use aftvo_core::dataset::Dataset;
use aftvo_core::formats::write_atomic;
use aftvo_nn::DeviceKind;
use aftvo_nn::config::AftConfig;
use aftvo_sim::synth::{Preset, SynthOptions, generate};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Which parts of the report to make.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Parts {
    /// Table I (camera sets; needs the nuScenes rig).
    pub table1: bool,
    /// Table II (module ablations).
    pub table2: bool,
    /// Table III (conditions against the baselines, with trajectory plots).
    pub table3: bool,
    /// Cameras lost at test time.
    pub degradation: bool,
    /// The `ideal` preset (generates a dataset like the given one and trains once more).
    pub ideal: bool,
}

impl Parts {
    /// Every part.
    pub const ALL: Parts = Parts {
        table1: true,
        table2: true,
        table3: true,
        degradation: true,
        ideal: true,
    };

    /// Tables from their numbers (1, 2, 3), with or without the two studies.
    pub fn tables(tables: &[u8], degradation: bool, ideal: bool) -> Result<Parts> {
        if let Some(t) = tables.iter().find(|t| !(1..=3).contains(*t)) {
            return Err(ExperimentError::InvalidOption {
                name: "tables",
                reason: format!("{t} is not a table; expected 1, 2 and/or 3"),
            });
        }
        Ok(Parts {
            table1: tables.contains(&1),
            table2: tables.contains(&2),
            table3: tables.contains(&3),
            degradation,
            ideal,
        })
    }
}

/// Everything a report needs.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The dataset directory.
    pub data: PathBuf,
    /// The report folder.
    pub out: PathBuf,
    /// The AFT configuration every variant starts from.
    pub base: AftConfig,
    /// Its name (`small`, `paper` or a file), for the report.
    pub config_name: String,
    /// What to make.
    pub parts: Parts,
    /// Length of the AFT's sliding windows at test time, s.
    pub window_s: f64,
    /// Where models run.
    pub device: DeviceKind,
    /// The command line that made it, for the report.
    pub command: String,
    /// Training seeds of every AFT variant of Tables I–III: each is trained once per seed and
    /// its rows show the mean and the spread (empty: `base`'s seed alone). The camera-loss study
    /// and the `ideal` preset use the first.
    pub seeds: Vec<u64>,
}

impl Plan {
    /// A plan with a named configuration (`small`, `paper` or a TOML file), every part, 2 s
    /// windows on the CPU.
    pub fn new(data: &Path, out: &Path, config: &str) -> Result<Plan> {
        Ok(Plan {
            data: data.to_path_buf(),
            out: out.to_path_buf(),
            base: named_config(config)?,
            config_name: config.to_string(),
            parts: Parts::ALL,
            window_s: 2.0,
            device: DeviceKind::Cpu,
            command: String::new(),
            seeds: Vec::new(),
        })
    }
}

/// What a report produced.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Every result row, in `results.csv`'s order.
    pub rows: Vec<Row>,
    /// `REPORT.md`.
    pub report: PathBuf,
    /// Wall time, s.
    pub seconds: f64,
}

impl Outcome {
    /// The RPE RMSE over all conditions of a method in a table (its first such row), NaN if none.
    pub fn rmse(&self, table: Table, method: Method) -> f64 {
        find(&self.rows, table, method, None).map_or(f64::NAN, |r| r.rmse)
    }
}

/// Runs a plan: trains, fuses, scores, plots, and writes REPORT.md, results.csv and results.json.
pub fn run(p: &Plan) -> Result<Outcome> {
    let started = Instant::now();
    std::fs::create_dir_all(&p.out).map_err(|e| aftvo_core::Error::io(&p.out, e))?;
    let seeds = training_seeds(&p.seeds, p.base.train.seed)?;
    let mut base = p.base.clone();
    base.train.seed = seeds[0];
    let ds = Dataset::open(&p.data)?;
    let mut x = Experiment {
        out: p.out.clone(),
        data: p.data.clone(),
        base: base.clone(),
        dev: p.device.device()?,
        window_s: p.window_s,
        runs: Vec::new(),
        seeds: seeds.clone(),
    };
    let sh = tables::prepare(&mut x, &ds)?;
    let mut md = report::header(
        &ds,
        &p.data,
        &sh.cameras,
        &p.config_name,
        &base,
        &seeds,
        &p.command,
    );
    md += &report::ekf(&sh.ekf, &sh.ekf_points);
    let (mut rows, mut notes) = (Vec::new(), Vec::new());
    if p.parts.table1 {
        if sh.nuscenes_rig {
            let t1 = tables::table1(&mut x, &sh)?;
            md += &report::table1(&t1);
            rows.extend(t1);
        } else {
            notes.push(format!(
                "Table I needs the nuScenes rig's six cameras; this dataset has {}.",
                sh.cameras.join(", ")
            ));
        }
    }
    if p.parts.table2 {
        let t2 = tables::table2(&mut x, &sh)?;
        md += &report::table2(&t2);
        rows.extend(t2);
    }
    if p.parts.table3 {
        let t3 = tables::table3(&mut x, &sh)?;
        md += &report::table3(&t3);
        rows.extend(t3.rows);
    }
    if p.parts.degradation {
        let d = tables::degradation(&x, &sh)?;
        md += &report::degradation(&d);
        rows.extend(d.rows);
    }
    if p.parts.ideal {
        let i = tables::ideal(&mut x, &sh, &ds)?;
        md += &report::ideal(&i, sh.e_aft[0].rmse(None) / sh.e_ekf.rmse(None));
        rows.extend(i.rows);
    }
    let seconds = started.elapsed().as_secs_f64();
    md += &report::runs(&x.runs, &notes, &p.data, seconds);
    write_atomic(&p.out.join("results.csv"), to_csv(&rows).as_bytes())?;
    let json = serde_json::json!({
        "data": p.data.display().to_string(),
        "preset": ds.index.preset,
        "data_seed": ds.index.seed,
        "config": p.config_name,
        "aft": base,
        "seeds": seeds,
        "ekf": sh.ekf,
        "runs": x.runs,
        "rows": rows,
        "command": p.command,
        "seconds": seconds,
    });
    let json_path = p.out.join("results.json");
    let text = serde_json::to_string_pretty(&json).map_err(|e| aftvo_core::Error::Serialise {
        path: json_path.clone(),
        reason: e.to_string(),
    })?;
    write_atomic(&json_path, text.as_bytes())?;
    let report = p.out.join("REPORT.md");
    write_atomic(&report, md.as_bytes())?;
    Ok(Outcome {
        rows,
        report,
        seconds,
    })
}

/// The training seeds of a plan: `seeds` as given (distinct), or `base` alone when empty.
pub fn training_seeds(seeds: &[u64], base: u64) -> Result<Vec<u64>> {
    if seeds.is_empty() {
        return Ok(vec![base]);
    }
    for (i, s) in seeds.iter().enumerate() {
        if seeds[..i].contains(s) {
            return Err(ExperimentError::InvalidOption {
                name: "seeds",
                reason: format!("seed {s} is given twice; expected distinct seeds such as 1,2,3"),
            });
        }
    }
    Ok(seeds.to_vec())
}

/// Generates a dataset with the CLI's defaults (as `aftvo synth`), with a progress bar.
pub fn synthesise(
    preset: Preset,
    sequences: usize,
    seconds: f64,
    seed: u64,
    out: &Path,
) -> Result<()> {
    let opts = SynthOptions::new(preset, sequences, seconds, seed);
    let b = bar(sequences, "generating");
    generate(&opts, out, &|| b.inc(1))?;
    b.finish_and_clear();
    Ok(())
}

/// The demo's closing lines: the figures, what they show, where everything is, what to run next.
pub fn demo_summary(o: &Outcome, out: &Path) -> String {
    let mut table = String::from(
        "method                      look-ahead  RPE/0.1 s   APE (SE3)   RPE/50 m   heading   path err\n",
    );
    for m in [
        Method::Aft,
        Method::AftLag,
        Method::Smoother,
        Method::AftCausal,
        Method::AftCausalSteps,
        Method::Ekf,
        Method::SingleCamera,
    ] {
        if let Some(r) = find(&o.rows, Table::III, m, None) {
            table += &format!(
                "{:<28}{:>6.1} s {:>9.4} m {:>9.3} m {:>9.3} m {:>8.2}° {:>8.2} %\n",
                m.name(),
                m.look_ahead_s(),
                r.rmse,
                r.ape_m,
                r.rpe_50m_m,
                r.heading_deg,
                r.path_err_pct
            );
        }
    }
    let get = |m| o.rmse(Table::III, m);
    let ape = |m| find(&o.rows, Table::III, m, None).map_or(f64::NAN, |r| r.ape_m);
    format!(
        "done in {:.0} s. Test split, per step (the paper's RPE, translation RMSE per 0.1 s) and whole trajectories \
         (means over sequences):\n{table}\
         what it shows, at equal look-ahead (below 1× is better): causal, the AFT's per-step error is {:.2}× the \
         EKF's and its APE {:.2}× the EKF's; with 1 s of look-ahead, {:.2}× and {:.2}× the 1 s-lag smoother's \
         (REPORT.md has them per condition; the AFT here had a short CPU training).\n\
         report: {}  ·  plots: {}/traj_<condition>.png  ·  numbers: results.csv, results.json  ·  trajectories: {}/traj/\n\
         next: `aftvo experiment paper --data {} --out report` runs all three tables (about 10 trainings).",
        o.seconds,
        get(Method::AftCausal) / get(Method::Ekf),
        ape(Method::AftCausal) / ape(Method::Ekf),
        get(Method::AftLag) / get(Method::Smoother),
        ape(Method::AftLag) / ape(Method::Smoother),
        o.report.display(),
        out.display(),
        out.display(),
        out.join("data").display()
    )
}

/// `aftvo demo`'s settings.
#[derive(Debug, Clone)]
pub struct Demo {
    /// Output folder (data/, runs/, REPORT.md, plots).
    pub out: PathBuf,
    /// Sequences to generate (nuScenes preset).
    pub sequences: usize,
    /// Length of each sequence, s.
    pub seconds: f64,
    /// AFT configuration: `small`, `paper` or a TOML file.
    pub config: String,
    /// Training epochs.
    pub epochs: usize,
    /// Training windows per epoch.
    pub windows_per_epoch: usize,
    /// Seed of the data and the training.
    pub seed: u64,
    /// The command line, for the report.
    pub command: String,
}

/// The demo: generates the benchmark (unless it is there), then runs Table III on it.
pub fn demo(d: &Demo) -> Result<Outcome> {
    let data = d.out.join("data");
    if !data.join("dataset.json").exists() {
        eprintln!(
            "· generating {} nuScenes-preset sequences × {} s (seed {}) in {}",
            d.sequences,
            d.seconds,
            d.seed,
            data.display()
        );
        synthesise(Preset::Nuscenes, d.sequences, d.seconds, d.seed, &data)?;
    }
    let mut plan = Plan::new(&data, &d.out, &d.config)?;
    plan.base.train.epochs = d.epochs;
    plan.base.train.windows_per_epoch = d.windows_per_epoch;
    plan.base.train.seed = d.seed;
    plan.parts = Parts::tables(&[3], false, false)?;
    plan.command = d.command.clone();
    run(&plan)
}

/// What `aftvo demo --images` adds to the demo.
#[derive(Debug, Clone)]
pub struct ImageDemo {
    /// MDN-VO's configuration.
    pub mdn: aftvo_nn::mdn::MdnConfig,
    /// One network per camera (`train mdn --per-camera`), else one shared by every camera.
    pub per_camera: bool,
    /// Per-camera networks trained at once.
    pub jobs: usize,
    /// Rendered frame size.
    pub images: aftvo_sim::render::ImageOptions,
}

/// The paper's whole pipeline: renders the benchmark's camera images (unless there), trains
/// MDN-VO on them (or resumes), predicts every camera of every sequence into `out/data` (the
/// Measurements the fusion methods read), then runs the demo's Table III on those
/// Measurements; MDN-VO's evaluation on the test split goes into the report.
pub fn demo_images(d: &Demo, im: &ImageDemo) -> Result<(Outcome, aftvo_nn::mdn::predict::MdnEval)> {
    use crate::mdn::{MdnNetworks, predict_dataset, train_mdn_with_progress, train_per_camera};
    use aftvo_nn::mdn::train::MdnRun;
    let images = d.out.join("images");
    // A flow-supervised network learns from the flow the rendered depth gives.
    let flow = im.mdn.learns_flow();
    if !images.join("dataset.json").exists() {
        eprintln!(
            "· rendering {} nuScenes-preset sequences × {} s (seed {}) at {}×{} in {}",
            d.sequences,
            d.seconds,
            d.seed,
            im.images.width,
            im.images.height,
            images.display()
        );
        let mut opts = SynthOptions::new(Preset::Nuscenes, d.sequences, d.seconds, d.seed);
        opts.images = Some(im.images);
        opts.depth = flow;
        let b = bar(d.sequences, "rendering");
        generate(&opts, &images, &|| b.inc(1))?;
        b.finish_and_clear();
    }
    // Frames reused from an earlier run may lack it: say so before any training.
    if flow
        && let Some(seq) = Dataset::open(&images)?.index.sequences.first()
        && !images.join(&seq.name).join("depth").is_dir()
    {
        return Err(crate::ExperimentError::InvalidOption {
            name: "mdn-config",
            reason: format!(
                "a flow-supervised network learns from the rendered depth, and {} was rendered \
                 without it: remove that folder (the demo renders it again, with depth) or \
                 choose another --out",
                images.display()
            ),
        });
    }
    let dev = aftvo_nn::DeviceKind::Cpu.device()?;
    let run = MdnRun::new(d.out.join("runs").join("mdn"));
    let what = format!(
        "{} epochs × {} clips of {} pairs",
        im.mdn.train.epochs, im.mdn.train.clips_per_epoch, im.mdn.train.clip_len
    );
    if im.per_camera {
        // Finished networks are skipped, unfinished ones resumed.
        eprintln!(
            "· training one MDN-VO network per camera ({what} each) in {}",
            run.run.dir.display()
        );
        train_per_camera(
            &images,
            &im.mdn,
            &run.run.dir,
            true,
            None,
            std::slice::from_ref(&dev),
            im.jobs,
        )?;
    } else {
        let done = run.state()?.map_or(0, |s| s.history.len());
        if done < im.mdn.train.epochs {
            eprintln!(
                "· training MDN-VO, one network for every camera ({what}) in {}",
                run.run.dir.display()
            );
            train_mdn_with_progress(
                &images,
                &im.mdn,
                &run,
                done > 0,
                None,
                std::slice::from_ref(&dev),
            )?;
        }
    }
    let data = d.out.join("data");
    let eval_path = data.join("mdn_eval.json");
    let eval = if data.join("dataset.json").exists() && eval_path.exists() {
        let text = std::fs::read_to_string(&eval_path)
            .map_err(|e| aftvo_core::Error::io(&eval_path, e))?;
        serde_json::from_str(&text).map_err(|e| aftvo_core::Error::Serialise {
            path: eval_path.clone(),
            reason: e.to_string(),
        })?
    } else {
        eprintln!(
            "· predicting every camera with MDN-VO into {}",
            data.display()
        );
        let nets = MdnNetworks::load(std::slice::from_ref(&run.run.dir), &dev)?;
        let s = predict_dataset(&nets, &images, None, &data, &dev)?;
        s.eval
            .ok_or_else(|| crate::ExperimentError::InvalidOption {
                name: "images",
                reason: format!(
                    "no test sequence with ground truth to evaluate MDN-VO on ({} sequences \
                     rendered, split per condition: render more, e.g. --sequences 10)",
                    d.sequences
                ),
            })?
    };
    let outcome = demo(d)?;
    // MDN-VO's own figures go into the report.
    let mut report = std::fs::read_to_string(&outcome.report)
        .map_err(|e| aftvo_core::Error::io(&outcome.report, e))?;
    report.push_str(&format!(
        "\n## MDN-VO from the rendered images\n\nEvery fusion method above read the Measurements of MDN-VO (`{}`), trained on the train split's frames. Its own figures on the test split (held out from its training; per-pair relative-motion error in each camera's frame, RMSE; the zero-motion and the training set's mean-motion baselines beside it; σ against error per condition; NLL in standardised units against one Gaussian with the training targets' spread):\n\n{}",
        run.run.dir.display(),
        eval.markdown()
    ));
    std::fs::write(&outcome.report, report)
        .map_err(|e| aftvo_core::Error::io(&outcome.report, e))?;
    Ok((outcome, eval))
}
