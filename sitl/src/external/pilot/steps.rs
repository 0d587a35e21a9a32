//! The steps of a mission, one after another, each with its timeout and the reason it failed:
//! the estimate awaited, mode, arming, take-off, the legs, landing; a reboot when asked.

use std::time::{Duration, Instant};

use mavlink::dialects::common::MavCmd;
use nalgebra::Vector3;

use super::{
    AutopilotView, Mission, Phase, Pilot, ARDUPILOT_GUIDED, ARM_TIMEOUT_S, LAND_TIMEOUT_S,
    PX4_OFFBOARD_MAIN, PX4_TIMESYNC_SETTLE_S, REBOOT_TIMEOUT_S, TAKEOFF_TIMEOUT_S,
    TAKEOFF_TOLERANCE_M,
};
use crate::external::Simulator;

impl Pilot {
    pub(super) fn fly_steps(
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
        if m.yaw_turn_deg != 0.0 {
            let rate = super::mission::YAW_TURN_RATE_DEG_S.to_radians() * m.yaw_turn_deg.signum();
            let turn_s = m.yaw_turn_deg.abs() / super::mission::YAW_TURN_RATE_DEG_S;
            self.event(format!("turning {:.0} degrees in place", m.yaw_turn_deg));
            self.wait(
                "yaw turn",
                turn_s + 3.0,
                |p, t| {
                    if t < turn_s {
                        p.setpoint_turning(&sp, &Vector3::zeros(), Some(rate));
                    } else {
                        p.setpoint(&sp, &Vector3::zeros());
                    }
                },
                |_, t| t >= turn_s + 2.0,
            )?;
            self.check_armed("yaw turn")?;
        }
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
    pub(super) fn await_estimate(&self, what: &str) -> Result<(), String> {
        // LOCAL_POSITION_NED, ATTITUDE, ESTIMATOR_STATUS, EXTENDED_SYS_STATE.
        for (id, hz) in [(32u32, 50.0f64), (30, 50.0), (230, 10.0), (245, 5.0)] {
            self.send(&fisheye_mocap::link::messages::set_message_interval(
                1, id, hz,
            ));
        }
        self.wait(what, 60.0, |_, _| {}, |v, _| v.local.is_some())
    }

    /// Reboots the autopilot on the ground and waits until it is back with a local position
    /// estimate, then `ground_s` more (the estimator settles, the daemon sends the origin
    /// again).
    pub(super) fn reboot(&self, m: &Mission) -> Result<(), String> {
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

    pub(super) fn check_armed(&self, step: &str) -> Result<(), String> {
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
