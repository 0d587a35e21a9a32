//! What a flight's analysis writes: the recorded CSVs, the Markdown summary with the verdict,
//! the HTML page and the height plot (plotters' SVG backend).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;
use nalgebra::Vector3;

use super::{message_truth, truth_at, AxisStats, Check, FlightRecord, FlightSummary};

fn ned_csv(v: &Vector3<f64>) -> String {
    format!("{:.6},{:.6},{:.6}", v.x, v.y, v.z)
}

/// `truth.csv`, `vision.csv`, `autopilot.csv`, `estimator.csv`, `events.csv` in `dir`.
pub fn write_csvs(r: &FlightRecord, dir: &Path) -> anyhow::Result<()> {
    let t = |us: u64| us.saturating_sub(r.start_us) as f64 * 1e-6;
    let mut s = String::from(
        "t_s,north_m,east_m,down_m,light_north_m,light_east_m,light_down_m,vn_mps,ve_mps,vd_mps,yaw_deg\n",
    );
    for x in &r.truth {
        let _ = writeln!(
            s,
            "{:.6},{},{},{},{:.4}",
            t(x.t_us),
            ned_csv(&x.cog_ned),
            ned_csv(&x.light_ned),
            ned_csv(&x.vel_ned),
            x.yaw_ned.to_degrees()
        );
    }
    std::fs::write(dir.join("truth.csv"), s).context("truth.csv")?;
    let mut s = String::from("t_s,yaw_deg\n");
    for (us, yaw) in &r.attitude {
        let _ = writeln!(s, "{:.6},{:.4}", t(*us), yaw.to_degrees());
    }
    std::fs::write(dir.join("attitude.csv"), s).context("attitude.csv")?;
    let mut s = String::from("t_s,written_s,phase,usec,north_m,east_m,down_m,cnn,cne,cnd,cee,ced,cdd,reset_counter,truth_north_m,truth_east_m,truth_down_m,error_m\n");
    for (m, phase) in &r.sent {
        let c = m.sample.covariance_ned;
        let tr = message_truth(r, m.capture_us);
        let (trs, err) = match tr {
            Some(tr) => (
                ned_csv(&tr),
                format!("{:.6}", (m.sample.position_ned.0 - tr).norm()),
            ),
            None => (",,".into(), String::new()),
        };
        let _ = writeln!(
            s,
            "{:.6},{:.6},{},{},{},{:e},{:e},{:e},{:e},{:e},{:e},{},{trs},{err}",
            t(m.capture_us),
            t(m.written_us),
            phase.name(),
            m.sample.usec,
            ned_csv(&m.sample.position_ned.0),
            c[(0, 0)],
            c[(0, 1)],
            c[(0, 2)],
            c[(1, 1)],
            c[(1, 2)],
            c[(2, 2)],
            m.sample.reset_counter
        );
    }
    std::fs::write(dir.join("vision.csv"), s).context("vision.csv")?;
    let mut s = String::from("t_s,phase,north_m,east_m,down_m,vn_mps,ve_mps,vd_mps,truth_north_m,truth_east_m,truth_down_m\n");
    for (us, p, v, phase) in &r.autopilot {
        let trs = truth_at(&r.truth, *us)
            .map(|x| ned_csv(&x))
            .unwrap_or_else(|| ",,".into());
        let _ = writeln!(
            s,
            "{:.6},{},{},{},{trs}",
            t(*us),
            phase.name(),
            ned_csv(p),
            ned_csv(v)
        );
    }
    std::fs::write(dir.join("autopilot.csv"), s).context("autopilot.csv")?;
    let mut s = String::from("t_s,flags,pos_horiz_ratio,pos_vert_ratio\n");
    for (us, f, h, v) in &r.estimator {
        let _ = writeln!(s, "{:.6},{f},{h},{v}", t(*us));
    }
    std::fs::write(dir.join("estimator.csv"), s).context("estimator.csv")?;
    let mut s = String::from("t_s,source,text\n");
    for e in &r.events {
        let _ = writeln!(
            s,
            "{:.3},{},\"{}\"",
            t(e.t_us),
            e.source,
            e.text.replace('"', "'")
        );
    }
    std::fs::write(dir.join("events.csv"), s).context("events.csv")?;
    Ok(())
}

fn mm(x: f64) -> String {
    format!("{:.2}", x * 1e3)
}

/// The markdown of a run: each flight's tables, then the verdict.
pub fn markdown(flights: &[(String, FlightSummary)], checks: &[(String, Vec<Check>)]) -> String {
    let mut s = String::from("# Real-autopilot flight\n\n");
    for (name, f) in flights {
        let _ = writeln!(
            s,
            "## {name}\n\nmission: {}; {} frames per camera, {} messages sent, {} withheld for their sigma, {} for a future capture time; origin sent {} times; {} reboots; reset counters {:?}; mean NEES {:.2} in flight, {:.2} overall; {:.0} s wall clock{}\n",
            if f.mission_completed { "completed".to_string() } else { f.mission_failure.clone().unwrap_or_else(|| "none".into()) },
            f.frames,
            f.messages_sent,
            f.withheld_uncertain,
            f.withheld_future,
            f.origins_sent,
            f.reboots,
            f.reset_counters,
            f.nees_flight,
            f.nees_all,
            f.wall_s,
            if f.truth_under_floor_m > crate::external::truth::FLOOR_SLACK_M {
                format!(
                    "; the simulator put the vehicle {:.3} m under the floor (the truth is held at it)",
                    f.truth_under_floor_m
                )
            } else {
                String::new()
            }
        );
        for (title, rows) in [
            ("vision messages vs truth", &f.daemon),
            (
                "autopilot estimate (LOCAL_POSITION_NED) vs truth",
                &f.autopilot,
            ),
        ] {
            let _ = writeln!(s, "### {title} (mm: RMS / p95 / max)\n\n| phase | n | north | east | down | horizontal | total |\n|---|---|---|---|---|---|---|");
            for (p, e) in rows.iter() {
                if e.n == 0 {
                    continue;
                }
                let a = |x: &AxisStats| format!("{} / {} / {}", mm(x.rms), mm(x.p95), mm(x.max));
                let _ = writeln!(
                    s,
                    "| {p} | {} | {} | {} | {} | {} | {} |",
                    e.n,
                    a(&e.north),
                    a(&e.east),
                    a(&e.down),
                    a(&e.horizontal),
                    a(&e.total)
                );
            }
            s.push('\n');
        }
        if !f.worst.is_empty() {
            let _ = writeln!(
                s,
                "worst messages: {}\n",
                f.worst
                    .iter()
                    .map(|w| format!(
                        "{:.2} s ({}) {} mm, sigma {} mm",
                        w.t_s,
                        w.phase.name(),
                        mm(w.error_m),
                        mm(w.sigma_m)
                    ))
                    .collect::<Vec<_>>()
                    .join("; ")
            );
        }
        if !f.failsafes.is_empty() {
            let _ = writeln!(s, "failsafes: {}\n", f.failsafes.join("; "));
        }
        if f.autopilot_yaw.n > 0 {
            let _ = writeln!(
                s,
                "yaw against the truth in flight (degrees, mean / RMS / max): autopilot {:.3} / {:.3} / {:.2} ({} ATTITUDE samples, heading from {}){}\n",
                f.autopilot_yaw.mean_deg,
                f.autopilot_yaw.rms_deg,
                f.autopilot_yaw.max_deg,
                f.autopilot_yaw.n,
                if f.yaw_from_vision { "our messages, no compass" } else { "its compass" },
                if f.daemon_yaw.n > 0 {
                    format!(
                        "; ours as sent {:.3} / {:.3} / {:.2} ({} messages)",
                        f.daemon_yaw.mean_deg, f.daemon_yaw.rms_deg, f.daemon_yaw.max_deg, f.daemon_yaw.n
                    )
                } else {
                    String::new()
                }
            );
        }
        if let Some(l) = &f.px4_log {
            let _ = writeln!(
                s,
                "PX4's own log ({}), yaw in flight on its clock (degrees, mean / RMS / max): its estimate against its truth {:.3} / {:.3} / {:.2}; PX4 placed our samples {:+.1} ms from their capture (our samples there against its truth: RMS {:.3}); its estimate against the truth at that placement {:.3} / {:.3} / {:.2} ({} samples)\n",
                l.path.display(),
                l.px4_raw.mean_deg,
                l.px4_raw.rms_deg,
                l.px4_raw.max_deg,
                l.placement_ms,
                l.ours_at_placement.rms_deg,
                l.px4_at_placement.mean_deg,
                l.px4_at_placement.rms_deg,
                l.px4_at_placement.max_deg,
                l.px4_at_placement.n,
            );
        }
    }
    s.push_str("## Verdict\n\n| flight | bound | measured | pass |\n|---|---|---|---|\n");
    for (name, cs) in checks {
        for c in cs {
            let _ = writeln!(
                s,
                "| {name} | {} | {} | {} |",
                c.what,
                c.measured,
                if c.pass { "yes" } else { "NO" }
            );
        }
    }
    s
}

/// A self-contained page of the markdown's tables, with the height over time.
pub fn html(markdown: &str, plots: &[(String, String)]) -> String {
    let mut body = String::new();
    let mut in_table = false;
    for line in markdown.lines() {
        let esc = line
            .replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;");
        if let Some(t) = esc.strip_prefix("### ") {
            let _ = writeln!(body, "<h3>{t}</h3>");
        } else if let Some(t) = esc.strip_prefix("## ") {
            let _ = writeln!(body, "<h2>{t}</h2>");
        } else if let Some(t) = esc.strip_prefix("# ") {
            let _ = writeln!(body, "<h1>{t}</h1>");
        } else if esc.starts_with('|') {
            if esc.starts_with("|---") {
                continue;
            }
            if !in_table {
                body.push_str("<table>\n");
                in_table = true;
            }
            let cells: Vec<&str> = esc.trim_matches('|').split('|').map(str::trim).collect();
            let _ = writeln!(
                body,
                "<tr>{}</tr>",
                cells
                    .iter()
                    .map(|c| format!("<td>{c}</td>"))
                    .collect::<String>()
            );
            continue;
        } else if !esc.is_empty() {
            let _ = writeln!(body, "<p>{esc}</p>");
        }
        if in_table {
            body.push_str("</table>\n");
            in_table = false;
        }
    }
    if in_table {
        body.push_str("</table>\n");
    }
    for (title, svg) in plots {
        let _ = writeln!(body, "<h2>{title}</h2>\n{svg}");
    }
    format!("<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>fisheye-mocap: real-autopilot flight</title><style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}td{{border:1px solid #ccc;padding:2px 6px}}</style></head><body>\n{body}</body></html>\n")
}

/// The height of the truth, the messages and the autopilot's estimate over the flight (SVG).
pub fn height_plot(r: &FlightRecord) -> anyhow::Result<String> {
    use plotters::prelude::*;
    let t = |us: u64| us.saturating_sub(r.start_us) as f64 * 1e-6;
    let truth: Vec<(f64, f64)> = r.truth.iter().map(|x| (t(x.t_us), -x.cog_ned.z)).collect();
    let sent: Vec<(f64, f64)> = r
        .sent
        .iter()
        .map(|(m, _)| (t(m.capture_us), -m.sample.position_ned.0.z))
        .collect();
    let ap: Vec<(f64, f64)> = r
        .autopilot
        .iter()
        .map(|(us, p, _, _)| (t(*us), -p.z))
        .collect();
    let t_max = truth.iter().chain(&ap).map(|p| p.0).fold(1.0, f64::max);
    let (lo, hi) = truth
        .iter()
        .chain(&sent)
        .chain(&ap)
        .fold((-0.1f64, 1.2f64), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 320)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..t_max, lo..hi)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("time, s")
            .y_desc("height, m")
            .draw()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let series = [
            (&truth, BLACK, "truth (centre of gravity)"),
            (&sent, BLUE, "vision messages"),
            (&ap, RED, "autopilot estimate"),
        ];
        for (pts, colour, label) in series {
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), colour))
                .map_err(|e| anyhow::anyhow!("{e}"))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
        }
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .draw()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(svg)
}
