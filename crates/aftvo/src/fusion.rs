//! `aftvo train aft`, `aftvo fuse` and `aftvo export-reference`.

use crate::args::{ExportArgs, FuseArgs, TrainArgs};
use aftvo_core::dataset::Dataset;
use aftvo_core::formats::{Format, write_trajectory};
use aftvo_core::measurement::read_measurements;
use aftvo_experiment::progress::bar;
use aftvo_experiment::runs::{named_config, train_with_progress};
use aftvo_nn::RunDir;
use aftvo_nn::bench::Steps;
use aftvo_nn::fuse::{Fusion, Queries, StreamFuser, StreamOptions, fuse_recorded, stream_jsonl};
use aftvo_nn::host::StepWeights;
use anyhow::{Context, Result, bail};
use std::io::Write;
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
    let devices = match &a.devices {
        Some(list) => aftvo_nn::device::parse_devices(list)?,
        None => vec![aftvo_nn::DeviceKind::from(a.model.device).device()?],
    };
    let run = RunDir::new(out);
    let state = train_with_progress(data, &cfg, &run, a.resume, &devices)?;
    eprintln!(
        "best validation loss {:.5}; run in {} (best.safetensors, metrics.csv, loss.png)",
        state.best_val,
        out.display()
    );
    if let Some(c) = &state.causal_poses {
        eprintln!("{}", c.describe());
    }
    Ok(())
}

/// Fuses one sequence: windows every half window, or one `--lag` after every query; queries
/// beyond `--extrapolate` of the measurements are refused.
fn fuse_one(
    fusion: &Fusion,
    a: &FuseArgs,
    ms: &[aftvo_core::measurement::Measurement],
    queries: Queries,
) -> aftvo_nn::Result<aftvo_core::Trajectory> {
    let mut f =
        StreamFuser::new(fusion, a.window_seconds, queries)?.with_extrapolate(a.extrapolate);
    if let Some(o) = a.pose_output() {
        f = f.with_output(o);
    }
    if let Some(lag) = a.lag {
        f = f.with_lag(lag);
    }
    fuse_recorded(f, ms)
}

/// `-` is stdout.
fn is_stdout(p: &Path) -> bool {
    p.as_os_str() == "-"
}

/// Prints the camera warnings of an input.
fn warn_cameras(
    fusion: &Fusion,
    ms: &[aftvo_core::measurement::Measurement],
    what: &str,
) -> Result<()> {
    for w in fusion.check_cameras(ms, what)?.warnings(what) {
        eprintln!("warning: {w}");
    }
    Ok(())
}

/// A stream `bench aft` times: its JSON key, its look-ahead, the step weights and the decoding
/// of its steps, and what it is called.
struct StreamMode {
    key: &'static str,
    lag: Option<f64>,
    weights: StepWeights,
    steps: Steps,
    label: StreamLabel,
}

/// [`StreamMode`]'s name: its own, or the `aftvo fuse` option it times (named with the decoder
/// it runs on).
enum StreamLabel {
    Named(&'static str),
    Option(&'static str),
}

/// The streams `bench aft` times, in the order they run (the figures depend a little on what
/// ran before them: the 16-bit weights, added last, run last).
const STREAMS: [StreamMode; 7] = {
    use StreamLabel::{Named, Option};
    let (causal, f32, one) = (Some(0.0), StepWeights::F32, Steps::OneAtATime);
    [
        StreamMode {
            key: "stream_causal",
            lag: causal,
            weights: f32,
            steps: one,
            label: Named("causal (a window per query)"),
        },
        StreamMode {
            key: "stream_causal_dense_feed_forward",
            lag: causal,
            weights: f32,
            steps: Steps::Dense,
            label: Named("causal, every feed-forward weight read (the ReLU's zeros' rows too)"),
        },
        StreamMode {
            key: "stream_causal_fixed_point",
            lag: causal,
            weights: f32,
            steps: Steps::FixedPoint,
            label: Option("--fixed-point"),
        },
        StreamMode {
            key: "stream_causal_half",
            lag: causal,
            weights: StepWeights::Half,
            steps: one,
            label: Option("--half-weights"),
        },
        StreamMode {
            key: "stream_causal_int8",
            lag: causal,
            weights: StepWeights::Int8,
            steps: one,
            label: Option("--int8-weights"),
        },
        StreamMode {
            key: "stream_strided",
            lag: None,
            weights: f32,
            steps: one,
            label: Named("windows every half window"),
        },
        StreamMode {
            key: "stream_causal_int16",
            lag: causal,
            weights: StepWeights::Int16,
            steps: one,
            label: Option("--int16-weights"),
        },
    ]
};

/// The order `bench aft` prints [`STREAMS`] in (by key).
const STREAMS_PRINTED: [&str; 7] = [
    "stream_causal",
    "stream_causal_dense_feed_forward",
    "stream_causal_fixed_point",
    "stream_causal_half",
    "stream_causal_int16",
    "stream_causal_int8",
    "stream_strided",
];

/// `aftvo fuse`.
pub fn fuse(a: &FuseArgs) -> Result<()> {
    let dev = aftvo_nn::DeviceKind::from(a.device).device()?;
    let mut fusion = Fusion::load(&RunDir::new(&a.run), &dev)
        .with_context(|| format!("loading the run {}", a.run.display()))?;
    if a.half_weights {
        fusion = fusion.with_step_weights(StepWeights::Half)?;
    } else if a.int8_weights {
        fusion = fusion.with_step_weights(StepWeights::Int8)?;
    } else if a.int16_weights {
        fusion = fusion.with_step_weights(StepWeights::Int16)?;
    }
    if let Some(tol) = a.fixed_point {
        fusion = fusion.with_fixed_point(tol);
    }
    aftvo_nn::fuse::check_window(a.window_seconds, &fusion.cfg)?;
    if a.stream {
        let queries = Queries::parse(&a.queries, None)?;
        // The first window of a process is 2–4× slower than the next (allocations, threads):
        // spent here, before the first measurement is read.
        fusion.warm_up(a.window_seconds)?;
        let stdin = std::io::stdin().lock();
        let mut file;
        let mut stdout;
        let out: &mut dyn Write = if is_stdout(&a.out) {
            stdout = std::io::stdout().lock();
            &mut stdout
        } else {
            file = std::io::BufWriter::new(
                std::fs::File::create(&a.out).map_err(|e| aftvo_core::Error::io(&a.out, e))?,
            );
            &mut file
        };
        let opts = StreamOptions {
            window_s: a.window_seconds,
            lag_s: a.lag,
            poses: a.pose_output(),
            reorder_s: a.reorder,
            extrapolate_s: a.extrapolate,
        };
        let mut shown = 0usize;
        let mut warn = |w: String| {
            shown += 1;
            if shown <= 20 {
                eprintln!("warning: {w}");
            } else if shown == 21 {
                eprintln!("warning: further warnings are counted at the end");
            }
        };
        let label = Path::new("<stdin>");
        let report = stream_jsonl(&fusion, &opts, queries, stdin, out, label, &mut warn)?;
        for w in report.warnings("<stdin>") {
            eprintln!("warning: {w}");
        }
        eprintln!(
            "fused {} measurements into {} poses{}",
            report.measurements,
            report.poses,
            if is_stdout(&a.out) {
                String::new()
            } else {
                format!(" in {}", a.out.display())
            }
        );
        return Ok(());
    }
    if let Some(data) = &a.data {
        if is_stdout(&a.out) {
            bail!("--out - writes one trajectory; with --data give an output folder");
        }
        let ds = Dataset::open(data)?;
        let seqs = ds.load_split(a.split, &[])?;
        std::fs::create_dir_all(&a.out).map_err(|e| aftvo_core::Error::io(&a.out, e))?;
        let b = bar(seqs.len(), "fusing");
        for s in &seqs {
            let what = format!("{}/{}", data.display(), s.entry.name);
            b.suspend(|| warn_cameras(&fusion, &s.measurements, &what))?;
            let queries = Queries::parse(&a.queries, Some(&s.gt))?;
            let t = fuse_one(&fusion, a, &s.measurements, queries)
                .with_context(|| format!("fusing {what}"))?;
            s.write_estimate(&a.out, &t)?;
            b.inc(1);
        }
        b.finish_and_clear();
        eprintln!(
            "wrote the fused trajectories of {} to {}",
            a.split.name(),
            a.out.display()
        );
        report_fixed_point(&fusion);
        return Ok(());
    }
    let Some(path) = &a.measurements else {
        bail!("give --data DIR, --measurements FILE or --stream")
    };
    let ms = read_measurements(path)?;
    let what = path.display().to_string();
    if ms.is_empty() {
        bail!("{what}: the file holds no measurement");
    }
    warn_cameras(&fusion, &ms, &what)?;
    let queries = Queries::parse(&a.queries, None)?;
    let t = fuse_one(&fusion, a, &ms, queries).with_context(|| format!("fusing {what}"))?;
    if is_stdout(&a.out) {
        let text = aftvo_core::formats::write_tum(&t)?;
        std::io::stdout()
            .lock()
            .write_all(text.as_bytes())
            .map_err(|e| aftvo_core::Error::io("<stdout>", e))?;
        eprintln!("fused {} poses", t.len());
        return Ok(());
    }
    write_trajectory(&a.out, &t, Format::Tum)?;
    eprintln!("wrote {} fused poses to {}", t.len(), a.out.display());
    report_fixed_point(&fusion);
    Ok(())
}

/// One line on how the host decoded the paper's autoregressive steps, where it decoded them as
/// a fixed point.
fn report_fixed_point(fusion: &Fusion) {
    let Some(h) = fusion.host.as_ref().filter(|h| h.fixed_point_passes() > 0) else {
        return;
    };
    eprintln!(
        "the autoregressive steps as a fixed point: {} passes, {} steps left to a step at a \
         time (without --fixed-point every step is)",
        h.fixed_point_passes(),
        h.fixed_point_steps_left()
    );
}

/// `aftvo export-reference` (hidden): weights, inputs and burn's outputs for
/// `scripts/torch_crosscheck.py`.
pub fn export_reference(a: &ExportArgs) -> Result<()> {
    if a.mdn {
        let mut cfg = crate::mdn::named_config(&a.config)?;
        cfg.model.dropout = 0.0;
        aftvo_nn::mdn::reference::export_reference(&cfg, a.seed, &a.out)?;
    } else {
        aftvo_nn::reference::export_reference(&named_config(&a.config)?, a.seed, &a.out)?;
    }
    eprintln!(
        "wrote {}/weights.safetensors and reference.json",
        a.out.display()
    );
    Ok(())
}

/// The process's peak resident memory, MiB (Linux: `VmHWM`), if known.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// The share of the feed-forward's second layers' weights a decoding read, as the bench prints
/// it (nothing where it did not run on the host).
fn density_note(density: Option<f64>) -> Option<String> {
    density.map(|d| {
        format!(
            ", reading {:.0} % of the feed-forward's second weights",
            100.0 * d
        )
    })
}

/// `aftvo bench aft`.
pub fn bench(a: &crate::args::BenchAftArgs) -> Result<()> {
    use aftvo_nn::bench::{bench_aft, stream_latency, stream_latency_of};
    let mut cfg = aftvo_experiment::runs::named_config(&a.config)?;
    if let Some(n) = a.micro_batches {
        cfg.train.micro_batches = n;
    }
    cfg.validate()
        .map_err(|reason| aftvo_nn::NnError::Config { path: None, reason })?;
    let dev = aftvo_nn::DeviceKind::from(a.device).device()?;
    let (steps, reps, seconds) = if a.quick {
        (1, 2, a.stream_seconds.min(5.0))
    } else {
        (a.steps.max(1), a.reps.max(1), a.stream_seconds)
    };
    if !(seconds == 0.0 || (seconds > 2.0 * cfg.train.window_s && seconds <= 3600.0)) {
        bail!(
            "--stream-seconds {seconds}: expected 0 (no stream) or more than two windows ({} s) and at most 3600",
            2.0 * cfg.train.window_s
        );
    }
    // A run to stream through is read before the benchmark's minutes, not after.
    let trained = match &a.run {
        Some(run) => Some(
            Fusion::load(&RunDir::new(run), &dev)
                .with_context(|| format!("loading the run {}", run.display()))?,
        ),
        None => None,
    };
    let figures = bench_aft(&cfg, steps, reps, &dev)?;
    let stream = if seconds > 0.0 {
        // A simulated drive of the nuScenes rig, written to a scratch folder and streamed.
        let dir = std::env::temp_dir().join(format!("aftvo-bench-{}", std::process::id()));
        let mut opts =
            aftvo_sim::synth::SynthOptions::new(aftvo_sim::synth::Preset::Nuscenes, 1, seconds, 1);
        opts.split = [1.0, 0.0, 0.0];
        let result = (|| -> Result<_> {
            aftvo_sim::synth::generate(&opts, &dir, &|| {})?;
            let ds = Dataset::open(&dir)?;
            let w = cfg.train.window_s;
            // Through the trained run where one is given, else --config's untrained model.
            let latency = |lag, weights, steps: Steps| -> Result<aftvo_nn::bench::Latency> {
                let Some(trained) = &trained else {
                    return Ok(stream_latency(&ds, &cfg, w, lag, weights, steps, &dev)?);
                };
                let mut fusion = trained.clone();
                if fusion.host.is_some() {
                    fusion = fusion.with_step_weights(weights)?;
                }
                fusion.host = fusion.host.map(|h| steps.apply(h));
                let w = fusion.cfg.train.window_s;
                Ok(stream_latency_of(&fusion, &ds, w, lag)?)
            };
            STREAMS
                .iter()
                .map(|m| Ok((m, latency(m.lag, m.weights, m.steps)?)))
                .collect::<Result<Vec<_>>>()
        })();
        let _ = std::fs::remove_dir_all(&dir);
        Some(result?)
    } else {
        None
    };
    let peak = peak_rss_mib();
    if a.json {
        let mut v = serde_json::to_value(&figures)?;
        if let Some(stream) = &stream {
            for (m, l) in stream {
                v[m.key] = serde_json::to_value(l)?;
            }
            v["stream_seconds"] = seconds.into();
            if let Some(run) = &a.run {
                v["stream_run"] = run.display().to_string().into();
            }
        }
        v["peak_rss_mib"] = peak.into();
        println!("{v}");
        return Ok(());
    }
    let f = &figures;
    println!(
        "AFT d_model {}, {} + {} layers, windows of {} tokens × {} steps, {} features",
        f.d_model, f.layers[0], f.layers[1], f.tokens, f.steps, f.features
    );
    println!(
        "training (batch {} in {} micro-batches, {} steps): {:.1} windows/s ({:.1} ms per step)",
        f.batch_size,
        f.micro_batches,
        f.train_steps,
        f.train_windows_per_s,
        1e3 * f.batch_size as f64 / f.train_windows_per_s
    );
    println!(
        "fusing one window (median of {}): {:.2} ms with the configuration's decoder ({}); the decoder in one pass {:.2} ms as aftvo fuse runs it (on the host on cpu), {:.2} ms in burn; the paper's autoregressive decoder {:.2} ms as aftvo fuse runs it{} ({:.2} ms reading every feed-forward weight, {:.2} ms with --fixed-point{}, {:.2} ms with --half-weights, {:.2} ms with --int16-weights, {:.2} ms with --int8-weights), {:.2} ms with burn's cache, {:.2} ms uncached",
        f.fuse_reps,
        f.fuse_ms,
        if cfg.model.feedback == aftvo_nn::config::Feedback::None {
            "one pass"
        } else {
            "autoregressive"
        },
        f.fuse_one_pass_ms,
        f.fuse_one_pass_burn_ms,
        f.fuse_autoregressive_host_ms,
        density_note(f.feed_forward_density).map_or(String::new(), |n| n
            + " (the rows of the ReLU's nonzero outputs)"),
        f.fuse_autoregressive_host_dense_ms,
        f.fuse_autoregressive_host_fixed_point_ms,
        match f.fixed_point_passes {
            Some(p) => format!(": {p} passes with these untrained weights"),
            None => String::new(),
        },
        f.fuse_autoregressive_host_half_ms,
        f.fuse_autoregressive_host_int16_ms,
        f.fuse_autoregressive_host_int8_ms,
        f.fuse_autoregressive_cached_ms,
        f.fuse_autoregressive_uncached_ms
    );
    if let Some(ms) = f.one_pass_host_decoder_ms {
        println!(
            "the decoder in one pass on the host after the encoder (the memory's keys and values, the layers, the head): {ms:.2} ms"
        );
    }
    println!(
        "matrix products of one window (one-pass decoder): {:.2} GFLOP; a [{} × {}] · [{} × {}] product ran at {:.1} GFLOP/s here, so they alone take {:.1} ms",
        f.window_gflop,
        f.tokens,
        f.d_model,
        f.d_model,
        cfg.model.d_ff,
        f.matmul_gflop_per_s,
        f.window_matmul_ms
    );
    let (m, b) = (&f.machine, &f.bounds);
    println!(
        "this machine in this run: {:.1} GFLOP/s of multiply-adds on {} threads, {:.1} GB/s read from memory ({} MiB), and buffers of a step's weights (reading {:.0} % of the feed-forward's second ones) read at {:.1} GB/s ({:.1} MB of f32), {:.1} ({:.1} MB of half precision) and {:.1} ({:.1} MB of 8-bit integers); so one window takes at least {:.1} ms in one pass, and with the paper's autoregressive decoder a step at a time {:.1} ms in f32, {:.1} ms with --half-weights or --int16-weights (the same bytes), {:.1} ms with --int8-weights: the figures above are {:.2}×, {:.2}×, {:.2}×, {:.2}× and {:.2}× these",
        m.peak_gflop_per_s,
        m.threads,
        m.memory_gb_per_s,
        aftvo_nn::bench::BANDWIDTH_MIB,
        100.0 * b.feed_forward_density,
        b.step_read_gb_per_s[0],
        b.step_mb[0],
        b.step_read_gb_per_s[1],
        b.step_mb[1],
        b.step_read_gb_per_s[2],
        b.step_mb[2],
        b.one_pass_ms,
        b.autoregressive_ms,
        b.autoregressive_half_ms,
        b.autoregressive_int8_ms,
        f.fuse_one_pass_ms / b.one_pass_ms,
        f.fuse_autoregressive_host_ms / b.autoregressive_ms,
        f.fuse_autoregressive_host_half_ms / b.autoregressive_half_ms,
        f.fuse_autoregressive_host_int16_ms / b.autoregressive_half_ms,
        f.fuse_autoregressive_host_int8_ms / b.autoregressive_int8_ms
    );
    println!(
        "encoding one window alone (the encoder's part of each fusing figure): {:.2} ms as aftvo fuse runs it, {:.2} ms in burn; each cached autoregressive step multiplies one row by {:.1} MB of decoder weights ({} steps: {:.2} GB read per window)",
        f.encode_ms,
        f.encode_burn_ms,
        f.decoder_step_mb,
        f.steps,
        f.decoder_step_mb * f.steps as f64 / 1e3
    );
    if let Some(stream) = &stream {
        let feedback = trained
            .as_ref()
            .map_or(cfg.model.feedback, |f| f.cfg.model.feedback);
        let one_pass = feedback == aftvo_nn::config::Feedback::None;
        let name = |m: &StreamMode| match m.label {
            StreamLabel::Named(name) => name.to_string(),
            StreamLabel::Option(flag) if one_pass => {
                format!("causal, {flag} (no feedback: the same decoder)")
            }
            StreamLabel::Option(flag) if m.steps == Steps::FixedPoint => format!(
                "causal, {flag} ({})",
                if a.run.is_some() {
                    "the run's weights"
                } else {
                    "untrained weights"
                }
            ),
            StreamLabel::Option(flag) => format!("causal, {flag}"),
        };
        if let Some(run) = &a.run {
            println!(
                "streaming through the run {} (its weights and window)",
                run.display()
            );
        }
        for key in STREAMS_PRINTED {
            let Some((m, l)) = stream.iter().find(|(m, _)| m.key == key) else {
                continue;
            };
            let name = name(m);
            println!(
                "streaming {seconds} s, {name}: per measurement p50 {:.3} ms, p99 {:.2} ms, max {:.2} ms; {} of {} measurements decided poses (median {:.2} ms){}",
                l.p50_ms,
                l.p99_ms,
                l.max_ms,
                l.deciding,
                l.pushes,
                l.deciding_p50_ms,
                density_note(l.feed_forward_density).unwrap_or_default()
            );
        }
    }
    if let Some(p) = peak {
        println!("peak resident memory {p:.0} MiB");
    }
    Ok(())
}
