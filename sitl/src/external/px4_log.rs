//! PX4's own flight log (ULog, docs.px4.io "ULog File Format", read with `yule_log`): its yaw
//! against its own truth on its own clock, and where in time it placed our samples.
//!
//! Why: on SIH, PX4's clock is the simulator's, which falls behind the wall clock by 1.0 to
//! 1.7 % (its lockstep loop sleeps a fixed interval after each step; the wake-ups overshoot),
//! by an amount that changes with the load. PX4 maps our capture times into its clock with its
//! TIMESYNC filter (MAVLink's timesync service; PX4's gains 0.003 after convergence), which
//! lags that wander by tens of milliseconds, so it fuses our yaw that much early or late. At
//! the square-turn's 45 deg/s that alone is up to 2 deg of yaw error in PX4's estimate, none of
//! it in our messages and none of it on a flight controller, whose crystal drifts by parts per
//! million. The log holds both sides on PX4's one clock: `vehicle_visual_odometry` (our
//! samples, stamped where PX4 placed them), `vehicle_attitude` (its estimate) and
//! `vehicle_attitude_groundtruth` (SIH's truth). The shift that best lines our samples' yaw up
//! with the truth is PX4's placement error; its estimate judged against the truth at that
//! shift is what it makes of our yaw when our samples land where they belong.

use std::path::{Path, PathBuf};

use fisheye_mocap::geometry::math::wrap_angle as wrap;

use super::analysis::YawStats;
use serde::Serialize;

/// The topics read, as the log names them (the derive maps names and fields).
mod topics {
    use yule_log::{ULogData, ULogMessages};

    /// PX4's estimate: its time and its `q` (w, x, y, z), body FRD to NED.
    #[derive(ULogData)]
    pub struct VehicleAttitude {
        pub timestamp: u64,
        pub q: Vec<f32>,
    }

    /// SIH's truth.
    #[derive(ULogData)]
    pub struct VehicleAttitudeGroundtruth {
        pub timestamp: u64,
        pub q: Vec<f32>,
    }

    /// Our samples as PX4 took them in, stamped where it placed them in its clock.
    #[derive(ULogData)]
    pub struct VehicleVisualOdometry {
        pub timestamp_sample: u64,
        pub q: Vec<f32>,
    }

    #[derive(ULogData)]
    pub struct VehicleLandDetected {
        pub timestamp: u64,
        pub landed: bool,
    }

    /// (The derive wants this name.)
    #[derive(ULogMessages)]
    pub enum LoggedMessages {
        Estimate(VehicleAttitude),
        Truth(VehicleAttitudeGroundtruth),
        Ours(VehicleVisualOdometry),
        Land(VehicleLandDetected),
    }
}

use topics::LoggedMessages;

/// A log that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("{0}: no .ulg under it (PX4's logger writes one per armed flight)")]
    NoLog(PathBuf),
    #[error("{path}: {why}")]
    Read { path: PathBuf, why: String },
    #[error("{path}: no {what} in flight")]
    Missing { path: PathBuf, what: &'static str },
}

/// What PX4's log says of its yaw in flight (not landed, by its land detector).
#[derive(Debug, Clone, Serialize)]
pub struct LogYaw {
    /// The log read.
    pub path: PathBuf,
    /// How much later than their capture PX4 placed our samples, milliseconds (negative:
    /// earlier): the shift that lines their yaw up best with the truth.
    pub placement_ms: f64,
    /// Our samples as PX4 received them against the truth at that shift.
    pub ours_at_placement: YawStats,
    /// PX4's estimate against its truth at the same instant (its log's own clock).
    pub px4_raw: YawStats,
    /// PX4's estimate against the truth `placement_ms` earlier: its yaw with our samples
    /// where they belong.
    pub px4_at_placement: YawStats,
}

/// The newest `.ulg` under `dir` (PX4 writes `log/<date>/<time>.ulg` below its working
/// directory).
pub fn newest_log(dir: &Path) -> Option<PathBuf> {
    let mut best: Option<(std::time::SystemTime, PathBuf)> = None;
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "ulg") {
                let t = e
                    .metadata()
                    .and_then(|m| m.modified())
                    .unwrap_or(std::time::UNIX_EPOCH);
                if best.as_ref().is_none_or(|(bt, _)| t > *bt) {
                    best = Some((t, p));
                }
            }
        }
    }
    best.map(|(_, p)| p)
}

/// A yaw series: (PX4 time us, radians).
type Series = Vec<(u64, f64)>;

fn yaw_of(q: &[f32]) -> Option<f64> {
    let [w, x, y, z] = match q {
        [w, x, y, z, ..] => [*w as f64, *x as f64, *y as f64, *z as f64],
        _ => return None,
    };
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    yaw.is_finite().then_some(yaw)
}

/// Reads `path`: PX4's estimate, its truth, our samples and its land detector. A log cut
/// short (PX4 stopped while writing) is used up to its last whole message.
pub fn read(path: &Path) -> Result<LogYaw, LogError> {
    let read_err = |why: String| LogError::Read {
        path: path.to_path_buf(),
        why,
    };
    let f = std::fs::File::open(path).map_err(|e| read_err(e.to_string()))?;
    let stream =
        LoggedMessages::stream(std::io::BufReader::new(f)).map_err(|e| read_err(e.to_string()))?;
    let (mut est, mut truth, mut ours) = (Series::new(), Series::new(), Series::new());
    let mut landed: Vec<(u64, bool)> = Vec::new();
    for m in stream {
        let Ok(m) = m else {
            break;
        };
        match m {
            LoggedMessages::Estimate(a) => est.extend(yaw_of(&a.q).map(|y| (a.timestamp, y))),
            LoggedMessages::Truth(a) => truth.extend(yaw_of(&a.q).map(|y| (a.timestamp, y))),
            LoggedMessages::Ours(a) => ours.extend(yaw_of(&a.q).map(|y| (a.timestamp_sample, y))),
            LoggedMessages::Land(l) => landed.push((l.timestamp, l.landed)),
        }
    }
    let missing = |what| LogError::Missing {
        path: path.to_path_buf(),
        what,
    };
    let airborne = |t: u64| {
        let i = landed.partition_point(|(tl, _)| *tl <= t);
        i > 0 && !landed[i - 1].1
    };
    est.retain(|(t, _)| airborne(*t));
    ours.retain(|(t, _)| airborne(*t));
    truth.sort_by_key(|s| s.0);
    let truth = unwrapped(&truth);
    if est.is_empty() {
        return Err(missing("vehicle_attitude"));
    }
    if ours.is_empty() {
        return Err(missing("vehicle_visual_odometry (our samples)"));
    }
    if truth.len() < 2 {
        return Err(missing("vehicle_attitude_groundtruth"));
    }
    let placement_us = best_shift_us(&ours, &truth);
    Ok(LogYaw {
        path: path.to_path_buf(),
        placement_ms: placement_us * 1e-3,
        ours_at_placement: YawStats::of(&errors(&ours, &truth, placement_us)),
        px4_raw: YawStats::of(&errors(&est, &truth, 0.0)),
        px4_at_placement: YawStats::of(&errors(&est, &truth, placement_us)),
    })
}

/// The series with its 2 pi jumps taken out, so that it interpolates across them.
fn unwrapped(s: &[(u64, f64)]) -> Vec<(u64, f64)> {
    let mut out: Vec<(u64, f64)> = Vec::with_capacity(s.len());
    for &(t, y) in s {
        let y = match out.last() {
            Some(&(_, prev)) => prev + wrap(y - prev),
            None => y,
        };
        out.push((t, y));
    }
    out
}

/// The (unwrapped) truth at `t_us`, linearly between its samples; `None` outside them or
/// across a gap of more than 0.1 s.
fn truth_at(truth: &[(u64, f64)], t_us: f64) -> Option<f64> {
    let i = truth.partition_point(|(t, _)| (*t as f64) <= t_us);
    if i == 0 || i >= truth.len() {
        return None;
    }
    let (a, b) = (truth[i - 1], truth[i]);
    let span = (b.0 - a.0) as f64;
    if span > 1e5 {
        return None;
    }
    let f = if span > 0.0 {
        (t_us - a.0 as f64) / span
    } else {
        0.0
    };
    Some(a.1 + (b.1 - a.1) * f)
}

/// Each sample's yaw against the truth `shift_us` before it, radians.
fn errors(s: &[(u64, f64)], truth: &[(u64, f64)], shift_us: f64) -> Vec<f64> {
    s.iter()
        .filter_map(|&(t, y)| truth_at(truth, t as f64 - shift_us).map(|ty| wrap(y - ty)))
        .collect()
}

fn mean_square(e: &[f64]) -> f64 {
    if e.is_empty() {
        return f64::INFINITY;
    }
    e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64
}

/// How far PX4's placement of our samples searched, microseconds either way: beyond 100 ms
/// PX4 itself resets its sync (its timesync's largest deviation).
const SEARCH_US: f64 = 150_000.0;

/// The shift (us) that minimises our samples' yaw error against the truth: a 0.5 ms grid,
/// then a parabola through the best point and its neighbours.
fn best_shift_us(ours: &[(u64, f64)], truth: &[(u64, f64)]) -> f64 {
    let step = 500.0;
    let n = (SEARCH_US / step) as i64;
    let costs: Vec<f64> = (-n..=n)
        .map(|k| mean_square(&errors(ours, truth, k as f64 * step)))
        .collect();
    // The first of the smallest from the most negative shift; no shift at all when no
    // sample meets the truth anywhere.
    let (mut i, mut best_c) = (n as usize, f64::INFINITY);
    for (j, &c) in costs.iter().enumerate() {
        if c < best_c {
            (i, best_c) = (j, c);
        }
    }
    let s0 = (i as i64 - n) as f64 * step;
    let (Some(&cm), Some(&cp)) = (
        i.checked_sub(1).and_then(|j| costs.get(j)),
        costs.get(i + 1),
    ) else {
        return s0;
    };
    let curv = cm - 2.0 * best_c + cp;
    if curv > 0.0 {
        s0 + 0.5 * step * (cm - cp) / curv
    } else {
        s0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A truth turning at 45 deg/s (a full turn every 8 s, across the wrap), and samples of
    /// it `lag_us` late.
    fn turning(lag_us: f64, from_us: u64, to_us: u64, every_us: u64) -> Series {
        let rate = std::f64::consts::TAU / 8.0;
        (from_us..to_us)
            .step_by(every_us as usize)
            .map(|t| (t, wrap(rate * (t as f64 - lag_us) * 1e-6)))
            .collect()
    }

    #[test]
    fn the_shift_that_lines_the_samples_up_is_found() {
        let truth = unwrapped(&turning(0.0, 0, 20_000_000, 10_000));
        for lag in [-42_000.0, -2_000.0, 0.0, 29_300.0, 97_000.0] {
            let ours = turning(lag, 1_000_000, 19_000_000, 33_333);
            let s = best_shift_us(&ours, &truth);
            assert!((s - lag).abs() < 50.0, "{lag} us: found {s}");
            let e = YawStats::of(&errors(&ours, &truth, s));
            assert!(e.rms_deg < 1e-3, "{lag}: {e:?}");
            // Unshifted, the same samples are off by rate x lag.
            let raw = YawStats::of(&errors(&ours, &truth, 0.0));
            let expected = (45.0 * lag * 1e-6_f64).abs();
            assert!((raw.rms_deg - expected).abs() < 0.01, "{lag}: {raw:?}");
        }
    }

    #[test]
    fn a_yaw_is_read_from_a_quaternion_and_wraps() {
        let h = 170f64.to_radians() / 2.0;
        let q = [h.cos() as f32, 0.0, 0.0, h.sin() as f32];
        assert!((yaw_of(&q).unwrap() - 170f64.to_radians()).abs() < 1e-6);
        assert!(yaw_of(&[1.0, 0.0]).is_none());
        assert!(yaw_of(&[f32::NAN, 0.0, 0.0, 0.0]).is_none());
        let u = unwrapped(&[(0, 3.1), (1, -3.1), (2, -3.0)]);
        assert!((u[1].1 - (std::f64::consts::TAU - 3.1)).abs() < 1e-12);
        assert!(truth_at(&u, 0.5).unwrap() > 3.1);
    }
}
