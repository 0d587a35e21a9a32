//! Calibration files: what `fisheye-mocap calibrate intrinsics` writes and a camera's config
//! reads with `lens_file = "..."`.
//!
//! TOML: the lens (model and parameters) at the calibrated image size, the RMS reprojection
//! error, per-image errors, and each parameter's standard deviation.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::intrinsics::{BoardSpec, Calibration, ImageResult, ParamStd};
use crate::camera::Lens;

/// The file's content.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    /// Image size the parameters refer to.
    pub width: u32,
    pub height: u32,
    pub lens: Lens,
    /// RMS reprojection error of the calibration, when known (an imported file may not say).
    #[serde(default)]
    pub rms_px: Option<f64>,
    #[serde(default)]
    pub board: Option<BoardSpec>,
    #[serde(default)]
    pub parameters: Vec<ParamStd>,
    #[serde(default)]
    pub images: Vec<ImageResult>,
    /// Where the values came from (this tool, or an importer).
    #[serde(default)]
    pub source: String,
}

/// Why a calibration file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: cannot write: {source}")]
    Write {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

impl CalibrationFile {
    pub fn from_calibration(c: &Calibration, board: BoardSpec) -> Self {
        Self {
            width: c.width,
            height: c.height,
            lens: c.lens.clone(),
            rms_px: Some(c.rms_px),
            board: Some(board),
            parameters: c.parameters.clone(),
            images: c.images.clone(),
            source: format!(
                "fisheye-mocap {} calibrate intrinsics",
                env!("CARGO_PKG_VERSION")
            ),
        }
    }

    pub fn read(path: &Path) -> Result<Self, FileError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| FileError::Read {
            path: p.clone(),
            source,
        })?;
        let f: CalibrationFile = toml::from_str(&text).map_err(|e| FileError::Parse {
            path: p.clone(),
            message: e
                .to_string()
                .split('\n')
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .collect::<Vec<_>>()
                .join(" "),
        })?;
        if f.width == 0 || f.height == 0 {
            return Err(FileError::Parse {
                path: p,
                message: "width and height must be positive".into(),
            });
        }
        Ok(f)
    }

    pub fn write(&self, path: &Path) -> Result<(), FileError> {
        let p = path.display().to_string();
        let body = toml::to_string(self).map_err(|e| FileError::Parse {
            path: p.clone(),
            message: e.to_string(),
        })?;
        let text = format!("# Lens calibration, read by a camera's `lens_file = \"...\"` in the daemon config.\n{body}");
        std::fs::write(path, text).map_err(|source| FileError::Write { path: p, source })
    }
}
