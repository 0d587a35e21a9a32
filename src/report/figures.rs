//! The report's figures as SVG text, drawn with plotters' SVG backend (no fonts needed).
//!
//! x, y and z against time for the truth and each method (the seed's Figures 16 to 18); top and
//! 3D views of the reference, true and estimated paths (its Figure 11); error histograms; the
//! camera placement in the room (its Figure 19).

use plotters::prelude::*;

/// A named series of points.
pub struct Series<'a> {
    pub name: &'a str,
    pub points: Vec<(f64, [f64; 3])>,
}

/// A camera for the placement figure: name, centre, optical axis (room frame).
pub struct CameraMark {
    pub name: String,
    pub centre: [f64; 3],
    pub axis: [f64; 3],
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

type Res = Result<(), FigureError>;

/// A figure that plotters could not draw (its drawing error, as plotters words it).
#[derive(Debug, Clone, thiserror::Error)]
#[error("{0}")]
pub struct FigureError(pub String);

fn err<E: std::fmt::Debug>(e: E) -> FigureError {
    FigureError(format!("{e:?}"))
}

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-3);
    (lo - pad, hi + pad)
}

/// x, y, z against time: the truth as a line, each method as points.
pub fn time_series(truth: &Series, methods: &[Series]) -> Result<String, FigureError> {
    panels(truth, methods, ["x", "y", "z"], "m", "against time")
}

/// Three panels against time, `axes` named, in `unit`, each captioned `{axis} {what}`.
fn panels(
    truth: &Series,
    methods: &[Series],
    axes: [&str; 3],
    unit: &str,
    what: &str,
) -> Result<String, FigureError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 780)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let rows = root.split_evenly((3, 1));
        let (t0, t1) = range(truth.points.iter().map(|p| p.0));
        for (k, area) in rows.iter().enumerate() {
            let all = truth
                .points
                .iter()
                .chain(methods.iter().flat_map(|m| m.points.iter()));
            let (lo, hi) = range(all.map(|p| p.1[k]));
            let axis = axes[k];
            let mut chart = ChartBuilder::on(area)
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(60)
                .caption(format!("{axis} {what}"), ("sans-serif", 16))
                .build_cartesian_2d(t0..t1, lo..hi)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc(format!("{axis} [{unit}]"))
                .draw()
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new(
                    truth.points.iter().map(|p| (p.0, p.1[k])),
                    BLACK.stroke_width(2),
                ))
                .map_err(err)?
                .label(truth.name)
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], BLACK.stroke_width(2))
                });
            for (i, m) in methods.iter().enumerate() {
                let c = PALETTE[i % PALETTE.len()];
                chart
                    .draw_series(
                        m.points
                            .iter()
                            .map(|p| Circle::new((p.0, p.1[k]), 2, c.filled())),
                    )
                    .map_err(err)?
                    .label(m.name)
                    .legend(move |(x, y)| Circle::new((x + 9, y), 3, c.filled()));
            }
            if k == 0 {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()
                    .map_err(err)?;
            }
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// The zero line under error panels: one point at every time any method has.
fn zero_line<'a>(methods: &[Series]) -> Series<'a> {
    let mut points: Vec<(f64, [f64; 3])> = methods
        .iter()
        .flat_map(|m| m.points.iter().map(|p| (p.0, [0.0; 3])))
        .collect();
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
    points.dedup_by(|a, b| a.0 == b.0);
    Series {
        name: "zero",
        points,
    }
}

/// Error components (millimetres) against time, one panel per axis, one colour per method.
pub fn errors_over_time(methods: &[Series]) -> Result<String, FigureError> {
    let scaled: Vec<Series> = methods
        .iter()
        .map(|m| Series {
            name: m.name,
            points: m
                .points
                .iter()
                .map(|(t, e)| (*t, [e[0] * 1e3, e[1] * 1e3, e[2] * 1e3]))
                .collect(),
        })
        .collect();
    panels(
        &zero_line(&scaled),
        &scaled,
        ["x", "y", "z"],
        "mm",
        "error against time",
    )
}

/// Roll, pitch and yaw errors (degrees, NED) against time, one colour per method.
pub fn attitude_errors_over_time(methods: &[Series]) -> Result<String, FigureError> {
    panels(
        &zero_line(methods),
        methods,
        ["roll", "pitch", "yaw"],
        "deg",
        "error against time",
    )
}

/// Top view (x, y) of paths, with the cameras when given.
pub fn top_view(paths: &[Series], cameras: &[CameraMark]) -> Result<String, FigureError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 700)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let xs = paths
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1[0]))
            .chain(cameras.iter().map(|c| c.centre[0]));
        let ys = paths
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1[1]))
            .chain(cameras.iter().map(|c| c.centre[1]));
        let (x0, x1) = range(xs);
        let (y0, y1) = range(ys);
        // Equal scales on both axes.
        let half = ((x1 - x0).max(y1 - y0)) / 2.0;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .caption("Top view (room frame, Z up)", ("sans-serif", 18))
            .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("x [m]")
            .y_desc("y [m]")
            .draw()
            .map_err(err)?;
        draw_paths_2d(&mut chart, paths)?;
        for c in cameras {
            let (x, y) = (c.centre[0], c.centre[1]);
            let n = (c.axis[0].hypot(c.axis[1])).max(1e-9);
            let l = half * 0.15;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x, y), (x + l * c.axis[0] / n, y + l * c.axis[1] / n)],
                    BLACK.stroke_width(2),
                )))
                .map_err(err)?;
            chart
                .draw_series(std::iter::once(TriangleMarker::new(
                    (x, y),
                    7,
                    BLACK.filled(),
                )))
                .map_err(err)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    c.name.clone(),
                    (x, y),
                    ("sans-serif", 14),
                )))
                .map_err(err)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

fn draw_paths_2d<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    paths: &[Series],
) -> Res {
    for (i, s) in paths.iter().enumerate() {
        let c = if i == 0 {
            BLACK
        } else {
            PALETTE[(i - 1) % PALETTE.len()]
        };
        chart
            .draw_series(LineSeries::new(
                s.points.iter().map(|p| (p.1[0], p.1[1])),
                c.stroke_width(2),
            ))
            .map_err(err)?
            .label(s.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    Ok(())
}

/// A 3D view of paths.
pub fn view_3d(paths: &[Series]) -> Result<String, FigureError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 640)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let all = || paths.iter().flat_map(|s| s.points.iter());
        let (x0, x1) = range(all().map(|p| p.1[0]));
        let (y0, y1) = range(all().map(|p| p.1[1]));
        let (z0, z1) = range(all().map(|p| p.1[2]));
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .caption("3D view", ("sans-serif", 18))
            .build_cartesian_3d(x0..x1, z0..z1, y0..y1)
            .map_err(err)?;
        chart.with_projection(|mut p| {
            p.pitch = 0.5;
            p.yaw = 0.7;
            p.scale = 0.85;
            p.into_matrix()
        });
        chart.configure_axes().draw().map_err(err)?;
        for (i, s) in paths.iter().enumerate() {
            let c = if i == 0 {
                BLACK
            } else {
                PALETTE[(i - 1) % PALETTE.len()]
            };
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().map(|p| (p.1[0], p.1[2], p.1[1])),
                    c.stroke_width(2),
                ))
                .map_err(err)?
                .label(s.name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// Histograms of the error norm (values in metres, drawn in millimetres), one panel per method.
pub fn histograms(methods: &[(&str, Vec<f64>)]) -> Result<String, FigureError> {
    histograms_of(methods, "error norm", "error [mm]", 1e3)
}

/// Histograms of `quantity`, one panel per method; values are multiplied by `scale` to the
/// unit `x_desc` names.
pub fn histograms_of(
    methods: &[(&str, Vec<f64>)],
    quantity: &str,
    x_desc: &str,
    scale: f64,
) -> Result<String, FigureError> {
    let mut svg = String::new();
    {
        let rows = methods.len().max(1);
        let root =
            SVGBackend::with_string(&mut svg, (760, 200 * rows as u32 + 20)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let areas = root.split_evenly((rows, 1));
        for (i, ((name, v), area)) in methods.iter().zip(areas.iter()).enumerate() {
            let mut s: Vec<f64> = v
                .iter()
                .map(|e| e * scale)
                .filter(|e| e.is_finite())
                .collect();
            s.sort_by(|a, b| a.total_cmp(b));
            // Clip the axis at the 99.5th percentile so one outlier does not hide the shape.
            let top = s
                .get(((s.len() as f64 * 0.995) as usize).min(s.len().saturating_sub(1)))
                .copied()
                .unwrap_or(1.0)
                .max(1e-3);
            const BINS: usize = 40;
            let w = top / BINS as f64;
            let mut counts = [0usize; BINS];
            for e in &s {
                counts[((e / w) as usize).min(BINS - 1)] += 1;
            }
            let cmax = counts.iter().copied().max().unwrap_or(1).max(1);
            let mut chart = ChartBuilder::on(area)
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(50)
                .caption(format!("{name}: {quantity}"), ("sans-serif", 15))
                .build_cartesian_2d(0.0..top, 0usize..cmax + 1)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc(x_desc)
                .y_desc("count")
                .draw()
                .map_err(err)?;
            let c = PALETTE[i % PALETTE.len()];
            chart
                .draw_series(counts.iter().enumerate().map(|(b, n)| {
                    Rectangle::new([(b as f64 * w, 0), ((b + 1) as f64 * w, *n)], c.filled())
                }))
                .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// Where on the sensor the calibration corners fell, coloured by their residual.
pub fn coverage(
    width: u32,
    height: u32,
    corners: &[(f64, f64, f64)],
) -> Result<String, FigureError> {
    let mut svg = String::new();
    {
        let aspect = f64::from(height) / f64::from(width);
        let root = SVGBackend::with_string(&mut svg, (700, (700.0 * aspect) as u32 + 60))
            .into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .x_label_area_size(28)
            .y_label_area_size(50)
            .caption(
                "Corner coverage (colour: residual, blue 0 to red 0.5 px)",
                ("sans-serif", 16),
            )
            .build_cartesian_2d(0.0..f64::from(width), f64::from(height)..0.0)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("u [px]")
            .y_desc("v [px]")
            .draw()
            .map_err(err)?;
        chart
            .draw_series(corners.iter().map(|(u, v, r)| {
                let a = (r / 0.5).clamp(0.0, 1.0);
                let c = RGBColor((255.0 * a) as u8, 40, (255.0 * (1.0 - a)) as u8);
                Circle::new((*u, *v), 2, c.filled())
            }))
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// Residual vectors (pixels) of all corners, as a scatter around zero.
pub fn residual_scatter(residuals: &[(f64, f64)]) -> Result<String, FigureError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (560, 560)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let m = residuals
            .iter()
            .map(|(a, b)| a.abs().max(b.abs()))
            .fold(0.1f64, f64::max)
            * 1.1;
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .x_label_area_size(28)
            .y_label_area_size(50)
            .caption("Reprojection residuals [px]", ("sans-serif", 16))
            .build_cartesian_2d(-m..m, -m..m)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("du [px]")
            .y_desc("dv [px]")
            .draw()
            .map_err(err)?;
        chart
            .draw_series(
                residuals
                    .iter()
                    .map(|(a, b)| Circle::new((*a, *b), 1, PALETTE[0].filled())),
            )
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_are_svg_with_their_labels() {
        let truth = Series {
            name: "truth",
            points: (0..50)
                .map(|i| {
                    (
                        i as f64 * 0.1,
                        [(i as f64 * 0.1).cos(), (i as f64 * 0.1).sin(), 1.0],
                    )
                })
                .collect(),
        };
        let est = Series {
            name: "ours",
            points: truth
                .points
                .iter()
                .map(|(t, p)| (*t, [p[0] + 0.001, p[1], p[2]]))
                .collect(),
        };
        let ts = time_series(&truth, std::slice::from_ref(&est)).unwrap();
        assert!(ts.starts_with("<svg") && ts.contains("ours") && ts.contains("z against time"));
        let att = attitude_errors_over_time(std::slice::from_ref(&est)).unwrap();
        assert!(att.contains("yaw error against time") && att.contains("roll [deg]"));
        let cams = [CameraMark {
            name: "cam1".into(),
            centre: [-3.0, 0.0, 1.0],
            axis: [1.0, 0.0, 0.0],
        }];
        let top = top_view(&[truth, est], &cams).unwrap();
        assert!(top.contains("cam1") && top.contains("Top view"));
        let h = histograms(&[("ours", vec![0.001, 0.002, 0.0015])]).unwrap();
        assert!(h.contains("<rect"));
    }
}
