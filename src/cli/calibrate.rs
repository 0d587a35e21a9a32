//! `calibrate intrinsics | extrinsics | refine | noise | import`.

use std::path::PathBuf;

use anyhow::Context;
use fisheye_mocap::source::load_frame;

pub fn calibrate_refine(
    config: &std::path::Path,
    data: &std::path::Path,
    pattern: &std::path::Path,
    sigma_px: f64,
    out: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    use fisheye_mocap::calib::refine;
    use fisheye_mocap::refine_flight as flight;
    anyhow::ensure!(
        sigma_px.is_finite() && sigma_px > 0.0,
        "--sigma-px must be a positive number of pixels"
    );
    let cfg = fisheye_mocap::config::Config::load(config)?;
    let pat = fisheye_mocap::calib::LightPattern::read(pattern)?;
    let obs = flight::observe(&cfg, data, &pat)?;
    let r = refine::refine(
        &obs.cameras,
        &obs.anchors,
        &obs.sightings,
        &refine::RefineParams {
            sigma_px,
            ..Default::default()
        },
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", data.display()))?;
    println!(
        "{} frames ({} unreadable), {} instants seen by two cameras or more, {} rays, {} pattern lights; {} iterations",
        obs.frames, obs.unreadable, r.points, r.rays, obs.anchors.len(), r.iterations
    );
    println!(
        "flight ray residual RMS: {:.4} mrad before, {:.4} mrad after ({} beyond the Huber threshold)",
        r.flight_rms_before_rad * 1e3,
        r.flight_rms_after_rad * 1e3,
        r.outliers
    );
    println!(
        "pattern residual RMS: {:.4} mrad before, {:.4} mrad after",
        r.anchor_rms_before_rad * 1e3,
        r.anchor_rms_after_rad * 1e3
    );
    for (name, c) in obs.names.iter().zip(&r.cameras) {
        println!(
            "  {name}: moved {:.2} mm, turned {:.4} deg; 1 sigma {:.2} / {:.2} / {:.2} mm, {:.4} deg",
            c.moved_m * 1e3,
            c.turned_deg,
            c.sigma_position_m[0] * 1e3,
            c.sigma_position_m[1] * 1e3,
            c.sigma_position_m[2] * 1e3,
            c.sigma_rotation_deg
        );
    }
    if let Some(out) = out {
        fisheye_mocap::config::edit::write_poses(config, out, &obs.names, &r.poses)?;
        println!("refined config written to {}", out.display());
    }
    Ok(())
}

pub fn calibrate_noise(images: &[PathBuf]) -> anyhow::Result<()> {
    let mut frames = Vec::with_capacity(images.len());
    for path in images {
        let mut f = fisheye_mocap::detect::Frame::new();
        load_frame(path, &mut f)?;
        frames.push(f);
    }
    let pt = fisheye_mocap::calib::noise::photon_transfer(&frames).map_err(|e| {
        anyhow::anyhow!("{} frames from {}: {e}", images.len(), images[0].display())
    })?;
    println!(
        "gain {:.3} +- {:.3} e-/DN from {} frames: {} grey levels ({:.1} to {:.1} DN), {} pixels; variance at 0 DN {:.3} DN^2; reduced chi-square {:.2}",
        pt.gain_e_per_dn,
        pt.gain_sigma,
        frames.len(),
        pt.levels,
        pt.mean_range_dn.0,
        pt.mean_range_dn.1,
        pt.pixels,
        pt.intercept_dn2,
        pt.chi2_per_dof
    );
    if pt.chi2_per_dof > 3.0 {
        eprintln!(
            "warning: the points scatter {:.1} times more than noise alone explains: did the scene or the light change between frames?",
            pt.chi2_per_dof.sqrt()
        );
    }
    println!(
        "config: gain_e_per_dn = {:.3}   # under [detector], or in this camera's section",
        pt.gain_e_per_dn
    );
    Ok(())
}

pub fn calibrate_import(
    file: &std::path::Path,
    format: Option<fisheye_mocap::calib::import::Format>,
    camera: Option<&str>,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    use fisheye_mocap::camera::LensModel;
    let f = fisheye_mocap::calib::import::import(file, format, camera)?;
    f.write(out)?;
    let fov = fisheye_mocap::config::field_of_view(&f.lens, f.width, f.height);
    println!(
        "{}: {} at {} x {} px, focal {:.3} px, field of view {fov}{}",
        file.display(),
        f.lens.name(),
        f.width,
        f.height,
        f.lens.intrinsics().fx,
        f.rms_px
            .map(|r| format!(", RMS {r:.3} px"))
            .unwrap_or_default()
    );
    println!(
        "written to {} (use it as lens_file = \"...\")",
        out.display()
    );
    Ok(())
}

pub fn calibrate_intrinsics(
    images: &[PathBuf],
    board: (u32, u32),
    square: f64,
    model: fisheye_mocap::calib::intrinsics::ModelKind,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    use fisheye_mocap::calib::file::CalibrationFile;
    use fisheye_mocap::calib::intrinsics::{self, BoardSpec};
    anyhow::ensure!(
        square.is_finite() && square > 0.0,
        "--square must be a positive length in metres, got {square}"
    );
    let spec = BoardSpec {
        cols: board.0,
        rows: board.1,
        square_m: square,
    };
    let bar = indicatif::ProgressBar::new(images.len() as u64);
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} images {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut views = Vec::new();
    let mut size: Option<(u32, u32)> = None;
    for path in images {
        let name = path.display().to_string();
        bar.set_message(name.clone());
        let img = match image::open(path) {
            Ok(i) => i.to_luma8(),
            Err(e) => {
                bar.suspend(|| eprintln!("warning: {name}: cannot read image: {e}"));
                bar.inc(1);
                continue;
            }
        };
        if let Some(s) = size {
            anyhow::ensure!(
                s == img.dimensions(),
                "{name}: size {}x{} differs from the first image's {}x{}",
                img.width(),
                img.height(),
                s.0,
                s.1
            );
        }
        size = Some(img.dimensions());
        match intrinsics::detect_view(&name, &img, &spec) {
            Ok(v) => views.push(v),
            Err(e) => bar.suspend(|| eprintln!("warning: {e}")),
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let (w, h) = size.ok_or_else(|| anyhow::anyhow!("no image could be read"))?;
    let cal = intrinsics::calibrate(&views, w, h, model)?;
    CalibrationFile::from_calibration(&cal, spec).write(out)?;
    let figs = [
        (
            "coverage",
            fisheye_mocap::report::figures::coverage(
                w,
                h,
                &cal.residuals
                    .iter()
                    .map(|(p, r)| (p.u, p.v, r[0].hypot(r[1])))
                    .collect::<Vec<_>>(),
            ),
        ),
        (
            "residuals",
            fisheye_mocap::report::figures::residual_scatter(
                &cal.residuals
                    .iter()
                    .map(|(_, r)| (r[0], r[1]))
                    .collect::<Vec<_>>(),
            ),
        ),
    ];
    for (name, svg) in figs {
        let p = out.with_extension(format!("{name}.svg"));
        let svg = svg.map_err(anyhow::Error::msg)?;
        std::fs::write(&p, svg).with_context(|| format!("{}: cannot write", p.display()))?;
    }
    println!(
        "{} of {} images used, RMS reprojection error {:.3} px",
        cal.images.iter().filter(|i| i.used).count(),
        images.len(),
        cal.rms_px
    );
    for p in &cal.parameters {
        println!("  {:>5} = {:>12.6} +- {:.6}", p.name, p.value, p.std);
    }
    for i in cal.images.iter().filter(|i| !i.used) {
        println!("  dropped as an outlier: {} ({:.3} px)", i.image, i.rms_px);
    }
    println!(
        "written to {} (and its .coverage.svg, .residuals.svg)",
        out.display()
    );
    Ok(())
}

pub fn calibrate_extrinsics(
    images: &[PathBuf],
    intrinsics: &std::path::Path,
    pattern: &std::path::Path,
    position: Option<[f64; 3]>,
    sigma_px: f64,
    out: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    use fisheye_mocap::calib::{extrinsics, file::CalibrationFile, LightPattern};
    use fisheye_mocap::camera::LensModel;
    use fisheye_mocap::geometry::RoomPoint;
    anyhow::ensure!(
        sigma_px.is_finite() && sigma_px > 0.0,
        "--sigma-px must be positive"
    );
    let cal = CalibrationFile::read(intrinsics)?;
    let pat = LightPattern::read(pattern)?;
    let mut det = extrinsics::pattern_detector();
    let mut frame = fisheye_mocap::detect::Frame::new();
    let mut obs = Vec::new();
    let mut lens = None;
    for path in images {
        load_frame(path, &mut frame)?;
        let l = lens.get_or_insert_with(|| {
            let (sx, sy) = (
                f64::from(frame.width()) / f64::from(cal.width),
                f64::from(frame.height()) / f64::from(cal.height),
            );
            cal.lens.scaled(sx, sy)
        });
        obs.push(extrinsics::observe(
            &path.display().to_string(),
            &frame,
            l,
            &pat,
            &mut det,
        )?);
    }
    let lens = lens.ok_or_else(|| anyhow::anyhow!("no image"))?;
    let sigma = sigma_px / lens.intrinsics().fx;
    let known = position.map(|p| RoomPoint::new(p[0], p[1], p[2]));
    let (r, ours) = extrinsics::solve(&obs, &pat, known, sigma)?;
    let show = |name: &str, p: &fisheye_mocap::geometry::CameraPose| {
        let a = p.optical_axis();
        let a = a.as_vector();
        println!(
            "{name:<34} centre ({:.4}, {:.4}, {:.4}) m, looking ({:.4}, {:.4}, {:.4})",
            p.centre.0.x, p.centre.0.y, p.centre.0.z, a.x, a.y, a.z
        );
    };
    println!("{} images", r.images);
    show("seed: P3P on triplets, averaged", &r.seed_p3p_average);
    if let Some(k) = &r.known_position {
        show(
            "seed: position known, pseudo-inverse",
            &k.seed_pseudo_inverse,
        );
        println!(
            "{:<34} (that matrix is {:.1e} from a rotation)",
            "", k.seed_orthogonality_error
        );
        show("position known, Kabsch", &k.kabsch);
    }
    show("ours: P3P + Levenberg-Marquardt", &r.ours);
    let s = r.ours_position_sigma_m;
    println!(
        "ours, 1 sigma: position ({:.2}, {:.2}, {:.2}) mm, rotation {:.4} deg; residual per light {:?} deg",
        s[0] * 1e3,
        s[1] * 1e3,
        s[2] * 1e3,
        r.ours_rotation_sigma_deg,
        r.residual_per_light_deg.map(|v| (v * 1e4).round() / 1e4)
    );
    if s.iter().any(|v| *v > 3e-3) || r.ours_rotation_sigma_deg > 0.01 {
        eprintln!("warning: the predicted pose uncertainty exceeds 3 mm or 0.01 deg: the pattern is small in the image; use more images, a larger pattern, or a higher resolution");
    }
    let _ = ours;
    if let Some(out) = out {
        // The same form as every pose this tool writes into a config.
        let text = format!(
            "# Camera pose from {} pattern images (fisheye-mocap calibrate extrinsics).\npose = {}\n",
            r.images,
            fisheye_mocap::config::edit::pose_table(&r.ours)
        );
        std::fs::write(out, text).with_context(|| format!("{}: cannot write", out.display()))?;
        println!("pose written to {}", out.display());
    }
    Ok(())
}
