//! The link's reader: what the daemon does with each message the autopilot sends. It answers
//! TIMESYNC requests at once (MAVLink's TIMESYNC protocol, mavlink.io/en/services/timesync),
//! keeps the autopilot's HEARTBEAT (its appearance, a reboot, its going away) and ATTITUDE (for
//! the lever arm), and our own TIMESYNC answers for the clock offset.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use mavlink::{AsyncMavConnection, MavHeader};

use super::messages::{self, Attitude};
use super::settings::TimestampSource;
use super::task::{header, LinkStats, ORIGIN_SETTLE_US};
use crate::clock;
use crate::fusion::external_attitude::{AttitudeFeed, AttitudeSample};
use crate::geometry::RoomToNed;

/// Heartbeat silence after which the autopilot counts as gone, microseconds.
pub(super) const AUTOPILOT_GONE_US: u64 = 3_000_000;

/// What the reader remembers between messages.
#[derive(Debug, Default)]
pub struct ReaderState {
    /// This connection's last heartbeat: the first one on a connection counts as (re)appearing.
    last_heartbeat: Option<u64>,
    /// Where each ATTITUDE goes for the fuser (a constellation's position-only fixes), with
    /// the clock its capture times are on and the room's heading.
    pub feed: Option<AttitudeFeedTarget>,
}

/// The fuser's [`AttitudeFeed`] and how to put an ATTITUDE on the capture clock.
#[derive(Debug, Clone)]
pub struct AttitudeFeedTarget {
    pub feed: Arc<AttitudeFeed>,
    pub timestamps: TimestampSource,
    pub room: RoomToNed,
}

impl ReaderState {
    /// A reader that puts each ATTITUDE in `feed` too.
    pub fn with_feed(feed: Option<AttitudeFeedTarget>) -> Self {
        Self {
            feed,
            ..Self::default()
        }
    }
}

impl AttitudeFeedTarget {
    /// `a` on the capture clock: with source stamps its own time (the source shares the
    /// autopilot's clock), with timesync its time mapped through our TIMESYNC offset (none
    /// before the offset is known).
    fn push(
        &self,
        a: &mavlink::dialects::common::ATTITUDE_DATA,
        att: &Attitude,
        stats: &LinkStats,
    ) {
        let boot_us = u64::from(a.time_boot_ms) * 1000;
        let t_us = match self.timestamps {
            TimestampSource::Source => Some(boot_us),
            TimestampSource::Timesync => stats
                .timesync
                .lock()
                .ok()
                .and_then(|ts| ts.from_autopilot_us(boot_us)),
        };
        let Some(t_us) = t_us else {
            return;
        };
        self.feed.push(AttitudeSample {
            t_us,
            body_to_room: self.room.rotation().inverse() * att.body_to_ned(),
            rate_body: nalgebra::Vector3::new(
                f64::from(a.rollspeed),
                f64::from(a.pitchspeed),
                f64::from(a.yawspeed),
            ),
        });
    }
}

/// Handles one message from the link at `now_us` / `now_ns` (our clock): heartbeats, ATTITUDE,
/// TIMESYNC, and LOCAL_POSITION_NED (the autopilot's own position, for the live view). Returns the answer to send, if any. Pure but for `stats`, so that anything a link
/// can deliver can be thrown at it (tests/properties.rs).
#[allow(clippy::too_many_arguments)]
pub fn on_message(
    state: &mut ReaderState,
    stats: &LinkStats,
    target: u8,
    our_sys: u8,
    our_comp: u8,
    hdr: &MavHeader,
    msg: &MavMessage,
    now_us: u64,
    now_ns: i64,
) -> Option<(MavHeader, MavMessage)> {
    if hdr.system_id != u32::from(target) {
        return None;
    }
    match msg {
        MavMessage::HEARTBEAT(h)
            if h.autopilot != mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_INVALID =>
        {
            stats.last_heartbeat_us.store(now_us, Ordering::Relaxed);
            if state
                .last_heartbeat
                .is_none_or(|t| now_us.saturating_sub(t) > AUTOPILOT_GONE_US)
            {
                stats
                    .origin_due_us
                    .store(now_us.saturating_add(ORIGIN_SETTLE_US), Ordering::Relaxed);
            }
            state.last_heartbeat = Some(now_us);
            None
        }
        MavMessage::ATTITUDE(a) => {
            let att = Attitude {
                roll: f64::from(a.roll),
                pitch: f64::from(a.pitch),
                yaw: f64::from(a.yaw),
            };
            if att.is_finite() {
                if let Ok(mut s) = stats.attitude.lock() {
                    *s = Some((att, now_us));
                }
                if let Some(f) = &state.feed {
                    f.push(a, &att, stats);
                }
            }
            None
        }
        MavMessage::LOCAL_POSITION_NED(l) => {
            let p = [f64::from(l.x), f64::from(l.y), f64::from(l.z)];
            if p.iter().all(|v| v.is_finite()) {
                if let Ok(mut s) = stats.autopilot_local.lock() {
                    *s = Some((p, now_us));
                }
            }
            None
        }
        MavMessage::TIMESYNC(t) if t.tc1 == 0 => Some((
            header(our_sys, our_comp),
            messages::timesync_response(now_ns, t.ts1, hdr.system_id as u8, hdr.component_id),
        )),
        MavMessage::TIMESYNC(t) => {
            if let Ok(mut ts) = stats.timesync.lock() {
                if ts.on_response(now_ns, t.tc1, t.ts1) {
                    tracing::warn!("the autopilot's clock restarted (TIMESYNC): it rebooted");
                    stats
                        .origin_due_us
                        .store(now_us.saturating_add(ORIGIN_SETTLE_US), Ordering::Relaxed);
                }
                if let Some(ppm) = ts.drift_warning() {
                    tracing::warn!(
                        drift_ppm = ppm.round(),
                        "the autopilot's clock runs {:.1} ms/s {} than ours (TIMESYNC), no crystal does: a simulator behind real time? The autopilot maps our capture times through a filter that lags such a drift: PX4's SIH placed our samples up to 50 ms off (docs/acceptance.md)",
                        ppm.abs() * 1e-3,
                        if ppm < 0.0 { "slower" } else { "faster" }
                    );
                }
            }
            None
        }
        _ => None,
    }
}

pub(super) async fn read_loop<C: AsyncMavConnection<MavMessage> + Sync + Send>(
    conn: Arc<C>,
    stats: Arc<LinkStats>,
    target: u8,
    our_sys: u8,
    our_comp: u8,
    feed: Option<AttitudeFeedTarget>,
) {
    let mut state = ReaderState::with_feed(feed);
    loop {
        match conn.recv().await {
            Ok((hdr, msg)) => {
                let reply = on_message(
                    &mut state,
                    &stats,
                    target,
                    our_sys,
                    our_comp,
                    &hdr,
                    &msg,
                    clock::now_us(),
                    clock::now_ns(),
                );
                if let Some((h, m)) = reply {
                    if conn.send(&h, &m).await.is_err() {
                        return;
                    }
                }
            }
            Err(mavlink::error::MessageReadError::Io(e)) => {
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::UnexpectedEof
                        | std::io::ErrorKind::ConnectionReset
                        | std::io::ErrorKind::BrokenPipe
                ) {
                    tracing::warn!(error = %e, "MAVLink link closed by the other end");
                    return;
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            Err(_) => {}
        }
    }
}
