//! A two-camera config and frame synthesis for daemon tests.
#![allow(dead_code)]

use fisheye_mocap::camera::Camera;
use fisheye_mocap::config::Config;
use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::RoomPoint;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::Rng;

use super::spots::{render, Spot};

/// Camera -> room rotation of a camera looking along `forward` with image up along room +Z.
pub fn looking(forward: Vector3<f64>) -> [f64; 4] {
    let z = forward.normalize();
    let y = (-Vector3::z() - z * (-Vector3::z()).dot(&z)).normalize();
    let x = y.cross(&z);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let q = UnitQuaternion::from_rotation_matrix(&r);
    [q.w, q.i, q.j, q.k]
}

/// Config text: two 800x800 Kannala-Brandt cameras on two walls, a light 3 cm above the CoG.
pub fn config_text(listen: &str, link: &str, extra_link: &str) -> String {
    let q1 = looking(Vector3::new(1.0, 0.0, 0.0));
    let q2 = looking(Vector3::new(0.0, 1.0, 0.0));
    format!(
        r#"
[room]
heading_deg = 0.0

[[cameras]]
name = "west"
id = 0
width = 800
height = 800
lens = {{ model = "kannala_brandt", fx = 254.6, fy = 254.1, cx = 399.7, cy = 400.4, k = [0.0213, -0.0042, 0.00061, -0.000052] }}
pose = {{ centre_m = [-3.0, 0.2, 1.0], rotation_wxyz = [{}, {}, {}, {}] }}

[[cameras]]
name = "south"
id = 1
width = 800
height = 800
lens = {{ model = "kannala_brandt", fx = 254.6, fy = 254.1, cx = 399.7, cy = 400.4, k = [0.0213, -0.0042, 0.00061, -0.000052] }}
pose = {{ centre_m = [0.1, -3.5, 1.0], rotation_wxyz = [{}, {}, {}, {}] }}

[vehicle]
light_offset_frd_m = [0.0, 0.0, -0.03]

[stream]
listen = "{listen}"
ack = true

[link]
address = "{link}"
timestamps = "source"
rate_hz = 50.0
{extra_link}
"#,
        q1[0], q1[1], q1[2], q1[3], q2[0], q2[1], q2[2], q2[3]
    )
}

pub fn config(listen: &str, link: &str, extra_link: &str) -> Config {
    Config::parse(
        &config_text(listen, link, extra_link),
        std::path::Path::new("test.toml"),
    )
    .unwrap()
}

/// Sends frame group `k` (capture time `t_us`) of a light at `p` to every camera over the
/// frame stream and waits for each camera's acknowledgement (lockstep, as the SITL runs).
pub async fn send_group_lockstep<R: Rng>(
    sock: &mut tokio::net::TcpStream,
    cams: &[Camera],
    p: &Vector3<f64>,
    k: u64,
    t_us: u64,
    rng: &mut R,
) {
    send_lights_lockstep(sock, cams, std::slice::from_ref(p), k, t_us, rng).await;
}

/// The frame a camera takes of a light at `p` (room frame).
pub fn frame_of<R: Rng>(cam: &Camera, p: &Vector3<f64>, seq: u64, t_us: u64, rng: &mut R) -> Frame {
    frame_of_lights(cam, std::slice::from_ref(p), seq, t_us, rng)
}

/// The frame a camera takes of lights at `ps` (room frame; one spot each, as bright as
/// [`frame_of`]'s).
pub fn frame_of_lights<R: Rng>(
    cam: &Camera,
    ps: &[Vector3<f64>],
    seq: u64,
    t_us: u64,
    rng: &mut R,
) -> Frame {
    let spots: Vec<Spot> = ps
        .iter()
        .filter_map(|p| cam.project_room(&RoomPoint(*p)))
        .map(|px| Spot {
            u: px.u,
            v: px.v,
            sigma: 1.2,
            peak: 200.0,
        })
        .collect();
    let mut f = Frame::new();
    render(&mut f, cam.width, cam.height, &spots, 5.0, 1.0, rng);
    f.seq = seq;
    f.timestamp_us = t_us;
    f
}

/// Sends frame group `k` (capture time `t_us`) of lights at `ps` to every camera over the
/// frame stream (TCP, a Unix socket) and waits for each camera's acknowledgement of it
/// (lockstep, as the SITL runs).
pub async fn send_lights_lockstep<S, R>(
    sock: &mut S,
    cams: &[Camera],
    ps: &[Vector3<f64>],
    k: u64,
    t_us: u64,
    rng: &mut R,
) where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
    R: Rng,
{
    use tokio::io::AsyncWriteExt;
    for (i, cam) in cams.iter().enumerate() {
        let f = frame_of_lights(cam, ps, k, t_us, rng);
        fisheye_mocap::source::stream::write_grey_frame(sock, i as u32, &f)
            .await
            .unwrap();
    }
    sock.flush().await.unwrap();
    for _ in 0..cams.len() {
        let (_, s) = tokio::time::timeout(
            std::time::Duration::from_secs(5),
            fisheye_mocap::source::stream::read_ack(sock),
        )
        .await
        .unwrap()
        .unwrap();
        assert_eq!(s, k);
    }
}

/// Config text with `[[vehicles]]` instead of `[vehicle]` and `[link]`: [`config_text`]'s room,
/// cameras and stream, and one entry per `(name, light z offset, pad, link address)`.
pub fn fleet_config_text(listen: &str, vehicles: &[(&str, [f64; 3], &str)]) -> String {
    let base = config_text(listen, "udpout:127.0.0.1:9", "");
    let start = base.find("[vehicle]").unwrap();
    let stream = base.find("[stream]").unwrap();
    let link = base.find("[link]").unwrap();
    let mut text = format!("{}{}", &base[..start], &base[stream..link]);
    for (name, pad, address) in vehicles {
        text.push_str(&format!(
            "\n[[vehicles]]\nname = \"{name}\"\nlight_offset_frd_m = [0.0, 0.0, -0.03]\nstart_position_m = [{}, {}, {}]\n[vehicles.link]\naddress = \"{address}\"\ntimestamps = \"source\"\nrate_hz = 50.0\n",
            pad[0], pad[1], pad[2]
        ));
    }
    text
}

/// Streams frames `first..first + n` of a light moving near the room centre to a daemon, waiting for each
/// frame's acknowledgement; returns the capture times and light positions.
pub async fn feed(
    addr: std::net::SocketAddr,
    cams: &[Camera],
    first: u64,
    n: u64,
    seed: u64,
) -> Vec<(u64, Vector3<f64>)> {
    let mut sock = tokio::net::TcpStream::connect(addr).await.unwrap();
    sock.set_nodelay(true).unwrap();
    feed_stream(&mut sock, cams, first, n, seed).await
}

/// [`feed`] over any connected stream (TCP, Unix socket).
pub async fn feed_stream<S>(
    sock: &mut S,
    cams: &[Camera],
    first: u64,
    n: u64,
    seed: u64,
) -> Vec<(u64, Vector3<f64>)>
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut sent = Vec::new();
    for k in first..first + n {
        let t = 1_000_000 + k * 33_333;
        let p = Vector3::new(0.2 + 0.01 * k as f64, -0.3, 1.1);
        send_lights_lockstep(sock, cams, std::slice::from_ref(&p), k, t, &mut rng).await;
        sent.push((t, p));
    }
    sent
}

/// Every MAVLink 2 message in a datagram.
pub fn decode(buf: &[u8]) -> Vec<(mavlink::MavHeader, mavlink::dialects::common::MavMessage)> {
    let mut r = mavlink::MavlinkReader::new(buf);
    let mut out = Vec::new();
    while let Ok(m) =
        r.read_message::<mavlink::dialects::common::MavMessage>(mavlink::MavlinkVersion::V2)
    {
        out.push(m);
    }
    out
}

/// A fake autopilot's HEARTBEAT (system 1, component 1), encoded.
pub fn autopilot_heartbeat(autopilot: mavlink::dialects::common::MavAutopilot) -> Vec<u8> {
    use mavlink::dialects::common::{MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};
    let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    });
    from_autopilot(&msg, 0)
}

/// `msg` encoded as MAVLink 2 from a fake autopilot (system 1, component 1).
pub fn from_autopilot(msg: &mavlink::dialects::common::MavMessage, sequence: u8) -> Vec<u8> {
    let mut v = Vec::new();
    let h = mavlink::MavHeader {
        system_id: 1,
        component_id: 1,
        sequence,
    };
    mavlink::write_v2_msg(&mut v, h, msg).unwrap();
    v
}

/// Amber's LEDs (paper-6dof's 450 mm constellation) and cyan's (its own, no triangle alike),
/// body FRD.
pub const AMBER: [[f64; 3]; 4] = [
    [0.224, 0.0, -0.032],
    [-0.112, 0.16, 0.096],
    [-0.144, -0.16, -0.064],
    [0.032, 0.048, -0.224],
];
pub const CYAN: [[f64; 3]; 4] = [
    [0.165, 0.052, -0.025],
    [-0.149, 0.205, 0.048],
    [-0.1, -0.227, 0.004],
    [0.042, -0.052, -0.197],
];
