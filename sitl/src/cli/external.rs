//! `fisheye-mocap-sitl external`: a flight beside a real autopilot SITL (PX4 or ArduPilot),
//! recorded, reported and judged against the real-autopilot issue's bounds.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::{lenses_for, parse_origin, parse_simulator};
use fisheye_mocap_sitl::external::{px4_log, Simulator};
use fisheye_mocap_sitl::measure;
use fisheye_mocap_sitl::scenario::Scenario;

#[derive(clap::Args)]
pub struct ExternalArgs {
    scenario: PathBuf,
    /// px4 (truth from HIL_STATE_QUATERNION) or ardupilot (truth from SIM_STATE).
    #[arg(long, value_parser = parse_simulator)]
    sim: Simulator,
    /// Start the SITL from this archive or unpacked folder (../shared/sitl/*.tar.gz), in a
    /// network namespace of its own when run as root, and stop it at the end.
    #[arg(long)]
    autopilot: Option<PathBuf>,
    /// The simulator's truth (default PX4: udpin:127.0.0.1:14550, the GCS link;
    /// ArduPilot: tcpout:127.0.0.1:5760).
    #[arg(long)]
    truth: Option<String>,
    /// The autopilot's port for the daemon (default PX4: udpin:127.0.0.1:14540, where PX4's
    /// offboard link sends; ArduPilot: tcpout:127.0.0.1:5762).
    #[arg(long)]
    link: Option<String>,
    /// The pilot's own connection (default PX4: udpin:127.0.0.1:14030, the payload link;
    /// ArduPilot: tcpout:127.0.0.1:5763).
    #[arg(long)]
    pilot: Option<String>,
    /// hover, square (the default: take off to 1 m, hold 30 s, a 1 m square at 0.5 m/s with
    /// 5 s at each corner, land), reboot (the autopilot rebooted on the ground, then take
    /// off, hold 10 s, land; ArduPilot only: PX4's SITL exits on a reboot), a mission TOML
    /// file, or none (no pilot).
    #[arg(long, default_value = "square")]
    mission: String,
    /// Where the vision messages come from: ours (the daemon), truth (made from the
    /// simulator's truth: the baseline), or both (two flights, needs --autopilot).
    #[arg(long, default_value = "ours")]
    feed: String,
    /// The origin, lat,lon,alt (default: where the simulated vehicle is when the run starts).
    #[arg(long, value_parser = parse_origin)]
    origin: Option<(f64, f64, f64)>,
    /// Heading of the room's +X axis, degrees clockwise from north.
    #[arg(long, default_value_t = 0.0)]
    heading: f64,
    /// Seconds to run at most (default: the mission's length and its timeouts; 60 s
    /// without a mission).
    #[arg(long)]
    duration: Option<f64>,
    #[arg(long)]
    out: PathBuf,
    /// Give the pipeline the true lens parameters instead of calibrating them.
    #[arg(long)]
    true_intrinsics: bool,
    /// Serve the daemon's live view on this loopback address, e.g. 127.0.0.1:8080.
    #[arg(long)]
    ui: Option<String>,
}

pub fn external(args: ExternalArgs) -> anyhow::Result<ExitCode> {
    let ExternalArgs {
        scenario,
        sim,
        autopilot,
        truth,
        link,
        pilot,
        mission,
        feed,
        origin,
        heading,
        duration,
        out,
        true_intrinsics,
        ui,
    } = args;
    use fisheye_mocap_sitl::external::{analysis, flight, launch, pilot::Mission, Feed};
    let feeds = match feed.as_str() {
        "ours" => vec![Feed::Ours],
        "truth" => vec![Feed::Truth],
        "both" => vec![Feed::Ours, Feed::Truth],
        other => anyhow::bail!("--feed {other}: expected ours, truth or both"),
    };
    anyhow::ensure!(
        feeds.len() == 1 || autopilot.is_some(),
        "--feed both flies twice from a fresh start: it needs --autopilot"
    );
    let mission_name = mission.clone();
    let mission = match mission.as_str() {
        "none" => None,
        m => Some(Mission::parse(m).map_err(anyhow::Error::msg)?),
    };
    anyhow::ensure!(
        sim == Simulator::ArduPilot
            || !mission.as_ref().is_some_and(|m| m.reboot_on_ground),
        "--mission {mission_name}: a reboot needs a SITL that starts itself again (ArduPilot); PX4's SITL exits on MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN"
    );
    let duration = duration.unwrap_or_else(|| {
        mission
            .as_ref()
            .map(|m| m.ground_s + m.flight_s() + m.after_s + 150.0)
            .unwrap_or(60.0)
    });
    anyhow::ensure!(
        duration.is_finite() && duration > 0.0,
        "--duration must be a positive number of seconds, got {duration}"
    );
    // Into a network namespace of our own before any socket or SITL exists.
    let isolated = match &autopilot {
        Some(_) => launch::isolate_network()?,
        None => false,
    };
    if autopilot.is_some() && !isolated {
        eprintln!("not root: the SITL runs in this network namespace, on its default ports");
    }
    let sc = Scenario::load(&scenario)?;
    let (lenses, setup) = if feeds.contains(&Feed::Ours) {
        let (lenses, note, _) = lenses_for(&sc, true_intrinsics)?;
        eprintln!("{note}");
        let setup = measure::prepare(&sc, &lenses)?;
        (lenses, setup)
    } else {
        // The truth feed renders nothing; the true lenses fill the daemon config.
        let lenses = measure::true_lenses(&sc);
        let setup = measure::prepare(&sc, &lenses)?;
        (lenses, setup)
    };
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    let dir = match &autopilot {
        Some(p) => Some(launch::unpack(p, &out.join("autopilot"))?),
        None => None,
    };
    let (d_truth, d_link, d_pilot) = launch::addresses(sim);
    let mut flights = Vec::new();
    let mut records = Vec::new();
    for (k, f) in feeds.iter().enumerate() {
        let fdir = flight::flight_dir(&out, sim, *f);
        // Each later flight in a namespace of its own too: the last one's sockets (a
        // blocked UDP reader holds PX4's fixed ports) stay behind in the old one.
        if isolated && k > 0 {
            launch::isolate_network()?;
        }
        let ap = match &dir {
            Some(d) => Some(launch::start(
                sim,
                d,
                &fdir.join("autopilot"),
                sc.vehicle.lights_frd_m.is_some(),
            )?),
            None => None,
        };
        if let Some(a) = &ap {
            eprintln!(
                "{sim:?} SITL started (pid {}), log {}",
                a.pid(),
                a.log.display()
            );
        }
        let opts = flight::ExternalOptions {
            simulator: sim,
            truth_address: truth.clone().unwrap_or_else(|| d_truth.into()),
            link_address: link.clone().unwrap_or_else(|| d_link.into()),
            pilot_address: mission
                .as_ref()
                .map(|_| pilot.clone().unwrap_or_else(|| d_pilot.into())),
            origin,
            heading_deg: heading,
            duration,
            truth_rate_hz: 100.0,
            mission: mission.clone(),
            feed: *f,
            out: fdir.clone(),
            ui: ui.clone(),
        };
        let r = flight::run(&sc, &opts, &lenses, &setup);
        if let Some(a) = ap {
            a.stop();
        }
        let r = r.with_context(|| format!("{} flight", f.name()))?;
        let mut s = analysis::summarize(&r);
        // PX4's own log, now that it has stopped and closed it: with an LED constellation,
        // where our samples carry a yaw to line up with its truth.
        if sim == Simulator::Px4 && dir.is_some() && s.yaw_from_vision {
            match px4_log::newest_log(&fdir.join("autopilot"))
                .ok_or_else(|| px4_log::LogError::NoLog(fdir.join("autopilot")))
                .and_then(|p| px4_log::read(&p))
            {
                Ok(l) => s.px4_log = Some(l),
                Err(e) => s.px4_log_error = Some(e.to_string()),
            }
        }
        std::fs::write(fdir.join("summary.json"), serde_json::to_string_pretty(&s)?)?;
        flights.push((format!("{sim:?}, feed {}", f.name()), s));
        records.push(r);
    }
    let baseline = flights
        .iter()
        .find(|(_, s)| s.feed == Some(Feed::Truth))
        .map(|(_, s)| s.clone());
    let checks: Vec<(String, Vec<analysis::Check>)> = flights
        .iter()
        .map(|(n, s)| {
            let b = if s.feed == Some(Feed::Ours) {
                baseline.as_ref()
            } else {
                None
            };
            (n.clone(), analysis::verdict(s, b))
        })
        .collect();
    // Only our flights are judged; the baseline is a reference (unless it is all there
    // is). summary.json names them, so that its readers judge the same flights.
    let judged: Vec<bool> = flights
        .iter()
        .map(|(_, s)| s.feed == Some(Feed::Ours) || feeds == [Feed::Truth])
        .collect();
    let md = analysis::markdown(&flights, &checks);
    std::fs::write(out.join("summary.md"), &md)?;
    let json = serde_json::json!({
        "flights": flights.iter().map(|(_, s)| s).collect::<Vec<_>>(),
        "verdict": checks,
        "judged": checks
            .iter()
            .zip(&judged)
            .filter(|(_, j)| **j)
            .map(|((n, _), _)| n)
            .collect::<Vec<_>>(),
    });
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    let plots: Vec<(String, String)> = flights
        .iter()
        .zip(&records)
        .filter_map(|((n, _), r)| {
            analysis::height_plot(r)
                .ok()
                .map(|svg| (format!("{n}: height"), svg))
        })
        .collect();
    std::fs::create_dir_all(out.join("report"))?;
    std::fs::write(
        out.join("report").join("index.html"),
        analysis::html(&md, &plots),
    )?;
    print!("{md}");
    let ours: Vec<&analysis::Check> = checks
        .iter()
        .zip(&judged)
        .filter(|(_, j)| **j)
        .flat_map(|((_, c), _)| c)
        .collect();
    let failed: Vec<String> = ours
        .iter()
        .filter(|c| !c.pass)
        .map(|c| format!("{} ({})", c.what, c.measured))
        .collect();
    if failed.is_empty() {
        println!(
            "\nverdict: PASS ({} checks); summary.md, summary.json, report/index.html written to {}",
            ours.len(),
            out.display()
        );
        Ok(ExitCode::SUCCESS)
    } else {
        println!("\nverdict: FAIL: {}", failed.join("; "));
        Ok(ExitCode::from(1))
    }
}
