//! The messages the page receives, as JSON: `room` (the cameras with their fields of view, the
//! pattern, the covered volume; sent when it changes) and `state` (every camera's tracking, the
//! estimate with its uncertainty ellipsoid, the rays, the track, the link), built from the hub.
//! Rooms coordinates are metres in the room frame (Z up), pixels as `docs/conventions.md`.

use std::sync::atomic::Ordering;

use nalgebra::SymmetricEigen;
use serde::Serialize;

use super::coverage;
use super::hub::{Tracking, UiHub};
use crate::camera::LensModel;
use crate::clock;
use crate::geometry::{NedPoint, Pixel, RoomToNed};

/// Points sampled around the image for a camera's field-of-view outline.
const OUTLINE_POINTS: u32 = 32;

#[derive(Debug, Serialize)]
pub struct RoomCamera {
    pub name: String,
    pub centre: [f64; 3],
    pub axis: [f64; 3],
    /// Unit directions (room frame) through points of the circle inscribed in the image, in
    /// order.
    pub outline: Vec<[f64; 3]>,
}

#[derive(Debug, Serialize)]
pub struct Room {
    pub kind: &'static str,
    pub cameras: Vec<RoomCamera>,
    pub pattern: Vec<[f64; 3]>,
    /// Covered grid points: x, y, z, cameras seeing it.
    pub covered: Vec<[f64; 4]>,
    pub covered_step_m: f64,
    /// Cameras whose pose is still to come.
    pub pending: Vec<String>,
}

#[derive(Debug, Serialize)]
pub struct CameraState {
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub tracking: Tracking,
    pub why: Option<String>,
    pub fps: f64,
    pub detect_ms: f64,
    pub blobs: Vec<[f64; 2]>,
    /// x, y, w, h.
    pub window: Option<[u32; 4]>,
    /// u, v, radius.
    pub statics: Vec<[f64; 3]>,
    pub tracked_at: Option<[f64; 2]>,
    /// Where the current estimate projects.
    pub reprojection: Option<[f64; 2]>,
    pub thumbnail_seq: u64,
    /// Unix time of its last frame, milliseconds (for the page's own latency figure); `None`
    /// before the first.
    pub frame_unix_ms: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct EstimateState {
    pub position: [f64; 3],
    pub sigma: [f64; 3],
    /// The one-sigma ellipsoid's principal axes (room frame, metres).
    pub axes: [[f64; 3]; 3],
    pub cameras: u8,
    pub reset_epoch: u32,
    pub age_ms: f64,
    /// What the newest estimate was measured from: "light", "pose" or "position only"; or
    /// "coasting" when none came for [`COASTING_MS`] (the autopilot is on its own).
    pub mode: &'static str,
}

/// One vehicle of several: its newest estimate (`None` before the first) and its own link.
#[derive(Debug, Serialize)]
pub struct VehicleState {
    pub name: String,
    pub estimate: Option<EstimateState>,
    pub link: Option<LinkState>,
}

/// An estimate older than this, milliseconds, and the view says the vehicle is coasting.
pub const COASTING_MS: f64 = 100.0;

#[derive(Debug, Serialize)]
pub struct RayState {
    pub camera: usize,
    pub origin: [f64; 3],
    pub dir: [f64; 3],
}

#[derive(Debug, Serialize)]
pub struct LinkState {
    pub connected: bool,
    pub autopilot_up: bool,
    pub heartbeat_age_ms: Option<f64>,
    pub sent: u64,
    pub withheld: u64,
    pub withheld_uncertain: u64,
    pub withheld_future: u64,
    pub dropped: u64,
    pub latency_p50_ms: Option<f64>,
    pub latency_p99_ms: Option<f64>,
    /// The autopilot's own position (LOCAL_POSITION_NED) in the room frame, and its age.
    pub autopilot_position: Option<[f64; 3]>,
    pub autopilot_age_ms: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct State {
    pub kind: &'static str,
    pub unix_ms: f64,
    pub cameras: Vec<CameraState>,
    pub estimate: Option<EstimateState>,
    pub rays: Vec<RayState>,
    /// x, y, z, largest sigma.
    pub track: Vec<[f64; 4]>,
    pub link: Option<LinkState>,
    /// With several vehicles, each one (the first's is also `estimate` and `link`).
    pub vehicles: Vec<VehicleState>,
}

fn v3(v: &nalgebra::Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn unix_ms() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64() * 1e3)
        .unwrap_or(0.0)
}

/// The room as the cameras known now see it, and a version that changes with the known poses.
pub fn room(hub: &UiHub) -> (Room, usize) {
    let mut cameras = Vec::new();
    let mut known = Vec::new();
    let mut pending = Vec::new();
    for slot in &hub.cameras {
        let Ok(v) = slot.lock() else { continue };
        let Some(c) = v.camera.clone() else {
            pending.push(v.name.clone());
            continue;
        };
        let (w, h) = (f64::from(c.width), f64::from(c.height));
        // The circle inscribed in the image, about its centre: the edge of what a fisheye
        // sees (the corners of a wide lens lie beyond 180 degrees).
        let (cu, cv, r) = ((w - 1.0) / 2.0, (h - 1.0) / 2.0, 0.48 * w.min(h));
        let outline = (0..OUTLINE_POINTS)
            .filter_map(|i| {
                let a = f64::from(i) / f64::from(OUTLINE_POINTS) * std::f64::consts::TAU;
                let d = c
                    .lens
                    .unproject(&Pixel::new(cu + r * a.cos(), cv + r * a.sin()))?;
                Some(v3(c.pose.dir_to_room(&d).as_vector()))
            })
            .collect();
        cameras.push(RoomCamera {
            name: v.name.clone(),
            centre: v3(&c.pose.centre.0),
            axis: v3(c.pose.optical_axis().as_vector()),
            outline,
        });
        known.push(c);
    }
    let covered = coverage::covered(&known, &hub.pattern, hub.min_parallax_rad);
    let step = coverage::grid(&known, &hub.pattern).map_or(0.0, |g| g.2);
    let version = known.len();
    (
        Room {
            kind: "room",
            cameras,
            pattern: hub.pattern.iter().map(|p| v3(&p.0)).collect(),
            covered: covered
                .iter()
                .map(|c| [c.point.0.x, c.point.0.y, c.point.0.z, f64::from(c.cameras)])
                .collect(),
            covered_step_m: step,
            pending,
        },
        version,
    )
}

/// What the view remembers between two states of one connection (for the frame rates).
#[derive(Debug, Default)]
pub struct Rates {
    last: Vec<(u64, u64, u64)>,
}

/// The state now.
pub fn state(hub: &UiHub, rates: &mut Rates) -> State {
    let now = clock::now_us();
    let unix = unix_ms();
    let est = hub.estimate.lock().ok().and_then(|e| *e);
    let mut cameras = Vec::with_capacity(hub.cameras.len());
    let mut rays = Vec::new();
    rates.last.resize(hub.cameras.len(), (0, 0, 0));
    for (i, slot) in hub.cameras.iter().enumerate() {
        let Ok(v) = slot.lock() else { continue };
        let (f0, d0, t0) = rates.last[i];
        let dt = now.saturating_sub(t0) as f64 * 1e-6;
        let df = v.frames.saturating_sub(f0);
        let fps = if t0 > 0 && dt > 0.0 {
            df as f64 / dt
        } else {
            0.0
        };
        let detect_ms = if df > 0 {
            v.detect_us_sum.saturating_sub(d0) as f64 / df as f64 * 1e-3
        } else {
            0.0
        };
        if t0 == 0 || dt >= 1.0 {
            rates.last[i] = (v.frames, v.detect_us_sum, now);
        }
        for r in &v.rays {
            rays.push(RayState {
                camera: i,
                origin: v3(&r.origin.0),
                dir: v3(r.dir.as_vector()),
            });
        }
        let reprojection = match (&v.camera, &est) {
            (Some(c), Some((e, _))) => c.project_room(&e.position).map(|p| [p.u, p.v]),
            _ => None,
        };
        cameras.push(CameraState {
            name: v.name.clone(),
            width: v.width,
            height: v.height,
            tracking: v.tracking,
            why: v.why.clone(),
            fps,
            detect_ms,
            blobs: v.blobs.iter().map(|p| [p.u, p.v]).collect(),
            window: v.window.map(|r| [r.x, r.y, r.w, r.h]),
            statics: v.statics.iter().map(|(p, r)| [p.u, p.v, *r]).collect(),
            tracked_at: v.tracked_at.map(|p| [p.u, p.v]),
            reprojection,
            thumbnail_seq: v.thumbnail_seq,
            frame_unix_ms: (v.last_frame_us > 0)
                .then(|| unix - now.saturating_sub(v.last_frame_us) as f64 * 1e-3),
        });
    }
    let estimate = est.map(|(e, made)| estimate_state(&e, made, now));
    let track = hub
        .track
        .lock()
        .map(|t| {
            t.iter()
                .map(|p| [p.position.0.x, p.position.0.y, p.position.0.z, p.sigma_m])
                .collect()
        })
        .unwrap_or_default();
    let link = hub
        .link
        .lock()
        .ok()
        .and_then(|l| l.clone())
        .map(|l| link_state(&l, hub.heading_deg, now));
    let vehicles = hub
        .vehicles
        .lock()
        .map(|v| v.clone())
        .unwrap_or_default()
        .into_iter()
        .map(|v| VehicleState {
            estimate: v.estimate.map(|(e, made)| estimate_state(&e, made, now)),
            link: v.link.map(|l| link_state(&l, hub.heading_deg, now)),
            name: v.name,
        })
        .collect();
    State {
        kind: "state",
        unix_ms: unix,
        cameras,
        estimate,
        rays,
        track,
        link,
        vehicles,
    }
}

/// An estimate made at `made` (our clock) as the view shows it at `now`.
fn estimate_state(e: &crate::fusion::OutgoingEstimate, made: u64, now: u64) -> EstimateState {
    let eig = SymmetricEigen::new(e.covariance);
    let axis = |k: usize| {
        let s = eig.eigenvalues[k].max(0.0).sqrt();
        v3(&(eig.eigenvectors.column(k) * s))
    };
    let age_ms = now.saturating_sub(made) as f64 * 1e-3;
    EstimateState {
        position: v3(&e.position.0),
        sigma: v3(&e.covariance.diagonal().map(|v| v.max(0.0).sqrt())),
        axes: [axis(0), axis(1), axis(2)],
        cameras: e.cameras,
        reset_epoch: e.reset_epoch,
        age_ms,
        mode: if age_ms > COASTING_MS {
            "coasting"
        } else {
            e.kind.name()
        },
    }
}

fn link_state(l: &crate::link::LinkStats, heading_deg: f64, now: u64) -> LinkState {
    let hb = l.last_heartbeat_us.load(Ordering::Relaxed);
    let mut lat: Vec<u64> = l
        .recent_latencies
        .lock()
        .map(|v| v.iter().copied().collect())
        .unwrap_or_default();
    lat.sort_unstable();
    let pct = |q: f64| {
        (!lat.is_empty()).then(|| {
            let i = ((lat.len() - 1) as f64 * q).round() as usize;
            lat[i.min(lat.len() - 1)] as f64 * 1e-3
        })
    };
    let local = l.autopilot_local.lock().ok().and_then(|p| *p);
    let room = RoomToNed::new(heading_deg);
    LinkState {
        connected: l.connected.load(Ordering::Relaxed),
        autopilot_up: l.autopilot_up.load(Ordering::Relaxed),
        heartbeat_age_ms: (hb > 0).then(|| now.saturating_sub(hb) as f64 * 1e-3),
        sent: l.sent.load(Ordering::Relaxed),
        withheld: l.withheld.load(Ordering::Relaxed),
        withheld_uncertain: l.withheld_uncertain.load(Ordering::Relaxed),
        withheld_future: l.withheld_future.load(Ordering::Relaxed),
        dropped: l.dropped.load(Ordering::Relaxed),
        latency_p50_ms: pct(0.5),
        latency_p99_ms: pct(0.99),
        autopilot_position: local
            .map(|(p, _)| v3(&room.point_from_ned(&NedPoint::new(p[0], p[1], p[2])).0)),
        autopilot_age_ms: local.map(|(_, t)| now.saturating_sub(t) as f64 * 1e-3),
    }
}
