//! Splitting a blob that two to four lights merged into: the LEDs of a small constellation a
//! few pixels apart, whose tails join above the threshold into one connected blob.
//!
//! A blob is split when its pixels hold two or more peaks, each standing above the lowest
//! pixel on the straight line to every brighter one by [`PROMINENCE_SIGMAS`] times its own
//! pixel noise (the peak's topographic prominence, with the photon-transfer noise of
//! `blobs.rs`: `sigma_bg^2 + (I - median) / gain`). The split is then measured, not guessed:
//! a weighted least-squares fit (Levenberg-Marquardt, Marquardt 1963) of one isotropic
//! Gaussian per peak, sharing one width and one background, on the unsaturated pixels of the
//! blob's box grown by one pixel, each pixel weighted by the inverse of its noise variance.
//! This is the simultaneous fit of neighbouring point sources of crowded-field photometry
//! (Stetson, "DAOPHOT: a computer program for crowded-field stellar photometry", PASP 99,
//! 1987): each light's centre is estimated with its neighbours' light modelled rather than
//! cut at the threshold, so that neither pulls the other. Each centre's sigma is the fit's
//! covariance `(J^T W J)^-1`, scaled by the reduced chi-square where the model fits worse
//! than the noise (the lens, a disc larger than the point-spread function).
//!
//! Work is bounded: at most [`MAX_SPOTS`] lights per blob (14 parameters, a fixed-size normal
//! matrix, nothing allocated) and [`MAX_ITER`] iterations; only blobs of [`MIN_SPLIT_AREA`]
//! pixels or more are looked at, and a single light's round blob is read once for its peaks.

use nalgebra::{SMatrix, SVector};

use super::blobs::SATURATED;
use super::frame::Frame;
use crate::geometry::Pixel;

/// Lights one blob is split into at most.
pub(super) const MAX_SPOTS: usize = 4;
/// Blobs smaller than this (pixels above the threshold) are one light.
pub(super) const MIN_SPLIT_AREA: u32 = 6;
/// How far (in its own pixel noise) a peak must stand above the lowest pixel between it and a
/// brighter one. Measured by `a_single_light_is_never_split` (no split of 3000 noisy single
/// spots, dim to saturated) and `two_lights_are_split_from_3_5_pixels_apart`.
const PROMINENCE_SIGMAS: f64 = 5.0;
/// Peaks closer than this are one (the pixels of a flat or saturated top), pixels.
const PEAK_SEPARATION_PX: f64 = 2.0;
/// Local maxima kept for the prominence test at most (the brightest).
const MAX_CANDIDATES: usize = 24;
/// Levenberg-Marquardt iterations at most.
const MAX_ITER: usize = 30;
/// The fit has converged when no centre moves by more than this in a step, pixels (a
/// hundredth of the centres' own noise here).
const CONVERGED_PX: f64 = 3e-4;
/// Parameters at most: background, width, then amplitude and centre per light.
const NP: usize = 2 + 3 * MAX_SPOTS;

type Normal = SMatrix<f64, NP, NP>;
type Params = SVector<f64, NP>;

/// One light of a split blob.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Spot {
    pub centre: Pixel,
    /// Its share of the blob's light (the fitted amplitudes' ratio; one width is shared).
    pub share: f64,
    /// The centre's one-sigma noise per axis (root mean square of the two), pixels.
    pub sigma_px: f64,
    /// Brightest pixel nearest this light.
    pub peak: u8,
    /// Saturated pixels nearest this light.
    pub saturated: u32,
    /// The blob's pixels nearest this light: their count and inclusive box `[x0, y0, x1, y1]`.
    pub area: u32,
    pub bbox: [u32; 4],
}

impl Default for Spot {
    fn default() -> Self {
        Self {
            centre: Pixel::new(0.0, 0.0),
            share: 0.0,
            sigma_px: 0.0,
            peak: 0,
            saturated: 0,
            area: 0,
            bbox: [0; 4],
        }
    }
}

/// The pixels' noise model: variance `noise_dn^2 + (I - median) / gain`, DN^2.
#[derive(Debug, Clone, Copy)]
pub(super) struct PixelNoise {
    pub median: f64,
    pub noise_dn: f64,
    pub gain_e_per_dn: f64,
}

impl PixelNoise {
    fn var(&self, v: f64) -> f64 {
        self.noise_dn * self.noise_dn + (v - self.median).max(0.0) / self.gain_e_per_dn
    }
}

/// The peaks of the blob in `bbox` (inclusive, pixels above `t`) that are lights of their own:
/// written to `out` brightest first, their count returned (1 for a single light).
fn peaks(
    frame: &Frame,
    bbox: [u32; 4],
    t: u8,
    noise: &PixelNoise,
    out: &mut [(u8, u32, u32); MAX_SPOTS],
) -> usize {
    let [x0, y0, x1, y1] = bbox;
    let (w, h) = (frame.width(), frame.height());
    let mut cand = [(0u8, 0u32, 0u32); MAX_CANDIDATES];
    let mut n = 0;
    for y in y0..=y1 {
        let row = frame.row(y);
        for x in x0..=x1 {
            let v = row[x as usize];
            if v <= t {
                continue;
            }
            let mut is_max = true;
            'nb: for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                let r = frame.row(ny);
                for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                    if r[nx as usize] > v {
                        is_max = false;
                        break 'nb;
                    }
                }
            }
            if !is_max {
                continue;
            }
            if n < MAX_CANDIDATES {
                cand[n] = (v, x, y);
                n += 1;
            } else if let Some(low) = (0..n).min_by_key(|&i| cand[i].0) {
                if cand[low].0 < v {
                    cand[low] = (v, x, y);
                }
            }
        }
    }
    let cand = &mut cand[..n];
    cand.sort_unstable_by(|a, b| b.0.cmp(&a.0).then(a.2.cmp(&b.2)).then(a.1.cmp(&b.1)));
    let mut kept = 0;
    for &(v, x, y) in cand.iter() {
        if kept == MAX_SPOTS {
            break;
        }
        let sd = noise.var(f64::from(v)).sqrt();
        let stands = out[..kept].iter().all(|&(_, kx, ky)| {
            let (dx, dy) = (f64::from(kx) - f64::from(x), f64::from(ky) - f64::from(y));
            if dx.hypot(dy) < PEAK_SEPARATION_PX {
                return false;
            }
            let saddle = lowest_between(frame, (x, y), (kx, ky));
            f64::from(v) - f64::from(saddle) >= PROMINENCE_SIGMAS * sd
        });
        if stands {
            out[kept] = (v, x, y);
            kept += 1;
        }
    }
    kept
}

/// The lowest pixel on the straight line between two pixels (sampled every half pixel, the
/// ends left out).
fn lowest_between(frame: &Frame, a: (u32, u32), b: (u32, u32)) -> u8 {
    let (ax, ay) = (f64::from(a.0), f64::from(a.1));
    let (dx, dy) = (f64::from(b.0) - ax, f64::from(b.1) - ay);
    let steps = (2.0 * dx.abs().max(dy.abs())).ceil() as u32;
    let mut low = u8::MAX;
    for k in 1..steps {
        let f = f64::from(k) / f64::from(steps);
        let (x, y) = ((ax + f * dx).round() as u32, (ay + f * dy).round() as u32);
        if let Some(v) = frame.get(x, y) {
            low = low.min(v);
        }
    }
    low
}

/// The model's value and its gradient at one pixel for parameters `q` with `k` lights.
#[inline]
fn model(q: &Params, k: usize, x: f64, y: f64, grad: &mut Params) -> f64 {
    let s = q[1];
    let s2 = s * s;
    let mut m = q[0];
    grad.fill(0.0);
    grad[0] = 1.0;
    for i in 0..k {
        let (a, cx, cy) = (q[2 + 3 * i], q[3 + 3 * i], q[4 + 3 * i]);
        let (dx, dy) = (x - cx, y - cy);
        let r2 = dx * dx + dy * dy;
        let g = (-r2 / (2.0 * s2)).exp();
        m += a * g;
        grad[1] += a * g * r2 / (s2 * s);
        grad[2 + 3 * i] = g;
        grad[3 + 3 * i] = a * g * dx / s2;
        grad[4 + 3 * i] = a * g * dy / s2;
    }
    m
}

/// The window the fit reads: the blob's box grown by one pixel, within the frame.
fn window(frame: &Frame, bbox: [u32; 4]) -> [u32; 4] {
    [
        bbox[0].saturating_sub(1),
        bbox[1].saturating_sub(1),
        (bbox[2] + 1).min(frame.width() - 1),
        (bbox[3] + 1).min(frame.height() - 1),
    ]
}

/// Weighted sum of squared residuals and, when asked, the normal equations.
fn cost(
    frame: &Frame,
    win: [u32; 4],
    noise: &PixelNoise,
    q: &Params,
    k: usize,
    normal: Option<(&mut Normal, &mut Params)>,
) -> (f64, usize) {
    let np = 2 + 3 * k;
    let mut grad = Params::zeros();
    let mut c = 0.0;
    let mut used = 0;
    let mut normal = normal;
    if let Some((jtj, jtr)) = normal.as_mut() {
        jtj.fill(0.0);
        jtr.fill(0.0);
    }
    for y in win[1]..=win[3] {
        let row = frame.row(y);
        for x in win[0]..=win[2] {
            let v = row[x as usize];
            if v == SATURATED {
                continue;
            }
            let v = f64::from(v);
            let wgt = 1.0 / noise.var(v);
            let r = model(q, k, f64::from(x), f64::from(y), &mut grad) - v;
            c += wgt * r * r;
            used += 1;
            if let Some((jtj, jtr)) = normal.as_mut() {
                // The lower triangle of the parameters in use (mirrored once at the end).
                for i in 0..np {
                    let gi = wgt * grad[i];
                    jtr[i] += gi * r;
                    for j in 0..=i {
                        jtj[(i, j)] += gi * grad[j];
                    }
                }
            }
        }
    }
    if let Some((jtj, _)) = normal.as_mut() {
        for i in 0..np {
            for j in 0..i {
                jtj[(j, i)] = jtj[(i, j)];
            }
        }
    }
    (c, used)
}

/// Splits the blob in `bbox` into its lights, brightest first, when it holds two or more and
/// the fit of all of them converges to distinct lights; `None` for a single light (or a fit
/// that does not hold, which leaves the blob as it is). `spread_px` is the blob's minor-axis
/// standard deviation, the fit's starting width.
pub(super) fn split(
    frame: &Frame,
    bbox: [u32; 4],
    t: u8,
    noise: &PixelNoise,
    spread_px: f64,
    out: &mut [Spot; MAX_SPOTS],
) -> Option<usize> {
    let mut pk = [(0u8, 0u32, 0u32); MAX_SPOTS];
    let k = peaks(frame, bbox, t, noise, &mut pk);
    if k < 2 {
        return None;
    }
    let win = window(frame, bbox);
    let mut q = Params::zeros();
    q[0] = noise.median;
    q[1] = spread_px.clamp(0.6, 3.0);
    for (i, &(v, x, y)) in pk[..k].iter().enumerate() {
        q[2 + 3 * i] = (f64::from(v) - noise.median).max(1.0);
        q[3 + 3 * i] = f64::from(x);
        q[4 + 3 * i] = f64::from(y);
    }
    let np = 2 + 3 * k;
    let (mut jtj, mut jtr) = (Normal::zeros(), Params::zeros());
    let (mut c0, used) = cost(frame, win, noise, &q, k, Some((&mut jtj, &mut jtr)));
    if used <= np + 2 {
        return None;
    }
    let (mut jtj_next, mut jtr_next) = (Normal::zeros(), Params::zeros());
    let mut lambda = 1e-3;
    for _ in 0..MAX_ITER {
        let mut damped = jtj;
        for i in 0..NP {
            if i < np {
                damped[(i, i)] *= 1.0 + lambda;
            } else {
                damped[(i, i)] = 1.0;
            }
        }
        let step = damped.cholesky()?.solve(&(-jtr));
        let next = q + step;
        let valid = next[1] > 0.3 && (0..k).all(|i| next[2 + 3 * i] > 0.0);
        // The step's cost and, in the same pass, its normal equations (kept if it is taken).
        let (c1, _) = if valid {
            cost(
                frame,
                win,
                noise,
                &next,
                k,
                Some((&mut jtj_next, &mut jtr_next)),
            )
        } else {
            (f64::INFINITY, 0)
        };
        if c1 < c0 {
            let moved = (0..k)
                .map(|i| step[3 + 3 * i].hypot(step[4 + 3 * i]))
                .fold(0.0, f64::max);
            q = next;
            c0 = c1;
            std::mem::swap(&mut jtj, &mut jtj_next);
            std::mem::swap(&mut jtr, &mut jtr_next);
            lambda = (lambda * 0.3).max(1e-7);
            if moved < CONVERGED_PX {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e6 {
                break;
            }
        }
    }
    if !(q[1].is_finite() && (0.3..=5.0).contains(&q[1])) {
        return None;
    }
    // The covariance at the solution (undamped), scaled by the reduced chi-square when the
    // model fits worse than the noise.
    let mut info = jtj;
    for i in np..NP {
        info[(i, i)] = 1.0;
    }
    let cov = info.cholesky()?.inverse();
    let scale = (c0 / (used - np) as f64).max(1.0);
    let [wx0, wy0, wx1, wy1] = win;
    let inside = |p: &Pixel| {
        p.u >= f64::from(wx0)
            && p.u <= f64::from(wx1)
            && p.v >= f64::from(wy0)
            && p.v <= f64::from(wy1)
    };
    let total: f64 = (0..k).map(|i| q[2 + 3 * i]).sum();
    for i in 0..k {
        let a = q[2 + 3 * i];
        let centre = Pixel::new(q[3 + 3 * i], q[4 + 3 * i]);
        let var_a = cov[(2 + 3 * i, 2 + 3 * i)] * scale;
        let var_c = (cov[(3 + 3 * i, 3 + 3 * i)] + cov[(4 + 3 * i, 4 + 3 * i)]) * scale / 2.0;
        // Each light significant, inside the window, and apart from the others.
        if !(centre.is_finite() && inside(&centre) && a > 3.0 * var_a.sqrt() && var_c.is_finite()) {
            return None;
        }
        if out[..i].iter().any(|o| o.centre.distance(&centre) < 1.0) {
            return None;
        }
        out[i] = Spot {
            centre,
            share: a / total,
            sigma_px: var_c.sqrt(),
            peak: 0,
            saturated: 0,
            area: 0,
            bbox: [u32::MAX, u32::MAX, 0, 0],
        };
    }
    // The blob's pixels, each to its nearest light: its box, area, peak and saturation (a
    // static light beside the drone's keeps a box of its own).
    for y in bbox[1]..=bbox[3] {
        let row = frame.row(y);
        for x in bbox[0]..=bbox[2] {
            let v = row[x as usize];
            if v <= t {
                continue;
            }
            let p = Pixel::new(f64::from(x), f64::from(y));
            let Some(i) = (0..k).min_by(|&a, &b| {
                out[a]
                    .centre
                    .distance(&p)
                    .total_cmp(&out[b].centre.distance(&p))
            }) else {
                continue;
            };
            let o = &mut out[i];
            o.peak = o.peak.max(v);
            o.area += 1;
            o.bbox = [
                o.bbox[0].min(x),
                o.bbox[1].min(y),
                o.bbox[2].max(x),
                o.bbox[3].max(y),
            ];
            if v == SATURATED {
                o.saturated += 1;
            }
        }
    }
    // Every light holds a pixel of the blob (a fitted centre with none is no light of it).
    if out[..k].iter().any(|o| o.area == 0) {
        return None;
    }
    Some(k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::math::erf;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal as Gauss, Poisson};

    const GAIN: f64 = 4.0;
    const BG: f64 = 5.0;
    const READ: f64 = 1.0;

    /// A 40x40 frame of point lights `(u, v, electrons)` through a Gaussian PSF of `psf` px
    /// integrated over each pixel (as the SITL renders them), with photon and read noise.
    fn render(lights: &[(f64, f64, f64)], psf: f64, rng: &mut impl Rng) -> Frame {
        let n = 40u32;
        let mut f = Frame::black(n, n).unwrap();
        let k = 1.0 / (psf * std::f64::consts::SQRT_2);
        let read = Gauss::new(0.0, READ).unwrap();
        for y in 0..n {
            for x in 0..n {
                let (xf, yf) = (f64::from(x), f64::from(y));
                let mut e = BG * GAIN;
                for &(u, v, el) in lights {
                    let gx = 0.5 * (erf((xf + 0.5 - u) * k) - erf((xf - 0.5 - u) * k));
                    let gy = 0.5 * (erf((yf + 0.5 - v) * k) - erf((yf - 0.5 - v) * k));
                    e += el * gx * gy;
                }
                let e = Poisson::new(e.max(1e-9))
                    .map(|p| p.sample(rng))
                    .unwrap_or(e);
                let dn = e / GAIN + read.sample(rng);
                f.row_mut(y)[x as usize] = dn.round().clamp(0.0, 255.0) as u8;
            }
        }
        f
    }

    fn noise() -> PixelNoise {
        PixelNoise {
            median: BG,
            noise_dn: (READ * READ + BG / GAIN).sqrt(),
            gain_e_per_dn: GAIN,
        }
    }

    /// The box of the pixels above `t` (the test frames hold one blob).
    fn bbox(f: &Frame, t: u8) -> Option<[u32; 4]> {
        let mut b: Option<[u32; 4]> = None;
        for y in 0..f.height() {
            for (x, &v) in f.row(y).iter().enumerate() {
                if v > t {
                    let x = x as u32;
                    b = Some(match b {
                        None => [x, y, x, y],
                        Some([x0, y0, x1, y1]) => [x0.min(x), y0.min(y), x1.max(x), y1.max(y)],
                    });
                }
            }
        }
        b
    }

    #[test]
    fn a_single_light_is_never_split() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(27);
        let mut out = [Spot::default(); MAX_SPOTS];
        let mut split_count = 0;
        let mut looked = 0;
        // From dim (peak ~25 DN) to saturated over tens of pixels, PSF 0.8 to 1.6 px.
        for i in 0..3000 {
            let electrons = 600.0 * 1.0015f64.powi(i);
            let psf = 0.8 + 0.8 * rng.random::<f64>();
            let (u, v) = (20.0 + rng.random::<f64>(), 20.0 + rng.random::<f64>());
            let f = render(&[(u, v, electrons)], psf, &mut rng);
            let Some(b) = bbox(&f, 17) else { continue };
            looked += 1;
            if split(&f, b, 17, &noise(), psf, &mut out).is_some() {
                split_count += 1;
            }
        }
        assert!(looked > 2900, "{looked}");
        assert_eq!(
            split_count, 0,
            "single lights split: {split_count} of {looked}"
        );
    }

    #[test]
    fn two_lights_are_split_from_3_5_pixels_apart() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(28);
        let mut out = [Spot::default(); MAX_SPOTS];
        // The small-6dof scenario's LEDs at 5 m: about 2400 electrons each, PSF 1 px.
        for (apart, min_split) in [(3.5, 0.9), (4.0, 0.99), (5.0, 1.0), (6.0, 1.0)] {
            let (mut n, mut sq, mut sq_sigma) = (0, 0.0, 0.0);
            let trials = 200;
            for _ in 0..trials {
                let phi = rng.random::<f64>() * std::f64::consts::PI;
                let (cu, cv) = (20.0 + rng.random::<f64>(), 20.0 + rng.random::<f64>());
                let (du, dv) = (apart / 2.0 * phi.cos(), apart / 2.0 * phi.sin());
                let flux = 2400.0 * (0.7 + 0.6 * rng.random::<f64>());
                let lights = [(cu - du, cv - dv, 2400.0), (cu + du, cv + dv, flux)];
                let f = render(&lights, 1.0, &mut rng);
                let Some(b) = bbox(&f, 17) else { continue };
                let Some(k) = split(&f, b, 17, &noise(), 1.0, &mut out) else {
                    continue;
                };
                assert_eq!(k, 2);
                n += 1;
                for s in &out[..2] {
                    let err = lights
                        .iter()
                        .map(|l| Pixel::new(l.0, l.1).distance(&s.centre))
                        .fold(f64::INFINITY, f64::min);
                    sq += err * err / 2.0;
                    sq_sigma += s.sigma_px * s.sigma_px;
                }
            }
            let rate = f64::from(n) / f64::from(trials);
            let rms = (sq / f64::from(2 * n)).sqrt();
            let sigma = (sq_sigma / f64::from(2 * n)).sqrt();
            assert!(rate >= min_split, "{apart} px: split in {rate}");
            // Each centre within a tenth of a pixel, and its sigma says so within a factor 2.
            assert!(rms < 0.1, "{apart} px: rms {rms}");
            assert!(
                rms < 2.0 * sigma && sigma < 2.0 * rms,
                "{apart} px: rms {rms} sigma {sigma}"
            );
        }
    }
}
