//! `aftvo train mdn`, `aftvo predict mdn`.

use crate::args::{BenchMdnArgs, PredictMdnArgs, TrainMdnArgs};
use aftvo_core::dataset::Dataset;
use aftvo_core::measurement::format_measurements;
use aftvo_data::image::decode_rgb;
use aftvo_experiment::mdn::MdnNetworks;
use aftvo_nn::mdn::MdnConfig;
use aftvo_nn::mdn::predict::MdnStream;
use aftvo_nn::mdn::train::MdnRun;
use anyhow::{Context, Result, bail};
use std::io::Write;

/// The named MDN-VO configuration or a TOML file (missing keys take the small values).
pub fn named_config(name: &str) -> Result<MdnConfig> {
    Ok(match name {
        "small" => MdnConfig::small(),
        "paper" => MdnConfig::paper(),
        "camera" => MdnConfig::per_camera(),
        "flow" => MdnConfig::flow(),
        path => {
            let text = std::fs::read_to_string(path).with_context(|| {
                format!("{path}: not `small`, `paper`, `camera`, `flow` or a readable TOML file")
            })?;
            MdnConfig::from_toml(&text).map_err(|e| anyhow::anyhow!("{path}: {e}"))?
        }
    })
}

/// `aftvo train mdn`.
pub fn train(a: &TrainMdnArgs) -> Result<()> {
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
    cfg.validate().map_err(|e| anyhow::anyhow!(e))?;
    if a.print_config {
        print!("{}", cfg.to_toml());
        return Ok(());
    }
    let (Some(out), Some(data)) = (&a.out, &a.data) else {
        bail!("--data and --out are required")
    };
    let devices = match &a.devices {
        Some(list) => aftvo_nn::device::parse_devices(list)?,
        None => vec![aftvo_nn::DeviceKind::from(a.device).device()?],
    };
    if a.per_camera {
        let cameras = aftvo_experiment::mdn::train_per_camera(
            data,
            &cfg,
            out,
            a.resume,
            a.init.as_deref(),
            &devices,
            a.jobs.map_or_else(
                || aftvo_experiment::mdn::default_jobs(cfg.train.micro_batches.max(devices.len())),
                usize::from,
            ),
        )?;
        eprintln!(
            "{} networks in {}; next: aftvo predict mdn --run {} --data {} --out DIR",
            cameras.len(),
            out.display(),
            out.display(),
            data.display()
        );
        return Ok(());
    }
    let run = MdnRun::new(out);
    let state = aftvo_experiment::mdn::train_mdn_with_progress(
        data,
        &cfg,
        &run,
        a.resume,
        a.init.as_deref(),
        &devices,
    )?;
    eprintln!(
        "best validation NLL {:.4}; run in {} (best.safetensors, metrics.csv); next: aftvo predict mdn --run {} --data {} --out DIR",
        state.best_val,
        out.display(),
        out.display(),
        data.display()
    );
    Ok(())
}

/// `aftvo predict mdn`.
pub fn predict(a: &PredictMdnArgs) -> Result<()> {
    let dev = aftvo_nn::DeviceKind::from(a.device).device()?;
    let nets = MdnNetworks::load(&a.run, &dev)?;
    if let Some(seq) = &a.stream {
        return stream(a, &nets, seq, &dev);
    }
    let runs: Vec<String> = a.run.iter().map(|r| r.display().to_string()).collect();
    let s = aftvo_experiment::mdn::predict_dataset(&nets, &a.data, a.split, &a.out, &dev)
        .with_context(|| format!("predicting {} with {}", a.data.display(), runs.join(", ")))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(());
    }
    println!(
        "{} sequences, {} measurements → {} ({:.1} frame pairs/s)",
        s.sequences,
        s.measurements,
        s.out.display(),
        s.pairs_per_s
    );
    if let Some(e) = &s.eval {
        println!(
            "\nMDN-VO on the {} split:\n\n{}",
            s.eval_split.name(),
            e.markdown()
        );
        println!(
            "(errors: RMSE of the per-pair relative-motion error, camera frame; NLL in standardised units; written to {}/mdn_eval.json)",
            s.out.display()
        );
    }
    Ok(())
}

/// `--stream SEQUENCE`: every camera's frames merged in time order through one MdnStream per
/// camera, each Measurement written (and flushed) as it is made.
fn stream(a: &PredictMdnArgs, nets: &MdnNetworks, seq: &str, dev: &aftvo_nn::Device) -> Result<()> {
    let ds = Dataset::open(&a.data)?;
    let root = ds.image_root();
    let cameras = nets.cameras();
    let mut frames = Vec::new();
    for cam in &cameras {
        for (i, f) in ds.frames(seq, cam)?.into_iter().enumerate() {
            frames.push((f.t, cam.clone(), i, f.image));
        }
    }
    frames.sort_by(|x, y| (x.0, &x.1).cmp(&(y.0, &y.1)));
    // Each camera's stream, its network and that network's input size.
    let mut streams: Vec<(String, MdnStream, [u32; 2])> = Vec::new();
    for c in &cameras {
        let net = nets.for_camera(c).expect("a camera of the networks");
        streams.push((
            c.clone(),
            MdnStream::new(&net.model, &net.cfg, c, dev)?,
            net.cfg.model.input,
        ));
    }
    let mut out: Box<dyn Write> = if a.out.as_os_str() == "-" {
        Box::new(std::io::stdout().lock())
    } else {
        Box::new(std::io::BufWriter::new(
            std::fs::File::create(&a.out).with_context(|| a.out.display().to_string())?,
        ))
    };
    for (t, cam, i, image) in frames {
        let img = decode_rgb(&root.join(&image), &format!("{seq} {cam} frame {i}"))?;
        let (_, s, [w, h]) = streams
            .iter_mut()
            .find(|(c, _, _)| c == &cam)
            .expect("camera of the run");
        if let Some(m) = s.push(t, img.resize(*w, *h).rgb)? {
            out.write_all(format_measurements(&[m]).as_bytes())?;
            out.flush()?;
        }
    }
    Ok(())
}

/// `aftvo bench mdn`.
pub fn bench(a: &BenchMdnArgs) -> Result<()> {
    let cfg = named_config(&a.config)?;
    let dev = aftvo_nn::DeviceKind::from(a.device).device()?;
    let t = aftvo_nn::mdn::reference::throughput(&cfg, a.steps.max(1), a.pairs.max(1), &dev)?;
    if a.json {
        println!("{}", serde_json::to_string(&t)?);
    } else {
        let [w, h] = cfg.model.input;
        println!(
            "MDN-VO {w}×{h}, width ×{}, batch {} × {} pairs: training {:.1} pairs/s, prediction {:.1} pairs/s",
            cfg.model.width,
            cfg.train.batch_size,
            cfg.train.clip_len,
            t.train_pairs_per_s,
            t.predict_pairs_per_s
        );
        if let (Some(burn), Some(copy)) = (t.predict_burn_pairs_per_s, t.host_copy_ms) {
            println!(
                "  prediction on the host {:.1} pairs/s, by burn's forward pass {burn:.1} ({:.2}×); the host's copy of the weights {copy:.1} ms",
                t.predict_pairs_per_s,
                t.predict_pairs_per_s / burn
            );
            if let Some(b) = &t.stream_frame_burn {
                println!(
                    "  streaming one camera frame by frame: p50 {:.2} ms, p99 {:.2} ms on the host; p50 {:.2} ms, p99 {:.2} ms by burn",
                    t.stream_frame.p50_ms, t.stream_frame.p99_ms, b.p50_ms, b.p99_ms
                );
            }
            println!("  the host's convolutions, 32 pairs on one thread (best of 5):");
            for l in &t.host_layers {
                let mark = |what: &str| if l.used == what { " (used)" } else { "" };
                let direct = l.direct_ms.map_or("—".to_string(), |d| {
                    format!("{d:.3} ms{}", mark("direct"))
                });
                let taps = l.taps_ms.map_or(String::new(), |d| {
                    format!(", per tap {d:.3} ms{}", mark("taps"))
                });
                let wino = l.winograd_ms.map_or(String::new(), |d| {
                    format!(", Winograd {d:.3} ms{}", mark("winograd"))
                });
                println!(
                    "    {:<8} {:>7} weights: im2col + gemm {:.3} ms{}, direct {direct}{taps}{wino}",
                    l.layer,
                    l.weights,
                    l.gemm_ms,
                    mark("gemm"),
                );
            }
        }
        if !t.train_layers.is_empty() {
            let (f, b): (f64, f64) = t.train_layers.iter().fold((0.0, 0.0), |(f, b), l| {
                (f + l.forward_ms, b + l.backward_ms)
            });
            println!(
                "  the host's training passes, a micro-batch of {} pairs on one thread (best of 3): forward {f:.1} ms, backward {b:.1} ms",
                t.train_layer_pairs
            );
            for (i, l) in t.train_layers.iter().enumerate() {
                // Training takes the first layer's weight gradient from the direct kernel where
                // it computes it (no input gradient there), every other one from im2col.
                let used = if i == 0 { "used" } else { "not used" };
                let direct = l
                    .weight_grad_direct_ms
                    .map_or(String::new(), |d| format!(", direct {d:.3} ms ({used})"));
                println!(
                    "    {:<8} forward {:7.3} ms, backward {:7.3} ms; dW alone: {} {:.3} ms{direct}",
                    l.layer, l.forward_ms, l.backward_ms, l.weight_grad_by, l.weight_grad_ms
                );
            }
        }
    }
    Ok(())
}
