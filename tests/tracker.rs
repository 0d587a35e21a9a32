//! Tracker behaviour: window tracking, passing over a static light (the seed's Figure 15),
//! ambiguity, coasting and re-acquisition.

mod common;

use common::spots::{render, Spot};
use fisheye_mocap::detect::{
    static_lights, BlobDetector, DetectorParams, Frame, TrackOutcome, Tracker, TrackerParams,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const W: u32 = 800;

fn frame_at(spots: &[Spot], seq: u64, rng: &mut ChaCha8Rng) -> Frame {
    let mut f = Frame::new();
    render(&mut f, W, W, spots, 10.0, 2.0, rng);
    f.seq = seq;
    f.timestamp_us = seq * 33_333;
    f
}

fn light(u: f64, v: f64) -> Spot {
    Spot {
        u,
        v,
        sigma: 1.3,
        peak: 200.0,
    }
}

#[test]
fn passes_over_a_static_light_without_jumping_or_losing_the_track() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let statics = [light(400.0, 300.0), light(150.0, 620.0)];
    // Learn the static lights from frames with the drone's light off.
    let learn_frames: Vec<Frame> = (0..5).map(|i| frame_at(&statics, i, &mut rng)).collect();
    let mut det = BlobDetector::new(DetectorParams::default());
    let learned = static_lights::learn(&learn_frames, &mut det, None, 2.0);
    assert_eq!(learned.len(), 2, "{learned:?}");
    let mut tracker = Tracker::new(TrackerParams::default(), DetectorParams::default(), learned);
    // The drone flies straight through the first static light at 6 px per frame.
    let mut worst = 0.0f64;
    let mut merged_frames = 0;
    for k in 0..80u64 {
        let truth = (160.0 + 6.0 * k as f64, 300.0 + 0.4 * (k as f64 - 40.0));
        let mut spots = statics.to_vec();
        spots.push(light(truth.0, truth.1));
        let f = frame_at(&spots, 100 + k, &mut rng);
        match tracker.update(&f) {
            TrackOutcome::Tracked {
                position,
                full_search,
                merged_with_static,
                ..
            } => {
                let err = ((position.u - truth.0).powi(2) + (position.v - truth.1).powi(2)).sqrt();
                worst = worst.max(err);
                if k > 0 {
                    assert!(!full_search, "frame {k}: fell back to a full search");
                }
                merged_frames += usize::from(merged_with_static);
            }
            TrackOutcome::Coasting { predicted, .. } => {
                let err =
                    ((predicted.u - truth.0).powi(2) + (predicted.v - truth.1).powi(2)).sqrt();
                worst = worst.max(err);
            }
            TrackOutcome::Lost => panic!("frame {k}: track lost"),
        }
    }
    println!(
        "worst error while crossing the static light: {worst:.3} px, {merged_frames} merged frames"
    );
    assert!(merged_frames > 0, "the crossing never merged the lights");
    // Never near the static light's 400,300 unless the drone is: errors stay small.
    assert!(worst < 1.0, "worst error {worst} px");
}

#[test]
fn reports_ambiguity_coasts_and_reacquires() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut tracker = Tracker::new(TrackerParams::default(), DetectorParams::default(), vec![]);
    let f = frame_at(&[light(300.0, 300.0)], 0, &mut rng);
    assert!(matches!(
        tracker.update(&f),
        TrackOutcome::Tracked {
            full_search: true,
            candidates: 1,
            ..
        }
    ));
    // A second light appears in the window: the nearest to the prediction wins, ambiguity 2.
    let f = frame_at(&[light(303.0, 300.0), light(360.0, 330.0)], 1, &mut rng);
    match tracker.update(&f) {
        TrackOutcome::Tracked {
            position,
            candidates,
            full_search,
            ..
        } => {
            assert_eq!(candidates, 2);
            assert!(!full_search);
            assert!((position.u - 303.0).abs() < 0.2);
        }
        other => panic!("{other:?}"),
    }
    // The light disappears: coasting on the prediction (3 px per frame), then lost.
    for k in 0..3 {
        let f = frame_at(&[], 2 + k, &mut rng);
        match tracker.update(&f) {
            TrackOutcome::Coasting { predicted, missed } => {
                assert_eq!(missed, k as u32 + 1);
                assert!(
                    (predicted.u - (306.0 + 3.0 * k as f64)).abs() < 0.5,
                    "{predicted:?}"
                );
            }
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(
        tracker.update(&frame_at(&[], 5, &mut rng)),
        TrackOutcome::Lost
    );
    // It comes back far away: the whole-frame search finds it.
    let f = frame_at(&[light(700.0, 100.0)], 6, &mut rng);
    assert!(matches!(
        tracker.update(&f),
        TrackOutcome::Tracked {
            full_search: true,
            ..
        }
    ));
}

/// The drone's light crossing a static light at several offsets and brightnesses: the
/// separated centroid of every merged (or split) frame is off by about what its sigma says (the blob's own
/// sigma understated it about 9 times, and a ray that sure of itself pulled a pose by mm).
#[test]
fn a_merged_centroid_says_how_far_off_it_may_be() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let statics = [light(400.0, 300.0)];
    let learn_frames: Vec<Frame> = (0..5).map(|i| frame_at(&statics, i, &mut rng)).collect();
    let mut det = BlobDetector::new(DetectorParams::default());
    let learned = static_lights::learn(&learn_frames, &mut det, None, 2.0);
    // Normalised errors (error / sigma, 2-D) of the merged frames, and of those split.
    let mut z = Vec::new();
    let mut merged = 0u32;
    for off in [-3.0, -2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0, 3.0] {
        for peak in [100.0, 200.0, 400.0] {
            let mut tracker = Tracker::new(
                TrackerParams::default(),
                DetectorParams::default(),
                learned.clone(),
            );
            for k in 0..60u64 {
                let truth = (340.0 + 2.0 * k as f64, 300.0 + off);
                let mut spots = statics.to_vec();
                spots.push(Spot {
                    peak,
                    ..light(truth.0, truth.1)
                });
                let f = frame_at(&spots, 100 + k, &mut rng);
                if let TrackOutcome::Tracked {
                    position,
                    blob,
                    merged_with_static,
                    ..
                } = tracker.update(&f)
                {
                    // Merged (the static light's learned flux taken out) or split from it
                    // (`detect::split`, the two fitted together): either way near it.
                    if !(merged_with_static || blob.fitted && (truth.0 - 400.0).abs() < 8.0) {
                        continue;
                    }
                    merged += u32::from(merged_with_static);
                    let err =
                        ((position.u - truth.0).powi(2) + (position.v - truth.1).powi(2)).sqrt();
                    z.push(err / blob.sigma_px);
                }
            }
        }
    }
    let n = z.len();
    let rms = (z.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
    let max = z.iter().cloned().fold(0.0, f64::max);
    println!(
        "{n} frames merged or split ({merged} merged): error / sigma RMS {rms:.2}, max {max:.2}"
    );
    assert!(
        n >= 100 && merged >= 50,
        "only {n} merged or split frames, {merged} merged"
    );
    // Two axes: an honest sigma gives an RMS of about sqrt(2).
    assert!((0.7..=2.0).contains(&rms), "RMS {rms}");
    assert!(max < 4.0, "max {max}");
}

#[test]
fn every_blob_is_found_in_the_box_around_the_lights_and_a_new_one_within_the_full_search_period() {
    // Several vehicles' search (`Tracker::gather_all`): the whole frame, then the box around
    // its blobs; a light nearing the box's edge, or their number changing, searches the whole
    // frame again; a light that comes into view far away is found within SWEEP_BANDS frames.
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut tracker = Tracker::new(TrackerParams::default(), DetectorParams::default(), vec![]);
    let two = [light(300.0, 400.0), light(360.0, 420.0)];
    assert_eq!(tracker.gather_all(&frame_at(&two, 0, &mut rng)), 2);
    assert_eq!(
        tracker.window(),
        None,
        "the first search is the whole frame's"
    );
    assert_eq!(tracker.gather_all(&frame_at(&two, 1, &mut rng)), 2);
    let b = tracker.window().expect("then the box around the lights");
    assert!(b.w < W / 2 && b.h < W / 2, "{b:?}");
    assert!(b.contains(fisheye_mocap::geometry::Pixel::new(300.0, 400.0)));
    // A light moving towards the box's edge: every frame finds both, box or whole frame.
    for k in 2..40u64 {
        let moved = [light(300.0 - 4.0 * k as f64, 400.0), light(360.0, 420.0)];
        assert_eq!(
            tracker.gather_all(&frame_at(&moved, k, &mut rng)),
            2,
            "frame {k}"
        );
    }
    // A third light far from the box: found within the full-search period.
    let three = [
        light(150.0, 400.0),
        light(360.0, 420.0),
        light(700.0, 120.0),
    ];
    let found = (40..40 + u64::from(fisheye_mocap::detect::tracker::SWEEP_BANDS) + 1)
        .position(|k| tracker.gather_all(&frame_at(&three, k, &mut rng)) == 3);
    assert!(found.is_some(), "the new light was never found");
    eprintln!(
        "the new light found {} frames after it came",
        found.unwrap()
    );
}

#[test]
fn the_sweep_outside_the_box_finds_a_new_light_anywhere_and_no_steady_frame_searches_the_whole_frame(
) {
    // Several vehicles' search sweeps the frame outside the box around its lights in
    // SWEEP_BANDS bands of rows, one a frame, instead of searching the whole frame every
    // SWEEP_BANDS frames (that frame was the slowest). A light coming into view anywhere,
    // on a band's boundary, at the frame's edge, or too large for the bands' overlap, is found
    // within SWEEP_BANDS frames; a static light that a band cuts in two does not send the
    // tracker back to the whole frame.
    use fisheye_mocap::detect::tracker::{SWEEP_BANDS, SWEEP_OVERLAP};
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let band = W / SWEEP_BANDS;
    // Static lights on the ends of band 1 (rows band - overlap .. 2 band + overlap) and on
    // a boundary between bands.
    let statics = [
        light(600.0, f64::from(2 * band + SWEEP_OVERLAP) + 1.5),
        light(100.0, f64::from(band - SWEEP_OVERLAP) - 2.5),
        light(700.0, f64::from(5 * band)),
    ];
    let learn_frames: Vec<Frame> = (0..5).map(|i| frame_at(&statics, i, &mut rng)).collect();
    let mut det = BlobDetector::new(DetectorParams::default());
    let learned = static_lights::learn(&learn_frames, &mut det, None, 2.0);
    assert_eq!(learned.len(), 3, "{learned:?}");
    let two = [light(300.0, 400.0), light(360.0, 420.0)];
    let with = |extra: &[Spot]| {
        let mut v = statics.to_vec();
        v.extend_from_slice(&two);
        v.extend_from_slice(extra);
        v
    };
    let mut tracker = Tracker::new(
        TrackerParams::default(),
        DetectorParams::default(),
        learned.clone(),
    );
    for k in 0..4 * u64::from(SWEEP_BANDS) {
        assert_eq!(
            tracker.gather_all(&frame_at(&with(&[]), 10 + k, &mut rng)),
            2
        );
        if k > 0 {
            assert!(
                tracker.window().is_some(),
                "frame {k}: the whole frame was searched again"
            );
        }
    }
    let big = Spot {
        u: 650.0,
        v: f64::from(3 * band),
        sigma: 8.0,
        peak: 200.0,
    };
    let b = f64::from(band);
    let news = [
        light(50.0, b),
        light(50.0, b + f64::from(SWEEP_OVERLAP)),
        light(50.0, b - f64::from(SWEEP_OVERLAP)),
        light(790.0, 2.0 * b - 0.5),
        light(1.0, 1.0),
        light(798.0, 798.0),
        light(400.0, 7.5 * b),
        big,
    ];
    let mut worst = 0;
    for new in news {
        for start in 0..u64::from(SWEEP_BANDS) {
            let mut t = tracker.clone();
            // Start the new light at each phase of the sweep.
            for k in 0..start {
                t.gather_all(&frame_at(&with(&[]), 100 + k, &mut rng));
            }
            let found = (0..=u64::from(SWEEP_BANDS))
                .position(|k| t.gather_all(&frame_at(&with(&[new]), 200 + k, &mut rng)) == 3);
            let Some(f) = found else {
                panic!(
                    "a light at ({}, {}) coming {start} frames into the sweep was never found",
                    new.u, new.v
                );
            };
            assert!(
                f < SWEEP_BANDS as usize,
                "a light at ({}, {}) found after {f} frames",
                new.u,
                new.v
            );
            worst = worst.max(f);
        }
    }
    eprintln!("a new light found at most {worst} frames after it came");
}
