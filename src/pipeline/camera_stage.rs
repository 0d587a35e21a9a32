//! One camera's stage: the tracker, the pose from the pattern while it is being solved, and the
//! ray through the calibrated lens with its angular sigma (the centroid's noise through the
//! lens's local scale, `camera::pixels_per_radian`).

use std::time::Instant;

use super::detections::{DetectedBlob, Detections, TrackStatus, MAX_BLOBS};
use super::{ranked, PipelineSetup};

use crate::calib::{extrinsics, LightPattern};
use crate::camera::{Camera, LensModel};
use crate::detect::{
    static_lights, BlobDetector, DetectorParams, Frame, TrackOutcome, Tracker, TrackerParams,
};
use crate::fusion::{Observation, Ray};
use crate::geometry::{CamDir, Pixel};

/// Per-camera counters.
#[derive(Debug, Clone, Default)]
pub struct CameraStats {
    pub frames: u64,
    pub tracked: u64,
    pub lost: u64,
    pub ambiguous: u64,
    /// Frames without a ray, by reason.
    pub no_blob: u64,
    pub only_static_lights: u64,
    pub coasting: u64,
    pub pattern_pending: u64,
    /// Tracked, but the pixel gave no ray (outside the lens model's domain).
    pub no_ray: u64,
    /// Sum of detection times, microseconds.
    pub detect_us_sum: u64,
    pub detect_us_max: u64,
}

impl CameraStats {
    /// Why this camera gave no ray in the frames since `before`, most frequent reason first;
    /// `None` if it gave a ray in most of them or had no frames.
    pub fn why_no_ray(&self, before: &CameraStats) -> Option<String> {
        let frames = self.frames.saturating_sub(before.frames);
        let tracked = self.tracked.saturating_sub(before.tracked);
        if frames == 0 || tracked * 2 > frames {
            return None;
        }
        let mut reasons = [
            (
                self.pattern_pending.saturating_sub(before.pattern_pending),
                NoRay::PatternPending.why(),
            ),
            (
                self.only_static_lights
                    .saturating_sub(before.only_static_lights),
                NoRay::OnlyStaticLights.why(),
            ),
            (
                self.no_blob.saturating_sub(before.no_blob),
                NoRay::NoBlob.why(),
            ),
            (
                self.coasting.saturating_sub(before.coasting),
                NoRay::Coasting.why(),
            ),
            (
                self.no_ray.saturating_sub(before.no_ray),
                NoRay::OutsideLens.why(),
            ),
        ];
        let parts = ranked(&mut reasons, |n, why| {
            format!("{why} in {n} of {frames} frames")
        });
        Some(parts.join(", "))
    }
}

/// Why a frame gave no ray: the counters of [`CameraStats`] by reason, and the last frame's
/// reason ([`CameraStage::last_no_ray`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoRay {
    /// The pose is still being solved from the pattern.
    PatternPending,
    /// Every blob was a static light.
    OnlyStaticLights,
    NoBlob,
    /// The light was not found; the tracker coasts on its prediction.
    Coasting,
    /// Tracked, but the pixel is outside the lens model's domain.
    OutsideLens,
}

impl NoRay {
    /// The reason in words, as the status line and the live view say it.
    pub fn why(self) -> &'static str {
        match self {
            NoRay::PatternPending => "waiting for the pattern pose",
            NoRay::OnlyStaticLights => "only static lights seen",
            NoRay::NoBlob => "no blob",
            NoRay::Coasting => "coasting",
            NoRay::OutsideLens => "pixel outside the lens model",
        }
    }
}

/// A centroid's sigma, pixels: the blob's own noise and the camera's floor (what the pixel
/// noise does not explain: pixelisation, the lens model) added in quadrature. A non-finite or
/// negative blob figure counts as none.
pub fn centroid_sigma(blob_sigma_px: f64, floor_px: f64) -> f64 {
    let b = if blob_sigma_px.is_finite() && blob_sigma_px > 0.0 {
        blob_sigma_px
    } else {
        0.0
    };
    b.hypot(floor_px)
}

/// The angular sigma, radians, of a ray in direction `d` of `lens` through a centroid whose
/// own noise is `blob_sigma_px`, with the camera's `floor_px` ([`centroid_sigma`]), through the
/// lens's local scale there; `None` where the lens has no scale or the figure is not finite.
pub fn ray_sigma_rad(
    lens: &impl LensModel,
    d: &CamDir,
    blob_sigma_px: f64,
    floor_px: f64,
) -> Option<f64> {
    let px_per_rad = crate::camera::pixels_per_radian(lens, d)?;
    let sigma = centroid_sigma(blob_sigma_px, floor_px) / px_per_rad;
    sigma.is_finite().then_some(sigma)
}

/// One camera's stage.
pub struct CameraStage {
    pub index: usize,
    pub name: String,
    pub id: u32,
    camera: Camera,
    tracker: Tracker,
    tracker_params: TrackerParams,
    detector_params: DetectorParams,
    centroid_sigma_px: f64,
    /// The vehicle carries a constellation, or there are several vehicles: report the ray of
    /// every candidate blob.
    body: bool,
    /// Several vehicles: every blob of the whole frame, no tracked light.
    every_blob: bool,
    /// Solving the camera's pose from the pattern (`pose = "from pattern"`); no rays until done.
    pending: Option<PatternFix>,
    pub stats: CameraStats,
    pub last_outcome: Option<TrackOutcome>,
    /// Why the last frame gave no ray (`None` when it gave one).
    pub last_no_ray: Option<NoRay>,
}

/// The pose being solved from the first frames that show exactly the pattern's five lights.
struct PatternFix {
    pattern: LightPattern,
    detector: BlobDetector,
    observations: Vec<extrinsics::Observation>,
    /// A few of those frames, to learn the pattern's lights as static lights.
    frames: Vec<Frame>,
    needed: usize,
    seen: u64,
}

/// Frames kept to learn the pattern lights as static lights.
const PATTERN_FRAMES_KEPT: usize = 5;

impl CameraStage {
    /// The stages of every camera (a camera whose pose is to come from the pattern gets it
    /// solved from its first frames; `Config::pipeline_setup` has checked there is a pattern).
    pub fn all(setup: &PipelineSetup) -> Vec<CameraStage> {
        setup
            .cameras
            .iter()
            .enumerate()
            .map(|(index, c)| {
                let pending = match (c.pose_known, &setup.pattern) {
                    (false, Some((p, needed))) => Some(PatternFix {
                        pattern: p.clone(),
                        detector: extrinsics::pattern_detector(),
                        observations: Vec::new(),
                        frames: Vec::new(),
                        needed: *needed,
                        seen: 0,
                    }),
                    _ => None,
                };
                CameraStage {
                    index,
                    name: c.name.clone(),
                    id: c.id,
                    camera: c.camera.clone(),
                    tracker: Tracker::new(c.tracker, c.detector, c.static_lights.clone()),
                    tracker_params: c.tracker,
                    detector_params: c.detector,
                    centroid_sigma_px: c.centroid_sigma_px,
                    body: setup.constellation.is_some() || setup.every_blob,
                    every_blob: setup.every_blob,
                    pending,
                    stats: CameraStats::default(),
                    last_outcome: None,
                    last_no_ray: None,
                }
            })
            .collect()
    }

    /// Whether the camera's pose is known (it is not while it is being solved from the
    /// pattern).
    pub fn pose_known(&self) -> bool {
        self.pending.is_none()
    }

    /// One frame towards the pose from the pattern; true once it is solved.
    fn pattern_frame(&mut self, frame: &Frame) -> bool {
        let Some(p) = self.pending.as_mut() else {
            return true;
        };
        p.seen += 1;
        let name = format!("camera {} frame {}", self.name, frame.seq);
        match extrinsics::observe(&name, frame, &self.camera.lens, &p.pattern, &mut p.detector) {
            Ok(o) => {
                p.observations.push(o);
                if p.frames.len() < PATTERN_FRAMES_KEPT {
                    p.frames.push(frame.clone());
                }
            }
            Err(e) => {
                if p.seen % 300 == 1 {
                    tracing::info!(camera = %self.name, "waiting for the pattern (the drone's light off): {e}");
                }
            }
        }
        if p.observations.len() < p.needed {
            return false;
        }
        let sigma = self.centroid_sigma_px / self.camera.lens.intrinsics().fx;
        match extrinsics::solve(&p.observations, &p.pattern, None, sigma) {
            Ok((_, ours)) => {
                self.camera.pose = ours.pose;
                let c = ours.pose.centre.0;
                tracing::info!(
                    camera = %self.name,
                    "pose from the pattern ({} frames): centre ({:.4}, {:.4}, {:.4}) m, 1 sigma {:.2} mm, {:.4} deg, RMS residual {:.4} deg",
                    p.observations.len(),
                    c.x,
                    c.y,
                    c.z,
                    ours.position_sigma().max() * 1e3,
                    ours.rotation_sigma().to_degrees(),
                    ours.rms.to_degrees()
                );
                // The pattern's lights stay lit: the tracker must know them.
                let mut det = BlobDetector::new(self.detector_params);
                let mut statics = self.tracker.static_lights().to_vec();
                for l in static_lights::learn(&p.frames, &mut det, None, 2.0) {
                    if !statics
                        .iter()
                        .any(|s| s.position().distance(&l.position()) < s.radius)
                    {
                        statics.push(l);
                    }
                }
                self.tracker = Tracker::new(self.tracker_params, self.detector_params, statics);
                self.pending = None;
                true
            }
            Err(e) => {
                tracing::warn!(camera = %self.name, "pose from the pattern failed, starting again: {e}");
                p.observations.clear();
                p.frames.clear();
                false
            }
        }
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The tracker (its last window and candidates, its static lights), for the live view.
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// The ray through a pixel whose centroid noise is `blob_sigma_px` (the detector's, from
    /// the blob's own signal and noise), with its angular sigma: that noise and the camera's
    /// `centroid_sigma_px` floor added in quadrature, through the lens's local scale.
    pub fn ray(&self, px: Pixel, blob_sigma_px: f64) -> Option<Ray> {
        let d = self.camera.lens.unproject(&px)?;
        let sigma = ray_sigma_rad(&self.camera.lens, &d, blob_sigma_px, self.centroid_sigma_px)?;
        Some(Ray {
            origin: self.camera.pose.centre,
            dir: self.camera.pose.dir_to_room(&d),
            sigma,
        })
    }

    /// Tracks the light in a frame and reports it (no ray while the pose is being solved from
    /// the pattern): [`Self::detect`], then [`Self::observe`].
    pub fn process(&mut self, frame: &Frame, arrival_us: u64) -> Observation {
        let d = self.detect(frame);
        self.observe(&d, arrival_us)
    }

    /// The tracker on a frame: what it found, before the lens (a camera node publishes this).
    pub fn detect(&mut self, frame: &Frame) -> Detections {
        if self.pending.is_some() {
            self.pattern_frame(frame);
            self.last_outcome = None;
            return Detections::empty(
                frame.camera,
                frame.seq,
                frame.timestamp_us,
                TrackStatus::PatternPending,
            );
        }
        let t0 = Instant::now();
        if self.every_blob {
            return self.detect_every_blob(frame, t0);
        }
        let outcome = self.tracker.update(frame);
        let detect_us = t0.elapsed().as_micros().min(u32::MAX as u128) as u32;
        let mut d = Detections::empty(
            frame.camera,
            frame.seq,
            frame.timestamp_us,
            TrackStatus::Lost,
        );
        d.detect_us = detect_us;
        d.static_lights_seen = self.tracker.static_lights_seen().min(u32::MAX as usize) as u32;
        match outcome {
            TrackOutcome::Tracked { .. } if self.body => {
                d.status = TrackStatus::Tracked;
                d.blobs = self.candidate_detections();
                d.candidates = d.blobs.len() as u32;
            }
            TrackOutcome::Tracked {
                position,
                blob,
                candidates,
                ..
            } => {
                d.status = TrackStatus::Tracked;
                d.blobs = vec![DetectedBlob::isotropic(
                    position,
                    blob.sigma_px,
                    blob.flux,
                    blob.area,
                )];
                d.candidates = candidates.min(u32::MAX as usize) as u32;
            }
            TrackOutcome::Coasting { .. } => d.status = TrackStatus::Coasting,
            TrackOutcome::Lost => d.status = TrackStatus::Lost,
        }
        self.last_outcome = Some(outcome);
        d
    }

    /// The tracker's candidate blobs of the last frame, brightest first, as detections.
    fn candidate_detections(&self) -> Vec<DetectedBlob> {
        self.tracker
            .candidate_blobs()
            .into_iter()
            .take(MAX_BLOBS)
            .map(|(px, b)| DetectedBlob::isotropic(px, b.sigma_px, b.flux, b.area))
            .collect()
    }

    /// Every blob of the frame (several vehicles).
    fn detect_every_blob(&mut self, frame: &Frame, t0: Instant) -> Detections {
        let n = self.tracker.gather_all(frame);
        let mut d = Detections::empty(
            frame.camera,
            frame.seq,
            frame.timestamp_us,
            if n > 0 {
                TrackStatus::Tracked
            } else {
                TrackStatus::Lost
            },
        );
        d.blobs = self.candidate_detections();
        d.candidates = d.blobs.len() as u32;
        d.static_lights_seen = self.tracker.static_lights_seen().min(u32::MAX as usize) as u32;
        d.detect_us = t0.elapsed().as_micros().min(u32::MAX as u128) as u32;
        self.last_outcome = None;
        d
    }

    /// Detections made into rays through the lens, with the counters kept: the same whether
    /// `d` came from [`Self::detect`] here or from a camera node on another host.
    pub fn observe(&mut self, d: &Detections, arrival_us: u64) -> Observation {
        self.stats.frames += 1;
        let mut lights = Vec::new();
        let mut light_flux = Vec::new();
        let (ray, no_ray) = match d.status {
            TrackStatus::PatternPending => {
                self.stats.pattern_pending += 1;
                (None, Some(NoRay::PatternPending))
            }
            TrackStatus::Tracked if self.body => {
                for b in d.blobs.iter().take(MAX_BLOBS) {
                    if let Some(r) = self.ray(b.centroid, b.sigma_px()) {
                        lights.push(r);
                        light_flux.push(b.flux);
                    }
                }
                if lights.is_empty() {
                    self.stats.no_ray += 1;
                    (None, Some(NoRay::OutsideLens))
                } else {
                    self.stats.tracked += 1;
                    (None, None)
                }
            }
            TrackStatus::Tracked => {
                if d.candidates > 1 {
                    self.stats.ambiguous += 1;
                }
                let ray = d
                    .blobs
                    .first()
                    .and_then(|b| self.ray(b.centroid, b.sigma_px()));
                if ray.is_some() {
                    self.stats.tracked += 1;
                    (ray, None)
                } else {
                    self.stats.no_ray += 1;
                    (ray, Some(NoRay::OutsideLens))
                }
            }
            TrackStatus::Coasting => {
                self.stats.lost += 1;
                self.stats.coasting += 1;
                (None, Some(NoRay::Coasting))
            }
            TrackStatus::Lost => {
                self.stats.lost += 1;
                if d.static_lights_seen > 0 {
                    self.stats.only_static_lights += 1;
                    (None, Some(NoRay::OnlyStaticLights))
                } else {
                    self.stats.no_blob += 1;
                    (None, Some(NoRay::NoBlob))
                }
            }
        };
        if d.status != TrackStatus::PatternPending {
            let us = u64::from(d.detect_us);
            self.stats.detect_us_sum += us;
            self.stats.detect_us_max = self.stats.detect_us_max.max(us);
        }
        self.last_no_ray = no_ray;
        Observation {
            camera: self.index,
            capture_us: d.capture_us,
            arrival_us,
            ray,
            lights,
            light_flux,
        }
    }
}
