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
    estimates: Option<std::path::PathBuf>,
) -> Result<anyhow::Result<bool>, ExitCode> {
    init_logging();
    let cfg = load_config(config)?;
    let opts = fisheye_mocap::daemon::DaemonOptions {
        dry_run,
        status_interval: status_interval(status_every)?,
        estimates_csv: estimates,
        ..Default::default()
    };
    Ok(until_signal(&cfg, &opts))
}

/// `--status-every`, checked.
fn status_interval(seconds: f64) -> Result<std::time::Duration, ExitCode> {
    if !(seconds.is_finite() && seconds > 0.0 && seconds < 1e6) {
        eprintln!("error: --status-every must be a positive number of seconds");
        return Err(ExitCode::from(2));
    }
    Ok(std::time::Duration::from_secs_f64(seconds))
}

/// The daemon (or a camera node) on a runtime of its own until SIGINT or SIGTERM.
fn until_signal(
    cfg: &fisheye_mocap::config::Config,
    opts: &fisheye_mocap::daemon::DaemonOptions,
) -> anyhow::Result<bool> {
    match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt
            .block_on(fisheye_mocap::daemon::run_until_signal(cfg, opts))
            .map(|()| true)
            .map_err(anyhow::Error::from),
        Err(e) => Err(e.into()),
    }
}

/// `camera-node`: these cameras' detections published over Zenoh, from their live sources
/// until SIGINT or SIGTERM, or from a recording until its end.
pub fn camera_node(
    config: &Path,
    cameras: &[String],
    replay: Option<&Path>,
    start_at_unix_ms: Option<u64>,
    stream_listen: Option<String>,
    status_every: f64,
) -> Result<anyhow::Result<bool>, ExitCode> {
    init_logging();
    let mut cfg = load_config(config)?;
    if let Some(listen) = stream_listen {
        if let Err(e) = cfg.set_stream_listen(listen, config) {
            eprintln!("error: {e}");
            return Err(ExitCode::from(2));
        }
    }
    let interval = status_interval(status_every)?;
    if let Some(data) = replay {
        return Ok(
            fisheye_mocap::replay::publish_recording(&cfg, data, cameras, start_at_unix_ms)
                .map(|s| {
                    eprintln!(
                        "{} frames of {} published{}",
                        s.frames,
                        cameras.join(", "),
                        if s.unreadable > 0 {
                            format!(", {} unreadable frames skipped", s.unreadable)
                        } else {
                            String::new()
                        }
                    );
                    s.unreadable == 0
                })
                .map_err(anyhow::Error::from),
        );
    }
    let opts = fisheye_mocap::daemon::DaemonOptions {
        status_interval: interval,
        camera_node: Some(cameras.to_vec()),
        ..Default::default()
    };
    Ok(until_signal(&cfg, &opts))
}

/// `replay`: a recorded sequence through the daemon's stages into a CSV per vehicle (and, with
/// `link`, into an autopilot; with `vrpn`, to VRPN clients); false when frames could not be
/// read.
pub fn replay(
    config: &Path,
    data: &Path,
    out: &Path,
    mut opts: fisheye_mocap::replay::ReplayOptions,
    ui: Option<String>,
    vrpn: Option<String>,
) -> Result<anyhow::Result<bool>, ExitCode> {
    init_logging();
    let cfg = load_config(config)?;
    // `--ui ADDR` takes the config's token, if it has one.
    opts.ui = ui.map(|listen| fisheye_mocap::ui::UiSettings {
        listen,
        token: cfg.ui.as_ref().and_then(|u| u.token.clone()),
    });
    // `--vrpn ADDR` beyond loopback only where the config's `[vrpn]` allows it.
    opts.vrpn = vrpn.map(|listen| fisheye_mocap::vrpn::VrpnSettings {
        listen,
        allow_remote: cfg.vrpn.as_ref().is_some_and(|v| v.allow_remote),
    });
    if let Some(v) = &opts.vrpn {
        match v.address() {
            Err(fisheye_mocap::vrpn::VrpnError::Remote(a)) => {
                return Ok(Err(anyhow::anyhow!(
                    "--vrpn {a}: not a loopback address, and VRPN has no authentication: serve beyond loopback only with `allow_remote = true` in the config's [vrpn]"
                )))
            }
            Err(_) => {
                return Ok(Err(anyhow::anyhow!(
                    "--vrpn {}: not an address and port (e.g. 127.0.0.1:3883)",
                    v.listen
                )))
            }
            Ok(_) => {}
        }
    }
    Ok(fisheye_mocap::replay::replay_with(&cfg, data, out, &opts)
        .map(|s| {
            let written: Vec<String> = s
                .written
                .iter()
                .map(|w| {
                    let held = if w.held_back > 0 {
                        format!(" ({} the link would hold back: sent = 0)", w.held_back)
                    } else {
                        String::new()
                    };
                    format!("{}{held} to {}", w.rows, w.path.display())
                })
                .collect();
            eprintln!(
                "{} frames, estimates written: {}{}{}",
                s.frames,
                written.join(", "),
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
