//! Bright-blob detection: threshold, run-length connected components, sub-pixel centroids.
//!
//! Each row is scanned for runs of pixels above the threshold, skipping dark stretches 32
//! pixels at a time (a byte-wise maximum the compiler turns into SIMD); runs that touch runs of
//! the previous row (8-connectivity) are joined with union-find (the classic run-based
//! labelling of Rosenfeld and Pfaltz, in the two-pass form of He, Chao and Suzuki, "A run-based
//! two-scan labeling algorithm", IEEE TIP 2008). Only runs are stored, never a label image, so a
//! dark frame costs one read of its pixels.
//!
//! A blob's centroid is the intensity-weighted mean of its pixels with the threshold
//! subtracted, `w = I - T`. Optionally it is refined by a least-squares fit of a 2D isotropic
//! Gaussian plus background on the unsaturated pixels around it.
//!
//! Each blob also carries the centroid's own noise, propagated to first order from the
//! pixels': for `u = sum(w x) / F` with independent pixel noise of variance `s_i^2`,
//! `var(u) = sum(s_i^2 (x_i - u)^2) / F^2`. The pixel noise is the background's (read noise,
//! dark and background shot noise and quantisation, measured on each frame as the robust sigma
//! of a sparse sample, `sigma_bg`) plus the photon shot noise of the light itself,
//! `(I - median) / gain` DN^2 (the photon transfer model of Janesick, "Photon Transfer", SPIE
//! 2007, ch. 2). So
//! `F^2 var(u) = (sigma_bg^2 + (T - median) / gain) sum((x - u)^2) + sum(w (x - u)^2) / gain`,
//! both sums kept per run. A dim spot gets a wide sigma, a bright
//! one a narrow one; what this does not hold (pixelisation, the lens model) the pipeline adds
//! as a per-camera floor. A saturated pixel carries no noise but hides how much light it lost;
//! each adds a small measured variance. The same figure is used for a Gaussian-fitted
//! centroid, which is never noisier than the weighted one on these spots.

use serde::{Deserialize, Serialize};

use super::background::threshold_above;
use super::background::QUANTISATION_SIGMA;
pub use super::background::{auto_threshold, background, Background};
use super::frame::Frame;
use super::gaussian_fit::gaussian_fit;
pub use super::roi::Roi;
use super::split::{split, PixelNoise, Spot, MAX_SPOTS, MIN_SPLIT_AREA};
use crate::geometry::Pixel;

/// Dark pixels are skipped this many at a time.
const CHUNK: usize = 32;
/// Pixel value that counts as saturated.
pub const SATURATED: u8 = 255;
/// How the threshold is chosen. Pixels strictly above it are foreground.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Threshold {
    /// A fixed grey level.
    Fixed(u8),
    /// The background's median plus `k` times its noise (robust sigma from the median absolute
    /// deviation of a sparse sample), and at least `min_delta` above the median.
    Auto { k: f64, min_delta: u8 },
}

impl Default for Threshold {
    fn default() -> Self {
        Threshold::Auto {
            k: 8.0,
            min_delta: 12,
        }
    }
}

/// Parameters of the detector, with defaults for a dark room.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorParams {
    pub threshold: Threshold,
    /// Smallest blob, pixels.
    pub min_area: u32,
    /// Largest blob, pixels.
    pub max_area: u32,
    /// Largest ratio of the blob's principal standard deviations.
    pub max_elongation: f64,
    /// Refine centroids with a 2D Gaussian fit.
    pub gaussian_fit: bool,
    /// Split a blob that holds two to four lights (peaks each standing above the pixels
    /// between it and a brighter one by 5 times its noise) into one centre per light, fitted
    /// together ([`super::split`]): LEDs of a small constellation a few pixels apart.
    pub split_merged: bool,
    /// The sensor's conversion gain, electrons per DN, for the lights' photon shot noise in the
    /// centroid's sigma (from the sensor's datasheet at the gain it runs at; a lower value is
    /// the cautious side).
    pub gain_e_per_dn: f64,
}

impl Default for DetectorParams {
    fn default() -> Self {
        Self {
            threshold: Threshold::default(),
            min_area: 2,
            max_area: 5000,
            max_elongation: 4.0,
            gaussian_fit: false,
            split_merged: true,
            gain_e_per_dn: 4.0,
        }
    }
}

/// One detected light.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Blob {
    /// Sub-pixel position: the Gaussian fit's when it was asked for and succeeded, else the
    /// weighted centroid.
    pub centroid: Pixel,
    /// Threshold-subtracted intensity-weighted centroid.
    pub weighted_centroid: Pixel,
    /// Whether `centroid` comes from a Gaussian fit.
    pub fitted: bool,
    /// Pixels above the threshold.
    pub area: u32,
    /// Inclusive bounding box `[x0, y0, x1, y1]`.
    pub bbox: [u32; 4],
    /// Brightest pixel value.
    pub peak: u8,
    /// Pixels at 255.
    pub saturated: u32,
    /// Sum of `I - T` over the blob.
    pub flux: f64,
    /// Ratio of the principal standard deviations (1 for a round blob).
    pub elongation: f64,
    /// The centroid's noise from the pixels' (see the module doc), pixels, one sigma per axis
    /// (the root mean square of the two axes').
    pub sigma_px: f64,
    /// The blob touches the edge of the searched region and may be cut.
    pub at_edge: bool,
}

#[derive(Debug, Clone, Copy)]
struct Run {
    y: u32,
    x0: u32,
    /// Exclusive.
    x1: u32,
    sw: u64,
    swx: u64,
    swxx: u64,
    peak: u8,
    sat: u32,
}

#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    area: u32,
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
    sw: f64,
    swx: f64,
    swy: f64,
    swxx: f64,
    swyy: f64,
    swxy: f64,
    /// Unweighted sums of the pixel coordinates, for the centroid's noise.
    sx: f64,
    sy: f64,
    sxx: f64,
    syy: f64,
    peak: u8,
    sat: u32,
}

/// Centroid variance per axis added for each saturated pixel, px^2: a clipped spot loses the
/// flux above 255 unevenly with its sub-pixel phase, an error the pixel noise does not
/// explain. Measured by the Monte Carlo of `sitl/tests/centroid_noise.rs` (0.011 to 0.015 px
/// beyond the noise with 16 to 30 pixels saturated).
const SATURATED_VAR_PX2: f64 = 0.0026 * 0.0026;

/// Sum of `k^2` for `k` in `0..=m`.
#[inline]
fn sum_sq(m: f64) -> f64 {
    m * (m + 1.0) * (2.0 * m + 1.0) / 6.0
}

/// The detector, holding its working buffers so that steady-state detection allocates nothing.
#[derive(Debug, Clone)]
pub struct BlobDetector {
    pub params: DetectorParams,
    runs: Vec<Run>,
    parent: Vec<u32>,
    slot: Vec<u32>,
    accs: Vec<Acc>,
    blobs: Vec<Blob>,
    last_threshold: u8,
    background: Background,
}

#[inline]
fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[i as usize];
        parent[i as usize] = parent[p as usize];
        i = p;
    }
    i
}

#[inline]
fn union(parent: &mut [u32], a: u32, b: u32) {
    let ra = find(parent, a);
    let rb = find(parent, b);
    if ra != rb {
        // Keep the smaller index as root: roots stay in scan order.
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
    }
}

/// Maximum of a slice, written so that the compiler vectorises it (16 or 32 lanes).
#[inline]
fn chunk_max(c: &[u8]) -> u8 {
    let mut lanes = [0u8; CHUNK];
    let mut it = c.chunks_exact(CHUNK);
    for ch in &mut it {
        for (l, v) in lanes.iter_mut().zip(ch) {
            *l = (*l).max(*v);
        }
    }
    let tail = it.remainder().iter().fold(0u8, |m, &v| m.max(v));
    lanes.iter().fold(tail, |m, &v| m.max(v))
}

impl BlobDetector {
    pub fn new(params: DetectorParams) -> Self {
        Self {
            params,
            runs: Vec::with_capacity(1024),
            parent: Vec::with_capacity(1024),
            slot: Vec::with_capacity(1024),
            accs: Vec::with_capacity(64),
            blobs: Vec::with_capacity(64),
            last_threshold: 0,
            background: Background {
                median: 0,
                sigma: 0.5,
                noise_dn: QUANTISATION_SIGMA,
            },
        }
    }

    /// The threshold used by the last call to [`Self::detect`].
    pub fn last_threshold(&self) -> u8 {
        self.last_threshold
    }

    /// The background measured by the last call to [`Self::detect`].
    pub fn last_background(&self) -> Background {
        self.background
    }

    /// The threshold this frame gets, and its background.
    pub fn threshold_for(&self, frame: &Frame) -> (u8, Background) {
        let bg = background(frame);
        let t = match self.params.threshold {
            Threshold::Fixed(t) => t,
            Threshold::Auto { k, min_delta } => threshold_above(bg, k, min_delta),
        };
        (t, bg)
    }

    /// Detects the blobs of `frame` inside `roi` (the whole frame if `None`), with the
    /// configured threshold.
    pub fn detect(&mut self, frame: &Frame, roi: Option<Roi>) -> &[Blob] {
        let measured = self.threshold_for(frame);
        self.detect_measured(frame, roi, measured)
    }

    /// As [`Self::detect`], with an explicit threshold (the background is measured as usual,
    /// for the centroids' noise).
    pub fn detect_with_threshold(&mut self, frame: &Frame, roi: Option<Roi>, t: u8) -> &[Blob] {
        self.detect_measured(frame, roi, (t, background(frame)))
    }

    /// As [`Self::detect`], with the threshold and background that [`Self::threshold_for`]
    /// gave for this frame: a caller that searches one frame more than once (a window, then
    /// the whole frame) samples its background once.
    pub fn detect_measured(
        &mut self,
        frame: &Frame,
        roi: Option<Roi>,
        (t, bg): (u8, Background),
    ) -> &[Blob] {
        self.background = bg;
        self.last_threshold = t;
        self.blobs.clear();
        let full = Roi {
            x: 0,
            y: 0,
            w: frame.width(),
            h: frame.height(),
        };
        let Some(roi) = roi.unwrap_or(full).clip(frame.width(), frame.height()) else {
            return &self.blobs;
        };
        self.scan(frame, &roi, t);
        self.label();
        self.collect(frame, &roi, t);
        &self.blobs
    }

    fn scan(&mut self, frame: &Frame, roi: &Roi, t: u8) {
        self.runs.clear();
        self.parent.clear();
        let (rx0, rx1) = (roi.x as usize, (roi.x + roi.w) as usize);
        let mut prev = 0..0;
        for y in roi.y..roi.y + roi.h {
            let row = &frame.row(y)[rx0..rx1];
            let n = row.len();
            let start_len = self.runs.len();
            // Most rows are dark: one vectorised maximum over the row settles them.
            let mut x = if chunk_max(row) <= t { n } else { 0 };
            while x < n {
                while x + CHUNK <= n && chunk_max(&row[x..x + CHUNK]) <= t {
                    x += CHUNK;
                }
                let end = (x + CHUNK).min(n);
                while x < end && row[x] <= t {
                    x += 1;
                }
                if x >= end {
                    continue;
                }
                let x0 = x;
                let (mut sw, mut swx, mut swxx, mut peak, mut sat) = (0u64, 0u64, 0u64, 0u8, 0u32);
                while x < n && row[x] > t {
                    let v = row[x];
                    let w = u64::from(v - t);
                    let gx = (rx0 + x) as u64;
                    sw += w;
                    swx += w * gx;
                    swxx += w * gx * gx;
                    peak = peak.max(v);
                    sat += u32::from(v == SATURATED);
                    x += 1;
                }
                let idx = self.runs.len() as u32;
                self.runs.push(Run {
                    y,
                    x0: (rx0 + x0) as u32,
                    x1: (rx0 + x) as u32,
                    sw,
                    swx,
                    swxx,
                    peak,
                    sat,
                });
                self.parent.push(idx);
            }
            // Join with the previous row's runs (8-connectivity): two pointers over sorted runs.
            let cur = start_len..self.runs.len();
            if !prev.is_empty() && self.runs[prev.start].y + 1 == y {
                let mut p = prev.start;
                for c in cur.clone() {
                    let (cx0, cx1) = (self.runs[c].x0, self.runs[c].x1);
                    while p < prev.end && self.runs[p].x1 < cx0 {
                        p += 1;
                    }
                    let mut q = p;
                    while q < prev.end && self.runs[q].x0 <= cx1 {
                        union(&mut self.parent, c as u32, q as u32);
                        q += 1;
                    }
                }
            }
            prev = cur;
        }
    }

    fn label(&mut self) {
        self.slot.clear();
        self.accs.clear();
        for i in 0..self.runs.len() {
            let r = find(&mut self.parent, i as u32) as usize;
            let s = if r == i {
                let s = self.accs.len() as u32;
                self.accs.push(Acc {
                    x0: u32::MAX,
                    y0: u32::MAX,
                    ..Acc::default()
                });
                s
            } else {
                self.slot[r]
            };
            self.slot.push(s);
            let run = self.runs[i];
            let a = &mut self.accs[s as usize];
            let y = f64::from(run.y);
            let sw = run.sw as f64;
            let n = f64::from(run.x1 - run.x0);
            let (x0, x1) = (f64::from(run.x0), f64::from(run.x1));
            let sx = n * (x0 + x1 - 1.0) / 2.0;
            a.sx += sx;
            a.sxx += sum_sq(x1 - 1.0) - sum_sq(x0 - 1.0);
            a.sy += n * y;
            a.syy += n * y * y;
            a.area += run.x1 - run.x0;
            a.x0 = a.x0.min(run.x0);
            a.x1 = a.x1.max(run.x1 - 1);
            a.y0 = a.y0.min(run.y);
            a.y1 = a.y1.max(run.y);
            a.sw += sw;
            a.swx += run.swx as f64;
            a.swy += sw * y;
            a.swxx += run.swxx as f64;
            a.swyy += sw * y * y;
            a.swxy += run.swx as f64 * y;
            a.peak = a.peak.max(run.peak);
            a.sat += run.sat;
        }
    }

    fn collect(&mut self, frame: &Frame, roi: &Roi, t: u8) {
        let p = self.params;
        for i in 0..self.accs.len() {
            let a = self.accs[i];
            if a.area < p.min_area || a.area > p.max_area || a.sw <= 0.0 {
                continue;
            }
            let cx = a.swx / a.sw;
            let cy = a.swy / a.sw;
            let vxx = (a.swxx / a.sw - cx * cx).max(0.0);
            let vyy = (a.swyy / a.sw - cy * cy).max(0.0);
            let vxy = a.swxy / a.sw - cx * cy;
            let tr = vxx + vyy;
            let det = vxx * vyy - vxy * vxy;
            let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
            let (l1, l2) = (tr / 2.0 + disc, (tr / 2.0 - disc).max(0.0));
            let elongation = if l2 > 0.0 {
                (l1 / l2).sqrt()
            } else if l1 > 0.0 {
                f64::INFINITY
            } else {
                1.0
            };
            // Single-row or single-column blobs have no second axis; judge them by extent.
            let elongation = if a.area <= 3 { 1.0 } else { elongation };
            let at_edge = a.x0 == roi.x
                || a.y0 == roi.y
                || a.x1 + 1 == roi.x + roi.w
                || a.y1 + 1 == roi.y + roi.h;
            let bbox = [a.x0, a.y0, a.x1, a.y1];
            // Lights merged into one blob: one blob each (round, however long the whole was).
            if p.split_merged && a.area >= MIN_SPLIT_AREA {
                let noise = PixelNoise {
                    median: f64::from(self.background.median),
                    noise_dn: self.background.noise_dn,
                    gain_e_per_dn: p.gain_e_per_dn,
                };
                let mut spots = [Spot::default(); MAX_SPOTS];
                if let Some(k) = split(frame, bbox, t, &noise, l2.sqrt(), &mut spots) {
                    for s in &spots[..k] {
                        self.blobs.push(Blob {
                            centroid: s.centre,
                            weighted_centroid: s.centre,
                            fitted: true,
                            area: s.area,
                            bbox: s.bbox,
                            peak: s.peak,
                            saturated: s.saturated,
                            flux: a.sw * s.share,
                            elongation: 1.0,
                            sigma_px: s.sigma_px,
                            at_edge,
                        });
                    }
                    continue;
                }
            }
            if elongation > p.max_elongation {
                continue;
            }
            let weighted = Pixel::new(cx, cy);
            // The centroid's noise (module doc): sums of (x - u)^2 unweighted and weighted.
            let n = f64::from(a.area);
            let s2 = (a.sxx - 2.0 * cx * a.sx + n * cx * cx).max(0.0)
                + (a.syy - 2.0 * cy * a.sy + n * cy * cy).max(0.0);
            let ws2 = (vxx + vyy) * a.sw;
            let bg = self.background;
            let above = (f64::from(t) - f64::from(bg.median)).max(0.0);
            let base = bg.noise_dn * bg.noise_dn + above / p.gain_e_per_dn;
            let var2 = (base * s2 + ws2 / p.gain_e_per_dn) / (a.sw * a.sw)
                + 2.0 * SATURATED_VAR_PX2 * f64::from(a.sat);
            let sigma_px = (var2 / 2.0).sqrt();
            let mut blob = Blob {
                centroid: weighted,
                weighted_centroid: weighted,
                fitted: false,
                area: a.area,
                bbox,
                peak: a.peak,
                saturated: a.sat,
                flux: a.sw,
                elongation,
                at_edge,
                sigma_px,
            };
            if p.gaussian_fit {
                if let Some(c) = gaussian_fit(frame, weighted, (tr / 2.0).sqrt(), t) {
                    blob.centroid = c;
                    blob.fitted = true;
                }
            }
            self.blobs.push(blob);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame_with(points: &[(u32, u32, u8)], w: u32, h: u32) -> Frame {
        let mut f = Frame::black(w, h).unwrap();
        for y in 0..h {
            f.row_mut(y).fill(0);
        }
        for &(x, y, v) in points {
            f.row_mut(y)[x as usize] = v;
        }
        f
    }

    #[test]
    fn eight_connected_diagonals_join_and_separate_blobs_stay_apart() {
        // A diagonal line (one blob under 8-connectivity) and a separate pixel pair.
        let f = frame_with(
            &[
                (10, 10, 100),
                (11, 11, 100),
                (12, 12, 100),
                (40, 5, 50),
                (41, 5, 150),
            ],
            64,
            32,
        );
        let mut d = BlobDetector::new(DetectorParams {
            threshold: Threshold::Fixed(20),
            min_area: 1,
            max_elongation: 100.0,
            ..DetectorParams::default()
        });
        let blobs = d.detect(&f, None).to_vec();
        assert_eq!(blobs.len(), 2, "{blobs:?}");
        let diag = blobs.iter().find(|b| b.area == 3).unwrap();
        assert!((diag.centroid.u - 11.0).abs() < 1e-12 && (diag.centroid.v - 11.0).abs() < 1e-12);
        let pair = blobs.iter().find(|b| b.area == 2).unwrap();
        // Weights 30 and 130.
        assert!((pair.centroid.u - (40.0 * 30.0 + 41.0 * 130.0) / 160.0).abs() < 1e-12);
        assert_eq!(pair.peak, 150);
        assert_eq!(pair.bbox, [40, 5, 41, 5]);
    }

    #[test]
    fn u_shape_merges_through_union_find() {
        // Two columns joined only at the bottom: labelled apart at first, merged later.
        let mut pts = Vec::new();
        for y in 2..8 {
            pts.push((3, y, 200));
            pts.push((9, y, 200));
        }
        for x in 3..=9 {
            pts.push((x, 8, 200));
        }
        let f = frame_with(&pts, 16, 16);
        let mut d = BlobDetector::new(DetectorParams {
            threshold: Threshold::Fixed(20),
            max_elongation: 100.0,
            ..DetectorParams::default()
        });
        let blobs = d.detect(&f, None);
        assert_eq!(blobs.len(), 1);
        assert_eq!(blobs[0].area, 19);
        assert_eq!(blobs[0].saturated, 0);
    }

    #[test]
    fn runs_across_chunk_boundaries_and_row_ends_are_whole() {
        // A two-row bar from x = 28 to the row's end (crossing the 32-pixel chunk boundary),
        // and a separate run at the start of the next row.
        let pts: Vec<_> = (28..70)
            .flat_map(|x| [(x, 2, 90), (x, 3, 90)])
            .chain((0..3).map(|x| (x, 4, 90)))
            .collect();
        let f = frame_with(&pts, 70, 8);
        let mut d = BlobDetector::new(DetectorParams {
            threshold: Threshold::Fixed(10),
            min_area: 1,
            max_elongation: 1000.0,
            ..DetectorParams::default()
        });
        let blobs = d.detect(&f, None);
        assert_eq!(blobs.len(), 2);
        assert!(blobs
            .iter()
            .any(|b| b.area == 84 && b.at_edge && b.bbox == [28, 2, 69, 3]));
    }

    #[test]
    fn the_centroid_sigma_is_the_pixel_noise_propagated() {
        // A 3 x 1 run 20, 100, 60 on a flat background of 0 (noise: about quantisation),
        // threshold 10, gain 2 e-/DN.
        let f = frame_with(&[(10, 5, 20), (11, 5, 100), (12, 5, 60)], 32, 16);
        let mut d = BlobDetector::new(DetectorParams {
            threshold: Threshold::Fixed(10),
            min_area: 1,
            max_elongation: 100.0,
            gain_e_per_dn: 2.0,
            ..DetectorParams::default()
        });
        let b = d.detect(&f, None)[0];
        let noise = d.last_background().noise_dn;
        assert!(noise < 0.4, "{noise}");
        let (w, x) = ([10.0, 90.0, 50.0], [10.0, 11.0, 12.0]);
        let flux: f64 = w.iter().sum();
        let u = w.iter().zip(&x).map(|(w, x)| w * x).sum::<f64>() / flux;
        assert!((b.centroid.u - u).abs() < 1e-12);
        // Each pixel's variance: the background's plus (I - median) / gain, I - median = w + 10.
        let var_u = w
            .iter()
            .zip(&x)
            .map(|(w, x)| (noise * noise + (w + 10.0) / 2.0) * (x - u).powi(2))
            .sum::<f64>()
            / (flux * flux);
        // The row has no spread in v: the reported sigma is the root mean square of the axes.
        assert!(
            (b.sigma_px - (var_u / 2.0).sqrt()).abs() < 1e-12,
            "{} against {}",
            b.sigma_px,
            (var_u / 2.0).sqrt()
        );
        // The same shape ten times dimmer is noisier.
        let dim = frame_with(&[(10, 5, 12), (11, 5, 19), (12, 5, 15)], 32, 16);
        let s = d.detect(&dim, None)[0].sigma_px;
        assert!(s > 3.0 * b.sigma_px, "{s} against {}", b.sigma_px);
    }

    #[test]
    fn the_background_noise_is_measured_within_its_grey_level() {
        // Rounded Gaussian noise of 1 DN: the integer MAD reads 1.48 DN, the interpolated one
        // about 1.1 (0.742 * 1.4826, the bins' linear interpolation of a Gaussian's MAD).
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut f = Frame::black(512, 512).unwrap();
        for y in 0..512 {
            for v in f.row_mut(y).iter_mut() {
                let g: f64 = (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0;
                *v = (20.0 + g).round() as u8;
            }
        }
        let bg = background(&f);
        assert_eq!(bg.median, 20);
        assert!((bg.sigma - 1.4826).abs() < 1e-9, "{}", bg.sigma);
        assert!((1.0..1.2).contains(&bg.noise_dn), "{}", bg.noise_dn);
    }

    #[test]
    fn auto_threshold_sits_above_the_noise() {
        let mut f = Frame::black(128, 128).unwrap();
        for y in 0..128 {
            for (x, v) in f.row_mut(y).iter_mut().enumerate() {
                *v = 10 + ((x as u32 * 7 + y * 13) % 5) as u8;
            }
        }
        let t = auto_threshold(&f, 8.0, 12);
        assert!((24..=40).contains(&t), "{t}");
    }
}
