//! Camera pose from images of the 5-light pattern: the pipeline behind
//! `fisheye-mocap calibrate extrinsics` and the SITL's calibration.
//!
//! Each image: the lights are detected (exactly five, or a clear error naming the image),
//! unprojected through the calibrated lens, identified ([`super::pattern`]). Over all images:
//! the seed's P3P averaging (per image, then averaged), the seed's second method with the
//! camera centre known (its pseudo-inverse matrix, and Kabsch for a proper rotation), and ours:
//! Levenberg-Marquardt over every observation from the seed's start, with the pose covariance.
//! A pose that leaves any light of any image further than the tolerance from its bearing is
//! refused with the image named.

use serde::Serialize;

use super::pattern::{IdentifyParams, LightPattern, PatternError};
use super::pose::{self, AgreementTolerance, PoseError, PoseEstimate};
use crate::camera::{Lens, LensModel};
use crate::detect::{BlobDetector, DetectorParams, Frame};
use crate::geometry::rotation::{mean_rotation, nearest_rotation};
use crate::geometry::{CamDir, CameraPose, RoomPoint};

/// A light may miss the solved pose by this many bearing sigmas...
const REPROJECTION_SIGMAS: f64 = 20.0;
/// ...and by at least this much, radians (0.06 degrees).
const MIN_REPROJECTION_TOL: f64 = 1e-3;

/// Why an extrinsic calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum ExtrinsicsError {
    #[error("{image}: found {found} lights, the pattern has 5 (is the room dark, the pattern lit, the threshold right?)")]
    LightCount { image: String, found: usize },
    #[error("{image}: {source}")]
    Pattern {
        image: String,
        #[source]
        source: PatternError,
    },
    #[error("{image}: {source}")]
    Pose {
        image: String,
        #[source]
        source: PoseError,
    },
    #[error("{image}: a light is outside the lens model")]
    Unprojectable { image: String },
    #[error("no image")]
    NoImage,
}

/// The identified bearings of one image, in pattern order.
#[derive(Debug, Clone)]
pub struct Observation {
    pub image: String,
    pub bearings: Vec<CamDir>,
}

/// Detects and identifies the pattern in one image.
pub fn observe(
    image: &str,
    frame: &Frame,
    lens: &Lens,
    pattern: &LightPattern,
    detector: &mut BlobDetector,
) -> Result<Observation, ExtrinsicsError> {
    let blobs = detector.detect(frame, None).to_vec();
    if blobs.len() != 5 {
        return Err(ExtrinsicsError::LightCount {
            image: image.into(),
            found: blobs.len(),
        });
    }
    let b: Vec<CamDir> = blobs
        .iter()
        .map(|bl| lens.unproject(&bl.centroid))
        .collect::<Option<_>>()
        .ok_or_else(|| ExtrinsicsError::Unprojectable {
            image: image.into(),
        })?;
    let ids = pattern
        .identify(&b, &IdentifyParams::default())
        .map_err(|source| ExtrinsicsError::Pattern {
            image: image.into(),
            source,
        })?;
    Ok(Observation {
        image: image.into(),
        bearings: ids.iter().map(|&i| b[i]).collect(),
    })
}

/// The detector settings for pattern images: automatic threshold with the Gaussian fit.
pub fn pattern_detector() -> BlobDetector {
    BlobDetector::new(DetectorParams {
        gaussian_fit: true,
        ..DetectorParams::default()
    })
}

/// The three ways, side by side.
#[derive(Debug, Clone, Serialize)]
pub struct ExtrinsicsResult {
    pub images: usize,
    /// The seed's P3P averaging.
    pub seed_p3p_average: CameraPose,
    /// With the centre known: the seed's pseudo-inverse matrix's nearest rotation, how far that
    /// matrix is from orthogonal (Frobenius norm of `M^T M - I`), and Kabsch.
    pub known_position: Option<KnownPosition>,
    /// Ours.
    pub ours: CameraPose,
    /// Ours: 6x6 covariance `(rotation [rad], centre [m])`, row-major.
    pub ours_covariance: Vec<f64>,
    pub ours_position_sigma_m: [f64; 3],
    pub ours_rotation_sigma_deg: f64,
    /// Ours: RMS angular residual of each light over the images, degrees.
    pub residual_per_light_deg: [f64; 5],
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn a_pose_that_does_not_reproject_is_refused() {
        let pattern = LightPattern::new([
            RoomPoint::new(0.05, -0.30, 0.0),
            RoomPoint::new(0.40, -0.30, 0.0),
            RoomPoint::new(0.30, 0.35, 0.0),
            RoomPoint::new(-0.25, 0.30, 0.0),
            RoomPoint::new(-0.40, -0.30, 0.0),
        ])
        .unwrap();
        let truth = CameraPose::new(
            Rotation3::from_euler_angles(-1.7, 0.05, 1.5),
            RoomPoint::new(-3.1, 0.4, 1.0),
        );
        let good: Vec<CamDir> = pattern
            .lights()
            .iter()
            .map(|p| CamDir::new_normalize(truth.room_to_cam(p).0).unwrap())
            .collect();
        let obs = vec![Observation {
            image: "a.png".into(),
            bearings: good.clone(),
        }];
        let (r, _) = solve(&obs, &pattern, None, 2e-4).unwrap();
        assert!(r.ours.difference(&truth).0 < 1e-6);
        // One light displaced by 2 degrees (a reflection taken for it): refused, naming the image.
        let mut bad = good;
        bad[2] = CamDir::new_normalize(
            Rotation3::from_euler_angles(0.0, 0.035, 0.0) * bad[2].as_vector(),
        )
        .unwrap();
        let obs = vec![Observation {
            image: "b.png".into(),
            bearings: bad,
        }];
        let e = solve(&obs, &pattern, None, 2e-4).unwrap_err().to_string();
        assert!(
            e.starts_with("b.png") && (e.contains("reprojection") || e.contains("disagree")),
            "{e}"
        );
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct KnownPosition {
    pub seed_pseudo_inverse: CameraPose,
    pub seed_orthogonality_error: f64,
    pub kabsch: CameraPose,
}

/// Solves the pose from observations; `sigma` is the bearing noise (radians).
pub fn solve(
    obs: &[Observation],
    pattern: &LightPattern,
    known_centre: Option<RoomPoint>,
    sigma: f64,
) -> Result<(ExtrinsicsResult, PoseEstimate), ExtrinsicsError> {
    let first = obs.first().ok_or(ExtrinsicsError::NoImage)?;
    let points: Vec<RoomPoint> = pattern.lights().to_vec();
    let mut seeds = Vec::new();
    let (mut all_b, mut all_p) = (Vec::new(), Vec::new());
    for o in obs {
        seeds.push(
            pose::p3p_average(&o.bearings, &points, &AgreementTolerance::default()).map_err(
                |source| ExtrinsicsError::Pose {
                    image: o.image.clone(),
                    source,
                },
            )?,
        );
        all_b.extend(o.bearings.iter().copied());
        all_p.extend(points.iter().copied());
    }
    let centre = seeds
        .iter()
        .fold(nalgebra::Vector3::zeros(), |s, p| s + p.centre.0)
        / seeds.len() as f64;
    let rots: Vec<_> = seeds.iter().map(|p| p.rot_cam_to_room).collect();
    let seed = CameraPose::new(mean_rotation(&rots).unwrap_or(rots[0]), RoomPoint(centre));
    let err = |source| ExtrinsicsError::Pose {
        image: first.image.clone(),
        source,
    };
    let known_position = match known_centre {
        Some(c) => {
            let m = pose::rotation_known_position_seed(&all_b, &all_p, &c).map_err(err)?;
            let k = pose::rotation_known_position(&all_b, &all_p, &c).map_err(err)?;
            Some(KnownPosition {
                seed_pseudo_inverse: CameraPose::new(nearest_rotation(&m), c),
                seed_orthogonality_error: (m.transpose() * m - nalgebra::Matrix3::identity())
                    .norm(),
                kabsch: CameraPose::new(k, c),
            })
        }
        None => None,
    };
    let ours = pose::refine(&seed, &all_b, &all_p, sigma).map_err(err)?;
    // A wrong identification or a stray light gives a pose that does not reproject: refuse it
    // rather than return a wrong pose.
    for o in obs {
        pose::check_reprojection(
            &ours.pose,
            &o.bearings,
            &points,
            (REPROJECTION_SIGMAS * sigma).max(MIN_REPROJECTION_TOL),
        )
        .map_err(|source| ExtrinsicsError::Pose {
            image: o.image.clone(),
            source,
        })?;
    }
    let mut per_light = [0.0f64; 5];
    for (i, r) in ours.residuals.iter().enumerate() {
        per_light[i % 5] += r * r;
    }
    let per_light = per_light.map(|s| (s / obs.len() as f64).sqrt().to_degrees());
    let s = ours.position_sigma();
    Ok((
        ExtrinsicsResult {
            images: obs.len(),
            seed_p3p_average: seed,
            known_position,
            ours: ours.pose,
            ours_covariance: ours.covariance.iter().copied().collect(),
            ours_position_sigma_m: [s.x, s.y, s.z],
            ours_rotation_sigma_deg: ours.rotation_sigma().to_degrees(),
            residual_per_light_deg: per_light,
        },
        ours,
    ))
}
