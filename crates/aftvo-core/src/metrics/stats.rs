//! Summary statistics of error values, as evo reports them.

use serde::Serialize;

/// evo's statistics of an error array (std is the population standard deviation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Statistics {
    /// Number of values.
    pub n: usize,
    /// Root mean square.
    pub rmse: f64,
    /// Arithmetic mean.
    pub mean: f64,
    /// Median (mean of the two middle values for even n).
    pub median: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// Sum of squares.
    pub sse: f64,
}

impl Statistics {
    /// The statistics with evo's names, in evo's order (rmse, mean, median, std, min, max, sse).
    pub fn named(&self) -> [(&'static str, f64); 7] {
        [
            ("rmse", self.rmse),
            ("mean", self.mean),
            ("median", self.median),
            ("std", self.std),
            ("min", self.min),
            ("max", self.max),
            ("sse", self.sse),
        ]
    }

    /// Statistics of `values` (all NaN for an empty slice).
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Statistics {
                n,
                rmse: f64::NAN,
                mean: f64::NAN,
                median: f64::NAN,
                std: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
                sse: f64::NAN,
            };
        }
        let nf = n as f64;
        let sse = pairwise_sum(&values.iter().map(|v| v * v).collect::<Vec<_>>());
        let mean = pairwise_sum(values) / nf;
        let var = pairwise_sum(
            &values
                .iter()
                .map(|v| (v - mean).powi(2))
                .collect::<Vec<_>>(),
        ) / nf;
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let median = if n % 2 == 1 {
            sorted[n / 2]
        } else {
            (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0
        };
        Statistics {
            n,
            rmse: (sse / nf).sqrt(),
            mean,
            median,
            std: var.sqrt(),
            min: sorted[0],
            max: sorted[n - 1],
            sse,
        }
    }
}

/// Pairwise (cascade) summation, like numpy's, so that sums of thousands of values keep full
/// precision.
fn pairwise_sum(v: &[f64]) -> f64 {
    if v.len() <= 128 {
        let mut acc = [0.0f64; 8];
        let mut chunks = v.chunks_exact(8);
        for c in &mut chunks {
            for k in 0..8 {
                acc[k] += c[k];
            }
        }
        let mut s =
            ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
        for x in chunks.remainder() {
            s += x;
        }
        s
    } else {
        let half = (v.len() / 2) & !7;
        pairwise_sum(&v[..half]) + pairwise_sum(&v[half..])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values() {
        let s = Statistics::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.n, 4);
        assert_eq!(s.mean, 2.5);
        assert_eq!(s.median, 2.5);
        assert_eq!(s.sse, 30.0);
        assert!((s.rmse - 7.5f64.sqrt()).abs() < 1e-15);
        assert!((s.std - 1.25f64.sqrt()).abs() < 1e-15);
        assert_eq!((s.min, s.max), (1.0, 4.0));
        assert_eq!(Statistics::of(&[3.0, 1.0, 2.0]).median, 2.0);
    }

    #[test]
    fn pairwise_sum_matches_exact_for_many_values() {
        let v: Vec<f64> = (0..10_000).map(|i| 0.1 + i as f64 * 1e-3).collect();
        let exact = 10_000.0 * 0.1 + 1e-3 * (9_999.0 * 10_000.0 / 2.0);
        assert!((pairwise_sum(&v) - exact).abs() / exact < 1e-14);
    }

    #[test]
    fn empty_is_nan() {
        assert!(Statistics::of(&[]).rmse.is_nan());
    }
}
