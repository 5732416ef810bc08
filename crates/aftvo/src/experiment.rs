//! `aftvo experiment paper` and `aftvo demo` (the pipeline is `aftvo_experiment::paper`).

use crate::args::{DemoArgs, PaperArgs};
use aftvo_experiment::paper::{self, Demo, Parts, Plan};
use anyhow::Result;

fn command_line() -> String {
    let mut a: Vec<String> = std::env::args().collect();
    if let Some(first) = a.first_mut() {
        *first = "aftvo".into();
    }
    a.join(" ")
}

/// `aftvo experiment paper`.
pub fn paper(a: &PaperArgs) -> Result<()> {
    let mut plan = Plan::new(&a.data, &a.out, &a.model.config)?;
    a.model.apply(&mut plan.base);
    plan.parts = Parts::tables(&a.tables, !a.no_degradation, !a.no_ideal)?;
    plan.window_s = a.window_seconds;
    plan.device = a.model.device.into();
    plan.command = command_line();
    plan.seeds = a.seeds.clone();
    let o = paper::run(&plan)?;
    eprintln!(
        "\nwrote {} ({} result rows; results.csv, results.json, plots) — open it for the tables",
        o.report.display(),
        o.rows.len()
    );
    Ok(())
}

/// `demo --images`'s default number of rendered sequences (× 10 s).
const IMAGE_DEMO_SEQUENCES: usize = 36;
/// `demo --images`'s default AFT epochs.
const IMAGE_DEMO_AFT_EPOCHS: usize = 8;
/// `demo --images`'s default MDN-VO epochs per network.
const IMAGE_DEMO_EPOCHS: usize = 6;

/// `aftvo demo`: generate, train, fuse, compare, report.
pub fn demo(a: &DemoArgs) -> Result<()> {
    let d = Demo {
        out: a.out.clone(),
        sequences: a
            .sequences
            .unwrap_or(if a.images { IMAGE_DEMO_SEQUENCES } else { 100 }),
        seconds: a.seconds.unwrap_or(if a.images { 10.0 } else { 30.0 }),
        config: a.config.clone(),
        epochs: a
            .epochs
            .unwrap_or(if a.images { IMAGE_DEMO_AFT_EPOCHS } else { 16 }),
        windows_per_epoch: a.windows_per_epoch,
        seed: a.seed,
        command: command_line(),
    };
    if a.images {
        let mut mdn = crate::mdn::named_config(&a.mdn_config)?;
        mdn.train.epochs = a.mdn_epochs.unwrap_or(IMAGE_DEMO_EPOCHS);
        mdn.model.input = [a.image_size.width, a.image_size.height];
        mdn.validate().map_err(|e| anyhow::anyhow!(e))?;
        let jobs = aftvo_experiment::mdn::default_jobs(mdn.train.micro_batches);
        let (o, eval) = paper::demo_images(
            &d,
            &paper::ImageDemo {
                mdn,
                per_camera: !a.mdn_shared,
                jobs,
                images: a.image_size,
            },
        )?;
        eprintln!("\nMDN-VO on the test split:\n{}", eval.markdown());
        eprintln!("\n{}", paper::demo_summary(&o, &a.out));
        return Ok(());
    }
    let o = paper::demo(&d)?;
    eprintln!("\n{}", paper::demo_summary(&o, &a.out));
    Ok(())
}
