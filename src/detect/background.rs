//! A frame's background from a sparse sample of its pixels (every 8th pixel of every 8th row):
//! the median and a robust sigma (1.4826 times the median absolute deviation, Hampel 1974), for
//! the automatic threshold and for the centroids' pixel noise.

use super::frame::Frame;

/// Sampling step (rows and columns) of the automatic threshold's background estimate.
const AUTO_SAMPLE_STEP: usize = 8;
/// MAD to standard deviation for a Gaussian.
const MAD_TO_SIGMA: f64 = 1.4826;
/// Standard deviation of rounding to whole grey levels, DN.
pub(super) const QUANTISATION_SIGMA: f64 = 0.288_675_134_594_812_9;

/// The background of a frame, from a sparse sample of its pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Background {
    /// Median grey level.
    pub median: u8,
    /// Robust standard deviation (1.4826 times the median absolute deviation, at least 0.5),
    /// for the automatic threshold.
    pub sigma: f64,
    /// The pixels' noise, DN: the same robust sigma with the deviation interpolated within its
    /// grey level (at least the quantisation's), for the centroids' noise.
    pub noise_dn: f64,
}

/// The automatic threshold: median of a sparse sample plus `k` robust sigmas, at least
/// `min_delta` above the median.
pub fn auto_threshold(frame: &Frame, k: f64, min_delta: u8) -> u8 {
    threshold_above(background(frame), k, min_delta)
}

/// `k` robust sigmas above the background's median, at least `min_delta` above it.
pub(super) fn threshold_above(bg: Background, k: f64, min_delta: u8) -> u8 {
    let delta = (k * bg.sigma).max(f64::from(min_delta));
    (f64::from(bg.median) + delta).round().clamp(0.0, 254.0) as u8
}

/// The background's median and robust sigma, from every 8th pixel of every 8th row.
pub fn background(frame: &Frame) -> Background {
    let mut hist = [0u32; 256];
    let mut n = 0u32;
    for y in (0..frame.height()).step_by(AUTO_SAMPLE_STEP) {
        for &v in frame.row(y).iter().step_by(AUTO_SAMPLE_STEP) {
            hist[v as usize] += 1;
            n += 1;
        }
    }
    let quantile = |h: &[u32; 256], q: u32| -> usize {
        let mut acc = 0;
        for (i, c) in h.iter().enumerate() {
            acc += c;
            if acc > q {
                return i;
            }
        }
        255
    };
    let med = quantile(&hist, n / 2);
    let mut dev = [0u32; 256];
    for (v, c) in hist.iter().enumerate() {
        dev[v.abs_diff(med)] += c;
    }
    let mad = quantile(&dev, n / 2) as f64;
    // The same median absolute deviation with the grey levels taken as the centres of bins one
    // level wide (deviation 0 covers [0, 0.5)), interpolated within its bin: the integer MAD of
    // a 1 DN noise is 1, which reads as 1.48 DN.
    let half = f64::from(n) / 2.0;
    let mut below = 0.0;
    let mut mad_fine = mad;
    for (k, &c) in dev.iter().enumerate() {
        let c = f64::from(c);
        if below + c > half {
            let (lo, width) = if k == 0 {
                (0.0, 0.5)
            } else {
                (k as f64 - 0.5, 1.0)
            };
            mad_fine = lo + width * (half - below) / c;
            break;
        }
        below += c;
    }
    Background {
        median: med.min(255) as u8,
        sigma: (MAD_TO_SIGMA * mad).max(0.5),
        noise_dn: (MAD_TO_SIGMA * mad_fine).max(QUANTISATION_SIGMA),
    }
}
