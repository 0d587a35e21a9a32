//! What a flight beside a real autopilot recorded, and how it measured up: the daemon's
//! messages and the autopilot's own estimate against the simulator's truth, per axis and per
//! mission phase, the covariance's consistency (NEES), the events, and the verdict against the
//! acceptance bounds of the real-autopilot issue.

use fisheye_mocap::geometry::math::wrap_angle;
use fisheye_mocap::link::SentVision;
use nalgebra::Vector3;
use serde::Serialize;

mod outputs;

pub use outputs::{height_plot, html, markdown, write_csvs};

use super::flight::Feed;
use super::pilot::{Event, MissionOutcome, Phase};
use super::Simulator;

/// One truth sample, NED about the origin, stamped on our clock at arrival.
#[derive(Debug, Clone, Copy)]
pub struct TruthSample {
    pub t_us: u64,
    pub cog_ned: Vector3<f64>,
    pub light_ned: Vector3<f64>,
    pub vel_ned: Vector3<f64>,
    /// The vehicle's yaw (body FRD -> NED), radians.
    pub yaw_ned: f64,
}

/// Everything one flight recorded.
#[derive(Debug, Default)]
pub struct FlightRecord {
    pub simulator: Option<Simulator>,
    pub feed: Option<Feed>,
    pub start_us: u64,
    pub origin: (f64, f64, f64),
    pub frames: u64,
    pub wall_s: f64,
    pub truth: Vec<TruthSample>,
    /// The state each frame was rendered at, keyed by its capture time (our feed only).
    pub rendered: Vec<TruthSample>,
    pub sent: Vec<(SentVision, Phase)>,
    pub autopilot: Vec<(u64, Vector3<f64>, Vector3<f64>, Phase)>,
    pub estimator: Vec<(u64, u16, f32, f32)>,
    pub events: Vec<Event>,
    pub outcome: Option<MissionOutcome>,
    pub origins_sent: u64,
    /// Autopilot reboots the pilot commanded and saw it come back from.
    pub reboots: u64,
    /// How far under the starting floor the simulator put the vehicle at worst (the truth is
    /// held at the floor), metres.
    pub under_floor_m: f64,
    pub withheld_uncertain: u64,
    pub withheld_future: u64,
    /// The autopilot's yaw (ATTITUDE) as it arrived: (our clock us, radians).
    pub attitude: Vec<(u64, f64)>,
    /// The vehicle carries an LED constellation: the autopilot flies on our yaw, no compass.
    pub yaw_from_vision: bool,
}

/// The truth's yaw (NED, radians) at `t_us`, between the samples around it (across the
/// wrap at +-pi); `None` as for [`truth_at`].
pub fn truth_yaw_at(truth: &[TruthSample], t_us: u64) -> Option<f64> {
    let (a, b, f) = bracket(truth, t_us)?;
    Some(wrap_angle(
        a.yaw_ned + wrap_angle(b.yaw_ned - a.yaw_ned) * f,
    ))
}

/// The samples around `t_us` and how far between them it lies; `None` outside the recorded
/// span or across a gap of more than 0.2 s.
fn bracket(truth: &[TruthSample], t_us: u64) -> Option<(&TruthSample, &TruthSample, f64)> {
    let i = truth.partition_point(|s| s.t_us <= t_us);
    if i == 0 || i >= truth.len() {
        return None;
    }
    let (a, b) = (&truth[i - 1], &truth[i]);
    if b.t_us - a.t_us > 200_000 {
        return None;
    }
    Some((
        a,
        b,
        (t_us - a.t_us) as f64 / (b.t_us - a.t_us).max(1) as f64,
    ))
}

/// Yaw errors, degrees: how many, their mean, RMS and largest magnitude.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct YawStats {
    pub n: usize,
    pub mean_deg: f64,
    pub rms_deg: f64,
    pub max_deg: f64,
}

impl YawStats {
    pub fn of(errors_rad: &[f64]) -> YawStats {
        let n = errors_rad.len();
        if n == 0 {
            return YawStats::default();
        }
        let d: Vec<f64> = errors_rad.iter().map(|e| e.to_degrees()).collect();
        YawStats {
            n,
            mean_deg: d.iter().sum::<f64>() / n as f64,
            rms_deg: (d.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt(),
            max_deg: d.iter().fold(0.0, |m: f64, x| m.max(x.abs())),
        }
    }
}

/// The truth (centre of gravity, NED) at `t_us`, linearly between the samples around it;
/// `None` outside the recorded span or across a gap of more than 0.2 s.
pub fn truth_at(truth: &[TruthSample], t_us: u64) -> Option<Vector3<f64>> {
    let (a, b, f) = bracket(truth, t_us)?;
    Some(a.cog_ned + (b.cog_ned - a.cog_ned) * f)
}

/// Error statistics of one axis, metres.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct AxisStats {
    pub rms: f64,
    pub p95: f64,
    pub max: f64,
}

fn axis_stats(v: &mut [f64]) -> AxisStats {
    if v.is_empty() {
        return AxisStats::default();
    }
    let rms = (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    for x in v.iter_mut() {
        *x = x.abs();
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let rank = ((0.95 * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    AxisStats {
        rms,
        p95: v[rank],
        max: v[v.len() - 1],
    }
}

/// North, east, down, horizontal and vertical errors of a set of samples.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ErrorStats {
    pub n: usize,
    pub north: AxisStats,
    pub east: AxisStats,
    pub down: AxisStats,
    pub horizontal: AxisStats,
    pub total: AxisStats,
}

impl ErrorStats {
    pub fn of(errors: &[Vector3<f64>]) -> ErrorStats {
        let col = |f: &dyn Fn(&Vector3<f64>) -> f64| -> Vec<f64> { errors.iter().map(f).collect() };
        ErrorStats {
            n: errors.len(),
            north: axis_stats(&mut col(&|e| e.x)),
            east: axis_stats(&mut col(&|e| e.y)),
            down: axis_stats(&mut col(&|e| e.z)),
            horizontal: axis_stats(&mut col(&|e| e.x.hypot(e.y))),
            total: axis_stats(&mut col(&|e| e.norm())),
        }
    }
}

/// A message sent, with its error.
#[derive(Debug, Clone, Serialize)]
pub struct WorstMessage {
    pub t_s: f64,
    pub phase: Phase,
    pub error_m: f64,
    pub sigma_m: f64,
    pub ned: [f64; 3],
    pub truth_ned: [f64; 3],
}

/// The measured figures of a flight.
#[derive(Debug, Clone, Serialize)]
pub struct FlightSummary {
    pub simulator: Option<Simulator>,
    pub feed: Option<Feed>,
    pub mission_completed: bool,
    pub mission_failure: Option<String>,
    pub frames: u64,
    pub messages_sent: usize,
    pub withheld_uncertain: u64,
    pub withheld_future: u64,
    pub origins_sent: u64,
    pub reboots: u64,
    /// See [`FlightRecord::under_floor_m`].
    pub truth_under_floor_m: f64,
    /// Daemon (vision messages) against the truth, per phase and in flight (hold + square).
    pub daemon: Vec<(String, ErrorStats)>,
    /// The autopilot's LOCAL_POSITION_NED against the truth.
    pub autopilot: Vec<(String, ErrorStats)>,
    /// Mean NEES of the sent covariance in flight and over every message (3 is consistent).
    pub nees_flight: f64,
    pub nees_all: f64,
    pub worst: Vec<WorstMessage>,
    pub failsafes: Vec<String>,
    pub reset_counters: Vec<u8>,
    pub wall_s: f64,
    /// See [`FlightRecord::yaw_from_vision`].
    pub yaw_from_vision: bool,
    /// The autopilot's yaw against the truth in flight (hold, turn, square).
    pub autopilot_yaw: YawStats,
    /// Our messages' yaw against the truth at their capture time, in flight (with a
    /// constellation).
    pub daemon_yaw: YawStats,
    /// PX4's own log of the flight, when the harness ran the SITL (set after the flight, when
    /// PX4 has closed it): its yaw on its own clock, and where it placed our samples.
    pub px4_log: Option<crate::external::px4_log::LogYaw>,
    /// Why that log could not be read.
    pub px4_log_error: Option<String>,
}

fn by_phase(rows: &[(Phase, Vector3<f64>)]) -> Vec<(String, ErrorStats)> {
    let mut v = Vec::new();
    for p in Phase::ALL {
        let e: Vec<_> = rows.iter().filter(|r| r.0 == p).map(|r| r.1).collect();
        v.push((p.name().to_string(), ErrorStats::of(&e)));
    }
    let e: Vec<_> = rows
        .iter()
        .filter(|r| r.0.is_cruise())
        .map(|r| r.1)
        .collect();
    v.push(("flight (hold + square)".to_string(), ErrorStats::of(&e)));
    let e: Vec<_> = rows.iter().map(|r| r.1).collect();
    v.push(("all".to_string(), ErrorStats::of(&e)));
    v
}

/// The truth a message is judged against: the state its frames were rendered at (what the
/// cameras saw) when there are rendered frames, else the truth at its capture time.
fn message_truth(r: &FlightRecord, capture_us: u64) -> Option<Vector3<f64>> {
    if r.rendered.is_empty() {
        return truth_at(&r.truth, capture_us);
    }
    let i = r.rendered.partition_point(|s| s.t_us < capture_us);
    r.rendered
        .get(i)
        .filter(|s| s.t_us == capture_us)
        .map(|s| s.cog_ned)
}

/// One sent message against its truth.
struct MessageError<'a> {
    phase: Phase,
    error: Vector3<f64>,
    nees: f64,
    sigma: f64,
    message: &'a SentVision,
    truth: Vector3<f64>,
}

/// The errors of every sent message that has a truth.
fn message_errors(r: &FlightRecord) -> Vec<MessageError<'_>> {
    r.sent
        .iter()
        .filter_map(|(m, phase)| {
            let t = message_truth(r, m.capture_us)?;
            let e = m.sample.position_ned.0 - t;
            let c = m.sample.covariance_ned;
            let nees = c
                .try_inverse()
                .map(|ci| (e.transpose() * ci * e)[(0, 0)])
                .unwrap_or(f64::NAN);
            let sigma = fisheye_mocap::link::messages::largest_sigma(&c);
            Some(MessageError {
                phase: *phase,
                error: e,
                nees,
                sigma,
                message: m,
                truth: t,
            })
        })
        .collect()
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

pub fn summarize(r: &FlightRecord) -> FlightSummary {
    let msgs = message_errors(r);
    let daemon_rows: Vec<(Phase, Vector3<f64>)> = msgs.iter().map(|m| (m.phase, m.error)).collect();
    let ap_rows: Vec<(Phase, Vector3<f64>)> = r
        .autopilot
        .iter()
        .filter_map(|(t, p, _, phase)| truth_at(&r.truth, *t).map(|tr| (*phase, p - tr)))
        .collect();
    let mut worst: Vec<WorstMessage> = msgs
        .iter()
        .map(|x| {
            let p = x.message.sample.position_ned.0;
            WorstMessage {
                t_s: x.message.capture_us.saturating_sub(r.start_us) as f64 * 1e-6,
                phase: x.phase,
                error_m: x.error.norm(),
                sigma_m: x.sigma,
                ned: [p.x, p.y, p.z],
                truth_ned: [x.truth.x, x.truth.y, x.truth.z],
            }
        })
        .collect();
    worst.sort_by(|a, b| b.error_m.total_cmp(&a.error_m));
    worst.truncate(5);
    let mut resets: Vec<u8> = r.sent.iter().map(|(m, _)| m.sample.reset_counter).collect();
    resets.dedup();
    let failsafes = r
        .events
        .iter()
        .filter(|e| e.text.to_ascii_lowercase().contains("failsafe"))
        .map(|e| e.text.clone())
        .collect();
    let airborne = |t: u64| {
        r.autopilot
            .iter()
            .rev()
            .find(|(ta, ..)| *ta <= t)
            .is_some_and(|(.., phase)| phase.is_cruise())
    };
    let ap_yaw: Vec<f64> = r
        .attitude
        .iter()
        .filter(|(t, _)| airborne(*t))
        .filter_map(|(t, y)| truth_yaw_at(&r.truth, *t).map(|ty| wrap_angle(y - ty)))
        .collect();
    let our_yaw: Vec<f64> = r
        .sent
        .iter()
        .filter(|(m, phase)| phase.is_cruise() && m.sample.attitude_covariance.is_some())
        .filter_map(|(m, _)| {
            let i = r.rendered.partition_point(|s| s.t_us < m.capture_us);
            let s = r.rendered.get(i).filter(|s| s.t_us == m.capture_us)?;
            Some(wrap_angle(m.sample.attitude.yaw - s.yaw_ned))
        })
        .collect();
    FlightSummary {
        yaw_from_vision: r.yaw_from_vision,
        autopilot_yaw: YawStats::of(&ap_yaw),
        daemon_yaw: YawStats::of(&our_yaw),
        px4_log: None,
        px4_log_error: None,
        simulator: r.simulator,
        feed: r.feed,
        mission_completed: r.outcome.as_ref().is_some_and(|o| o.completed),
        mission_failure: r.outcome.as_ref().and_then(|o| o.failure.clone()),
        frames: r.frames,
        messages_sent: r.sent.len(),
        withheld_uncertain: r.withheld_uncertain,
        withheld_future: r.withheld_future,
        origins_sent: r.origins_sent,
        reboots: r.reboots,
        truth_under_floor_m: r.under_floor_m,
        daemon: by_phase(&daemon_rows),
        autopilot: by_phase(&ap_rows),
        nees_flight: mean(msgs.iter().filter(|m| m.phase.is_cruise()).map(|m| m.nees)),
        nees_all: mean(msgs.iter().map(|m| m.nees)),
        worst,
        failsafes,
        reset_counters: resets,
        wall_s: r.wall_s,
    }
}

impl FlightSummary {
    fn get<'a>(v: &'a [(String, ErrorStats)], name: &str) -> Option<&'a ErrorStats> {
        v.iter().find(|(n, _)| n == name).map(|(_, s)| s)
    }
    pub fn daemon_in(&self, name: &str) -> Option<&ErrorStats> {
        Self::get(&self.daemon, name)
    }
    pub fn autopilot_in(&self, name: &str) -> Option<&ErrorStats> {
        Self::get(&self.autopilot, name)
    }
}

/// The acceptance bounds (the real-autopilot issue's targets).
pub mod bounds {
    /// Autopilot vs truth in hold and square, horizontal and vertical RMS, metres.
    pub const AUTOPILOT_RMS_M: f64 = 0.02;
    /// ... and at most this times the truth-fed baseline of the same autopilot.
    pub const BASELINE_RATIO: f64 = 1.5;
    /// Every message the daemon sends within this of the truth, metres.
    pub const MESSAGE_MAX_M: f64 = 0.02;
    /// RMS of the messages in flight, metres.
    pub const MESSAGE_RMS_M: f64 = 0.002;
    /// Mean NEES of the sent covariance.
    pub const NEES: (f64, f64) = (1.0, 5.0);
    /// The autopilot's yaw against the truth in flight, RMS, degrees (on our yaw alone).
    pub const YAW_RMS_DEG: f64 = 0.5;
    /// How far in time PX4 may place our samples from their capture (its own log), for its
    /// yaw to be judged at that placement, milliseconds: PX4's timesync resets itself
    /// beyond 100 ms.
    pub const PX4_PLACEMENT_MS: f64 = 100.0;
}

/// One checked bound.
#[derive(Debug, Clone, Serialize)]
pub struct Check {
    pub what: String,
    pub measured: String,
    pub pass: bool,
}

/// Checks a flight of ours (and its truth-fed baseline when there is one) against the bounds.
pub fn verdict(ours: &FlightSummary, baseline: Option<&FlightSummary>) -> Vec<Check> {
    let mut c = Vec::new();
    let mut add = |what: String, measured: String, pass: bool| {
        c.push(Check {
            what,
            measured,
            pass,
        })
    };
    add(
        "mission completed, no failsafe".into(),
        match (&ours.mission_failure, ours.failsafes.first()) {
            (Some(f), _) => f.clone(),
            (None, Some(f)) => format!("failsafe: {f}"),
            (None, None) if ours.mission_completed => "completed".into(),
            (None, None) => "no mission flown".into(),
        },
        ours.mission_completed && ours.failsafes.is_empty(),
    );
    let flight = "flight (hold + square)";
    if let Some(a) = ours.autopilot_in(flight) {
        let ok = a.n > 0
            && a.horizontal.rms <= bounds::AUTOPILOT_RMS_M
            && a.down.rms <= bounds::AUTOPILOT_RMS_M;
        add(
            format!(
                "autopilot vs truth in flight, horizontal and vertical RMS <= {} mm",
                bounds::AUTOPILOT_RMS_M * 1e3
            ),
            format!(
                "{:.1} / {:.1} mm ({} samples)",
                a.horizontal.rms * 1e3,
                a.down.rms * 1e3,
                a.n
            ),
            ok,
        );
        if let Some(b) = baseline.and_then(|b| b.autopilot_in(flight)) {
            // A ratio of millimetres: a floor of 1 mm keeps a perfect baseline from making any
            // error a failure.
            let ratio = |x: f64, y: f64| x / y.max(0.001);
            let (rh, rv) = (
                ratio(a.horizontal.rms, b.horizontal.rms),
                ratio(a.down.rms, b.down.rms),
            );
            add(
                format!(
                    "... within {}x of the truth-fed baseline",
                    bounds::BASELINE_RATIO
                ),
                if b.n == 0 {
                    "the baseline has no samples in flight (its mission failed): no comparison"
                        .to_string()
                } else {
                    format!(
                        "baseline {:.1} / {:.1} mm: {rh:.2}x / {rv:.2}x",
                        b.horizontal.rms * 1e3,
                        b.down.rms * 1e3
                    )
                },
                b.n > 0 && rh <= bounds::BASELINE_RATIO && rv <= bounds::BASELINE_RATIO,
            );
        }
    }
    if ours.feed == Some(Feed::Ours) {
        let all = ours.daemon_in("all").cloned().unwrap_or_default();
        add(
            format!(
                "every message within {} mm of the truth",
                bounds::MESSAGE_MAX_M * 1e3
            ),
            format!(
                "max {:.2} mm over {} messages{}",
                all.total.max * 1e3,
                all.n,
                // Where and how sure, so that a failure in CI says which message it was.
                ours.worst
                    .first()
                    .map(|w| format!(
                        " (at {:.2} s, {}, sigma {:.2} mm, estimate N {:.4} E {:.4} D {:.4} m, truth N {:.4} E {:.4} D {:.4} m)",
                        w.t_s,
                        w.phase.name(),
                        w.sigma_m * 1e3,
                        w.ned[0], w.ned[1], w.ned[2],
                        w.truth_ned[0], w.truth_ned[1], w.truth_ned[2],
                    ))
                    .unwrap_or_default()
            ),
            all.n > 0 && all.total.max <= bounds::MESSAGE_MAX_M,
        );
        let fl = ours.daemon_in(flight).cloned().unwrap_or_default();
        add(
            format!(
                "messages in flight RMS <= {} mm",
                bounds::MESSAGE_RMS_M * 1e3
            ),
            format!("{:.2} mm", fl.total.rms * 1e3),
            fl.n > 0 && fl.total.rms <= bounds::MESSAGE_RMS_M,
        );
        add(
            format!(
                "mean NEES of the sent covariance in [{}, {}]",
                bounds::NEES.0,
                bounds::NEES.1
            ),
            format!(
                "{:.2} (flight), {:.2} (all)",
                ours.nees_flight, ours.nees_all
            ),
            ours.nees_all >= bounds::NEES.0 && ours.nees_all <= bounds::NEES.1,
        );
    }
    if ours.yaw_from_vision {
        let y = ours.autopilot_yaw;
        let what = format!(
            "autopilot yaw vs truth in flight RMS <= {} deg (no compass, our yaw)",
            bounds::YAW_RMS_DEG
        );
        match (&ours.px4_log, &ours.px4_log_error) {
            // PX4, its log read: judged on its one clock, at the instant it placed our
            // samples (the SIH clock's wander in its timesync is the simulator's, not ours
            // nor a flight controller's: px4_log's module doc).
            (Some(l), _) => {
                let a = l.px4_at_placement;
                add(
                    format!("{what}, PX4's log, our samples where PX4 placed them"),
                    format!(
                        "{:.3} deg RMS, mean {:.3}, max {:.2} ({} samples); PX4 placed ours {:+.1} ms from their capture; at its own instant {:.3}, as ATTITUDE arrived {:.3}; ours as sent {:.3}, as PX4 took them in {:.3}",
                        a.rms_deg,
                        a.mean_deg,
                        a.max_deg,
                        a.n,
                        l.placement_ms,
                        l.px4_raw.rms_deg,
                        y.rms_deg,
                        ours.daemon_yaw.rms_deg,
                        l.ours_at_placement.rms_deg
                    ),
                    a.n > 0 && a.rms_deg <= bounds::YAW_RMS_DEG,
                );
                add(
                    format!(
                        "PX4 placed our samples within {} ms of their capture (its log)",
                        bounds::PX4_PLACEMENT_MS
                    ),
                    format!("{:+.1} ms", l.placement_ms),
                    l.placement_ms.abs() <= bounds::PX4_PLACEMENT_MS,
                );
            }
            (None, Some(why)) => add(
                format!("{what}, PX4's log"),
                format!("its log could not be read: {why}"),
                false,
            ),
            // ArduPilot, or a SITL the harness did not start: the yaw as ATTITUDE arrived.
            (None, None) => add(
                what,
                format!(
                    "{:.3} deg RMS, mean {:.3}, max {:.2} ({} samples); ours as sent {:.3} deg RMS",
                    y.rms_deg, y.mean_deg, y.max_deg, y.n, ours.daemon_yaw.rms_deg
                ),
                y.n > 0 && y.rms_deg <= bounds::YAW_RMS_DEG,
            ),
        }
    }
    // Once at the start and once per boot of the autopilot: it forgets the origin.
    add(
        if ours.reboots == 0 {
            "SET_GPS_GLOBAL_ORIGIN sent once".into()
        } else {
            format!(
                "SET_GPS_GLOBAL_ORIGIN sent once per autopilot boot ({})",
                1 + ours.reboots
            )
        },
        format!("{} times", ours.origins_sent),
        ours.origins_sent == 1 + ours.reboots,
    );
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_is_interpolated_and_not_extrapolated() {
        let s = |t_us, z| TruthSample {
            t_us,
            cog_ned: Vector3::new(0.0, 0.0, z),
            light_ned: Vector3::zeros(),
            yaw_ned: 0.0,
            vel_ned: Vector3::zeros(),
        };
        let truth = [s(1_000, 0.0), s(2_000, -1.0), s(500_000, -2.0)];
        assert!((truth_at(&truth, 1_500).unwrap().z + 0.5).abs() < 1e-12);
        assert!(truth_at(&truth, 500).is_none());
        assert!(truth_at(&truth, 600_000).is_none());
        // A gap of half a second: no truth inside it.
        assert!(truth_at(&truth, 100_000).is_none());
    }

    #[test]
    fn statistics_and_the_verdict_follow_the_bounds() {
        let e = [
            Vector3::new(0.003, 0.004, 0.0),
            Vector3::new(-0.003, -0.004, 0.012),
        ];
        let st = ErrorStats::of(&e);
        assert!((st.horizontal.rms - 0.005).abs() < 1e-12);
        assert!((st.down.max - 0.012).abs() < 1e-12);
        assert!((st.down.rms - (0.012f64.powi(2) / 2.0).sqrt()).abs() < 1e-12);
        let flight = |h: f64| FlightSummary {
            simulator: Some(Simulator::ArduPilot),
            feed: Some(Feed::Truth),
            mission_completed: true,
            mission_failure: None,
            frames: 0,
            messages_sent: 10,
            withheld_uncertain: 0,
            withheld_future: 0,
            origins_sent: 1,
            reboots: 0,
            truth_under_floor_m: 0.0,
            daemon: Vec::new(),
            autopilot: vec![(
                "flight (hold + square)".into(),
                ErrorStats::of(&[Vector3::new(h, 0.0, 0.001)]),
            )],
            nees_flight: f64::NAN,
            nees_all: f64::NAN,
            worst: Vec::new(),
            failsafes: Vec::new(),
            reset_counters: vec![0],
            wall_s: 1.0,
            yaw_from_vision: false,
            autopilot_yaw: YawStats::default(),
            daemon_yaw: YawStats::default(),
            px4_log: None,
            px4_log_error: None,
        };
        let base = flight(0.008);
        assert!(verdict(&flight(0.010), Some(&base)).iter().all(|c| c.pass));
        // 1.9x the baseline's horizontal RMS, under 2 cm: the ratio fails.
        let v = verdict(&flight(0.015), Some(&base));
        assert!(!v.iter().find(|c| c.what.contains("baseline")).unwrap().pass);
        let v = verdict(&flight(0.025), None);
        assert!(
            !v.iter()
                .find(|c| c.what.contains("autopilot vs truth"))
                .unwrap()
                .pass
        );
        let mut twice = flight(0.01);
        twice.origins_sent = 2;
        let origin_ok = |f: &FlightSummary| {
            verdict(f, None)
                .iter()
                .find(|c| c.what.contains("ORIGIN"))
                .unwrap()
                .pass
        };
        assert!(!origin_ok(&twice));
        // After a reboot the origin is due again, once.
        twice.reboots = 1;
        assert!(origin_ok(&twice));
        twice.origins_sent = 1;
        assert!(!origin_ok(&twice));
        twice.origins_sent = 3;
        assert!(!origin_ok(&twice));
        // On our yaw the autopilot's heading is judged too; no samples is a failure.
        let mut turn = flight(0.01);
        turn.yaw_from_vision = true;
        let yaw_ok = |f: &FlightSummary| {
            verdict(f, None)
                .iter()
                .find(|c| c.what.contains("yaw"))
                .unwrap()
                .pass
        };
        assert!(!yaw_ok(&turn));
        turn.autopilot_yaw = YawStats::of(&[0.004, -0.006]);
        assert!(yaw_ok(&turn));
        turn.autopilot_yaw = YawStats::of(&[0.02, -0.006]);
        assert!(!yaw_ok(&turn));
        // PX4 with its log: judged there, at the instant it placed our samples, however far
        // off the arrival-stamped figure is; the placement itself is bounded.
        let log = |at: f64, placement_ms: f64| crate::external::px4_log::LogYaw {
            path: "x.ulg".into(),
            placement_ms,
            ours_at_placement: YawStats::of(&[0.001]),
            px4_raw: YawStats::of(&[0.012]),
            px4_at_placement: YawStats::of(&[at, -at]),
        };
        let all_ok = |f: &FlightSummary| verdict(f, None).iter().all(|c| c.pass);
        turn.autopilot_yaw = YawStats::of(&[0.02, -0.006]);
        turn.px4_log = Some(log(0.004, 40.0));
        assert!(all_ok(&turn));
        turn.px4_log = Some(log(0.0088, 40.0));
        assert!(!yaw_ok(&turn));
        turn.px4_log = Some(log(0.004, -101.0));
        assert!(yaw_ok(&turn) && !all_ok(&turn));
        turn.px4_log = None;
        turn.px4_log_error = Some("x.ulg: no vehicle_attitude in flight".into());
        turn.autopilot_yaw = YawStats::of(&[0.004, -0.006]);
        assert!(!yaw_ok(&turn));
    }

    #[test]
    fn the_truth_yaw_is_interpolated_across_the_wrap() {
        let s = |t_us, yaw_ned| TruthSample {
            t_us,
            cog_ned: Vector3::zeros(),
            light_ned: Vector3::zeros(),
            vel_ned: Vector3::zeros(),
            yaw_ned,
        };
        let pi = std::f64::consts::PI;
        let truth = [s(0, pi - 0.1), s(100, -pi + 0.1)];
        let mid = truth_yaw_at(&truth, 50).unwrap();
        assert!((mid.abs() - pi).abs() < 1e-9, "{mid}");
        assert!((truth_yaw_at(&truth, 25).unwrap() - (pi - 0.05)).abs() < 1e-9);
        assert!(truth_yaw_at(&truth, 100).is_none());
    }
}
