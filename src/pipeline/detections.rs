//! What one camera's tracker made of one frame, before the lens: the blobs with their pixel
//! noise, and why there is none. A [`CameraStage`](super::CameraStage) makes it
//! (`detect`) and turns it into rays (`observe`); between the two it can cross a network
//! (a camera node publishes it, `net::wire` encodes it), so a camera on another host gives the
//! same rays, to the last bit, as a local one.

use crate::geometry::Pixel;

/// What the tracker did with the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackStatus {
    /// The light was found: `blobs[0]` with one light; with a constellation every candidate blob.
    Tracked,
    /// Not found; the tracker coasts on its prediction.
    Coasting,
    /// No track; `static_lights_seen` tells whether only static lights were seen.
    Lost,
    /// The camera's pose is still being solved from the pattern.
    PatternPending,
}

/// One blob as fusion needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectedBlob {
    /// Sub-pixel position (pixel (0, 0) at the centre of the top-left pixel).
    pub centroid: Pixel,
    /// The centroid's covariance, pixels^2: `[xx, xy, yy]` (the detector's noise is the same on
    /// both axes, so `xy` is 0 and `xx == yy` today).
    pub covariance_px2: [f64; 3],
    /// Sum of `I - T` over the blob.
    pub flux: f64,
    /// Pixels above the threshold.
    pub area: u32,
}

impl DetectedBlob {
    /// A blob of isotropic centroid noise `sigma_px`.
    pub fn isotropic(centroid: Pixel, sigma_px: f64, flux: f64, area: u32) -> DetectedBlob {
        let v = sigma_px * sigma_px;
        DetectedBlob {
            centroid,
            covariance_px2: [v, 0.0, v],
            flux,
            area,
        }
    }

    /// The centroid's sigma per axis, pixels (the root mean square of the two axes'; exactly
    /// the detector's `sigma_px` for an isotropic blob: `sqrt(s * s) == s` in IEEE arithmetic).
    pub fn sigma_px(&self) -> f64 {
        ((self.covariance_px2[0] + self.covariance_px2[2]) / 2.0).sqrt()
    }
}

/// One camera's detections in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Detections {
    /// Camera id (as in the config and the frame stream).
    pub camera_id: u32,
    pub seq: u64,
    /// Capture time, microseconds, on the source's clock.
    pub capture_us: u64,
    pub status: TrackStatus,
    /// With one light: the tracked blob when `Tracked`. With a constellation: every candidate
    /// blob, brightest first (at most [`MAX_BLOBS`]).
    pub blobs: Vec<DetectedBlob>,
    /// Candidates found in the searched region (more than 1: ambiguous).
    pub candidates: u32,
    /// Blobs taken for static lights and left out.
    pub static_lights_seen: u32,
    /// Detection and tracking time, microseconds.
    pub detect_us: u32,
}

/// Blobs reported per frame at most (a constellation's brightest).
pub const MAX_BLOBS: usize = 12;

impl Detections {
    /// No blob, with a status and no time spent.
    pub fn empty(camera_id: u32, seq: u64, capture_us: u64, status: TrackStatus) -> Detections {
        Detections {
            camera_id,
            seq,
            capture_us,
            status,
            blobs: Vec::new(),
            candidates: 0,
            static_lights_seen: 0,
            detect_us: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_isotropic_blob_gives_its_sigma_back_exactly() {
        let mut s = 1e-3_f64;
        while s < 30.0 {
            let b = DetectedBlob::isotropic(Pixel::new(1.0, 2.0), s, 10.0, 3);
            assert_eq!(b.sigma_px(), s);
            s *= 1.0137;
        }
    }
}
