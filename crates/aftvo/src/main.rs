//! `aftvo`: evaluate, plot, simulate, fuse and run experiments on asynchronous multi-camera
//! visual odometry.
//!
//! The binary is thin glue: the clap structs in [`args`], one handler module per command group
//! that converts the arguments, calls the library crates and prints.

mod args;
mod baseline;
mod data;
mod eval;
mod experiment;
mod fusion;
mod mdn;
mod plot;

use args::{
    BaselineCommand, BenchCommand, Cli, Command, EvalCommand, ExperimentCommand, PlotCommand,
    PredictCommand, TrainCommand,
};
use clap::Parser;
use std::process::ExitCode;

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Eval(EvalCommand::Rpe(a)) => eval::rpe(&a),
        Command::Eval(EvalCommand::Ape(a)) => eval::ape(&a),
        Command::Eval(EvalCommand::Kitti(a)) => eval::kitti(&a),
        Command::Eval(EvalCommand::Whole(a)) => eval::whole(&a),
        Command::Plot(PlotCommand::Traj(a)) => plot::traj(&a),
        Command::Plot(PlotCommand::Error(a)) => plot::error(&a),
        Command::Synth(a) => data::synth(&a),
        Command::Dataset(c) => data::dataset(&c),
        Command::Measurements(c) => data::measurements(&c),
        Command::Train(TrainCommand::Aft(a)) => fusion::train_aft(&a),
        Command::Train(TrainCommand::Mdn(a)) => mdn::train(&a),
        Command::Predict(PredictCommand::Mdn(a)) => mdn::predict(&a),
        Command::Fuse(a) => fusion::fuse(&a),
        Command::Baseline(BaselineCommand::Single(a)) => baseline::single(&a),
        Command::Baseline(BaselineCommand::Ekf(a)) => baseline::ekf(&a),
        Command::Baseline(BaselineCommand::Interp(a)) => baseline::interp(&a),
        Command::Baseline(BaselineCommand::Smoother(a)) => baseline::smoother(&a),
        Command::Demo(a) => experiment::demo(&a),
        Command::Experiment(ExperimentCommand::Paper(a)) => experiment::paper(&a),
        Command::Bench(BenchCommand::Mdn(a)) => mdn::bench(&a),
        Command::Bench(BenchCommand::Aft(a)) => fusion::bench(&a),
        Command::ExportReference(a) => fusion::export_reference(&a),
    }
}

/// The flag of a library option name (`gt_rate_hz` → `--gt-rate`), for error messages.
fn flag(name: &str) -> String {
    match name {
        "gt_rate_hz" => "--gt-rate".into(),
        // Configuration fields (`model.n_heads`) keep their TOML names.
        dotted if dotted.contains('.') => dotted.into(),
        other => other
            .split('/')
            .map(|n| format!("--{}", n.replace('_', "-")))
            .collect::<Vec<_>>()
            .join("/"),
    }
}

/// The option a library error names, if it is an invalid option.
fn invalid_option(c: &(dyn std::error::Error + 'static)) -> Option<(String, String)> {
    use aftvo_experiment::ExperimentError;
    if let Some(aftvo_core::Error::InvalidOption { name, reason }) = c.downcast_ref() {
        return Some((name.clone(), reason.clone()));
    }
    if let Some(aftvo_sim::SynthError::InvalidOption { name, reason }) = c.downcast_ref() {
        return Some((name.to_string(), reason.clone()));
    }
    if let Some(ExperimentError::InvalidOption { name, reason }) = c.downcast_ref() {
        return Some((name.to_string(), reason.clone()));
    }
    if let Some(aftvo_data::DataError::Invalid { name, reason }) = c.downcast_ref() {
        return Some((name.clone(), reason.clone()));
    }
    // The libraries' wrappers of a core error are transparent: the core error is not a link
    // of the chain of its own.
    let core = c
        .downcast_ref::<aftvo_nn::NnError>()
        .and_then(|e| match e {
            aftvo_nn::NnError::Core(e) => Some(e),
            _ => None,
        })
        .or_else(|| match c.downcast_ref::<ExperimentError>() {
            Some(ExperimentError::Core(e)) => Some(e),
            _ => None,
        })
        .or_else(|| match c.downcast_ref::<aftvo_sim::SynthError>() {
            Some(aftvo_sim::SynthError::Core(e)) => Some(e),
            _ => None,
        })
        .or_else(|| match c.downcast_ref::<aftvo_data::DataError>() {
            Some(aftvo_data::DataError::Core(e)) => Some(e),
            _ => None,
        });
    if let Some(aftvo_core::Error::InvalidOption { name, reason }) = core {
        return Some((name.clone(), reason.clone()));
    }
    None
}

/// The error as the user reads it: the libraries name their options by field, the CLI by flag.
fn explain(e: &anyhow::Error) -> String {
    let text = format!("{e:#}");
    match e.chain().find_map(invalid_option) {
        Some((name, reason)) => text.replace(
            &format!("{name}: {reason}"),
            &format!("{}: {reason}", flag(&name)),
        ),
        None => text,
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", explain(&e));
            ExitCode::FAILURE
        }
    }
}
