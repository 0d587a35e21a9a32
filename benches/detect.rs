//! Detection speed against the physical floor (a frame copy) and OpenCV.
//!
//! `cargo bench --bench detect` renders three synthetic frames (800x800 and 1280x800 with six
//! lights and sensor noise, and a dark-room 800x800 frame with one light), times in this one
//! run: a plain copy of the frame, our full-frame detection, our tracking-window detection
//! (1/3 of the image side), and, on the same frames written as PGM, the seed's OpenCV pipeline
//! and OpenCV's labelling through `scripts/bench_opencv.py` (skipped with a note if Python or
//! OpenCV is missing). It prints a Markdown table of medians and ratios for BENCHMARKS.md.

#[path = "../tests/common/spots.rs"]
mod spots;

#[path = "common/timing.rs"]
mod timing;
use timing::median_secs;

use std::hint::black_box;
use std::path::PathBuf;
use std::process::Command;

use fisheye_mocap::detect::{BlobDetector, DetectorParams, Frame, Roi, Threshold};
use fisheye_mocap::geometry::Pixel;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use spots::{render, Spot};

/// Threshold used by every method (fixed, so all do the same work).
const THRESHOLD: u8 = 40;

struct Case {
    name: &'static str,
    frame: Frame,
    drone: Pixel,
}

fn cases() -> Vec<Case> {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut out = Vec::new();
    for (name, w, h) in [
        ("800x800, 6 lights", 800u32, 800u32),
        ("1280x800, 6 lights", 1280, 800),
    ] {
        let spots: Vec<Spot> = (0..6)
            .map(|_| Spot {
                u: rng.random_range(20.0..f64::from(w) - 20.0),
                v: rng.random_range(20.0..f64::from(h) - 20.0),
                sigma: rng.random_range(1.0..1.6),
                peak: rng.random_range(120.0..400.0),
            })
            .collect();
        let mut f = Frame::new();
        render(&mut f, w, h, &spots, 10.0, 2.0, &mut rng);
        out.push(Case {
            name,
            frame: f,
            drone: Pixel::new(spots[0].u, spots[0].v),
        });
    }
    let drone = Spot {
        u: 412.3,
        v: 377.8,
        sigma: 1.3,
        peak: 220.0,
    };
    let mut f = Frame::new();
    render(&mut f, 800, 800, &[drone], 2.0, 1.0, &mut rng);
    out.push(Case {
        name: "800x800 dark room, 1 light",
        frame: f,
        drone: Pixel::new(drone.u, drone.v),
    });
    out
}

fn write_pgm(path: &PathBuf, f: &Frame) {
    let mut bytes = format!("P5\n{} {}\n255\n", f.width(), f.height()).into_bytes();
    for y in 0..f.height() {
        bytes.extend_from_slice(f.row(y));
    }
    std::fs::write(path, bytes).unwrap();
}

fn main() {
    let cases = cases();
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/bench-frames");
    std::fs::create_dir_all(&dir).unwrap();
    let mut rows = Vec::new();
    let mut paths = Vec::new();
    let mut shrinks = Vec::new();
    for (i, c) in cases.iter().enumerate() {
        let f = &c.frame;
        let path = dir.join(format!("frame{i}.pgm"));
        write_pgm(&path, f);
        paths.push(path);
        let mut dst = vec![0u8; f.data().len()];
        let copy = median_secs(0.01, 25, || {
            dst.copy_from_slice(black_box(f.data()));
            black_box(&dst);
        });
        let mut det = BlobDetector::new(DetectorParams {
            threshold: Threshold::Fixed(THRESHOLD),
            ..DetectorParams::default()
        });
        let n_blobs = det.detect(f, None).len();
        let full = median_secs(0.01, 25, || {
            black_box(det.detect(black_box(f), None).len());
        });
        let mut auto = BlobDetector::new(DetectorParams::default());
        let full_auto = median_secs(0.01, 25, || {
            black_box(auto.detect(black_box(f), None).len());
        });
        let mut fit = BlobDetector::new(DetectorParams {
            threshold: Threshold::Fixed(THRESHOLD),
            gaussian_fit: true,
            ..DetectorParams::default()
        });
        let full_fit = median_secs(0.01, 25, || {
            black_box(fit.detect(black_box(f), None).len());
        });
        let side = (f64::from(f.width().min(f.height())) / 3.0).round() as u32;
        let roi = Roi::centred(c.drone, side, f.width(), f.height()).unwrap();
        let window = median_secs(0.01, 25, || {
            black_box(det.detect(black_box(f), Some(roi)).len());
        });
        let mut thumb = fisheye_mocap::ui::thumbnail::Thumbnail::default();
        let shrink = median_secs(0.01, 25, || {
            thumb.shrink_from(black_box(f));
            black_box(&thumb);
        });
        shrinks.push((c.name, shrink, full));
        rows.push((c.name, n_blobs, copy, full, full_auto, full_fit, window));
    }
    let opencv = Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/scripts/bench_opencv.py"
        ))
        .arg(THRESHOLD.to_string())
        .args(&paths)
        .output();
    let cv: Option<serde_json::Value> = match opencv {
        Ok(o) if o.status.success() => serde_json::from_slice(&o.stdout).ok(),
        Ok(o) => {
            eprintln!(
                "OpenCV reference skipped: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            );
            None
        }
        Err(e) => {
            eprintln!("OpenCV reference skipped: cannot run python3: {e}");
            None
        }
    };
    let ms = |s: f64| s * 1e3;
    println!("\n| frame | blobs | copy ms | ours full ms (x copy) | ours auto-threshold ms | ours + Gaussian fit ms | window 1/3 ms | OpenCV seed pipeline ms (x ours) | OpenCV labelling ms (x ours) |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for (i, (name, n, copy, full, auto, fit, window)) in rows.iter().enumerate() {
        let (seed, ccl) = cv
            .as_ref()
            .and_then(|v| v["frames"].get(paths[i].to_str().unwrap()))
            .map(|f| {
                (
                    f["seed_ms"].as_f64().unwrap_or(f64::NAN),
                    f["ccl_ms"].as_f64().unwrap_or(f64::NAN),
                )
            })
            .unwrap_or((f64::NAN, f64::NAN));
        println!(
            "| {name} | {n} | {:.4} | {:.4} ({:.2}x) | {:.4} | {:.4} | {:.4} | {:.4} ({:.1}x) | {:.3} ({:.0}x) |",
            ms(*copy),
            ms(*full),
            full / copy,
            ms(*auto),
            ms(*fit),
            ms(*window),
            seed,
            seed / ms(*full),
            ccl,
            ccl / ms(*full),
        );
    }
    if let Some(v) = &cv {
        println!("\nOpenCV {} with {} thread(s).", v["opencv"], v["threads"]);
    }
    // The live view's thumbnail (ui/thumbnail.rs), made at most 5 times a second per camera.
    println!("\n| frame | live-view thumbnail ms (x ours full) |\n|---|---|");
    for (name, shrink, full) in shrinks {
        println!("| {name} | {:.4} ({:.2}x) |", ms(shrink), shrink / full);
    }
    merged_leds(&mut rng_for_merged());
}

fn rng_for_merged() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(27)
}

/// A 250 mm constellation's four LEDs crowding in one camera (a dark 800x800 frame, sigma
/// 1 px, two pairs 3.5 and 4.5 px apart and two lone LEDs): the tracking window's detection
/// with the split of merged blobs (`detect::split`, the default) and without.
fn merged_leds(rng: &mut ChaCha8Rng) {
    let spot = |u: f64, v: f64| Spot {
        u,
        v,
        sigma: 1.0,
        peak: 90.0,
    };
    let leds = [
        spot(400.2, 400.7),
        spot(403.7, 400.9),
        spot(410.1, 405.3),
        spot(412.9, 408.0),
    ];
    let mut f = Frame::new();
    render(&mut f, 800, 800, &leds, 5.0, 1.5, rng);
    let roi = Roi::centred(Pixel::new(405.0, 404.0), 267, 800, 800).unwrap();
    println!("\n| 4 LEDs, two pairs merged (window 1/3) | blobs | median ms |\n|---|---|---|");
    for split in [true, false] {
        let mut det = BlobDetector::new(DetectorParams {
            split_merged: split,
            ..DetectorParams::default()
        });
        let n = det.detect(&f, Some(roi)).len();
        let t = median_secs(0.01, 25, || {
            black_box(det.detect(black_box(&f), Some(roi)).len());
        });
        let name = if split {
            "split (default)"
        } else {
            "not split"
        };
        println!("| {name} | {n} | {:.4} |", t * 1e3);
    }
}
