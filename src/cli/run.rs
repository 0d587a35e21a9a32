//! `check` (what a config says), `run` (the daemon) and `replay` (a recording through the same
//! stages).

use std::path::Path;
use std::process::ExitCode;

use super::{init_logging, load_config};

/// `check`: the config's account of itself, or exit 2 with its error.
pub fn check(config: &Path) -> Result<bool, ExitCode> {
    let c = load_config(config)?;
    print!("{}", c.describe());
    Ok(true)
}

/// `run`: the daemon until SIGINT or SIGTERM.
pub fn run(
    config: &Path,
    dry_run: bool,
    status_every: f64,
) -> Result<anyhow::Result<bool>, ExitCode> {
    init_logging();
    let cfg = load_config(config)?;
    if !(status_every.is_finite() && status_every > 0.0) {
        eprintln!("error: --status-every must be a positive number of seconds");
        return Err(ExitCode::from(2));
    }
    let opts = fisheye_mocap::daemon::DaemonOptions {
        dry_run,
        status_interval: std::time::Duration::from_secs_f64(status_every),
        sent_tap: None,
    };
    Ok(
        match tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
        {
            Ok(rt) => rt
                .block_on(fisheye_mocap::daemon::run_until_signal(&cfg, &opts))
                .map(|()| true)
                .map_err(anyhow::Error::from),
            Err(e) => Err(e.into()),
        },
    )
}

/// `replay`: a recorded sequence through the daemon's stages into a CSV (and, with `link`,
/// into an autopilot); false when frames could not be read.
pub fn replay(
    config: &Path,
    data: &Path,
    out: &Path,
    mut opts: fisheye_mocap::replay::ReplayOptions,
    ui: Option<String>,
) -> Result<anyhow::Result<bool>, ExitCode> {
    init_logging();
    let cfg = load_config(config)?;
    // `--ui ADDR` takes the config's token, if it has one.
    opts.ui = ui.map(|listen| fisheye_mocap::ui::UiSettings {
        listen,
        token: cfg.ui.as_ref().and_then(|u| u.token.clone()),
    });
    Ok(fisheye_mocap::replay::replay_with(&cfg, data, out, &opts)
        .map(|s| {
            eprintln!(
                "{} frames, {} estimates written to {}{}{}",
                s.frames,
                s.estimates,
                out.display(),
                if s.unreadable > 0 {
                    format!(", {} unreadable frames skipped", s.unreadable)
                } else {
                    String::new()
                },
                if s.unknown_camera > 0 {
                    format!(", {} frames of unknown cameras skipped", s.unknown_camera)
                } else {
                    String::new()
                },
            );
            for why in &s.why {
                eprintln!("  {why}");
            }
            s.unreadable == 0
        })
        .map_err(anyhow::Error::from))
}
