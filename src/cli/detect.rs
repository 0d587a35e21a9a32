//! `detect` (blobs of images, as text or JSON) and `learn-static` (a camera's fixed lights,
//! into a file or its config).

use std::path::PathBuf;

use anyhow::{bail, Context};
use fisheye_mocap::detect::{static_lights, Blob, BlobDetector, Frame, StaticLight};
use fisheye_mocap::source::load_frame;
use serde::Serialize;

use super::DetectOpts;

#[derive(Serialize)]
struct ImageReport<'a> {
    file: String,
    width: u32,
    height: u32,
    threshold: u8,
    blobs: &'a [Blob],
}

pub fn detect(frames: &[PathBuf], opts: &DetectOpts, json: bool) -> anyhow::Result<bool> {
    let mut detector = BlobDetector::new(opts.params());
    let mut frame = Frame::new();
    let mut all_ok = true;
    for path in frames {
        if let Err(e) = load_frame(path, &mut frame) {
            // Keep going with the other images; report and fail at the end.
            eprintln!("error: {e}");
            all_ok = false;
            continue;
        }
        let blobs = detector.detect(&frame, opts.roi).to_vec();
        let threshold = detector.last_threshold();
        if json {
            let r = ImageReport {
                file: path.display().to_string(),
                width: frame.width(),
                height: frame.height(),
                threshold,
                blobs: &blobs,
            };
            println!("{}", serde_json::to_string(&r)?);
        } else {
            println!(
                "{}: {}x{}, threshold {}, {} blobs",
                path.display(),
                frame.width(),
                frame.height(),
                threshold,
                blobs.len()
            );
            for b in &blobs {
                println!(
                    "  centroid {:.3} {:.3}  area {}  peak {}  saturated {}  bbox {} {} {} {}{}{}",
                    b.centroid.u,
                    b.centroid.v,
                    b.area,
                    b.peak,
                    b.saturated,
                    b.bbox[0],
                    b.bbox[1],
                    b.bbox[2],
                    b.bbox[3],
                    if b.fitted { "  (gaussian fit)" } else { "" },
                    if b.at_edge { "  (at edge)" } else { "" },
                );
            }
        }
    }
    Ok(all_ok)
}

#[derive(Serialize)]
struct StaticFile {
    static_lights: Vec<StaticLight>,
}

pub fn learn_static(
    frames: &[PathBuf],
    opts: &DetectOpts,
    tolerance: f64,
    out: Option<&std::path::Path>,
    into: Option<(&std::path::Path, &str)>,
) -> anyhow::Result<()> {
    if !(tolerance.is_finite() && tolerance > 0.0) {
        bail!("--tolerance must be a positive number of pixels, got {tolerance}");
    }
    let mut loaded = Vec::with_capacity(frames.len());
    for path in frames {
        let mut f = Frame::new();
        load_frame(path, &mut f)?;
        if let Some(first) = loaded.first() {
            let first: &Frame = first;
            if (first.width(), first.height()) != (f.width(), f.height()) {
                bail!(
                    "{}: size {}x{} differs from the first frame's {}x{}",
                    path.display(),
                    f.width(),
                    f.height(),
                    first.width(),
                    first.height()
                );
            }
        }
        loaded.push(f);
    }
    let mut detector = BlobDetector::new(opts.params());
    let lights = static_lights::learn(&loaded, &mut detector, opts.roi, tolerance);
    let text = format!(
        "# Static lights learned by `fisheye-mocap learn-static` from {} frames.\n{}",
        loaded.len(),
        toml::to_string(&StaticFile {
            static_lights: lights.clone()
        })?
    );
    if let Some((cfg, camera)) = into {
        fisheye_mocap::config::edit::write_static_lights(cfg, camera, &lights)?;
        eprintln!(
            "{} static lights written into {} for camera {camera}",
            lights.len(),
            cfg.display()
        );
        return Ok(());
    }
    let out =
        out.ok_or_else(|| anyhow::anyhow!("give --out FILE or --config FILE --camera NAME"))?;
    if out.as_os_str() == "-" {
        print!("{text}");
    } else {
        std::fs::write(out, text).with_context(|| format!("{}: cannot write", out.display()))?;
        eprintln!(
            "{} static lights written to {}",
            lights.len(),
            out.display()
        );
    }
    Ok(())
}
