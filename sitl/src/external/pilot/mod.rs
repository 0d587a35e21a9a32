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

use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, PositionTargetTypemask,
    COMMAND_LONG_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::MavHeader;
use nalgebra::Vector3;

mod mission;
mod reader;
mod steps;

pub use mission::Mission;
use reader::read_loop;

use super::{connect_retrying, Conn, Simulator};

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
    /// The autopilot's yaw (ATTITUDE), radians.
    pub yaw: Option<f64>,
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
    /// (arrival us, yaw) of ATTITUDE: the autopilot's heading, radians.
    pub attitude: Vec<(u64, f64)>,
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
        self.setpoint_turning(p, v, None);
    }

    /// A setpoint that also turns the heading at `yaw_rate` (rad/s, clockwise seen from above,
    /// as NED yaw grows) when given.
    fn setpoint_turning(&self, p: &Vector3<f64>, v: &Vector3<f64>, yaw_rate: Option<f64>) {
        let mut ignore = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE;
        if yaw_rate.is_none() {
            ignore |= PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
        }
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
                yaw_rate: yaw_rate.unwrap_or(0.0) as f32,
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
}

/// ArduCopter's GUIDED and LAND custom modes.
const ARDUPILOT_GUIDED: u32 = 4;
const ARDUPILOT_LAND: u32 = 9;
/// PX4's OFFBOARD main mode.
const PX4_OFFBOARD_MAIN: u32 = 6;
