//! Importers for calibrations made with other tools, into our calibration file.
//!
//! * OpenCV (`cv::FileStorage` YAML, as `cv2.fisheye.calibrate` / `cv2.calibrateCamera` users
//!   save them): `camera_matrix` (or `K`, `cameraMatrix`) as an `!!opencv-matrix` or a plain
//!   list, `distortion_coefficients` (or `D`, `distCoeffs`, `dist_coeffs`), and the image size
//!   (`image_width` + `image_height`, or `image_size: [w, h]`). Four coefficients are OpenCV's
//!   fisheye model, which is our Kannala-Brandt exactly; five are the pinhole radial-tangential
//!   model (k1, k2, p1, p2, k3). A `distortion_model` key (`fisheye`/`equidistant` or
//!   `plumb_bob`/`radtan`), when present, decides instead.
//! * Kalibr camchain YAML: one `camN` entry, `camera_model` `pinhole` with `distortion_model`
//!   `equidistant` (Kannala-Brandt), `radtan` (k1, k2, r1, r2) or `none`, or `camera_model: ds`
//!   (Double Sphere, Usenko et al. 2018; `intrinsics: [xi, alpha, fu, fv, pu, pv]`), and its
//!   `resolution: [w, h]`. Kalibr's `omni`, `eucm` and `fov` models are refused by name.
//!
//! Both tools put pixel (0, 0) at the centre of the top-left pixel, as we do
//! (docs/conventions.md), so the principal point is taken as it is. A skewed camera matrix is
//! refused: none of our models has skew.

use std::path::Path;

use yaml_rust2::{Yaml, YamlLoader};

use super::file::{CalibrationFile, FileError};
use crate::camera::{DoubleSphere, Intrinsics, KannalaBrandt, Lens, RadTan};

/// Which tool wrote a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    OpenCv,
    Kalibr,
}

fn parse_err(path: &Path, message: impl Into<String>) -> FileError {
    FileError::Parse {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// Reads a calibration written by OpenCV or Kalibr. `format` `None` detects it; `camera`
/// picks a Kalibr camera (`cam0`, ...), needed when the chain has several.
pub fn import(
    path: &Path,
    format: Option<Format>,
    camera: Option<&str>,
) -> Result<CalibrationFile, FileError> {
    let text = std::fs::read_to_string(path).map_err(|source| FileError::Read {
        path: path.display().to_string(),
        source,
    })?;
    import_str(&text, path, format, camera)
}

/// [`import`] of a file's text; `path` only names it in errors.
pub fn import_str(
    text: &str,
    path: &Path,
    format: Option<Format>,
    camera: Option<&str>,
) -> Result<CalibrationFile, FileError> {
    // OpenCV writes `%YAML:1.0`, which is not a valid YAML directive: drop it.
    let body: String = text
        .lines()
        .filter(|l| !l.trim_start().starts_with("%YAML"))
        .collect::<Vec<_>>()
        .join("\n");
    let docs =
        YamlLoader::load_from_str(&body).map_err(|e| parse_err(path, format!("not YAML: {e}")))?;
    let doc = docs
        .into_iter()
        .next()
        .ok_or_else(|| parse_err(path, "empty file"))?;
    let format = match format {
        Some(f) => f,
        None => detect(&doc).ok_or_else(|| {
            parse_err(
                path,
                "neither an OpenCV calibration (camera_matrix / K) nor a Kalibr camchain (camN with camera_model)",
            )
        })?,
    };
    match format {
        Format::OpenCv => opencv(&doc, path),
        Format::Kalibr => kalibr(&doc, path, camera),
    }
}

fn detect(doc: &Yaml) -> Option<Format> {
    let map = doc.as_hash()?;
    if map
        .values()
        .any(|v| !v["camera_model"].is_badvalue() && !v["camera_model"].is_null())
    {
        return Some(Format::Kalibr);
    }
    ["camera_matrix", "K", "cameraMatrix"]
        .iter()
        .any(|k| !doc[*k].is_badvalue())
        .then_some(Format::OpenCv)
}

fn number(v: &Yaml) -> Option<f64> {
    match v {
        Yaml::Real(_) => v.as_f64(),
        Yaml::Integer(i) => Some(*i as f64),
        _ => None,
    }
    .filter(|x| x.is_finite())
}

/// A list of finite numbers at `field`.
fn numbers(v: &Yaml, path: &Path, field: &str) -> Result<Vec<f64>, FileError> {
    let list = v
        .as_vec()
        .ok_or_else(|| parse_err(path, format!("`{field}`: expected a list of numbers")))?;
    list.iter()
        .enumerate()
        .map(|(i, x)| {
            number(x)
                .ok_or_else(|| parse_err(path, format!("`{field}`[{i}]: expected a finite number")))
        })
        .collect()
}

/// An OpenCV matrix node (`!!opencv-matrix` with rows, cols, data; or a plain list).
fn matrix(v: &Yaml, path: &Path, field: &str) -> Result<Vec<f64>, FileError> {
    if v.as_vec().is_some() {
        // A plain list, or a list of rows.
        let flat: Vec<Yaml> = v
            .as_vec()
            .into_iter()
            .flatten()
            .flat_map(|r| match r.as_vec() {
                Some(row) => row.clone(),
                None => vec![r.clone()],
            })
            .collect();
        return numbers(&Yaml::Array(flat), path, field);
    }
    let data = numbers(&v["data"], path, &format!("{field}.data"))?;
    let dim = |k: &str| v[k].as_i64().filter(|n| *n > 0).map(|n| n as usize);
    if let (Some(r), Some(c)) = (dim("rows"), dim("cols")) {
        if r * c != data.len() {
            return Err(parse_err(
                path,
                format!(
                    "`{field}`: rows x cols = {r} x {c} but data has {} values",
                    data.len()
                ),
            ));
        }
    }
    Ok(data)
}

fn first_key<'a>(doc: &'a Yaml, keys: &[&'a str]) -> Option<(&'a str, &'a Yaml)> {
    keys.iter()
        .find(|k| !doc[**k].is_badvalue())
        .map(|k| (*k, &doc[*k]))
}

fn positive_u32(v: &Yaml, path: &Path, field: &str) -> Result<u32, FileError> {
    v.as_i64()
        .and_then(|n| u32::try_from(n).ok())
        .filter(|n| *n > 0)
        .ok_or_else(|| parse_err(path, format!("`{field}`: expected a positive whole number")))
}

fn lens_err(path: &Path, e: impl std::fmt::Display) -> FileError {
    parse_err(path, e.to_string())
}

fn opencv(doc: &Yaml, path: &Path) -> Result<CalibrationFile, FileError> {
    let (kname, k) = first_key(doc, &["camera_matrix", "K", "cameraMatrix"])
        .ok_or_else(|| parse_err(path, "no camera matrix (camera_matrix, K or cameraMatrix)"))?;
    let k = matrix(k, path, kname)?;
    if k.len() != 9 {
        return Err(parse_err(
            path,
            format!("`{kname}`: expected 9 values (3 x 3), found {}", k.len()),
        ));
    }
    if k[1].abs() > 1e-9 * k[0].abs() || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(parse_err(
            path,
            format!("`{kname}`: expected [fx, 0, cx; 0, fy, cy; 0, 0, 1] (no skew)"),
        ));
    }
    let intr = Intrinsics {
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
    };
    let (dname, d) = first_key(
        doc,
        &["distortion_coefficients", "D", "distCoeffs", "dist_coeffs"],
    )
    .ok_or_else(|| {
        parse_err(
            path,
            "no distortion coefficients (distortion_coefficients, D, distCoeffs or dist_coeffs)",
        )
    })?;
    let d = matrix(d, path, dname)?;
    let model = doc["distortion_model"]
        .as_str()
        .map(str::to_ascii_lowercase);
    let fisheye = match model.as_deref() {
        Some("fisheye" | "equidistant" | "kannala_brandt") => true,
        Some("plumb_bob" | "radtan" | "radial_tangential") => false,
        Some(other) => {
            return Err(parse_err(
                path,
                format!("`distortion_model`: `{other}` is not one we read (fisheye, equidistant, plumb_bob, radtan)"),
            ))
        }
        None => d.len() == 4,
    };
    let lens = if fisheye {
        let k: [f64; 4] = d.as_slice().try_into().map_err(|_| {
            parse_err(
                path,
                format!(
                    "`{dname}`: the fisheye model has 4 coefficients, found {}",
                    d.len()
                ),
            )
        })?;
        Lens::KannalaBrandt(KannalaBrandt::new(intr, k).map_err(|e| lens_err(path, e))?)
    } else {
        if !(d.len() == 4 || d.len() == 5) {
            return Err(parse_err(
                path,
                format!(
                    "`{dname}`: {} coefficients; we read OpenCV's fisheye model (4) and the pinhole k1, k2, p1, p2[, k3] model (5); the rational and thin-prism models (8, 12, 14) are not supported",
                    d.len()
                ),
            ));
        }
        let k3 = d.get(4).copied().unwrap_or(0.0);
        Lens::RadTan(
            RadTan::new(intr, [d[0], d[1], d[2], d[3], k3]).map_err(|e| lens_err(path, e))?,
        )
    };
    let (width, height) = if !doc["image_size"].is_badvalue() {
        let s = numbers(&doc["image_size"], path, "image_size")?;
        match s.as_slice() {
            [w, h] if *w >= 1.0 && *h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0 => {
                (*w as u32, *h as u32)
            }
            _ => {
                return Err(parse_err(
                    path,
                    "`image_size`: expected [width, height] in pixels",
                ))
            }
        }
    } else if !doc["image_width"].is_badvalue() {
        (
            positive_u32(&doc["image_width"], path, "image_width")?,
            positive_u32(&doc["image_height"], path, "image_height")?,
        )
    } else {
        return Err(parse_err(
            path,
            "no image size (image_width and image_height, or image_size): the parameters mean nothing without it",
        ));
    };
    let rms_px = ["avg_reprojection_error", "rms", "reprojection_error"]
        .iter()
        .find_map(|k| number(&doc[*k]));
    Ok(CalibrationFile {
        width,
        height,
        lens,
        rms_px,
        board: None,
        parameters: Vec::new(),
        images: Vec::new(),
        source: format!("imported from OpenCV YAML {}", path.display()),
    })
}

fn kalibr(doc: &Yaml, path: &Path, camera: Option<&str>) -> Result<CalibrationFile, FileError> {
    let map = doc
        .as_hash()
        .ok_or_else(|| parse_err(path, "expected camN entries at the top level"))?;
    let names: Vec<String> = map
        .keys()
        .filter_map(|k| k.as_str().map(String::from))
        .filter(|k| !doc[k.as_str()]["camera_model"].is_badvalue())
        .collect();
    let name = match camera {
        Some(c) => {
            if !names.iter().any(|n| n == c) {
                return Err(parse_err(
                    path,
                    format!("no camera `{c}` (the chain has {})", names.join(", ")),
                ));
            }
            c.to_string()
        }
        None if names.len() == 1 => names[0].clone(),
        None => {
            return Err(parse_err(
                path,
                format!(
                    "the chain has {} cameras ({}): say which with --camera",
                    names.len(),
                    names.join(", ")
                ),
            ))
        }
    };
    let cam = &doc[name.as_str()];
    let field = |f: &str| format!("{name}.{f}");
    let model = cam["camera_model"].as_str().ok_or_else(|| {
        parse_err(
            path,
            format!("`{}`: expected a string", field("camera_model")),
        )
    })?;
    let distortion = cam["distortion_model"].as_str().unwrap_or("none");
    let intr = numbers(&cam["intrinsics"], path, &field("intrinsics"))?;
    let coeffs = if cam["distortion_coeffs"].is_badvalue() {
        Vec::new()
    } else {
        numbers(&cam["distortion_coeffs"], path, &field("distortion_coeffs"))?
    };
    let want = |n: usize, what: &str, got: usize| -> Result<(), FileError> {
        if got == n {
            Ok(())
        } else {
            Err(parse_err(
                path,
                format!("`{}`: {model} needs {n} values, found {got}", field(what)),
            ))
        }
    };
    let lens = match model {
        "pinhole" => {
            want(4, "intrinsics", intr.len())?;
            let i = Intrinsics {
                fx: intr[0],
                fy: intr[1],
                cx: intr[2],
                cy: intr[3],
            };
            match distortion {
                "equidistant" => {
                    want(4, "distortion_coeffs", coeffs.len())?;
                    let k = [coeffs[0], coeffs[1], coeffs[2], coeffs[3]];
                    Lens::KannalaBrandt(KannalaBrandt::new(i, k).map_err(|e| lens_err(path, e))?)
                }
                "radtan" => {
                    want(4, "distortion_coeffs", coeffs.len())?;
                    Lens::RadTan(
                        RadTan::new(i, [coeffs[0], coeffs[1], coeffs[2], coeffs[3], 0.0])
                            .map_err(|e| lens_err(path, e))?,
                    )
                }
                "none" => Lens::RadTan(RadTan::new(i, [0.0; 5]).map_err(|e| lens_err(path, e))?),
                other => {
                    return Err(parse_err(
                        path,
                        format!(
                            "`{}`: `{other}` is not supported (equidistant, radtan, none)",
                            field("distortion_model")
                        ),
                    ))
                }
            }
        }
        "ds" => {
            want(6, "intrinsics", intr.len())?;
            if distortion != "none" || !coeffs.is_empty() {
                return Err(parse_err(
                    path,
                    format!(
                        "`{}`: the ds model takes no distortion",
                        field("distortion_model")
                    ),
                ));
            }
            let i = Intrinsics {
                fx: intr[2],
                fy: intr[3],
                cx: intr[4],
                cy: intr[5],
            };
            Lens::DoubleSphere(
                DoubleSphere::new(i, intr[0], intr[1]).map_err(|e| lens_err(path, e))?,
            )
        }
        other => {
            return Err(parse_err(
                path,
                format!(
                "`{}`: `{other}` is not supported (pinhole with equidistant/radtan/none, or ds)",
                field("camera_model")
            ),
            ))
        }
    };
    let res = numbers(&cam["resolution"], path, &field("resolution"))?;
    let (width, height) = match res.as_slice() {
        [w, h] if *w >= 1.0 && *h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0 => {
            (*w as u32, *h as u32)
        }
        _ => {
            return Err(parse_err(
                path,
                format!(
                    "`{}`: expected [width, height] in pixels",
                    field("resolution")
                ),
            ))
        }
    };
    Ok(CalibrationFile {
        width,
        height,
        lens,
        rms_px: None,
        board: None,
        parameters: Vec::new(),
        images: Vec::new(),
        source: format!("imported from Kalibr camchain {} ({name})", path.display()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::LensModel;
    use crate::geometry::CamPoint;
    use nalgebra::Vector3;

    fn p() -> &'static Path {
        Path::new("x.yaml")
    }

    #[test]
    fn kalibr_fields_land_where_they_belong() {
        let text = "cam0:\n  camera_model: ds\n  intrinsics: [-0.2, 0.59, 317.5, 316.2, 724.9, 546.6]\n  distortion_model: none\n  distortion_coeffs: []\n  resolution: [1440, 1080]\ncam1:\n  camera_model: pinhole\n  intrinsics: [461.6, 460.2, 362.7, 246.0]\n  distortion_model: equidistant\n  distortion_coeffs: [-0.013, 0.05, -0.045, 0.012]\n  resolution: [752, 480]\n";
        let err = import_str(text, p(), None, None).unwrap_err().to_string();
        assert!(
            err.contains("cam0, cam1") && err.contains("--camera"),
            "{err}"
        );
        let ds = import_str(text, p(), None, Some("cam0")).unwrap();
        assert_eq!((ds.width, ds.height), (1440, 1080));
        let want = DoubleSphere::new(
            Intrinsics {
                fx: 317.5,
                fy: 316.2,
                cx: 724.9,
                cy: 546.6,
            },
            -0.2,
            0.59,
        )
        .unwrap();
        assert_eq!(ds.lens, Lens::DoubleSphere(want));
        let kb = import_str(text, p(), Some(Format::Kalibr), Some("cam1")).unwrap();
        // On the axis a ray lands on the principal point.
        let px = kb
            .lens
            .project(&CamPoint(Vector3::new(0.0, 0.0, 1.0)))
            .unwrap();
        assert!((px.u - 362.7).abs() < 1e-12 && (px.v - 246.0).abs() < 1e-12);
        let omni = text.replace("camera_model: ds", "camera_model: omni");
        let err = import_str(&omni, p(), None, Some("cam0"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("cam0.camera_model") && err.contains("omni"),
            "{err}"
        );
    }

    #[test]
    fn opencv_files_need_a_size_and_no_skew() {
        let base = "%YAML:1.0\n---\nK: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 400., 0., 399.5, 0., 400., 399.5, 0., 0., 1. ]\nD: !!opencv-matrix\n   rows: 4\n   cols: 1\n   dt: d\n   data: [ 0.01, -0.002, 0.0003, -0.00004 ]\n";
        let err = import_str(base, p(), None, None).unwrap_err().to_string();
        assert!(err.contains("no image size"), "{err}");
        let ok = format!("{base}image_width: 800\nimage_height: 800\n");
        let f = import_str(&ok, p(), None, None).unwrap();
        assert!(matches!(f.lens, Lens::KannalaBrandt(_)));
        assert_eq!(f.rms_px, None);
        let skew = ok.replace("data: [ 400., 0., 399.5", "data: [ 400., 2., 399.5");
        let err = import_str(&skew, p(), None, None).unwrap_err().to_string();
        assert!(err.contains("no skew"), "{err}");
        let bad = ok.replace("rows: 4", "rows: 5");
        let err = import_str(&bad, p(), None, None).unwrap_err().to_string();
        assert!(err.contains("`D`: rows x cols = 5 x 1"), "{err}");
    }
}
