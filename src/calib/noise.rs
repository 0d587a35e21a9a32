//! The sensor's gain (electrons per DN) from frames of a static scene: the photon transfer
//! method (J. R. Janesick, "Photon Transfer: DN -> lambda", SPIE Press, 2007, ch. 3 and 5).
//!
//! Each pixel's temporal mean and variance over the frames are binned by the mean; a pixel's
//! variance is its read noise (with the quantisation) plus its shot noise, `mean / gain` in DN^2
//! above the black level, so the bins lie on a line whose slope is `1 / gain`. The line is
//! fitted by weighted least squares, each bin weighted by the inverse variance of its mean
//! variance (a sample variance of `n` values has variance `2 var^2 / (n - 1)`). Pixels that
//! clip in any frame (0 or 255) are left out, and so is every grey level where that took more
//! than 1 % of the pixels: clipping hides noise, and the pixels kept there are the quiet ones
//! (a selection that bent the line and halved the gain's accuracy). This is the gain the
//! detector's centroid sigma uses (`[detector] gain_e_per_dn`).

use crate::detect::Frame;

/// Why no gain could be measured.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NoiseError {
    #[error("{0} frames: the variance needs at least {MIN_FRAMES} frames of the static scene")]
    TooFewFrames(usize),
    #[error("frame {index} is {got_w}x{got_h}, the first is {w}x{h}: one camera at one size")]
    SizeMismatch {
        index: usize,
        got_w: u32,
        got_h: u32,
        w: u32,
        h: u32,
    },
    #[error(
        "the scene's unclipped pixels span only {levels} grey levels with {MIN_BIN_PIXELS} or more pixels each \
         (need {MIN_LEVELS}): show the camera a scene with a range of brightness (lights, their halos, a lit wall) \
         that does not move"
    )]
    TooFewLevels { levels: usize },
    #[error(
        "the variance does not grow with the signal (slope {slope:.3e} DN): is the scene static?"
    )]
    NoShotNoise { slope: f64 },
}

/// The least frames worth a variance.
pub const MIN_FRAMES: usize = 8;
/// Pixels a bin needs to count.
pub const MIN_BIN_PIXELS: u32 = 20;
/// The smallest relative error a level's mean variance is given in the fit.
const REL_FLOOR: f64 = 0.03;
/// Bins (one grey level wide) the fit needs.
pub const MIN_LEVELS: usize = 8;

/// The photon transfer fit.
#[derive(Debug, Clone, PartialEq)]
pub struct PhotonTransfer {
    /// Electrons per DN.
    pub gain_e_per_dn: f64,
    /// Its standard error, from the fit.
    pub gain_sigma: f64,
    /// The fitted variance at a mean of 0 DN (read noise and quantisation, less the black
    /// level's share of shot noise), DN^2.
    pub intercept_dn2: f64,
    /// Grey levels (bins) and pixels the fit used.
    pub levels: usize,
    pub pixels: u64,
    /// The range of means used, DN.
    pub mean_range_dn: (f64, f64),
    /// Reduced chi-square of the fit (about 1 when the model holds).
    pub chi2_per_dof: f64,
}

/// Measures the gain from `frames` of one camera looking at a scene that does not change.
pub fn photon_transfer(frames: &[Frame]) -> Result<PhotonTransfer, NoiseError> {
    if frames.len() < MIN_FRAMES {
        return Err(NoiseError::TooFewFrames(frames.len()));
    }
    let (w, h) = (frames[0].width(), frames[0].height());
    for (index, f) in frames.iter().enumerate() {
        if f.width() != w || f.height() != h {
            return Err(NoiseError::SizeMismatch {
                index,
                got_w: f.width(),
                got_h: f.height(),
                w,
                h,
            });
        }
    }
    let n = frames.len() as f64;
    // Per grey level of the mean: pixel count, sum of means, sum of variances.
    let mut count = [0u32; 256];
    let mut sum_mean = [0.0f64; 256];
    let mut sum_var = [0.0f64; 256];
    // Pixels left out for clipping, per grey level of their mean.
    let mut clipped_at = [0u32; 256];
    for y in 0..h {
        let rows: Vec<&[u8]> = frames.iter().map(|f| f.row(y)).collect();
        for x in 0..w as usize {
            let (mut s, mut ss, mut clipped) = (0.0f64, 0.0f64, false);
            for r in &rows {
                let v = r[x];
                clipped |= v == 0 || v == 255;
                let v = f64::from(v);
                s += v;
                ss += v * v;
            }
            let mean = s / n;
            if clipped {
                clipped_at[(mean.round() as usize).min(255)] += 1;
                continue;
            }
            let var = ((ss - s * mean) / (n - 1.0)).max(0.0);
            let bin = mean.round() as usize;
            count[bin] += 1;
            sum_mean[bin] += mean;
            sum_var[bin] += var;
        }
    }
    // Weighted least squares of var = a + b mean over the bins.
    // A level where clipping took more than 1 % of the pixels is biased (the pixels kept are
    // the quiet ones), so it is left out too.
    let usable = |k: usize| count[k] >= MIN_BIN_PIXELS && clipped_at[k] * 100 <= count[k];
    // Per usable level: mean, mean variance, weight, pixels.
    let bins: Vec<(f64, f64, f64, u32)> = (0..256)
        .filter(|&k| usable(k))
        .map(|k| {
            let c = f64::from(count[k]);
            let (m, v) = (sum_mean[k] / c, sum_var[k] / c);
            // The mean of c sample variances: variance 2 v^2 / ((n - 1) c); at least
            // REL_FLOOR of it, so that the background's millions of pixels, whose noisy means
            // spill into the next levels at the same variance, do not flatten the line.
            let rel = (2.0 / ((n - 1.0) * c)).sqrt().max(REL_FLOOR);
            let sd = v.max(1.0 / 12.0) * rel;
            (m, v, 1.0 / (sd * sd), count[k])
        })
        .collect();
    if bins.len() < MIN_LEVELS {
        return Err(NoiseError::TooFewLevels { levels: bins.len() });
    }
    let (mut sw, mut swx, mut swy, mut swxx, mut swxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, y, wt, _) in &bins {
        sw += wt;
        swx += wt * x;
        swy += wt * y;
        swxx += wt * x * x;
        swxy += wt * x * y;
    }
    let det = sw * swxx - swx * swx;
    let slope = (sw * swxy - swx * swy) / det;
    let intercept = (swxx * swy - swx * swxy) / det;
    if !(slope.is_finite() && slope > 0.0) {
        return Err(NoiseError::NoShotNoise { slope });
    }
    let chi2: f64 = bins
        .iter()
        .map(|&(x, y, wt, _)| wt * (y - intercept - slope * x).powi(2))
        .sum();
    let dof = (bins.len() - 2) as f64;
    let chi2_per_dof = chi2 / dof;
    // The slope's standard error, scaled by the fit's own scatter when it exceeds the model's.
    let slope_sigma = (sw / det).sqrt() * chi2_per_dof.max(1.0).sqrt();
    let gain = 1.0 / slope;
    Ok(PhotonTransfer {
        gain_e_per_dn: gain,
        gain_sigma: gain * slope_sigma / slope,
        intercept_dn2: intercept,
        levels: bins.len(),
        pixels: bins.iter().map(|b| u64::from(b.3)).sum(),
        mean_range_dn: (
            bins.iter().map(|b| b.0).fold(f64::INFINITY, f64::min),
            bins.iter().map(|b| b.0).fold(f64::NEG_INFINITY, f64::max),
        ),
        chi2_per_dof,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal, Poisson};

    /// Frames of a horizontal ramp of light (0 to `peak_e` electrons) on a sensor with black
    /// level `dark_dn`, `gain` electrons per DN and `read_dn` read noise, rounded to 8 bits.
    fn ramp(n: usize, gain: f64, read_dn: f64, dark_dn: f64, peak_e: f64) -> Vec<Frame> {
        let (w, h) = (256u32, 64u32);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let read = Normal::new(0.0, read_dn).unwrap();
        (0..n)
            .map(|_| {
                let mut data = vec![0u8; (w * h) as usize];
                for y in 0..h {
                    for x in 0..w {
                        let e_mean = peak_e * f64::from(x) / f64::from(w - 1) + 1.0;
                        let e = Poisson::new(e_mean).unwrap().sample(&mut rng);
                        let dn = dark_dn + e / gain + read.sample(&mut rng);
                        data[(y * w + x) as usize] = dn.round().clamp(0.0, 255.0) as u8;
                    }
                }
                Frame::from_grey(w, h, w as usize, data).unwrap()
            })
            .collect()
    }

    #[test]
    fn the_gain_of_a_simulated_sensor_is_found() {
        for &(gain, read) in &[(4.0, 1.0), (1.5, 2.0), (12.0, 0.7)] {
            let peak_e = 200.0 * gain;
            let pt = photon_transfer(&ramp(32, gain, read, 6.0, peak_e)).unwrap();
            let err = (pt.gain_e_per_dn - gain) / gain;
            assert!(
                err.abs() < 0.05,
                "gain {gain}: measured {:.3} +- {:.3} ({} levels)",
                pt.gain_e_per_dn,
                pt.gain_sigma,
                pt.levels
            );
            // The claimed error is honest: the truth within 4 sigma.
            assert!(
                (pt.gain_e_per_dn - gain).abs() < 4.0 * pt.gain_sigma,
                "{pt:?}"
            );
        }
    }

    #[test]
    fn bad_input_is_refused_with_the_reason() {
        let frames = ramp(8, 4.0, 1.0, 6.0, 800.0);
        assert_eq!(
            photon_transfer(&frames[..3]),
            Err(NoiseError::TooFewFrames(3))
        );
        // A flat scene: one grey level.
        let flat: Vec<Frame> = (0..8)
            .map(|_| Frame::from_grey(64, 64, 64, vec![40u8; 64 * 64]).unwrap())
            .collect();
        assert!(matches!(
            photon_transfer(&flat),
            Err(NoiseError::TooFewLevels { .. })
        ));
        let mut mixed = frames.clone();
        mixed[5] = Frame::from_grey(64, 64, 64, vec![40u8; 64 * 64]).unwrap();
        assert!(matches!(
            photon_transfer(&mixed),
            Err(NoiseError::SizeMismatch { index: 5, .. })
        ));
    }
}
