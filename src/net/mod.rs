//! Cameras on several hosts (issue 16): camera nodes publish each frame's detections over
//! Zenoh (the Eclipse Zenoh protocol: pub/sub and queries, peer to peer, no broker) to one
//! fusion node.
//!
//! Keys, for a rig `<rig>` and a camera `<camera>` (its name in the config):
//!
//! * `fisheye-mocap/<rig>/<camera>/blobs`: one [`wire::BlobsMessage`] per frame;
//! * `fisheye-mocap/<rig>/<camera>/alive`: a liveliness token while the node runs (the fusion
//!   node sees it come and go);
//! * `fisheye-mocap/<rig>/<camera>/clock`: a queryable answering the node's CLOCK_REALTIME, by
//!   which the fusion node measures the node's clock offset (the NTP estimate: the reply's
//!   time against the midpoint of the query's departure and the reply's arrival).
//!
//! Files: `settings.rs` (`[zenoh]`), `wire.rs` (the encoding, `docs/wire.md`).

pub mod settings;
pub mod wire;

use std::time::Duration;

use zenoh::Wait;

pub use settings::{TimeBaseSetting, TlsSettings, ZenohSettings, ZenohSettingsError};
pub use wire::{BlobsMessage, TimeBase, WireError};

use crate::clock;
use crate::pipeline::Detections;

/// Why a Zenoh step failed.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("{field}: {source}")]
    Settings {
        field: &'static str,
        #[source]
        source: ZenohSettingsError,
    },
    #[error("zenoh: {what}: {message}")]
    Zenoh { what: &'static str, message: String },
}

fn zerr(what: &'static str) -> impl FnOnce(zenoh::Error) -> NetError {
    move |e| NetError::Zenoh {
        what,
        message: e.to_string(),
    }
}

/// The key of a camera's detections.
pub fn blobs_key(rig: &str, camera: &str) -> String {
    format!("fisheye-mocap/{rig}/{camera}/blobs")
}

/// The key of a camera node's liveliness token for a camera.
pub fn alive_key(rig: &str, camera: &str) -> String {
    format!("fisheye-mocap/{rig}/{camera}/alive")
}

/// The key of a camera's clock queryable.
pub fn clock_key(rig: &str, camera: &str) -> String {
    format!("fisheye-mocap/{rig}/{camera}/clock")
}

/// The camera named by a key `fisheye-mocap/<rig>/<camera>/<what>`.
pub fn camera_of_key<'k>(rig: &str, key: &'k str) -> Option<&'k str> {
    let rest = key.strip_prefix("fisheye-mocap/")?.strip_prefix(rig)?;
    let rest = rest.strip_prefix('/')?;
    let (camera, _) = rest.split_once('/')?;
    Some(camera)
}

/// Opens the session `[zenoh]` describes, after checking it: the fusion node's (`listen`
/// true), or a camera node's (it only connects).
pub async fn open(settings: &ZenohSettings, listen: bool) -> Result<zenoh::Session, NetError> {
    settings.validate().map_err(|source| NetError::Settings {
        field: source.field(),
        source,
    })?;
    let config = settings.zenoh_config(listen).map_err(zerr("config"))?;
    zenoh::open(config)
        .await
        .map_err(zerr("opening the session"))
}

/// What a camera node declares for one camera: the publisher of its detections, its liveliness
/// token and its clock queryable (all undeclared when dropped).
pub struct CameraPublisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    time_base: TimeBase,
    _alive: zenoh::liveliness::LivelinessToken,
    _clock: zenoh::query::Queryable<()>,
}

/// A clock reply: the version byte, then CLOCK_REALTIME in microseconds (i64, little-endian).
const CLOCK_REPLY_LEN: usize = 9;

impl CameraPublisher {
    /// Declares camera `camera`'s keys on `session`.
    pub async fn declare(
        session: &zenoh::Session,
        rig: &str,
        camera: &str,
        time_base: TimeBase,
    ) -> Result<CameraPublisher, NetError> {
        // Newest first: a frame that cannot be sent now is dropped, never queued behind.
        let publisher = session
            .declare_publisher(blobs_key(rig, camera))
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .express(true)
            .await
            .map_err(zerr("declaring the publisher"))?;
        let alive = session
            .liveliness()
            .declare_token(alive_key(rig, camera))
            .await
            .map_err(zerr("declaring the liveliness token"))?;
        let clock = session
            .declare_queryable(clock_key(rig, camera))
            .callback(|q| {
                let mut b = Vec::with_capacity(CLOCK_REPLY_LEN);
                b.push(wire::VERSION);
                b.extend_from_slice(&clock::realtime_us().to_le_bytes());
                if let Err(e) = q.reply(q.key_expr().clone(), b).wait() {
                    tracing::debug!("clock reply: {e}");
                }
            })
            .await
            .map_err(zerr("declaring the clock queryable"))?;
        Ok(CameraPublisher {
            publisher,
            time_base,
            _alive: alive,
            _clock: clock,
        })
    }

    /// Publishes one frame's detections (from the camera's thread: it never waits for the
    /// network). With the shared time base the capture time, on this host's CLOCK_MONOTONIC,
    /// goes out on CLOCK_REALTIME.
    pub fn publish(&self, d: &Detections) -> Result<(), NetError> {
        let capture_us = match self.time_base {
            TimeBase::Shared => to_shared(d.capture_us),
            TimeBase::Source => d.capture_us,
        };
        self.publisher
            .put(wire::encode(self.time_base, d, capture_us))
            .wait()
            .map_err(zerr("publishing"))
    }
}

/// A capture time of this host's clock on the shared clock.
pub fn to_shared(local_us: u64) -> u64 {
    shift_us(local_us, clock::realtime_offset_us())
}

impl From<TimeBaseSetting> for TimeBase {
    fn from(s: TimeBaseSetting) -> TimeBase {
        match s {
            TimeBaseSetting::Shared => TimeBase::Shared,
            TimeBaseSetting::Source => TimeBase::Source,
        }
    }
}

/// A capture time of the shared clock on this host's clock. The time comes from the wire, so
/// any u64 is taken: it saturates at 0 and `u64::MAX` instead of overflowing (a time of 2^63 or
/// more wrapped negative, and `- offset` then panicked in a debug build inside Zenoh's
/// callback, with the camera's lock held).
pub fn from_shared(shared_us: u64) -> u64 {
    shift_us(shared_us, clock::realtime_offset_us().saturating_neg())
}

/// `t_us + by_us`, saturating at both ends of u64.
pub fn shift_us(t_us: u64, by_us: i64) -> u64 {
    let sum = i128::from(t_us) + i128::from(by_us);
    u64::try_from(sum.max(0)).unwrap_or(u64::MAX)
}

/// One measurement of a node's clock against ours.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockSample {
    /// The node's CLOCK_REALTIME minus ours, microseconds.
    pub offset_us: f64,
    /// The query's round trip, microseconds (the offset is good to half of it).
    pub rtt_us: f64,
}

impl ClockSample {
    /// What this sample proves of the node against `bound_us`: the true offset lies within
    /// `offset ± rtt/2`, so the node is in step (`Some(true)`) when all of that interval is
    /// within the bound, out of step (`Some(false)`) when all of it is beyond, and the sample
    /// says nothing (`None`) when the interval straddles the bound: a reply delayed by
    /// scheduling is no evidence that the clock moved.
    pub fn within(&self, bound_us: f64) -> Option<bool> {
        let (o, half) = (self.offset_us.abs(), self.rtt_us.max(0.0) / 2.0);
        if !(o.is_finite() && half.is_finite()) {
            None
        } else if o + half <= bound_us {
            Some(true)
        } else if o - half > bound_us {
            Some(false)
        } else {
            None
        }
    }
}

/// The offset from the query's departure `t0`, the node's time `remote` and the reply's
/// arrival `t1` (all CLOCK_REALTIME, microseconds): the NTP estimate.
pub fn clock_offset(t0_us: i64, remote_us: i64, t1_us: i64) -> ClockSample {
    ClockSample {
        offset_us: remote_us as f64 - (t0_us as f64 + t1_us as f64) / 2.0,
        rtt_us: (t1_us - t0_us) as f64,
    }
}

/// Asks camera `camera`'s node for its clock; `None` without an answer within `timeout`.
pub async fn measure_clock(
    session: &zenoh::Session,
    rig: &str,
    camera: &str,
    timeout: Duration,
) -> Option<ClockSample> {
    let t0 = clock::realtime_us();
    let replies = session
        .get(clock_key(rig, camera))
        .timeout(timeout)
        .await
        .ok()?;
    while let Ok(reply) = replies.recv_async().await {
        let t1 = clock::realtime_us();
        let Ok(sample) = reply.result() else { continue };
        let b = sample.payload().to_bytes();
        if b.len() != CLOCK_REPLY_LEN || b[0] != wire::VERSION {
            continue;
        }
        let mut r = [0u8; 8];
        r.copy_from_slice(&b[1..9]);
        return Some(clock_offset(t0, i64::from_le_bytes(r), t1));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_name_the_rig_and_the_camera() {
        let k = blobs_key("lab", "north");
        assert_eq!(k, "fisheye-mocap/lab/north/blobs");
        assert_eq!(camera_of_key("lab", &k), Some("north"));
        assert_eq!(camera_of_key("lab", &alive_key("lab", "n-2")), Some("n-2"));
        assert_eq!(camera_of_key("other", &k), None);
        assert_eq!(camera_of_key("la", &k), None);
        assert_eq!(camera_of_key("lab", "fisheye-mocap/lab/north"), None);
    }

    #[test]
    fn the_clock_offset_is_the_ntp_midpoint_estimate() {
        // The node is 250 us ahead; the query takes 40 us out and 60 us back.
        let s = clock_offset(1_000_000, 1_000_040 + 250, 1_000_100);
        assert_eq!(s.rtt_us, 100.0);
        assert!((s.offset_us - 240.0).abs() < 1e-9, "{s:?}");
    }

    #[test]
    fn a_sample_proves_a_bound_only_when_its_whole_interval_is_on_one_side() {
        let s = |offset_us, rtt_us| ClockSample { offset_us, rtt_us };
        assert_eq!(s(300.0, 400.0).within(2000.0), Some(true));
        assert_eq!(s(-1900.0, 200.0).within(2000.0), Some(true));
        // A slow reply: the offset may be anywhere in +-3 ms.
        assert_eq!(s(300.0, 6000.0).within(2000.0), None);
        assert_eq!(s(2100.0, 400.0).within(2000.0), None);
        // Out of step whatever the round trip's split.
        assert_eq!(s(-5000.0, 4000.0).within(2000.0), Some(false));
        assert_eq!(s(2300.0, 400.0).within(2000.0), Some(false));
        assert_eq!(s(f64::NAN, 400.0).within(2000.0), None);
    }

    #[test]
    fn shared_time_round_trips_on_one_host() {
        let t = clock::now_us();
        let back = from_shared(to_shared(t));
        assert!(back.abs_diff(t) < 50, "{t} {back}");
    }
}
