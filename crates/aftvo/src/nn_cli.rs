//! `aftvo train aft` and `aftvo fuse`.

use crate::plot::{Figure, Series, render};
use aftvo_core::Trajectory;
use aftvo_core::dataset::{Dataset, Split};
use aftvo_core::formats::{Format, read_trajectory, write_trajectory};
use aftvo_core::measurement::{Measurement, read_measurements};
use aftvo_nn::config::AftConfig;
use aftvo_nn::fuse::{Fusion, Queries, StreamFuser, fuse_sequence};
use aftvo_nn::run::RunDir;
use aftvo_nn::train::{Progress, train};
use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

/// Where the model runs.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum DeviceArg {
    /// burn's pure-Rust CPU backend (flex), all cores
    Cpu,
    /// NVIDIA GPU (build with --features cuda)
    Cuda,
}

/// The burn device for a choice.
pub fn device(d: DeviceArg) -> Result<Device> {
    match d {
        DeviceArg::Cpu => Ok(Device::flex()),
        #[cfg(feature = "cuda")]
        DeviceArg::Cuda => Ok(Device::cuda(0)),
        #[cfg(not(feature = "cuda"))]
        DeviceArg::Cuda => bail!(
            "this aftvo was built without CUDA; rebuild with `cargo build --release --features cuda`"
        ),
    }
}

/// `aftvo train aft`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Dataset directory (trains on its train split, validates on val).
    #[arg(long, value_name = "DIR", required_unless_present = "print_config")]
    pub data: Option<PathBuf>,
    /// `small` (d_model 128, 2+2 layers: minutes on 2 cores), `paper` (512, 4+4 layers), or a TOML
    /// file (missing keys take the paper's values; see `--print-config`).
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Print the resolved configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Run directory: config.toml, run.json, best.safetensors, last.bpk, optimizer.bpk, metrics.csv, loss.png.
    #[arg(long, value_name = "RUN", required_unless_present = "print_config")]
    pub out: Option<PathBuf>,
    /// Continue the run in --out from its last finished epoch (with optimizer state).
    #[arg(long)]
    pub resume: bool,
    /// Train until this many epochs in total.
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Seed of initialisation, windows and dropout.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Camera subset, comma-separated (e.g. CAM_FRONT,CAM_BACK); default all.
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<String>,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: DeviceArg,
}

/// `small`, `paper`, or the AFT configuration in a TOML file.
pub fn named_config(name: &str) -> Result<AftConfig> {
    Ok(match name {
        "small" => AftConfig::small(),
        "paper" => AftConfig::paper(),
        path => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {path}"))?;
            AftConfig::from_toml(&text).map_err(|e| anyhow::anyhow!("{path}: {e}"))?
        }
    })
}

/// The configuration named by `--config` with the overrides of the other flags.
pub fn resolve_config(a: &TrainArgs) -> Result<AftConfig> {
    let mut cfg = named_config(&a.config)?;
    if let Some(e) = a.epochs {
        cfg.train.epochs = e;
    }
    if let Some(s) = a.seed {
        cfg.train.seed = s;
    }
    if !a.cameras.is_empty() {
        cfg.train.cameras = a.cameras.clone();
    }
    Ok(cfg)
}

fn plot_losses(run: &RunDir, rows: &[aftvo_nn::run::EpochRow]) -> Result<()> {
    let train: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| (r.epoch as f64, r.train_loss))
        .collect();
    let val: Vec<(f64, f64)> = rows.iter().map(|r| (r.epoch as f64, r.val_loss)).collect();
    let curves = [
        Series {
            label: "train".into(),
            points: train,
        },
        Series {
            label: "validation".into(),
            points: val,
        },
    ];
    render(
        &run.dir.join("loss.png"),
        &Figure::Curves {
            title: "AFT loss",
            x_desc: "epoch",
            y_desc: "loss (trans² + Ω·rot²)",
            curves: &curves,
        },
    )
}

/// Trains (or resumes) a run with a progress bar per epoch and a line per finished epoch; writes
/// loss.png at the end.
pub fn train_with_progress(
    data: &Path,
    cfg: &AftConfig,
    run: &RunDir,
    resume: bool,
    dev: &Device,
) -> Result<aftvo_nn::run::RunState> {
    let style = ProgressStyle::with_template(
        "epoch {prefix} [{bar:30}] {pos}/{len} batches · {msg} · {elapsed} (eta {eta})",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    let mut bar: Option<ProgressBar> = None;
    let state = train(data, cfg, run, resume, dev, &mut |p| match p {
        Progress::EpochStart { epoch, batches } => {
            let b = ProgressBar::new(batches as u64).with_style(style.clone());
            b.set_prefix(format!("{epoch}/{}", cfg.train.epochs));
            bar = Some(b);
        }
        Progress::Batch {
            loss,
            windows_per_s,
        } => {
            if let Some(b) = &bar {
                b.set_message(format!("loss {loss:.4} · {windows_per_s:.1} windows/s"));
                b.inc(1);
            }
        }
        Progress::EpochEnd(row) => {
            if let Some(b) = bar.take() {
                b.finish_and_clear();
            }
            eprintln!(
                "epoch {:>3}: train {:.5}  val {:.5}  {:.1} s  {:.1} windows/s",
                row.epoch, row.train_loss, row.val_loss, row.seconds, row.windows_per_s
            );
        }
    })?;
    plot_losses(run, &state.history)?;
    Ok(state)
}

/// `aftvo train aft`.
pub fn train_aft(a: &TrainArgs) -> Result<()> {
    let cfg = resolve_config(a)?;
    if a.print_config {
        print!("{}", cfg.to_toml());
        return Ok(());
    }
    let (Some(out), Some(data)) = (&a.out, &a.data) else {
        bail!("--data and --out are required")
    };
    let dev = device(a.device)?;
    let run = RunDir::new(out);
    let state = train_with_progress(data, &cfg, &run, a.resume, &dev)?;
    eprintln!(
        "best validation loss {:.5}; run in {} (best.safetensors, metrics.csv, loss.png)",
        state.best_val,
        out.display()
    );
    Ok(())
}

/// `aftvo fuse`.
#[derive(Args, Debug)]
pub struct FuseArgs {
    /// Trained run directory.
    #[arg(long, value_name = "RUN")]
    pub run: PathBuf,
    /// Dataset directory: fuses every sequence of --split into DIR/<sequence>.tum.
    #[arg(long, value_name = "DIR", conflicts_with = "measurements")]
    pub data: Option<PathBuf>,
    /// Split of --data.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// A measurement file to fuse (its cameras must be the run's).
    #[arg(long, value_name = "FILE")]
    pub measurements: Option<PathBuf>,
    /// Query timestamps: `gt` (the dataset's ground-truth stamps; 10 Hz when there is none), a
    /// rate such as `10hz`, or a TUM file whose stamps are used.
    #[arg(long, default_value = "gt")]
    pub queries: String,
    /// Length of the sliding windows, s.
    #[arg(long, default_value_t = 2.0)]
    pub window_seconds: f64,
    /// Output folder (with --data) or TUM file (with --measurements / --stream: `-` for stdout).
    #[arg(long, value_name = "DIR_OR_FILE")]
    pub out: PathBuf,
    /// Read measurements from stdin (JSON Lines) and print each fused pose (TUM) as soon as it is decided.
    #[arg(long)]
    pub stream: bool,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: DeviceArg,
}

fn parse_queries(spec: &str, gt: Option<&Trajectory>) -> Result<Queries> {
    if spec == "gt" {
        // Without a ground truth (a measurement file, a stream) the default means 10 Hz.
        return Ok(match gt {
            Some(gt) => Queries::Times(gt.stamps_us().unwrap_or_default()),
            None => Queries::Rate(10.0),
        });
    }
    if let Some(r) = spec.strip_suffix("hz").or_else(|| spec.strip_suffix("Hz")) {
        let hz: f64 = r
            .parse()
            .with_context(|| format!("--queries {spec}: not a rate like 10hz"))?;
        if !(hz.is_finite() && hz > 0.0) {
            bail!("--queries {spec}: the rate must be > 0");
        }
        return Ok(Queries::Rate(hz));
    }
    let t = read_trajectory(Path::new(spec), Some(Format::Tum), None)?;
    Ok(Queries::Times(t.stamps_us().unwrap_or_default()))
}

fn check_cameras(ms: &[Measurement], fusion: &Fusion, what: &str) -> Result<()> {
    let known: Vec<&str> = fusion
        .cameras
        .cameras
        .iter()
        .map(|c| c.name.as_str())
        .collect();
    if !ms.iter().any(|m| known.contains(&m.camera.as_str())) {
        bail!(
            "{what}: none of its cameras is one the run was trained with ({})",
            known.join(", ")
        );
    }
    Ok(())
}

/// `aftvo fuse`.
pub fn fuse(a: &FuseArgs) -> Result<()> {
    let dev = device(a.device)?;
    let fusion = Fusion::load(&RunDir::new(&a.run), &dev)?;
    if a.stream {
        let queries = parse_queries(&a.queries, None)?;
        let mut f = StreamFuser::new(&fusion, a.window_seconds, queries);
        let stdout = std::io::stdout();
        let mut out = stdout.lock();
        let print = |out: &mut dyn Write, poses: Vec<aftvo_nn::fuse::FusedPose>| -> Result<()> {
            for p in poses {
                let t = Trajectory::from_stamped("", vec![p.t_us as f64 / 1e6], vec![p.pose]);
                let text = aftvo_core::formats::write_tum(&t)?;
                for line in text.lines().filter(|l| !l.starts_with('#')) {
                    writeln!(out, "{line}")?;
                }
            }
            out.flush()?;
            Ok(())
        };
        let label = PathBuf::from("<stdin>");
        let mut previous: Option<i64> = None;
        for (i, line) in std::io::stdin().lock().lines().enumerate() {
            let line = line?;
            if line.trim().is_empty() {
                continue;
            }
            let mut ms = aftvo_core::measurement::parse_measurements(&line, &label)
                .map_err(|e| anyhow::anyhow!("<stdin>:{}: {}", i + 1, e.problem))?;
            let Some(m) = ms.pop() else { continue };
            if previous.is_some_and(|p| m.t < p) {
                bail!("<stdin>:{}: measurements must arrive in time order", i + 1);
            }
            previous = Some(m.t);
            print(&mut out, f.push(m))?;
        }
        print(&mut out, f.finish())?;
        return Ok(());
    }
    if let Some(data) = &a.data {
        let ds = Dataset::open(data)?;
        let split: Split = a.split.parse().map_err(anyhow::Error::msg)?;
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
        let entries: Vec<_> = ds.entries(Some(split)).cloned().collect();
        if entries.is_empty() {
            bail!("{}: no {} sequence", data.display(), split.name());
        }
        let bar = ProgressBar::new(entries.len() as u64);
        for e in entries {
            let s = ds.load(&e)?;
            check_cameras(&s.measurements, &fusion, &e.name)?;
            let queries = parse_queries(&a.queries, Some(&s.gt))?;
            let mut t = fuse_sequence(&fusion, &s.measurements, queries, a.window_seconds);
            t.name = e.name.clone();
            write_trajectory(&a.out.join(format!("{}.tum", e.name)), &t, Format::Tum)?;
            bar.inc(1);
        }
        bar.finish_and_clear();
        eprintln!(
            "wrote the fused trajectories of {} to {}",
            split.name(),
            a.out.display()
        );
        return Ok(());
    }
    let Some(path) = &a.measurements else {
        bail!("give --data DIR, --measurements FILE or --stream")
    };
    let ms = read_measurements(path)?;
    check_cameras(&ms, &fusion, &path.display().to_string())?;
    let queries = parse_queries(&a.queries, None)?;
    let t = fuse_sequence(&fusion, &ms, queries, a.window_seconds);
    write_trajectory(&a.out, &t, Format::Tum)?;
    eprintln!("wrote {} fused poses to {}", t.len(), a.out.display());
    Ok(())
}

/// `aftvo export-reference` (hidden): a model with fixed weights, fixed inputs and its outputs,
/// for `scripts/torch_crosscheck.py`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// `small`, `paper` or a TOML file.
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Seed of the weights and inputs.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (weights.safetensors, reference.json).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// Writes weights, inputs and burn's outputs (teacher-forced and autoregressive).
pub fn export_reference(a: &ExportArgs) -> Result<()> {
    use aftvo_nn::batch::batch;
    use aftvo_nn::features::Window;
    let targs = TrainArgs {
        data: None,
        config: a.config.clone(),
        print_config: false,
        out: None,
        resume: false,
        epochs: None,
        seed: None,
        cameras: Vec::new(),
        device: DeviceArg::Cpu,
    };
    let cfg = resolve_config(&targs)?;
    let dev = Device::flex();
    dev.seed(a.seed);
    let n_cameras = 6;
    // A realistic, non-trivial target standardisation (metres and radians per 0.1 s).
    let (t_mean, t_std) = (
        [1.0f32, 0.0, 0.0, 0.0, 0.0, 0.005],
        [0.5f32, 0.05, 0.02, 0.002, 0.003, 0.02],
    );
    let model = cfg.init(n_cameras, &dev).with_target_norm(&t_mean, &t_std);
    let mut rng = aftvo_core::rng::Rng::new(a.seed);
    let dim = cfg.feature_dim();
    let windows: Vec<Window> = [(40usize, 18usize), (25, 12)]
        .iter()
        .map(|&(n, q)| Window {
            features: (0..n)
                .map(|_| (0..dim).map(|_| rng.normal() as f32).collect())
                .collect(),
            token_t_us: (0..n)
                .map(|i| 1_000_000 + i as i64 * 45_000 + (rng.uniform() * 20_000.0) as i64)
                .collect(),
            token_camera: (0..n).map(|i| i % n_cameras).collect(),
            query_t_us: (0..q).map(|i| 1_000_000 + i as i64 * 100_000).collect(),
            targets: Some(
                (1..q)
                    .map(|_| std::array::from_fn(|_| 0.2 * rng.normal() as f32))
                    .collect(),
            ),
        })
        .collect();
    let b = batch(&windows, &cfg, n_cameras, &dev);
    let forward: Vec<f32> = model
        .forward(&b)
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let decode: Vec<f32> = model
        .decode(&b, true)
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let f32s = |t: burn::tensor::Tensor<3>| t.into_data().try_to_vec::<f32>().unwrap_or_default();
    let i64s = |t: burn::tensor::Tensor<2, burn::tensor::Int>| {
        t.into_data()
            .convert::<i64>()
            .try_to_vec::<i64>()
            .unwrap_or_default()
    };
    let bools = |t: burn::tensor::Tensor<2, burn::tensor::Bool>| {
        t.into_data().try_to_vec::<bool>().unwrap_or_default()
    };
    std::fs::create_dir_all(&a.out)?;
    RunDir::save_safetensors(&model, &a.out.join("weights.safetensors"))?;
    let [bn, n, f] = b.features.dims();
    let [_, u, _] = b.decoder_in.dims();
    let doc = serde_json::json!({
        "model": cfg.model,
        "n_cameras": n_cameras,
        "target_mean": t_mean,
        "target_std": t_std,
        "shape": {"batch": bn, "tokens": n, "features": f, "steps": u},
        "steps": b.steps,
        "features": f32s(b.features.clone()),
        "token_pos": i64s(b.token_pos.clone()),
        "token_camera": f32s(b.token_camera.clone()),
        "token_pad": bools(b.token_pad.clone()),
        "decoder_in": f32s(b.decoder_in.clone()),
        "query_pos": i64s(b.query_pos.clone()),
        "query_pad": bools(b.query_pad.clone()),
        "forward": forward,
        "decode": decode,
    });
    std::fs::write(a.out.join("reference.json"), serde_json::to_string(&doc)?)?;
    eprintln!(
        "wrote {}/weights.safetensors and reference.json",
        a.out.display()
    );
    Ok(())
}
