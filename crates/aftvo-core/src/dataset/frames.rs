//! Camera images in a dataset directory: each camera's intrinsics (in `meta.json`) and its frame
//! index, `DIR/<sequence>/frames/<CAMERA>.jsonl`, one `{"t": µs, "image": path}` per frame in
//! time order. Image paths are relative to the dataset's image root (`root` in `dataset.json`;
//! the dataset directory itself when absent), so an imported dataset references the original
//! files and never copies them. Other sensors (a lidar) may have a frame index too; they are
//! not cameras of the rig.

use crate::error::{Error, LineProblem, ParseError, Result};
use crate::formats::write_atomic;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// Pinhole intrinsics of a camera, pixels, and its image size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point, x.
    pub cx: f64,
    /// Principal point, y.
    pub cy: f64,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
}

impl Intrinsics {
    /// Whether the intrinsics can be used: positive finite focal lengths, a finite principal
    /// point, a size of at least one pixel.
    pub fn check(&self) -> std::result::Result<(), String> {
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!(
                    "intrinsics {name} is {v}, expected a positive focal length in pixels"
                ));
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(format!(
                    "intrinsics {name} is {v}, expected a finite principal point"
                ));
            }
        }
        if self.width == 0 || self.height == 0 {
            return Err(format!(
                "image size {}×{}, expected at least one pixel",
                self.width, self.height
            ));
        }
        Ok(())
    }

    /// The ray through the centre of pixel `(u, v)` (column, row; the centre at `(u + 0.5, v +
    /// 0.5)`) in the camera frame, scaled to z = 1: what the renderer casts and the depth files
    /// measure along.
    pub fn pixel_ray(&self, u: usize, v: usize) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::new(
            (u as f64 + 0.5 - self.cx) / self.fx,
            (v as f64 + 0.5 - self.cy) / self.fy,
            1.0,
        )
    }

    /// The pixel `(u, v)` of a point `p` in the camera frame (x right, y down, z forward), or
    /// `None` behind the camera.
    pub fn project(&self, p: &nalgebra::Vector3<f64>) -> Option<(f64, f64)> {
        (p.z > 0.0).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

/// One line of a frame index.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Frame {
    /// Exposure time, µs.
    pub t: i64,
    /// Image (or sensor file) path, relative to the dataset's image root.
    pub image: String,
    /// Whether the frame is a key frame of its dataset (nuScenes' annotated samples).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub key_frame: bool,
}

/// Reads a frame index: one JSON object per line, times strictly increasing, image paths
/// relative (no `..`, not absolute). Errors name the file and the line.
pub fn read_frames(path: &Path) -> Result<Vec<Frame>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let bad = |line: usize, problem: LineProblem| -> Error {
        ParseError {
            path: path.to_path_buf(),
            line,
            problem,
        }
        .into()
    };
    let mut frames: Vec<Frame> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let f: Frame = serde_json::from_str(line).map_err(|e| {
            bad(
                i + 1,
                LineProblem::Json(format!(
                    "{e}; expected {{\"t\": microseconds, \"image\": \"relative/path\"}}"
                )),
            )
        })?;
        if !is_relative_path(&f.image) {
            return Err(bad(
                i + 1,
                LineProblem::Other(format!(
                    "image {:?} is not a relative path inside the image root (no leading /, no ..)",
                    f.image
                )),
            ));
        }
        if let Some(prev) = frames.last()
            && f.t <= prev.t
        {
            return Err(bad(
                i + 1,
                LineProblem::Other(format!(
                    "frame time {} µs is not after the previous frame's ({} µs); expected increasing times",
                    f.t, prev.t
                )),
            ));
        }
        frames.push(f);
    }
    if frames.is_empty() {
        return Err(bad(0, LineProblem::Other("contains no frame".into())));
    }
    Ok(frames)
}

/// Writes a frame index atomically.
pub fn write_frames(path: &Path, frames: &[Frame]) -> Result<()> {
    let mut out = String::with_capacity(frames.len() * 96);
    for f in frames {
        let line = serde_json::to_string(f).map_err(|e| Error::Serialise {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        let _ = writeln!(out, "{line}");
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    write_atomic(path, out.as_bytes())
}

/// Whether `p` is a relative path that stays inside its root: not empty, not absolute, no `..`
/// component, no backslash or control character.
pub fn is_relative_path(p: &str) -> bool {
    !p.is_empty()
        && !p.starts_with('/')
        && !p.contains('\\')
        && !p.chars().any(char::is_control)
        && p.split('/').all(|c| c != ".." && !c.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_checks_order() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("frames/CAM.jsonl");
        let frames = vec![
            Frame {
                t: 10,
                image: "a/1.png".into(),
                key_frame: true,
            },
            Frame {
                t: 20,
                image: "a/2.png".into(),
                key_frame: false,
            },
        ];
        write_frames(&p, &frames).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(
            text.lines().next().unwrap(),
            r#"{"t":10,"image":"a/1.png","key_frame":true}"#
        );
        assert_eq!(read_frames(&p).unwrap(), frames);
        std::fs::write(
            &p,
            "{\"t\":5,\"image\":\"x.png\"}\n{\"t\":5,\"image\":\"y.png\"}\n",
        )
        .unwrap();
        let e = read_frames(&p).unwrap_err().to_string();
        assert!(e.contains("CAM.jsonl:2") && e.contains("increasing"), "{e}");
        std::fs::write(&p, "{\"t\":5,\"image\":\"../x.png\"}\n").unwrap();
        let e = read_frames(&p).unwrap_err().to_string();
        assert!(e.contains(":1") && e.contains("relative"), "{e}");
        std::fs::write(&p, "{\"t\":5}\n").unwrap();
        let e = read_frames(&p).unwrap_err().to_string();
        assert!(e.contains(":1") && e.contains("image"), "{e}");
    }

    #[test]
    fn projects_like_a_pinhole() {
        let k = Intrinsics {
            fx: 100.0,
            fy: 90.0,
            cx: 80.0,
            cy: 45.0,
            width: 160,
            height: 90,
        };
        assert_eq!(
            k.project(&nalgebra::Vector3::new(1.0, -0.5, 2.0)),
            Some((130.0, 22.5))
        );
        assert_eq!(k.project(&nalgebra::Vector3::new(1.0, 0.0, -2.0)), None);
        assert!(k.check().is_ok());
        assert!(Intrinsics { fx: 0.0, ..k }.check().is_err());
        assert!(Intrinsics { width: 0, ..k }.check().is_err());
    }
}
