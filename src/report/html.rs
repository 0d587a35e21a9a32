//! Writing the report: `index.html` (self-contained: tables and inline SVG figures, no network),
//! `summary.json` (every table cell) and `summary.md`.

use std::fmt::Write as _;
use std::path::Path;

use super::analysis::{align, methods, ReportInput, Summary};
use super::figures::{self, CameraMark, Series};
use super::metrics::{ErrorTable, Latency, Resets};

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn mm(v: f64) -> String {
    if v.is_finite() {
        format!("{:.2}", v * 1e3)
    } else {
        "-".into()
    }
}

/// The seed's table form: one row per method.
fn error_table_rows(rows: &[(String, ErrorTable)]) -> (String, String) {
    let mut h = String::from("<table><tr><th>method</th><th>n</th>");
    let mut m = String::from("| method | n |");
    for a in ["x", "y", "z", "total"] {
        let _ = write!(
            h,
            "<th>{a} mean</th><th>{a} RMS</th><th>{a} var [mm&sup2;]</th><th>{a} std</th>"
        );
        let _ = write!(m, " {a} mean | {a} RMS | {a} var mm^2 | {a} std |");
    }
    h.push_str("</tr>\n");
    m.push('\n');
    m.push_str(&"|---".repeat(18));
    m.push_str("|\n");
    for (name, t) in rows {
        let _ = write!(h, "<tr><td>{}</td><td>{}</td>", esc(name), t.n);
        let _ = write!(m, "| {name} | {} |", t.n);
        for a in [&t.x, &t.y, &t.z, &t.total] {
            let var = format!("{:.4}", a.var * 1e6);
            let _ = write!(
                h,
                "<td>{}</td><td>{}</td><td>{var}</td><td>{}</td>",
                mm(a.mean),
                mm(a.rms),
                mm(a.std)
            );
            let _ = write!(
                m,
                " {} | {} | {var} | {} |",
                mm(a.mean),
                mm(a.rms),
                mm(a.std)
            );
        }
        h.push_str("</tr>\n");
        m.push('\n');
    }
    h.push_str("</table>\n");
    (h, m)
}

fn figure(svg: Result<String, figures::FigureError>) -> String {
    match svg {
        Ok(s) => format!("<figure>{s}</figure>\n"),
        Err(e) => format!(
            "<p class=\"err\">figure failed: {}</p>\n",
            esc(&e.to_string())
        ),
    }
}

/// Writes `index.html`, `summary.json` and `summary.md` into `out`.
/// The latency distribution and reset events of the methods that log them.
/// The attitude's errors, for the methods that carry one.
fn attitude_table(summary: &Summary, h: &mut String, md: &mut String) {
    let rows: Vec<_> = summary
        .methods
        .iter()
        .filter_map(|m| m.attitude.as_ref().map(|a| (m, a)))
        .collect();
    if rows.is_empty() {
        return;
    }
    h.push_str("<h2>Attitude error, whole run, deg</h2>\n<p>Roll, pitch and yaw as the autopilot has them (NED); the total is the angle between the estimated and the true rotation; NEES of the 3x3 attitude covariance (3 ideal).</p><table><tr><th>method</th><th>n</th><th>roll RMS</th><th>pitch RMS</th><th>yaw RMS</th><th>roll mean</th><th>pitch mean</th><th>yaw mean</th><th>total RMS</th><th>total p95</th><th>total max</th><th>mean NEES</th><th>inside 1/2/3 sigma</th></tr>\n");
    md.push_str("## Attitude error, whole run, deg\n\n| method | n | roll RMS | pitch RMS | yaw RMS | roll mean | pitch mean | yaw mean | total RMS | total p95 | total max | mean NEES | inside 1/2/3 sigma |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for (m, a) in rows {
        let (nees, inside) = match &a.consistency {
            Some(c) => (
                format!("{:.2}", c.mean_nees),
                format!(
                    "{:.2} / {:.2} / {:.2}",
                    c.inside[0], c.inside[1], c.inside[2]
                ),
            ),
            None => ("-".into(), "-".into()),
        };
        let cells = [
            a.n.to_string(),
            format!("{:.4}", a.roll_deg.rms),
            format!("{:.4}", a.pitch_deg.rms),
            format!("{:.4}", a.yaw_deg.rms),
            format!("{:.4}", a.roll_deg.mean),
            format!("{:.4}", a.pitch_deg.mean),
            format!("{:.4}", a.yaw_deg.mean),
            format!("{:.4}", a.angle_rms_deg),
            format!("{:.4}", a.angle_deg.p95),
            format!("{:.4}", a.angle_deg.max),
            nees,
            inside,
        ];
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td></tr>",
            esc(&m.name),
            cells.join("</td><td>")
        );
        let _ = writeln!(md, "| {} | {} |", m.name, cells.join(" | "));
    }
    h.push_str("</table>\n");
    md.push('\n');
}

fn latency_and_resets(summary: &Summary, h: &mut String, md: &mut String) {
    let mut rows: Vec<(String, Option<Latency>, Option<&Resets>)> = summary
        .methods
        .iter()
        .map(|m| (m.name.clone(), m.latency, m.resets.as_ref()))
        .collect();
    if let Some(c) = &summary.closed_loop {
        rows.push((
            "closed loop: received by the autopilot".into(),
            c.latency,
            c.resets.as_ref(),
        ));
    }
    rows.retain(|r| r.1.is_some() || r.2.is_some());
    if rows.is_empty() {
        return;
    }
    h.push_str("<h3>Latency and reset events</h3><p>Latency: from a frame's arrival to its estimate's output. A reset is a change of the estimate's reset counter (re-acquisition after a loss).</p><table><tr><th>method</th><th>n</th><th>mean ms</th><th>p50 ms</th><th>p95 ms</th><th>p99 ms</th><th>max ms</th><th>resets</th><th>at s</th></tr>\n");
    md.push_str("### Latency and reset events\n\n| method | n | mean ms | p50 ms | p95 ms | p99 ms | max ms | resets | at s |\n|---|---|---|---|---|---|---|---|---|\n");
    for (name, latency, resets) in rows {
        let mut cells: Vec<String> = match latency {
            Some(l) => vec![
                l.n.to_string(),
                format!("{:.3}", l.mean_ms),
                format!("{:.3}", l.p50_ms),
                format!("{:.3}", l.p95_ms),
                format!("{:.3}", l.p99_ms),
                format!("{:.3}", l.max_ms),
            ],
            None => vec!["-".to_string(); 6],
        };
        match resets {
            Some(r) => {
                cells.push(r.count.to_string());
                let at: Vec<String> = r
                    .times_s
                    .iter()
                    .take(20)
                    .map(|t| format!("{t:.2}"))
                    .collect();
                let more = if r.times_s.len() > 20 { ", ..." } else { "" };
                cells.push(format!("{}{more}", at.join(", ")));
            }
            None => cells.extend(["-".to_string(), "-".to_string()]),
        }
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td></tr>",
            esc(&name),
            cells
                .iter()
                .map(|c| esc(c))
                .collect::<Vec<_>>()
                .join("</td><td>")
        );
        let _ = writeln!(md, "| {name} | {} |", cells.join(" | "));
    }
    h.push_str("</table>\n");
    md.push('\n');
}

pub fn write(input: &ReportInput, summary: &Summary, out: &Path) -> Result<(), super::ReportError> {
    std::fs::create_dir_all(out).map_err(|source| super::ReportError::Write {
        path: out.to_owned(),
        source,
    })?;
    let mut h = String::new();
    let mut md = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{t}</title>\n<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}}table{{border-collapse:collapse;margin:1em 0;font-size:13px}}td,th{{border:1px solid #bbb;padding:3px 6px;text-align:right}}th{{background:#eee}}td:first-child{{text-align:left}}blockquote{{background:#fff6d5;padding:.5em 1em;border-left:4px solid #e0b000}}figure{{margin:1em 0}}.err{{color:#b00}}</style></head><body>\n<h1>{t}</h1>\n",
        t = esc(&summary.title)
    );
    let _ = writeln!(md, "# {}\n", summary.title);
    for n in &summary.notes {
        let _ = writeln!(h, "<blockquote>{}</blockquote>", esc(n));
        let _ = writeln!(md, "> {n}\n");
    }

    if let Some(cal) = summary.calibration.as_ref().and_then(|c| c.as_array()) {
        h.push_str("<h2>Camera pose from the pattern</h2>\n<p>Error against the true pose (the seed's Tables 2 to 5).</p><table><tr><th>camera</th><th>seed P3P average: position mm</th><th>angle deg</th><th>Kabsch, position known: angle deg</th><th>ours (P3P + LM): position mm</th><th>angle deg</th><th>ours predicted 1 sigma: mm</th><th>deg</th></tr>\n");
        md.push_str("## Camera pose from the pattern\n\n| camera | seed P3P average mm | deg | Kabsch deg | ours mm | ours deg | predicted sigma mm | deg |\n|---|---|---|---|---|---|---|---|\n");
        for c in cal {
            let g = |k: &str, i: usize| c[k][i].as_f64().unwrap_or(f64::NAN);
            let cells = [
                mm(g("seed_p3p_average", 0)),
                format!("{:.4}", g("seed_p3p_average", 1)),
                format!("{:.4}", c["kabsch_deg"].as_f64().unwrap_or(f64::NAN)),
                mm(g("ours", 0)),
                format!("{:.4}", g("ours", 1)),
                mm(g("ours_sigma", 0)),
                format!("{:.4}", g("ours_sigma", 1)),
            ];
            let name = c["camera"].as_str().unwrap_or("?");
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td>{}</td></tr>",
                esc(name),
                cells.join("</td><td>")
            );
            let _ = writeln!(md, "| {name} | {} |", cells.join(" | "));
        }
        let s = &summary.seed_published;
        let _ = writeln!(h, "</table><p>Seed paper: camera position errors {} and {} mm, orientation errors up to {} deg.</p>", mm(s.camera_position_error_m[0]), mm(s.camera_position_error_m[1]), s.camera_orientation_error_max_deg);
        let _ = writeln!(
            md,
            "\nSeed paper: camera position errors {} and {} mm, orientation errors up to {} deg.\n",
            mm(s.camera_position_error_m[0]),
            mm(s.camera_position_error_m[1]),
            s.camera_orientation_error_max_deg
        );
    }

    let mut sections: Vec<(String, Vec<(String, ErrorTable)>)> = Vec::new();
    if let Some(w) = summary.window_s {
        sections.push((
            format!("Position error, first {w:.2} s (the seed's window), mm"),
            summary
                .methods
                .iter()
                .filter_map(|m| m.window.map(|t| (m.name.clone(), t)))
                .collect(),
        ));
    }
    sections.push((
        "Position error, whole run, mm".into(),
        summary
            .methods
            .iter()
            .map(|m| (m.name.clone(), m.flight))
            .collect(),
    ));
    for (title, rows) in &sections {
        let (th, tm) = error_table_rows(rows);
        let _ = writeln!(h, "<h2>{}</h2>\n{th}", esc(title));
        let _ = writeln!(md, "## {title}\n\n{tm}");
    }
    let s = &summary.seed_published;
    let _ = writeln!(h, "<p>Seed paper, pose from P3P: total RMS {} mm, about {} mm mean, mostly a vertical bias from the light above the centre of gravity.</p>", mm(s.pose_from_p3p_total_rms_m), mm(s.mean_error_m));
    let _ = writeln!(
        md,
        "Seed paper, pose from P3P: total RMS {} mm, about {} mm mean.\n",
        mm(s.pose_from_p3p_total_rms_m),
        mm(s.mean_error_m)
    );

    h.push_str("<h2>Beyond the seed</h2>\n<table><tr><th>method</th><th>compared with</th><th>p50 mm</th><th>p95 mm</th><th>p99 mm</th><th>max mm</th><th>mean NEES (3 ideal)</th><th>inside 1/2/3 sigma</th><th>expected</th><th>dropouts</th><th>longest s</th><th>unmatched</th></tr>\n");
    md.push_str("## Beyond the seed\n\n| method | compared with | p50 mm | p95 mm | p99 mm | max mm | mean NEES | inside 1/2/3 sigma | dropouts | longest s |\n|---|---|---|---|---|---|---|---|---|---|\n");
    for m in &summary.methods {
        let p = &m.percentiles;
        let (nees, inside, expected) = match &m.consistency {
            Some(c) => (
                format!("{:.2}", c.mean_nees),
                format!(
                    "{:.2} / {:.2} / {:.2}",
                    c.inside[0], c.inside[1], c.inside[2]
                ),
                format!(
                    "{:.2} / {:.2} / {:.2}",
                    c.expected_inside[0], c.expected_inside[1], c.expected_inside[2]
                ),
            ),
            None => ("-".into(), "-".into(), "-".into()),
        };
        let _ = writeln!(h, "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{nees}</td><td>{inside}</td><td>{expected}</td><td>{}</td><td>{:.3}</td><td>{}</td></tr>", esc(&m.name), esc(&m.compared_with), mm(p.p50), mm(p.p95), mm(p.p99), mm(p.max), m.dropouts.count, m.dropouts.longest_s, m.unmatched);
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {nees} | {inside} | {} | {:.3} |",
            m.name,
            m.compared_with,
            mm(p.p50),
            mm(p.p95),
            mm(p.p99),
            mm(p.max),
            m.dropouts.count,
            m.dropouts.longest_s
        );
    }
    h.push_str("</table>\n");
    attitude_table(summary, &mut h, &mut md);
    latency_and_resets(summary, &mut h, &mut md);
    for (title, pick) in [
        ("Error against distance to the nearest camera", 0),
        ("Error against the number of cameras", 1),
    ] {
        let any = summary.methods.iter().any(|m| {
            !(if pick == 0 {
                &m.by_distance
            } else {
                &m.by_cameras
            })
            .is_empty()
        });
        if !any {
            continue;
        }
        let _ = writeln!(h, "<h3>{title}</h3><table><tr><th>method</th><th>bin</th><th>n</th><th>RMS mm</th><th>p95 mm</th></tr>");
        let _ = writeln!(
            md,
            "### {title}\n\n| method | bin | n | RMS mm | p95 mm |\n|---|---|---|---|---|"
        );
        for m in &summary.methods {
            for b in if pick == 0 {
                &m.by_distance
            } else {
                &m.by_cameras
            } {
                let _ = writeln!(
                    h,
                    "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                    esc(&m.name),
                    esc(&b.label),
                    b.n,
                    mm(b.rms),
                    mm(b.p95)
                );
                let _ = writeln!(
                    md,
                    "| {} | {} | {} | {} | {} |",
                    m.name,
                    b.label,
                    b.n,
                    mm(b.rms),
                    mm(b.p95)
                );
            }
        }
        h.push_str("</table>\n");
        md.push('\n');
    }
    if let Some(c) = &summary.closed_loop {
        let rows = vec![
            ("true path vs reference".to_string(), c.tracking),
            (
                "autopilot estimate vs truth".to_string(),
                c.autopilot_estimate,
            ),
            ("daemon estimate vs truth".to_string(), c.vision),
        ];
        let (th, tm) = error_table_rows(&rows);
        let _ = writeln!(h, "<h2>Closed loop (after the first second), mm</h2>\n{th}");
        let _ = writeln!(md, "## Closed loop (after the first second), mm\n\n{tm}");
        if let Some(k) = &c.consistency {
            let line = format!(
                "Covariance sent with the {} received estimates: mean NEES {:.2} (3 when honest), inside 1/2/3 sigma {:.2} / {:.2} / {:.2} (expected {:.2} / {:.2} / {:.2}).",
                k.n, k.mean_nees, k.inside[0], k.inside[1], k.inside[2],
                k.expected_inside[0], k.expected_inside[1], k.expected_inside[2]
            );
            let _ = writeln!(h, "<p>{}</p>", esc(&line));
            let _ = writeln!(md, "{line}\n");
        }
    }

    // Figures.
    h.push_str("<h2>Figures</h2>\n");
    let start = input.truth.first().map(|t| t.t_us).unwrap_or(0);
    let secs = |t: u64| t.saturating_sub(start) as f64 * 1e-6;
    let truth_series = Series {
        name: "truth",
        points: input
            .truth
            .iter()
            .map(|t| (secs(t.t_us), [t.cog.x, t.cog.y, t.cog.z]))
            .collect(),
    };
    let names = methods(input);
    let method_series: Vec<Series> = names
        .iter()
        .map(|n| {
            let (a, _, _) = align(input, n);
            Series {
                name: n.as_str(),
                points: a
                    .iter()
                    .map(|x| (secs(x.0), [x.4.x, x.4.y, x.4.z]))
                    .collect(),
            }
        })
        .collect();
    h.push_str(&figure(figures::time_series(&truth_series, &method_series)));
    let error_series: Vec<Series> = names
        .iter()
        .map(|n| {
            let (a, _, _) = align(input, n);
            Series {
                name: n.as_str(),
                points: a
                    .iter()
                    .map(|x| (secs(x.0), [x.1.x, x.1.y, x.1.z]))
                    .collect(),
            }
        })
        .collect();
    h.push_str(&figure(figures::errors_over_time(&error_series)));
    let attitude_series: Vec<Series> = names
        .iter()
        .map(|n| Series {
            name: n.as_str(),
            points: super::analysis::align_attitude(input, n)
                .iter()
                .map(|x| (secs(x.0), x.1.map(f64::to_degrees).into()))
                .collect(),
        })
        .filter(|s| !s.points.is_empty())
        .collect();
    if !attitude_series.is_empty() {
        h.push_str(&figure(figures::attitude_errors_over_time(
            &attitude_series,
        )));
    }
    let cams: Vec<CameraMark> = input
        .cameras
        .iter()
        .map(|c| CameraMark {
            name: c.name.clone(),
            centre: c.centre,
            axis: c.axis,
        })
        .collect();
    let mut paths = Vec::new();
    if let Some(cl) = &input.closed_loop {
        let pts = |v: &Vec<nalgebra::Vector3<f64>>| {
            cl.t_us
                .iter()
                .zip(v)
                .map(|(t, p)| (secs(*t), [p.x, p.y, p.z]))
                .collect::<Vec<_>>()
        };
        paths.push(Series {
            name: "reference (closed loop)",
            points: pts(&cl.reference),
        });
        paths.push(Series {
            name: "true path (closed loop)",
            points: pts(&cl.truth),
        });
        paths.push(Series {
            name: "autopilot estimate (closed loop)",
            points: pts(&cl.autopilot),
        });
    } else {
        paths.push(Series {
            name: "truth",
            points: truth_series.points.clone(),
        });
        if let Some(first) = method_series.first() {
            paths.push(Series {
                name: first.name,
                points: first.points.clone(),
            });
        }
    }
    h.push_str(&figure(figures::top_view(&paths, &[])));
    h.push_str(&figure(figures::view_3d(&paths)));
    let hist: Vec<(&str, Vec<f64>)> = names
        .iter()
        .map(|n| {
            (
                n.as_str(),
                align(input, n).0.iter().map(|x| x.1.norm()).collect(),
            )
        })
        .collect();
    h.push_str(&figure(figures::histograms(&hist)));
    let lat: Vec<(&str, Vec<f64>)> = names
        .iter()
        .map(|n| {
            let v: Vec<f64> = input
                .estimates
                .iter()
                .filter(|e| &e.method == n)
                .filter_map(|e| e.latency_us)
                .collect();
            (n.as_str(), v)
        })
        .filter(|(_, v)| !v.is_empty())
        .collect();
    if !lat.is_empty() {
        h.push_str(&figure(figures::histograms_of(
            &lat,
            "latency, frame arrival to estimate out",
            "latency [ms]",
            1e-3,
        )));
    }
    if !cams.is_empty() {
        let path_only = vec![Series {
            name: "truth",
            points: truth_series.points.clone(),
        }];
        h.push_str("<h3>Camera placement</h3>\n");
        h.push_str(&figure(figures::top_view(&path_only, &cams)));
    }
    h.push_str("</body></html>\n");

    let w = |name: &str, text: &str| {
        std::fs::write(out.join(name), text).map_err(|source| super::ReportError::Write {
            path: out.join(name),
            source,
        })
    };
    w("index.html", &h)?;
    w("summary.md", &md)?;
    w("summary.json", &serde_json::to_string_pretty(summary)?)?;
    Ok(())
}
