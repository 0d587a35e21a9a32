//! Triangulation of rays from several cameras.
//!
//! The seed method takes the point nearest to all lines in the least-squares sense:
//! `sum_i (I - n_i n_i^T) p = sum_i (I - n_i n_i^T) a_i` ([`nearest_point_seed`]). That
//! minimises perpendicular distances in metres, so a far camera weighs as much as a near one
//! although its angular error turns into a larger distance. [`triangulate`] weights each ray by
//! `1 / (sigma_i^2 r_i^2)`, with `r_i` the range to the point from a first solution, and iterates
//! once more; this is the first-order angular (maximum-likelihood) solution. Its covariance is
//! the inverse of `sum_i (I - n_i n_i^T) / (sigma_i^2 r_i^2)`, which grows as the parallax angle
//! shrinks, and is inflated by the residuals' variance factor when the rays miss each other by
//! more than their noise explains.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::geometry::{RoomDir, RoomPoint};

/// A ray from a camera centre, with the angular noise of its direction (radians, one sigma per
/// axis perpendicular to the ray).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin: RoomPoint,
    pub dir: RoomDir,
    pub sigma: f64,
}

/// Limits of [`triangulate`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TriangulationParams {
    /// Smallest acceptable parallax angle between two rays at the point, degrees.
    pub min_parallax_deg: f64,
    /// Largest angular residual of any ray, degrees (the rays must meet).
    pub max_residual_deg: f64,
    /// With three rays or more, a ray whose residual exceeds this many of its own sigmas is an
    /// outlier (a centroid pulled by a nearby light, a reflection) and is dropped, as long as
    /// two rays remain ([`crate::fusion::triangulate_rejecting`]).
    pub outlier_sigma: f64,
}

impl Default for TriangulationParams {
    fn default() -> Self {
        Self {
            min_parallax_deg: 2.0,
            max_residual_deg: 0.5,
            outlier_sigma: 8.0,
        }
    }
}

/// Why no point was produced.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum TriangulationError {
    #[error("insufficient rays: {required} required, {actual} given")]
    InsufficientRays { required: usize, actual: usize },
    #[error("rays are near parallel: largest parallax {parallax_deg:.3} deg < {min_deg} deg")]
    NearParallel { parallax_deg: f64, min_deg: f64 },
    #[error("ray {ray} misses the point by {residual_deg:.4} deg (gate {gate_deg} deg)")]
    RaysMiss {
        ray: usize,
        residual_deg: f64,
        gate_deg: f64,
    },
    #[error("the point is behind camera of ray {ray}")]
    BehindCamera { ray: usize },
    #[error("ray {ray} has invalid noise sigma {sigma}")]
    InvalidSigma { ray: usize, sigma: f64 },
    #[error("the normal equations are singular")]
    Singular,
}

/// A triangulated point.
#[derive(Debug, Clone, PartialEq)]
pub struct Fix {
    pub position: RoomPoint,
    /// 3x3 covariance of the position, m^2.
    pub covariance: Matrix3<f64>,
    /// Largest parallax angle between two rays at the point, radians.
    pub parallax: f64,
    /// Angular residual of each ray, radians.
    pub residuals: Vec<f64>,
    /// Chi-square of the angular residuals against each ray's sigma.
    pub chi2: f64,
}

impl Fix {
    /// RMS angular residual, radians.
    pub fn rms_residual(&self) -> f64 {
        let s: f64 = self.residuals.iter().map(|r| r * r).sum();
        (s / self.residuals.len().max(1) as f64).sqrt()
    }
}

fn projector(n: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::identity() - n * n.transpose()
}

fn solve_weighted(
    rays: &[Ray],
    weights: &[f64],
) -> Result<(Vector3<f64>, Matrix3<f64>), TriangulationError> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for (r, w) in rays.iter().zip(weights) {
        let p = projector(r.dir.as_vector()) * *w;
        a += p;
        b += p * r.origin.0;
    }
    let inv = a.try_inverse().ok_or(TriangulationError::Singular)?;
    let x = inv * b;
    if !x.iter().all(|v| v.is_finite()) {
        return Err(TriangulationError::Singular);
    }
    Ok((x, inv))
}

/// The seed method: the point nearest (in metres) to all lines.
pub fn nearest_point_seed(rays: &[Ray]) -> Result<RoomPoint, TriangulationError> {
    if rays.len() < 2 {
        return Err(TriangulationError::InsufficientRays {
            required: 2,
            actual: rays.len(),
        });
    }
    let w = vec![1.0; rays.len()];
    solve_weighted(rays, &w).map(|(x, _)| RoomPoint(x))
}

/// Ours: angularly weighted triangulation with covariance and refusals.
pub fn triangulate(rays: &[Ray], params: &TriangulationParams) -> Result<Fix, TriangulationError> {
    if rays.len() < 2 {
        return Err(TriangulationError::InsufficientRays {
            required: 2,
            actual: rays.len(),
        });
    }
    for (ray, r) in rays.iter().enumerate() {
        if !(r.sigma.is_finite() && r.sigma > 0.0) {
            return Err(TriangulationError::InvalidSigma {
                ray,
                sigma: r.sigma,
            });
        }
    }
    // Quick parallax check on the ray directions before solving anything.
    let max_dir_angle = max_pairwise_angle(rays.iter().map(|r| *r.dir.as_vector()));
    let min_par = params.min_parallax_deg.to_radians();
    if max_dir_angle < min_par {
        return Err(TriangulationError::NearParallel {
            parallax_deg: max_dir_angle.to_degrees(),
            min_deg: params.min_parallax_deg,
        });
    }
    let (mut x, _) = solve_weighted(rays, &vec![1.0; rays.len()])?;
    let mut weights = vec![0.0; rays.len()];
    let mut info_inv = Matrix3::zeros();
    // Two reweighted solves: ranges from the previous solution.
    for _ in 0..2 {
        for (i, r) in rays.iter().enumerate() {
            let range = (x - r.origin.0).norm().max(1e-6);
            weights[i] = 1.0 / (r.sigma * r.sigma * range * range);
        }
        let (nx, inv) = solve_weighted(rays, &weights)?;
        x = nx;
        info_inv = inv;
    }
    let mut residuals = Vec::with_capacity(rays.len());
    let mut chi2 = 0.0;
    let mut to_point = Vec::with_capacity(rays.len());
    for (i, r) in rays.iter().enumerate() {
        let v = x - r.origin.0;
        if v.dot(r.dir.as_vector()) <= 0.0 {
            return Err(TriangulationError::BehindCamera { ray: i });
        }
        let ang = v
            .cross(r.dir.as_vector())
            .norm()
            .atan2(v.dot(r.dir.as_vector()));
        chi2 += (ang / r.sigma).powi(2);
        residuals.push(ang);
        to_point.push(v.normalize());
    }
    let parallax = max_pairwise_angle(to_point.into_iter());
    if parallax < min_par {
        return Err(TriangulationError::NearParallel {
            parallax_deg: parallax.to_degrees(),
            min_deg: params.min_parallax_deg,
        });
    }
    let gate = params.max_residual_deg.to_radians();
    if let Some((ray, r)) = residuals
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.partial_cmp(b.1).unwrap_or(std::cmp::Ordering::Equal))
    {
        if *r > gate {
            return Err(TriangulationError::RaysMiss {
                ray,
                residual_deg: r.to_degrees(),
                gate_deg: params.max_residual_deg,
            });
        }
    }
    // Each ray constrains two directions; the point has three unknowns.
    let dof = 2 * rays.len() - 3;
    let variance_factor = chi2 / dof as f64;
    let covariance = info_inv * variance_factor_inflation(variance_factor, dof);
    Ok(Fix {
        position: RoomPoint(x),
        covariance,
        parallax,
        residuals,
        chi2,
    })
}

/// Inflation of the covariance: 1 while the residuals are consistent with the stated noise
/// (chi-square per degree of freedom below its 99th percentile), their variance factor beyond.
pub(crate) fn variance_factor_inflation(factor: f64, dof: usize) -> f64 {
    // Wilson-Hilferty approximation of the 99th percentile of chi2(dof) / dof.
    let k = dof as f64;
    let z = 2.326;
    let q = (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3);
    if factor > q {
        factor
    } else {
        1.0
    }
}

/// The largest angle between two of `dirs` (unit vectors), radians. The pair is the one
/// whose directions' dot product is least (the angle falls as it grows), its angle from one
/// `atan2` of the cross and dot products (precise at small angles, where `acos` is not).
fn max_pairwise_angle(dirs: impl Iterator<Item = Vector3<f64>>) -> f64 {
    let d: Vec<Vector3<f64>> = dirs.collect();
    let mut widest: Option<(f64, usize, usize)> = None;
    for i in 0..d.len() {
        for j in (i + 1)..d.len() {
            let c = d[i].dot(&d[j]);
            if widest.is_none_or(|(w, _, _)| c < w || w.is_nan()) {
                widest = Some((c, i, j));
            }
        }
    }
    widest.map_or(0.0, |(c, i, j)| d[i].cross(&d[j]).norm().atan2(c).max(0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_widest_pair_by_its_dot_product_has_the_largest_angle() {
        // Against every pair's own atan2, on spread and on nearly parallel directions.
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for case in 0..2000 {
            let spread = if case % 2 == 0 { 1.0 } else { 1e-5 };
            let base = Vector3::new(0.3, -0.2, 1.0);
            let dirs: Vec<Vector3<f64>> = (0..2 + case % 5)
                .map(|_| (base + Vector3::new(next(), next(), next()) * spread).normalize())
                .collect();
            let mut want = 0.0f64;
            for i in 0..dirs.len() {
                for j in i + 1..dirs.len() {
                    want = want.max(dirs[i].cross(&dirs[j]).norm().atan2(dirs[i].dot(&dirs[j])));
                }
            }
            let got = max_pairwise_angle(dirs.iter().copied());
            // Within 1e-10 rad (two pairs closer than that in angle may be taken one for the
            // other where the cosine cannot tell them apart; the parallax gate is in degrees).
            assert!(
                (got - want).abs() <= 1e-10,
                "case {case}: {got} against {want}"
            );
        }
    }

    fn ray(origin: [f64; 3], target: [f64; 3], sigma: f64) -> Ray {
        let o = Vector3::from(origin);
        let t = Vector3::from(target);
        Ray {
            origin: RoomPoint(o),
            dir: RoomDir::new_normalize(t - o).unwrap(),
            sigma,
        }
    }

    #[test]
    fn exact_rays_intersect_exactly() {
        let p = [0.3, -0.2, 1.1];
        let rays = [
            ray([-3.0, 0.4, 1.0], p, 1e-3),
            ray([0.1, -4.8, 1.0], p, 1e-3),
            ray([2.5, 2.5, 2.8], p, 1e-3),
        ];
        let seed = nearest_point_seed(&rays).unwrap();
        assert!((seed.0 - Vector3::from(p)).norm() < 1e-12);
        let fix = triangulate(&rays, &TriangulationParams::default()).unwrap();
        assert!((fix.position.0 - Vector3::from(p)).norm() < 1e-12);
        assert!(fix.rms_residual() < 1e-12);
        // Near-orthogonal rays 4 m away at 1 mrad: a few mm.
        let s = fix.covariance.diagonal().map(f64::sqrt);
        assert!(s.iter().all(|v| *v > 1e-3 && *v < 5e-3), "{s:?}");
    }

    #[test]
    fn refuses_parallel_missing_single_and_behind() {
        let p = TriangulationParams::default();
        let one = [ray([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 1e-3)];
        assert_eq!(
            triangulate(&one, &p),
            Err(TriangulationError::InsufficientRays {
                required: 2,
                actual: 1
            })
        );
        let parallel = [
            ray([0.0, 0.0, 0.0], [5.0, 0.0, 0.0], 1e-3),
            ray([0.0, 0.05, 0.0], [5.0, 0.05, 0.0], 1e-3),
        ];
        assert!(matches!(
            triangulate(&parallel, &p),
            Err(TriangulationError::NearParallel { .. })
        ));
        let miss = [
            ray([-3.0, 0.0, 1.0], [0.0, 0.0, 1.0], 1e-3),
            ray([0.0, -3.0, 1.3], [0.0, 0.0, 1.3], 1e-3),
        ];
        assert!(matches!(
            triangulate(&miss, &p),
            Err(TriangulationError::RaysMiss { .. })
        ));
        // Rays pointing away from each other meet behind both cameras.
        let behind = [
            ray([-3.0, 0.0, 1.0], [-6.0, 0.0, 1.0], 1e-3),
            ray([0.0, -3.0, 1.0], [0.0, -6.0, 1.0], 1e-3),
        ];
        assert!(matches!(
            triangulate(&behind, &p),
            Err(TriangulationError::BehindCamera { .. })
        ));
    }
}
