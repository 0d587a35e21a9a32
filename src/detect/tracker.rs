//! Following the drone's light from frame to frame.
//!
//! The seed method's tracker: search a square window of 1/3 of the image side (configurable)
//! centred on the prediction from constant pixel velocity; update the pixel velocity after each
//! detection; when the light is not in the window, search the whole frame. Added here: static
//! lights are handled by position (see [`super::static_lights`]); several candidates in the
//! window are resolved by distance to the prediction and the ambiguity is reported; a light
//! missing for a few frames is coasted on the prediction before the track is declared lost.

use serde::{Deserialize, Serialize};

use super::blobs::{Background, Blob, BlobDetector, DetectorParams, Roi};
use super::frame::Frame;
use super::static_lights::{Separation, StaticLight};
use crate::geometry::Pixel;

/// Tracker settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerParams {
    /// Side of the search window as a fraction of the image's shorter side.
    pub window_fraction: f64,
    /// Frames without a detection that are bridged by the prediction before the track is lost.
    pub coast_frames: u32,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self {
            window_fraction: 1.0 / 3.0,
            coast_frames: 3,
        }
    }
}

/// The tracker's answer for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrackOutcome {
    Tracked {
        /// The drone light's position (after separating a merged static light).
        position: Pixel,
        /// The blob it came from.
        blob: Blob,
        /// Candidates found in the searched region (more than 1: ambiguous).
        candidates: usize,
        /// The whole frame had to be searched.
        full_search: bool,
        /// The light had merged with a static light, whose contribution was removed.
        merged_with_static: bool,
    },
    /// Not seen in this frame; predicted position while the track is kept.
    Coasting { predicted: Pixel, missed: u32 },
    /// No track.
    Lost,
}

#[derive(Debug, Clone, Copy)]
struct State {
    pos: Pixel,
    /// Pixels per microsecond.
    vel: (f64, f64),
    t_us: u64,
    missed: u32,
}

/// The tracker of one camera.
#[derive(Debug, Clone)]
pub struct Tracker {
    pub params: TrackerParams,
    detector: BlobDetector,
    statics: Vec<StaticLight>,
    state: Option<State>,
    candidates: Vec<(Pixel, Blob, bool)>,
    /// Blobs of the last frame that were static lights (the reason a frame has no candidate).
    statics_seen: usize,
    /// The tracking window searched in the last frame (`None`: none, or the whole image).
    window: Option<Roi>,
    /// Every blob's search ([`Tracker::gather_all`]): the box around the blobs and how many
    /// there were, and the band of rows outside it that the next frame searches.
    all_box: Option<(Roi, usize)>,
    sweep: u32,
}

/// [`Tracker::gather_all`] sweeps the frame outside the box around its lights in this many
/// bands of rows, one a frame: a light that comes into view outside the box is found within
/// this many frames.
pub const SWEEP_BANDS: u32 = 8;

/// Rows each band of the sweep reaches into its neighbours: a blob shorter than this that one
/// band cuts lies whole in the next.
pub const SWEEP_OVERLAP: u32 = 16;

impl Tracker {
    pub fn new(params: TrackerParams, detector: DetectorParams, statics: Vec<StaticLight>) -> Self {
        Self {
            params,
            detector: BlobDetector::new(detector),
            statics,
            state: None,
            candidates: Vec::with_capacity(16),
            statics_seen: 0,
            window: None,
            all_box: None,
            sweep: 0,
        }
    }

    pub fn static_lights(&self) -> &[StaticLight] {
        &self.statics
    }

    /// Forgets the track.
    pub fn reset(&mut self) {
        self.state = None;
    }

    fn predict(&self, t_us: u64) -> Option<Pixel> {
        self.state.map(|s| {
            let dt = t_us.saturating_sub(s.t_us) as f64;
            Pixel::new(s.pos.u + s.vel.0 * dt, s.pos.v + s.vel.1 * dt)
        })
    }

    /// The window the last frame was searched in first (`None` when there was no prediction).
    pub fn window(&self) -> Option<Roi> {
        self.window
    }

    /// The candidate blobs of the last frame (static lights left out), where they were found.
    pub fn candidates(&self) -> impl Iterator<Item = Pixel> + '_ {
        self.candidates.iter().map(|c| c.0)
    }

    /// The candidates of the last frame with their blobs (a constellation's LEDs: the stage
    /// makes a ray of each), brightest first.
    pub fn candidate_blobs(&self) -> Vec<(Pixel, Blob)> {
        let mut v: Vec<(Pixel, Blob)> = self.candidates.iter().map(|c| (c.0, c.1)).collect();
        v.sort_by(|a, b| b.1.flux.total_cmp(&a.1.flux));
        v
    }

    /// Blobs of the last processed frame taken for static lights and left out.
    pub fn static_lights_seen(&self) -> usize {
        self.statics_seen
    }

    fn gather(&mut self, frame: &Frame, roi: Option<Roi>, measured: (u8, Background)) {
        self.candidates.clear();
        self.statics_seen = 0;
        let blobs = self.detector.detect_measured(frame, roi, measured);
        'blobs: for b in blobs {
            let mut light = *b;
            let mut merged = false;
            for s in &self.statics {
                match s.separate(b) {
                    Separation::Unrelated => {}
                    Separation::IsStatic => {
                        self.statics_seen += 1;
                        continue 'blobs;
                    }
                    Separation::Merged {
                        centroid,
                        flux,
                        sigma_px,
                    } => {
                        // The drone's light's share of the blob: its centroid, flux and that
                        // centroid's (larger) noise; area and box stay the merged blob's.
                        light.centroid = centroid;
                        light.weighted_centroid = centroid;
                        light.flux = flux;
                        light.sigma_px = sigma_px;
                        merged = true;
                    }
                }
            }
            self.candidates.push((light.centroid, light, merged));
        }
    }

    fn choose(&self, prediction: Option<Pixel>) -> Option<(Pixel, Blob, bool)> {
        let key = |c: &(Pixel, Blob, bool)| match prediction {
            Some(p) => c.0.distance(&p),
            // No prediction: the brightest light.
            None => -c.1.flux,
        };
        self.candidates
            .iter()
            .min_by(|a, b| {
                key(a)
                    .partial_cmp(&key(b))
                    .unwrap_or(std::cmp::Ordering::Equal)
            })
            .copied()
    }

    /// Every blob of the frame that is not a static light, without a prediction (several
    /// vehicles: `pipeline::fleet` shares them out); how many there are. The whole frame is
    /// searched, then the box around its blobs (widened by half a tracking window each way),
    /// and, each frame, one of [`SWEEP_BANDS`] bands of rows of the frame outside the box
    /// (a light that comes into view elsewhere is found within that many frames); the whole
    /// frame again when a blob comes within a quarter window of an edge of the box that is
    /// not the frame's, their number in the box changes or the band finds one. The box is
    /// drawn again around the lights at the end of each sweep. A whole 1280x800 frame costs
    /// about three times a box's search: searched every eighth frame, it made that frame the
    /// slowest; a band costs a fraction of it on every frame.
    pub fn gather_all(&mut self, frame: &Frame) -> usize {
        let measured = self.detector.threshold_for(frame);
        self.state = None;
        let side = self.params.window_fraction * f64::from(frame.width().min(frame.height()));
        if let Some((roi, count)) = self.all_box {
            self.gather(frame, Some(roi), measured);
            // Near a side of the box that is not the frame's own, a light may be leaving it.
            let margin = side / 4.0;
            let (x0, y0) = (f64::from(roi.x), f64::from(roi.y));
            let (x1, y1) = (f64::from(roi.x + roi.w), f64::from(roi.y + roi.h));
            let inside = |p: &Pixel| {
                (roi.x == 0 || p.u - x0 >= margin)
                    && (roi.y == 0 || p.v - y0 >= margin)
                    && (roi.x + roi.w >= frame.width() || x1 - p.u >= margin)
                    && (roi.y + roi.h >= frame.height() || y1 - p.v >= margin)
            };
            if self.candidates.len() == count
                && self.candidates.iter().all(|(p, _, _)| inside(p))
                && !self.band_finds_a_light(frame, roi, measured)
            {
                self.window = Some(roi);
                self.sweep = (self.sweep + 1) % SWEEP_BANDS;
                if self.sweep == 0 {
                    // A sweep done: the box follows the lights.
                    self.all_box = self.box_around_candidates(frame, side);
                }
                return self.candidates.len();
            }
        }
        self.window = None;
        self.gather(frame, None, measured);
        self.sweep = 0;
        self.all_box = self.box_around_candidates(frame, side);
        self.candidates.len()
    }

    /// The box around this frame's candidates, widened by half a tracking window each way,
    /// with their number.
    fn box_around_candidates(&self, frame: &Frame, side: f64) -> Option<(Roi, usize)> {
        let pad = side / 2.0;
        let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for (p, _, _) in &self.candidates {
            (u0, v0, u1, v1) = (u0.min(p.u), v0.min(p.v), u1.max(p.u), v1.max(p.v));
        }
        (!self.candidates.is_empty())
            .then(|| {
                let (x0, y0) = ((u0 - pad).max(0.0), (v0 - pad).max(0.0));
                Roi {
                    x: x0 as u32,
                    y: y0 as u32,
                    w: (u1 + pad - x0).max(1.0) as u32,
                    h: (v1 + pad - y0).max(1.0) as u32,
                }
                .clip(frame.width(), frame.height())
            })
            .flatten()
            .map(|r| (r, self.candidates.len()))
    }

    /// Whether this frame's band of the sweep (band [`Self::sweep`] of [`SWEEP_BANDS`],
    /// [`SWEEP_OVERLAP`] rows more each way), outside `bx`, holds a blob that is not a static
    /// light. A blob that the band cuts at one of its own ends and that is shorter than the
    /// overlap is left to the neighbouring band, which holds it whole; one that touches the
    /// box is new (the box's own lights keep a quarter window from its edges).
    fn band_finds_a_light(&mut self, frame: &Frame, bx: Roi, measured: (u8, Background)) -> bool {
        let (w, h) = (frame.width(), frame.height());
        let top = (self.sweep * h / SWEEP_BANDS).saturating_sub(SWEEP_OVERLAP);
        let bottom = ((self.sweep + 1) * h / SWEEP_BANDS + SWEEP_OVERLAP).min(h);
        let band = Roi {
            x: 0,
            y: top,
            w,
            h: bottom.saturating_sub(top),
        };
        for part in band.minus(&bx).into_iter().flatten() {
            let blobs = self.detector.detect_measured(frame, Some(part), measured);
            for b in blobs {
                let [_, y0, _, y1] = b.bbox;
                let cut = (top > 0 && y0 == top) || (bottom < h && y1 + 1 == bottom);
                if cut && y1 + 1 - y0 < SWEEP_OVERLAP {
                    continue;
                }
                if !self
                    .statics
                    .iter()
                    .any(|s| matches!(s.separate(b), Separation::IsStatic))
                {
                    return true;
                }
            }
        }
        false
    }

    /// Processes one frame.
    pub fn update(&mut self, frame: &Frame) -> TrackOutcome {
        let t = frame.timestamp_us;
        let prediction = self.predict(t);
        let side = (self.params.window_fraction * f64::from(frame.width().min(frame.height())))
            .round()
            .max(8.0) as u32;
        let mut full_search = false;
        // One background sample per frame, for both searches.
        let measured = self.detector.threshold_for(frame);
        self.window = prediction.and_then(|p| Roi::centred(p, side, frame.width(), frame.height()));
        if let Some(roi) = self.window {
            self.gather(frame, Some(roi), measured);
        } else {
            self.candidates.clear();
        }
        if self.candidates.is_empty() {
            full_search = true;
            self.gather(frame, None, measured);
        }
        match self.choose(prediction) {
            Some((pos, blob, merged)) => {
                let vel = match self.state {
                    Some(s) if t > s.t_us && !full_search => {
                        let dt = (t - s.t_us) as f64;
                        ((pos.u - s.pos.u) / dt, (pos.v - s.pos.v) / dt)
                    }
                    _ => (0.0, 0.0),
                };
                self.state = Some(State {
                    pos,
                    vel,
                    t_us: t,
                    missed: 0,
                });
                TrackOutcome::Tracked {
                    position: pos,
                    blob,
                    candidates: self.candidates.len(),
                    full_search,
                    merged_with_static: merged,
                }
            }
            None => match (self.state, prediction) {
                (Some(s), Some(p)) if s.missed < self.params.coast_frames => {
                    self.state = Some(State {
                        pos: p,
                        t_us: t,
                        missed: s.missed + 1,
                        ..s
                    });
                    TrackOutcome::Coasting {
                        predicted: p,
                        missed: s.missed + 1,
                    }
                }
                _ => {
                    self.state = None;
                    TrackOutcome::Lost
                }
            },
        }
    }
}
