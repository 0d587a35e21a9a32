//! A small spot renderer for detector tests and benchmarks: pixel-integrated isotropic
//! Gaussian spots on a background, Gaussian read noise, clipping at 255, rounding to 8 bits.
#![allow(dead_code)]

use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::math::erf;
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Integral over the pixel `[i - 1/2, i + 1/2]` of a unit-peak 1D Gaussian centred at `c`.
fn pixel_integral(i: f64, c: f64, sigma: f64) -> f64 {
    let k = sigma * std::f64::consts::SQRT_2;
    0.5 * (erf((i + 0.5 - c) / k) - erf((i - 0.5 - c) / k))
        * sigma
        * (2.0 * std::f64::consts::PI).sqrt()
}

/// One spot: centre (pixels), sigma (pixels), peak amplitude (DN above background).
#[derive(Debug, Clone, Copy)]
pub struct Spot {
    pub u: f64,
    pub v: f64,
    pub sigma: f64,
    pub peak: f64,
}

/// Renders spots on a background with noise into `frame` (resized to `w x h`).
pub fn render<R: Rng>(
    frame: &mut Frame,
    w: u32,
    h: u32,
    spots: &[Spot],
    background: f64,
    noise: f64,
    rng: &mut R,
) {
    let mut img = vec![background; (w * h) as usize];
    for s in spots {
        let r = (5.0 * s.sigma).ceil() as i64;
        let (cx, cy) = (s.u.round() as i64, s.v.round() as i64);
        for y in (cy - r).max(0)..=(cy + r).min(h as i64 - 1) {
            let gy = pixel_integral(y as f64, s.v, s.sigma);
            for x in (cx - r).max(0)..=(cx + r).min(w as i64 - 1) {
                let gx = pixel_integral(x as f64, s.u, s.sigma);
                img[(y * w as i64 + x) as usize] += s.peak * gx * gy;
            }
        }
    }
    let normal = Normal::new(0.0, noise.max(1e-12)).unwrap();
    frame.resize(w, h).unwrap();
    for y in 0..h {
        let row = frame.row_mut(y);
        for (x, px) in row.iter_mut().enumerate() {
            let mut v = img[(y * w) as usize + x];
            if noise > 0.0 {
                v += normal.sample(rng);
            }
            *px = v.round().clamp(0.0, 255.0) as u8;
        }
    }
}
