//! Sub-pixel refinement of a blob's centre by a least-squares fit (Levenberg-Marquardt, Marquardt
//! 1963) of a 2D isotropic Gaussian plus background on the unsaturated pixels around it.

use nalgebra::{Matrix5, Vector5};

use super::blobs::SATURATED;
use super::frame::Frame;
use crate::geometry::Pixel;

/// Least-squares fit of `A exp(-r^2 / (2 s^2)) + B` on the unsaturated pixels of a window around
/// `start`; returns the fitted centre if the fit converged near the start.
pub(super) fn gaussian_fit(
    frame: &Frame,
    start: Pixel,
    spread: f64,
    threshold: u8,
) -> Option<Pixel> {
    const MAX_ITER: usize = 15;
    let half = (2.5 * spread.max(0.8)).ceil().clamp(2.0, 6.0) as i64;
    let (cx, cy) = (start.u.round() as i64, start.v.round() as i64);
    let (w, h) = (i64::from(frame.width()), i64::from(frame.height()));
    if cx - half < 0 || cy - half < 0 || cx + half >= w || cy + half >= h {
        return None;
    }
    let mut peak = 0u8;
    let mut floor = 255u8;
    for y in cy - half..=cy + half {
        for &v in &frame.row(y as u32)[(cx - half) as usize..=(cx + half) as usize] {
            peak = peak.max(v);
            floor = floor.min(v);
        }
    }
    // Parameters: A, x0, y0, s, B.
    let mut q = Vector5::new(
        f64::from(peak) - f64::from(floor),
        start.u,
        start.v,
        spread.max(0.7),
        f64::from(floor),
    );
    let mut lambda = 1e-3;
    let cost = |q: &Vector5<f64>| -> f64 {
        let mut c = 0.0;
        for y in cy - half..=cy + half {
            let row = frame.row(y as u32);
            for x in cx - half..=cx + half {
                let v = row[x as usize];
                if v == SATURATED {
                    continue;
                }
                let (dx, dy) = (x as f64 - q[1], y as f64 - q[2]);
                let g = (-(dx * dx + dy * dy) / (2.0 * q[3] * q[3])).exp();
                let r = q[0] * g + q[4] - f64::from(v);
                c += r * r;
            }
        }
        c
    };
    let mut c0 = cost(&q);
    for _ in 0..MAX_ITER {
        let mut jtj = Matrix5::zeros();
        let mut jtr = Vector5::zeros();
        let mut used = 0;
        for y in cy - half..=cy + half {
            let row = frame.row(y as u32);
            for x in cx - half..=cx + half {
                let v = row[x as usize];
                if v == SATURATED {
                    continue;
                }
                used += 1;
                let (dx, dy) = (x as f64 - q[1], y as f64 - q[2]);
                let s2 = q[3] * q[3];
                let r2 = dx * dx + dy * dy;
                let g = (-r2 / (2.0 * s2)).exp();
                let r = q[0] * g + q[4] - f64::from(v);
                let j = Vector5::new(
                    g,
                    q[0] * g * dx / s2,
                    q[0] * g * dy / s2,
                    q[0] * g * r2 / (s2 * q[3]),
                    1.0,
                );
                jtj += j * j.transpose();
                jtr += j * r;
            }
        }
        if used < 8 {
            return None;
        }
        let mut damped = jtj;
        for i in 0..5 {
            damped[(i, i)] *= 1.0 + lambda;
        }
        let step = damped.lu().solve(&(-jtr))?;
        let next = q + step;
        let c1 = if next[3] > 0.3 && next[0] > 0.0 {
            cost(&next)
        } else {
            f64::INFINITY
        };
        if c1 < c0 {
            let done = step.fixed_rows::<2>(1).norm() < 1e-6;
            q = next;
            c0 = c1;
            lambda = (lambda * 0.3).max(1e-7);
            if done {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e6 {
                break;
            }
        }
    }
    let _ = threshold;
    let c = Pixel::new(q[1], q[2]);
    (c.is_finite() && c.distance(&start) < 1.0 && q[3] < 3.0 * spread.max(0.8) + 1.0).then_some(c)
}
