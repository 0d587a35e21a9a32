//! The one config editor: commands that write into a config (`calibrate refine` its poses,
//! `learn-static` a camera's static lights) edit the `[[cameras]]` tables with `toml_edit`, so
//! the user's comments and layout are kept, and write the result only if it is still a valid
//! config. `calibrate extrinsics` prints its pose with the same [`pose_table`], so every pose
//! this tool writes has one form: the quaternion with `w >= 0`, rounded to 1e-8, the centre to
//! the micrometre.

use std::path::{Path, PathBuf};

use super::{Config, ConfigError};
use crate::detect::StaticLight;
use crate::geometry::CameraPose;

/// Why a config could not be edited.
#[derive(Debug, thiserror::Error)]
pub enum EditError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Toml { path: PathBuf, message: String },
    #[error("{path}: no [[cameras]] tables")]
    NoCameras { path: PathBuf },
    #[error("{path}: no camera named `{name}` (cameras: {known})")]
    NoCamera {
        path: PathBuf,
        name: String,
        known: String,
    },
    #[error("the edited config would be invalid, not written: {0}")]
    Invalid(#[source] ConfigError),
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// A camera pose as the config's inline table: `{ centre_m = [...], rotation_wxyz = [...] }`.
pub fn pose_table(p: &CameraPose) -> toml_edit::InlineTable {
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&p.rot_cam_to_room).into_inner();
    // q and -q are the same rotation; one sign, so that two writes of one pose read the same.
    let q = if q.w < 0.0 { -q } else { q };
    let round = |v: f64, scale: f64| (v * scale).round() / scale;
    let mut c = toml_edit::Array::new();
    for v in [p.centre.0.x, p.centre.0.y, p.centre.0.z] {
        c.push(round(v, 1e6));
    }
    let mut w = toml_edit::Array::new();
    for v in [q.w, q.i, q.j, q.k] {
        w.push(round(v, 1e8));
    }
    let mut t = toml_edit::InlineTable::new();
    t.insert("centre_m", c.into());
    t.insert("rotation_wxyz", w.into());
    t
}

/// Edits the `[[cameras]]` of the config at `path` and writes the result to `out` only if it
/// is still a valid config.
pub fn edit_cameras(
    path: &Path,
    out: &Path,
    edit: impl FnOnce(&mut toml_edit::ArrayOfTables) -> Result<(), EditError>,
) -> Result<(), EditError> {
    let original = std::fs::read_to_string(path).map_err(|source| EditError::Read {
        path: path.to_owned(),
        source,
    })?;
    let mut doc: toml_edit::DocumentMut = original.parse().map_err(|e| EditError::Toml {
        path: path.to_owned(),
        message: format!("{e}").replace('\n', " "),
    })?;
    let cams = doc
        .get_mut("cameras")
        .and_then(|c| c.as_array_of_tables_mut())
        .ok_or_else(|| EditError::NoCameras {
            path: path.to_owned(),
        })?;
    edit(cams)?;
    let text = doc.to_string();
    Config::parse(&text, out).map_err(EditError::Invalid)?;
    std::fs::write(out, text).map_err(|source| EditError::Write {
        path: out.to_owned(),
        source,
    })
}

fn name_of(t: &toml_edit::Table) -> Option<&str> {
    t.get("name").and_then(|v| v.as_str())
}

/// A copy of the config at `path` in `out` with the poses of the cameras named in `names`
/// replaced by `poses` (the others as they were).
pub fn write_poses(
    path: &Path,
    out: &Path,
    names: &[String],
    poses: &[CameraPose],
) -> Result<(), EditError> {
    edit_cameras(path, out, |cams| {
        for t in cams.iter_mut() {
            let Some(k) = name_of(t).and_then(|n| names.iter().position(|m| m == n)) else {
                continue;
            };
            let Some(p) = poses.get(k) else {
                continue;
            };
            t["pose"] = toml_edit::value(pose_table(p));
            if let Some(mut key) = t.key_mut("pose") {
                key.leaf_decor_mut().set_suffix(" ");
            }
        }
        Ok(())
    })
}

/// Writes `lights` as the `static_lights` of the camera named `camera`, in place.
pub fn write_static_lights(
    path: &Path,
    camera: &str,
    lights: &[StaticLight],
) -> Result<(), EditError> {
    edit_cameras(path, path, |cams| {
        let known: Vec<String> = cams
            .iter()
            .filter_map(|t| name_of(t).map(String::from))
            .collect();
        let cam = cams
            .iter_mut()
            .find(|t| name_of(t) == Some(camera))
            .ok_or_else(|| EditError::NoCamera {
                path: path.to_owned(),
                name: camera.to_owned(),
                known: known.join(", "),
            })?;
        let mut arr = toml_edit::Array::new();
        let round = |v: f64, scale: f64| (v * scale).round() / scale;
        for l in lights {
            let mut t = toml_edit::InlineTable::new();
            t.insert("u", round(l.u, 1e3).into());
            t.insert("v", round(l.v, 1e3).into());
            t.insert("radius", round(l.radius, 1e2).into());
            t.insert("flux", round(l.flux, 10.0).into());
            t.insert("area", round(l.area, 10.0).into());
            arr.push(t);
        }
        for v in arr.iter_mut() {
            v.decor_mut().set_prefix("\n  ");
        }
        arr.set_trailing("\n");
        arr.set_trailing_comma(true);
        cam["static_lights"] = toml_edit::value(arr);
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::RoomPoint;
    use nalgebra::{Rotation3, Vector3};

    #[test]
    fn a_pose_has_one_form_whichever_sign_its_quaternion_had() {
        // A rotation whose quaternion from the matrix may come out with w < 0 or w > 0.
        let r = Rotation3::from_euler_angles(3.0, -0.4, 2.5);
        let p = CameraPose::new(r, RoomPoint(Vector3::new(1.23456789, -2.0, 0.5)));
        let t = pose_table(&p);
        let w: Vec<f64> = t["rotation_wxyz"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|v| v.as_float())
            .collect();
        assert_eq!(w.len(), 4);
        assert!(w[0] >= 0.0, "{w:?}");
        let c: Vec<f64> = t["centre_m"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|v| v.as_float())
            .collect();
        assert_eq!(c[0], 1.234568);
        // The same rotation read back.
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            w[0], w[1], w[2], w[3],
        ));
        assert!(q.to_rotation_matrix().angle_to(&r) < 1e-7);
    }
}
