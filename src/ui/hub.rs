//! What the live view shows, kept up to date by the pipeline without ever making it wait: each
//! camera's newest state and thumbnail, the newest estimate and the track behind it. Writers
//! use `try_lock` and skip an update rather than wait for a reader. At most every
//! [`THUMBNAIL_PERIOD_US`] a camera copies its frame in (about a twentieth of a detection),
//! after the frame's observation has gone to fusion; the view's own thread shrinks it into the
//! thumbnail ([`UiHub::refresh_thumbnail`]), so the pipeline never pays for the shrinking.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use crate::camera::Camera;
use crate::detect::{Frame, Roi, TrackOutcome};
use crate::fusion::{Observation, OutgoingEstimate, Ray};
use crate::geometry::{Pixel, RoomPoint};
use crate::link::LinkStats;
use crate::pipeline::{CameraStage, Detections, PipelineSetup, TrackStatus};

use super::thumbnail::Thumbnail;

/// A new thumbnail at most this often per camera, microseconds (5 per second).
pub const THUMBNAIL_PERIOD_US: u64 = 200_000;
/// The track shown: this many seconds of estimates.
pub const TRACK_SECONDS: f64 = 10.0;
/// Track points closer in capture time than this are thinned out, microseconds.
const TRACK_SPACING_US: u64 = 20_000;
/// At most this many candidate blobs are kept per camera.
const MAX_BLOBS: usize = 16;

/// How a camera's last frame went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Tracking {
    /// No frame yet.
    Waiting,
    /// Its pose is being solved from the pattern.
    PosePending,
    Tracked,
    Coasting,
    Lost,
}

/// One camera as the view knows it.
#[derive(Debug, Clone)]
pub struct CameraView {
    pub name: String,
    pub width: u32,
    pub height: u32,
    /// The calibrated camera once its pose is known.
    pub camera: Option<Camera>,
    pub tracking: Tracking,
    /// Why the last frame gave no ray, in words (`None` when it gave one).
    pub why: Option<String>,
    /// The candidate blobs of the last frame, the window searched, the static lights (centre,
    /// radius), the tracked position.
    pub blobs: Vec<Pixel>,
    pub window: Option<Roi>,
    pub statics: Vec<(Pixel, f64)>,
    pub tracked_at: Option<Pixel>,
    /// The rays of the last frame: the tracked light's, or with a constellation every blob's.
    pub rays: Vec<Ray>,
    pub frames: u64,
    pub detect_us_sum: u64,
    /// Our clock at the last frame, microseconds.
    pub last_frame_us: u64,
    /// The newest frame copied for a thumbnail, and whether the view has yet to shrink it.
    pub shown: Frame,
    pub shown_fresh: bool,
    /// Our clock when `shown` was copied.
    pub shown_us: u64,
    pub thumbnail: Thumbnail,
    /// Bumped with every new thumbnail.
    pub thumbnail_seq: u64,
}

/// One point of the track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackPoint {
    pub capture_us: u64,
    pub position: RoomPoint,
    /// The largest one-sigma axis, metres.
    pub sigma_m: f64,
}

/// One vehicle of several, as the view shows it.
#[derive(Debug, Clone)]
pub struct VehicleView {
    pub name: String,
    pub estimate: Option<(OutgoingEstimate, u64)>,
    pub link: Option<Arc<LinkStats>>,
}

/// The shared state.
pub struct UiHub {
    pub cameras: Vec<Mutex<CameraView>>,
    pub estimate: Mutex<Option<(OutgoingEstimate, u64)>>,
    pub track: Mutex<VecDeque<TrackPoint>>,
    pub link: Mutex<Option<Arc<LinkStats>>>,
    /// With several vehicles: each one's name, newest estimate (and when it was made, our
    /// clock) and link; empty with one vehicle (`estimate` and `link` are its).
    pub vehicles: Mutex<Vec<VehicleView>>,
    /// The pattern's lights, room frame.
    pub pattern: Vec<RoomPoint>,
    /// `fusion.triangulation.min_parallax_deg`, radians, for the covered volume.
    pub min_parallax_rad: f64,
    /// The room's heading, degrees (for the autopilot's NED position beside ours).
    pub heading_deg: f64,
}

impl UiHub {
    /// The hub of these stages (their cameras as they start: a pose still to come from the
    /// pattern appears once solved).
    pub fn new<'a>(
        stages: impl IntoIterator<Item = &'a CameraStage>,
        setup: &PipelineSetup,
        heading_deg: f64,
    ) -> Arc<Self> {
        let pattern = setup
            .pattern
            .as_ref()
            .map(|(p, _)| p.lights().to_vec())
            .unwrap_or_default();
        let min_parallax_rad = setup.fusion.triangulation.min_parallax_deg.to_radians();
        // One slot per camera of the config, at its index (the stages' `index`): local and
        // remote cameras are looked up by it. A view built from the local stages alone put a
        // local camera in another's slot, and never showed the remote ones.
        let mut ordered: Vec<&CameraStage> = stages.into_iter().collect();
        ordered.sort_by_key(|s| s.index);
        if !ordered.iter().enumerate().all(|(i, s)| s.index == i) {
            tracing::warn!(
                "live view: not every camera of the config has a stage; slots may be off"
            );
        }
        let cameras = ordered
            .into_iter()
            .map(|s| {
                let c = s.camera();
                Mutex::new(CameraView {
                    name: s.name.clone(),
                    width: c.width,
                    height: c.height,
                    camera: s.pose_known().then(|| c.clone()),
                    tracking: Tracking::Waiting,
                    why: None,
                    blobs: Vec::new(),
                    window: None,
                    statics: Vec::new(),
                    tracked_at: None,
                    rays: Vec::new(),
                    frames: 0,
                    detect_us_sum: 0,
                    last_frame_us: 0,
                    shown: Frame::new(),
                    shown_fresh: false,
                    shown_us: 0,
                    thumbnail: Thumbnail::default(),
                    thumbnail_seq: 0,
                })
            })
            .collect();
        Arc::new(Self {
            cameras,
            estimate: Mutex::new(None),
            track: Mutex::new(VecDeque::new()),
            link: Mutex::new(None),
            vehicles: Mutex::new(Vec::new()),
            pattern,
            min_parallax_rad,
            heading_deg,
        })
    }

    /// After `stage` processed `frame` into `obs` at `now_us` (our clock). Skipped when the
    /// view is reading this camera.
    pub fn camera_frame(&self, stage: &CameraStage, frame: &Frame, obs: &Observation, now_us: u64) {
        let Some(slot) = self.cameras.get(stage.index) else {
            return;
        };
        let Ok(mut v) = slot.try_lock() else {
            return;
        };
        let tracker = stage.tracker();
        v.frames = stage.stats.frames;
        v.detect_us_sum = stage.stats.detect_us_sum;
        v.last_frame_us = now_us;
        v.rays.clear();
        v.rays.extend(obs.ray);
        v.rays.extend(obs.lights.iter().take(MAX_BLOBS).copied());
        v.window = tracker.window();
        v.blobs.clear();
        v.blobs.extend(tracker.candidates().take(MAX_BLOBS));
        let (tracking, at) = match (stage.pose_known(), &stage.last_outcome) {
            (false, _) => (Tracking::PosePending, None),
            (true, Some(TrackOutcome::Tracked { position, .. })) => {
                (Tracking::Tracked, Some(*position))
            }
            (true, Some(TrackOutcome::Coasting { .. })) => (Tracking::Coasting, None),
            // Every blob of the frame (several vehicles): no one light is tracked, and the
            // camera sees what it gave rays of.
            (true, None) if !obs.lights.is_empty() => (Tracking::Tracked, None),
            (true, Some(TrackOutcome::Lost)) | (true, None) => (Tracking::Lost, None),
        };
        v.tracking = tracking;
        v.tracked_at = at;
        v.why = stage.last_no_ray.map(|r| r.why().to_string());
        if v.camera.is_none() && stage.pose_known() {
            v.camera = Some(stage.camera().clone());
        }
        if now_us.saturating_sub(v.shown_us) >= THUMBNAIL_PERIOD_US || v.shown_us == 0 {
            v.statics.clear();
            v.statics.extend(
                tracker
                    .static_lights()
                    .iter()
                    .map(|s| (s.position(), s.radius)),
            );
            // A copy into the buffer kept from the last time (no allocation once sized).
            if v.shown
                .set_grey(frame.width(), frame.height(), frame.data(), frame.stride())
                .is_ok()
            {
                v.shown_fresh = true;
                v.shown_us = now_us;
            }
        }
    }

    /// After a remote camera's detections `d` (from its camera node, no frame here) made `obs`
    /// at `now_us`: its blobs, rays and tracking, without a thumbnail. Skipped when the view is
    /// reading this camera.
    pub fn camera_detections(
        &self,
        stage: &CameraStage,
        d: &Detections,
        obs: &Observation,
        now_us: u64,
    ) {
        let Some(slot) = self.cameras.get(stage.index) else {
            return;
        };
        let Ok(mut v) = slot.try_lock() else {
            return;
        };
        v.frames = stage.stats.frames;
        v.detect_us_sum = v.detect_us_sum.saturating_add(u64::from(d.detect_us));
        v.last_frame_us = now_us;
        v.rays.clear();
        v.rays.extend(obs.ray);
        v.rays.extend(obs.lights.iter().take(MAX_BLOBS).copied());
        v.window = None;
        v.blobs.clear();
        v.blobs
            .extend(d.blobs.iter().take(MAX_BLOBS).map(|b| b.centroid));
        let (tracking, at) = match d.status {
            TrackStatus::PatternPending => (Tracking::PosePending, None),
            TrackStatus::Tracked => (Tracking::Tracked, d.blobs.first().map(|b| b.centroid)),
            TrackStatus::Coasting => (Tracking::Coasting, None),
            TrackStatus::Lost => (Tracking::Lost, None),
        };
        v.tracking = tracking;
        v.tracked_at = at;
        v.why = stage.last_no_ray.map(|r| r.why().to_string());
        if v.camera.is_none() && stage.pose_known() {
            v.camera = Some(stage.camera().clone());
        }
    }

    /// Shrinks camera `camera`'s newest copied frame into its thumbnail, when there is one the
    /// view has not shrunk yet; called by the view (its thread), never by the pipeline. The
    /// frame is swapped out with `scratch` under the lock and shrunk outside it, into
    /// `spare`, which then takes the thumbnail's place: the camera's `try_lock` finds the slot
    /// busy only for those swaps, and the buffers are reused. Whether a new thumbnail is there.
    pub fn refresh_thumbnail(
        &self,
        camera: usize,
        scratch: &mut Frame,
        spare: &mut Thumbnail,
    ) -> bool {
        let Some(slot) = self.cameras.get(camera) else {
            return false;
        };
        {
            let Ok(mut v) = slot.lock() else {
                return false;
            };
            if !v.shown_fresh {
                return false;
            }
            std::mem::swap(&mut v.shown, scratch);
            v.shown_fresh = false;
        }
        spare.shrink_from(scratch);
        let Ok(mut v) = slot.lock() else {
            return false;
        };
        std::mem::swap(&mut v.thumbnail, spare);
        v.thumbnail_seq += 1;
        true
    }

    /// A new estimate, made at `now_us` (our clock).
    pub fn estimate(&self, est: &OutgoingEstimate, now_us: u64) {
        if let Ok(mut e) = self.estimate.try_lock() {
            *e = Some((*est, now_us));
        }
        let Ok(mut t) = self.track.try_lock() else {
            return;
        };
        if t.back().is_some_and(|b| {
            est.capture_us > b.capture_us && est.capture_us - b.capture_us < TRACK_SPACING_US
        }) {
            return;
        }
        // A restart of the clock (a looping replay) starts the track again.
        if t.back().is_some_and(|b| est.capture_us < b.capture_us) {
            t.clear();
        }
        let sigma = est.covariance.diagonal().map(|v| v.max(0.0).sqrt()).max();
        t.push_back(TrackPoint {
            capture_us: est.capture_us,
            position: est.position,
            sigma_m: sigma,
        });
        let keep_from = est.capture_us.saturating_sub((TRACK_SECONDS * 1e6) as u64);
        while t.front().is_some_and(|f| f.capture_us < keep_from) {
            t.pop_front();
        }
    }

    /// Several vehicles: their names and links, in the config's order (the first's estimate
    /// and link are also `estimate` and `link`).
    pub fn set_vehicles(&self, vehicles: &[(String, Arc<LinkStats>)]) {
        if let Ok(mut v) = self.vehicles.lock() {
            *v = vehicles
                .iter()
                .map(|(name, link)| VehicleView {
                    name: name.clone(),
                    estimate: None,
                    link: Some(link.clone()),
                })
                .collect();
        }
    }

    /// Vehicle `i`'s new estimate, made at `now_us`; the first's is also the main one.
    pub fn vehicle_estimate(&self, i: usize, est: &OutgoingEstimate, now_us: u64) {
        if i == 0 {
            self.estimate(est, now_us);
        }
        if let Ok(mut v) = self.vehicles.try_lock() {
            if let Some(slot) = v.get_mut(i) {
                slot.estimate = Some((*est, now_us));
            }
        }
    }

    /// The link whose state the view shows.
    pub fn set_link(&self, link: Arc<LinkStats>) {
        if let Ok(mut l) = self.link.lock() {
            *l = Some(link);
        }
    }
}
