//! Every numeric config field out of range: `fisheye-mocap check` exits 2 naming the file and
//! the field.

use std::path::Path;
use std::process::Command;

use super::Rig;

/// Every numeric field of the config, found by walking the TOML the harness writes: `nan` in
/// each float, -1 in each integer, and each ranged field just outside its range. Each must be
/// refused by `fisheye-mocap check` with exit status 2 and a one-line error that names the
/// file and the field.
pub(super) fn config_out_of_range(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let dir = rig.out.join("config-out-of-range");
    std::fs::create_dir_all(&dir)?;
    let mut cfg = rig.base.clone();
    cfg.stream.listen = "127.0.0.1:5600".into();
    cfg.link.address = "udpout:127.0.0.1:14550".into();
    let text = toml::to_string(&cfg)?;
    let good: toml::Table = toml::from_str(&text)?;
    let mut variants: Vec<(String, Vec<Step>, String, toml::Table)> = Vec::new();
    let mut leaves = Vec::new();
    walk(
        &toml::Value::Table(good.clone()),
        &mut Vec::new(),
        &mut leaves,
    );
    for (path, v) in &leaves {
        let bad = match v {
            toml::Value::Float(_) => vec![
                toml::Value::Float(f64::NAN),
                toml::Value::Float(f64::INFINITY),
            ],
            toml::Value::Integer(_) => vec![toml::Value::Integer(-1)],
            _ => continue,
        };
        for b in bad {
            let mut t = good.clone();
            set(&mut t, path, b.clone());
            variants.push((field_name(path), path.clone(), format!("{b}"), t));
        }
    }
    // Fields with a range, just outside it.
    for (field, value) in [
        ("link.rate_hz", toml::Value::Float(0.0)),
        ("link.rate_hz", toml::Value::Float(5000.0)),
        ("link.max_sigma_m", toml::Value::Float(0.0)),
        ("link.lost_timeout_ms", toml::Value::Integer(0)),
        ("link.lost_timeout_ms", toml::Value::Integer(60_001)),
        ("link.attitude_rate_hz", toml::Value::Float(0.0)),
        ("stream.max_connections", toml::Value::Integer(0)),
        ("stream.frame_timeout_ms", toml::Value::Integer(0)),
        ("stream.idle_timeout_s", toml::Value::Integer(0)),
        ("tracker.window_fraction", toml::Value::Float(1.5)),
        ("tracker.coast_frames", toml::Value::Integer(100_000)),
        ("detector.min_area", toml::Value::Integer(0)),
        ("detector.max_elongation", toml::Value::Float(0.5)),
        ("detector.gain_e_per_dn", toml::Value::Float(0.0)),
        ("fusion.gate_sigma", toml::Value::Float(0.5)),
        ("fusion.accel_noise", toml::Value::Float(0.0)),
        ("fusion.group_window_us", toml::Value::Integer(0)),
        (
            "fusion.triangulation.min_parallax_deg",
            toml::Value::Float(91.0),
        ),
        (
            "fusion.triangulation.max_residual_deg",
            toml::Value::Float(0.0),
        ),
        (
            "fusion.triangulation.outlier_sigma",
            toml::Value::Float(0.5),
        ),
        ("fusion.angular_accel_noise", toml::Value::Float(0.0)),
        (
            "fusion.constellation.match_tolerance_m",
            toml::Value::Float(0.0),
        ),
        (
            "fusion.constellation.predicted_gate_deg",
            toml::Value::Float(0.0),
        ),
        ("fusion.constellation.resolve_deg", toml::Value::Float(45.0)),
        ("cameras[0].width", toml::Value::Integer(0)),
        ("cameras[0].centroid_sigma_px", toml::Value::Float(0.0)),
        ("room.origin.lat_deg", toml::Value::Float(91.0)),
        ("vehicle.light_offset_frd_m[2]", toml::Value::Float(20.0)),
    ] {
        let path = parse_path(field);
        let mut t = good.clone();
        anyhow::ensure!(
            set(&mut t, &path, value.clone()),
            "config-out-of-range: the harness's config has no field {field}"
        );
        variants.push((field_name(&path), path, format!("{value}"), t));
    }
    let file = dir.join("lab.toml");
    std::fs::write(&file, &text)?;
    let check = |path: &Path| {
        Command::new(&rig.exe)
            .arg("check")
            .arg("--config")
            .arg(path)
            .output()
    };
    let ok = check(&file)?;
    if !ok.status.success() {
        return Ok(Err(format!(
            "the unchanged config is refused: {}",
            String::from_utf8_lossy(&ok.stderr).trim()
        )));
    }
    let mut failures = Vec::new();
    for (field, path, value, t) in &variants {
        std::fs::write(&file, toml::to_string(t)?)?;
        let out = check(&file)?;
        let err = String::from_utf8_lossy(&out.stderr);
        let line = err.trim();
        let names = line.contains("lab.toml") && names_field(line, path);
        if out.status.code() != Some(2) || !names || line.contains('\n') {
            failures.push(format!(
                "{field} = {value}: exit {:?}, {} lines, `{}`",
                out.status.code(),
                line.lines().count(),
                line.lines().next().unwrap_or("")
            ));
        }
    }
    std::fs::write(dir.join("failures.txt"), failures.join("\n"))?;
    if !failures.is_empty() {
        return Ok(Err(format!(
            "{} of {} refused as they should be; first: {}",
            variants.len() - failures.len(),
            variants.len(),
            failures[0]
        )));
    }
    Ok(Ok(format!(
        "{} bad values over {} numeric fields: each exit 2 with one line naming the file and the field",
        variants.len(),
        leaves.iter().filter(|(_, v)| matches!(v, toml::Value::Float(_) | toml::Value::Integer(_))).count()
    )))
}

/// A step into a TOML document: a key or an array index.
#[derive(Debug, Clone)]
pub(super) enum Step {
    Key(String),
    Index(usize),
}

pub(super) fn walk(v: &toml::Value, at: &mut Vec<Step>, out: &mut Vec<(Vec<Step>, toml::Value)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                at.push(Step::Key(k.clone()));
                walk(x, at, out);
                at.pop();
            }
        }
        toml::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                at.push(Step::Index(i));
                walk(x, at, out);
                at.pop();
            }
        }
        leaf => out.push((at.clone(), leaf.clone())),
    }
}

pub(super) fn set(t: &mut toml::Table, path: &[Step], value: toml::Value) -> bool {
    let mut cur: &mut toml::Value = match path.first() {
        Some(Step::Key(k)) => match t.get_mut(k) {
            Some(v) => v,
            None => return false,
        },
        _ => return false,
    };
    for s in &path[1..] {
        cur = match (s, cur) {
            (Step::Key(k), toml::Value::Table(t)) => match t.get_mut(k) {
                Some(v) => v,
                None => return false,
            },
            (Step::Index(i), toml::Value::Array(a)) => match a.get_mut(*i) {
                Some(v) => v,
                None => return false,
            },
            _ => return false,
        };
    }
    *cur = value;
    true
}

pub(super) fn parse_path(s: &str) -> Vec<Step> {
    let mut v = Vec::new();
    for part in s.split('.') {
        let mut it = part.split('[');
        if let Some(k) = it.next() {
            v.push(Step::Key(k.to_string()));
        }
        for idx in it {
            if let Ok(i) = idx.trim_end_matches(']').parse() {
                v.push(Step::Index(i));
            }
        }
    }
    v
}

/// Whether an error line names the field at `path`: its whole path (`cameras[0].pose.centre_m`),
/// or the path of its table and the parameter in backquotes (`cameras[0].lens: kannala_brandt:
/// parameter \`k[1]\``, as the lens models name their parameters).
fn names_field(line: &str, path: &[Step]) -> bool {
    if line.contains(&field_name(path)) {
        return true;
    }
    let Some(last_key) = path.iter().rposition(|s| matches!(s, Step::Key(_))) else {
        return false;
    };
    let param = field_name(&path[last_key..]);
    let param = match path.last() {
        Some(Step::Index(i)) if path.len() == last_key + 2 => format!("{param}[{i}]"),
        _ => param,
    };
    last_key > 0
        && line.contains(&field_name(&path[..last_key]))
        && line.contains(&format!("`{param}`"))
}

/// The name an error must give: the path up to the last key (`cameras[0].pose.centre_m` for an
/// element of that array).
pub(super) fn field_name(path: &[Step]) -> String {
    let last_key = path
        .iter()
        .rposition(|s| matches!(s, Step::Key(_)))
        .unwrap_or(0);
    let mut s = String::new();
    for step in &path[..=last_key] {
        match step {
            Step::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Step::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_error_names_a_field_by_its_path_or_by_its_table_and_parameter() {
        let line = "error: lab.toml: cameras[0].lens: TOML parse error at line 9, column 1 | kannala_brandt: parameter `k[1]` = NaN is invalid";
        assert!(names_field(line, &parse_path("cameras[0].lens.k[1]")));
        assert!(!names_field(line, &parse_path("cameras[0].lens.k[2]")));
        assert!(!names_field(line, &parse_path("cameras[1].lens.k[1]")));
        let line = "error: lab.toml: cameras[0].lens: kannala_brandt: parameter `fx` = NaN";
        assert!(names_field(line, &parse_path("cameras[0].lens.fx")));
        assert!(names_field(
            "x: link.rate_hz: 0 must be",
            &parse_path("link.rate_hz")
        ));
        assert!(!names_field(
            "x: link: 0 must be",
            &parse_path("link.rate_hz")
        ));
    }

    #[test]
    fn field_names_stop_at_the_last_key() {
        assert_eq!(
            field_name(&parse_path("cameras[1].pose.centre_m[2]")),
            "cameras[1].pose.centre_m"
        );
        assert_eq!(field_name(&parse_path("link.rate_hz")), "link.rate_hz");
    }
}
