//! Accuracy metrics of a run.
//!
//! * the seed paper's form (its Tables 6 to 8): mean, RMS, variance and standard deviation of the
//!   error along x, y, z and of its norm ("total");
//! * beyond the seed: percentiles of the error norm, the consistency of the reported covariance
//!   (normalised estimation error squared, NEES, and the fraction of errors inside the 1, 2 and 3
//!   sigma ellipsoids against the chi-square values for 3 degrees of freedom), the error against
//!   the distance to the nearest camera and against the number of cameras, and dropouts.

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

/// Mean, RMS, variance and standard deviation of one error component, metres (m^2 for the
/// variance).
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Moments {
    pub mean: f64,
    pub rms: f64,
    pub var: f64,
    pub std: f64,
}

impl Moments {
    pub fn of(v: &[f64]) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let rms = (v.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
        let var = if v.len() > 1 {
            v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
        } else {
            0.0
        };
        Self {
            mean,
            rms,
            var,
            std: var.sqrt(),
        }
    }
}

/// The seed's table for one method.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct ErrorTable {
    pub n: usize,
    pub x: Moments,
    pub y: Moments,
    pub z: Moments,
    /// Of the error's norm.
    pub total: Moments,
}

impl ErrorTable {
    pub fn of(errors: &[Vector3<f64>]) -> Self {
        let col = |k: usize| errors.iter().map(|e| e[k]).collect::<Vec<_>>();
        let norms: Vec<f64> = errors.iter().map(|e| e.norm()).collect();
        Self {
            n: errors.len(),
            x: Moments::of(&col(0)),
            y: Moments::of(&col(1)),
            z: Moments::of(&col(2)),
            total: Moments::of(&norms),
        }
    }
}

/// Percentiles of the error norm, metres.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Percentiles {
    pub p50: f64,
    pub p95: f64,
    pub p99: f64,
    pub max: f64,
}

impl Percentiles {
    /// Nearest-rank percentiles of `v` (any order).
    pub fn of(v: &[f64]) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        let mut s = v.to_vec();
        s.sort_by(|a, b| a.total_cmp(b));
        let at = |p: f64| s[((p * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1];
        Self {
            p50: at(0.50),
            p95: at(0.95),
            p99: at(0.99),
            max: s[s.len() - 1],
        }
    }
}

/// Probability that a 3-dof chi-square variable is below 1, 4 and 9: the expected fractions of
/// errors inside the 1, 2 and 3 sigma ellipsoids.
pub const EXPECTED_INSIDE: [f64; 3] = [0.198_748, 0.738_536, 0.970_709];

/// How honest the reported covariance is.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Consistency {
    pub n: usize,
    /// Mean NEES; 3 when the covariance is right, larger when it is too optimistic.
    pub mean_nees: f64,
    /// Fractions of errors inside the 1, 2, 3 sigma ellipsoids.
    pub inside: [f64; 3],
    pub expected_inside: [f64; 3],
}

impl Consistency {
    pub fn of(errors: &[(Vector3<f64>, Matrix3<f64>)]) -> Self {
        let nees: Vec<f64> = errors
            .iter()
            .filter_map(|(e, c)| c.try_inverse().map(|i| e.dot(&(i * e))))
            .filter(|v| v.is_finite())
            .collect();
        if nees.is_empty() {
            return Self {
                expected_inside: EXPECTED_INSIDE,
                ..Self::default()
            };
        }
        let n = nees.len() as f64;
        let frac = |r2: f64| nees.iter().filter(|v| **v <= r2).count() as f64 / n;
        Self {
            n: nees.len(),
            mean_nees: nees.iter().sum::<f64>() / n,
            inside: [frac(1.0), frac(4.0), frac(9.0)],
            expected_inside: EXPECTED_INSIDE,
        }
    }
}

/// RMS error in one bin of a binned breakdown.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Bin {
    pub label: String,
    pub n: usize,
    pub rms: f64,
    pub p95: f64,
}

/// Bins `(key, error norm)` pairs by `key` rounded down to `width`.
pub fn binned(pairs: &[(f64, f64)], width: f64, unit: &str) -> Vec<Bin> {
    let mut keys: Vec<i64> = pairs
        .iter()
        .map(|(k, _)| (k / width).floor() as i64)
        .collect();
    keys.sort_unstable();
    keys.dedup();
    keys.into_iter()
        .map(|b| {
            let v: Vec<f64> = pairs
                .iter()
                .filter(|(k, _)| (k / width).floor() as i64 == b)
                .map(|(_, e)| *e)
                .collect();
            let lo = b as f64 * width;
            Bin {
                label: if width == 1.0 && unit.is_empty() {
                    format!("{lo:.0}")
                } else {
                    format!("{lo:.1}-{:.1} {unit}", lo + width)
                },
                n: v.len(),
                rms: (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt(),
                p95: Percentiles::of(&v).p95,
            }
        })
        .collect()
}

/// Gaps in a sorted series of times (microseconds) longer than `factor` times the median step.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Dropouts {
    pub count: usize,
    pub total_s: f64,
    pub longest_s: f64,
    pub median_step_s: f64,
}

impl Dropouts {
    pub fn of(times_us: &[u64], factor: f64) -> Self {
        if times_us.len() < 3 {
            return Self::default();
        }
        let steps: Vec<f64> = times_us
            .windows(2)
            .map(|w| w[1].saturating_sub(w[0]) as f64 * 1e-6)
            .collect();
        let mut s = steps.clone();
        s.sort_by(|a, b| a.total_cmp(b));
        let median = s[s.len() / 2];
        let gaps: Vec<f64> = steps.into_iter().filter(|d| *d > factor * median).collect();
        Self {
            count: gaps.len(),
            total_s: gaps.iter().map(|g| g - median).sum(),
            longest_s: gaps.iter().copied().fold(0.0, f64::max),
            median_step_s: median,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_consistency_bins_and_dropouts_on_known_inputs() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let p = Percentiles::of(&v);
        assert_eq!((p.p50, p.p95, p.p99, p.max), (50.0, 95.0, 99.0, 100.0));
        // Errors exactly on the 1.5-sigma shell of a unit covariance: NEES 2.25, all inside 2 sigma.
        let e: Vec<_> = (0..10)
            .map(|_| (Vector3::new(1.5, 0.0, 0.0), Matrix3::identity()))
            .collect();
        let c = Consistency::of(&e);
        assert!((c.mean_nees - 2.25).abs() < 1e-12);
        assert_eq!(c.inside, [0.0, 1.0, 1.0]);
        let bins = binned(&[(2.1, 3.0), (2.4, 4.0), (3.7, 1.0)], 0.5, "m");
        assert_eq!(bins.len(), 2);
        assert_eq!(bins[0].label, "2.0-2.5 m");
        assert!((bins[0].rms - (12.5f64).sqrt()).abs() < 1e-12);
        let d = Dropouts::of(&[0, 10, 20, 30, 100, 110], 2.5);
        assert_eq!(d.count, 1);
        assert!((d.longest_s - 70e-6).abs() < 1e-12);
    }

    #[test]
    fn moments_of_known_values() {
        let m = Moments::of(&[1.0, 2.0, 3.0, 4.0]);
        assert!((m.mean - 2.5).abs() < 1e-15);
        assert!((m.rms - (30.0f64 / 4.0).sqrt()).abs() < 1e-15);
        assert!((m.var - 5.0 / 3.0).abs() < 1e-15);
        let t = ErrorTable::of(&[Vector3::new(3.0, 4.0, 0.0), Vector3::new(-3.0, -4.0, 0.0)]);
        assert_eq!(t.total.mean, 5.0);
        assert_eq!(t.x.mean, 0.0);
        assert_eq!(t.n, 2);
    }
}
