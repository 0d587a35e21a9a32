//! The stages between frames and estimates, as plain values, shared by `run` and `replay`.
//!
//! [`CameraStage`]: one camera's tracker, and the pixel -> room-frame ray through the calibrated
//! lens (never a pinhole approximation), with the ray's angular noise from the centroid noise
//! and the lens' local scale. [`Fuser`]: rays grouped by capture time, triangulated, filtered;
//! its output is what the link sends.

use std::time::Instant;

use crate::calib::{extrinsics, LightPattern};
use crate::camera::{Camera, LensModel};
use crate::detect::{
    static_lights, BlobDetector, DetectorParams, Frame, StaticLight, TrackOutcome, Tracker,
    TrackerParams,
};
use crate::fusion::FusionConfig;
use crate::fusion::OutgoingEstimate;
use crate::fusion::{Associator, Fix, Observation, PositionFilter, Ray, Update};
use crate::geometry::{CamDir, Pixel, RoomPoint};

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
                "waiting for the pattern pose",
            ),
            (
                self.only_static_lights
                    .saturating_sub(before.only_static_lights),
                "only static lights seen",
            ),
            (self.no_blob.saturating_sub(before.no_blob), "no blob"),
            (self.coasting.saturating_sub(before.coasting), "coasting"),
            (
                self.no_ray.saturating_sub(before.no_ray),
                "pixel outside the lens model",
            ),
        ];
        let parts = ranked(&mut reasons, |n, why| {
            format!("{why} in {n} of {frames} frames")
        });
        Some(parts.join(", "))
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
    /// Solving the camera's pose from the pattern (`pose = "from pattern"`); no rays until done.
    pending: Option<PatternFix>,
    pub stats: CameraStats,
    pub last_outcome: Option<TrackOutcome>,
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

/// What one camera's stage is built from (assembled by `Config::pipeline_setup`).
#[derive(Debug, Clone)]
pub struct CameraSetup {
    pub name: String,
    pub id: u32,
    /// At its tracking resolution; the identity pose at the origin while `pose_known` is false.
    pub camera: Camera,
    /// False while the pose is to come from the pattern.
    pub pose_known: bool,
    pub detector: DetectorParams,
    pub tracker: TrackerParams,
    pub static_lights: Vec<StaticLight>,
    pub centroid_sigma_px: f64,
}

/// What the stages are built from: every camera, the pattern for the poses still to solve (with
/// how many frames to average), and the fusion settings.
#[derive(Debug, Clone)]
pub struct PipelineSetup {
    pub cameras: Vec<CameraSetup>,
    pub pattern: Option<(LightPattern, usize)>,
    pub fusion: FusionConfig,
    /// The link's lost-track timeout: the filter restarts after a silence this long.
    pub lost_timeout_us: u64,
}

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
                    pending,
                    stats: CameraStats::default(),
                    last_outcome: None,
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
    /// the pattern).
    pub fn process(&mut self, frame: &Frame, arrival_us: u64) -> Observation {
        if self.pending.is_some() {
            self.stats.frames += 1;
            self.stats.pattern_pending += 1;
            self.pattern_frame(frame);
            self.last_outcome = None;
            return Observation {
                camera: self.index,
                capture_us: frame.timestamp_us,
                arrival_us,
                ray: None,
            };
        }
        let t0 = Instant::now();
        let outcome = self.tracker.update(frame);
        let us = t0.elapsed().as_micros() as u64;
        self.stats.frames += 1;
        self.stats.detect_us_sum += us;
        self.stats.detect_us_max = self.stats.detect_us_max.max(us);
        let ray = match outcome {
            TrackOutcome::Tracked {
                position,
                blob,
                candidates,
                ..
            } => {
                if candidates > 1 {
                    self.stats.ambiguous += 1;
                }
                let ray = self.ray(position, blob.sigma_px);
                if ray.is_some() {
                    self.stats.tracked += 1;
                } else {
                    self.stats.no_ray += 1;
                }
                ray
            }
            TrackOutcome::Coasting { .. } => {
                self.stats.lost += 1;
                self.stats.coasting += 1;
                None
            }
            TrackOutcome::Lost => {
                self.stats.lost += 1;
                if self.tracker.static_lights_seen() > 0 {
                    self.stats.only_static_lights += 1;
                } else {
                    self.stats.no_blob += 1;
                }
                None
            }
        };
        self.last_outcome = Some(outcome);
        Observation {
            camera: self.index,
            capture_us: frame.timestamp_us,
            arrival_us,
            ray,
        }
    }
}

/// Fusion counters.
#[derive(Debug, Clone, Default)]
pub struct FusionStats {
    pub groups: u64,
    pub fixes: u64,
    pub no_fix: u64,
    pub rays_rejected: u64,
    pub filter_rejected: u64,
    pub resets: u64,
    /// Single rays fused by the filter (cameras not triggered together).
    pub single_rays: u64,
    /// Single rays not fused because no other camera had seen the light within
    /// `lost_timeout_ms` (one camera alone cannot hold the position along its ray).
    pub single_rays_refused: u64,
    /// Fixes older than the filter's state, dropped.
    pub out_of_order: u64,
    /// Groups without a fix, by reason.
    pub too_few_rays: u64,
    pub near_parallel: u64,
    pub rays_miss: u64,
    pub other_no_fix: u64,
}

impl FusionStats {
    /// Why the fuser made no estimate from the groups since `before`, largest count first.
    pub fn why_no_estimate(&self, before: &FusionStats) -> String {
        let d = |a: u64, b: u64| a.saturating_sub(b);
        let mut reasons = [
            (
                d(self.too_few_rays, before.too_few_rays),
                "fewer than 2 cameras with a ray",
            ),
            (
                d(self.near_parallel, before.near_parallel),
                "rays too parallel (fusion.triangulation.min_parallax_deg)",
            ),
            (
                d(self.rays_miss, before.rays_miss),
                "rays miss each other (fusion.triangulation.max_residual_deg)",
            ),
            (
                d(self.rays_rejected, before.rays_rejected),
                "rays dropped as outliers",
            ),
            (
                d(self.filter_rejected, before.filter_rejected),
                "fixes outside the filter's gate (fusion.gate_sigma)",
            ),
            (
                d(self.single_rays_refused, before.single_rays_refused),
                "single rays with no other camera recent",
            ),
            (
                d(self.out_of_order, before.out_of_order),
                "fixes older than the last",
            ),
            (
                d(self.other_no_fix, before.other_no_fix),
                "other triangulation failures",
            ),
        ];
        let groups = d(self.groups, before.groups);
        let parts = ranked(&mut reasons, |n, why| format!("{why} ({n})"));
        if parts.is_empty() {
            format!("{groups} groups of rays, none gave a reason")
        } else {
            format!("{groups} groups of rays: {}", parts.join(", "))
        }
    }
}

/// The reasons with a non-zero count, the most frequent first, each worded by `say`.
fn ranked(reasons: &mut [(u64, &str)], say: impl Fn(u64, &str) -> String) -> Vec<String> {
    reasons.sort_by_key(|r| std::cmp::Reverse(r.0));
    reasons
        .iter()
        .filter(|r| r.0 > 0)
        .map(|(n, why)| say(*n, why))
        .collect()
}

/// One estimate with the raw fix it came from (`None` for a single ray fused by the filter).
#[derive(Debug, Clone)]
pub struct FusedEstimate {
    pub estimate: OutgoingEstimate,
    pub fix: Option<Fix>,
    pub cameras: Vec<usize>,
}

/// Rays of different cameras at most this far apart in capture time may start the filter when
/// the cameras are not triggered together, microseconds.
const INIT_WINDOW_US: u64 = 50_000;
/// Speed assumed when initialising from rays taken at different times, m/s.
const INIT_SPEED: f64 = 2.0;

/// Grouping, triangulation and filtering.
pub struct Fuser {
    assoc: Associator,
    filter: PositionFilter,
    params: crate::fusion::TriangulationParams,
    latest: Vec<Option<(u64, Ray)>>,
    seq: u64,
    pub stats: FusionStats,
}

impl Fuser {
    pub fn new(setup: &PipelineSetup) -> Self {
        let f = &setup.fusion;
        let n = setup.cameras.len();
        Self {
            assoc: Associator::new(n, f.group_window_us, f.group_timeout_us, f.triangulation),
            filter: PositionFilter::new(f.accel_noise, f.gate_sigma, setup.lost_timeout_us),
            params: f.triangulation,
            latest: vec![None; n],
            seq: 0,
            stats: FusionStats::default(),
        }
    }

    /// The filter's epoch (its restarts so far).
    pub fn epoch(&self) -> u32 {
        self.filter.epoch()
    }

    /// Adds an observation; returns the estimates it completed.
    pub fn push(&mut self, o: Observation, now_us: u64) -> Vec<FusedEstimate> {
        let mut out = Vec::new();
        for g in self.assoc.push(o) {
            self.stats.groups += 1;
            self.stats.rays_rejected += g.rejected as u64;
            for (c, r) in &g.rays {
                if let Some(slot) = self.latest.get_mut(*c) {
                    *slot = Some((g.capture_us, *r));
                }
            }
            let epoch_before = self.filter.epoch();
            let (update, fix, cameras) = match g.fix {
                Ok(fix) => {
                    self.stats.fixes += 1;
                    let u = self
                        .filter
                        .update(g.capture_us, &fix.position.0, &fix.covariance);
                    (u, Some(fix), g.cameras)
                }
                Err(_) if g.rays.len() == 1 => {
                    // A camera not triggered with the others: fuse its ray alone when the
                    // filter has a state, else try to start it from every camera's latest ray.
                    let (c, r) = g.rays[0];
                    let max_gap_us = self.filter.max_gap_us();
                    let others_recent = self.latest.iter().enumerate().any(|(i, l)| {
                        i != c && l.is_some_and(|(t, _)| g.capture_us.abs_diff(t) <= max_gap_us)
                    });
                    if self.filter.is_initialised() && !others_recent {
                        self.stats.single_rays_refused += 1;
                        continue;
                    }
                    if self.filter.is_initialised() {
                        self.stats.single_rays += 1;
                        let u = self.filter.update_ray(
                            g.capture_us,
                            &r.origin.0,
                            r.dir.as_vector(),
                            r.sigma,
                        );
                        (u, None, vec![c])
                    } else {
                        let recent: Vec<(usize, Ray)> = self
                            .latest
                            .iter()
                            .enumerate()
                            .filter_map(|(i, l)| {
                                l.filter(|(t, _)| g.capture_us.saturating_sub(*t) <= INIT_WINDOW_US)
                                    .map(|(_, r)| (i, r))
                            })
                            .collect();
                        let spread = self
                            .latest
                            .iter()
                            .flatten()
                            .map(|(t, _)| g.capture_us.saturating_sub(*t))
                            .filter(|d| *d <= INIT_WINDOW_US)
                            .max()
                            .unwrap_or(0);
                        match crate::fusion::associate::triangulate_rejecting(recent, &self.params)
                        {
                            (Ok(fix), cams, _) => {
                                let blur = (INIT_SPEED * spread as f64 * 1e-6).powi(2);
                                let cov = fix.covariance + nalgebra::Matrix3::identity() * blur;
                                let u = self.filter.update(g.capture_us, &fix.position.0, &cov);
                                (u, Some(fix), cams)
                            }
                            _ => {
                                self.stats.no_fix += 1;
                                self.stats.too_few_rays += 1;
                                continue;
                            }
                        }
                    }
                }
                Err(e) => {
                    self.stats.no_fix += 1;
                    use crate::fusion::TriangulationError as T;
                    match e {
                        T::InsufficientRays { .. } => self.stats.too_few_rays += 1,
                        T::NearParallel { .. } => self.stats.near_parallel += 1,
                        T::RaysMiss { .. } => self.stats.rays_miss += 1,
                        _ => self.stats.other_no_fix += 1,
                    }
                    continue;
                }
            };
            match update {
                Update::Rejected { .. } => {
                    self.stats.filter_rejected += 1;
                    continue;
                }
                Update::OutOfOrder => {
                    self.stats.out_of_order += 1;
                    continue;
                }
                Update::Accepted | Update::Initialised => {}
            }
            if self.filter.epoch() != epoch_before {
                self.stats.resets += 1;
            }
            self.seq += 1;
            out.push(FusedEstimate {
                estimate: OutgoingEstimate {
                    seq: self.seq,
                    capture_us: g.capture_us,
                    made_us: now_us,
                    arrival_us: g.arrival_us,
                    position: RoomPoint(self.filter.position()),
                    covariance: self.filter.position_covariance(),
                    velocity: self.filter.velocity(),
                    velocity_covariance: self.filter.velocity_covariance(),
                    reset_epoch: self.filter.epoch(),
                    cameras: cameras.len() as u8,
                },
                fix,
                cameras,
            });
        }
        out
    }
}
