//! MDN-VO in the pipeline: training with progress, prediction of a dataset directory's frames
//! into a dataset directory of Measurements (which every fusion method reads unchanged), and the
//! held-out evaluation.

use crate::error::Result;
use crate::progress::bar;
use aftvo_core::dataset::{Dataset, Split, write_json};
use aftvo_core::measurement::{Measurement, sort_measurements, write_measurements};
use aftvo_nn::Device;
use aftvo_nn::mdn::MdnConfig;
use aftvo_nn::mdn::data::{Stream, load_streams};
use aftvo_nn::mdn::host::HostMdn;
use aftvo_nn::mdn::model::MdnVo;
use aftvo_nn::mdn::predict::{MdnEval, PairPrediction, evaluate, predict_stream_with, stream_norm};
use aftvo_nn::mdn::train::{MdnProgress, MdnRun, MdnState, train_mdn_on};
use indicatif::{MultiProgress, ProgressBar};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Trains MDN-VO with progress bars and a line per epoch on stderr, on `devices` (the first
/// holds the model; [`train_mdn_on`]).
pub fn train_mdn_with_progress(
    data: &Path,
    cfg: &MdnConfig,
    run: &MdnRun,
    resume: bool,
    init: Option<&Path>,
    devices: &[Device],
) -> Result<MdnState> {
    train_with_lines(data, cfg, run, resume, init, devices, &Lines::new(""))
}

/// Where a training's lines and bars go: stderr, or above the bars of several trainings at
/// once (each line and bar labelled with its camera).
struct Lines {
    multi: MultiProgress,
    label: String,
}

impl Lines {
    fn new(label: &str) -> Self {
        Lines {
            multi: MultiProgress::new(),
            label: label.to_string(),
        }
    }

    fn labelled(&self, label: &str) -> Self {
        Lines {
            multi: self.multi.clone(),
            label: format!("{label}: "),
        }
    }

    /// A line above the bars (plain stderr where the bars are hidden, e.g. in a log file).
    fn line(&self, text: &str) {
        let text = format!("{}{text}", self.label);
        if self.multi.is_hidden() || self.multi.println(&text).is_err() {
            eprintln!("{text}");
        }
    }

    fn bar(&self, len: usize, what: &str) -> ProgressBar {
        self.multi.add(bar(len, &format!("{}{what}", self.label)))
    }
}

fn train_with_lines(
    data: &Path,
    cfg: &MdnConfig,
    run: &MdnRun,
    resume: bool,
    init: Option<&Path>,
    devices: &[Device],
    lines: &Lines,
) -> Result<MdnState> {
    let mut current: Option<ProgressBar> = None;
    let epochs = cfg.train.epochs;
    let state = train_mdn_on(data, cfg, run, resume, init, devices, &mut |p| match p {
        MdnProgress::Loading {
            split,
            streams,
            frames,
        } => lines.line(&format!(
            "{}: {streams} camera streams, {frames} frames read",
            split.name()
        )),
        MdnProgress::EpochStart { epoch, batches } => {
            current = Some(lines.bar(batches, &format!("epoch {epoch}/{epochs}")));
        }
        MdnProgress::Batch { nll, pairs_per_s } => {
            if let Some(b) = &current {
                b.set_message(format!(
                    " batches · NLL {nll:.3} · {pairs_per_s:.1} pairs/s"
                ));
                b.inc(1);
            }
        }
        MdnProgress::EpochEnd(row) => {
            if let Some(b) = current.take() {
                b.finish_and_clear();
                lines.multi.remove(&b);
            }
            let flow = row
                .train_flow
                .map(|f| format!("  flow {f:.4}"))
                .unwrap_or_default();
            let val = row
                .val_nll
                .map(|v| format!("  val NLL {v:.4}"))
                .unwrap_or_default();
            lines.line(&format!(
                "epoch {:>3}: train NLL {:.4}{val}{flow}  {:.1} s  {:.1} pairs/s",
                row.epoch, row.train_nll, row.seconds, row.pairs_per_s
            ));
        }
    })?;
    Ok(state)
}

/// The cameras with a frame index in the train split of the dataset at `data` (the rig's
/// order, as the first sequence lists them).
fn train_cameras(data: &Path) -> Result<Vec<String>> {
    let ds = Dataset::open(data)?;
    let mut out: Vec<String> = Vec::new();
    for entry in ds.entries(Some(Split::Train)) {
        let meta = ds.meta(&entry.name)?;
        let channels = ds.frame_channels(&entry.name)?;
        for cam in &meta.cameras {
            if channels.contains(&cam.name) && !out.contains(&cam.name) {
                out.push(cam.name.clone());
            }
        }
    }
    if out.is_empty() {
        return Err(crate::ExperimentError::InvalidOption {
            name: "per_camera",
            reason: format!(
                "no camera of the train split of {} has a frame index (frames/<CAMERA>.jsonl)",
                data.display()
            ),
        });
    }
    Ok(out)
}

/// The default number of per-camera trainings at once: the machine's cores over the
/// micro-batches each training runs in parallel (`train.micro_batches`), at least one. On 2
/// cores with 2 micro-batches one training at a time: the `flow` configuration then trains at
/// 141 pairs/s against 2 × 60 for two side by side, the `camera` one in the same time either way.
pub fn default_jobs(micro_batches: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    (cores / micro_batches.max(1)).max(1)
}

/// Trains one network per camera (`cfg.train.cameras`, or every camera with frames in the
/// train split), each in `out/<CAMERA>/` on that camera's streams only, `jobs` of them at once
/// (each on its own thread; burn's CPU kernels use one core for much of a small network's step,
/// so two trainings side by side make 1.4–1.8× the pairs per second of one on two cores). With
/// `resume`, finished networks are skipped and unfinished ones continue. The networks do not
/// depend on `jobs`. Each training runs on all of `devices` ([`train_mdn_on`]). Returns the
/// cameras; the first error, after the other trainings end.
pub fn train_per_camera(
    data: &Path,
    cfg: &MdnConfig,
    out: &Path,
    resume: bool,
    init: Option<&Path>,
    devices: &[Device],
    jobs: usize,
) -> Result<Vec<String>> {
    let cameras = if cfg.train.cameras.is_empty() {
        train_cameras(data)?
    } else {
        cfg.train.cameras.clone()
    };
    let mut todo = Vec::new();
    for cam in &cameras {
        let run = MdnRun::new(out.join(cam));
        let done = run.state()?.map_or(0, |s| s.history.len());
        if resume && done >= cfg.train.epochs {
            eprintln!("{cam}: finished ({done} epochs)");
        } else {
            todo.push((cam.clone(), run, resume && done > 0));
        }
    }
    let jobs = jobs.clamp(1, todo.len().max(1));
    if !todo.is_empty() {
        eprintln!(
            "{} networks to train in {}, {jobs} at a time: {}",
            todo.len(),
            out.display(),
            todo.iter()
                .map(|(c, ..)| c.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let next = AtomicUsize::new(0);
    let lines = Lines::new("");
    let results: Vec<Result<()>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..jobs)
            .map(|_| {
                scope.spawn(|| -> Result<()> {
                    let mut first_error = Ok(());
                    loop {
                        let i = next.fetch_add(1, Ordering::SeqCst);
                        let Some((cam, run, resume)) = todo.get(i) else {
                            return first_error;
                        };
                        let mut one = cfg.clone();
                        one.train.cameras = vec![cam.clone()];
                        let lines = lines.labelled(cam);
                        lines.line(&format!("training in {}", run.run.dir.display()));
                        let r = train_with_lines(data, &one, run, *resume, init, devices, &lines);
                        match r {
                            Ok(s) => lines.line(&format!("best validation NLL {:.4}", s.best_val)),
                            Err(e) => {
                                lines.line(&format!("failed: {e}"));
                                if first_error.is_ok() {
                                    first_error = Err(e);
                                }
                            }
                        }
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    results.into_iter().collect::<Result<Vec<()>>>()?;
    Ok(cameras)
}

/// What [`predict_dataset`] did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PredictSummary {
    /// Output dataset directory.
    pub out: PathBuf,
    /// Sequences written.
    pub sequences: usize,
    /// Measurements written.
    pub measurements: usize,
    /// Frame pairs per second of prediction (decoding excluded).
    pub pairs_per_s: f64,
    /// The split evaluated: `--split`'s, or the test split when every sequence was predicted.
    pub eval_split: Split,
    /// The evaluation against the ground truth on `eval_split` (when its sequences have it).
    pub eval: Option<MdnEval>,
}

fn copy_dir(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to).map_err(|e| aftvo_core::Error::io(to, e))?;
    for e in std::fs::read_dir(from).map_err(|e| aftvo_core::Error::io(from, e))? {
        let e = e.map_err(|e| aftvo_core::Error::io(from, e))?;
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if src.is_dir() {
            // Rendered images stay where they are: the index's root points at them.
            if e.file_name() != "images" {
                copy_dir(&src, &dst)?;
            }
        } else if e.file_name() != "measurements.jsonl" {
            std::fs::copy(&src, &dst).map_err(|e| aftvo_core::Error::io(&src, e))?;
        }
    }
    Ok(())
}

/// One trained MDN-VO network: its run directory, the model, its configuration and state.
pub struct MdnNetwork {
    /// The run directory.
    pub dir: PathBuf,
    /// The best model, ready for inference.
    pub model: MdnVo,
    /// Its configuration (input size, context).
    pub cfg: MdnConfig,
    /// Its state (cameras, standardisation, mean motion).
    pub state: MdnState,
}

/// The networks that predict a rig: one shared by every camera, or one per camera (`train mdn
/// --per-camera`), each serving the cameras it was trained on.
pub struct MdnNetworks {
    /// The networks, in the order given.
    pub nets: Vec<MdnNetwork>,
}

impl MdnNetworks {
    /// Loads the runs at `dirs`; a directory without `mdn.json` that holds runs in its
    /// sub-directories (`train mdn --per-camera`) stands for all of them. A camera served by
    /// two runs is an error naming both.
    pub fn load(dirs: &[PathBuf], dev: &Device) -> Result<Self> {
        let mut runs = Vec::new();
        for d in dirs {
            if d.join("mdn.json").exists() || !d.is_dir() {
                runs.push(d.clone());
                continue;
            }
            let mut subs: Vec<PathBuf> = std::fs::read_dir(d)
                .map_err(|e| aftvo_core::Error::io(d, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.join("mdn.json").exists())
                .collect();
            subs.sort();
            if subs.is_empty() {
                // The single run's own error (no mdn.json / unfinished) says what is missing.
                runs.push(d.clone());
            }
            runs.extend(subs);
        }
        let mut nets: Vec<MdnNetwork> = Vec::new();
        for dir in runs {
            let (model, cfg, state) = MdnRun::new(&dir).load_best(dev)?;
            for cam in &state.cameras {
                if let Some(other) = nets.iter().find(|n| n.state.cameras.contains(cam)) {
                    return Err(crate::ExperimentError::InvalidOption {
                        name: "run",
                        reason: format!(
                            "camera {cam} is served by two runs, {} and {}: give each camera one network",
                            other.dir.display(),
                            dir.display()
                        ),
                    });
                }
            }
            nets.push(MdnNetwork {
                dir,
                model,
                cfg,
                state,
            });
        }
        Ok(MdnNetworks { nets })
    }

    /// The network serving `camera`.
    pub fn for_camera(&self, camera: &str) -> Option<&MdnNetwork> {
        self.nets
            .iter()
            .find(|n| n.state.cameras.iter().any(|c| c == camera))
    }

    /// Every camera served, in the runs' order.
    pub fn cameras(&self) -> Vec<String> {
        self.nets
            .iter()
            .flat_map(|n| n.state.cameras.iter().cloned())
            .collect()
    }

    /// Each camera's mean training motion (the mean-motion baseline), from its network's run.
    pub fn mean_motion(&self) -> Vec<(String, [f64; 6])> {
        self.nets
            .iter()
            .flat_map(|n| n.state.mean_motion.iter().cloned())
            .collect()
    }
}

/// Predicts every camera stream of `data` (the `split`, or all) with the networks' best models
/// (each camera by the network trained on it) and writes a dataset directory at `out`: the
/// same index (its `root` pointing at the original images), metadata, ground truth and frame
/// indexes, and MDN-VO's `measurements.jsonl` per sequence (no `truth`). The sequences of
/// `split` (default: test) with ground truth are evaluated (held out from training when they
/// are val or test).
pub fn predict_dataset(
    nets: &MdnNetworks,
    data: &Path,
    split: Option<Split>,
    out: &Path,
    dev: &Device,
) -> Result<PredictSummary> {
    let ds = Dataset::open(data)?;
    if out.exists() && out.join("dataset.json").exists() {
        let same = std::fs::canonicalize(out).ok() == std::fs::canonicalize(data).ok();
        if same {
            return Err(aftvo_core::Error::invalid(
                "out",
                "is the input dataset; write the predictions to another folder",
            )
            .into());
        }
    }
    let eval_split = split.unwrap_or(Split::Test);
    let mut index = ds.index.clone();
    index
        .sequences
        .retain(|e| split.is_none_or(|s| e.split == s));
    let root = std::fs::canonicalize(ds.image_root()).unwrap_or_else(|_| ds.image_root());
    index.root = Some(root);
    std::fs::create_dir_all(out).map_err(|e| aftvo_core::Error::io(out, e))?;
    let mut all_streams: Vec<Stream> = Vec::new();
    let mut all_preds: Vec<Vec<PairPrediction>> = Vec::new();
    let mut all_norms = Vec::new();
    let mut n_meas = 0;
    let bar = bar(index.sequences.len(), "predicting");
    let mut pairs = 0usize;
    let mut seconds = 0.0;
    for entry in &index.sequences {
        let one = Dataset {
            dir: ds.dir.clone(),
            index: aftvo_core::dataset::DatasetIndex {
                sequences: vec![entry.clone()],
                ..ds.index.clone()
            },
        };
        let has_gt = ds.dir.join(&entry.name).join("gt.tum").exists()
            || ds.dir.join(&entry.name).join("gt.kitti").exists();
        let mut streams = Vec::new();
        let mut preds = Vec::new();
        let mut norms = Vec::new();
        for net in &nets.nets {
            let these = load_streams(&one, None, &net.state.cameras, &net.cfg, has_gt)?;
            let t0 = Instant::now();
            // The host's copy of the network once for all its streams.
            let host = HostMdn::for_device(&net.model, &net.cfg, dev)?;
            for s in &these {
                preds.push(predict_stream_with(
                    &net.model,
                    host.as_ref(),
                    s,
                    &net.cfg,
                    dev,
                )?);
                norms.push(stream_norm(&net.model, &s.camera)?);
            }
            seconds += t0.elapsed().as_secs_f64();
            streams.extend(these);
        }
        pairs += preds.iter().map(|p| p.len()).sum::<usize>();
        let mut ms: Vec<Measurement> = preds
            .iter()
            .flat_map(|p| p.iter().map(|x| x.measurement.clone()))
            .collect();
        sort_measurements(&mut ms);
        n_meas += ms.len();
        copy_dir(&ds.dir.join(&entry.name), &out.join(&entry.name))?;
        write_measurements(&out.join(&entry.name).join("measurements.jsonl"), &ms)?;
        if has_gt && entry.split == eval_split {
            all_streams.extend(streams);
            all_preds.extend(preds);
            all_norms.extend(norms);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Dataset::write_index(out, &index)?;
    let eval = if all_streams.is_empty() {
        None
    } else {
        Some(evaluate(
            &all_streams,
            &all_preds,
            &nets.mean_motion(),
            &all_norms,
        )?)
    };
    if let Some(e) = &eval {
        write_json(&out.join("mdn_eval.json"), e)?;
    }
    Ok(PredictSummary {
        out: out.to_path_buf(),
        sequences: index.sequences.len(),
        measurements: n_meas,
        pairs_per_s: pairs as f64 / seconds.max(1e-9),
        eval_split,
        eval,
    })
}
