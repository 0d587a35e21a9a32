//! The 5-light floor pattern and the identification of its lights in an image.
//!
//! The pattern's lights are stored index light first, then counter-clockwise seen from above
//! (room +Z toward the viewer). The index light lies on the straight edge between its two
//! neighbours (lights 4 and 1), so its interior angle is 180 degrees.
//!
//! Identification follows the seed method: sort the five detections counter-clockwise around
//! their centroid; the index light is the vertex whose interior angle is nearest 180 degrees;
//! the order follows. Angles are measured after a gnomonic (central) projection of the bearings
//! onto the plane perpendicular to their mean, which maps straight lines to straight lines, so
//! the index light's angle stays 180 degrees however strong the fisheye distortion.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::geometry::{CamDir, RoomPoint};

/// Number of lights in the pattern.
pub const PATTERN_LIGHTS: usize = 5;

/// Why a pattern or its identification was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PatternError {
    #[error("expected {expected} pattern lights, found {found}")]
    WrongLightCount { expected: usize, found: usize },
    #[error("pattern light {index} is not on the straight edge between lights {prev} and {next} (interior angle {angle_deg:.2} deg, need 180 within {tol_deg} deg)")]
    IndexNotOnEdge {
        index: usize,
        prev: usize,
        next: usize,
        angle_deg: f64,
        tol_deg: f64,
    },
    #[error("pattern lights are not in counter-clockwise order seen from above, starting at the index light")]
    NotCounterClockwise,
    #[error("pattern light {index} has interior angle {angle_deg:.1} deg, too close to 180: it could be taken for the index light")]
    AmbiguousPatternVertex { index: usize, angle_deg: f64 },
    #[error("two detections look like the index light (interior angles {first_deg:.1} and {second_deg:.1} deg)")]
    AmbiguousIndex { first_deg: f64, second_deg: f64 },
    #[error("no detection has an interior angle near 180 deg (best {best_deg:.1} deg)")]
    NoIndexLight { best_deg: f64 },
    #[error("the detections span more than {max_deg} deg around their mean bearing")]
    TooWide { max_deg: f64 },
    #[error("pattern coordinate {index} is not finite")]
    NotFinite { index: usize },
}

/// Tolerances of the identification.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdentifyParams {
    /// The index light's interior angle must be within this of 180 degrees.
    pub index_tol_deg: f64,
    /// Every other vertex must be at least this far from 180 degrees.
    pub other_min_deg: f64,
}

impl Default for IdentifyParams {
    fn default() -> Self {
        Self {
            index_tol_deg: 8.0,
            other_min_deg: 12.0,
        }
    }
}

/// A 5-light pattern in the room frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LightPattern {
    lights: [RoomPoint; PATTERN_LIGHTS],
}

/// Interior angles (degrees) of a closed polygon given in order.
fn interior_angles(p: &[Vector2<f64>]) -> Vec<f64> {
    let n = p.len();
    (0..n)
        .map(|k| {
            let a = p[(k + n - 1) % n] - p[k];
            let b = p[(k + 1) % n] - p[k];
            let cross = a.x * b.y - a.y * b.x;
            cross.abs().atan2(a.dot(&b)).to_degrees()
        })
        .collect()
}

/// Indices sorted by increasing angle around the centroid (counter-clockwise in `(x, y)`).
fn ccw_order(p: &[Vector2<f64>]) -> Vec<usize> {
    let c = p.iter().fold(Vector2::zeros(), |s, q| s + q) / p.len() as f64;
    let mut idx: Vec<usize> = (0..p.len()).collect();
    let ang = |i: usize| (p[i].y - c.y).atan2(p[i].x - c.x);
    idx.sort_by(|&a, &b| {
        ang(a)
            .partial_cmp(&ang(b))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    idx
}

impl LightPattern {
    /// From room coordinates as config and pattern files give them (`lights_m`), checking
    /// that there are five.
    pub fn from_lights_m(lights_m: &[[f64; 3]]) -> Result<Self, PatternError> {
        let lights: [RoomPoint; PATTERN_LIGHTS] = lights_m
            .iter()
            .map(|v| RoomPoint::new(v[0], v[1], v[2]))
            .collect::<Vec<_>>()
            .try_into()
            .map_err(|v: Vec<RoomPoint>| PatternError::WrongLightCount {
                expected: PATTERN_LIGHTS,
                found: v.len(),
            })?;
        Self::new(lights)
    }

    /// The message for `lights_m` in a config or pattern file.
    pub fn lights_m_message(e: &PatternError) -> String {
        match e {
            PatternError::WrongLightCount { expected, found } => {
                format!("the pattern has {expected} lights, found {found}")
            }
            e => e.to_string(),
        }
    }

    /// Validates the pattern: index light first and on its neighbours' edge, the rest
    /// counter-clockwise seen from above, no other vertex near 180 degrees.
    pub fn new(lights: [RoomPoint; PATTERN_LIGHTS]) -> Result<Self, PatternError> {
        let tol = IdentifyParams::default();
        for (index, l) in lights.iter().enumerate() {
            if !l.is_finite() {
                return Err(PatternError::NotFinite { index });
            }
        }
        let xy: Vec<Vector2<f64>> = lights.iter().map(|l| Vector2::new(l.0.x, l.0.y)).collect();
        let order = ccw_order(&xy);
        let start = order.iter().position(|&i| i == 0).unwrap_or(0);
        let rotated: Vec<usize> = (0..PATTERN_LIGHTS)
            .map(|k| order[(start + k) % PATTERN_LIGHTS])
            .collect();
        if rotated != [0, 1, 2, 3, 4] {
            return Err(PatternError::NotCounterClockwise);
        }
        let angles = interior_angles(&xy);
        if (180.0 - angles[0]).abs() > 1.0 {
            return Err(PatternError::IndexNotOnEdge {
                index: 0,
                prev: 4,
                next: 1,
                angle_deg: angles[0],
                tol_deg: 1.0,
            });
        }
        for (index, a) in angles.iter().enumerate().skip(1) {
            if 180.0 - a < 2.0 * tol.other_min_deg {
                return Err(PatternError::AmbiguousPatternVertex {
                    index,
                    angle_deg: *a,
                });
            }
        }
        Ok(Self { lights })
    }

    pub fn lights(&self) -> &[RoomPoint; PATTERN_LIGHTS] {
        &self.lights
    }

    /// Matches detections to pattern lights: `result[k]` is the index, in `bearings`, of the
    /// detection of pattern light `k`.
    pub fn identify(
        &self,
        bearings: &[CamDir],
        params: &IdentifyParams,
    ) -> Result<[usize; PATTERN_LIGHTS], PatternError> {
        if bearings.len() != PATTERN_LIGHTS {
            return Err(PatternError::WrongLightCount {
                expected: PATTERN_LIGHTS,
                found: bearings.len(),
            });
        }
        let m = bearings
            .iter()
            .fold(Vector3::zeros(), |s, b| s + b.as_vector());
        let m = m
            .try_normalize(0.0)
            .ok_or(PatternError::TooWide { max_deg: 80.0 })?;
        const MAX_SPREAD_DEG: f64 = 80.0;
        if bearings
            .iter()
            .any(|b| b.as_vector().dot(&m) < MAX_SPREAD_DEG.to_radians().cos())
        {
            return Err(PatternError::TooWide {
                max_deg: MAX_SPREAD_DEG,
            });
        }
        // Tangent basis (e1, e2, m) right-handed like the camera's (x, y, z).
        let (e1, e2) = crate::geometry::math::tangent_basis(&m);
        // The camera's y points down in the image: flip it so that the order is the one a
        // person looking at the image (and the room from above) calls counter-clockwise.
        let plane: Vec<Vector2<f64>> = bearings
            .iter()
            .map(|b| {
                let g = b.as_vector() / b.as_vector().dot(&m);
                Vector2::new(g.dot(&e1), -g.dot(&e2))
            })
            .collect();
        let order = ccw_order(&plane);
        let ordered: Vec<Vector2<f64>> = order.iter().map(|&i| plane[i]).collect();
        let angles = interior_angles(&ordered);
        let mut dev: Vec<(usize, f64)> = angles
            .iter()
            .enumerate()
            .map(|(k, a)| (k, 180.0 - a))
            .collect();
        dev.sort_by(|a, b| a.1.partial_cmp(&b.1).unwrap_or(std::cmp::Ordering::Equal));
        let (best, best_dev) = dev[0];
        let second_dev = dev[1].1;
        if best_dev > params.index_tol_deg {
            return Err(PatternError::NoIndexLight {
                best_deg: 180.0 - best_dev,
            });
        }
        if second_dev < params.other_min_deg {
            return Err(PatternError::AmbiguousIndex {
                first_deg: 180.0 - best_dev,
                second_deg: 180.0 - second_dev,
            });
        }
        let mut out = [0usize; PATTERN_LIGHTS];
        for (k, slot) in out.iter_mut().enumerate() {
            *slot = order[(best + k) % PATTERN_LIGHTS];
        }
        Ok(out)
    }
}

/// Why a pattern file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum PatternFileError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PatternFile {
    lights_m: Vec<[f64; 3]>,
}

impl LightPattern {
    /// Reads a pattern file: `lights_m = [[x, y, z], ...]`, the index light first, then
    /// counter-clockwise seen from above, room frame, metres.
    pub fn read(path: &std::path::Path) -> Result<Self, PatternFileError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| PatternFileError::Read {
            path: p.clone(),
            source,
        })?;
        let parse = |message: String| PatternFileError::Parse {
            path: p.clone(),
            message,
        };
        let pf: PatternFile =
            toml::from_str(&text).map_err(|e| parse(e.to_string().replace('\n', " ")))?;
        LightPattern::from_lights_m(&pf.lights_m)
            .map_err(|e| parse(format!("lights_m: {}", LightPattern::lights_m_message(&e))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn example() -> [RoomPoint; 5] {
        [
            RoomPoint::new(0.05, -0.30, 0.0),
            RoomPoint::new(0.40, -0.30, 0.0),
            RoomPoint::new(0.30, 0.35, 0.0),
            RoomPoint::new(-0.25, 0.30, 0.0),
            RoomPoint::new(-0.40, -0.30, 0.0),
        ]
    }

    #[test]
    fn accepts_a_valid_pattern_and_rejects_bad_ones() {
        assert!(LightPattern::new(example()).is_ok());
        let mut swapped = example();
        swapped.swap(2, 3);
        assert_eq!(
            LightPattern::new(swapped),
            Err(PatternError::NotCounterClockwise)
        );
        let mut off_edge = example();
        off_edge[0] = RoomPoint::new(0.05, -0.20, 0.0);
        assert!(matches!(
            LightPattern::new(off_edge),
            Err(PatternError::IndexNotOnEdge { .. })
        ));
    }

    #[test]
    fn identifies_lights_seen_from_above_in_any_detection_order() {
        let p = LightPattern::new(example()).unwrap();
        // A camera 2 m above, looking down (camera z = room -Z), image x = room X, so image y
        // (down) = room -Y.
        let bearings: Vec<CamDir> = example()
            .iter()
            .map(|l| CamDir::new_normalize(Vector3::new(l.0.x - 0.3, -(l.0.y + 0.1), 2.0)).unwrap())
            .collect();
        let perm = [3, 0, 4, 1, 2];
        let shuffled: Vec<CamDir> = perm.iter().map(|&i| bearings[i]).collect();
        let ids = p.identify(&shuffled, &IdentifyParams::default()).unwrap();
        for (k, &det) in ids.iter().enumerate() {
            assert_eq!(perm[det], k);
        }
        assert_eq!(
            p.identify(&shuffled[..4], &IdentifyParams::default()),
            Err(PatternError::WrongLightCount {
                expected: 5,
                found: 4
            })
        );
    }
}
