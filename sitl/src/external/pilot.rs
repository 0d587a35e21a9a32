//! Our own pilot for a real autopilot SITL, on a MAVLink connection of its own: it flies a
//! scripted mission from the floor to landing and reports, step by step, what happened.
//!
//! * ArduPilot (Copter): GUIDED (custom mode 4) with MAV_CMD_DO_SET_MODE, arm with
//!   MAV_CMD_COMPONENT_ARM_DISARM (pre-arm refusals are retried), MAV_CMD_NAV_TAKEOFF, then
//!   SET_POSITION_TARGET_LOCAL_NED, and LAND (custom mode 9); it disarms itself on the ground.
//! * PX4: SET_POSITION_TARGET_LOCAL_NED streamed before and while in OFFBOARD (main mode 6,
//!   PX4's offboard protocol wants a stream of at least 2 Hz), arm, and MAV_CMD_NAV_LAND.
//!
//! Setpoints are positions in the autopilot's local NED frame with a velocity feed-forward:
//! a leg of the square moves its setpoint at the mission's speed. Each step has a timeout and
//! fails with the reason (the autopilot's last STATUSTEXT for a refused arm).

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, PositionTargetTypemask,
    COMMAND_LONG_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::MavHeader;
use nalgebra::Vector3;
use serde::Deserialize;

use super::{connect_retrying, link_closed, Conn, Simulator, RECONNECT_TIMEOUT};

/// The phases of a flight, as the report groups it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Ground = 0,
    Takeoff = 1,
    Hold = 2,
    Square = 3,
    Landing = 4,
}

impl Phase {
    pub const ALL: [Phase; 5] = [
        Phase::Ground,
        Phase::Takeoff,
        Phase::Hold,
        Phase::Square,
        Phase::Landing,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Phase::Ground => "ground",
            Phase::Takeoff => "takeoff",
            Phase::Hold => "hold",
            Phase::Square => "square",
            Phase::Landing => "landing",
        }
    }

    fn from_u8(v: u8) -> Phase {
        Phase::ALL
            .get(usize::from(v))
            .copied()
            .unwrap_or(Phase::Ground)
    }

    /// Airborne and flying the mission's pattern (the phases the accuracy bounds cover).
    pub fn is_cruise(self) -> bool {
        matches!(self, Phase::Hold | Phase::Square)
    }
}

/// The current phase, shared with the recorder.
#[derive(Debug, Clone, Default)]
pub struct PhaseCell(Arc<AtomicU8>);

impl PhaseCell {
    pub fn get(&self) -> Phase {
        Phase::from_u8(self.0.load(Ordering::Relaxed))
    }
    pub fn set(&self, p: Phase) {
        self.0.store(p as u8, Ordering::Relaxed);
    }
}

/// A mission: take off to `altitude_m`, hold, fly `waypoints` (north, east offsets from the
/// take-off point, metres) at `speed_mps` with `dwell_s` at each, land.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Mission {
    /// Seconds on the ground, armed or not, before the take-off (the estimator settles).
    #[serde(default = "default_ground")]
    pub ground_s: f64,
    pub altitude_m: f64,
    pub hold_s: f64,
    #[serde(default)]
    pub waypoints: Vec<[f64; 2]>,
    #[serde(default = "default_speed")]
    pub speed_mps: f64,
    #[serde(default)]
    pub dwell_s: f64,
    /// Seconds recorded on the ground after the autopilot disarmed.
    #[serde(default = "default_after")]
    pub after_s: f64,
    /// Reboot the autopilot on the ground (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) after
    /// `ground_s`, wait for it to come back, and `ground_s` again before the take-off: what a
    /// user does after changing its parameters, with the daemon running throughout.
    #[serde(default)]
    pub reboot_on_ground: bool,
}

fn default_ground() -> f64 {
    5.0
}
fn default_speed() -> f64 {
    0.5
}
fn default_after() -> f64 {
    3.0
}

impl Mission {
    /// Take off to 1 m, hold 30 s, land.
    pub fn hover() -> Mission {
        Mission {
            ground_s: default_ground(),
            altitude_m: 1.0,
            hold_s: 30.0,
            waypoints: Vec::new(),
            speed_mps: default_speed(),
            dwell_s: 0.0,
            after_s: default_after(),
            reboot_on_ground: false,
        }
    }

    /// The autopilot rebooted on the ground, then take off to 1 m, hold 10 s, land.
    pub fn reboot() -> Mission {
        Mission {
            hold_s: 10.0,
            reboot_on_ground: true,
            ..Mission::hover()
        }
    }

    /// The default: take off to 1 m, hold 30 s, a 1 m square at 0.5 m/s with 5 s at each
    /// corner, land.
    pub fn square() -> Mission {
        Mission {
            waypoints: vec![[1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]],
            dwell_s: 5.0,
            ..Mission::hover()
        }
    }

    /// `hover`, `square`, `reboot`, or a TOML file with the fields of [`Mission`].
    pub fn parse(s: &str) -> Result<Mission, String> {
        let m = match s {
            "hover" => Mission::hover(),
            "square" => Mission::square(),
            "reboot" => Mission::reboot(),
            path => {
                let text = std::fs::read_to_string(Path::new(path))
                    .map_err(|e| format!("{path}: cannot read the mission: {e}"))?;
                toml::from_str(&text).map_err(|e| format!("{path}: {}", e.message()))?
            }
        };
        m.validate().map_err(|e| format!("mission {s}: {e}"))?;
        Ok(m)
    }

    fn validate(&self) -> Result<(), String> {
        let pos = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(format!("{name} must be in [{lo}, {hi}], got {v}"))
            }
        };
        pos("ground_s", self.ground_s, 0.0, 600.0)?;
        pos("altitude_m", self.altitude_m, 0.2, 3.0)?;
        pos("hold_s", self.hold_s, 0.0, 3600.0)?;
        pos("speed_mps", self.speed_mps, 0.05, 3.0)?;
        pos("dwell_s", self.dwell_s, 0.0, 600.0)?;
        pos("after_s", self.after_s, 0.0, 600.0)?;
        for (i, w) in self.waypoints.iter().enumerate() {
            pos(&format!("waypoints[{i}] north"), w[0], -5.0, 5.0)?;
            pos(&format!("waypoints[{i}] east"), w[1], -5.0, 5.0)?;
        }
        Ok(())
    }

    /// Seconds the mission flies (from the take-off command to the landing command), for
    /// timeouts and the harness's own duration.
    pub fn flight_s(&self) -> f64 {
        let mut len = 0.0;
        let mut at = [0.0, 0.0];
        for w in &self.waypoints {
            len += ((w[0] - at[0]).powi(2) + (w[1] - at[1]).powi(2)).sqrt();
            at = *w;
        }
        TAKEOFF_TIMEOUT_S
            + if self.reboot_on_ground {
                REBOOT_TIMEOUT_S + self.ground_s
            } else {
                0.0
            }
            + self.hold_s
            + len / self.speed_mps
            + self.dwell_s * self.waypoints.len() as f64
    }
}

const TAKEOFF_TIMEOUT_S: f64 = 25.0;
/// The take-off is done when the autopilot's estimate has stayed this close to the target (and
/// slower than 0.2 m/s) for a second, metres.
const TAKEOFF_TOLERANCE_M: f64 = 0.1;
const ARM_TIMEOUT_S: f64 = 60.0;
const LAND_TIMEOUT_S: f64 = 40.0;
/// PX4 stamps vision samples on arrival until its TIMESYNC filter has converged, about 50 s
/// after the link starts (its ulog: `vehicle_visual_odometry` timestamp equal to
/// timestamp_sample until then); the capture-to-arrival time (22 ms median in the harness)
/// then acts as lag. Taking off after it: 13.5 / 10.3 mm instead of 16.7 / 9.6 mm. Seconds
/// from the first heartbeat before a PX4 take-off.
const PX4_TIMESYNC_SETTLE_S: f64 = 55.0;
/// From the reboot command to the autopilot's heartbeat again, at most.
const REBOOT_TIMEOUT_S: f64 = 90.0;
const SETPOINT_PERIOD: Duration = Duration::from_millis(50);

/// What the pilot's connection sees of the autopilot.
#[derive(Debug, Clone, Default)]
pub struct AutopilotView {
    pub heartbeat_at: Option<Instant>,
    pub armed: bool,
    pub custom_mode: u32,
    /// The autopilot's own estimate: LOCAL_POSITION_NED, with when it arrived (our clock, us).
    pub local: Option<(Vector3<f64>, Vector3<f64>, u64)>,
    pub last_statustext: Option<String>,
    /// (command, result) of the last COMMAND_ACK.
    pub last_ack: Option<(MavCmd, MavResult)>,
}

/// Something the autopilot said or did, for the events log.
#[derive(Debug, Clone)]
pub struct Event {
    pub t_us: u64,
    pub source: &'static str,
    pub text: String,
}

/// Records as the pilot's reader receives them; drained by the recorder.
#[derive(Debug, Default)]
pub struct Observed {
    pub view: AutopilotView,
    /// (arrival us, position NED, velocity NED, phase)
    pub local: Vec<(u64, Vector3<f64>, Vector3<f64>, Phase)>,
    /// (arrival us, flags, pos_horiz_ratio, pos_vert_ratio) of ESTIMATOR_STATUS (PX4).
    pub estimator: Vec<(u64, u16, f32, f32)>,
    pub events: Vec<Event>,
    /// Reboots commanded that the autopilot came back from.
    pub reboots: u64,
}

pub type Shared = Arc<Mutex<Observed>>;

/// The pilot of one flight.
pub struct Pilot {
    sim: Simulator,
    /// The connection, replaced by the reader when it reconnects.
    conn: Arc<Mutex<Conn>>,
    pub observed: Shared,
    pub phase: PhaseCell,
    seq: Mutex<u8>,
    /// Set when the mission is over: the reader connects no more.
    done: Arc<AtomicBool>,
}

fn header(seq: &Mutex<u8>) -> MavHeader {
    let s = seq
        .lock()
        .map(|mut s| {
            *s = s.wrapping_add(1);
            *s
        })
        .unwrap_or(0);
    MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: s,
    }
}

/// How a mission ended.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MissionOutcome {
    pub completed: bool,
    /// The step that failed and why, when it did not complete.
    pub failure: Option<String>,
    pub takeoff_point_ned: [f64; 3],
}

impl Pilot {
    /// Connects to `address` (ArduPilot: `tcpout:127.0.0.1:5763`; PX4: `udpin:127.0.0.1:14030`)
    /// and starts the reader, which connects again when the autopilot closes the link (an
    /// ArduPilot SITL that reboots starts itself anew).
    pub fn connect(sim: Simulator, address: &str, phase: PhaseCell) -> anyhow::Result<Pilot> {
        let conn = Arc::new(Mutex::new(connect_retrying(
            address,
            "pilot link",
            Duration::ZERO,
            None,
        )?));
        let observed: Shared = Arc::default();
        let done = Arc::new(AtomicBool::new(false));
        {
            let (conn, observed, phase) = (conn.clone(), observed.clone(), phase.clone());
            let (address, done) = (address.to_string(), done.clone());
            std::thread::Builder::new()
                .name("pilot-reader".into())
                .spawn(move || read_loop(&conn, &address, &observed, &phase, &done))?;
        }
        Ok(Pilot {
            sim,
            conn,
            observed,
            phase,
            seq: Mutex::new(0),
            done,
        })
    }

    fn send(&self, msg: &MavMessage) {
        let Some(conn) = self.conn.lock().ok().map(|c| c.clone()) else {
            return;
        };
        if let Err(e) = conn.send(&header(&self.seq), msg) {
            tracing::warn!(error = %e, "pilot: cannot send");
        }
    }

    fn command(&self, command: MavCmd, p: [f32; 7]) {
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        }));
    }

    fn view(&self) -> AutopilotView {
        self.observed
            .lock()
            .map(|o| o.view.clone())
            .unwrap_or_default()
    }

    fn event(&self, text: String) {
        tracing::info!("pilot: {text}");
        if let Ok(mut o) = self.observed.lock() {
            o.events.push(Event {
                t_us: fisheye_mocap::clock::now_us(),
                source: "pilot",
                text,
            });
        }
    }

    fn setpoint(&self, p: &Vector3<f64>, v: &Vector3<f64>) {
        let ignore = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
        self.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            SET_POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: 0,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                vx: v.x as f32,
                vy: v.y as f32,
                vz: v.z as f32,
                type_mask: ignore,
                target_system: 1,
                target_component: 1,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                ..Default::default()
            },
        ));
    }

    /// Waits for `done` while sending `keep` every setpoint period; `Err` after `timeout_s`.
    fn wait(
        &self,
        what: &str,
        timeout_s: f64,
        mut keep: impl FnMut(&Self, f64),
        mut done: impl FnMut(&AutopilotView, f64) -> bool,
    ) -> Result<(), String> {
        let start = Instant::now();
        loop {
            let t = start.elapsed().as_secs_f64();
            let v = self.view();
            if done(&v, t) {
                return Ok(());
            }
            if t > timeout_s {
                return Err(format!(
                    "{what}: not done within {timeout_s:.0} s (the autopilot last said: {})",
                    v.last_statustext.as_deref().unwrap_or("nothing")
                ));
            }
            keep(self, t);
            std::thread::sleep(SETPOINT_PERIOD);
        }
    }

    fn set_mode(&self, custom_main: u32) {
        self.command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [
                MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
                custom_main as f32,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        );
    }

    /// Flies `mission`; the phases are published as it goes. `home_llh` (lat, lon degrees,
    /// altitude metres) is set as home on ArduPilot before arming.
    pub fn fly(&self, mission: &Mission, home_llh: Option<(f64, f64, f64)>) -> MissionOutcome {
        let mut home = Vector3::zeros();
        let r = self.fly_steps(mission, &mut home, home_llh);
        if let Err(e) = &r {
            self.event(format!("mission failed: {e}"));
            // Whatever happened, bring it down.
            if self.view().armed {
                self.land_command();
                let _ = self.wait(
                    "landing after the failure",
                    LAND_TIMEOUT_S,
                    |_, _| {},
                    |v, _| !v.armed,
                );
            }
        }
        self.phase.set(Phase::Ground);
        self.done.store(true, Ordering::Relaxed);
        MissionOutcome {
            completed: r.is_ok(),
            failure: r.err(),
            takeoff_point_ned: [home.x, home.y, home.z],
        }
    }

    fn land_command(&self) {
        match self.sim {
            Simulator::ArduPilot => self.set_mode(ARDUPILOT_LAND),
            Simulator::Px4 => self.command(
                MavCmd::MAV_CMD_NAV_LAND,
                [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
            ),
        }
    }

    fn fly_steps(
        &self,
        m: &Mission,
        home: &mut Vector3<f64>,
        home_llh: Option<(f64, f64, f64)>,
    ) -> Result<(), String> {
        self.phase.set(Phase::Ground);
        self.wait(
            "heartbeat",
            30.0,
            |_, _| {},
            |v, _| v.heartbeat_at.is_some(),
        )?;
        let first_heartbeat = Instant::now();
        self.await_estimate("a local position estimate (LOCAL_POSITION_NED)")?;
        self.event("local position estimate available".into());
        let here = |v: &AutopilotView| v.local.map(|l| l.0).unwrap_or_default();
        *home = here(&self.view());
        let mut ground = m.ground_s;
        if self.sim == Simulator::Px4 {
            let settle = PX4_TIMESYNC_SETTLE_S - first_heartbeat.elapsed().as_secs_f64();
            if settle > ground {
                self.event(format!(
                    "{settle:.0} s on the ground for PX4's TIMESYNC to converge (until then it stamps vision on arrival)"
                ));
                ground = settle;
            }
        }
        let h0 = *home;
        let keep_ground = |p: &Self, _t: f64| {
            if p.sim == Simulator::Px4 {
                p.setpoint(&h0, &Vector3::zeros());
            }
        };
        self.wait("ground time", ground + 1.0, keep_ground, |_, t| t >= ground)?;
        if m.reboot_on_ground {
            self.reboot(m)?;
        }
        *home = here(&self.view());
        let target = Vector3::new(home.x, home.y, home.z - m.altitude_m);
        // Mode and arming, retried while pre-arm checks refuse.
        let arm_start = Instant::now();
        let mut last_try: Option<Instant> = None;
        let sp = target;
        let arm_keep = |p: &Self, _t: f64| {
            if p.sim == Simulator::Px4 {
                // Offboard wants setpoints first; the take-off target itself.
                p.setpoint(&sp, &Vector3::zeros());
            }
            if last_try.is_none_or(|t| t.elapsed() > Duration::from_secs(2)) {
                if let (Simulator::ArduPilot, Some((lat, lon, alt))) = (p.sim, home_llh) {
                    // Without GPS, ArduPilot may set no home of its own ("AHRS: waiting for
                    // home" refuses to arm): as a ground station would, set it at the origin.
                    p.command(
                        MavCmd::MAV_CMD_DO_SET_HOME,
                        [0.0, 0.0, 0.0, 0.0, lat as f32, lon as f32, alt as f32],
                    );
                }
                match p.sim {
                    Simulator::ArduPilot => p.set_mode(ARDUPILOT_GUIDED),
                    Simulator::Px4 => p.set_mode(PX4_OFFBOARD_MAIN),
                }
                p.command(
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                );
                last_try = Some(Instant::now());
            }
        };
        self.wait("arming", ARM_TIMEOUT_S, arm_keep, |v, _| v.armed)?;
        self.event(format!(
            "armed after {:.1} s",
            arm_start.elapsed().as_secs_f64()
        ));
        self.phase.set(Phase::Takeoff);
        if self.sim == Simulator::ArduPilot {
            self.command(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [0.0, 0.0, 0.0, f32::NAN, 0.0, 0.0, m.altitude_m as f32],
            );
        }
        let mut settled: Option<f64> = None;
        self.wait(
            "take-off",
            TAKEOFF_TIMEOUT_S,
            |p, _| {
                if p.sim == Simulator::Px4 {
                    p.setpoint(&sp, &Vector3::zeros());
                }
            },
            |v, t| {
                if !v.armed {
                    return false;
                }
                let near = v
                    .local
                    .is_some_and(|l| (l.0 - sp).norm() < TAKEOFF_TOLERANCE_M && l.1.norm() < 0.2);
                match (near, settled) {
                    (true, None) => {
                        settled = Some(t);
                        false
                    }
                    (true, Some(t0)) => t - t0 > 1.0,
                    (false, _) => {
                        settled = None;
                        false
                    }
                }
            },
        )?;
        self.check_armed("take-off")?;
        self.event(format!("at {:.2} m", m.altitude_m));
        self.phase.set(Phase::Hold);
        self.wait(
            "hold",
            m.hold_s + 1.0,
            |p, _| p.setpoint(&sp, &Vector3::zeros()),
            |_, t| t >= m.hold_s,
        )?;
        self.check_armed("hold")?;
        if !m.waypoints.is_empty() {
            self.phase.set(Phase::Square);
            let mut from = sp;
            for (i, w) in m.waypoints.iter().enumerate() {
                let to = Vector3::new(home.x + w[0], home.y + w[1], sp.z);
                let d = to - from;
                let leg_s = d.norm() / m.speed_mps;
                let vel = if leg_s > 0.0 {
                    d / leg_s
                } else {
                    Vector3::zeros()
                };
                let f = from;
                self.wait(
                    &format!("leg {}", i + 1),
                    leg_s + m.dwell_s + 1.0,
                    |p, t| {
                        if t < leg_s {
                            p.setpoint(&(f + vel * t), &vel);
                        } else {
                            p.setpoint(&to, &Vector3::zeros());
                        }
                    },
                    |_, t| t >= leg_s + m.dwell_s,
                )?;
                self.check_armed(&format!("leg {}", i + 1))?;
                from = to;
            }
        }
        self.phase.set(Phase::Landing);
        self.event("landing".into());
        self.land_command();
        let mut last = Instant::now();
        self.wait(
            "landing and disarming",
            LAND_TIMEOUT_S,
            |p, _| {
                if last.elapsed() > Duration::from_secs(3) {
                    p.land_command();
                    last = Instant::now();
                }
            },
            |v, _| !v.armed,
        )?;
        self.event("disarmed on the ground".into());
        self.phase.set(Phase::Ground);
        self.wait(
            "after landing",
            m.after_s + 1.0,
            |_, _| {},
            |_, t| t >= m.after_s,
        )?;
        Ok(())
    }

    /// Asks for the autopilot's own estimate to be streamed to us (LOCAL_POSITION_NED,
    /// ESTIMATOR_STATUS, EXTENDED_SYS_STATE), and waits for the first one.
    fn await_estimate(&self, what: &str) -> Result<(), String> {
        for (id, hz) in [(32u32, 50.0f64), (230, 10.0), (245, 5.0)] {
            self.send(&fisheye_mocap::link::messages::set_message_interval(
                1, id, hz,
            ));
        }
        self.wait(what, 60.0, |_, _| {}, |v, _| v.local.is_some())
    }

    /// Reboots the autopilot on the ground and waits until it is back with a local position
    /// estimate, then `ground_s` more (the estimator settles, the daemon sends the origin
    /// again).
    fn reboot(&self, m: &Mission) -> Result<(), String> {
        self.event("rebooting the autopilot".into());
        let asked = Instant::now();
        let mut last = None::<Instant>;
        // Gone: no heartbeat for a second (the SITL re-executes itself).
        self.wait(
            "the autopilot to go down after MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN",
            20.0,
            |p, _| {
                if last.is_none_or(|t| t.elapsed() > Duration::from_secs(2)) {
                    p.command(
                        MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    );
                    last = Some(Instant::now());
                }
            },
            |v, _| {
                v.heartbeat_at
                    .is_none_or(|h| h.elapsed() > Duration::from_secs(1))
            },
        )?;
        self.event(format!(
            "the autopilot went down after {:.1} s",
            asked.elapsed().as_secs_f64()
        ));
        if let Ok(mut o) = self.observed.lock() {
            o.view.local = None;
            o.view.heartbeat_at = None;
        }
        self.wait(
            "the autopilot back after the reboot",
            REBOOT_TIMEOUT_S,
            |_, _| {},
            |v, _| v.heartbeat_at.is_some(),
        )?;
        if let Ok(mut o) = self.observed.lock() {
            o.reboots += 1;
        }
        self.event(format!(
            "the autopilot is back after {:.1} s",
            asked.elapsed().as_secs_f64()
        ));
        self.await_estimate("a local position estimate after the reboot")?;
        self.event("local position estimate available again".into());
        let ground = m.ground_s;
        self.wait(
            "ground time after the reboot",
            ground + 1.0,
            |_, _| {},
            |_, t| t >= ground,
        )
    }

    fn check_armed(&self, step: &str) -> Result<(), String> {
        let v = self.view();
        if v.armed {
            Ok(())
        } else {
            Err(format!(
                "{step}: the autopilot disarmed (it last said: {})",
                v.last_statustext.as_deref().unwrap_or("nothing")
            ))
        }
    }
}

/// ArduCopter's GUIDED and LAND custom modes.
const ARDUPILOT_GUIDED: u32 = 4;
const ARDUPILOT_LAND: u32 = 9;
/// PX4's OFFBOARD main mode.
const PX4_OFFBOARD_MAIN: u32 = 6;

fn read_loop(
    slot: &Mutex<Conn>,
    address: &str,
    observed: &Shared,
    phase: &PhaseCell,
    done: &AtomicBool,
) {
    let Some(mut conn) = slot.lock().ok().map(|c| c.clone()) else {
        return;
    };
    loop {
        let (h, msg) = match conn.recv() {
            Ok(x) => x,
            Err(e) if link_closed(&e) => {
                // The autopilot closed the link (a SITL that rebooted): connect again, unless
                // the mission is over (a stale client would hold the next SITL's port).
                let c = match connect_retrying(address, "pilot link", RECONNECT_TIMEOUT, Some(done))
                {
                    Ok(c) => c,
                    Err(e) => {
                        if !done.load(Ordering::Relaxed) {
                            tracing::warn!(error = %e, "pilot: the link is gone");
                        }
                        return;
                    }
                };
                if let Ok(mut s) = slot.lock() {
                    *s = c.clone();
                }
                if let Ok(mut o) = observed.lock() {
                    o.events.push(Event {
                        t_us: fisheye_mocap::clock::now_us(),
                        source: "pilot",
                        text: format!("pilot link to {address} open again"),
                    });
                }
                conn = c;
                continue;
            }
            Err(_) => continue,
        };
        if h.system_id != 1 {
            continue;
        }
        let now = fisheye_mocap::clock::now_us();
        let Ok(mut o) = observed.lock() else { return };
        match msg {
            MavMessage::HEARTBEAT(hb) if h.component_id == 1 => {
                let armed = hb
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                if o.view.heartbeat_at.is_some()
                    && (armed != o.view.armed || hb.custom_mode != o.view.custom_mode)
                {
                    let text = format!(
                        "{} , custom mode {:#x}",
                        if armed { "armed" } else { "disarmed" },
                        hb.custom_mode
                    );
                    o.events.push(Event {
                        t_us: now,
                        source: "heartbeat",
                        text,
                    });
                }
                o.view.armed = armed;
                o.view.custom_mode = hb.custom_mode;
                o.view.heartbeat_at = Some(Instant::now());
            }
            MavMessage::LOCAL_POSITION_NED(l) => {
                let p = Vector3::new(f64::from(l.x), f64::from(l.y), f64::from(l.z));
                let v = Vector3::new(f64::from(l.vx), f64::from(l.vy), f64::from(l.vz));
                // PX4 streams an uninitialised local position (1e9 m) before its estimator runs.
                let sane = p.iter().chain(v.iter()).all(|x| x.is_finite()) && p.norm() < 1e3;
                if sane {
                    o.view.local = Some((p, v, now));
                    o.local.push((now, p, v, phase.get()));
                }
            }
            MavMessage::ESTIMATOR_STATUS(e) => {
                let flags = e.flags.bits();
                if o.estimator.last().is_none_or(|l| l.1 != flags) {
                    o.events.push(Event {
                        t_us: now,
                        source: "estimator",
                        text: format!("ESTIMATOR_STATUS flags {flags:#06x}"),
                    });
                }
                o.estimator
                    .push((now, flags, e.pos_horiz_ratio, e.pos_vert_ratio));
            }
            MavMessage::STATUSTEXT(s) => {
                let text = s
                    .text
                    .to_str()
                    .unwrap_or("(not UTF-8)")
                    .trim_end_matches('\0')
                    .to_string();
                o.view.last_statustext = Some(text.clone());
                o.events.push(Event {
                    t_us: now,
                    source: "statustext",
                    text,
                });
            }
            MavMessage::COMMAND_ACK(a) => {
                if a.result != MavResult::MAV_RESULT_ACCEPTED
                    && a.result != MavResult::MAV_RESULT_IN_PROGRESS
                {
                    o.events.push(Event {
                        t_us: now,
                        source: "command_ack",
                        text: format!("{:?}: {:?}", a.command, a.result),
                    });
                }
                o.view.last_ack = Some((a.command, a.result));
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missions_parse_and_bad_ones_name_the_field() {
        assert_eq!(Mission::parse("square").unwrap().waypoints.len(), 4);
        assert!(Mission::parse("hover").unwrap().waypoints.is_empty());
        let dir = std::env::temp_dir().join(format!("fm-mission-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("m.toml");
        std::fs::write(
            &p,
            "altitude_m = 1.5\nhold_s = 10\nwaypoints = [[0.5, 0.0]]\n",
        )
        .unwrap();
        let m = Mission::parse(p.to_str().unwrap()).unwrap();
        assert_eq!(m.altitude_m, 1.5);
        assert_eq!(m.speed_mps, 0.5);
        std::fs::write(&p, "altitude_m = 9\nhold_s = 10\n").unwrap();
        let e = Mission::parse(p.to_str().unwrap()).unwrap_err();
        assert!(e.contains("altitude_m"), "{e}");
        std::fs::write(&p, "altitude_m = 1\nhold = 10\n").unwrap();
        assert!(Mission::parse(p.to_str().unwrap()).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
        // 25 s take-off budget + 30 s hold + 4 m at 0.5 m/s + 4 x 5 s.
        assert!((Mission::square().flight_s() - (25.0 + 30.0 + 8.0 + 20.0)).abs() < 1e-9);
    }
}
