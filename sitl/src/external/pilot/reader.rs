//! The pilot's reader: what the autopilot says (HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE,
//! STATUSTEXT, COMMAND_ACK, ESTIMATOR_STATUS), kept for the pilot and the recorder; it connects again when
//! the link drops (an autopilot reboot), until the mission is over.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use mavlink::dialects::common::{MavMessage, MavModeFlag, MavResult};
use nalgebra::Vector3;

use super::{Event, PhaseCell, Shared};
use crate::external::{connect_retrying, link_closed, Conn, RECONNECT_TIMEOUT};

pub(super) fn read_loop(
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
            MavMessage::ATTITUDE(a) if h.component_id == 1 => {
                let yaw = f64::from(a.yaw);
                if yaw.is_finite() {
                    o.view.yaw = Some(yaw);
                    o.attitude.push((now, yaw));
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
