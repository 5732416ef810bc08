//! The trajectory type: a sequence of poses `T_world_body`, optionally stamped with times.

use crate::geometry::Pose;

/// A sequence of absolute poses, with timestamps in seconds when the source had them.
///
/// Timestamps are `f64` seconds here because that is how every trajectory file stores them and
/// how evo associates them; code that deals with sensor data uses `i64` microseconds and
/// converts at this edge ([`Trajectory::stamps_us`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectory {
    /// Absolute poses.
    pub poses: Vec<Pose>,
    /// Timestamps in seconds, in increasing order (equal neighbours allowed), one per pose (if known).
    pub stamps_s: Option<Vec<f64>>,
    /// A label for messages and legends (usually the file name).
    pub name: String,
}

impl Trajectory {
    /// A trajectory without timestamps (a path, like a KITTI pose file).
    pub fn from_poses(name: impl Into<String>, poses: Vec<Pose>) -> Self {
        Trajectory {
            poses,
            stamps_s: None,
            name: name.into(),
        }
    }

    /// A trajectory with timestamps (seconds). Panics if the lengths differ: callers build both
    /// from the same records.
    pub fn from_stamped(name: impl Into<String>, stamps_s: Vec<f64>, poses: Vec<Pose>) -> Self {
        assert_eq!(stamps_s.len(), poses.len(), "one timestamp per pose");
        Trajectory {
            poses,
            stamps_s: Some(stamps_s),
            name: name.into(),
        }
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Whether there are no poses.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// The first pose (or stamp) holding NaN or infinity, as "pose I (t = T s)", if any: what a
    /// writer refuses to write.
    pub fn first_non_finite(&self) -> Option<String> {
        let stamp = |i: usize| {
            self.stamps_s
                .as_ref()
                .and_then(|s| s.get(i))
                .map(|t| format!(" (t = {t} s)"))
                .unwrap_or_default()
        };
        let bad_stamp = self
            .stamps_s
            .as_ref()
            .and_then(|s| s.iter().position(|t| !t.is_finite()));
        let bad_pose = self.poses.iter().position(|p| {
            !(p.translation.iter().all(|x| x.is_finite())
                && p.rotation.iter().all(|x| x.is_finite()))
        });
        let i = match (bad_stamp, bad_pose) {
            (Some(a), Some(b)) => a.min(b),
            (a, b) => a.or(b)?,
        };
        Some(format!("pose {}{} is not finite", i + 1, stamp(i)))
    }

    /// Moves the world frame onto the first pose, which becomes the identity (`T₀⁻¹ · T_i`):
    /// how every estimator of the project starts its output.
    pub fn rebase_to_first(&mut self) {
        if let Some(anchor) = self.poses.first().map(Pose::inverse) {
            self.transform(&anchor);
        }
    }

    /// Timestamps in integer microseconds (rounded), if the trajectory has them.
    pub fn stamps_us(&self) -> Option<Vec<i64>> {
        self.stamps_s
            .as_ref()
            .map(|s| s.iter().map(|t| (t * 1e6).round() as i64).collect())
    }

    /// Keeps only the poses (and stamps) at `ids`, in that order (repetitions allowed).
    pub fn reduce_to_ids(&mut self, ids: &[usize]) {
        self.poses = ids.iter().map(|&i| self.poses[i]).collect();
        if let Some(stamps) = &self.stamps_s {
            self.stamps_s = Some(ids.iter().map(|&i| stamps[i]).collect());
        }
    }

    /// Left-multiplies every pose by `t` (change of world frame).
    pub fn transform(&mut self, t: &Pose) {
        for p in &mut self.poses {
            *p = t.compose(p);
        }
    }

    /// Scales every translation by `s`.
    pub fn scale(&mut self, s: f64) {
        for p in &mut self.poses {
            p.translation *= s;
        }
    }

    /// Accumulated path length at each pose (0 at the first), metres.
    pub fn distances(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.len());
        let mut acc = 0.0;
        for (i, p) in self.poses.iter().enumerate() {
            if i > 0 {
                acc += (p.translation - self.poses[i - 1].translation).norm();
            }
            out.push(acc);
        }
        out
    }

    /// Total path length in metres.
    pub fn path_length(&self) -> f64 {
        self.distances().last().copied().unwrap_or(0.0)
    }

    /// The pose at time `t_s` by SE(3) interpolation between the neighbouring poses
    /// (`None` outside the stamped range or without stamps).
    pub fn pose_at(&self, t_s: f64) -> Option<Pose> {
        let stamps = self.stamps_s.as_ref()?;
        let first = *stamps.first()?;
        let last = *stamps.last()?;
        if !(first..=last).contains(&t_s) {
            return None;
        }
        let hi = stamps.partition_point(|&s| s < t_s);
        if stamps[hi] == t_s {
            return Some(self.poses[hi]);
        }
        let lo = hi - 1;
        let s = (t_s - stamps[lo]) / (stamps[hi] - stamps[lo]);
        Some(self.poses[lo].interpolate(&self.poses[hi], s))
    }

    /// Relative poses between consecutive poses: `T_i⁻¹ · T_{i+1}`.
    pub fn relative_poses(&self) -> Vec<Pose> {
        self.poses
            .windows(2)
            .map(|w| w[0].relative_to(&w[1]))
            .collect()
    }

    /// Composes relative poses from `start` into an absolute trajectory.
    pub fn from_relative(name: impl Into<String>, start: Pose, relative: &[Pose]) -> Self {
        let mut poses = Vec::with_capacity(relative.len() + 1);
        poses.push(start);
        for r in relative {
            let last = poses[poses.len() - 1];
            poses.push(last.compose(r));
        }
        Trajectory::from_poses(name, poses)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::so3_exp;
    use nalgebra::Vector3;

    fn sample() -> Trajectory {
        let poses = (0..5)
            .map(|i| {
                Pose::new(
                    so3_exp(&Vector3::new(0.0, 0.0, 0.1 * i as f64)),
                    Vector3::new(i as f64, 0.0, 0.0),
                )
            })
            .collect();
        Trajectory::from_stamped("s", vec![0.0, 0.1, 0.2, 0.3, 0.4], poses)
    }

    #[test]
    fn relative_then_compose_recovers_trajectory() {
        let t = sample();
        let back = Trajectory::from_relative("b", t.poses[0], &t.relative_poses());
        for (a, b) in t.poses.iter().zip(&back.poses) {
            assert!((a.matrix() - b.matrix()).abs().max() < 1e-12);
        }
    }

    #[test]
    fn pose_at_interpolates_and_hits_samples() {
        let t = sample();
        let p = t.pose_at(0.15).unwrap();
        assert!((p.translation.x - 1.5).abs() < 1e-12);
        assert!((p.angle() - 0.15).abs() < 1e-12);
        assert_eq!(t.pose_at(0.2).unwrap(), t.poses[2]);
        assert!(t.pose_at(0.41).is_none());
        assert!(t.pose_at(-0.01).is_none());
    }

    #[test]
    fn distances_accumulate() {
        let t = sample();
        assert_eq!(t.distances(), vec![0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(t.path_length(), 4.0);
    }

    #[test]
    fn reduce_keeps_stamps_in_step() {
        let mut t = sample();
        t.reduce_to_ids(&[4, 0, 0]);
        assert_eq!(t.stamps_s.as_deref(), Some(&[0.4, 0.0, 0.0][..]));
        assert_eq!(t.poses[0].translation.x, 4.0);
    }
}
