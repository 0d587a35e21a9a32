//! A simulator's truth, read and kept: the reader thread of SIM_STATE or HIL_STATE_QUATERNION
//! (connecting again when the simulator closes the link, asking again until it flows), the
//! floor the vehicle stood on, the degE7 grid smoothed by the simulator's velocity, and the
//! link's telemetry log. One per simulator: a single flight reads one, a fleet one per
//! instance.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use fisheye_mocap::clock;
use mavlink::dialects::common::MavMessage;
use nalgebra::Vector3;

use super::analysis::TruthSample;
use super::{
    connect_retrying, link_closed, request_truth, to_ned, truth_of, SimTruth, Simulator,
    RECONNECT_TIMEOUT,
};

/// A simulator's truth as its reader thread keeps it.
pub type SharedTruth = Arc<Mutex<TruthState>>;

/// The latest truth and every sample, on our clock.
#[derive(Default)]
pub struct TruthState {
    /// The first sample's latitude, longitude (degrees) and altitude (metres): where the
    /// vehicle stood.
    pub first_llh: Option<(f64, f64, f64)>,
    /// The latest sample, its smoothed NED position and when it arrived.
    pub latest: Option<(SimTruth, Vector3<f64>, u64)>,
    smoother: TruthSmoother,
    pub samples: Vec<TruthSample>,
    origin: Option<(f64, f64, f64)>,
    /// Down of the floor the vehicle stood on at the start.
    floor_down: Option<f64>,
    /// It has left that floor once.
    airborne: bool,
    /// How far under that floor the simulator put the vehicle at worst, metres.
    pub under_floor_m: f64,
}

/// The truth link's telemetry log, as MAVProxy and QGroundControl write one: each packet as
/// it came, after its receive time (microseconds since the Unix epoch, 8 bytes big-endian).
/// Beside the simulator's truth it holds whatever the autopilot routes to this link (ArduPilot
/// forwards our VISION_POSITION_ESTIMATE to its other channels), so `fisheye-mocap report
/// --tlog` can be tried on it.
struct Tlog {
    path: PathBuf,
    file: std::fs::File,
    failed: bool,
}

impl Tlog {
    fn create(path: &Path) -> anyhow::Result<Tlog> {
        Ok(Tlog {
            path: path.to_owned(),
            file: std::fs::File::create(path)
                .with_context(|| format!("{}: cannot create", path.display()))?,
            failed: false,
        })
    }

    fn write(&mut self, packet: &mavlink::MAVLinkMessageRaw) {
        use std::io::Write as _;
        let bytes = match packet {
            mavlink::MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
            mavlink::MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
        };
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        let mut entry = Vec::with_capacity(8 + bytes.len());
        entry.extend_from_slice(&t.to_be_bytes());
        entry.extend_from_slice(bytes);
        if let Err(e) = self.file.write_all(&entry) {
            if !self.failed {
                tracing::warn!(path = %self.path.display(), "cannot write the telemetry log: {e}");
                self.failed = true;
            }
        }
    }
}

/// Under the floor by less than this is the simulator's own resolution (its mm grid) and
/// not worth a warning, metres.
pub(crate) const FLOOR_SLACK_M: f64 = 0.005;
/// Above the floor by this, the vehicle has taken off, metres.
const TAKEN_OFF_M: f64 = 0.1;

/// Connects to the simulator's truth at `address`, records it (and the link's telemetry log
/// at `tlog_path`) on a thread of its own until `flight_over`, and waits for the first sample:
/// the shared state and the origin (`origin`, or the first sample's place). `offset_frd`: the
/// tracked light's offset from the centre of gravity, body FRD.
pub fn start_truth(
    sim: Simulator,
    address: &str,
    rate_hz: f64,
    origin: Option<(f64, f64, f64)>,
    offset_frd: Vector3<f64>,
    tlog_path: &Path,
    flight_over: &Arc<AtomicBool>,
) -> anyhow::Result<(SharedTruth, (f64, f64, f64))> {
    let conn = connect_retrying(address, "the simulator", Duration::from_secs(30), None)?;
    let truth: Arc<Mutex<TruthState>> = Arc::new(Mutex::new(TruthState {
        origin,
        ..TruthState::default()
    }));
    {
        let (mut conn, truth) = (conn.clone(), truth.clone());
        let (address, rate) = (address.to_string(), rate_hz);
        let ended = flight_over.clone();
        // After connecting again, the truth is asked for every second until it flows (a
        // booting SITL may not take the first request).
        let mut reconnected: Option<Instant> = None;
        let mut tlog = Tlog::create(tlog_path)?;
        std::thread::Builder::new()
            .name("sim-truth".into())
            .spawn(move || loop {
                match conn.recv_raw() {
                    Ok(packet) => {
                        tlog.write(&packet);
                        let Ok(msg) = <MavMessage as mavlink::Message>::parse(
                            packet.version(),
                            packet.message_id(),
                            packet.payload(),
                        ) else {
                            continue;
                        };
                        let Some(g) = truth_of(&msg) else {
                            if reconnected.is_some_and(|t| t.elapsed() > Duration::from_secs(1)) {
                                request_truth(conn.as_ref(), sim, rate);
                                reconnected = Some(Instant::now());
                            }
                            continue;
                        };
                        reconnected = None;
                        let now = clock::now_us();
                        let Ok(mut t) = truth.lock() else { return };
                        t.first_llh.get_or_insert((g.lat_deg, g.lon_deg, g.alt_m));
                        let origin = *t.origin.get_or_insert((g.lat_deg, g.lon_deg, g.alt_m));
                        let mut raw = to_ned(sim, g.lat_deg, g.lon_deg, g.alt_m, origin);
                        let mut g = g;
                        // The room has a floor where the vehicle stood at the start. SIH's does
                        // not hold a vehicle that touches it still braking (its fake ground
                        // pushes back only while the net force points down: sih.cpp,
                        // equations_of_motion): a landing went 0.13 m under it at 0.38 m/s.
                        // The truth stops at the floor, as the room's would.
                        // Until the take-off the floor is as deep as the vehicle settled
                        // (ArduPilot's sinks 2 cm after its first sample), then it stays.
                        let floor = match t.floor_down {
                            Some(f) if t.airborne || raw.z <= f => f,
                            _ => raw.z,
                        };
                        t.floor_down = Some(floor);
                        t.airborne |= raw.z < floor - TAKEN_OFF_M;
                        if raw.z > floor {
                            let depth = raw.z - floor;
                            if depth > FLOOR_SLACK_M && t.under_floor_m <= FLOOR_SLACK_M {
                                tracing::warn!(
                                    depth_m = depth,
                                    "the simulator put the vehicle under the floor: the truth stops at the floor"
                                );
                            }
                            t.under_floor_m = t.under_floor_m.max(depth);
                            raw.z = floor;
                            g.vel_ned.z = g.vel_ned.z.min(0.0);
                        }
                        let cog = t.smoother.update(now, &raw, &g.vel_ned);
                        let light = cog + g.att * offset_frd;
                        t.samples.push(TruthSample {
                            t_us: now,
                            cog_ned: cog,
                            light_ned: light,
                            vel_ned: g.vel_ned,
                            yaw_ned: g.att.euler_angles().2,
                        });
                        t.latest = Some((g, cog, now));
                    }
                    Err(e) if link_closed(&e) => {
                        // An ArduPilot SITL that reboots closes it, and starts its simulation
                        // again only once a client is back on this port.
                        // Not once the flight is over: a stale client would hold the port of the
                        // next flight's SITL.
                        if ended.load(Ordering::Relaxed) {
                            return;
                        }
                        tracing::warn!("the simulator closed the connection: connecting again");
                        let c = match connect_retrying(
                            &address,
                            "the simulator",
                            RECONNECT_TIMEOUT,
                            Some(&ended),
                        ) {
                            Ok(c) => c,
                            Err(e) => {
                                if !ended.load(Ordering::Relaxed) {
                                    tracing::warn!(error = %e, "the simulator is gone");
                                }
                                return;
                            }
                        };
                        request_truth(c.as_ref(), sim, rate);
                        reconnected = Some(Instant::now());
                        conn = c;
                    }
                    Err(_) => {}
                }
            })?;
    }
    let asked = Instant::now();
    let origin = loop {
        if let Some(o) = truth
            .lock()
            .ok()
            .filter(|t| t.latest.is_some())
            .and_then(|t| t.origin)
        {
            break o;
        }
        anyhow::ensure!(
            asked.elapsed() < Duration::from_secs(30),
            "no {} from {} within 30 s (requested with MAV_CMD_SET_MESSAGE_INTERVAL): is the simulator running there?",
            match sim {
                Simulator::Px4 => "HIL_STATE_QUATERNION",
                Simulator::ArduPilot => "SIM_STATE",
            },
            address
        );
        request_truth(conn.as_ref(), sim, rate_hz);
        std::thread::sleep(Duration::from_millis(500));
    };
    // Ask once more: some links only stream after a second request once they know our address.
    request_truth(conn.as_ref(), sim, rate_hz);

    Ok((truth, origin))
}

/// The simulators' truth is on a degE7 grid (1.1 cm north, 0.9 cm east here): the position
/// is carried on by the (float) velocity between samples and pulled towards each sample by
/// [`TruthSmoother::GAIN`], which leaves about 0.5 mm of the grid's 3 mm RMS.
#[derive(Debug, Default)]
struct TruthSmoother {
    state: Option<(u64, Vector3<f64>, Vector3<f64>)>,
}

impl TruthSmoother {
    const GAIN: f64 = 0.1;

    fn update(&mut self, t_us: u64, raw: &Vector3<f64>, vel: &Vector3<f64>) -> Vector3<f64> {
        let p = match self.state {
            Some((t0, p0, v0)) if t_us > t0 && t_us - t0 < 200_000 => {
                let dt = (t_us - t0) as f64 * 1e-6;
                let pred = p0 + (v0 + vel) * (dt / 2.0);
                let mut p = pred + (raw - pred) * Self::GAIN;
                // Down is not on a grid: taken as it is.
                p.z = raw.z;
                p
            }
            _ => *raw,
        };
        self.state = Some((t_us, p, *vel));
        p
    }
}
