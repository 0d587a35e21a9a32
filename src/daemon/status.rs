//! The status line every few seconds: per camera, fusion and the link.

use std::sync::atomic::Ordering;

use super::{DaemonStats, CAMERA_SILENT_US};
use crate::clock;
use crate::link::LinkStats;
use crate::pipeline::{CameraStats, FusionStats};

pub(super) fn percentile(v: &mut [u64], p: f64) -> u64 {
    if v.is_empty() {
        return 0;
    }
    v.sort_unstable();
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// What the status line compares with: the counters at the previous line.
#[derive(Default)]
pub(super) struct StatusMemory {
    cameras: Vec<CameraStats>,
    fusion: FusionStats,
    sent: u64,
    /// With several vehicles: each one's estimates sent at the previous line.
    vehicles_sent: Vec<u64>,
    /// With several vehicles: each one's latency p99 over the interval (us), taken by the
    /// daemon's line (which drains every link's) for the vehicles' line.
    vehicles_latency: Vec<u64>,
}

/// Each camera's part of the line ("name: fps, detect time, state", and for a camera on a
/// camera node its node's liveliness and clock), and why cameras gave no ray.
fn camera_parts(st: &DaemonStats, secs: f64, mem: &mut StatusMemory) -> (Vec<String>, Vec<String>) {
    let now = clock::now_us();
    let mut parts = Vec::new();
    let mut why_cameras = Vec::new();
    // The remote cameras' state, their transit times drained for this line.
    let remote: Vec<super::RemoteStatus> = st
        .remote
        .lock()
        .map(|mut r| {
            let copy = r.clone();
            for x in r.iter_mut() {
                x.transit_us.clear();
            }
            copy
        })
        .unwrap_or_default();
    if let Ok(c) = st.cameras.lock() {
        mem.cameras.resize(c.len(), CameraStats::default());
        for (i, cs) in c.iter().enumerate() {
            let s = &cs.stats;
            let before = &mem.cameras[i];
            let fps = s.frames.saturating_sub(before.frames) as f64 / secs;
            let mean = if s.frames > 0 {
                s.detect_us_sum as f64 / s.frames as f64
            } else {
                0.0
            };
            let state = if cs.last_frame_us == 0 {
                "no frames yet".to_string()
            } else if now.saturating_sub(cs.last_frame_us) > CAMERA_SILENT_US {
                format!(
                    "no frames for {:.1} s",
                    now.saturating_sub(cs.last_frame_us) as f64 * 1e-6
                )
            } else if cs.tracked {
                "tracked".to_string()
            } else {
                "lost".to_string()
            };
            let node = match remote.iter().find(|r| r.camera == i) {
                None => String::new(),
                Some(r) => {
                    let mut t = r.transit_us.clone();
                    let transit = if t.is_empty() {
                        String::new()
                    } else {
                        let (p50, p99) = (percentile(&mut t, 0.5), percentile(&mut t, 0.99));
                        format!("; capture -> here p50 {p50} us p99 {p99} us")
                    };
                    let clock = match r.clock {
                        Some(c) => format!(
                            "clock offset {:+.3} ms (rtt {:.2} ms){}",
                            c.offset_us * 1e-3,
                            c.rtt_us * 1e-3,
                            if r.in_sync { "" } else { " OUT OF SYNC" }
                        ),
                        None => "clock not measured".to_string(),
                    };
                    format!(
                        ", node {} ({clock}{transit}; {} refused out of sync, {} in another time base, {} with a capture time far from arrival, {} bad, dropped {} times)",
                        if r.alive { "up" } else { "gone" },
                        r.refused_out_of_sync,
                        r.refused_time_base,
                        r.refused_capture_time,
                        r.bad,
                        r.dropped
                    )
                }
            };
            parts.push(format!(
                "{}: {fps:.1} fps, detect {mean:.0} us (max {}), {state}{node}",
                cs.name, s.detect_us_max
            ));
            if let Some(why) = s.why_no_ray(before) {
                why_cameras.push(format!("{}: {why}", cs.name));
            }
            mem.cameras[i] = s.clone();
        }
    }
    (parts, why_cameras)
}

/// A camera node's line: its cameras, and what it published.
pub(super) fn node_status_line(st: &DaemonStats, secs: f64, mem: &mut StatusMemory) {
    let (parts, why) = camera_parts(st, secs, mem);
    let published = st.published.load(Ordering::Relaxed);
    tracing::info!(
        "{} | published {} ({:.1}/s), {} failed | frames dropped {} | stream: {} bad, {} refused connections, {} frames of other cameras{}",
        parts.join("; "),
        published,
        published.saturating_sub(mem.sent) as f64 / secs,
        st.publish_failed.load(Ordering::Relaxed),
        st.frames_dropped.load(Ordering::Relaxed),
        st.bad_connections.load(Ordering::Relaxed),
        st.refused_connections.load(Ordering::Relaxed),
        st.frames_unknown_camera.load(Ordering::Relaxed),
        if why.is_empty() { String::new() } else { format!(" | {}", why.join("; ")) }
    );
    mem.sent = published;
}

/// The daemon's line. `fleet`: every vehicle's link with `[[vehicles]]` (empty otherwise); the
/// latency percentiles are then over every vehicle's messages, each link's drained here, and
/// each vehicle's own follow on [`fleet_status_line`].
pub(super) fn status_line(
    st: &DaemonStats,
    ls: &LinkStats,
    fleet: &[(String, std::sync::Arc<LinkStats>)],
    secs: f64,
    mem: &mut StatusMemory,
) {
    let (parts, why_cameras) = camera_parts(st, secs, mem);
    let fusion = st.fusion.lock().map(|f| f.clone()).unwrap_or_default();
    let fps = fusion.fixes.saturating_sub(mem.fusion.fixes) as f64 / secs;
    let rejected = fusion.filter_rejected + fusion.rays_rejected;
    // With a constellation, which mode the estimates were in (pose, position only) and how
    // often a group gave none (the autopilot coasting).
    let modes = if fusion.poses + fusion.position_only > 0 {
        let rate = |a: u64, b: u64| a.saturating_sub(b) as f64 / secs;
        format!(
            " [pose {:.1}/s, position only {:.1}/s, none {:.1}/s]",
            rate(fusion.poses, mem.fusion.poses),
            rate(fusion.position_only, mem.fusion.position_only),
            rate(fusion.no_fix, mem.fusion.no_fix)
        )
    } else {
        String::new()
    };
    let drain = |l: &LinkStats| {
        l.latencies
            .lock()
            .map(|mut l| std::mem::take(&mut *l))
            .unwrap_or_default()
    };
    mem.vehicles_latency.clear();
    let mut lat = if fleet.is_empty() {
        drain(ls)
    } else {
        let mut all = Vec::new();
        for (_, l) in fleet {
            let mut mine = drain(l);
            all.extend_from_slice(&mine);
            let p99 = percentile(&mut mine, 0.99);
            mem.vehicles_latency.push(p99);
        }
        all
    };
    let (p50, p99) = (percentile(&mut lat, 0.5), percentile(&mut lat, 0.99));
    let sent = ls.sent.load(Ordering::Relaxed);
    let timesync = ls
        .timesync
        .lock()
        .map(|t| {
            if t.is_synced() {
                format!(
                    "timesync offset {:.3} s rtt {:.1} ms{}",
                    t.offset_ns() * 1e-9,
                    t.last_rtt_ns() as f64 * 1e-6,
                    t.drift_ppm()
                        .map(|d| format!(" drift {d:+.0} ppm"))
                        .unwrap_or_default()
                )
            } else {
                format!("timesync not synced ({} answers)", t.answers)
            }
        })
        .unwrap_or_default();
    tracing::info!(
        "{} | fixes {fps:.1}/s{modes} ({rejected} outliers so far) | link {} autopilot {} {timesync} | sent {sent} dropped {} withheld {} (lost), {} (sigma over max_sigma_m), {} (capture time in the future) | {} without attitude | origin sent {} | latency p50 {p50} us p99 {p99} us | frames dropped {} | stream: {} bad, {} refused connections, {} frames of unknown cameras",
        parts.join("; "),
        if ls.connected.load(Ordering::Relaxed) { "open" } else { "closed" },
        if ls.autopilot_up.load(Ordering::Relaxed) { "up" } else { "down" },
        ls.dropped.load(Ordering::Relaxed),
        ls.withheld.load(Ordering::Relaxed),
        ls.withheld_uncertain.load(Ordering::Relaxed),
        ls.withheld_future.load(Ordering::Relaxed),
        ls.without_attitude.load(Ordering::Relaxed),
        ls.origins_sent.load(Ordering::Relaxed),
        st.frames_dropped.load(Ordering::Relaxed),
        st.bad_connections.load(Ordering::Relaxed),
        st.refused_connections.load(Ordering::Relaxed),
        st.frames_unknown_camera.load(Ordering::Relaxed),
    );
    // Frames came in but nothing went out: say why.
    let frames_in = mem.cameras.iter().any(|c| c.frames > 0);
    if frames_in && sent == mem.sent {
        let mut why = why_cameras;
        if fusion.groups > mem.fusion.groups {
            why.push(format!("fusion: {}", fusion.why_no_estimate(&mem.fusion)));
        } else if fusion.fixes > mem.fusion.fixes {
            why.push("fusion: fixes made; see the link's withheld counts".into());
        }
        if !st.fusion_alive.load(Ordering::Relaxed) {
            why.push("the fusion thread has stopped".into());
        }
        tracing::warn!(
            "no estimate sent in the last {secs:.0} s: {}",
            why.join("; ")
        );
    }
    mem.fusion = fusion;
    mem.sent = sent;
}

/// With several vehicles, a line on each: estimates sent, rays given and withheld (another
/// vehicle's light as likely), and whether its identity is lost (looked for on its pad).
pub(super) fn fleet_status_line(
    st: &DaemonStats,
    links: &[(String, std::sync::Arc<LinkStats>)],
    secs: f64,
    mem: &mut StatusMemory,
) {
    let vehicles = st.vehicles.lock().map(|v| v.clone()).unwrap_or_default();
    mem.vehicles_sent.resize(links.len(), 0);
    let parts: Vec<String> = links
        .iter()
        .enumerate()
        .map(|(i, (name, ls))| {
            let sent = ls.sent.load(Ordering::Relaxed);
            let rate = sent.saturating_sub(mem.vehicles_sent[i]) as f64 / secs;
            mem.vehicles_sent[i] = sent;
            let v = vehicles.get(i);
            let t = v.map(|v| v.tracking.clone()).unwrap_or_default();
            format!(
                "{name}: sent {rate:.1}/s, link {}, latency p99 {} us, rays {} withheld {} unseen {}{}",
                if ls.connected.load(Ordering::Relaxed) {
                    "open"
                } else {
                    "closed"
                },
                mem.vehicles_latency.get(i).copied().unwrap_or(0),
                t.rays,
                t.withheld,
                t.unseen,
                if v.is_some_and(|v| v.identity_lost) {
                    ", IDENTITY LOST: estimates withheld until its light is back on its pad"
                        .to_string()
                } else if t.identity_losses > 0 {
                    format!(
                        ", identity lost {} and given back {} times",
                        t.identity_losses, t.reseated
                    )
                } else {
                    String::new()
                }
            )
        })
        .collect();
    tracing::info!("vehicles | {}", parts.join(" | "));
}
