//! Error statistics in the seed paper's form (Tables 6 to 8): mean, RMS, variance and standard
//! deviation of the error along x, y, z and of its norm ("total").

use nalgebra::Vector3;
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

#[cfg(test)]
mod tests {
    use super::*;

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
