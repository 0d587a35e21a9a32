//! The open-loop summary as Markdown, in the form of the seed paper's tables.

use std::fmt::Write as _;

use super::RunSummary;

/// The summary as Markdown: calibration (Tables 2 to 5 form) and errors (Tables 6 to 8 form).
pub fn markdown(s: &RunSummary) -> String {
    let mut m = String::new();
    for n in &s.notes {
        let _ = writeln!(m, "> {n}");
    }
    let _ = writeln!(
        m,
        "\n# Scenario `{}`: {} frames over {:.2} s\n",
        s.scenario, s.frames, s.flight_s
    );
    let _ = writeln!(m, "## Camera pose from the pattern (error against truth)\n");
    let _ = writeln!(m, "| camera | seed P3P average: position mm, angle deg | seed pseudo-inverse: angle deg (orthogonality error) | Kabsch, position known: angle deg | ours P3P+LM: position mm, angle deg | ours predicted 1-sigma: mm, deg |");
    let _ = writeln!(m, "|---|---|---|---|---|---|");
    for c in &s.calibration {
        let _ = writeln!(
            m,
            "| {} | {:.2}, {:.4} | {:.4} ({:.1e}) | {:.4} | {:.2}, {:.4} | {:.2}, {:.4} |",
            c.camera,
            c.seed_p3p_average.0 * 1e3,
            c.seed_p3p_average.1,
            c.seed_pseudo_inverse_deg,
            c.seed_pseudo_inverse_orthogonality,
            c.kabsch_deg,
            c.ours.0 * 1e3,
            c.ours.1,
            c.ours_sigma.0 * 1e3,
            c.ours_sigma.1
        );
    }
    let _ = writeln!(m, "\nSeed paper, for comparison: camera position errors 15.2 mm and 7.1 mm, orientation errors up to 0.1 deg.\n");
    for (label, pick) in [
        ("first {w} s (the seed's window)", true),
        ("whole flight", false),
    ] {
        let _ = writeln!(
            m,
            "## Drone position error, {}\n",
            label.replace("{w}", &format!("{:.2}", s.window_s))
        );
        let _ = writeln!(m, "| method | n | x mean / RMS / std mm | y mean / RMS / std mm | z mean / RMS / std mm | total mean / RMS / var mm^2 / std mm | no fix |");
        let _ = writeln!(m, "|---|---|---|---|---|---|---|");
        for c in &s.cases {
            let t = if pick { &c.window } else { &c.flight };
            let mm = |v: f64| v * 1e3;
            let _ = writeln!(
                m,
                "| {} | {} | {:.2} / {:.2} / {:.2} | {:.2} / {:.2} / {:.2} | {:.2} / {:.2} / {:.2} | {:.2} / {:.2} / {:.3} / {:.2} | {} |",
                c.name,
                t.n,
                mm(t.x.mean), mm(t.x.rms), mm(t.x.std),
                mm(t.y.mean), mm(t.y.rms), mm(t.y.std),
                mm(t.z.mean), mm(t.z.rms), mm(t.z.std),
                mm(t.total.mean), mm(t.total.rms), t.total.var * 1e6, mm(t.total.std),
                c.missing
            );
        }
        let _ = writeln!(m, "\nSeed paper, for comparison (pose from P3P): total RMS 42.3 mm, about 4 cm mean, mostly a vertical bias from the light sitting above the centre of gravity.\n");
    }
    let _ = writeln!(m, "Mean NEES of ours (pose from P3P) over the flight: {:.2} per frame's fix, {:.2} filtered (3 when the reported covariance is right; camera pose errors are not in it).\n", s.ours_mean_nees, s.ours_filtered_mean_nees);
    let _ = writeln!(m, "Wall-clock time: {:.1} s.", s.wall_s);
    m
}
