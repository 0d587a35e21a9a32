//! The task that owns the MAVLink connection.
//!
//! It connects (and reconnects with back-off when the link fails), then at once sends
//! SET_GPS_GLOBAL_ORIGIN when configured and asks for ATTITUDE with MAV_CMD_SET_MESSAGE_INTERVAL;
//! it sends HEARTBEAT at 1 Hz, TIMESYNC requests at 10 Hz, and the newest estimate at the
//! configured rate, as [`super::output`] decides (each estimate at most once, nothing stale,
//! nothing too uncertain, the reset counter). A reader answers the autopilot's TIMESYNC
//! requests at once and keeps its HEARTBEAT, ATTITUDE and our TIMESYNC answers. The pipeline
//! never waits for the link:
//! it only replaces the value in a watch channel.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use mavlink::{AsyncMavConnection, MavHeader, MavlinkVersion};
use nalgebra::Vector3;
use tokio::sync::watch;

use super::dry_run::DryRun;
use super::messages::{self, Attitude, ATTITUDE_ID};
use super::output::{Decision, Output, OutputPolicy};
use super::reader::read_loop;
pub use super::reader::{on_message, AttitudeFeedTarget, ReaderState};
use super::settings::{LeverArm, LinkSetup, OriginConfig, TimestampSource};
pub use super::signing::{read_signing_key, KeyError};
use super::timesync::TimeSync;
use crate::clock;
use crate::fusion::OutgoingEstimate;
use crate::geometry::{FrdVector, RoomToNed};

/// Counters and state shared with the status line.
#[derive(Debug, Default)]
pub struct LinkStats {
    pub connected: AtomicBool,
    /// The autopilot's heartbeat was seen within the last 3 s.
    pub autopilot_up: AtomicBool,
    pub last_heartbeat_us: AtomicU64,
    pub sent: AtomicU64,
    /// Estimates that could not be sent (non-finite after conversion, or a write error).
    pub dropped: AtomicU64,
    /// Estimates withheld because tracking was lost.
    pub withheld: AtomicU64,
    /// Estimates withheld because their position sigma exceeded `link.max_sigma_m`.
    pub withheld_uncertain: AtomicU64,
    /// Estimates withheld because their capture time lay in our future (a source clock that
    /// is not ours): sent, such a `usec` would map into the autopilot's future.
    pub withheld_future: AtomicU64,
    /// Estimates sent with the lever arm removed as if level, because no ATTITUDE newer than
    /// 1 s was at hand (their covariance carries that doubt).
    pub without_attitude: AtomicU64,
    /// SET_GPS_GLOBAL_ORIGIN messages sent.
    pub origins_sent: AtomicU64,
    /// When the origin is due (our clock, us; 0: not due): the autopilot (re)appeared (first
    /// heartbeat on a connection, a heartbeat after more than 3 s of silence, or its clock
    /// restarted in TIMESYNC), plus [`ORIGIN_SETTLE_US`] for its estimator to start.
    pub origin_due_us: AtomicU64,
    pub reconnects: AtomicU64,
    /// Frame-arrival-to-write latency of the last message, microseconds.
    pub last_latency_us: AtomicU64,
    pub attitude: Mutex<Option<(Attitude, u64)>>,
    pub timesync: Mutex<TimeSync>,
    /// Every sent message's frame-arrival-to-write latency, microseconds, for the status line's
    /// percentiles (drained by it).
    pub latencies: Mutex<Vec<u64>>,
    /// The last [`RECENT_LATENCIES`] latencies, microseconds, for the live view (not drained).
    pub recent_latencies: Mutex<std::collections::VecDeque<u64>>,
    /// The autopilot's own position (LOCAL_POSITION_NED, metres, NED) when it sends one, with
    /// when it arrived (our clock, us).
    pub autopilot_local: Mutex<Option<([f64; 3], u64)>>,
}

/// How many latencies the live view's percentiles are taken over.
pub const RECENT_LATENCIES: usize = 512;

/// Everything the task needs, taken from the config.
pub struct LinkTask {
    address: String,
    system_id: u8,
    component_id: u8,
    target_system: u8,
    period: Duration,
    send_vpe: bool,
    send_odometry: bool,
    lost_timeout_us: u64,
    max_sigma_m: f64,
    timestamps: TimestampSource,
    attitude_rate_hz: f64,
    origin: Option<OriginConfig>,
    room: RoomToNed,
    lever: LeverArm,
    light_offset_frd: FrdVector,
    signing_key: Option<[u8; 32]>,
    dry_run: bool,
    pub stats: Arc<LinkStats>,
    tap: Option<std::sync::mpsc::Sender<SentVision>>,
    /// The fuser's feed of the autopilot's ATTITUDE (a constellation's position-only fixes).
    attitude_feed: Option<Arc<crate::fusion::external_attitude::AttitudeFeed>>,
}

/// A vision message as written to the link, for recorders.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SentVision {
    /// Our clock when it was written, microseconds.
    pub written_us: u64,
    /// The capture time of its frames, on the estimate's clock, microseconds.
    pub capture_us: u64,
    /// The sample as sent: NED position of the centre of gravity, its covariance, `usec`,
    /// reset counter.
    pub sample: super::messages::VisionSample,
}

impl LinkTask {
    /// The link of `setup` (from the config file: `Config::link_setup`); with `dry_run` it
    /// prints what would be sent instead of connecting.
    pub fn new(setup: &LinkSetup, dry_run: bool) -> Result<Self, KeyError> {
        let l = &setup.link;
        let signing_key = match &l.signing_key {
            Some(p) => Some(read_signing_key(p)?),
            None => None,
        };
        Ok(Self {
            address: l.address.clone(),
            system_id: l.system_id.unwrap_or(l.target_system),
            component_id: l.component_id,
            target_system: l.target_system,
            period: Duration::from_secs_f64(1.0 / l.rate_hz),
            send_vpe: l.send_vision_position_estimate,
            send_odometry: l.send_odometry,
            lost_timeout_us: l.lost_timeout_ms.saturating_mul(1000),
            max_sigma_m: l.max_sigma_m,
            timestamps: l.timestamps,
            attitude_rate_hz: l.attitude_rate_hz,
            origin: setup.origin,
            room: RoomToNed::new(setup.heading_deg),
            lever: setup.lever_arm,
            light_offset_frd: FrdVector(Vector3::from(setup.light_offset_frd_m)),
            signing_key,
            dry_run,
            stats: Arc::new(LinkStats::default()),
            tap: None,
            attitude_feed: None,
        })
    }

    /// Hands every vision message written to `tap` as well (never blocking the link).
    pub fn with_tap(mut self, tap: std::sync::mpsc::Sender<SentVision>) -> Self {
        self.tap = Some(tap);
        self
    }

    /// Puts every ATTITUDE in `feed` too, on the capture clock (for the fuser).
    pub fn with_attitude_feed(
        mut self,
        feed: Arc<crate::fusion::external_attitude::AttitudeFeed>,
    ) -> Self {
        self.attitude_feed = Some(feed);
        self
    }

    fn header(&self) -> MavHeader {
        header(self.system_id, self.component_id)
    }

    /// Runs until `shutdown` turns true.
    pub fn run(
        self,
        estimates: watch::Receiver<Option<OutgoingEstimate>>,
        shutdown: watch::Receiver<bool>,
    ) -> crate::BoxedFuture<'static, ()> {
        Box::pin(self.run_here(estimates, shutdown))
    }

    async fn run_here(
        self,
        mut estimates: watch::Receiver<Option<OutgoingEstimate>>,
        mut shutdown: watch::Receiver<bool>,
    ) {
        if self.dry_run {
            self.run_dry(&mut estimates, &mut shutdown).await;
            return;
        }
        let mut backoff = Duration::from_millis(250);
        loop {
            if *shutdown.borrow() {
                return;
            }
            match mavlink::connect_async::<MavMessage>(&self.address).await {
                Ok(mut conn) => {
                    conn.set_protocol_version(MavlinkVersion::V2);
                    if let Some(key) = self.signing_key {
                        conn.setup_signing(Some(mavlink::SigningConfig::new(key, 0, true, false)));
                    }
                    tracing::info!(address = %self.address, "MAVLink link open");
                    self.stats.connected.store(true, Ordering::Relaxed);
                    backoff = Duration::from_millis(250);
                    let conn = Arc::new(conn);
                    let mut reader = tokio::spawn(read_loop(
                        conn.clone(),
                        self.stats.clone(),
                        self.target_system,
                        self.system_id,
                        self.component_id,
                        self.attitude_feed.clone().map(|feed| AttitudeFeedTarget {
                            feed,
                            timestamps: self.timestamps,
                            room: self.room,
                        }),
                    ));
                    // The reader ends when the link reaches its end (a TCP peer or a serial
                    // device gone): then the writer stops too, and the link is opened again.
                    let r = tokio::select! {
                        r = self.write_loop(conn.as_ref(), &mut estimates, &mut shutdown) => r,
                        _ = &mut reader => Err(mavlink::error::MessageWriteError::Io(std::io::Error::new(
                            std::io::ErrorKind::UnexpectedEof,
                            "the link's input reached its end",
                        ))),
                    };
                    reader.abort();
                    self.stats.connected.store(false, Ordering::Relaxed);
                    match r {
                        Ok(()) => return,
                        Err(e) => {
                            tracing::warn!(address = %self.address, error = %e, "MAVLink link failed; reconnecting");
                            self.stats.reconnects.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
                Err(e) => {
                    tracing::warn!(address = %self.address, error = %e, retry_in_ms = backoff.as_millis() as u64, "cannot open MAVLink link");
                }
            }
            tokio::select! {
                _ = tokio::time::sleep(backoff) => {}
                _ = shutdown.changed() => {}
            }
            backoff = (backoff * 2).min(MAX_RECONNECT_BACKOFF);
        }
    }

    /// What would go on the wire, printed instead of sent.
    async fn run_dry(
        &self,
        estimates: &mut watch::Receiver<Option<OutgoingEstimate>>,
        shutdown: &mut watch::Receiver<bool>,
    ) {
        let mut out = Output::default();
        let mut tick = tokio::time::interval(self.period);
        loop {
            tokio::select! {
                _ = tick.tick() => {
                    let est = *estimates.borrow_and_update();
                    for m in self.prepare(est, &mut out).0 {
                        println!("{}", serde_json::to_string(&DryRun::from(&m)).unwrap_or_default());
                    }
                }
                _ = shutdown.changed() => return,
            }
        }
    }

    /// The messages to send for the newest estimate now (none if it was sent already, is
    /// stale, or cannot be built).
    fn prepare(
        &self,
        est: Option<OutgoingEstimate>,
        out: &mut Output,
    ) -> (Vec<MavMessage>, Option<SentVision>) {
        let Some(est) = est else {
            return (Vec::new(), None);
        };
        let now = clock::now_us();
        let policy = OutputPolicy {
            lost_timeout_us: self.lost_timeout_us,
            max_sigma_m: self.max_sigma_m,
            timestamps: self.timestamps,
        };
        let (usec, reset_counter) = match out.decide(&policy, Some(&est), now) {
            Decision::Send {
                usec,
                reset_counter,
            } => (usec, reset_counter),
            Decision::Nothing | Decision::Stale { first: false } => return (Vec::new(), None),
            Decision::Stale { first: true } => {
                self.stats.withheld.fetch_add(1, Ordering::Relaxed);
                return (Vec::new(), None);
            }
            Decision::Uncertain => {
                self.stats
                    .withheld_uncertain
                    .fetch_add(1, Ordering::Relaxed);
                return (Vec::new(), None);
            }
            Decision::Future => {
                self.stats.withheld_future.fetch_add(1, Ordering::Relaxed);
                return (Vec::new(), None);
            }
        };
        let attitude = self
            .stats
            .attitude
            .lock()
            .ok()
            .and_then(|a| *a)
            .filter(|(_, t)| now.saturating_sub(*t) < 1_000_000)
            .map(|(a, _)| a);
        if attitude.is_none()
            && self.lever == LeverArm::Daemon
            && self.light_offset_frd.0 != Vector3::zeros()
            && self.stats.without_attitude.fetch_add(1, Ordering::Relaxed) == 0
        {
            tracing::warn!("no ATTITUDE from the autopilot in the last second: the lever arm is removed as if level, its doubt added to the covariance (see the status line's `no attitude` count)");
        }
        let Some(sample) = messages::vision_sample(
            &est,
            &self.room,
            attitude,
            self.lever,
            &self.light_offset_frd,
            usec,
            reset_counter,
        ) else {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
            return (Vec::new(), None);
        };
        let sent = SentVision {
            written_us: now,
            capture_us: est.capture_us,
            sample,
        };
        let mut v = Vec::with_capacity(2);
        if self.send_vpe {
            match messages::vision_position_estimate(&sample) {
                Some(m) => v.push(m),
                None => {
                    self.stats.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        if self.send_odometry && attitude.is_some() {
            if let Some(m) = messages::odometry(&sample) {
                v.push(m);
            }
        }
        if !v.is_empty() {
            out.sent();
            // Frame arrival to message written.
            let lat = now.saturating_sub(est.arrival_us);
            self.stats.last_latency_us.store(lat, Ordering::Relaxed);
            if let Ok(mut l) = self.stats.latencies.lock() {
                if l.len() < 100_000 {
                    l.push(lat);
                }
            }
            if let Ok(mut l) = self.stats.recent_latencies.lock() {
                if l.len() >= RECENT_LATENCIES {
                    l.pop_front();
                }
                l.push_back(lat);
            }
        }
        let sent = (!v.is_empty()).then_some(sent);
        (v, sent)
    }

    async fn write_loop<C: AsyncMavConnection<MavMessage> + Sync + Send>(
        &self,
        conn: &C,
        estimates: &mut watch::Receiver<Option<OutgoingEstimate>>,
        shutdown: &mut watch::Receiver<bool>,
    ) -> Result<(), mavlink::error::MessageWriteError> {
        let mut out = Output::default();
        let mut heartbeat = tokio::time::interval(Duration::from_secs(1));
        let mut timesync = tokio::time::interval(Duration::from_millis(100));
        let mut requests = tokio::time::interval(Duration::from_secs(5));
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut last_send = std::time::Instant::now() - self.period;
        let mut deadline: Option<std::time::Instant> = None;
        loop {
            tokio::select! {
                _ = heartbeat.tick() => {
                    conn.send(&self.header(), &messages::heartbeat()).await?;
                    if let Some(o) = &self.origin {
                        let due = self.stats.origin_due_us.load(Ordering::Relaxed);
                        let now = clock::now_us();
                        if due != 0
                            && now >= due
                            && self.stats.origin_due_us.compare_exchange(due, 0, Ordering::Relaxed, Ordering::Relaxed).is_ok()
                        {
                            conn.send(&self.header(), &messages::set_gps_global_origin(self.target_system, o)).await?;
                            self.stats.origins_sent.fetch_add(1, Ordering::Relaxed);
                            tracing::info!(lat = o.lat_deg, lon = o.lon_deg, alt = o.alt_m, "sent SET_GPS_GLOBAL_ORIGIN");
                        }
                    }
                    let hb = self.stats.last_heartbeat_us.load(Ordering::Relaxed);
                    let up = hb > 0 && clock::now_us().saturating_sub(hb) < 3_000_000;
                    let was = self.stats.autopilot_up.swap(up, Ordering::Relaxed);
                    if up != was {
                        if up { tracing::info!("autopilot heartbeat seen: link up"); } else { tracing::warn!("no autopilot heartbeat for 3 s: link down"); }
                    }
                }
                _ = timesync.tick() => {
                    conn.send(&self.header(), &messages::timesync_request(clock::now_ns(), self.target_system)).await?;
                }
                _ = requests.tick() => {
                    // Ask for ATTITUDE until it streams.
                    let att_fresh = self.stats.attitude.lock().ok().and_then(|a| *a).is_some_and(|(_, t)| clock::now_us().saturating_sub(t) < 1_000_000);
                    if !att_fresh {
                        conn.send(&self.header(), &messages::set_message_interval(self.target_system, ATTITUDE_ID, self.attitude_rate_hz)).await?;
                    }
                }
                // A new estimate goes out at once unless the rate limit says wait; then it goes
                // out exactly when the limit allows (the newest one at that moment).
                r = estimates.changed() => {
                    if r.is_err() {
                        return Ok(());
                    }
                    if last_send.elapsed() >= self.period {
                        self.send_newest(conn, estimates, &mut out).await?;
                        last_send = std::time::Instant::now();
                        deadline = None;
                    } else {
                        estimates.borrow_and_update();
                        deadline.get_or_insert(last_send + self.period);
                    }
                }
                _ = async { if let Some(d) = deadline { tokio::time::sleep_until(d.into()).await } }, if deadline.is_some() => {
                    self.send_newest(conn, estimates, &mut out).await?;
                    last_send = std::time::Instant::now();
                    deadline = None;
                }
                // Notices lost tracking (a stale newest estimate) when nothing new arrives.
                _ = tick.tick() => {
                    self.send_newest(conn, estimates, &mut out).await?;
                }
                r = shutdown.changed() => {
                    if r.is_err() || *shutdown.borrow() {
                        return Ok(());
                    }
                }
            }
        }
    }
}

impl LinkTask {
    async fn send_newest<C: AsyncMavConnection<MavMessage> + Sync + Send>(
        &self,
        conn: &C,
        estimates: &mut watch::Receiver<Option<OutgoingEstimate>>,
        out: &mut Output,
    ) -> Result<(), mavlink::error::MessageWriteError> {
        // Marks the value seen, so that `changed()` waits for the next one.
        let est = *estimates.borrow_and_update();
        let (msgs, sent) = self.prepare(est, out);
        for m in msgs {
            match conn.send(&self.header(), &m).await {
                Ok(_) => {
                    self.stats.sent.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    self.stats.dropped.fetch_add(1, Ordering::Relaxed);
                    return Err(e);
                }
            }
        }
        if let (Some(tap), Some(mut sent)) = (&self.tap, sent) {
            sent.written_us = clock::now_us();
            let _ = tap.send(sent);
        }
        Ok(())
    }
}

/// The longest wait between two attempts to open the link. A refused TCP connect or a missing
/// serial device costs nothing to retry, and every second of waiting is a second without
/// vision once the autopilot is back: with 5 s the daemon's vision came back 2.8 s after a TCP
/// autopilot did (`fisheye-mocap-sitl faults --case link-lost-tcp`).
pub const MAX_RECONNECT_BACKOFF: Duration = Duration::from_secs(1);

/// How long after the autopilot appears the origin is sent, microseconds: ArduPilot loses an
/// origin that reaches it before its EKF initialises (EKF3 says "origin set", then resets its
/// cores) and then refuses to arm for ever ("AHRS: waiting for home"). After a reboot of the
/// ArduPilot SITL its EKF3 initialised 3.4 s after the heartbeat came back, so an origin at 3 s
/// was lost in one of seven reboot flights (the harness's `--mission reboot`); 6 s leaves a
/// margin.
/// Confirming the origin (GPS_GLOBAL_ORIGIN) and sending it again would not depend on one.
pub const ORIGIN_SETTLE_US: u64 = 6_000_000;
/// The header of our system and component. Its sequence is left at 0: the connection numbers
/// every message it writes from one counter (mavlink-core 0.21, `ConnectionState::next_header`),
/// so the writer and the reader's TIMESYNC answers share one unbroken sequence, as MAVLink
/// receivers expect (`one_sequence_counter_for_everything_the_daemon_sends` pins it).
pub(super) fn header(system_id: u8, component_id: u8) -> MavHeader {
    MavHeader {
        system_id: u32::from(system_id),
        component_id,
        sequence: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::reader::AUTOPILOT_GONE_US;

    fn task(timestamps: &str) -> LinkTask {
        let link: super::super::settings::LinkConfig = toml::from_str(&format!(
            "address = \"udpout:127.0.0.1:9\"\ntimestamps = \"{timestamps}\"\n"
        ))
        .unwrap();
        let setup = LinkSetup {
            link,
            heading_deg: 0.0,
            origin: None,
            lever_arm: LeverArm::Daemon,
            light_offset_frd_m: [0.0; 3],
        };
        LinkTask::new(&setup, false).unwrap()
    }

    fn estimate(seq: u64, capture_us: u64, sigma_m: f64) -> OutgoingEstimate {
        let now = clock::now_us();
        OutgoingEstimate {
            seq,
            capture_us,
            made_us: now,
            arrival_us: now,
            position: crate::geometry::RoomPoint::new(1.0, 2.0, 1.0),
            covariance: nalgebra::Matrix3::identity() * sigma_m * sigma_m,
            velocity: crate::geometry::RoomVelocity::new(0.0, 0.0, 0.0),
            velocity_covariance: nalgebra::Matrix3::identity(),
            reset_epoch: 0,
            cameras: 2,
            attitude: None,
            kind: crate::fusion::FixKind::Light,
        }
    }

    fn usec_of(msgs: &[MavMessage]) -> Option<u64> {
        msgs.iter().find_map(|m| match m {
            MavMessage::VISION_POSITION_ESTIMATE(v) => Some(v.usec),
            _ => None,
        })
    }

    #[test]
    fn usec_is_the_capture_time_on_our_clock_and_never_in_the_future() {
        let t = task("timesync");
        let mut out = Output::default();
        let capture = clock::now_us().saturating_sub(3_000);
        let (m, sent) = t.prepare(Some(estimate(1, capture, 0.001)), &mut out);
        assert_eq!(usec_of(&m), Some(capture));
        assert!(sent.is_some());
        // 50 ms in our future: a source on another clock; withheld, counted.
        let (m, sent) = t.prepare(Some(estimate(2, clock::now_us() + 50_000, 0.001)), &mut out);
        assert!(m.is_empty() && sent.is_none());
        assert_eq!(t.stats.withheld_future.load(Ordering::Relaxed), 1);
        // The same estimate is judged once.
        assert!(t
            .prepare(Some(estimate(2, capture, 0.001)), &mut out)
            .0
            .is_empty());
    }

    #[test]
    fn attitude_goes_to_the_fuser_on_the_capture_clock_in_the_room_frame() {
        use crate::fusion::external_attitude::AttitudeFeed;
        use mavlink::dialects::common::ATTITUDE_DATA;
        let hdr = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 2_000,
            roll: 0.1,
            pitch: -0.05,
            yaw: 1.0,
            yawspeed: 0.5,
            ..Default::default()
        });
        let room = RoomToNed::new(30.0);
        let expected = room.rotation().inverse()
            * Attitude {
                roll: 0.1,
                pitch: -0.05,
                yaw: 1.0,
            }
            .body_to_ned();
        let reader = |timestamps| {
            let (att, hdr) = (att.clone(), hdr);
            let feed = Arc::new(AttitudeFeed::new());
            let mut state = ReaderState::with_feed(Some(AttitudeFeedTarget {
                feed: feed.clone(),
                timestamps,
                room,
            }));
            (feed, move |stats: &LinkStats| {
                on_message(&mut state, stats, 1, 1, 197, &hdr, &att, 5_000_000, 0)
            })
        };
        // Source stamps share the autopilot's clock: its 2 s is the capture clock's 2 s.
        let stats = LinkStats::default();
        let (feed, mut read) = reader(TimestampSource::Source);
        read(&stats);
        let a = feed.at(2_000_000).expect("the attitude at its own time");
        assert!((a.body_to_room.inverse() * expected).angle() < 1e-6);
        // Carried forward on its body rates: 0.5 rad/s about body z for 40 ms.
        let ahead = feed.at(2_040_000).unwrap();
        let turned = (a.body_to_room.inverse() * ahead.body_to_room).scaled_axis();
        assert!(
            (turned - Vector3::new(0.0, 0.0, 0.02)).norm() < 1e-6,
            "{turned}"
        );
        // Timesync: nothing until the offset is known, then through it.
        let (feed, mut read) = reader(TimestampSource::Timesync);
        read(&stats);
        assert!(feed.at(2_000_000).is_none());
        if let Ok(mut ts) = stats.timesync.lock() {
            // The autopilot's clock 1 s behind ours, answered at once.
            for k in 0..20i64 {
                let ours = 10_000_000_000 + k * 100_000_000;
                ts.on_response(ours, ours - 1_000_000_000, ours);
            }
        }
        read(&stats);
        assert!(feed.at(2_000_000).is_none());
        assert!(feed.at(3_000_000).is_some());
    }

    #[test]
    fn the_origin_is_due_settle_time_after_the_autopilot_appears_or_comes_back() {
        use mavlink::dialects::common::{MavAutopilot, HEARTBEAT_DATA};
        let stats = LinkStats::default();
        let mut state = ReaderState::default();
        let from = |system_id| MavHeader {
            system_id,
            component_id: 1,
            sequence: 0,
        };
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            ..Default::default()
        });
        let due = |s: &LinkStats| s.origin_due_us.load(Ordering::Relaxed);
        let mut beat =
            |system, t| on_message(&mut state, &stats, 1, 1, 197, &from(system), &hb, t, 0);
        let t0 = 10_000_000;
        beat(1, t0);
        assert_eq!(due(&stats), t0 + ORIGIN_SETTLE_US);
        // Sent (the writer clears it); heartbeats a second apart leave it so.
        stats.origin_due_us.store(0, Ordering::Relaxed);
        beat(1, t0 + 1_000_000);
        assert_eq!(due(&stats), 0);
        // Another system's heartbeat is not the autopilot's.
        let t1 = t0 + 1_000_000 + AUTOPILOT_GONE_US + 1;
        beat(7, t1);
        assert_eq!(due(&stats), 0);
        // Silent beyond AUTOPILOT_GONE_US, then back: due again, settle time after.
        beat(1, t1);
        assert_eq!(due(&stats), t1 + ORIGIN_SETTLE_US);
        // Long enough for an estimator to initialise after a reboot (ArduPilot: 3.4 s).
        const { assert!(ORIGIN_SETTLE_US >= 5_000_000) };
    }

    #[test]
    fn a_fix_beyond_max_sigma_is_not_sent() {
        let t = task("source");
        let mut out = Output::default();
        // The default bound is 1 cm: 2 m of doubt on one axis (a single ray) stays home.
        let mut e = estimate(1, 10, 0.001);
        e.covariance[(0, 0)] = 4.0;
        assert!(t.prepare(Some(e), &mut out).0.is_empty());
        assert_eq!(t.stats.withheld_uncertain.load(Ordering::Relaxed), 1);
        let mut e = estimate(2, 10, 0.001);
        e.covariance[(1, 1)] = f64::NAN;
        assert!(t.prepare(Some(e), &mut out).0.is_empty());
        assert_eq!(t.stats.withheld_uncertain.load(Ordering::Relaxed), 2);
        // 5 mm goes out, with "source" timestamps as stamped.
        let (m, _) = t.prepare(Some(estimate(3, 10, 0.005)), &mut out);
        assert_eq!(usec_of(&m), Some(10));
    }

    #[cfg(unix)]
    #[test]
    fn signing_keys_are_refused_when_others_can_read_them() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("fm-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("k");
        std::fs::write(
            &p,
            "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff\n",
        )
        .unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(matches!(
            read_signing_key(&p),
            Err(KeyError::TooOpen { mode: 0o644, .. })
        ));
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        let k = read_signing_key(&p).unwrap();
        assert_eq!(k[1], 0x11);
        assert_eq!(k[31], 0xff);
        std::fs::write(&p, [7u8; 32]).unwrap();
        assert_eq!(read_signing_key(&p).unwrap(), [7u8; 32]);
        std::fs::write(&p, "abc").unwrap();
        assert!(matches!(
            read_signing_key(&p),
            Err(KeyError::BadLength { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
