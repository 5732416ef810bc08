//! `aftvo`: evaluate, plot and (in later stages) fuse asynchronous multi-camera visual odometry.
//!
//! The binary is thin glue: argument parsing and printing here, the work in the library crates.

mod baseline;
mod data;
mod eval;
mod experiment;
mod nn_cli;
mod plot;

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

/// Asynchronous multi-camera visual odometry: evaluation, plots and fusion.
///
/// Metrics follow the evo toolkit's definitions exactly (`evo_rpe`, `evo_ape`), so numbers can be
/// cross-checked with tools you trust. Trajectory files may be TUM (`t x y z qx qy qz qw`), KITTI
/// (12 numbers per line, optional times file) or EuRoC CSV; the format is detected from the
/// content unless given.
#[derive(Parser, Debug)]
#[command(name = "aftvo", version, about, long_about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Evaluate an estimated trajectory against ground truth (RPE, APE, KITTI metric).
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Plot trajectories (top view) or their errors over time, as PNG or SVG.
    #[command(subcommand)]
    Plot(PlotCommand),
    /// Generate a synthetic asynchronous multi-camera dataset (the built-in benchmark).
    ///
    /// Example: aftvo synth --preset nuscenes --sequences 100 --seconds 20 --seed 1 --out data/nusc
    Synth(data::SynthArgs),
    /// Inspect or assemble dataset directories.
    #[command(subcommand)]
    Dataset(data::DatasetCommand),
    /// Make and combine Measurement files (JSON Lines), e.g. from any VO system's trajectory.
    #[command(subcommand)]
    Measurements(data::MeasurementsCommand),
    /// Train a fusion model.
    #[command(subcommand)]
    Train(TrainCommand),
    /// Fuse measurements with a trained AFT into body trajectories (TUM), offline or streaming.
    ///
    /// Example: aftvo fuse --run runs/small --data data/nusc --split test --out fused/
    Fuse(nn_cli::FuseArgs),
    /// Generate a benchmark, train the AFT, run the baselines, write a report (≈ 5 min on 2 cores).
    ///
    /// Writes demo-out/REPORT.md (the paper's Table III analogue: single camera, EKF,
    /// interpolation and AFT-VO per condition), trajectory plots per condition, results.csv/json,
    /// every trajectory, the trained run and the EKF's tuning. Rerunning reuses what is done.
    Demo(experiment::DemoArgs),
    /// Reproduce the paper's experiments on a dataset.
    #[command(subcommand)]
    Experiment(ExperimentCommand),
    /// Baselines that fuse (or do not fuse) the same measurements.
    #[command(subcommand)]
    Baseline(BaselineCommand),
    /// Write a model's weights, fixed inputs and outputs for scripts/torch_crosscheck.py.
    #[command(hide = true)]
    ExportReference(nn_cli::ExportArgs),
}

#[derive(Subcommand, Debug)]
enum TrainCommand {
    /// The Asynchronous Fusion Transformer.
    ///
    /// Example: aftvo train aft --data data/nusc --config small --out runs/small
    Aft(nn_cli::TrainArgs),
}

#[derive(Subcommand, Debug)]
enum ExperimentCommand {
    /// Tables I–III of the paper (camera sets, module ablations, conditions vs baselines), plus
    /// test-time camera loss and the `ideal` preset, as REPORT/REPORT.md with CSV, JSON and plots.
    ///
    /// Trains about ten AFT variants (reused or resumed when the report folder already holds
    /// them), tunes the EKF on the train split, and evaluates every method on the test split with
    /// evo's RPE (translation, delta 1 query).
    Paper(experiment::PaperArgs),
}

#[derive(Subcommand, Debug)]
enum BaselineCommand {
    /// One camera's measurements, dead-reckoned in the body frame, read at the ground-truth stamps.
    ///
    /// The paper's MDN-VO row when the measurements come from MDN-VO.
    Single(baseline::SingleArgs),
    /// Extended Kalman filter (pose + body twist, constant velocity) fusing every camera asynchronously.
    ///
    /// Each measurement becomes a body-frame twist over [t_prev, t] (through the camera's
    /// extrinsics, covariance from the mixture's moments) and is applied in time order whatever
    /// camera it comes from; late arrivals rewind and replay. Without --config the process noise
    /// is grid-searched on the train split (98 filters, by RPE) and the choice written to
    /// OUT/ekf.toml with every point in OUT/tuning.csv.
    Ekf(baseline::EkfArgs),
    /// Interpolation fusion: every camera interpolated to the query times, inverse-variance averaged.
    ///
    /// The synchronising approach the paper contrasts with; it uses frames after each query.
    Interp(baseline::InterpArgs),
}

#[derive(Subcommand, Debug)]
enum EvalCommand {
    /// Relative pose error (drift over a delta), as `evo_rpe`.
    ///
    /// Example: aftvo eval rpe --gt KITTI_00_gt.txt --est KITTI_00_ORB.txt --delta 1
    Rpe(RpeArgs),
    /// Absolute pose error (global consistency, usually after alignment), as `evo_ape`.
    ///
    /// Example: aftvo eval ape --gt gt.tum --est est.tum --align se3
    Ape(ApeArgs),
    /// KITTI odometry benchmark metric: translational (%) and rotational (deg/100 m) error over
    /// segments of 100…800 m.
    Kitti(KittiArgs),
}

#[derive(Subcommand, Debug)]
enum PlotCommand {
    /// Top view of the ground truth and one or more estimates (equal axes, metres).
    Traj(PlotTrajArgs),
    /// Error of one or more estimates over time (or pose index).
    Error(PlotErrorArgs),
}

/// File format of a trajectory.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum FormatArg {
    /// `t tx ty tz qx qy qz qw` (seconds, metres)
    Tum,
    /// 12 numbers per line, row-major 3×4 `[R|t]`; timestamps from a separate times file
    Kitti,
    /// EuRoC CSV: `t[ns],x,y,z,qw,qx,qy,qz,…`
    Euroc,
}

/// Alignment of the estimate to the ground truth.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum AlignArg {
    /// no alignment
    None,
    /// rigid Umeyama alignment (evo -a)
    Se3,
    /// similarity Umeyama alignment, rotation + translation + scale (evo -as)
    Sim3,
    /// scale correction only (evo -s)
    Scale,
    /// move the first estimated pose onto the first ground-truth pose (evo --align_origin)
    Origin,
}

/// What to measure of the error pose.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum RelationArg {
    /// translation part, m
    Trans,
    /// rotation angle, degrees
    RotDeg,
    /// rotation angle, radians
    RotRad,
    /// ‖R − I‖_F of the rotation part
    RotPart,
    /// ‖E − I‖_F of the whole 4×4 error
    Full,
    /// difference of travelled straight-line distances, m
    PointDistance,
    /// point distance error in % of the reference distance (RPE only)
    PointDistanceErrorRatio,
}

/// Unit of the RPE delta.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum DeltaUnitArg {
    /// pose index steps
    Frames,
    /// metres of travelled path
    M,
    /// degrees of accumulated rotation
    Deg,
    /// radians of accumulated rotation
    Rad,
}

/// The two trajectories to compare and how to read and associate them.
#[derive(Args, Debug, Clone)]
pub struct PairArgs {
    /// Ground-truth (reference) trajectory file.
    #[arg(long, value_name = "FILE")]
    pub gt: PathBuf,
    /// Estimated trajectory file.
    #[arg(long, value_name = "FILE")]
    pub est: PathBuf,
    #[command(flatten)]
    pub read: ReadArgs,
    #[command(flatten)]
    pub assoc: AssocArgs,
}

/// How to read trajectory files.
#[derive(Args, Debug, Clone)]
pub struct ReadArgs {
    /// Format of both files (detected from the content if omitted).
    #[arg(long, value_enum, conflicts_with_all = ["gt_format", "est_format"])]
    pub format: Option<FormatArg>,
    /// Format of the ground-truth file.
    #[arg(long, value_enum)]
    pub gt_format: Option<FormatArg>,
    /// Format of the estimate file(s).
    #[arg(long, value_enum)]
    pub est_format: Option<FormatArg>,
    /// Timestamps (seconds, one per line) for a ground truth without them (KITTI).
    #[arg(long, value_name = "FILE")]
    pub gt_times: Option<PathBuf>,
    /// Timestamps (seconds, one per line) for an estimate without them (KITTI).
    #[arg(long, value_name = "FILE")]
    pub est_times: Option<PathBuf>,
}

/// Association and alignment options.
#[derive(Args, Debug, Clone)]
pub struct AssocArgs {
    /// Alignment of the estimate to the ground truth before the metric.
    #[arg(long, value_enum, default_value = "none")]
    pub align: AlignArg,
    /// Use only the first N poses to compute the alignment (default: all).
    #[arg(long, value_name = "N")]
    pub n_to_align: Option<usize>,
    /// Largest time difference (s) for associating poses by timestamp (when both have them).
    #[arg(long, default_value_t = 0.01, value_name = "S")]
    pub max_diff: f64,
    /// Time offset (s) added to the estimate's timestamps before association.
    #[arg(
        long,
        default_value_t = 0.0,
        allow_negative_numbers = true,
        value_name = "S"
    )]
    pub offset: f64,
}

#[derive(Args, Debug)]
pub struct RpeArgs {
    #[command(flatten)]
    pub pair: PairArgs,
    /// What to measure of the relative error pose.
    #[arg(long, value_enum, default_value = "trans")]
    pub relation: RelationArg,
    /// Distance between the two poses of a pair (see --delta-unit).
    #[arg(long, default_value_t = 1.0)]
    pub delta: f64,
    /// Unit of --delta.
    #[arg(long, value_enum, default_value = "frames")]
    pub delta_unit: DeltaUnitArg,
    /// Relative tolerance of delta in --all-pairs mode with m/deg/rad units.
    #[arg(long, default_value_t = 0.1)]
    pub delta_tol: f64,
    /// Let every pose start a pair (instead of consecutive, non-overlapping pairs).
    #[arg(long)]
    pub all_pairs: bool,
    /// Choose the pose pairs on the ground truth instead of the estimate.
    #[arg(long)]
    pub pairs_from_reference: bool,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct ApeArgs {
    #[command(flatten)]
    pub pair: PairArgs,
    /// What to measure of the absolute error pose.
    #[arg(long, value_enum, default_value = "trans")]
    pub relation: RelationArg,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct KittiArgs {
    #[command(flatten)]
    pub pair: PairArgs,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Plane of a top-view plot.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum PlaneArg {
    /// the two axes along which the ground truth extends most
    Auto,
    /// x right, y up (TUM, EuRoC, vehicle body frames: z up)
    Xy,
    /// x right, z up (KITTI camera frame: y points down)
    Xz,
    /// y right, z up
    Yz,
}

#[derive(Args, Debug)]
pub struct PlotTrajArgs {
    /// Ground-truth trajectory file.
    #[arg(long, value_name = "FILE")]
    pub gt: PathBuf,
    /// Estimated trajectory file (repeat for several).
    #[arg(long, value_name = "FILE", required = true)]
    pub est: Vec<PathBuf>,
    /// Legend label of each estimate (default: file names), in the order of --est.
    #[arg(long, value_name = "NAME")]
    pub label: Vec<String>,
    #[command(flatten)]
    pub read: ReadArgs,
    #[command(flatten)]
    pub assoc: AssocArgs,
    /// Ground plane to draw.
    #[arg(long, value_enum, default_value = "auto")]
    pub plane: PlaneArg,
    /// Title of the figure.
    #[arg(long)]
    pub title: Option<String>,
    /// Output file: .png or .svg.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// Metric of an error plot.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum MetricArg {
    /// absolute pose error of every pose
    Ape,
    /// relative pose error of consecutive pairs (delta 1 frame)
    Rpe,
}

/// X axis of an error plot.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum XAxisArg {
    /// seconds from the start (falls back to index without timestamps)
    Time,
    /// pose index
    Index,
}

#[derive(Args, Debug)]
pub struct PlotErrorArgs {
    /// Ground-truth trajectory file.
    #[arg(long, value_name = "FILE")]
    pub gt: PathBuf,
    /// Estimated trajectory file (repeat for several).
    #[arg(long, value_name = "FILE", required = true)]
    pub est: Vec<PathBuf>,
    /// Legend label of each estimate (default: file names), in the order of --est.
    #[arg(long, value_name = "NAME")]
    pub label: Vec<String>,
    #[command(flatten)]
    pub read: ReadArgs,
    #[command(flatten)]
    pub assoc: AssocArgs,
    /// Which error to plot.
    #[arg(long, value_enum, default_value = "ape")]
    pub metric: MetricArg,
    /// What to measure of the error pose.
    #[arg(long, value_enum, default_value = "trans")]
    pub relation: RelationArg,
    /// X axis.
    #[arg(long, value_enum, default_value = "time")]
    pub x: XAxisArg,
    /// Title of the figure.
    #[arg(long)]
    pub title: Option<String>,
    /// Output file: .png or .svg.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Eval(EvalCommand::Rpe(a)) => eval::rpe(&a),
        Command::Eval(EvalCommand::Ape(a)) => eval::ape(&a),
        Command::Eval(EvalCommand::Kitti(a)) => eval::kitti(&a),
        Command::Plot(PlotCommand::Traj(a)) => plot::traj(&a),
        Command::Plot(PlotCommand::Error(a)) => plot::error(&a),
        Command::Synth(a) => data::synth(&a),
        Command::Dataset(c) => data::dataset(&c),
        Command::Measurements(c) => data::measurements(&c),
        Command::Train(TrainCommand::Aft(a)) => nn_cli::train_aft(&a),
        Command::Fuse(a) => nn_cli::fuse(&a),
        Command::Baseline(BaselineCommand::Single(a)) => baseline::single(&a),
        Command::Baseline(BaselineCommand::Ekf(a)) => baseline::ekf(&a),
        Command::Baseline(BaselineCommand::Interp(a)) => baseline::interp(&a),
        Command::Demo(a) => experiment::demo(&a),
        Command::Experiment(ExperimentCommand::Paper(a)) => experiment::paper(&a),
        Command::ExportReference(a) => nn_cli::export_reference(&a),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
