//! Sub-pixel accuracy of the detector on rendered spots, and region-of-interest equivalence.

mod common;

use common::spots::{render, Spot};
use fisheye_mocap::detect::{BlobDetector, DetectorParams, Frame, Roi, Threshold};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const BACKGROUND: f64 = 10.0;
const NOISE: f64 = 2.0;

/// RMS centroid error (pixels) over `n` random spots, for the weighted centroid and the fit.
fn rms_error(n: usize, peak: f64, seed: u64) -> (f64, f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut det = BlobDetector::new(DetectorParams {
        gaussian_fit: true,
        ..DetectorParams::default()
    });
    let mut frame = Frame::new();
    let (mut se_c, mut se_g, mut fitted) = (0.0, 0.0, 0usize);
    for _ in 0..n {
        let spot = Spot {
            u: 16.0 + rng.random_range(-0.5..0.5),
            v: 16.0 + rng.random_range(-0.5..0.5),
            sigma: rng.random_range(1.0..1.5),
            peak,
        };
        render(&mut frame, 32, 32, &[spot], BACKGROUND, NOISE, &mut rng);
        let blobs = det.detect(&frame, None);
        assert_eq!(blobs.len(), 1, "{blobs:?}");
        let b = blobs[0];
        se_c += (b.weighted_centroid.u - spot.u).powi(2) + (b.weighted_centroid.v - spot.v).powi(2);
        se_g += (b.centroid.u - spot.u).powi(2) + (b.centroid.v - spot.v).powi(2);
        fitted += usize::from(b.fitted);
    }
    (
        (se_c / n as f64).sqrt(),
        (se_g / n as f64).sqrt(),
        fitted as f64 / n as f64,
    )
}

#[test]
fn gaussian_spots_centroid_within_0_05_px_and_fit_within_0_03_px() {
    // "Peak 150 DN" is the brightest pixel above background: a pixel-integrated Gaussian of
    // sigma 1 to 1.5 px peaks at about 0.85 to 0.93 of its amplitude, so take the amplitude that
    // puts the centre pixel at 150.
    let (c, g, f) = rms_error(1000, 150.0 / 0.89, 1);
    println!("unsaturated: centroid RMS {c:.4} px, Gaussian fit RMS {g:.4} px, fitted {f:.3}");
    assert!(c <= 0.05, "centroid RMS {c}");
    assert!(g <= 0.03, "fit RMS {g}");
    assert!(f > 0.99, "fit succeeded for only {f}");
}

#[test]
fn saturated_spots_centroid_within_0_05_px() {
    let (c, g, _) = rms_error(1000, 600.0, 2);
    println!("saturated: centroid RMS {c:.4} px, fit on unsaturated pixels RMS {g:.4} px");
    assert!(c <= 0.05, "centroid RMS {c}");
    assert!(g <= 0.05, "fit RMS {g}");
}

#[test]
fn region_of_interest_gives_the_same_blobs_as_the_full_frame() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut frame = Frame::new();
    for _ in 0..20 {
        let spots: Vec<Spot> = (0..6)
            .map(|_| Spot {
                u: rng.random_range(10.0..790.0),
                v: rng.random_range(10.0..790.0),
                sigma: rng.random_range(0.8..2.0),
                peak: rng.random_range(60.0..500.0),
            })
            .collect();
        render(&mut frame, 800, 800, &spots, BACKGROUND, NOISE, &mut rng);
        for fit in [false, true] {
            let params = DetectorParams {
                threshold: Threshold::Fixed(40),
                gaussian_fit: fit,
                ..DetectorParams::default()
            };
            let mut det = BlobDetector::new(params);
            let full = det.detect(&frame, None).to_vec();
            let roi = Roi {
                x: rng.random_range(0..300),
                y: rng.random_range(0..300),
                w: rng.random_range(200..500),
                h: rng.random_range(200..500),
            };
            let part = det.detect(&frame, Some(roi)).to_vec();
            // Every blob wholly inside the ROI (not touching its edge) is identical.
            let inside: Vec<_> = part.iter().filter(|b| !b.at_edge).collect();
            let expected: Vec<_> = full
                .iter()
                .filter(|b| {
                    b.bbox[0] > roi.x
                        && b.bbox[1] > roi.y
                        && b.bbox[2] + 1 < roi.x + roi.w
                        && b.bbox[3] + 1 < roi.y + roi.h
                })
                .collect();
            assert_eq!(inside.len(), expected.len());
            for b in &inside {
                let mut twin = **expected
                    .iter()
                    .find(|e| e.bbox == b.bbox)
                    .expect("blob missing from full frame");
                // The edge flag is relative to the searched region.
                twin.at_edge = b.at_edge;
                assert_eq!(**b, twin);
            }
        }
    }
}

#[test]
fn filters_reject_small_large_and_elongated_blobs() {
    let mut frame = Frame::black(64, 64).unwrap();
    for y in 0..64 {
        frame.row_mut(y).fill(0);
    }
    frame.row_mut(5)[5] = 200; // one pixel
    for x in 20..40 {
        frame.row_mut(30)[x] = 200; // a line
        frame.row_mut(31)[x] = 200;
    }
    for y in 50..54 {
        for x in 50..54 {
            frame.row_mut(y)[x] = 200; // a 4x4 square
        }
    }
    let mut det = BlobDetector::new(DetectorParams {
        threshold: Threshold::Fixed(50),
        min_area: 2,
        max_area: 100,
        max_elongation: 4.0,
        gaussian_fit: false,
        ..DetectorParams::default()
    });
    let blobs = det.detect(&frame, None);
    assert_eq!(blobs.len(), 1, "{blobs:?}");
    assert_eq!(blobs[0].area, 16);
    det.params.max_area = 10;
    assert!(det.detect(&frame, None).is_empty());
}
