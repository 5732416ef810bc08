//! `aftvo train aft`, `aftvo fuse` and `aftvo export-reference`.

use crate::args::{ExportArgs, FuseArgs, TrainArgs};
use aftvo_core::dataset::Dataset;
use aftvo_core::formats::{Format, write_trajectory};
use aftvo_core::measurement::read_measurements;
use aftvo_experiment::progress::bar;
use aftvo_experiment::runs::{named_config, train_with_progress};
use aftvo_nn::RunDir;
use aftvo_nn::fuse::{Fusion, Queries, fuse_sequence, fuse_sequence_lagged, stream_jsonl};
use anyhow::{Result, bail};
use std::path::Path;

/// `aftvo train aft`.
pub fn train_aft(a: &TrainArgs) -> Result<()> {
    let mut cfg = a.model.resolve()?;
    if !a.cameras.is_empty() {
        cfg.train.cameras = a.cameras.clone();
    }
    if a.print_config {
        print!("{}", cfg.to_toml());
        return Ok(());
    }
    let (Some(out), Some(data)) = (&a.out, &a.data) else {
        bail!("--data and --out are required")
    };
    let dev = aftvo_nn::DeviceKind::from(a.model.device).device()?;
    let run = RunDir::new(out);
    let state = train_with_progress(data, &cfg, &run, a.resume, &dev)?;
    eprintln!(
        "best validation loss {:.5}; run in {} (best.safetensors, metrics.csv, loss.png)",
        state.best_val,
        out.display()
    );
    Ok(())
}

/// Fuses one sequence: windows every half window, or one `--lag` after every query.
fn fuse_one(
    fusion: &Fusion,
    a: &FuseArgs,
    ms: &[aftvo_core::measurement::Measurement],
    queries: Queries,
) -> aftvo_core::Trajectory {
    match a.lag {
        Some(lag) => fuse_sequence_lagged(fusion, ms, queries, a.window_seconds, lag),
        None => fuse_sequence(fusion, ms, queries, a.window_seconds),
    }
}

/// `aftvo fuse`.
pub fn fuse(a: &FuseArgs) -> Result<()> {
    let dev = aftvo_nn::DeviceKind::from(a.device).device()?;
    let fusion = Fusion::load(&RunDir::new(&a.run), &dev)?;
    if a.stream {
        let queries = Queries::parse(&a.queries, None)?;
        let stdin = std::io::stdin().lock();
        let mut out = std::io::stdout().lock();
        stream_jsonl(
            &fusion,
            a.window_seconds,
            a.lag,
            queries,
            stdin,
            &mut out,
            Path::new("<stdin>"),
        )?;
        return Ok(());
    }
    if let Some(data) = &a.data {
        let ds = Dataset::open(data)?;
        let seqs = ds.load_split(a.split, &[])?;
        std::fs::create_dir_all(&a.out).map_err(|e| aftvo_core::Error::io(&a.out, e))?;
        let b = bar(seqs.len(), "fusing");
        for s in &seqs {
            fusion.check_cameras(&s.measurements, &s.entry.name)?;
            let queries = Queries::parse(&a.queries, Some(&s.gt))?;
            s.write_estimate(&a.out, &fuse_one(&fusion, a, &s.measurements, queries))?;
            b.inc(1);
        }
        b.finish_and_clear();
        eprintln!(
            "wrote the fused trajectories of {} to {}",
            a.split.name(),
            a.out.display()
        );
        return Ok(());
    }
    let Some(path) = &a.measurements else {
        bail!("give --data DIR, --measurements FILE or --stream")
    };
    let ms = read_measurements(path)?;
    fusion.check_cameras(&ms, &path.display().to_string())?;
    let queries = Queries::parse(&a.queries, None)?;
    let t = fuse_one(&fusion, a, &ms, queries);
    write_trajectory(&a.out, &t, Format::Tum)?;
    eprintln!("wrote {} fused poses to {}", t.len(), a.out.display());
    Ok(())
}

/// `aftvo export-reference` (hidden): weights, inputs and burn's outputs for
/// `scripts/torch_crosscheck.py`.
pub fn export_reference(a: &ExportArgs) -> Result<()> {
    aftvo_nn::reference::export_reference(&named_config(&a.config)?, a.seed, &a.out)?;
    eprintln!(
        "wrote {}/weights.safetensors and reference.json",
        a.out.display()
    );
    Ok(())
}
