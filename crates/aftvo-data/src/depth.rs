//! Depth and optical flow: the per-pixel depth files `aftvo synth --images --depth` writes
//! (`<seq>/depth/<CAMERA>/NNNNNN.f32`: the distance along each pixel's ray, f32 little-endian,
//! row-major, `+inf` for the sky), and the optical flow a frame's depth and a pair's motion
//! imply — the supervision FlowNetS was trained with, here free for every rendered pair.
//!
//! Conventions are the renderer's: the camera frame is x right, y down, z forward; pixel
//! `(u, v)` (column, row) has its centre at `(u + 0.5, v + 0.5)` in the intrinsics' image
//! coordinates; a pair's motion is the later frame's pose in the earlier one's camera frame
//! `[tx, ty, tz, rx, ry, rz]` (MDN-VO's target).

use crate::error::{DataError, Result};
use aftvo_core::dataset::Intrinsics;
use aftvo_core::geometry::so3_exp;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

/// Depths beyond this (the sky's `+inf` included) are taken as this far: their flow is the
/// rotation's, as a point at infinity's is.
pub const FAR_M: f64 = 1e4;

/// The depth file of a frame: `<dataset>/<seq>/depth/<CAMERA>/<image file stem>.f32`.
pub fn depth_path(dataset: &Path, sequence: &str, camera: &str, image: &str) -> PathBuf {
    let stem = Path::new(image)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    dataset
        .join(sequence)
        .join("depth")
        .join(camera)
        .join(format!("{stem}.f32"))
}

/// Reads a depth file of `width × height` pixels. `record` names the frame in errors; a
/// missing file says how to make one.
pub fn read_depth(path: &Path, width: u32, height: u32, record: &str) -> Result<Vec<f32>> {
    let err = |reason: String| DataError::Image {
        path: path.to_path_buf(),
        record: record.to_string(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| {
        err(if e.kind() == std::io::ErrorKind::NotFound {
            "no depth file (render the dataset with `aftvo synth --images --depth`)".into()
        } else {
            format!("cannot read: {e}")
        })
    })?;
    let n = width as usize * height as usize;
    if bytes.len() != 4 * n {
        return Err(err(format!(
            "{} bytes, expected {} ({width} × {height} f32 values: the camera's image size)",
            bytes.len(),
            4 * n
        )));
    }
    let depth: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if let Some(i) = depth.iter().position(|d| d.is_nan() || *d <= 0.0) {
        return Err(err(format!(
            "pixel ({}, {}) has depth {} (expected a positive distance or +inf)",
            i % width as usize,
            i / width as usize,
            depth[i]
        )));
    }
    Ok(depth)
}

/// The flow of every pixel of a frame to the next frame (pixels, `[du, dv]`), from the frame's
/// depth and the pair's motion; `None` where the point is behind (or within 0.1 m of) the later
/// camera.
pub fn pixel_flow(depth: &[f32], k: &Intrinsics, motion: &[f64; 6]) -> Vec<Option<[f32; 2]>> {
    let (w, h) = (k.width as usize, k.height as usize);
    assert_eq!(depth.len(), w * h, "one depth per pixel");
    let rt = so3_exp(&Vector3::new(motion[3], motion[4], motion[5])).transpose();
    let t = Vector3::new(motion[0], motion[1], motion[2]);
    let mut out = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let ray = k.pixel_ray(u, v).normalize();
            let d = (depth[v * w + u] as f64).min(FAR_M);
            let p = rt * (ray * d - t);
            out.push((p.z > 0.1).then(|| {
                [
                    (k.fx * p.x / p.z + k.cx - 0.5 - u as f64) as f32,
                    (k.fy * p.y / p.z + k.cy - 0.5 - v as f64) as f32,
                ]
            }));
        }
    }
    out
}

/// A frame pair's flow averaged over a grid of cells (the map of a network layer), as PyTorch's
/// `adaptive_avg_pool2d` bins pixels: cell `i` of `n` along a side of `s` pixels covers
/// `floor(i·s/n) .. ceil((i+1)·s/n)`.
#[derive(Debug, Clone, PartialEq)]
pub struct CellFlow {
    /// Rows of cells.
    pub rows: usize,
    /// Columns of cells.
    pub cols: usize,
    /// Mean flow of each cell's valid pixels `[du, dv]`, row-major (zero where none).
    pub flow: Vec<[f32; 2]>,
    /// Fraction of each cell's pixels with a valid flow.
    pub cover: Vec<f32>,
}

impl CellFlow {
    /// The mean of a per-pixel flow (`width` pixels a row) over `rows × cols` cells.
    pub fn pool(flow: &[Option<[f32; 2]>], width: usize, rows: usize, cols: usize) -> Self {
        let height = flow.len() / width.max(1);
        let bins = |i: usize, n: usize, s: usize| (i * s / n, ((i + 1) * s).div_ceil(n));
        let mut out = CellFlow {
            rows,
            cols,
            flow: Vec::with_capacity(rows * cols),
            cover: Vec::with_capacity(rows * cols),
        };
        for r in 0..rows {
            let (v0, v1) = bins(r, rows, height);
            for c in 0..cols {
                let (u0, u1) = bins(c, cols, width);
                let (mut sum, mut valid) = ([0f64; 2], 0usize);
                for v in v0..v1 {
                    for f in flow[v * width + u0..v * width + u1].iter().flatten() {
                        sum[0] += f[0] as f64;
                        sum[1] += f[1] as f64;
                        valid += 1;
                    }
                }
                let all = (v1 - v0) * (u1 - u0);
                out.flow.push(if valid > 0 {
                    [
                        (sum[0] / valid as f64) as f32,
                        (sum[1] / valid as f64) as f32,
                    ]
                } else {
                    [0.0; 2]
                });
                out.cover.push(valid as f32 / all.max(1) as f32);
            }
        }
        out
    }

    /// The same flow seen in left–right mirrored frames (columns reversed, `du` negated).
    pub fn mirrored(&self) -> Self {
        let mut out = self.clone();
        for r in 0..self.rows {
            for c in 0..self.cols {
                let [du, dv] = self.flow[r * self.cols + self.cols - 1 - c];
                out.flow[r * self.cols + c] = [-du, dv];
                out.cover[r * self.cols + c] = self.cover[r * self.cols + self.cols - 1 - c];
            }
        }
        out
    }

    /// Scales the flow (pixels of the depth's image to pixels of another size: `sx`, `sy`).
    pub fn scaled(mut self, sx: f32, sy: f32) -> Self {
        for f in &mut self.flow {
            f[0] *= sx;
            f[1] *= sy;
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn intrinsics(w: u32, h: u32) -> Intrinsics {
        Intrinsics {
            fx: 70.0,
            fy: 70.0,
            cx: w as f64 / 2.0,
            cy: h as f64 / 2.0 + 3.0,
            width: w,
            height: h,
        }
    }

    /// The depth of flat ground 1.5 m below a level camera (sky above the horizon).
    fn ground(k: &Intrinsics) -> Vec<f32> {
        let mut d = Vec::new();
        for v in 0..k.height {
            for u in 0..k.width {
                let dy = (v as f64 + 0.5 - k.cy) / k.fy;
                let dx = (u as f64 + 0.5 - k.cx) / k.fx;
                d.push(if dy > 0.0 {
                    (1.5 / dy * (1.0 + dx * dx + dy * dy).sqrt()) as f32
                } else {
                    f32::INFINITY
                });
            }
        }
        d
    }

    #[test]
    fn forward_motion_over_flat_ground_moves_each_ground_pixel_as_its_point_projects() {
        let k = intrinsics(80, 45);
        let s = 0.8;
        let flow = pixel_flow(&ground(&k), &k, &[0.0, 0.0, s, 0.0, 0.0, 0.0]);
        for v in 0..45usize {
            for u in 0..80usize {
                let (x, y) = (
                    (u as f64 + 0.5 - k.cx) / k.fx,
                    (v as f64 + 0.5 - k.cy) / k.fy,
                );
                let f = flow[v * 80 + u];
                if y <= 0.0 {
                    // At infinity: no flow under a pure translation.
                    let f = f.expect("the sky is in front");
                    assert!(f[0].abs() < 1e-2 && f[1].abs() < 1e-2, "({u}, {v}): {f:?}");
                    continue;
                }
                // The ground point (x z, 1.5, z) with z = 1.5 / y, seen from s further on.
                let z = 1.5 / y;
                if z - s <= 0.1 {
                    assert!(f.is_none(), "({u}, {v}) is behind the later camera");
                    continue;
                }
                let want_u = k.fx * x * z / (z - s) + k.cx - 0.5 - u as f64;
                let want_v = k.fy * 1.5 / (z - s) + k.cy - 0.5 - v as f64;
                let f = f.expect("in front");
                assert!(
                    (f[0] as f64 - want_u).abs() < 1e-3 && (f[1] as f64 - want_v).abs() < 1e-3,
                    "({u}, {v}): {f:?}, expected [{want_u}, {want_v}]"
                );
                // Expansion: away from the principal point, downwards.
                assert!(f[1] > 0.0);
            }
        }
    }

    #[test]
    fn a_yaw_moves_the_sky_sideways_by_the_focal_length_times_the_angle() {
        let k = intrinsics(80, 45);
        // A turn to the right (about the camera's y axis, which points down): points at
        // infinity move left in the image.
        let a = 0.02;
        let flow = pixel_flow(&ground(&k), &k, &[0.0, 0.0, 0.0, 0.0, a, 0.0]);
        let centre = flow[20 * 80 + 40].expect("in front");
        assert!(
            (centre[0] as f64 + k.fx * a).abs() < 0.05,
            "near the centre du ≈ −fx·a = {}: {centre:?}",
            -k.fx * a
        );
        assert!(centre[1].abs() < 0.05, "{centre:?}");
    }

    #[test]
    fn cells_pool_as_pytorchs_adaptive_average_and_mirror_consistently() {
        // 5 pixels into 2 cells: 0..3 and 2..5 (overlapping at 2), as adaptive_avg_pool2d.
        let flow: Vec<Option<[f32; 2]>> = (0..10)
            .map(|i| (i != 9).then_some([i as f32, 1.0]))
            .collect();
        let c = CellFlow::pool(&flow, 5, 1, 2);
        // Row 0 and 1 of 5 columns: cell 0 = columns 0..3 of both rows, cell 1 = 2..5.
        let want0 = (1 + 2 + 5 + 6 + 7) as f32 / 6.0; // columns 0..3 of both rows: 0, 1, 2 and 5, 6, 7
        let want1 = (2 + 3 + 4 + 7 + 8) as f32 / 5.0;
        assert!((c.flow[0][0] - want0).abs() < 1e-6, "{c:?}");
        assert!((c.flow[1][0] - want1).abs() < 1e-6, "{c:?}");
        assert_eq!(c.cover, vec![1.0, 5.0 / 6.0]);
        let m = c.mirrored();
        assert_eq!(m.flow[0], [-c.flow[1][0], 1.0]);
        assert_eq!(m.cover[0], c.cover[1]);
        assert_eq!(m.mirrored(), c);
        let s = c.clone().scaled(2.0, 0.5);
        assert_eq!(s.flow[0], [2.0 * c.flow[0][0], 0.5]);
    }

    #[test]
    fn a_depth_file_of_the_wrong_size_or_a_missing_one_is_an_error_that_says_why() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("000000.f32");
        std::fs::write(&p, [0u8; 12]).unwrap();
        let e = read_depth(&p, 2, 2, "seq_0000 CAM_FRONT frame 0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("12 bytes, expected 16"), "{e}");
        assert!(e.contains("seq_0000 CAM_FRONT frame 0"), "{e}");
        let e = read_depth(&dir.path().join("none.f32"), 2, 2, "f")
            .unwrap_err()
            .to_string();
        assert!(e.contains("--depth"), "{e}");
        let mut bytes = Vec::new();
        for d in [1.0f32, f32::INFINITY, -1.0, 2.0] {
            bytes.extend(d.to_le_bytes());
        }
        std::fs::write(&p, &bytes).unwrap();
        let e = read_depth(&p, 2, 2, "f").unwrap_err().to_string();
        assert!(e.contains("pixel (0, 1) has depth -1"), "{e}");
        assert_eq!(
            depth_path(
                Path::new("/d"),
                "seq_0001",
                "CAM_BACK",
                "seq_0001/images/CAM_BACK/000007.png"
            ),
            Path::new("/d/seq_0001/depth/CAM_BACK/000007.f32")
        );
    }
}
