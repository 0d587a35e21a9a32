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

/// The distribution of the time from a frame's arrival to its estimate's output.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Latency {
    pub n: usize,
    pub mean_ms: f64,
    pub p50_ms: f64,
    pub p95_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

impl Latency {
    /// From latencies in microseconds; `None` when there are none.
    pub fn of(latencies_us: &[f64]) -> Option<Self> {
        if latencies_us.is_empty() {
            return None;
        }
        let ms: Vec<f64> = latencies_us.iter().map(|v| v * 1e-3).collect();
        let p = Percentiles::of(&ms);
        Some(Self {
            n: ms.len(),
            mean_ms: ms.iter().sum::<f64>() / ms.len() as f64,
            p50_ms: p.p50,
            p95_ms: p.p95,
            p99_ms: p.p99,
            max_ms: p.max,
        })
    }
}

/// Reset events: the estimates' reset counter changing (a re-acquisition after a loss, which an
/// autopilot takes as a position jump).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Resets {
    pub count: usize,
    /// When each reset happened, seconds from the start of the run.
    pub times_s: Vec<f64>,
}

impl Resets {
    /// From `(time_us, reset_counter)` in time order; `start_us` is the run's start.
    pub fn of(samples: &[(u64, u32)], start_us: u64) -> Self {
        let times_s: Vec<f64> = samples
            .windows(2)
            .filter(|w| w[1].1 != w[0].1)
            .map(|w| w[1].0.saturating_sub(start_us) as f64 * 1e-6)
            .collect();
        Self {
            count: times_s.len(),
            times_s,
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
    fn latency_and_resets_on_known_inputs() {
        let l = Latency::of(&(1..=100).map(|v| f64::from(v) * 1000.0).collect::<Vec<_>>()).unwrap();
        assert_eq!(
            (l.n, l.p50_ms, l.p99_ms, l.max_ms),
            (100, 50.0, 99.0, 100.0)
        );
        assert!((l.mean_ms - 50.5).abs() < 1e-12);
        assert!(Latency::of(&[]).is_none());
        // The counter wraps from 255 to 0: still one reset each time it changes.
        let r = Resets::of(
            &[
                (1_000_000, 0),
                (2_000_000, 0),
                (3_000_000, 1),
                (4_000_000, 255),
                (5_000_000, 0),
            ],
            1_000_000,
        );
        assert_eq!(r.count, 3);
        assert_eq!(r.times_s, vec![2.0, 3.0, 4.0]);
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
