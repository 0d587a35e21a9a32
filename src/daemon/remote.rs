//! The fusion node's side of camera nodes (issue 16): detections of `source = "zenoh"`
//! cameras in from their Zenoh keys, made into rays by the same [`CameraStage::observe`] a local
//! camera's go through, and handed to the fusion thread like a local camera's observations;
//! each node's liveliness (it is dropped when it goes, taken back when it comes) and its clock
//! offset, measured every 2 s and shown in the status line. With the shared time base a node
//! whose clock is off by more than `zenoh.max_clock_offset_ms`, or not measured yet, has its
//! detections refused; a measurement whose round trip leaves it unclear (the offset's interval
//! `offset ± rtt/2` straddles the bound) changes nothing and is repeated.
//!
//! What a node says about itself is not trusted: a message in another time base than the
//! fusion node's own `zenoh.time_base` is refused (a node cannot opt out of the clock check by
//! saying "source"); a node is in sync only for [`CLOCK_MAX_AGE`] after its last measurement
//! within the bound (a node whose clock stops answering is refused then, and taken back when
//! it answers within the bound again); and with the shared time base a capture time outside
//! [`CAPTURE_MAX_AGE_US`] before or the clock bound after the arrival is refused. Each refusal
//! is counted in the status line.

use std::sync::atomic::Ordering;
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::watch;

use super::DaemonStats;
use crate::clock;
use crate::fusion::Observation;
use crate::net::{self, BlobsMessage, TimeBase};
use crate::pipeline::CameraStage;
use crate::ui::UiHub;

/// How often each node's clock is measured.
const CLOCK_EVERY: Duration = Duration::from_secs(2);
/// How long a clock query waits for its answer.
const CLOCK_TIMEOUT: Duration = Duration::from_millis(500);
/// Queries per measurement while the answers prove nothing against the bound.
const CLOCK_TRIES: usize = 3;
/// The pause between such queries.
const CLOCK_RETRY: Duration = Duration::from_millis(50);
/// A node counts as in sync this long after its last measurement within the bound: three
/// measurements' time, so one or two lost answers do not refuse it, a stopped clock does.
pub const CLOCK_MAX_AGE: Duration = Duration::from_secs(6);
/// A capture time older than this at arrival is refused (with the shared time base): nothing
/// that old is of use to the fusion, and a node that claims it lies or is out of step.
pub const CAPTURE_MAX_AGE_US: u64 = 1_000_000;
/// Beyond the clock bound, how far in the future of the arrival a capture time may be.
const CAPTURE_FUTURE_SLACK_US: u64 = 1_000;

/// One remote camera's state for the status line.
#[derive(Debug, Clone, Default)]
pub struct RemoteStatus {
    /// Index of the camera in the config.
    pub camera: usize,
    pub name: String,
    /// Its node's liveliness token is declared.
    pub alive: bool,
    /// The last clock measurement: offset (node minus us) and round trip, microseconds.
    pub clock: Option<net::ClockSample>,
    /// The last measurement is within `zenoh.max_clock_offset_ms`.
    pub in_sync: bool,
    /// When (our clock, us) a measurement last found it within the bound; 0 never.
    pub in_sync_at_us: u64,
    /// Messages that did not decode, or named another camera's id.
    pub bad: u64,
    /// Detections refused because the node's clock was out of sync (or not measured yet, or
    /// not measured within [`CLOCK_MAX_AGE`]).
    pub refused_out_of_sync: u64,
    /// Messages refused for a time base other than the fusion node's own.
    pub refused_time_base: u64,
    /// Detections refused for a capture time too far from their arrival.
    pub refused_capture_time: u64,
    /// Times the node's token went away.
    pub dropped: u64,
    /// With the shared time base: capture (on the node) to arrival here, microseconds, since the
    /// last status line (for the status line's percentiles; at most 100 000 kept).
    pub transit_us: Vec<u64>,
}

/// Runs the remote cameras until shutdown: the subscriber, and the liveliness and clock watch.
pub(super) async fn run(
    session: zenoh::Session,
    zenoh: crate::net::ZenohSettings,
    stages: Vec<CameraStage>,
    obs: SyncSender<Observation>,
    stats: Arc<DaemonStats>,
    hub: Option<Arc<UiHub>>,
    mut shutdown: watch::Receiver<bool>,
) {
    let rig = zenoh.rig.clone();
    let max_offset_us = zenoh.max_clock_offset_ms * 1e3;
    let time_base = TimeBase::from(zenoh.time_base);
    let alive = match session
        .liveliness()
        .declare_subscriber(format!("fisheye-mocap/{rig}/*/alive"))
        .history(true)
        .await
    {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("zenoh: cannot watch the camera nodes' liveliness: {e}");
            return;
        }
    };
    // The clock queries run beside the detections, never in their way: a query's round trip
    // (0.2-2 ms here, up to CLOCK_TIMEOUT) awaited where the detections were taken held up
    // every camera's messages behind it, once per camera every CLOCK_EVERY.
    let names: Vec<String> = stages.iter().map(|s| s.name.clone()).collect();
    let watch = tokio::spawn(watch_nodes(
        session.clone(),
        rig.clone(),
        names,
        alive,
        stats.clone(),
        max_offset_us,
        shutdown.clone(),
    ));
    // Each message is handled where Zenoh delivers it (its receiving task): decoding, the ray
    // and the hand-over to the fusion thread take tens of microseconds and never wait (the
    // fusion queue is try_send), and a hop through a channel into a task of ours cost 100-200
    // us at the median here (BENCHMARKS.md). One lock per camera: two nodes' messages may
    // arrive on two of Zenoh's threads at once.
    let stages: Vec<(String, Mutex<CameraStage>)> = stages
        .into_iter()
        .map(|s| (s.name.clone(), Mutex::new(s)))
        .collect();
    let (rig_cb, stats_cb) = (rig.clone(), stats.clone());
    let blobs = match session
        .declare_subscriber(format!("fisheye-mocap/{rig}/*/blobs"))
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            receive(
                &RemoteReceiver {
                    rig: &rig_cb,
                    time_base,
                    max_offset_us,
                    stages: &stages,
                    obs: &obs,
                    stats: &stats_cb,
                    hub: hub.as_deref(),
                },
                sample.key_expr().as_str(),
                &bytes,
                clock::now_us(),
            );
        })
        .await
    {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("zenoh: cannot subscribe to the camera nodes: {e}");
            watch.abort();
            return;
        }
    };
    let _ = shutdown.changed().await;
    drop(blobs);
    watch.abort();
}

/// The nodes' liveliness and clocks until shutdown: a node's token coming or going, and each
/// live node's clock measured when it comes and every [`CLOCK_EVERY`], each query in a task of
/// its own.
async fn watch_nodes(
    session: zenoh::Session,
    rig: String,
    names: Vec<String>,
    alive: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    stats: Arc<DaemonStats>,
    max_offset_us: f64,
    mut shutdown: watch::Receiver<bool>,
) {
    let spawn_measure = |name: &str| {
        let (session, rig, name, stats) = (
            session.clone(),
            rig.clone(),
            name.to_string(),
            stats.clone(),
        );
        tokio::spawn(async move { measure(&session, &rig, &name, &stats, max_offset_us).await });
    };
    let mut tick = tokio::time::interval(CLOCK_EVERY);
    loop {
        tokio::select! {
            s = alive.recv_async() => {
                let Ok(sample) = s else { return };
                let key = sample.key_expr().as_str();
                let Some(name) = net::camera_of_key(&rig, key) else { continue };
                let up = sample.kind() == zenoh::sample::SampleKind::Put;
                let known = with_remote(&stats, name, |r| {
                    if r.alive && !up {
                        r.dropped += 1;
                    }
                    r.alive = up;
                    if !up {
                        r.in_sync = false;
                        r.in_sync_at_us = 0;
                        r.clock = None;
                    }
                });
                if !known {
                    tracing::warn!(camera = %name, "a camera node for a camera the config does not have (or not with source = \"zenoh\")");
                } else if up {
                    tracing::info!(camera = %name, "camera node up");
                    spawn_measure(name);
                } else {
                    tracing::warn!(camera = %name, "camera node gone: its camera is dropped until it comes back");
                }
            }
            _ = tick.tick() => {
                for name in &names {
                    let alive = stats.remote.lock().map(|r| r.iter().any(|x| &x.name == name && x.alive)).unwrap_or(false);
                    if alive {
                        spawn_measure(name);
                    }
                }
            }
            _ = shutdown.changed() => return,
        }
    }
}

/// Applies `f` to camera `name`'s remote status; false if there is none.
fn with_remote(stats: &DaemonStats, name: &str, f: impl FnOnce(&mut RemoteStatus)) -> bool {
    let Ok(mut r) = stats.remote.lock() else {
        return false;
    };
    match r.iter_mut().find(|x| x.name == name) {
        Some(x) => {
            f(x);
            true
        }
        None => false,
    }
}

/// Measures camera `name`'s node's clock and judges it against the bound. A sample that proves
/// nothing either way (its round trip straddles the bound) is tried again, up to
/// [`CLOCK_TRIES`] times, and only the last such sample counts as out of sync: one reply held
/// up by the scheduler refused a node's detections for the 2 s to the next measurement (239
/// messages of three cameras in one run of `cargo bench --bench distributed`).
async fn measure(
    session: &zenoh::Session,
    rig: &str,
    name: &str,
    stats: &DaemonStats,
    max_offset_us: f64,
) {
    for attempt in 0..CLOCK_TRIES {
        if attempt > 0 {
            tokio::time::sleep(CLOCK_RETRY).await;
        }
        let Some(s) = net::measure_clock(session, rig, name, CLOCK_TIMEOUT).await else {
            continue;
        };
        let mut conclusive = false;
        with_remote(stats, name, |r| {
            // A query that was out when the node went does not speak for it.
            if !r.alive {
                conclusive = true;
                return;
            }
            r.clock = Some(s);
            // The last try decides on the safe side: in sync only when proven.
            let last = attempt + 1 == CLOCK_TRIES;
            let Some(in_sync) = s.within(max_offset_us).or(last.then_some(false)) else {
                return;
            };
            conclusive = true;
            let was = r.in_sync;
            r.in_sync = in_sync;
            if in_sync {
                r.in_sync_at_us = clock::now_us();
            }
            if was && !in_sync {
                tracing::warn!(camera = %name, offset_ms = s.offset_us * 1e-3, rtt_ms = s.rtt_us * 1e-3, "camera node's clock out of sync: its detections are refused");
            } else if !was && in_sync {
                tracing::info!(camera = %name, offset_ms = s.offset_us * 1e-3, rtt_ms = s.rtt_us * 1e-3, "camera node's clock in sync");
            }
        });
        if conclusive {
            return;
        }
    }
}

/// What [`receive`] needs: the rig, the fusion node's own time base and clock bound, the
/// cameras' stages, the fusion thread's queue, the counters.
pub struct RemoteReceiver<'a> {
    pub rig: &'a str,
    pub time_base: TimeBase,
    pub max_offset_us: f64,
    pub stages: &'a [(String, Mutex<CameraStage>)],
    pub obs: &'a SyncSender<Observation>,
    pub stats: &'a DaemonStats,
    /// The live view, shown each remote camera's detections and rays.
    pub hub: Option<&'a UiHub>,
}

/// Whether a node's clock may be trusted at `now_us`: measured within the bound no longer than
/// [`CLOCK_MAX_AGE`] ago.
fn trusted(r: &RemoteStatus, now_us: u64) -> bool {
    r.in_sync
        && r.in_sync_at_us > 0
        && now_us.saturating_sub(r.in_sync_at_us) <= CLOCK_MAX_AGE.as_micros() as u64
}

/// Whether a capture time (on our clock) is within what its arrival at `now_us` allows.
fn capture_in_window(capture_us: u64, now_us: u64, max_offset_us: f64) -> bool {
    let future = (max_offset_us.max(0.0) as u64).saturating_add(CAPTURE_FUTURE_SLACK_US);
    capture_us >= now_us.saturating_sub(CAPTURE_MAX_AGE_US)
        && capture_us <= now_us.saturating_add(future)
}

/// One message, arrived at `now_us`: decoded, checked, made into an observation for the
/// fusion thread. Anything from the wire is taken: a bad message is counted, never a panic.
pub fn receive(rx: &RemoteReceiver, key: &str, bytes: &[u8], now_us: u64) {
    let stats = rx.stats;
    let Some(name) = net::camera_of_key(rx.rig, key) else {
        return;
    };
    let Some(slot) = rx.stages.iter().find(|s| s.0 == name) else {
        return;
    };
    // A panic elsewhere while the lock was held must not silence this camera for good.
    let mut stage = slot
        .1
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let msg = match BlobsMessage::decode(bytes) {
        Ok(m) if m.detections.camera_id == stage.id => m,
        Ok(m) => {
            with_remote(stats, name, |r| r.bad += 1);
            tracing::debug!(camera = %name, id = m.detections.camera_id, "a message with another camera's id");
            return;
        }
        Err(e) => {
            // Logged for a camera's first bad message, counted after.
            let mut first = false;
            with_remote(stats, name, |r| {
                first = r.bad == 0;
                r.bad += 1;
            });
            if first {
                tracing::warn!(camera = %name, "a message refused: {e}");
            }
            return;
        }
    };
    if msg.time_base != rx.time_base {
        let mut first = false;
        with_remote(stats, name, |r| {
            first = r.refused_time_base == 0;
            r.refused_time_base += 1;
        });
        if first {
            tracing::warn!(camera = %name, theirs = ?msg.time_base, ours = ?rx.time_base, "a camera node in another time base than zenoh.time_base: its messages are refused");
        }
        return;
    }
    let mut d = msg.detections;
    if msg.time_base == TimeBase::Shared {
        let mut in_sync = false;
        with_remote(stats, name, |r| {
            in_sync = trusted(r, now_us);
            if !in_sync {
                r.refused_out_of_sync += 1;
            }
        });
        if !in_sync {
            return;
        }
        d.capture_us = net::from_shared(d.capture_us);
        if !capture_in_window(d.capture_us, now_us, rx.max_offset_us) {
            let mut first = false;
            with_remote(stats, name, |r| {
                first = r.refused_capture_time == 0;
                r.refused_capture_time += 1;
            });
            if first {
                tracing::warn!(camera = %name, age_us = now_us as i128 - d.capture_us as i128, "a capture time too far from its arrival: refused");
            }
            return;
        }
    }
    let transit = (msg.time_base == TimeBase::Shared).then(|| now_us.saturating_sub(d.capture_us));
    let o = stage.observe(&d, now_us);
    let tracked = o.ray.is_some() || !o.lights.is_empty();
    if let Some(hub) = rx.hub {
        hub.camera_detections(&stage, &d, &o, now_us);
    }
    if let Err(TrySendError::Full(_)) = rx.obs.try_send(o) {
        stats.observations_dropped.fetch_add(1, Ordering::Relaxed);
    }
    if let Some(t) = transit {
        with_remote(stats, name, |r| {
            if r.transit_us.len() < 100_000 {
                r.transit_us.push(t);
            }
        });
    }
    stats.camera_processed(&stage, tracked, now_us);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clock_measured_too_long_ago_is_not_trusted() {
        let mut r = RemoteStatus {
            in_sync: true,
            in_sync_at_us: 10_000_000,
            ..RemoteStatus::default()
        };
        assert!(trusted(&r, 10_000_000));
        assert!(trusted(&r, 16_000_000));
        assert!(!trusted(&r, 16_000_001), "a stopped clock stays trusted");
        r.in_sync_at_us = 0;
        assert!(!trusted(&r, 1), "never measured");
        r.in_sync_at_us = 10_000_000;
        r.in_sync = false;
        assert!(!trusted(&r, 10_000_000));
    }

    #[test]
    fn a_capture_time_far_from_its_arrival_is_refused() {
        let now = 50_000_000;
        let bound = 2_000.0;
        assert!(capture_in_window(now, now, bound));
        assert!(capture_in_window(now - CAPTURE_MAX_AGE_US, now, bound));
        assert!(!capture_in_window(now - CAPTURE_MAX_AGE_US - 1, now, bound));
        assert!(capture_in_window(now + 3_000, now, bound));
        assert!(!capture_in_window(now + 3_001, now, bound));
        assert!(!capture_in_window(u64::MAX, now, bound));
        assert!(!capture_in_window(0, now, bound));
        // Near the ends of the clock: no overflow.
        assert!(capture_in_window(5, 5, f64::INFINITY));
        assert!(capture_in_window(u64::MAX, u64::MAX, bound));
    }
}
