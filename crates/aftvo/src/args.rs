//! Every command-line argument of `aftvo` (clap derive), and their conversions into the
//! libraries' types. The handlers in the other modules take these structs.

use aftvo_core::align::Alignment;
use aftvo_core::dataset::{Condition, Split};
use aftvo_core::formats::Format;
use aftvo_core::metrics::{DeltaUnit, PoseRelation};
use aftvo_experiment::plot::Plane;
use aftvo_nn::DeviceKind;
use aftvo_sim::synth::Preset;
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

/// A CLI value enum and its conversion into the library's enum, from one list of
/// `CliVariant => LibraryVariant` (each variant's doc comment is its `--help` text).
macro_rules! value_enum {
    ($(#[$m:meta])* $name:ident => $lib:ident { $($(#[$doc:meta])* $v:ident => $lv:ident,)* }) => {
        $(#[$m])*
        #[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
        pub enum $name { $($(#[$doc])* $v,)* }
        impl From<$name> for $lib {
            fn from(x: $name) -> Self {
                match x { $($name::$v => $lib::$lv,)* }
            }
        }
    };
}

/// Asynchronous multi-camera visual odometry: evaluation, plots and fusion.
///
/// Metrics follow the evo toolkit's definitions exactly (`evo_rpe`, `evo_ape`), so numbers can be
/// cross-checked with tools you trust. Trajectory files may be TUM (`t x y z qx qy qz qw`), KITTI
/// (12 numbers per line, optional times file) or EuRoC CSV; the format is detected from the
/// content unless given.
#[derive(Parser, Debug)]
#[command(name = "aftvo", version, about, long_about, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Evaluate an estimated trajectory against ground truth (RPE, APE, KITTI metric).
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Plot trajectories (top view) or their errors over time, as PNG or SVG.
    #[command(subcommand)]
    Plot(PlotCommand),
    /// Generate a synthetic asynchronous multi-camera dataset (the built-in benchmark).
    ///
    /// Example: aftvo synth --preset nuscenes --sequences 100 --seconds 20 --seed 1 --out data/nusc
    Synth(SynthArgs),
    /// Inspect or assemble dataset directories.
    #[command(subcommand)]
    Dataset(DatasetCommand),
    /// Make and combine Measurement files (JSON Lines), e.g. from any VO system's trajectory.
    #[command(subcommand)]
    Measurements(MeasurementsCommand),
    /// Train a fusion model.
    #[command(subcommand)]
    Train(TrainCommand),
    /// Predict measurements from images with a trained MDN-VO.
    #[command(subcommand)]
    Predict(PredictCommand),
    /// Fuse measurements with a trained AFT into body trajectories (TUM), offline or streaming.
    ///
    /// Example: aftvo fuse --run runs/small --data data/nusc --split test --out fused/
    Fuse(FuseArgs),
    /// Generate a benchmark, train the AFT, run the baselines, write a report (5–9 min on 2 cores).
    ///
    /// Writes demo-out/REPORT.md (the paper's Table III analogue: single camera, EKF, RTS
    /// smoother, interpolation and AFT-VO per condition, at equal look-ahead, with APE, RPE over
    /// 50 m, heading drift and path-length error beside the per-step RPE), trajectory plots per
    /// condition, results.csv/json, every trajectory, the trained run and the EKF's tuning.
    /// Rerunning reuses what is done.
    Demo(DemoArgs),
    /// Reproduce the paper's experiments on a dataset.
    #[command(subcommand)]
    Experiment(ExperimentCommand),
    /// Baselines that fuse (or do not fuse) the same measurements.
    #[command(subcommand)]
    Baseline(BaselineCommand),
    /// Measure throughput (figures on stdout; bench/mdn_torch_reference.py runs PyTorch beside it).
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Write a model's weights, fixed inputs and outputs for scripts/torch_crosscheck.py.
    #[command(hide = true)]
    ExportReference(ExportArgs),
}

#[derive(Subcommand, Debug)]
pub enum TrainCommand {
    /// The Asynchronous Fusion Transformer.
    ///
    /// Example: aftvo train aft --data data/nusc --config small --out runs/small
    Aft(TrainArgs),
    /// MDN-VO: per-camera visual odometry with uncertainty from the frames' images.
    ///
    /// One network for every camera (each predicts its own camera-frame motion), trained on the
    /// train split's frame pairs by the mixture's negative log-likelihood, validated on val as
    /// at inference. Needs frame indexes with images: `aftvo synth --images` or an imported
    /// KITTI/nuScenes dataset.
    ///
    /// Example: aftvo train mdn --data data/img --out runs/mdn
    Mdn(TrainMdnArgs),
}

#[derive(Subcommand, Debug)]
pub enum PredictCommand {
    /// MDN-VO on every camera's frames: writes a dataset directory whose measurements.jsonl
    /// come from the network (train aft, fuse, baseline and experiment read it unchanged), and
    /// evaluates it where there is ground truth (mdn_eval.json).
    ///
    /// Example: aftvo predict mdn --run runs/mdn --data data/img --out data/img-mdn
    Mdn(PredictMdnArgs),
}

#[derive(Subcommand, Debug)]
pub enum ExperimentCommand {
    /// Tables I–III of the paper (camera sets, module ablations, conditions vs baselines), plus
    /// test-time camera loss and the `ideal` preset, as REPORT/REPORT.md with CSV, JSON and plots.
    ///
    /// Trains about ten AFT variants (reused or resumed when the report folder already holds
    /// them), tunes the EKF on the train split, and evaluates every method on the test split with
    /// evo's RPE (translation, delta 1 query).
    Paper(PaperArgs),
}

#[derive(Subcommand, Debug)]
pub enum BaselineCommand {
    /// One camera's measurements, dead-reckoned in the body frame, read at the ground-truth stamps.
    ///
    /// The paper's MDN-VO row when the measurements come from MDN-VO.
    Single(SingleArgs),
    /// Extended Kalman filter (pose + body twist, constant velocity) fusing every camera asynchronously.
    ///
    /// Each measurement becomes a body-frame twist over [t_prev, t] (through the camera's
    /// extrinsics, covariance from the mixture's moments) and is applied in time order whatever
    /// camera it comes from; late arrivals rewind and replay. Without --config the process noise
    /// is grid-searched on the train split (98 filters, by RPE) and the choice written to
    /// OUT/ekf.toml with every point in OUT/tuning.csv.
    Ekf(EkfArgs),
    /// Interpolation fusion: every camera interpolated to the query times, inverse-variance averaged.
    ///
    /// The synchronising approach the paper contrasts with; it uses frames after each query.
    Interp(InterpArgs),
    /// Fixed-lag RTS smoother: the EKF's twist model smoothed over a look-ahead.
    ///
    /// Each interval between queries is decided from the measurements arrived by its end +
    /// --lag: `--lag 0` is causal, `--lag 1` matches the AFT's default look-ahead (2 s windows
    /// every 1 s), so methods can be compared at equal latency.
    ///
    /// Example: aftvo baseline smoother --data data/nusc --config ekf/ekf.toml --lag 1 --out traj/smoother
    Smoother(SmootherArgs),
}

#[derive(Subcommand, Debug)]
pub enum EvalCommand {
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
    /// Whole-trajectory figures: APE after SE(3) alignment, RPE over 50 m (origin-aligned),
    /// heading drift (yaw change, first to last pose, against the reference) and path-length
    /// ratio — what a plot shows and the per-step RPE does not.
    ///
    /// Example: aftvo eval whole --gt gt.tum --est fused.tum --json
    Whole(KittiArgs),
}

#[derive(Subcommand, Debug)]
pub enum PlotCommand {
    /// Top view of the ground truth and one or more estimates (equal axes, metres).
    Traj(PlotTrajArgs),
    /// Error of one or more estimates over time (or pose index).
    Error(PlotErrorArgs),
}

value_enum! {
    /// File format of a trajectory.
    FormatArg => Format {
        /// `t tx ty tz qx qy qz qw` (seconds, metres)
        Tum => Tum,
        /// 12 numbers per line, row-major 3×4 `[R|t]`; timestamps from a separate times file
        Kitti => Kitti,
        /// EuRoC CSV: `t[ns],x,y,z,qw,qx,qy,qz,…`
        Euroc => Euroc,
    }
}

value_enum! {
    /// Alignment of the estimate to the ground truth.
    AlignArg => Alignment {
        /// no alignment
        None => None,
        /// rigid Umeyama alignment (evo -a)
        Se3 => Se3,
        /// similarity Umeyama alignment, rotation + translation + scale (evo -as)
        Sim3 => Sim3,
        /// scale correction only (evo -s)
        Scale => Scale,
        /// move the first estimated pose onto the first ground-truth pose (evo --align_origin)
        Origin => Origin,
    }
}

value_enum! {
    /// What to measure of the error pose.
    RelationArg => PoseRelation {
        /// translation part, m
        Trans => Translation,
        /// rotation angle, degrees
        RotDeg => RotationAngleDeg,
        /// rotation angle, radians
        RotRad => RotationAngleRad,
        /// ‖R − I‖_F of the rotation part
        RotPart => RotationPart,
        /// ‖E − I‖_F of the whole 4×4 error
        Full => Full,
        /// difference of travelled straight-line distances, m
        PointDistance => PointDistance,
        /// point distance error in % of the reference distance (RPE only)
        PointDistanceErrorRatio => PointDistanceErrorRatio,
    }
}

value_enum! {
    /// Unit of the RPE delta.
    DeltaUnitArg => DeltaUnit {
        /// pose index steps
        Frames => Frames,
        /// metres of travelled path
        M => Meters,
        /// degrees of accumulated rotation
        Deg => Degrees,
        /// radians of accumulated rotation
        Rad => Radians,
    }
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
    #[arg(
        long,
        default_value_t = 0.01,
        value_name = "S",
        allow_negative_numbers = true
    )]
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
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub delta: f64,
    /// Unit of --delta.
    #[arg(long, value_enum, default_value = "frames")]
    pub delta_unit: DeltaUnitArg,
    /// Relative tolerance of delta in --all-pairs mode with m/deg/rad units (0 to 1).
    #[arg(long, default_value_t = 0.1, allow_negative_numbers = true)]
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

/// What a plot draws and where: the trajectories, how to read and align them, title, file.
#[derive(Args, Debug)]
pub struct PlotInputs {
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
    /// Title of the figure.
    #[arg(long)]
    pub title: Option<String>,
    /// Output file: .png or .svg.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

value_enum! {
    /// Plane of a top-view plot.
    PlaneArg => Plane {
        /// the two axes along which the ground truth extends most
        Auto => Auto,
        /// x right, y up (TUM, EuRoC, vehicle body frames: z up)
        Xy => Xy,
        /// x right, z up (KITTI camera frame: y points down)
        Xz => Xz,
        /// y right, z up
        Yz => Yz,
    }
}

#[derive(Args, Debug)]
pub struct PlotTrajArgs {
    #[command(flatten)]
    pub input: PlotInputs,
    /// Ground plane to draw.
    #[arg(long, value_enum, default_value = "auto")]
    pub plane: PlaneArg,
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
    #[command(flatten)]
    pub input: PlotInputs,
    /// Which error to plot.
    #[arg(long, value_enum, default_value = "ape")]
    pub metric: MetricArg,
    /// What to measure of the error pose.
    #[arg(long, value_enum, default_value = "trans")]
    pub relation: RelationArg,
    /// X axis.
    #[arg(long, value_enum, default_value = "time")]
    pub x: XAxisArg,
}

value_enum! {
    /// Built-in simulation presets.
    PresetArg => Preset {
        /// nuScenes' six asynchronous 12 Hz cameras, realistic VO errors (biases, correlated noise, failures, over-confident sigmas)
        Nuscenes => Nuscenes,
        /// KITTI's synchronous 10 Hz stereo pair, realistic VO errors
        Kitti => Kitti,
        /// nuScenes' rig with unbiased, white, calibrated, single-component measurements (EKF near optimal)
        Ideal => Ideal,
        /// nuScenes' cameras at 12, 10 and 7.5 Hz with 5 ms jitter, drops and bursts of drops, a rate change (CAM_BACK 12 → 6 Hz at 15 s) and an outage (CAM_FRONT_LEFT, 8–12 s); realistic VO errors
        NuscenesIrregular => NuscenesIrregular,
    }
}

/// `aftvo synth`.
#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Rig and measurement-model preset.
    #[arg(long, value_enum, default_value = "nuscenes")]
    pub preset: PresetArg,
    /// TOML file overriding preset values: [driving] and [model] keys one by one, [[camera]] the whole rig
    /// (see --print-config for every key).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print the resolved configuration (every constant, as TOML) and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Number of sequences.
    #[arg(long, default_value_t = 10)]
    pub sequences: usize,
    /// Length of each sequence, seconds.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Relative frequency of each condition.
    #[arg(long, default_value = "daylight=0.64,rain=0.12,night=0.24")]
    pub conditions: String,
    /// Fractions of the splits (assigned per condition).
    #[arg(long, default_value = "train=0.7,val=0.1,test=0.2")]
    pub split: String,
    /// Replay this real trajectory as ground truth instead of the procedural generator
    /// (KITTI poses are camera poses and are converted to the body frame; TUM is taken as body poses).
    #[arg(long, value_name = "FILE")]
    pub trajectory: Option<PathBuf>,
    /// Format of --trajectory (detected if omitted).
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
    /// Times file (seconds per line) for a --trajectory without timestamps (KITTI).
    #[arg(long, value_name = "FILE")]
    pub times: Option<PathBuf>,
    /// Rate of the ground truth written to gt.tum (the default decoder queries), Hz.
    #[arg(long, default_value_t = 10.0)]
    pub gt_rate: f64,
    /// Render every camera's frames of the procedural world (PNG, DIR/<seq>/images/<CAMERA>/)
    /// and write their frame indexes (DIR/<seq>/frames/<CAMERA>.jsonl) and intrinsics.
    #[arg(long)]
    pub images: bool,
    /// Size of the rendered images, WIDTHxHEIGHT.
    #[arg(long, default_value = "160x90", requires = "images")]
    pub image_size: aftvo_sim::render::ImageOptions,
    /// Also write each frame's per-pixel distance — metres from the camera centre to what the
    /// ray through the pixel's centre hits, little-endian f32, row-major, +inf for the sky — to
    /// DIR/<seq>/depth/<CAMERA>/NNNNNN.f32 (beside the frame of the same number): the ground truth
    /// of depth and, with two frames' poses, of optical flow.
    #[arg(long, requires = "images")]
    pub depth: bool,
    /// Also write one PNG with a frame of every camera (columns) per condition (rows).
    #[arg(long, value_name = "FILE", requires = "images")]
    pub contact_sheet: Option<PathBuf>,
    /// Output dataset directory.
    #[arg(long, value_name = "DIR", required_unless_present = "print_config")]
    pub out: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
pub enum DatasetCommand {
    /// Per sequence and camera: frames, mean rate, phase offset, gaps (of the measurements and,
    /// for datasets with images, of each camera's frames).
    Info(InfoArgs),
    /// Import a real dataset (KITTI odometry, nuScenes) as a dataset directory: ground truth,
    /// each camera's extrinsics, intrinsics and frame index; images stay where they are.
    #[command(subcommand)]
    Import(ImportCommand),
    /// Write a sequence's ground truth: the body's, or one camera's at its frame times.
    ///
    /// Example: aftvo dataset export --data data/kitti --sequence 00 --frame source --out 00.txt
    Export(ExportGtArgs),
    /// Add a sequence made of real VO outputs (Measurement files) and a ground truth to a dataset
    /// directory, so that fusion can train and run on it.
    Assemble(AssembleArgs),
    /// Build the two-source scenario: a real VO trajectory and a second, worse source of the same
    /// drive reporting the same sigmas, split by frame into train / val / test sequences.
    ///
    /// Source B is the ground truth read --offset later (asynchronous), each relative motion
    /// perturbed by independent noise --noise-factor × the VO's own per-frame error. Train the
    /// AFT on it and it has to learn from the data which source to trust.
    ///
    /// Example: aftvo dataset two-sources --gt KITTI_00_gt.txt --times KITTI_00_gt_times.txt
    ///          --vo KITTI_00_ORB.txt --out data/two-sources
    TwoSources(TwoSourcesArgs),
}

#[derive(Subcommand, Debug)]
pub enum ImportCommand {
    /// KITTI odometry: sequences/XX/{image_2,image_3,times.txt,calib.txt} and poses/XX.txt.
    ///
    /// Body frame: camera 0 turned to x forward, y left, z up (world: KITTI's world turned
    /// the same way); ground truth in gt.kitti + gt_times.txt, exact. Cameras' extrinsics and
    /// intrinsics from calib.txt's P matrices, image sizes from the PNGs. Sequences 11–21 (no
    /// poses) import without ground truth.
    ///
    /// Example: aftvo dataset import kitti --root /data/kitti/dataset --sequences 00,05 --out data/kitti
    Kitti(ImportKittiArgs),
    /// nuScenes (v1.0 JSON tables): one sequence per scene, every frame of the six cameras (key
    /// frames and sweeps), the ego pose of every camera and lidar frame as ground truth, the
    /// condition from the scene description.
    ///
    /// Splits: scenes of an official train list get aftvo's train split, of a val list test
    /// (what is reported); --as-split overrides. Import twice with --scenes and --as-split val
    /// to hold out validation scenes.
    ///
    /// Example: aftvo dataset import nuscenes --root /data/nuscenes --version v1.0-mini --split mini_train --out data/nusc-mini
    #[command(disable_version_flag = true)]
    Nuscenes(ImportNuscenesArgs),
}

#[derive(Args, Debug)]
pub struct ImportKittiArgs {
    /// KITTI odometry folder (holding sequences/ and poses/).
    #[arg(long, value_name = "DIR")]
    pub root: PathBuf,
    /// Sequences, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    pub sequences: Vec<String>,
    /// Cameras: image_0, image_1 (grey), image_2, image_3 (colour).
    #[arg(long, value_delimiter = ',', default_value = "image_2,image_3")]
    pub cameras: Vec<String>,
    /// Split of the imported sequences.
    #[arg(long, default_value = "test")]
    pub split: Split,
    /// Do not check that every image exists (the first one's size is still read).
    #[arg(long)]
    pub no_image_check: bool,
    /// Print what was imported as JSON (also written to DIR/import.json).
    #[arg(long)]
    pub json: bool,
    /// Dataset directory (new, or an earlier import of the same root: sequences are replaced).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct ImportNuscenesArgs {
    /// nuScenes folder (holding the version folder, samples/ and sweeps/).
    #[arg(long, value_name = "DIR")]
    pub root: PathBuf,
    /// Version folder of the tables.
    #[arg(long, default_value = "v1.0-mini")]
    pub version: String,
    /// Scenes by name, comma-separated (default: every scene of the version).
    #[arg(long, value_delimiter = ',', conflicts_with = "split")]
    pub scenes: Vec<String>,
    /// The scenes of an official split list: mini_train, mini_val, train, val, test.
    #[arg(long)]
    pub split: Option<String>,
    /// Cameras, comma-separated (default: all six).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<String>,
    /// Give every imported scene this aftvo split (train, val, test).
    #[arg(long)]
    pub as_split: Option<Split>,
    /// Do not check that every frame's file exists (for a copy with the tables only).
    #[arg(long)]
    pub no_image_check: bool,
    /// Print what was imported as JSON (also written to DIR/import.json).
    #[arg(long)]
    pub json: bool,
    /// Dataset directory (new, or an earlier import of the same root: scenes are replaced).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// In which frames `aftvo dataset export` writes.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportFrame {
    /// aftvo's body and world frames (x forward, y left, z up).
    Body,
    /// The source dataset's own (KITTI: camera 0's poses as in poses/XX.txt).
    Source,
}

#[derive(Args, Debug)]
pub struct ExportGtArgs {
    /// Dataset directory.
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Sequence name.
    #[arg(long)]
    pub sequence: String,
    /// A camera: its pose (body ground truth composed with T_body_cam) at its frame times.
    #[arg(long)]
    pub camera: Option<String>,
    /// Frames of the output.
    #[arg(long, value_enum, default_value = "body")]
    pub frame: ExportFrame,
    /// Output format (from the extension if omitted: .tum, .txt/.kitti = KITTI, .csv = EuRoC).
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
    /// Output file (`-` for stdout).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// `aftvo dataset two-sources`.
#[derive(Args, Debug)]
pub struct TwoSourcesArgs {
    /// Ground truth (KITTI poses, or any format with timestamps).
    #[arg(long, value_name = "FILE")]
    pub gt: PathBuf,
    /// The VO trajectory of the same frames.
    #[arg(long, value_name = "FILE")]
    pub vo: PathBuf,
    /// Times file (seconds per line) for KITTI files.
    #[arg(long, value_name = "FILE")]
    pub times: Option<PathBuf>,
    /// Source B's noise as a multiple of the VO's per-frame error (0 to 100).
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
    pub noise_factor: f64,
    /// Source B's poses are this much later than the VO's, s (−10 to 10).
    #[arg(long, default_value_t = 0.05, allow_negative_numbers = true)]
    pub offset: f64,
    /// First frame of the validation sequence.
    #[arg(long, default_value_t = 2600)]
    pub val_from: usize,
    /// First frame of the test sequence.
    #[arg(long, default_value_t = 3000)]
    pub test_from: usize,
    /// Seed of source B's noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output dataset directory.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct InfoArgs {
    /// Dataset directory.
    pub dir: PathBuf,
    /// Only this sequence.
    #[arg(long)]
    pub sequence: Option<String>,
    /// Print JSON instead of tables.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct AssembleArgs {
    /// Ground-truth body trajectory (needs timestamps: TUM, EuRoC, or KITTI with --gt-times).
    #[arg(long, value_name = "FILE")]
    pub gt: PathBuf,
    /// Format of --gt (detected if omitted).
    #[arg(long, value_enum)]
    pub gt_format: Option<FormatArg>,
    /// Times file for a KITTI ground truth.
    #[arg(long, value_name = "FILE")]
    pub gt_times: Option<PathBuf>,
    /// Measurement files (JSON Lines), one or more.
    #[arg(long, value_name = "FILE", required = true, num_args = 1..)]
    pub measurements: Vec<PathBuf>,
    /// Rig TOML ([[camera]] with name, position_m, yaw_deg, rate_hz, …) giving each camera's
    /// extrinsics; without it every camera gets the identity (its VO is already in the body frame).
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Sequence name (default: the ground truth's file stem).
    #[arg(long)]
    pub name: Option<String>,
    /// Split of the sequence.
    #[arg(long, default_value = "test")]
    pub split: Split,
    /// Condition of the sequence.
    #[arg(long, default_value = "daylight")]
    pub condition: Condition,
    /// Dataset directory (created if needed; an existing sequence of the same name is replaced).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

#[derive(Subcommand, Debug)]
pub enum MeasurementsCommand {
    /// Turn any VO system's absolute trajectory (ORB-SLAM, S-PTAM, …) into measurements:
    /// the relative motion between consecutive (sub-sampled) poses, with given sigmas.
    ///
    /// Example: aftvo measurements from-trajectory --traj orb.txt --format kitti --times times.txt
    ///          --camera CAM_LEFT --every 2 --phase 1 --out left.jsonl
    FromTrajectory(FromTrajectoryArgs),
    /// Merge measurement files into one stream sorted by time.
    Merge(MergeArgs),
}

#[derive(Args, Debug)]
pub struct FromTrajectoryArgs {
    /// The VO trajectory.
    #[arg(long, value_name = "FILE")]
    pub traj: PathBuf,
    /// Its format (detected if omitted).
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
    /// Times file (seconds per line) for a trajectory without timestamps (KITTI).
    #[arg(long, value_name = "FILE")]
    pub times: Option<PathBuf>,
    /// Camera name written into each measurement.
    #[arg(long)]
    pub camera: String,
    /// Use every N-th pose (several sources at different N / phases become asynchronous).
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// First pose index to use (0 ≤ phase < every).
    #[arg(long, default_value_t = 0)]
    pub phase: usize,
    /// Reported translation sigma, m.
    #[arg(long, default_value_t = 0.05)]
    pub sigma_trans: f64,
    /// Reported rotation sigma, rad.
    #[arg(long, default_value_t = 0.005)]
    pub sigma_rot: f64,
    /// Keep poses at or after this time, s.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub from: Option<f64>,
    /// Keep poses at or before this time, s.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub to: Option<f64>,
    /// Output measurement file (.jsonl).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct MergeArgs {
    /// Input measurement files.
    #[arg(required = true, num_args = 1..)]
    pub inputs: Vec<PathBuf>,
    /// Output measurement file.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// Options shared by the baselines.
#[derive(Args, Debug)]
pub struct CommonArgs {
    /// Dataset directory.
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Split whose sequences are estimated.
    #[arg(long, default_value = "test")]
    pub split: Split,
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
    pub tune_split: Split,
}

/// `aftvo baseline smoother`.
#[derive(Args, Debug)]
pub struct SmootherArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Cameras fused, comma-separated (default all).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<String>,
    /// The EKF's TOML (q_linear, q_angular, gate, r_scale), e.g. the ekf.toml that
    /// `aftvo baseline ekf` tuned; without it the EKF's defaults.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Look-ahead, s: measurements arrived up to this long after a query are used for it (0 ≤ S ≤ 60).
    #[arg(long, default_value_t = 1.0, value_parser = smoother_lag, allow_negative_numbers = true)]
    pub lag: f64,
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

value_enum! {
    /// Where the model runs.
    DeviceArg => DeviceKind {
        /// burn's pure-Rust CPU backend (flex), all cores
        Cpu => Cpu,
        /// NVIDIA GPU (build with --features cuda)
        Cuda => Cuda,
        /// LibTorch's CPU kernels through burn's tch backend (build with --features tch)
        Torch => Torch,
        /// burn's ndarray CPU backend (build with --features ndarray)
        Ndarray => NdArray,
    }
}

/// `aftvo train aft`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Dataset directory (trains on its train split, validates on val).
    #[arg(long, value_name = "DIR", required_unless_present = "print_config")]
    pub data: Option<PathBuf>,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Print the resolved configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Run directory: config.toml, run.json, best.safetensors, last-EEEE.bpk, optimizer-EEEE.bpk (epoch EEEE's checkpoint), metrics.csv, loss.png.
    #[arg(long, value_name = "RUN", required_unless_present = "print_config")]
    pub out: Option<PathBuf>,
    /// Continue the run in --out from its last finished epoch (with optimizer state).
    #[arg(long)]
    pub resume: bool,
    /// Camera subset, comma-separated (e.g. CAM_FRONT,CAM_BACK); default all.
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<String>,
    /// Train data-parallel on several devices, comma-separated (e.g. cuda:0,cuda:1): each batch
    /// is split into at least one micro-batch per device, their gradients summed on the first,
    /// which holds the model, Adam, validation and checkpoints (burn-train's MultiDevice
    /// strategy). Names: cpu, torch, ndarray, cuda, cuda:N. Replaces --device.
    #[arg(long, value_name = "LIST", conflicts_with = "device")]
    pub devices: Option<String>,
}

/// The AFT configuration, its overrides and where it runs (`train aft`, `experiment paper`).
#[derive(Args, Debug)]
pub struct ModelArgs {
    /// `small` (d_model 128, 2+2 layers: minutes on 2 cores), `paper` (512, 4+4 layers), or a TOML
    /// file (missing keys take the paper's values; see `train aft --print-config`).
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Epochs of training (in total, with --resume), default the configuration's.
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Seed of initialisation, windows and dropout, default the configuration's.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: DeviceArg,
}

impl ModelArgs {
    /// The named configuration with the overrides applied.
    pub fn resolve(&self) -> aftvo_experiment::Result<aftvo_nn::AftConfig> {
        let mut cfg = aftvo_experiment::runs::named_config(&self.config)?;
        self.apply(&mut cfg);
        Ok(cfg)
    }

    /// Applies `--epochs` and `--seed` to a configuration.
    pub fn apply(&self, cfg: &mut aftvo_nn::AftConfig) {
        if let Some(e) = self.epochs {
            cfg.train.epochs = e;
        }
        if let Some(s) = self.seed {
            cfg.train.seed = s;
        }
    }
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
    pub split: Split,
    /// A measurement file to fuse (its cameras must be the run's).
    #[arg(long, value_name = "FILE")]
    pub measurements: Option<PathBuf>,
    /// Query timestamps: `gt` (the dataset's ground-truth stamps; 10 Hz when there is none), a
    /// rate such as `10hz` (at most 1000hz), or a TUM file whose stamps are used.
    #[arg(long, default_value = "gt")]
    pub queries: String,
    /// Length of the sliding windows, s (0 < S ≤ 60, and within the model's positions).
    #[arg(long, default_value_t = 2.0, value_parser = window_seconds, allow_negative_numbers = true)]
    pub window_seconds: f64,
    /// Fixed look-ahead, s: a window ends this long after every query and decides it from the
    /// measurements arrived by then (`--lag 0`: causal, real-time output; one decoding per query).
    /// Without it windows end every half window, so a query sees 0 to 1 s of later measurements.
    #[arg(long, value_name = "S", value_parser = lag_seconds, allow_negative_numbers = true)]
    pub lag: Option<f64>,
    /// What each output pose is. Every window estimates the motion over all of its steps
    /// (query to query), and later windows still hold a decided query's recent steps:
    /// `steps` composes each step as the deciding window estimated it (never corrected: with
    /// `--lag 0` the trajectory drifts like dead reckoning); `latest` is the latest estimate of
    /// the pose at the query, as a filter's state (the steps settled half a window before a
    /// window's end, then the deciding window's estimate: the settled trajectory, noisier per
    /// step); `corrected` moves the composed steps towards `latest` with the time constant
    /// `--correction-time` (a complementary filter); `run` is what the run chose on its
    /// validation split when training ended (`run.json: causal_poses`: steps or corrected,
    /// whichever had the lower per-step error with `--lag 0`). With a look-ahead of half a window
    /// or more (the default stride) every decided step has settled and all are the same.
    #[arg(long, value_enum, default_value_t = PosesArg::Run)]
    pub poses: PosesArg,
    /// Time constant of `--poses corrected`, s (> 0, at most 60).
    #[arg(long, value_name = "S", default_value_t = aftvo_nn::fuse::DEFAULT_CORRECTION_S, value_parser = correction_seconds, allow_negative_numbers = true)]
    pub correction_time: f64,
    /// Queries up to this far before the first measurement or after the last are fused; farther
    /// ones are refused (a file or dataset) or skipped with a warning (--stream): aftvo does not
    /// make up motion where nothing was measured.
    #[arg(long, value_name = "S", default_value_t = aftvo_nn::fuse::DEFAULT_EXTRAPOLATE_S, value_parser = extrapolate_seconds, allow_negative_numbers = true)]
    pub extrapolate: f64,
    /// With --stream: measurements up to this much out of time order (cameras' VO arrives with
    /// different latencies) are put in order; later ones are dropped with a warning. The output
    /// is this much later. 0: strict time order.
    #[arg(long, value_name = "S", default_value_t = 0.2, value_parser = reorder_seconds, allow_negative_numbers = true)]
    pub reorder: f64,
    /// Output folder (with --data) or TUM file (with --measurements / --stream); `-` writes the
    /// TUM lines to stdout.
    #[arg(long, value_name = "DIR_OR_FILE")]
    pub out: PathBuf,
    /// Read measurements from stdin (JSON Lines) and write each fused pose (TUM) as soon as it is
    /// decided (to --out, flushed per measurement).
    #[arg(long, conflicts_with_all = ["data", "measurements"])]
    pub stream: bool,
    /// Decode autoregressive steps with the decoder's weights rounded to half precision
    /// (--device cpu): each step reads half the bytes, so the paper-size window takes ~0.7–0.8×
    /// its time (docs/performance.md); the poses move by the rounding (~1e-3 of their size).
    /// Activations stay in f32; a decoder without feedback (one pass over its steps) reads the
    /// f32 weights from 8 steps on; small models gain nothing (their weights fit the cache).
    #[arg(long)]
    pub half_weights: bool,
    /// Decode autoregressive steps with the decoder's weights as 8-bit integers, one scale per
    /// output (--device cpu): a quarter of the bytes per step, so the paper-size window takes
    /// ~0.6× its time and the paper-size stream keeps up with 12 Hz cameras on 2 cores
    /// (docs/performance.md); each weight is rounded to 1/254 of its output's largest one, so
    /// the poses move more than with --half-weights (up to ~2% of their size in the tests; on
    /// a trained model the trajectories' errors did not grow: measure yours with and without
    /// it). Like --half-weights, nothing changes for a decoder without feedback.
    #[arg(long, conflicts_with = "half_weights")]
    pub int8_weights: bool,
    /// Decode autoregressive steps with the decoder's weights as 16-bit integers, one scale per
    /// output, multiplied in integers with each row rounded to 16 bits (--device cpu): the bytes
    /// of --half-weights and, on AVX2, its time (the paper-size decoder alone in 0.7–1.0× of
    /// it, whole windows level with it; docs/performance.md); each weight and each row is
    /// rounded to 1/65534 of its largest value, so the poses move less than with
    /// --half-weights (5× less through a paper-size run) or --int8-weights. Like them, nothing
    /// changes for a decoder without feedback.
    #[arg(long, conflicts_with_all = ["half_weights", "int8_weights"])]
    pub int16_weights: bool,
    /// Decode the paper's autoregressive steps as a fixed point (--device cpu): passes over all
    /// of a window's undecided steps at once, each fed the previous pass's poses and reading the
    /// decoder's weights once for all of them, until each fed pose is within 1e-4 standard
    /// deviations (or TOL) of the pose decoded before it (each step's pose within about that of the
    /// steps decoded one at a time; whole test trajectories within 45 µm at paper size, 3 mm
    /// with a small model). How many passes that takes depends on the model: a paper-size model
    /// after two epochs took 2.6 per window of 20 steps (0.6× the time of `aftvo fuse`), a
    /// trained small model 8–14 (slower than its steps one at a time). It falls back to the
    /// steps one at a time where its passes converge too slowly. Each window's passes start
    /// from the previous window's poses of the steps they share (a causal window, --lag 0,
    /// shares all but its last: the paper-size model took 1.6 passes per causal window instead
    /// of 2.7). Measure yours: it prints its
    /// passes at the end (docs/performance.md). A decoder without feedback, or with
    /// --half-weights, --int16-weights or --int8-weights, is unchanged. A looser TOL can take fewer passes and
    /// moves the poses more (1e-3 moved a small model's 20 s test trajectories by up to 4 cm,
    /// 1e-4 by 3 mm).
    #[arg(long, value_name = "TOL", num_args = 0..=1, default_missing_value = "1e-4",
          value_parser = fixed_point_tolerance)]
    pub fixed_point: Option<f32>,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: DeviceArg,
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
    /// MDN-VO instead of the AFT (for scripts/mdn_torch_crosscheck.py; --config names an MDN
    /// configuration then).
    #[arg(long)]
    pub mdn: bool,
}

/// `aftvo experiment paper`.
#[derive(Args, Debug)]
pub struct PaperArgs {
    /// Dataset directory (nuScenes preset or layout: six cameras for Table I).
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Report folder: REPORT.md, results.csv, results.json, *.png, runs/, traj/, ekf/.
    #[arg(long, value_name = "REPORT")]
    pub out: PathBuf,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Which tables: 1 (cameras), 2 (modules), 3 (conditions, baselines).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    pub tables: Vec<u8>,
    /// Skip the `ideal`-preset comparison (it generates a dataset like --data and trains once more).
    #[arg(long)]
    pub no_ideal: bool,
    /// Skip the test-time camera-removal study.
    #[arg(long)]
    pub no_degradation: bool,
    /// Length of the AFT's sliding windows at test time, s.
    #[arg(long, default_value_t = 2.0, value_parser = window_seconds, allow_negative_numbers = true)]
    pub window_seconds: f64,
    /// Train every AFT variant of Tables I–III once per seed (e.g. `--seeds 1,2,3`; runs
    /// `<variant>`, `<variant>-seed2`, …): its rows give the mean ± the std over seeds and each of
    /// the paper's orderings says "holds", "does not hold" or "within the spread". Default: the
    /// configuration's seed (or --seed) alone.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "S,S,...",
        conflicts_with = "seed"
    )]
    pub seeds: Vec<u64>,
}

/// `aftvo demo`.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output folder (data/, runs/, REPORT.md, plots).
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// Sequences to generate (nuScenes preset); default 100, or 36 with --images.
    #[arg(long)]
    pub sequences: Option<usize>,
    /// Length of each sequence, s; default 30, or 10 with --images.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// The paper's whole pipeline from pixels: render every camera's images, train one MDN-VO
    /// network per camera on them, predict every camera's Measurements, then fuse those
    /// (4–8 min on 2 cores).
    #[arg(long)]
    pub images: bool,
    /// Rendered frame size with --images (the MDN-VO network's input).
    #[arg(long, default_value = "80x45")]
    pub image_size: aftvo_sim::render::ImageOptions,
    /// MDN-VO configuration with --images: `camera`, `flow` (flow-supervised: the frames are
    /// rendered with their depth; ~2.2× the time per epoch, and it needs its 50–60 epochs),
    /// `small`, `paper` or a TOML file.
    #[arg(long, default_value = "camera")]
    pub mdn_config: String,
    /// MDN-VO training epochs with --images (per network), default 6.
    #[arg(long)]
    pub mdn_epochs: Option<usize>,
    /// With --images: one MDN-VO network shared by every camera instead of one per camera
    /// (which learns less at a CPU budget; see README "MDN-VO").
    #[arg(long, requires = "images")]
    pub mdn_shared: bool,
    /// AFT configuration: `small`, `paper` or a TOML file.
    #[arg(long, default_value = "small")]
    pub config: String,
    /// AFT training epochs; default 16 (× 1280 windows: about 3 minutes on 2 cores), or 8 with
    /// --images (whose measured figures in the README are at 8).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Training windows per epoch (the example report trains 20 × 1280).
    #[arg(long, default_value_t = 1280)]
    pub windows_per_epoch: usize,
    /// Seed of the data and the training.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// A number of seconds in `[lo, hi]` (`open`: excluding `lo`), for clap's value parsers.
fn seconds_in(text: &str, lo: f64, hi: f64, open: bool) -> Result<f64, String> {
    let ok = |v: f64| v.is_finite() && v <= hi && if open { v > lo } else { v >= lo };
    match text.parse::<f64>() {
        Ok(v) if ok(v) => Ok(v),
        _ => Err(format!(
            "{text}: expected a number of seconds in {}{lo}, {hi}]",
            if open { "(" } else { "[" }
        )),
    }
}

fn correction_seconds(text: &str) -> Result<f64, String> {
    seconds_in(text, 0.0, 60.0, true)
}

fn lag_seconds(text: &str) -> Result<f64, String> {
    seconds_in(text, 0.0, aftvo_nn::fuse::MAX_LAG_S, false)
}

fn window_seconds(text: &str) -> Result<f64, String> {
    seconds_in(text, 0.0, aftvo_nn::config::MAX_WINDOW_S, true)
}

fn extrapolate_seconds(text: &str) -> Result<f64, String> {
    seconds_in(text, 0.0, 3600.0, false)
}

fn reorder_seconds(text: &str) -> Result<f64, String> {
    seconds_in(text, 0.0, 60.0, false)
}

/// `--fixed-point`'s tolerance, in standard deviations: positive and at most 0.1.
fn fixed_point_tolerance(text: &str) -> Result<f32, String> {
    let tol: f32 = text.trim().parse().map_err(|_| {
        format!("expected a tolerance in standard deviations, e.g. 1e-4, not {text:?}")
    })?;
    if !(tol > 0.0 && tol <= 0.1) {
        return Err(format!(
            "the tolerance must be above 0 and at most 0.1 standard deviations (1e-4 by default), not {tol}"
        ));
    }
    Ok(tol)
}

/// A smoother look-ahead: like `--lag` of `fuse`.
fn smoother_lag(text: &str) -> Result<f64, String> {
    lag_seconds(text)
}

/// `aftvo train mdn`.
#[derive(Args, Debug)]
pub struct TrainMdnArgs {
    /// Dataset directory with frame indexes and images (trains on train, validates on val).
    #[arg(long, value_name = "DIR", required_unless_present = "print_config")]
    pub data: Option<PathBuf>,
    /// `small` (FlowNetS ×0.25 on 160×90, 2 × 128 LSTM: minutes on 2 cores), `camera` (the
    /// small network at 80×45 for one camera's network, with --per-camera), `flow` (`camera`
    /// with FlowNetC's correlation and a flow head trained on the rendered depth's flow: needs
    /// `aftvo synth --images --depth`), `paper` (full-width FlowNetS-BN on 640×192, 2 × 1000
    /// LSTM: for a GPU), or a TOML file (see
    /// --print-config; missing keys take the small configuration's values).
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Print the resolved configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Run directory: mdn.toml, mdn.json, best.safetensors, last-EEEE.bpk, optimizer-EEEE.bpk, metrics.csv.
    #[arg(long, value_name = "RUN", required_unless_present = "print_config")]
    pub out: Option<PathBuf>,
    /// Continue the run in --out from its last finished epoch.
    #[arg(long)]
    pub resume: bool,
    /// A PyTorch FlowNetS checkpoint (.pth / .pth.tar: `state_dict` with convX.0.weight, …) to
    /// start the encoder from; its width must match the configuration's.
    #[arg(long, value_name = "FILE")]
    pub init: Option<PathBuf>,
    /// Camera subset, comma-separated; default every camera with frames.
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<String>,
    /// One network per camera (each in RUN/<CAMERA>/, trained on that camera's streams only)
    /// instead of one shared by every camera; `predict mdn --run RUN` uses them all. With
    /// --resume, finished cameras are skipped.
    #[arg(long)]
    pub per_camera: bool,
    /// With --per-camera: networks trained at once, each on its own thread (default: the
    /// number of cores over the configuration's `train.micro_batches`, which already run in
    /// parallel: one at a time on 2 cores). The networks are the same whatever the number.
    #[arg(long, value_name = "N", requires = "per_camera", value_parser = clap::value_parser!(u16).range(1..))]
    pub jobs: Option<u16>,
    /// Epochs (in total, with --resume), default the configuration's.
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Seed, default the configuration's.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: DeviceArg,
    /// Train data-parallel on several devices, comma-separated (e.g. cuda:0,cuda:1): each batch
    /// is split into at least one micro-batch of whole clips per device, their gradients and
    /// batch-norm running statistics summed on the first, which holds the model, Adam,
    /// validation and checkpoints (burn-train's MultiDevice strategy; batch norm normalises
    /// each micro-batch by its own statistics, as DistributedDataParallel without
    /// SyncBatchNorm). Names: cpu, torch, ndarray, cuda, cuda:N. Replaces --device.
    #[arg(long, value_name = "LIST", conflicts_with = "device")]
    pub devices: Option<String>,
}

/// `aftvo predict mdn`.
#[derive(Args, Debug)]
pub struct PredictMdnArgs {
    /// Trained MDN-VO run; repeat it for networks of different cameras (`--run front --run
    /// back`), or give the folder of `train mdn --per-camera`. Each camera is predicted by the
    /// network trained on it; a camera in two runs is an error.
    #[arg(long, value_name = "RUN", required = true)]
    pub run: Vec<PathBuf>,
    /// Dataset directory with frame indexes and images.
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Only this split (default: every sequence).
    #[arg(long)]
    pub split: Option<Split>,
    /// Output dataset directory (with --stream: the JSON Lines file, `-` = stdout).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Stream one sequence: its cameras' frames in time order, each Measurement written as
    /// soon as its frame is processed (LSTM state carried per camera).
    #[arg(long, value_name = "SEQUENCE")]
    pub stream: Option<String>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: DeviceArg,
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// MDN-VO training and prediction, frame pairs per second, on random frames of the
    /// configuration's input size (no dataset needed).
    Mdn(BenchMdnArgs),
    /// The AFT's workloads on random windows of 138 tokens × 20 steps (no dataset needed): a
    /// training step, fusing one window (the configuration's decoder, and the paper's
    /// autoregressive one with and without burn's cache), streaming latency per arriving
    /// measurement on a simulated 6-camera drive, and peak memory. The same workloads in
    /// PyTorch: `bench/aft_torch_reference.py`.
    Aft(BenchAftArgs),
}

/// `aftvo bench aft`.
#[derive(Args, Debug)]
pub struct BenchAftArgs {
    /// `small`, `paper` or a TOML file.
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Training steps to time (after one warm-up step), at the configuration's batch size.
    #[arg(long, default_value_t = 5)]
    pub steps: usize,
    /// Repetitions of each one-window fusion (the median is printed).
    #[arg(long, default_value_t = 10)]
    pub reps: usize,
    /// Seconds of the simulated drive streamed for the latency figures (0: skip them).
    #[arg(long, default_value_t = 30.0)]
    pub stream_seconds: f64,
    /// Micro-batches of a training step (overrides the configuration's `train.micro_batches`).
    #[arg(long)]
    pub micro_batches: Option<usize>,
    /// Stream through this trained run (its weights, normalisation and window) instead of
    /// --config's untrained model: what --fixed-point's passes cost depends on the weights.
    /// The drive is simulated on the nuScenes rig, so the run must know its cameras. The
    /// training and one-window figures stay --config's.
    #[arg(long, value_name = "RUN")]
    pub run: Option<PathBuf>,
    /// One training step, two repetitions and 5 s of stream: a smoke test of the bench.
    #[arg(long)]
    pub quick: bool,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: DeviceArg,
}

/// `aftvo bench mdn`.
#[derive(Args, Debug)]
pub struct BenchMdnArgs {
    /// `small`, `paper` or a TOML file.
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Training steps to time (after one warm-up step).
    #[arg(long, default_value_t = 5)]
    pub steps: usize,
    /// Frame pairs to predict.
    #[arg(long, default_value_t = 256)]
    pub pairs: usize,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: DeviceArg,
}

/// `--poses` of `aftvo fuse`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PosesArg {
    /// The run's choice (run.json: causal_poses).
    Run,
    /// Each step's motion as the deciding window estimated it, composed.
    Steps,
    /// The latest estimate of each query's pose (later windows correct the recent past).
    Latest,
    /// The steps corrected towards the latest estimate (`--correction-time`).
    Corrected,
}

impl FuseArgs {
    /// The pose output of `--poses` and `--correction-time` (`None`: the run's).
    pub fn pose_output(&self) -> Option<aftvo_nn::fuse::PoseOutput> {
        use aftvo_nn::fuse::PoseOutput;
        match self.poses {
            PosesArg::Run => None,
            PosesArg::Steps => Some(PoseOutput::Steps),
            PosesArg::Latest => Some(PoseOutput::Latest),
            PosesArg::Corrected => Some(PoseOutput::Corrected(self.correction_time)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_point_takes_the_hosts_tolerance_or_a_given_one() {
        let parse = |extra: &[&str]| {
            let mut args = vec!["aftvo", "fuse", "--run", "r", "--data", "d", "--out", "o"];
            args.extend_from_slice(extra);
            match Cli::try_parse_from(args).map(|c| c.command) {
                Ok(Command::Fuse(f)) => Ok(f.fixed_point),
                Ok(_) => panic!("not fuse"),
                Err(e) => Err(e.to_string()),
            }
        };
        assert_eq!(parse(&[]), Ok(None));
        assert_eq!(
            parse(&["--fixed-point"]),
            Ok(Some(aftvo_nn::host::FIXED_POINT_TOL))
        );
        assert_eq!(parse(&["--fixed-point", "1e-3"]), Ok(Some(1e-3)));
        for bad in ["0", "0.5", "nan", "x"] {
            let err = parse(&["--fixed-point", bad]).unwrap_err();
            assert!(err.contains("tolerance"), "{bad}: {err}");
        }
    }
}
