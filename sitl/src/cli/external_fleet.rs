//! `fisheye-mocap-sitl external-fleet`: every vehicle of a scenario beside an ArduPilot SITL
//! instance of its own (`-I0`, `-I1`, ...), one daemon with `[[vehicles]]` feeding them all;
//! each vehicle's flight recorded, reported and judged against the real-autopilot bounds.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::lenses_for;
use fisheye_mocap_sitl::measure;
use fisheye_mocap_sitl::scenario::Scenario;

#[derive(clap::Args)]
pub struct ExternalFleetArgs {
    /// A scenario with several vehicles (`sitl/scenarios/crossing.toml`): their lights, the
    /// cameras; the simulators fly them, not the scenario's trajectories.
    scenario: PathBuf,
    /// The ArduPilot SITL archive or unpacked folder (../shared/sitl/ardupilot-copter-sitl.tar.gz).
    #[arg(long)]
    autopilot: PathBuf,
    /// Seconds to run at most (default: the missions' length and their timeouts).
    #[arg(long)]
    duration: Option<f64>,
    #[arg(long)]
    out: PathBuf,
    /// Give the pipeline the true lens parameters instead of calibrating them.
    #[arg(long)]
    true_intrinsics: bool,
}

pub fn external_fleet(args: ExternalFleetArgs) -> anyhow::Result<ExitCode> {
    use fisheye_mocap_sitl::external::{analysis, fleet, launch};
    let sc = Scenario::load(&args.scenario)?;
    let n = sc.flown_vehicles().len();
    anyhow::ensure!(
        n >= 2,
        "{}: {n} vehicle; external-fleet flies several ([[more_vehicles]])",
        args.scenario.display()
    );
    let longest = (0..n as u16)
        .map(|k| {
            let m = fleet::crossing_mission(k);
            m.ground_s + m.flight_s() + m.after_s
        })
        .fold(0.0, f64::max);
    let duration = args.duration.unwrap_or(longest + 150.0);
    anyhow::ensure!(
        duration.is_finite() && duration > 0.0,
        "--duration must be a positive number of seconds, got {duration}"
    );
    // Into a network namespace of our own before any socket or SITL exists.
    if !launch::isolate_network()? {
        eprintln!("not root: the SITLs run in this network namespace, on their default ports");
    }
    let (lenses, note, _) = lenses_for(&sc, args.true_intrinsics)?;
    eprintln!("{note}");
    let setup = measure::prepare(&sc, &lenses)?;
    let out = fleet::fleet_dir(&args.out);
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    let dir = launch::unpack(&args.autopilot, &args.out.join("autopilot"))?;
    let records = fleet::run(&sc, &dir, &out, &lenses, &setup, duration)?;
    let mut flights = Vec::new();
    for (name, r) in &records {
        let s = analysis::summarize(r);
        std::fs::write(
            out.join(name).join("summary.json"),
            serde_json::to_string_pretty(&s)?,
        )?;
        flights.push((format!("ArduPilot -I{}, {name}", flights.len()), s));
    }
    let checks: Vec<(String, Vec<analysis::Check>)> = flights
        .iter()
        .map(|(n, s)| (n.clone(), analysis::verdict(s, None)))
        .collect();
    let md = analysis::markdown(&flights, &checks);
    std::fs::write(args.out.join("summary.md"), &md)?;
    let json = serde_json::json!({
        "flights": flights.iter().map(|(_, s)| s).collect::<Vec<_>>(),
        "verdict": checks,
        "judged": checks.iter().map(|(n, _)| n).collect::<Vec<_>>(),
    });
    std::fs::write(
        args.out.join("summary.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    print!("{md}");
    let failed: Vec<String> = checks
        .iter()
        .flat_map(|(n, c)| c.iter().map(move |c| (n, c)))
        .filter(|(_, c)| !c.pass)
        .map(|(n, c)| format!("{n}: {} ({})", c.what, c.measured))
        .collect();
    if failed.is_empty() {
        println!(
            "\nverdict: PASS ({} vehicles); summary.md and summary.json written to {}",
            records.len(),
            args.out.display()
        );
        Ok(ExitCode::SUCCESS)
    } else {
        println!("\nverdict: FAIL: {}", failed.join("; "));
        Ok(ExitCode::from(1))
    }
}
