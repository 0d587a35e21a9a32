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
    /// The drone's light merged with the static light; its own centroid and flux.
    Merged { centroid: Pixel, flux: f64 },
}

/// Flux ratio to the learned flux above which a blob on a static light holds another light too.
const MERGE_FLUX_RATIO: f64 = 1.4;

impl StaticLight {
    pub fn position(&self) -> Pixel {
        Pixel::new(self.u, self.v)
    }

    /// Whether the blob is this light, contains it together with another light, or neither.
    pub fn separate(&self, b: &Blob) -> Separation {
        let p = self.position();
        let [x0, y0, x1, y1] = b.bbox;
        let covers = p.u >= f64::from(x0) - self.radius
            && p.u <= f64::from(x1) + self.radius
            && p.v >= f64::from(y0) - self.radius
            && p.v <= f64::from(y1) + self.radius;
        if !covers {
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
        Separation::Merged {
            centroid,
            flux: rest,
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
