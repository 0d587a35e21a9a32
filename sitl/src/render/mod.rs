//! Fisheye frames as the cameras would see them.
//!
//! For each light (a small sphere of uniform radiance): its visible disc is sampled by 80
//! equal-area points around the direction to its centre, at several instants across the
//! exposure for motion blur, and each point is projected through the *true* lens; the light's
//! electrons (`flux / d^2`) are shared by the points; each point
//! is spread by the Gaussian point-spread function *before* pixel integration (the integral of
//! a Gaussian over a pixel is a product of erf differences), so a disc smaller than a pixel
//! keeps its sub-pixel position; then the sensor: black level and dim background,
//! photon shot noise and read noise (Gaussian), gain, saturation at 255, rounding to 8 bits.
//! Deterministic for a given seed. The noise comes from a table of standard normal samples read
//! at a random offset per frame, which keeps a full 800x800 frame to a few milliseconds.

use fisheye_mocap::camera::{Camera, LensModel};
use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::math::erf;
use fisheye_mocap::geometry::RoomPoint;
use nalgebra::Vector3;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::scenario::Sensor;

pub mod chessboard;

/// Rings of the disc sampling pattern (8 i points on ring i: 80 points for 4 rings).
const DISC_RINGS: usize = 4;

/// Equal-area points on the unit disc: ring `i` of `R` at radius `sqrt((i - 1/2) / R)` with `8 i`
/// evenly spaced points (an even count, so the pattern is symmetric under negation and its
/// centroid is exactly the centre).
fn disc_samples(rings: usize) -> Vec<(f64, f64)> {
    let mut v = Vec::new();
    for i in 1..=rings {
        let r = ((i as f64 - 0.5) / rings as f64).sqrt();
        let m = 8 * i;
        let offset = 0.5 * i as f64;
        for j in 0..m {
            let phi = 2.0 * std::f64::consts::PI * (j as f64 + offset) / m as f64;
            v.push((r * phi.cos(), r * phi.sin()));
        }
    }
    v
}

/// Number of entries of the noise table (a power of two).
const NOISE_TABLE: usize = 1 << 20;

/// One light during one exposure: where it is at the start and end of the exposure.
#[derive(Debug, Clone, Copy)]
pub struct LightInstance {
    pub start: Vector3<f64>,
    pub end: Vector3<f64>,
    pub radius: f64,
    /// Electrons collected in one exposure at 1 m.
    pub flux_e_at_1m: f64,
}

impl LightInstance {
    pub fn still(p: Vector3<f64>, radius: f64, flux_e_at_1m: f64) -> Self {
        Self {
            start: p,
            end: p,
            radius,
            flux_e_at_1m,
        }
    }

    /// Mid-exposure position.
    pub fn mid(&self) -> Vector3<f64> {
        (self.start + self.end) * 0.5
    }
}

/// A renderer with its reusable buffers.
pub struct Renderer {
    sensor: Sensor,
    noise: Vec<f32>,
    signal: Vec<f32>,
    patch: Vec<f64>,
    hits: Vec<(f64, f64, f64)>,
    /// Equal-area sample points of the unit disc, symmetric under negation.
    disc: Vec<(f64, f64)>,
    gx: Vec<f64>,
    gy: Vec<f64>,
}

/// A rectangle of pixels, inclusive-exclusive.
#[derive(Debug, Clone, Copy)]
struct Rect {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

impl Renderer {
    pub fn new<R: Rng>(sensor: Sensor, rng: &mut R) -> Self {
        let noise = (0..NOISE_TABLE)
            .map(|_| {
                let v: f64 = StandardNormal.sample(rng);
                v as f32
            })
            .collect();
        Self {
            sensor,
            noise,
            signal: Vec::new(),
            patch: Vec::new(),
            hits: Vec::new(),
            disc: disc_samples(DISC_RINGS),
            gx: Vec::new(),
            gy: Vec::new(),
        }
    }

    /// Noise-free expected signal (electrons) of the lights, accumulated into `self.signal`;
    /// returns the touched rectangles.
    fn expose(&mut self, cam: &Camera, lights: &[LightInstance]) -> Vec<Rect> {
        let (w, h) = (cam.width as usize, cam.height as usize);
        if self.signal.len() != w * h {
            self.signal = vec![0.0; w * h];
        }
        let s = self.sensor;
        let mut rects = Vec::with_capacity(lights.len());
        let c = cam.pose.centre.0;
        let f = cam.lens.intrinsics().fx.max(cam.lens.intrinsics().fy);
        for l in lights {
            let d = (l.mid() - c).norm();
            if d <= l.radius {
                continue;
            }
            let Some(p0) = cam.project_room(&RoomPoint(l.start)) else {
                continue;
            };
            let Some(p1) = cam.project_room(&RoomPoint(l.end)) else {
                continue;
            };
            let ang_r = (l.radius / d).asin();
            // Local scale never exceeds about f * theta_d'(theta); 1.5 f is a safe bound here.
            let r_px = 1.5 * f * ang_r + 1.0;
            let _ = s.supersample;
            let margin = r_px + 4.0 * s.psf_sigma_px + 2.0;
            let x0 = (p0.u.min(p1.u) - margin).floor().max(0.0) as usize;
            let y0 = (p0.v.min(p1.v) - margin).floor().max(0.0) as usize;
            let x1 = ((p0.u.max(p1.u) + margin).ceil() as usize + 1).min(w);
            let y1 = ((p0.v.max(p1.v) + margin).ceil() as usize + 1).min(h);
            if x1 <= x0 || y1 <= y0 {
                continue;
            }
            let (pw, ph) = (x1 - x0, y1 - y0);
            self.patch.clear();
            self.patch.resize(pw * ph, 0.0);
            let nt = s.time_samples.max(1) as usize;
            // The covered points of the continuous image: the sphere's disc at each instant,
            // sampled by equal-area points around the direction to its centre and projected
            // through the true lens.
            self.hits.clear();
            for k in 0..nt {
                let a = if nt == 1 {
                    0.5
                } else {
                    k as f64 / (nt - 1) as f64
                };
                let lc = l.start * (1.0 - a) + l.end * a;
                let to = lc - c;
                let dist = to.norm();
                let n = to / dist;
                let ang = (l.radius / dist).asin();
                let (e1, e2) = fisheye_mocap::geometry::math::tangent_basis(&n);
                for &(dx, dy) in &self.disc {
                    let dir = n + (e1 * dx + e2 * dy) * ang.tan();
                    let q = RoomPoint(c + dir * dist);
                    if let Some(px) = cam.project_room(&q) {
                        self.hits.push((px.u, px.v, 1.0));
                    }
                }
            }
            let total: f64 = self.hits.iter().map(|h| h.2).sum();
            if total <= 0.0 {
                continue;
            }
            let electrons = l.flux_e_at_1m / (d * d);
            // Each sub-sample spreads through the PSF, integrated over each pixel (erf).
            let k = 1.0 / (s.psf_sigma_px * std::f64::consts::SQRT_2);
            self.gx.resize(pw, 0.0);
            self.gy.resize(ph, 0.0);
            for &(u, v, wgt) in &self.hits {
                for (i, g) in self.gx.iter_mut().enumerate() {
                    let x = (x0 + i) as f64;
                    *g = 0.5 * (erf((x + 0.5 - u) * k) - erf((x - 0.5 - u) * k));
                }
                for (j, g) in self.gy.iter_mut().enumerate() {
                    let y = (y0 + j) as f64;
                    *g = 0.5 * (erf((y + 0.5 - v) * k) - erf((y - 0.5 - v) * k));
                }
                let a = electrons * wgt / total;
                for (j, gy) in self.gy.iter().enumerate() {
                    if *gy < 1e-9 {
                        continue;
                    }
                    let row = &mut self.patch[j * pw..(j + 1) * pw];
                    for (pv, gx) in row.iter_mut().zip(&self.gx) {
                        *pv += a * gy * gx;
                    }
                }
            }
            for py in 0..ph {
                let row = (y0 + py) * w;
                for px in 0..pw {
                    self.signal[row + x0 + px] += self.patch[py * pw + px] as f32;
                }
            }
            rects.push(Rect { x0, y0, x1, y1 });
        }
        rects
    }

    /// The expected (noise-free) frame: background plus the lights' signal in DN, unclipped.
    pub fn render_expected(&mut self, cam: &Camera, lights: &[LightInstance]) -> Vec<f64> {
        let rects = self.expose(cam, lights);
        let base = self.sensor.dark_dn + self.sensor.background_dn;
        let out: Vec<f64> = self
            .signal
            .iter()
            .map(|e| base + f64::from(*e) / self.sensor.gain_e_per_dn)
            .collect();
        self.clear(cam.width as usize, &rects);
        out
    }

    fn clear(&mut self, w: usize, rects: &[Rect]) {
        for r in rects {
            for y in r.y0..r.y1 {
                self.signal[y * w + r.x0..y * w + r.x1].fill(0.0);
            }
        }
    }

    /// Renders one frame into `frame` (resized to the camera's image).
    pub fn render<R: Rng>(
        &mut self,
        cam: &Camera,
        lights: &[LightInstance],
        rng: &mut R,
        frame: &mut Frame,
    ) {
        let (w, h) = (cam.width as usize, cam.height as usize);
        let rects = self.expose(cam, lights);
        let s = self.sensor;
        let base = (s.dark_dn + s.background_dn) as f32;
        let read = s.read_noise_dn as f32;
        let gain = s.gain_e_per_dn as f32;
        // Background shot noise is part of the read noise term here (a dim room).
        let mut k = rng.random_range(0..NOISE_TABLE);
        let _ = frame.resize(cam.width, cam.height);
        for y in 0..h {
            let row = frame.row_mut(y as u32);
            let start = k;
            for (x, px) in row.iter_mut().enumerate() {
                let n = self.noise[(start + x) & (NOISE_TABLE - 1)];
                *px = (base + read * n).round().clamp(0.0, 255.0) as u8;
            }
            k = (start + w + 7919) & (NOISE_TABLE - 1);
        }
        // Pixels with light: add the signal with its shot noise.
        for r in &rects {
            for y in r.y0..r.y1 {
                let row = frame.row_mut(y as u32);
                let sig = &self.signal[y * w + r.x0..y * w + r.x1];
                for (px, &e) in row[r.x0..r.x1].iter_mut().zip(sig) {
                    if e <= 0.0 {
                        continue;
                    }
                    k = (k + 1) & (NOISE_TABLE - 1);
                    let n = self.noise[k];
                    let sd = (read * read + e / (gain * gain)).sqrt();
                    let v = base + e / gain + sd * n;
                    *px = v.round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        self.clear(w, &rects);
    }
}
