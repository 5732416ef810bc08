//! Timestamp association of two trajectories, as evo's `associate_trajectories`
//! (nearest-time matching within `max_diff`, with a time offset of the second trajectory).

use crate::error::{Error, Result};
use crate::trajectory::Trajectory;

/// Options of the association.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncOptions {
    /// Largest accepted time difference, seconds (evo's default 0.01).
    pub max_diff_s: f64,
    /// Offset added to the second trajectory's stamps, seconds.
    pub offset_s: f64,
}

impl SyncOptions {
    /// Checked options: `max_diff_s` a finite number ≥ 0, `offset_s` finite
    /// ([`crate::Error::InvalidOption`] names `max_diff` or `offset`).
    pub fn new(max_diff_s: f64, offset_s: f64) -> crate::Result<Self> {
        if !(max_diff_s.is_finite() && max_diff_s >= 0.0) {
            return Err(crate::Error::invalid(
                "max_diff",
                format!("must be a non-negative number of seconds, got {max_diff_s}"),
            ));
        }
        if !offset_s.is_finite() {
            return Err(crate::Error::invalid(
                "offset",
                "must be a finite number of seconds",
            ));
        }
        Ok(SyncOptions {
            max_diff_s,
            offset_s,
        })
    }
}

impl Default for SyncOptions {
    fn default() -> Self {
        SyncOptions {
            max_diff_s: 0.01,
            offset_s: 0.0,
        }
    }
}

/// For each stamp of `stamps_1` that has a stamp of `stamps_2 + offset` within `max_diff`, the
/// pair of indices of it and its nearest match (ties go to the earlier stamp). `stamps_2` must be
/// sorted (the readers guarantee it).
pub fn matching_time_indices(
    stamps_1: &[f64],
    stamps_2: &[f64],
    max_diff: f64,
    offset_2: f64,
) -> (Vec<usize>, Vec<usize>) {
    let s2: Vec<f64> = stamps_2.iter().map(|s| s + offset_2).collect();
    let mut idx_1 = Vec::new();
    let mut idx_2 = Vec::new();
    let (Some(&first), Some(&last)) = (s2.first(), s2.last()) else {
        return (idx_1, idx_2);
    };
    for (i1, &t1) in stamps_1.iter().enumerate() {
        if t1 < first - max_diff || t1 > last + max_diff {
            continue;
        }
        // First index whose stamp is > t1, clamped to the last.
        let mut i2 = s2.partition_point(|&s| s <= t1);
        if i2 >= s2.len() {
            i2 = s2.len() - 1;
        }
        let diff_ub = s2[i2] - t1;
        let diff_lb = if i2 > 0 {
            t1 - s2[i2 - 1]
        } else {
            f64::INFINITY
        };
        let best = if diff_ub <= max_diff && diff_ub < diff_lb {
            i2
        } else if diff_lb <= max_diff && diff_lb <= diff_ub {
            i2 - 1
        } else {
            continue;
        };
        idx_1.push(i1);
        idx_2.push(best);
    }
    (idx_1, idx_2)
}

/// Associates two stamped trajectories: the one with fewer poses is matched into the other, and
/// both are reduced to the matched pairs (same length, same order). Errors if either has no
/// stamps or nothing matches.
pub fn associate(
    traj_1: &Trajectory,
    traj_2: &Trajectory,
    opts: SyncOptions,
) -> Result<(Trajectory, Trajectory)> {
    let (Some(s1), Some(s2)) = (&traj_1.stamps_s, &traj_2.stamps_s) else {
        let trajectory = if traj_1.stamps_s.is_none() {
            &traj_1.name
        } else {
            &traj_2.name
        };
        return Err(Error::NoTimestamps {
            trajectory: trajectory.clone(),
            needed_for: "association by time needs them on both trajectories".into(),
        });
    };
    let second_longer = traj_2.len() > traj_1.len();
    let (short, long, s_short, s_long) = if second_longer {
        (traj_1, traj_2, s1, s2)
    } else {
        (traj_2, traj_1, s2, s1)
    };
    let offset = if second_longer {
        opts.offset_s
    } else {
        -opts.offset_s
    };
    let (ids_short, ids_long) = matching_time_indices(s_short, s_long, opts.max_diff_s, offset);
    if ids_short.is_empty() {
        return Err(Error::NoMatchingStamps {
            first: traj_1.name.clone(),
            second: traj_2.name.clone(),
            max_diff_s: opts.max_diff_s,
            offset_s: opts.offset_s,
        });
    }
    let mut short = short.clone();
    let mut long = long.clone();
    short.reduce_to_ids(&ids_short);
    long.reduce_to_ids(&ids_long);
    Ok(if second_longer {
        (short, long)
    } else {
        (long, short)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;

    #[test]
    fn nearest_within_max_diff_and_ties_to_earlier() {
        let a = [0.0, 1.0, 2.0, 3.0, 10.0];
        let b = [0.004, 0.995, 1.5, 2.5, 3.02];
        let (i, j) = matching_time_indices(&a, &b, 0.01, 0.0);
        assert_eq!(i, vec![0, 1]);
        assert_eq!(j, vec![0, 1]);
        // A tie between 1.5 and 2.5 for 2.0 goes to the earlier stamp.
        let (i, j) = matching_time_indices(&a, &b, 0.6, 0.0);
        assert_eq!(i, vec![0, 1, 2, 3]);
        assert_eq!(j, vec![0, 1, 2, 4]);
    }

    #[test]
    fn offset_shifts_second() {
        let a = [0.0, 1.0];
        let b = [10.0, 11.0];
        let (i, _) = matching_time_indices(&a, &b, 0.01, -10.0);
        assert_eq!(i, vec![0, 1]);
    }

    #[test]
    fn associate_keeps_order_and_fails_without_matches() {
        let t1 = Trajectory::from_stamped("a", vec![0.0, 1.0, 2.0], vec![Pose::identity(); 3]);
        let t2 = Trajectory::from_stamped("b", vec![1.001, 2.001], vec![Pose::identity(); 2]);
        let (a, b) = associate(&t1, &t2, SyncOptions::default()).unwrap();
        assert_eq!(a.stamps_s.unwrap(), vec![1.0, 2.0]);
        assert_eq!(b.stamps_s.unwrap(), vec![1.001, 2.001]);
        let t3 = Trajectory::from_stamped("c", vec![50.0], vec![Pose::identity()]);
        assert!(associate(&t1, &t3, SyncOptions::default()).is_err());
    }
}
