//! What [`crate::calib::refine`] needs, from a recorded flight (an image sequence with
//! `index.csv`, as `fisheye-mocap-sitl record` writes and `replay` reads) and the daemon config
//! it was flown with. It runs the daemon's pipeline on the recording, so it lives above it,
//! not in `calib` (see `docs/architecture.md`).
//!
//! * Sightings: the daemon's own tracker on every frame of every camera; frames with the same
//!   capture time (cameras triggered together) make one instant. Sightings where the light had
//!   merged with a static light are left out (their centroid is a reconstruction).
//! * Anchors: the five floor-pattern lights, which must stay lit during the flight. Each
//!   camera's pattern is found pose-free, by the pattern's own geometry
//!   ([`LightPattern::identify`]) among the camera's learned static lights (or, without them,
//!   the blobs of its first frame), and checked by fitting the camera's pose to them from the
//!   config's (the five must fit within 2 mrad RMS; the best fit wins). Their centroids are then averaged over the
//!   flight's frames, and each anchor's sigma is the measured scatter over the square root of
//!   the number of frames.

use std::collections::BTreeMap;
use std::path::Path;

use crate::calib::pattern::{IdentifyParams, LightPattern, PATTERN_LIGHTS};
use crate::calib::refine::{Anchor, Sighting};
use crate::camera::{Camera, LensModel};
use crate::config::Config;
use crate::detect::{BlobDetector, DetectorParams, Frame, TrackOutcome};
use crate::geometry::{CamDir, Pixel};
use crate::pipeline::CameraStage;
use crate::source::{load_frame, sequence};

/// Why a flight could not be used.
#[derive(Debug, thiserror::Error)]
pub enum FlightError {
    #[error(transparent)]
    Index(#[from] sequence::IndexError),
    #[error(transparent)]
    Config(#[from] crate::config::CameraSetupError),
    #[error(transparent)]
    Stages(#[from] crate::config::SetupError),
    #[error("camera {camera}: the pattern is not in its frames ({reason}); keep the pattern lit during the flight and learn-static with it on")]
    NoPattern { camera: String, reason: String },
}

/// Sightings and anchors of a flight.
#[derive(Debug, Clone)]
pub struct FlightObservations {
    pub cameras: Vec<Camera>,
    pub names: Vec<String>,
    pub sightings: Vec<Vec<Sighting>>,
    pub anchors: Vec<Anchor>,
    pub frames: usize,
    pub unreadable: usize,
    /// Per camera: frames in which the light was tracked.
    pub tracked: Vec<usize>,
}

/// Every how many frames the pattern lights are measured (they do not move), after the first
/// `PATTERN_ALL` frames of a camera, which are all measured.
const PATTERN_EVERY: usize = 5;
const PATTERN_ALL: usize = 20;
/// A pattern light's blob must be this close to its mean position, pixels.
const PATTERN_GATE_PX: f64 = 3.0;
/// The RMS angular residual of the pattern's pose fit above which five lights are not it.
const MAX_PATTERN_FIT_RAD: f64 = 2e-3;

/// Reads the flight in `data` flown with `cfg`.
pub fn observe(
    cfg: &Config,
    data: &Path,
    pattern: &LightPattern,
) -> Result<FlightObservations, FlightError> {
    let index = sequence::read_index(data)?;
    let cameras = cfg.cameras()?;
    let mut stages = CameraStage::all(&cfg.pipeline_setup()?);
    let names: Vec<String> = cfg.cameras.iter().map(|c| c.name.clone()).collect();
    let n = cameras.len();
    let mut detector = BlobDetector::new(DetectorParams {
        gaussian_fit: true,
        ..cfg.detector
    });
    let mut frame = Frame::new();
    let mut instants: BTreeMap<u64, Vec<Sighting>> = BTreeMap::new();
    // Per camera: the pattern lights' positions once found, and their sums.
    let mut found: Vec<Option<[Pixel; PATTERN_LIGHTS]>> = vec![None; n];
    let mut sums = vec![[[0.0f64; 5]; PATTERN_LIGHTS]; n];
    let mut seen = vec![0usize; n];
    let (mut frames, mut unreadable) = (0usize, 0usize);
    let mut tracked = vec![0usize; n];
    for e in &index {
        let Some(j) = stages.iter().position(|s| s.id == e.camera) else {
            continue;
        };
        if load_frame(&e.file, &mut frame).is_err() {
            unreadable += 1;
            continue;
        }
        frame.timestamp_us = e.timestamp_us;
        frames += 1;
        let _ = stages[j].process(&frame, e.timestamp_us);
        let drone = match stages[j].last_outcome {
            Some(TrackOutcome::Tracked {
                position,
                merged_with_static,
                ..
            }) => {
                tracked[j] += 1;
                if !merged_with_static {
                    instants.entry(e.timestamp_us).or_default().push(Sighting {
                        camera: j,
                        pixel: position,
                    });
                }
                Some(position)
            }
            _ => None,
        };
        if seen[j] < PATTERN_ALL || seen[j] % PATTERN_EVERY == 0 {
            let blobs = detector.detect(&frame, None).to_vec();
            if found[j].is_none() {
                found[j] = Some(find_pattern(cfg, j, &cameras[j], pattern, &blobs).map_err(
                    |reason| FlightError::NoPattern {
                        camera: names[j].clone(),
                        reason,
                    },
                )?);
            }
            if let Some(lights) = &found[j] {
                for (k, q) in lights.iter().enumerate() {
                    let near = blobs
                        .iter()
                        .filter(|b| b.centroid.distance(q) < PATTERN_GATE_PX)
                        .filter(|b| {
                            drone.is_none_or(|d| d.distance(&b.centroid) > 4.0 * PATTERN_GATE_PX)
                        })
                        .min_by(|a, b| a.centroid.distance(q).total_cmp(&b.centroid.distance(q)));
                    if let Some(b) = near {
                        let s = &mut sums[j][k];
                        s[0] += 1.0;
                        s[1] += b.centroid.u;
                        s[2] += b.centroid.v;
                        s[3] += b.centroid.u * b.centroid.u;
                        s[4] += b.centroid.v * b.centroid.v;
                    }
                }
            }
        }
        seen[j] += 1;
    }
    let mut anchors = Vec::new();
    for j in 0..n {
        if found[j].is_none() {
            return Err(FlightError::NoPattern {
                camera: names[j].clone(),
                reason: "no frame of it in the recording".into(),
            });
        }
        for (k, s) in sums[j].iter().enumerate() {
            let m = s[0];
            if m < 3.0 {
                continue;
            }
            let (u, v) = (s[1] / m, s[2] / m);
            let var = ((s[3] / m - u * u).max(0.0) + (s[4] / m - v * v).max(0.0)) / 2.0;
            anchors.push(Anchor {
                camera: j,
                pixel: Pixel::new(u, v),
                point: pattern.lights()[k],
                sigma_px: (var * m / (m - 1.0) / m).sqrt().max(1e-3),
            });
        }
    }
    for (j, name) in names.iter().enumerate() {
        let k = anchors.iter().filter(|a| a.camera == j).count();
        if k < 3 {
            return Err(FlightError::NoPattern {
                camera: name.clone(),
                reason: format!("only {k} of its lights were seen in 3 frames or more"),
            });
        }
    }
    Ok(FlightObservations {
        cameras,
        names,
        sightings: instants.into_values().collect(),
        anchors,
        frames,
        unreadable,
        tracked,
    })
}

/// The pattern's five lights in a camera's image, in pattern order.
fn find_pattern(
    cfg: &Config,
    j: usize,
    cam: &Camera,
    pattern: &LightPattern,
    blobs: &[crate::detect::Blob],
) -> Result<[Pixel; PATTERN_LIGHTS], String> {
    let statics: Vec<Pixel> = cfg.cameras[j]
        .static_lights
        .iter()
        .map(|s| s.position())
        .collect();
    let candidates: Vec<Pixel> = if statics.len() >= PATTERN_LIGHTS {
        statics
    } else {
        blobs.iter().map(|b| b.centroid).collect()
    };
    if candidates.len() < PATTERN_LIGHTS {
        return Err(format!("{} lights in view", candidates.len()));
    }
    if candidates.len() > 12 {
        return Err(format!(
            "{} candidate lights: too many to search",
            candidates.len()
        ));
    }
    let bearings: Vec<Option<CamDir>> = candidates.iter().map(|p| cam.lens.unproject(p)).collect();
    let mut best: Option<(f64, [Pixel; PATTERN_LIGHTS])> = None;
    let n = candidates.len();
    let mut pick = [0usize, 1, 2, 3, 4];
    loop {
        if let Some(b) = pick
            .iter()
            .map(|&i| bearings[i])
            .collect::<Option<Vec<CamDir>>>()
        {
            if let Ok(ids) = pattern.identify(&b, &IdentifyParams::default()) {
                let lights: [Pixel; PATTERN_LIGHTS] = ids.map(|i| candidates[pick[i]]);
                let ordered: Vec<CamDir> = ids.iter().map(|&i| b[i]).collect();
                // The shape must fit a camera pose, not just have the pattern's topology.
                if let Ok(fit) =
                    crate::calib::pose::refine(&cam.pose, &ordered, pattern.lights(), 1e-4)
                {
                    if fit.rms < MAX_PATTERN_FIT_RAD && best.is_none_or(|(s, _)| fit.rms < s) {
                        best = Some((fit.rms, lights));
                    }
                }
            }
        }
        // Next 5-combination of n.
        let mut i = PATTERN_LIGHTS;
        while i > 0 && pick[i - 1] == n - PATTERN_LIGHTS + i - 1 {
            i -= 1;
        }
        if i == 0 {
            break;
        }
        pick[i - 1] += 1;
        for k in i..PATTERN_LIGHTS {
            pick[k] = pick[k - 1] + 1;
        }
    }
    best.map(|b| b.1).ok_or_else(|| {
        format!(
            "no five of its {n} lights fit the pattern within {:.2} mrad from any camera pose",
            MAX_PATTERN_FIT_RAD * 1e3
        )
    })
}
