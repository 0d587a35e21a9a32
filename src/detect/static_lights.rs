//! Lights that do not move: the calibration pattern, reflections, indicator LEDs.
//!
//! They are learned from a few frames with the drone's light off ([`learn`]) and then handled
//! by position in the tracker: a blob that is one of them is ignored, and a blob in which the
//! drone's light has merged with one of them has the static light's known flux and first
//! moment subtracted ([`StaticLight::separate`]), so the track neither jumps to the static
//! light nor loses the drone while it passes over it (the seed's Figure 15 situation).

use serde::{Deserialize, Serialize};

use super::blobs::{Blob, BlobDetector, Roi};
use super::frame::Frame;
use crate::geometry::Pixel;

/// A learned static light.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StaticLight {
    /// Centroid, pixels.
    pub u: f64,
    pub v: f64,
    /// Radius within which a blob's centroid counts as this light, pixels.
    pub radius: f64,
    /// Mean threshold-subtracted flux.
    pub flux: f64,
    /// Mean area, pixels.
    pub area: f64,
}

/// What a blob is with respect to a static light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Separation {
    /// Nothing to do with this light.
    Unrelated,
    /// It is the static light (alone).
    IsStatic,
    /// The drone's light merged with the static light; its own centroid, flux and the
    /// centroid's noise, pixels (one axis).
    Merged {
        centroid: Pixel,
        flux: f64,
        sigma_px: f64,
    },
}

/// How far outside a blob's box of pixels a static light's centre may lie and still be part of
/// it, pixels (centroid noise of the learned position).
const CONTAIN_MARGIN_PX: f64 = 0.5;

/// Flux ratio to the learned flux above which a blob on a static light holds another light too.
const MERGE_FLUX_RATIO: f64 = 1.4;

/// How well the learned flux stands for the static light's share of a merged blob (relative,
/// one sigma): photon noise, and the pixels between the two lights that rise above the
/// threshold only when they touch. A share off by `d` moves the separated centroid by
/// `d / rest` times the distance between the two lights. Measured in `tests/tracker.rs`
/// (`a_merged_centroid_says_how_far_off_it_may_be`): 0.05 makes the separated centroids' errors
/// their stated sigma (RMS about 1, at most about 2 sigmas); the blob's own sigma alone
/// understated them about 9 times.
pub const MERGED_FLUX_UNCERTAINTY: f64 = 0.05;

impl StaticLight {
    pub fn position(&self) -> Pixel {
        Pixel::new(self.u, self.v)
    }

    /// Whether the blob is this light, contains it together with another light, or neither.
    ///
    /// A blob holds this light only when the light's centre lies within the blob's own box of
    /// pixels: a separate blob a few pixels away (the drone standing next to a pattern light)
    /// is unrelated to it, however bright either is.
    pub fn separate(&self, b: &Blob) -> Separation {
        let p = self.position();
        let [x0, y0, x1, y1] = b.bbox;
        let m = CONTAIN_MARGIN_PX;
        let contains = p.u >= f64::from(x0) - m
            && p.u <= f64::from(x1) + m
            && p.v >= f64::from(y0) - m
            && p.v <= f64::from(y1) + m;
        if !contains {
            return Separation::Unrelated;
        }
        if b.weighted_centroid.distance(&p) <= self.radius && b.flux < MERGE_FLUX_RATIO * self.flux
        {
            return Separation::IsStatic;
        }
        let rest = b.flux - self.flux;
        if rest <= 0.0 {
            return Separation::IsStatic;
        }
        let c = b.weighted_centroid;
        let centroid = Pixel::new(
            (b.flux * c.u - self.flux * p.u) / rest,
            (b.flux * c.v - self.flux * p.v) / rest,
        );
        // The merged blob's noise, scaled up to the drone's share of the flux, and the static
        // light's share known only so well.
        let own = b.flux / rest * b.sigma_px;
        let share = MERGED_FLUX_UNCERTAINTY * self.flux / rest * centroid.distance(&p);
        Separation::Merged {
            centroid,
            flux: rest,
            sigma_px: own.hypot(share),
        }
    }
}

/// Learns static lights: blobs seen at the same place (within `tolerance_px`) in at least half
/// of the frames.
pub fn learn(
    frames: &[Frame],
    detector: &mut BlobDetector,
    roi: Option<Roi>,
    tolerance_px: f64,
) -> Vec<StaticLight> {
    struct Cluster {
        su: f64,
        sv: f64,
        sflux: f64,
        sarea: f64,
        max_area: u32,
        n: usize,
    }
    let mut clusters: Vec<Cluster> = Vec::new();
    for f in frames {
        for b in detector.detect(f, roi) {
            let c = b.weighted_centroid;
            let hit = clusters.iter_mut().find(|k| {
                let n = k.n as f64;
                Pixel::new(k.su / n, k.sv / n).distance(&c) <= tolerance_px
            });
            match hit {
                Some(k) => {
                    k.su += c.u;
                    k.sv += c.v;
                    k.sflux += b.flux;
                    k.sarea += f64::from(b.area);
                    k.max_area = k.max_area.max(b.area);
                    k.n += 1;
                }
                None => clusters.push(Cluster {
                    su: c.u,
                    sv: c.v,
                    sflux: b.flux,
                    sarea: f64::from(b.area),
                    max_area: b.area,
                    n: 1,
                }),
            }
        }
    }
    clusters
        .into_iter()
        .filter(|k| 2 * k.n >= frames.len().max(1))
        .map(|k| {
            let n = k.n as f64;
            StaticLight {
                u: k.su / n,
                v: k.sv / n,
                radius: (f64::from(k.max_area) / std::f64::consts::PI).sqrt() + tolerance_px,
                flux: k.sflux / n,
                area: k.sarea / n,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(u: f64, v: f64, half: u32, flux: f64) -> Blob {
        let (x, y) = (u.round() as u32, v.round() as u32);
        Blob {
            centroid: Pixel::new(u, v),
            weighted_centroid: Pixel::new(u, v),
            fitted: false,
            area: (2 * half + 1).pow(2),
            bbox: [x - half, y - half, x + half, y + half],
            peak: 200,
            saturated: 0,
            flux,
            elongation: 1.0,
            at_edge: false,
            sigma_px: 0.05,
        }
    }

    const LAMP: StaticLight = StaticLight {
        u: 397.16,
        v: 474.42,
        radius: 4.11,
        flux: 434.0,
        area: 14.0,
    };

    #[test]
    fn a_dimmer_light_beside_a_static_one_is_not_taken_for_it() {
        // The paper room's cam2 with the drone standing at the origin: its light 5.2 px from
        // a brighter pattern light, in a blob of its own (it was dropped as static before).
        let drone = blob(395.19, 469.59, 2, 375.0);
        assert_eq!(LAMP.separate(&drone), Separation::Unrelated);
    }

    #[test]
    fn the_static_light_alone_and_merged_are_still_told_apart() {
        assert_eq!(
            LAMP.separate(&blob(397.2, 474.4, 2, 440.0)),
            Separation::IsStatic
        );
        // The drone's light (flux 400) merged 2 px above the lamp.
        let f = 434.0 + 400.0;
        let c = Pixel::new(
            (434.0 * 397.16 + 400.0 * 397.16) / f,
            (434.0 * 474.42 + 400.0 * 472.42) / f,
        );
        let mut b = blob(c.u, c.v, 3, f);
        b.weighted_centroid = c;
        match LAMP.separate(&b) {
            Separation::Merged {
                centroid,
                flux,
                sigma_px,
            } => {
                assert!((flux - 400.0).abs() < 1e-9);
                assert!(centroid.distance(&Pixel::new(397.16, 472.42)) < 1e-9);
                // The blob's noise scaled to the drone's share, and the lamp's share known to
                // MERGED_FLUX_UNCERTAINTY, 2 px away.
                let own = f / 400.0 * b.sigma_px;
                let share = MERGED_FLUX_UNCERTAINTY * 434.0 / 400.0 * 2.0;
                assert!((sigma_px - own.hypot(share)).abs() < 1e-9, "{sigma_px}");
                assert!(sigma_px > 0.1 && sigma_px > b.sigma_px, "{sigma_px}");
            }
            other => panic!("{other:?}"),
        }
    }
}
