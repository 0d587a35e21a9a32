//! The fusion node's side of camera nodes (issue 16): detections of `source = "zenoh"`
//! cameras in from their Zenoh keys, made into rays by the same [`CameraStage::observe`] a local
//! camera's go through, and handed to the fusion thread like a local camera's observations;
//! each node's liveliness (it is dropped when it goes, taken back when it comes) and its clock
//! offset, measured every 2 s and shown in the status line. With the shared time base a node
//! whose clock is off by more than `zenoh.max_clock_offset_ms`, or not measured yet, has its
//! detections refused.

use std::sync::atomic::Ordering;
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::watch;

use super::DaemonStats;
use crate::clock;
use crate::fusion::Observation;
use crate::net::{self, BlobsMessage, TimeBase};
use crate::pipeline::CameraStage;

/// How often each node's clock is measured.
const CLOCK_EVERY: Duration = Duration::from_secs(2);
/// How long a clock query waits for its answer.
const CLOCK_TIMEOUT: Duration = Duration::from_millis(500);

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
    /// Messages that did not decode, or named another camera's id.
    pub bad: u64,
    /// Detections refused because the node's clock was out of sync (or not measured yet).
    pub refused_out_of_sync: u64,
    /// Times the node's token went away.
    pub dropped: u64,
    /// With the shared time base: capture (on the node) to arrival here, microseconds, since the
    /// last status line (for the status line's percentiles; at most 100 000 kept).
    pub transit_us: Vec<u64>,
}

/// Runs the remote cameras until shutdown: the subscriber, and the liveliness and clock watch.
pub(super) async fn run(
    session: zenoh::Session,
    rig: String,
    mut stages: Vec<CameraStage>,
    obs: SyncSender<Observation>,
    stats: Arc<DaemonStats>,
    max_offset_us: f64,
    mut shutdown: watch::Receiver<bool>,
) {
    let blobs = match session
        .declare_subscriber(format!("fisheye-mocap/{rig}/*/blobs"))
        .await
    {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("zenoh: cannot subscribe to the camera nodes: {e}");
            return;
        }
    };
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
    let names: Vec<String> = stages.iter().map(|s| s.name.clone()).collect();
    let mut tick = tokio::time::interval(CLOCK_EVERY);
    loop {
        tokio::select! {
            s = blobs.recv_async() => {
                let Ok(sample) = s else { return };
                let key = sample.key_expr().as_str().to_string();
                let bytes = sample.payload().to_bytes();
                receive(&rig, &key, &bytes, &mut stages, &obs, &stats);
            }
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
                        r.clock = None;
                    }
                });
                if !known {
                    tracing::warn!(camera = %name, "a camera node for a camera the config does not have (or not with source = \"zenoh\")");
                } else if up {
                    tracing::info!(camera = %name, "camera node up");
                    measure(&session, &rig, name, &stats, max_offset_us).await;
                } else {
                    tracing::warn!(camera = %name, "camera node gone: its camera is dropped until it comes back");
                }
            }
            _ = tick.tick() => {
                for name in &names {
                    let alive = stats.remote.lock().map(|r| r.iter().any(|x| &x.name == name && x.alive)).unwrap_or(false);
                    if alive {
                        measure(&session, &rig, name, &stats, max_offset_us).await;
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

async fn measure(
    session: &zenoh::Session,
    rig: &str,
    name: &str,
    stats: &DaemonStats,
    max_offset_us: f64,
) {
    let sample = net::measure_clock(session, rig, name, CLOCK_TIMEOUT).await;
    with_remote(stats, name, |r| {
        let Some(s) = sample else { return };
        let was = r.in_sync;
        r.clock = Some(s);
        r.in_sync = s.offset_us.abs() + s.rtt_us / 2.0 <= max_offset_us;
        if was && !r.in_sync {
            tracing::warn!(camera = %name, offset_ms = s.offset_us * 1e-3, rtt_ms = s.rtt_us * 1e-3, "camera node's clock out of sync: its detections are refused");
        } else if !was && r.in_sync {
            tracing::info!(camera = %name, offset_ms = s.offset_us * 1e-3, rtt_ms = s.rtt_us * 1e-3, "camera node's clock in sync");
        }
    });
}

/// One message: decoded, checked, made into an observation for the fusion thread.
fn receive(
    rig: &str,
    key: &str,
    bytes: &[u8],
    stages: &mut [CameraStage],
    obs: &SyncSender<Observation>,
    stats: &DaemonStats,
) {
    let Some(name) = net::camera_of_key(rig, key) else {
        return;
    };
    let Some(stage) = stages.iter_mut().find(|s| s.name == name) else {
        return;
    };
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
    let mut d = msg.detections;
    if msg.time_base == TimeBase::Shared {
        let mut in_sync = false;
        with_remote(stats, name, |r| {
            in_sync = r.in_sync;
            if !in_sync {
                r.refused_out_of_sync += 1;
            }
        });
        if !in_sync {
            return;
        }
        d.capture_us = net::from_shared(d.capture_us);
    }
    let now = clock::now_us();
    let transit = (msg.time_base == TimeBase::Shared).then(|| now.saturating_sub(d.capture_us));
    let o = stage.observe(&d, now);
    let tracked = o.ray.is_some() || !o.lights.is_empty();
    if let Err(TrySendError::Full(_)) = obs.try_send(o) {
        stats.observations_dropped.fetch_add(1, Ordering::Relaxed);
    }
    if let Some(t) = transit {
        with_remote(stats, name, |r| {
            if r.transit_us.len() < 100_000 {
                r.transit_us.push(t);
            }
        });
    }
    stats.camera_processed(stage, tracked, now);
}
