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

/// Builds the report of `input` into `out` and returns its summary.
pub fn build(input: &ReportInput, out: &std::path::Path) -> Result<Summary, String> {
    let s = analyse(input);
    html::write(input, &s, out)?;
    Ok(s)
}
