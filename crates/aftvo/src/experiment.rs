//! `aftvo experiment paper` and `aftvo demo` (the pipeline is `aftvo_experiment::paper`).

use crate::args::{DemoArgs, PaperArgs};
use aftvo_experiment::methods::Method;
use aftvo_experiment::paper::{self, Demo, Parts, Plan};
use aftvo_experiment::results::Table;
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
    let mut plan = Plan::new(&a.data, &a.out, &a.config)?;
    if let Some(e) = a.epochs {
        plan.base.train.epochs = e;
    }
    if let Some(s) = a.seed {
        plan.base.train.seed = s;
    }
    plan.parts = Parts::tables(&a.tables, !a.no_degradation, !a.no_ideal)?;
    plan.window_s = a.window_seconds;
    plan.device = a.device.into();
    plan.command = command_line();
    let o = paper::run(&plan)?;
    eprintln!(
        "\nwrote {} ({} result rows; results.csv, results.json, plots) — open it for the tables",
        o.report.display(),
        o.rows.len()
    );
    Ok(())
}

/// `aftvo demo`: generate, train, fuse, compare, report.
pub fn demo(a: &DemoArgs) -> Result<()> {
    let o = paper::demo(&Demo {
        out: a.out.clone(),
        sequences: a.sequences,
        seconds: a.seconds,
        config: a.config.clone(),
        epochs: a.epochs,
        windows_per_epoch: a.windows_per_epoch,
        seed: a.seed,
        command: command_line(),
    })?;
    let get = |m| o.rmse(Table::III, m);
    let (aft, ekf, single) = (
        get(Method::Aft),
        get(Method::Ekf),
        get(Method::SingleCamera),
    );
    eprintln!(
        "\ndone in {:.0} s. Test split, RPE translation RMSE per 0.1 s: AFT-VO {aft:.4} m, EKF {ekf:.4} m, \
         interpolation {:.4} m, single camera (CAM_FRONT) {single:.4} m.",
        o.seconds,
        get(Method::Interpolation),
    );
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
        o.report.display(),
        a.out.display(),
        a.out.display()
    );
    eprintln!(
        "next: `aftvo experiment paper --data {} --out report` runs all three tables (about 10 trainings).",
        a.out.join("data").display()
    );
    Ok(())
}
