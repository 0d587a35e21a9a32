//! The harness's commands that need more than a few lines, one file each (`run`, `external`),
//! and what several commands share: argument parsers and the lenses given to the pipeline.

pub mod external;
pub mod external_fleet;
pub mod run;

use fisheye_mocap_sitl::measure;
use fisheye_mocap_sitl::scenario::Scenario;

pub fn parse_simulator(s: &str) -> Result<fisheye_mocap_sitl::external::Simulator, String> {
    match s.to_ascii_lowercase().as_str() {
        "px4" => Ok(fisheye_mocap_sitl::external::Simulator::Px4),
        "ardupilot" => Ok(fisheye_mocap_sitl::external::Simulator::ArduPilot),
        _ => Err(format!("`{s}`: expected px4 or ardupilot")),
    }
}

pub fn parse_origin(s: &str) -> Result<(f64, f64, f64), String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected lat,lon,alt, got `{s}`"))?;
    match v.as_slice() {
        [lat, lon, alt] if lat.abs() <= 90.0 && lon.abs() <= 180.0 && alt.is_finite() => {
            Ok((*lat, *lon, *alt))
        }
        _ => Err(format!(
            "expected lat,lon,alt in degrees and metres, got `{s}`"
        )),
    }
}

/// The lenses the pipeline gets: calibrated from rendered chessboards, or the true ones.
pub fn lenses_for(
    sc: &Scenario,
    true_intrinsics: bool,
) -> anyhow::Result<(
    Vec<fisheye_mocap::camera::Lens>,
    String,
    Vec<fisheye_mocap_sitl::intrinsics::IntrinsicsCheck>,
)> {
    if true_intrinsics {
        return Ok((
            measure::true_lenses(sc),
            "Intrinsics: the pipeline was given the TRUE lens parameters (--true-intrinsics)."
                .into(),
            Vec::new(),
        ));
    }
    let (lenses, checks) = fisheye_mocap_sitl::intrinsics::calibrate_all(sc)?;
    let worst = |f: fn(&fisheye_mocap_sitl::intrinsics::IntrinsicsCheck) -> f64| {
        checks.iter().map(f).fold(0.0, f64::max)
    };
    let note = format!(
        "Intrinsics: calibrated from {} rendered chessboards per camera at {} px (RMS up to {:.3} px, focal error up to {:.4}%, principal point up to {:.2} px, rays within {:.4} deg of the truth); no true lens parameter reaches the pipeline.",
        sc.calibration.chessboards,
        sc.cameras[0].lens_resolution,
        worst(|c| c.rms_px),
        worst(|c| c.focal_error_rel) * 100.0,
        worst(|c| c.principal_point_error_px),
        worst(|c| c.max_ray_error_deg)
    );
    Ok((lenses, note, checks))
}
