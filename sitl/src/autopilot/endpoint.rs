//! The autopilot's MAVLink side, on a UDP socket (as a PX4 SITL's offboard port would be):
//! HEARTBEAT at 1 Hz and ATTITUDE at 50 Hz of simulated time, TIMESYNC requests answered at once
//! on the simulated clock, VISION_POSITION_ESTIMATE (and ODOMETRY) in.

use std::io;
use std::net::{SocketAddr, UdpSocket};

use fisheye_mocap::geometry::RoomToNed;
use fisheye_mocap::link::messages;
use mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, ATTITUDE_DATA, HEARTBEAT_DATA,
    TIMESYNC_DATA,
};
use mavlink::{MavHeader, MavlinkVersion};
use nalgebra::{Matrix3, Vector3};

/// A vision position as the autopilot receives it, converted to the room frame.
#[derive(Debug, Clone, Copy)]
pub struct Vision {
    pub usec: u64,
    pub pos_room: Vector3<f64>,
    pub cov_room: Matrix3<f64>,
    pub reset_counter: u8,
    /// The message's yaw (NED, radians) and its variance (rad^2).
    pub yaw_ned: f64,
    pub yaw_var: f64,
}

pub struct Endpoint {
    sock: UdpSocket,
    peer: Option<SocketAddr>,
    seq: u8,
    room: RoomToNed,
    buf: Vec<u8>,
    pub vision_received: u64,
    pub attitude_requested: bool,
    /// The link is cut (the fault suite): nothing goes out, whatever comes in is lost.
    pub cut: bool,
}

impl Endpoint {
    pub fn bind(room: RoomToNed) -> io::Result<Self> {
        let sock = UdpSocket::bind("127.0.0.1:0")?;
        sock.set_nonblocking(true)?;
        Ok(Self {
            sock,
            peer: None,
            seq: 0,
            room,
            buf: vec![0u8; 4096],
            vision_received: 0,
            attitude_requested: false,
            cut: false,
        })
    }

    pub fn port(&self) -> io::Result<u16> {
        Ok(self.sock.local_addr()?.port())
    }

    fn send(&mut self, msg: &MavMessage) {
        let Some(peer) = self.peer.filter(|_| !self.cut) else {
            return;
        };
        self.seq = self.seq.wrapping_add(1);
        let mut out = Vec::with_capacity(300);
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: self.seq,
        };
        if mavlink::write_v2_msg(&mut out, h, msg).is_ok() {
            let _ = self.sock.send_to(&out, peer);
        }
    }

    pub fn send_heartbeat(&mut self) {
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }));
    }

    /// ATTITUDE from a body FLU -> room rotation, expressed FRD -> NED.
    pub fn send_attitude(
        &mut self,
        att_room: &nalgebra::UnitQuaternion<f64>,
        rates_flu: &Vector3<f64>,
        t_us: u64,
    ) {
        let flip = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
        let r = self.room.rotation().matrix() * att_room.to_rotation_matrix().matrix() * flip;
        let (roll, pitch, yaw) = nalgebra::Rotation3::from_matrix_unchecked(r).euler_angles();
        self.send(&MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: (t_us / 1000) as u32,
            roll: roll as f32,
            pitch: pitch as f32,
            yaw: yaw as f32,
            rollspeed: rates_flu.x as f32,
            pitchspeed: -rates_flu.y as f32,
            yawspeed: -rates_flu.z as f32,
        }));
    }

    /// Reads everything waiting; answers TIMESYNC; returns the vision positions.
    pub fn poll(&mut self, now_us: u64) -> Vec<Vision> {
        let mut out = Vec::new();
        while let Ok((n, from)) = self.sock.recv_from(&mut self.buf) {
            if self.cut {
                continue;
            }
            self.peer = Some(from);
            let data = self.buf[..n].to_vec();
            let mut r = mavlink::MavlinkReader::new(data.as_slice());
            while let Ok((_, msg)) = r.read_message::<MavMessage>(MavlinkVersion::V2) {
                match msg {
                    MavMessage::VISION_POSITION_ESTIMATE(v) => {
                        if let Some((ned, cov_ned)) = messages::decode_vision_position(&v) {
                            self.vision_received += 1;
                            out.push(Vision {
                                usec: v.usec,
                                pos_room: self.room.vector_from_ned(&ned),
                                cov_room: self.room.covariance_from_ned(&cov_ned),
                                reset_counter: v.reset_counter,
                                yaw_ned: f64::from(v.yaw),
                                yaw_var: f64::from(v.covariance[messages::upper_index(5, 5)]),
                            });
                        }
                    }
                    MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                        self.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
                            tc1: (now_us * 1000) as i64,
                            ts1: t.ts1,
                            target_system: 0,
                            target_component: 0,
                        }));
                    }
                    MavMessage::COMMAND_LONG(c) if c.param1 == 30.0 => {
                        self.attitude_requested = true
                    }
                    _ => {}
                }
            }
        }
        out
    }
}
