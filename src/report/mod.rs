//! The offline accuracy report: metrics, figures and an HTML page from a run's logs.
//!
//! * [`metrics`]: the seed's table form and what goes beyond it;
//! * [`inputs`]: truth and estimates from CSV files, SITL run directories and MAVLink telemetry
//!   logs (`.tlog`), time-aligned by interpolating the truth at each estimate's capture time;
//! * [`figures`]: SVG figures drawn with plotters;
//! * [`html`]: the self-contained `index.html`, `summary.json` and `summary.md`.

pub mod analysis;
pub mod figures;
pub mod html;
pub mod inputs;
pub mod metrics;

pub use analysis::{analyse, from_run_dir, ReportInput, Summary};

/// Why a report could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Input(#[from] inputs::InputError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Cameras(#[from] crate::config::CameraSetupError),
    #[error("{path}: cannot write: {source}")]
    Write {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("summary.json: {0}")]
    Json(#[from] serde_json::Error),
}

/// Builds the report of `input` into `out` and returns its summary.
pub fn build(input: &ReportInput, out: &std::path::Path) -> Result<Summary, ReportError> {
    let s = analyse(input);
    html::write(input, &s, out)?;
    Ok(s)
}
