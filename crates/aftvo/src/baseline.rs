//! `aftvo baseline single|ekf|interp`: the classical baselines over a dataset's measurements.

use aftvo_core::Trajectory;
use aftvo_core::dataset::{Dataset, SequenceData, Split};
use aftvo_core::formats::{Format, write_trajectory};
use aftvo_filter::ekf::{EkfConfig, run_ekf};
use aftvo_filter::interp::interpolation_fusion;
use aftvo_filter::single::single_camera;
use aftvo_filter::tune::{Grid, GridPoint, TuneSequence, grid_search};
use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

/// A progress bar with the project's look.
pub fn bar(len: usize, what: &str) -> ProgressBar {
    let b = ProgressBar::new(len as u64);
    b.set_style(
        ProgressStyle::with_template(&format!(
            "{what} [{{bar:30}}] {{pos}}/{{len}} · {{elapsed}} (eta {{eta}})"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    b
}

/// Loads every sequence of a split, keeping only the measurements of `cameras` (all when empty).
pub fn load_split(ds: &Dataset, split: Split, cameras: &[String]) -> Result<Vec<SequenceData>> {
    let entries: Vec<_> = ds.entries(Some(split)).cloned().collect();
    if entries.is_empty() {
        bail!("{}: no {} sequence", ds.dir.display(), split.name());
    }
    entries
        .iter()
        .map(|e| {
            let mut s = ds.load(e)?;
            if !cameras.is_empty() {
                for c in cameras {
                    if !s.meta.cameras.iter().any(|k| &k.name == c) {
                        bail!(
                            "{}: no camera {c:?} (it has {})",
                            e.name,
                            camera_names(&s).join(", ")
                        );
                    }
                }
                s.measurements.retain(|m| cameras.contains(&m.camera));
            }
            Ok(s)
        })
        .collect()
}

fn camera_names(s: &SequenceData) -> Vec<String> {
    s.meta.cameras.iter().map(|c| c.name.clone()).collect()
}

/// The ground-truth stamps of a sequence (the query times of every method), µs.
pub fn queries(s: &SequenceData) -> Vec<i64> {
    s.gt.stamps_us().unwrap_or_default()
}

/// The EKF's trajectory of a sequence.
pub fn ekf_trajectory(s: &SequenceData, cfg: &EkfConfig) -> Result<Trajectory> {
    let ex = aftvo_filter::extrinsics(&s.meta);
    let (t, _) = run_ekf(&s.measurements, &ex, &queries(s), cfg)
        .with_context(|| format!("EKF on {}", s.entry.name))?;
    Ok(t)
}

/// The interpolation fusion's trajectory of a sequence.
pub fn interp_trajectory(s: &SequenceData) -> Result<Trajectory> {
    let ex = aftvo_filter::extrinsics(&s.meta);
    interpolation_fusion(&s.measurements, &ex, &queries(s))
        .with_context(|| format!("interpolation fusion on {}", s.entry.name))
}

/// One camera's dead-reckoned trajectory of a sequence (`None` without its measurements).
pub fn single_trajectory(s: &SequenceData, camera: &str) -> Result<Option<Trajectory>> {
    let Some(cam) = s.meta.cameras.iter().find(|c| c.name == camera) else {
        bail!(
            "{}: no camera {camera:?} (it has {})",
            s.entry.name,
            camera_names(s).join(", ")
        );
    };
    Ok(single_camera(
        &s.measurements,
        camera,
        &cam.pose(),
        &queries(s),
    ))
}

/// Grid-searches the EKF's process noise on `seqs`; writes `tuning.csv` and `ekf.toml` into
/// `out` and returns the best configuration with every point.
pub fn tune_ekf(
    seqs: &[SequenceData],
    grid: &Grid,
    out: &Path,
) -> Result<(EkfConfig, Vec<GridPoint>)> {
    let tune: Vec<TuneSequence> = seqs
        .iter()
        .map(|s| TuneSequence {
            measurements: s.measurements.clone(),
            extrinsics: aftvo_filter::extrinsics(&s.meta),
            gt: s.gt.clone(),
        })
        .collect();
    let configs = grid.configs(&EkfConfig::default());
    let b = bar(configs.len(), "EKF grid search");
    let points = grid_search(&tune, grid, &EkfConfig::default(), &|| b.inc(1))?;
    b.finish_and_clear();
    let best = points
        .first()
        .map(|p| p.config)
        .context("the grid is empty")?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut csv = String::from("q_linear,q_angular,stamp,gate,rpe_rmse_m,pairs\n");
    for p in &points {
        csv += &format!(
            "{},{},{},{},{:.6},{}\n",
            p.config.q_linear,
            p.config.q_angular,
            p.config.stamp.name(),
            p.config.gate,
            p.rmse,
            p.pairs
        );
    }
    aftvo_core::formats::write_atomic(&out.join("tuning.csv"), csv.as_bytes())?;
    let text = format!(
        "# EKF chosen by grid search ({} configurations) on {} sequences: RPE {:.5} m\n{}",
        points.len(),
        seqs.len(),
        points[0].rmse,
        best.to_toml()
    );
    aftvo_core::formats::write_atomic(&out.join("ekf.toml"), text.as_bytes())?;
    Ok((best, points))
}

/// Writes `<out>/<sequence>.tum`.
pub fn write_sequence_trajectory(out: &Path, s: &SequenceData, t: &Trajectory) -> Result<()> {
    let mut t = t.clone();
    t.name = s.entry.name.clone();
    write_trajectory(&out.join(format!("{}.tum", s.entry.name)), &t, Format::Tum)?;
    Ok(())
}

/// Options shared by the baselines.
#[derive(Args, Debug)]
pub struct CommonArgs {
    /// Dataset directory.
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Split whose sequences are estimated.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Output folder: DIR/<sequence>.tum, at the ground-truth stamps.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// `aftvo baseline single`.
#[derive(Args, Debug)]
pub struct SingleArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Camera whose measurements are dead-reckoned.
    #[arg(long)]
    pub camera: String,
}

/// `aftvo baseline ekf`.
#[derive(Args, Debug)]
pub struct EkfArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Cameras fused, comma-separated (default all).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<String>,
    /// A TOML file of the filter (q_linear, q_angular, stamp, gate, r_scale); without it the
    /// process noise is grid-searched on --tune-split and the choice saved to OUT/ekf.toml.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Split the grid search runs on.
    #[arg(long, default_value = "train")]
    pub tune_split: String,
}

/// `aftvo baseline interp`.
#[derive(Args, Debug)]
pub struct InterpArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Cameras fused, comma-separated (default all).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<String>,
}

fn open(c: &CommonArgs) -> Result<(Dataset, Split)> {
    let ds = Dataset::open(&c.data)?;
    let split: Split = c.split.parse().map_err(anyhow::Error::msg)?;
    std::fs::create_dir_all(&c.out).with_context(|| format!("creating {}", c.out.display()))?;
    Ok((ds, split))
}

/// `aftvo baseline single`.
pub fn single(a: &SingleArgs) -> Result<()> {
    let (ds, split) = open(&a.common)?;
    let seqs = load_split(&ds, split, &[])?;
    let mut n = 0;
    for s in &seqs {
        if let Some(t) = single_trajectory(s, &a.camera)? {
            write_sequence_trajectory(&a.common.out, s, &t)?;
            n += 1;
        }
    }
    eprintln!(
        "wrote {n} {} trajectories of {} to {}",
        split.name(),
        a.camera,
        a.common.out.display()
    );
    Ok(())
}

/// `aftvo baseline ekf`.
pub fn ekf(a: &EkfArgs) -> Result<()> {
    let (ds, split) = open(&a.common)?;
    let cfg = match &a.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            EkfConfig::from_toml(&text).with_context(|| path.display().to_string())?
        }
        None => {
            let tune_split: Split = a.tune_split.parse().map_err(anyhow::Error::msg)?;
            let seqs = load_split(&ds, tune_split, &a.cameras)?;
            let (best, points) = tune_ekf(&seqs, &Grid::default(), &a.common.out)?;
            eprintln!(
                "EKF grid search on {} {} sequences: best of {} is q_linear {} m²/s³, q_angular {} rad²/s³, \
                 stamp {}, gate {} (RPE {:.5} m); saved to {}",
                seqs.len(),
                tune_split.name(),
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
    let seqs = load_split(&ds, split, &a.cameras)?;
    for s in &seqs {
        write_sequence_trajectory(&a.common.out, s, &ekf_trajectory(s, &cfg)?)?;
    }
    eprintln!(
        "wrote {} {} EKF trajectories to {}",
        seqs.len(),
        split.name(),
        a.common.out.display()
    );
    Ok(())
}

/// `aftvo baseline interp`.
pub fn interp(a: &InterpArgs) -> Result<()> {
    let (ds, split) = open(&a.common)?;
    let seqs = load_split(&ds, split, &a.cameras)?;
    for s in &seqs {
        write_sequence_trajectory(&a.common.out, s, &interp_trajectory(s)?)?;
    }
    eprintln!(
        "wrote {} {} interpolation-fusion trajectories to {}",
        seqs.len(),
        split.name(),
        a.common.out.display()
    );
    Ok(())
}
