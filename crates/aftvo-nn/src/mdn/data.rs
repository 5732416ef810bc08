//! MDN-VO's data: every camera stream of a dataset directory (its frame index, the frames'
//! pixels resized to the network's input, and the true camera-frame motion of each consecutive
//! pair from the body ground truth and the camera's extrinsics), clips for training, and the
//! stacked-pair tensors the network reads.

use super::config::MdnConfig;
use super::model::FLOWNET_MEAN;
use crate::error::{NnError, Result};
use aftvo_core::dataset::{Condition, Dataset, Split};
use aftvo_core::measurement::MAX_INTERVAL_US;
use aftvo_core::rng::Rng;
use aftvo_data::depth::{CellFlow, depth_path, pixel_flow, read_depth};
use aftvo_data::image::decode_rgb;
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;

/// One camera's frames in one sequence.
#[derive(Debug, Clone)]
pub struct Stream {
    /// Sequence.
    pub sequence: String,
    /// Camera.
    pub camera: String,
    /// The sequence's condition.
    pub condition: Condition,
    /// Frame times, µs.
    pub t_us: Vec<i64>,
    /// The frames' image paths (as in the frame index, relative to the image root).
    pub images: Vec<String>,
    /// Frames' pixels at the network input size (RGB, row-major).
    pub pixels: Vec<Vec<u8>>,
    /// True motion of pair `i` (frame `i` → `i + 1`) in the camera frame `[t, rotvec]`, if the
    /// ground truth covers both frames.
    pub targets: Vec<Option<[f32; 6]>>,
    /// The optical flow of pair `i` over the flow head's cells, pixels of the network's input
    /// ([`attach_flow`]; empty until then, None for a pair without a target).
    pub flows: Vec<Option<CellFlow>>,
}

impl Stream {
    /// Frame pairs (frames − 1).
    pub fn pairs(&self) -> usize {
        self.t_us.len().saturating_sub(1)
    }

    /// Whether pair `i` joins frames within the Measurement's longest interval.
    pub fn pair_ok(&self, i: usize) -> bool {
        self.t_us[i + 1] - self.t_us[i] <= MAX_INTERVAL_US && self.t_us[i + 1] > self.t_us[i]
    }
}

/// The camera streams of a split (`cameras` empty: every camera with a frame index). Images are
/// decoded and resized in parallel; a missing or unreadable image is an error that names it.
pub fn load_streams(
    ds: &Dataset,
    split: Option<Split>,
    cameras: &[String],
    cfg: &MdnConfig,
    with_targets: bool,
) -> Result<Vec<Stream>> {
    let [w, h] = cfg.model.input;
    let root = ds.image_root();
    let mut jobs = Vec::new();
    for entry in ds.entries(split) {
        let meta = ds.meta(&entry.name)?;
        let channels = ds.frame_channels(&entry.name)?;
        let gt = if with_targets {
            Some(ds.ground_truth(&entry.name)?)
        } else {
            None
        };
        for cam in &meta.cameras {
            if !channels.contains(&cam.name)
                || (!cameras.is_empty() && !cameras.contains(&cam.name))
            {
                continue;
            }
            let frames = ds.frames(&entry.name, &cam.name)?;
            let t_body_cam = cam.pose();
            let pose_cam = |t: i64| {
                gt.as_ref()
                    .and_then(|g| g.pose_at(t as f64 / 1e6))
                    .map(|p| p.compose(&t_body_cam))
            };
            let targets = frames
                .windows(2)
                .map(|f| match (pose_cam(f[0].t), pose_cam(f[1].t)) {
                    (Some(a), Some(b)) => {
                        let v = a.relative_to(&b).to_vec6();
                        Some(std::array::from_fn(|k| v[k] as f32))
                    }
                    _ => None,
                })
                .collect();
            jobs.push((
                entry.name.clone(),
                cam.name.clone(),
                entry.condition,
                frames,
                targets,
            ));
        }
    }
    if !cameras.is_empty() {
        for c in cameras {
            if !jobs.iter().any(|j| &j.1 == c) {
                return Err(NnError::Config {
                    path: None,
                    reason: format!(
                        "camera {c}: no sequence of {} has a frame index for it (cameras with frames: {})",
                        ds.dir.display(),
                        {
                            let mut names: Vec<&str> = jobs.iter().map(|j| j.1.as_str()).collect();
                            names.sort();
                            names.dedup();
                            names.join(", ")
                        }
                    ),
                });
            }
        }
    }
    jobs.into_iter()
        .map(|(sequence, camera, condition, frames, targets)| {
            let pixels = frames
                .par_iter()
                .enumerate()
                .map(|(i, f)| {
                    let record = format!("{sequence} {camera} frame {i} (t = {} µs)", f.t);
                    let img = decode_rgb(&root.join(&f.image), &record)?;
                    Ok(img.resize(w, h).rgb)
                })
                .collect::<std::result::Result<Vec<_>, aftvo_data::DataError>>()
                .map_err(|e| NnError::Config {
                    path: None,
                    reason: e.to_string(),
                })?;
            Ok(Stream {
                sequence,
                camera,
                condition,
                t_us: frames.iter().map(|f| f.t).collect(),
                images: frames.iter().map(|f| f.image.clone()).collect(),
                pixels,
                targets,
                flows: Vec::new(),
            })
        })
        .collect()
}

/// Computes each pair's optical flow over the flow head's cells (`MdnConfig::flow_cells`) from
/// the earlier frame's depth (`<seq>/depth/<CAMERA>/NNNNNN.f32`, `aftvo synth --images
/// --depth`) and the pair's true motion, in pixels of the network's input. A camera without
/// intrinsics or a frame without its depth file is an error that names it.
pub fn attach_flow(ds: &Dataset, streams: &mut [Stream], cfg: &MdnConfig) -> Result<()> {
    let [fw, fh] = cfg.flow_cells();
    let [w, h] = cfg.model.input;
    let err = |reason: String| NnError::Config { path: None, reason };
    // Each sequence's meta.json is read once for all its cameras' streams.
    let mut meta: Option<aftvo_core::dataset::SequenceMeta> = None;
    for s in streams.iter_mut() {
        if meta.as_ref().is_none_or(|m| m.name != s.sequence) {
            meta = Some(ds.meta(&s.sequence)?);
        }
        let meta = meta.as_ref().expect("read above");
        let k = meta.camera(&s.camera)?.intrinsics.ok_or_else(|| {
            err(format!(
                "{} {}: no intrinsics in meta.json, which the flow of train.flow_weight needs",
                s.sequence, s.camera
            ))
        })?;
        let (sx, sy) = (w as f32 / k.width as f32, h as f32 / k.height as f32);
        let flows = (0..s.pairs())
            .into_par_iter()
            .map(|i| {
                let Some(t) = s.targets[i] else {
                    return Ok(None);
                };
                let record = format!(
                    "{} {} frame {i} (t = {} µs)",
                    s.sequence, s.camera, s.t_us[i]
                );
                let path = depth_path(&ds.dir, &s.sequence, &s.camera, &s.images[i]);
                let depth = read_depth(&path, k.width, k.height, &record)?;
                let motion = t.map(f64::from);
                let px = pixel_flow(&depth, &k, &motion);
                Ok(Some(
                    CellFlow::pool(&px, k.width as usize, fh, fw).scaled(sx, sy),
                ))
            })
            .collect::<std::result::Result<Vec<_>, aftvo_data::DataError>>()
            .map_err(|e| err(e.to_string()))?;
        s.flows = flows;
    }
    Ok(())
}

/// The flow targets `[Σ len, 2, h, w]` of clips' pairs (units of 4 px, mirrored with the
/// clip) and the mask `[Σ len, 1, h, w]` of the cells that count: those whose pixels mostly
/// see a point in front of the later camera, of pairs with a flow.
pub fn clip_flow_batch(
    streams: &[Stream],
    clips: &[Clip],
    cfg: &MdnConfig,
    device: &Device,
) -> (Tensor<4>, Tensor<4>) {
    let [fw, fh] = cfg.flow_cells();
    let cells = fw * fh;
    let l = clips.iter().map(|c| c.len).max().unwrap_or(1);
    let n = clips.len() * l;
    let mut flow = Vec::with_capacity(n * 2 * cells);
    let mut mask = Vec::with_capacity(n * cells);
    for c in clips {
        let s = &streams[c.stream];
        for i in c.start..c.start + c.len {
            match s.flows.get(i).and_then(Option::as_ref) {
                Some(f) => {
                    let f = if c.flip { f.mirrored() } else { f.clone() };
                    for k in 0..2 {
                        flow.extend(f.flow.iter().map(|v| v[k] / FLOW_UNIT_PX));
                    }
                    mask.extend(f.cover.iter().map(|&v| if v > 0.5 { 1.0 } else { 0.0 }));
                }
                None => {
                    flow.extend(std::iter::repeat_n(0.0, 2 * cells));
                    mask.extend(std::iter::repeat_n(0.0, cells));
                }
            }
        }
    }
    (
        Tensor::from_data(TensorData::new(flow, [n, 2, fh, fw]), device),
        Tensor::from_data(TensorData::new(mask, [n, 1, fh, fw]), device),
    )
}

/// The flow head's unit, pixels of the network's input.
pub const FLOW_UNIT_PX: f32 = 4.0;

/// Per-dimension mean and std of the targets of `streams` (std ≥ 1e-6): one row per camera of
/// `cameras` (in that order), or one row over every stream when `cameras` is empty.
pub fn target_norm(streams: &[Stream], cameras: &[String]) -> (Vec<[f32; 6]>, Vec<[f32; 6]>) {
    let rows = cameras.len().max(1);
    let mut sum = vec![[0f64; 6]; rows];
    let mut sq = vec![[0f64; 6]; rows];
    let mut n = vec![0f64; rows];
    for s in streams {
        let r = if cameras.is_empty() {
            0
        } else {
            match cameras.iter().position(|c| c == &s.camera) {
                Some(r) => r,
                None => continue,
            }
        };
        for t in s.targets.iter().flatten() {
            for k in 0..6 {
                sum[r][k] += t[k] as f64;
                sq[r][k] += (t[k] as f64).powi(2);
            }
            n[r] += 1.0;
        }
    }
    let mut means = Vec::with_capacity(rows);
    let mut stds = Vec::with_capacity(rows);
    for r in 0..rows {
        let n = n[r].max(1.0);
        means.push(std::array::from_fn(|k| (sum[r][k] / n) as f32));
        stds.push(std::array::from_fn(|k| {
            ((sq[r][k] / n - (sum[r][k] / n).powi(2)).max(0.0).sqrt() as f32).max(1e-6)
        }));
    }
    (means, stds)
}

/// A clip: `len` consecutive pairs of one stream from `start`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clip {
    /// Index into the streams.
    pub stream: usize,
    /// First pair.
    pub start: usize,
    /// Pairs.
    pub len: usize,
    /// Photometric gain and offset applied to both frames of every pair (1, 0: none).
    pub gain: f32,
    /// Offset, in `[0, 1]` units.
    pub offset: f32,
    /// Mirror both frames left–right; the target becomes the mirrored world's motion
    /// `(−tx, ty, tz, rx, −ry, −rz)` (camera x right: the reflection `x → −x` negates tx and,
    /// for a rotation vector, ry and rz).
    pub flip: bool,
}

/// The camera-frame motion of the left–right mirrored world.
pub fn mirror_motion(t: [f32; 6]) -> [f32; 6] {
    [-t[0], t[1], t[2], t[3], -t[4], -t[5]]
}

/// Every start of a clip of `len` pairs that all have targets and valid intervals.
pub fn clip_starts(streams: &[Stream], len: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for (si, s) in streams.iter().enumerate() {
        let ok: Vec<bool> = (0..s.pairs())
            .map(|i| s.targets[i].is_some() && s.pair_ok(i))
            .collect();
        let mut run = 0usize;
        for (i, &good) in ok.iter().enumerate() {
            run = if good { run + 1 } else { 0 };
            if run >= len {
                out.push((si, i + 1 - len));
            }
        }
    }
    out
}

/// `n` random clips (uniform over valid starts) with photometric jitter `photometric`, each
/// mirrored with probability `flip`.
pub fn random_clips(
    starts: &[(usize, usize)],
    n: usize,
    len: usize,
    photometric: f64,
    flip: f64,
    rng: &mut Rng,
) -> Vec<Clip> {
    if starts.is_empty() {
        return Vec::new();
    }
    (0..n)
        .map(|_| {
            let k = (rng.next_u64() % starts.len() as u64) as usize;
            let (stream, start) = starts[k];
            Clip {
                stream,
                start,
                len,
                gain: rng.range(1.0 - photometric, 1.0 + photometric) as f32,
                offset: rng.range(-0.5 * photometric, 0.5 * photometric) as f32,
                flip: flip > 0.0 && rng.chance(flip),
            }
        })
        .collect()
}

/// Non-overlapping clips covering every valid start stride (validation).
pub fn tiling_clips(streams: &[Stream], len: usize) -> Vec<Clip> {
    let mut out: Vec<Clip> = Vec::new();
    for (stream, start) in clip_starts(streams, len) {
        if out
            .last()
            .is_some_and(|c| c.stream == stream && start < c.start + len)
        {
            continue;
        }
        out.push(Clip {
            stream,
            start,
            len,
            gain: 1.0,
            offset: 0.0,
            flip: false,
        });
    }
    out
}

/// Writes pair `(a, b)` of `w`-wide frames of `hw` pixels as 6 normalised channels (CHW) into
/// `out`, with the clip's photometric gain and offset, mirrored left–right with `flip`.
fn push_pair(out: &mut Vec<f32>, a: &[u8], b: &[u8], hw: usize, w: usize, clip: &Clip) {
    let (gain, offset, flip) = (clip.gain, clip.offset, clip.flip);
    for img in [a, b] {
        for (c, mean) in FLOWNET_MEAN.iter().enumerate() {
            out.extend((0..hw).map(|p| {
                let src = if flip { p - p % w + (w - 1 - p % w) } else { p };
                ((img[src * 3 + c] as f32 / 255.0) * gain + offset).clamp(0.0, 1.0) - mean
            }));
        }
    }
}

/// The stacked pairs `[Σ len, 6, H, W]` of clips and their targets `[B, L, 6]` (zeros where a
/// pair has none).
pub fn clip_batch(
    streams: &[Stream],
    clips: &[Clip],
    cfg: &MdnConfig,
    device: &Device,
) -> (Tensor<4>, Tensor<3>) {
    let [w, h] = cfg.model.input;
    let hw = (w * h) as usize;
    let l = clips.iter().map(|c| c.len).max().unwrap_or(1);
    let mut px = Vec::with_capacity(clips.len() * l * 6 * hw);
    let mut y = Vec::with_capacity(clips.len() * l * 6);
    for c in clips {
        let s = &streams[c.stream];
        for i in c.start..c.start + c.len {
            push_pair(&mut px, &s.pixels[i], &s.pixels[i + 1], hw, w as usize, c);
            let t = s.targets[i].unwrap_or([0.0; 6]);
            y.extend(if c.flip { mirror_motion(t) } else { t });
        }
    }
    let n = clips.len() * l;
    (
        Tensor::from_data(TensorData::new(px, [n, 6, h as usize, w as usize]), device),
        Tensor::from_data(TensorData::new(y, [clips.len(), l, 6]), device),
    )
}

/// No augmentation: the pairs as inference sees them.
const PLAIN: Clip = Clip {
    stream: 0,
    start: 0,
    len: 0,
    gain: 1.0,
    offset: 0.0,
    flip: false,
};

/// Stacks frame pairs of the network's input size as `[N, 6, H, W]`, flattened.
fn pairs_pixels<'a>(
    pairs: impl ExactSizeIterator<Item = (&'a [u8], &'a [u8])>,
    cfg: &MdnConfig,
) -> Vec<f32> {
    let [w, h] = cfg.model.input;
    let hw = (w * h) as usize;
    let mut px = Vec::with_capacity(pairs.len() * 6 * hw);
    for (a, b) in pairs {
        push_pair(&mut px, a, b, hw, w as usize, &PLAIN);
    }
    px
}

/// Stacked pairs `[N, 6, H, W]` (flattened, as [`stream_pair_pixels`]) as a tensor.
pub fn pixels_tensor(px: Vec<f32>, cfg: &MdnConfig, device: &Device) -> Tensor<4> {
    let [w, h] = cfg.model.input;
    let n = px.len() / (6 * (w * h) as usize);
    Tensor::from_data(TensorData::new(px, [n, 6, h as usize, w as usize]), device)
}

/// The stacked pairs `[len, 6, H, W]` (flattened) of pairs `start..start + len` of one stream.
pub fn stream_pair_pixels(stream: &Stream, start: usize, len: usize, cfg: &MdnConfig) -> Vec<f32> {
    let p = &stream.pixels;
    pairs_pixels(
        (start..start + len).map(|i| (p[i].as_slice(), p[i + 1].as_slice())),
        cfg,
    )
}

/// The stacked pairs `[len, 6, H, W]` of pairs `start..start + len` of one stream.
pub fn stream_pairs(
    stream: &Stream,
    start: usize,
    len: usize,
    cfg: &MdnConfig,
    device: &Device,
) -> Tensor<4> {
    pixels_tensor(stream_pair_pixels(stream, start, len, cfg), cfg, device)
}

/// Stacks two RGB frames of the network's input size as one pair `[1, 6, H, W]`, flattened.
pub fn pair_pixels(a: &[u8], b: &[u8], cfg: &MdnConfig) -> Vec<f32> {
    pairs_pixels(std::iter::once((a, b)), cfg)
}

/// Stacks two RGB frames of the network's input size as one pair `[1, 6, H, W]`.
pub fn pair_tensor(a: &[u8], b: &[u8], cfg: &MdnConfig, device: &Device) -> Tensor<4> {
    pixels_tensor(pair_pixels(a, b, cfg), cfg, device)
}
