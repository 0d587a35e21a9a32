//! `report`: the accuracy report of a run, of CSVs or of a telemetry log.

use std::path::PathBuf;

use anyhow::bail;

pub fn report(
    run: Option<&std::path::Path>,
    truth: Option<&std::path::Path>,
    estimates: &[PathBuf],
    tlog: Option<&std::path::Path>,
    config: Option<&std::path::Path>,
    window: Option<f64>,
    out: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    use fisheye_mocap::report::{self, analysis, inputs};
    let mut input = if let Some(dir) = run {
        report::from_run_dir(dir).map_err(anyhow::Error::msg)?
    } else if let Some(t) = tlog {
        let cfg = match config {
            Some(c) => Some(fisheye_mocap::config::Config::load(c)?),
            None => None,
        };
        let heading = cfg.as_ref().map(|c| c.room.heading_deg).unwrap_or(0.0);
        let origin = cfg
            .as_ref()
            .and_then(|c| c.room.origin)
            .map(|o| (o.lat_deg, o.lon_deg));
        let log = inputs::read_tlog(t, heading, origin)?;
        analysis::ReportInput {
            title: format!("Telemetry log {}", t.display()),
            notes: vec![
                "Estimates and truth are timed by the log's receive timestamps: the link's latency is part of the error.".into(),
                "The truth comes from SIM_STATE in degE7 (about 1.1 cm steps in latitude): errors below about 3 mm RMS cannot be resolved from a telemetry log.".into(),
                log.reference,
            ],
            truth: log.truth,
            estimates: log.estimates,
            ..Default::default()
        }
    } else {
        let (Some(t), false) = (truth, estimates.is_empty()) else {
            bail!("give --run DIR, --truth FILE --estimates FILE, or --tlog FILE");
        };
        let names: Vec<String> = estimates.iter().map(|e| e.display().to_string()).collect();
        analysis::ReportInput {
            title: format!("{} against {}", names.join(", "), t.display()),
            truth: inputs::read_truth(t)?,
            ..Default::default()
        }
    };
    // Every --estimates file is one more method (beside a run's or a log's own estimates).
    for e in estimates {
        let name = e
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "estimates".into());
        let (rows, held_back) = inputs::read_sent_estimates(e, &name)?;
        if held_back > 0 {
            input.notes.push(format!(
                "{name}: {held_back} of {} estimates left out, as its link would not have sent them (`sent` = 0: more uncertain than the link's `max_sigma_m`); what the autopilot got is what is scored.",
                held_back + rows.len()
            ));
        }
        input.estimates.extend(rows);
    }
    if let Some(c) = config {
        if run.is_none() {
            input.cameras = analysis::cameras_from_config(c).map_err(anyhow::Error::msg)?;
            input.heading_deg = fisheye_mocap::config::Config::load(c)?.room.heading_deg;
        }
    }
    if let Some(w) = window {
        anyhow::ensure!(
            w.is_finite() && w > 0.0,
            "--window must be a positive number of seconds"
        );
        input.window_s = Some(w);
    }
    let out = out.map(std::path::Path::to_path_buf).unwrap_or_else(|| {
        run.map(|r| r.join("report"))
            .unwrap_or_else(|| PathBuf::from("report"))
    });
    let s = report::build(&input, &out).map_err(anyhow::Error::msg)?;
    for m in &s.methods {
        eprintln!(
            "{}: {} estimates, total RMS {:.2} mm, p95 {:.2} mm",
            m.name,
            m.n,
            m.flight.total.rms * 1e3,
            m.percentiles.p95 * 1e3
        );
    }
    eprintln!("report written to {}", out.join("index.html").display());
    Ok(())
}
