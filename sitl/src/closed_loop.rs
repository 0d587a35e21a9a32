//! The closed loop: the simulated quadrotor flies the scenario's trajectory on the built-in
//! autopilot, whose only position source is the daemon's VISION_POSITION_ESTIMATE.
//!
//! The run takes the camera poses calibrated from rendered pattern images and the learned
//! static lights ([`Setup`], made once per run, as a user would), writes the daemon config they
//! give (`daemon.toml` in the run directory) and starts the
//! daemon's own pipeline inside this process; the harness talks to it only through its two
//! sockets, the frame stream and MAVLink, exactly as to a separate daemon. Clock: lockstep.
//! Physics runs at 600 Hz; at each camera frame the harness renders every camera, streams the
//! frames, waits for their acknowledgements and then for the estimate of that capture time (or a
//! timeout when there is none, e.g. while the light is lost), so runs are deterministic and
//! independent of machine load.

use std::fmt::Write as _;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use fisheye_mocap::camera::Lens;
use fisheye_mocap::daemon::{Daemon, DaemonOptions};
use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::math::wrap_angle;
use fisheye_mocap::geometry::RoomToNed;
use fisheye_mocap::source::stream;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use crate::autopilot::ahrs::Ahrs;
use crate::autopilot::control::Controller;
use crate::autopilot::endpoint::Endpoint;
use crate::autopilot::estimator::Estimator;
use crate::daemon_config::daemon_config;
use crate::measure::{flight_pattern_lights, scene_lights_of, seen_by, Setup};
use crate::render::Renderer;
use crate::scenario::Scenario;
use crate::vehicle::{imu_sample, ImuParams, Quad, QuadParams};
use fisheye_mocap::report::inputs::cov_upper_csv;
use fisheye_mocap::report::metrics::ErrorTable;

/// Physics rate, Hz.
pub const PHYSICS_HZ: u64 = 600;
/// How long to wait for the daemon's estimate of a frame, wall-clock.
pub(crate) const ESTIMATE_TIMEOUT: Duration = Duration::from_millis(60);
/// The AHRS's heading error at start when no compass aligns it, degrees.
const UNALIGNED_HEADING_DEG: f64 = 10.0;
/// The AHRS's heading gain on our yaw, 1/s.
const VISION_HEADING_GAIN: f64 = 3.0;
/// Heading sensor noise, radians.
pub(crate) const HEADING_NOISE: f64 = 0.005;

#[derive(Debug, Clone)]
pub struct ClosedLoopOptions {
    pub duration: Option<f64>,
    pub out: PathBuf,
    pub progress: bool,
    /// Faults injected into the cameras (`fisheye-mocap-sitl faults`); none for a normal run.
    pub faults: crate::faults::Injection,
    /// Serve the daemon's live view on this loopback address (`--ui`).
    pub ui: Option<String>,
    /// Serve VRPN from the daemon on this loopback address (`--vrpn`).
    pub vrpn: Option<String>,
    /// Where the autopilot's heading comes from.
    pub heading: HeadingSource,
    /// Run each camera in a camera-node process of its own (this `fisheye-mocap` binary),
    /// publishing over Zenoh on loopback to the daemon here, the fusion node (`--distributed`).
    pub distributed: Option<PathBuf>,
}

/// The autopilot's heading reference.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HeadingSource {
    /// A compass: the true heading with 0.005 rad of noise.
    #[default]
    Compass,
    /// The yaw in the daemon's VISION_POSITION_ESTIMATE (an LED constellation), no compass:
    /// each message's yaw corrects the AHRS against its own yaw at the capture time. The AHRS
    /// starts 10 degrees off (nothing aligns it before the first message).
    Vision,
}

/// The yaw (room frame, from +X toward +Y) in a VISION_POSITION_ESTIMATE of ours, when it
/// carries our own (its yaw variance far below the echoed one's).
fn vision_yaw_room(v: &crate::autopilot::endpoint::Vision) -> Option<f64> {
    let echoed = f64::from(fisheye_mocap::link::messages::ECHOED_ANGLE_VAR);
    (v.yaw_var.is_finite() && v.yaw_var < echoed / 10.0).then_some(-v.yaw_ned)
}

/// What one frame time gave the autopilot, for the fault suite.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FrameOutcome {
    pub t_us: u64,
    /// The estimate of this frame time arrived.
    pub vision: bool,
    /// Its distance from the true centre of gravity, metres (NaN without one).
    pub error_m: f64,
    /// Its largest sigma, metres (NaN without one).
    pub sigma_m: f64,
    pub reset_counter: u8,
    /// The autopilot's own position estimate's distance from the truth, metres.
    pub autopilot_error_m: f64,
    /// The autopilot was in its failsafe (no vision for too long).
    pub failsafe: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct ClosedLoopSummary {
    pub flight_s: f64,
    pub frames: u64,
    pub estimates_received: u64,
    pub estimates_fused: u64,
    /// Error of the true path against the reference (x, y, z, total), over the flight after the
    /// first second.
    pub tracking: ErrorTable,
    /// The autopilot's estimate against the truth.
    pub autopilot_estimate: ErrorTable,
    /// The daemon's estimates (as received, centre of gravity) against the truth at capture time.
    pub daemon_estimate: ErrorTable,
    /// The autopilot's heading source, and its yaw against the truth (degrees, after the
    /// first second).
    pub heading: HeadingSource,
    pub autopilot_yaw_deg: fisheye_mocap::report::metrics::Moments,
    /// The autopilot's tilt error (the angle between its and the true body up axis: roll and
    /// pitch together), degrees, after the first second.
    pub autopilot_tilt_deg: fisheye_mocap::report::metrics::Moments,
    pub failsafe_s: f64,
    /// With a constellation: the daemon's fixes that were poses and position-only ones.
    pub poses: u64,
    pub position_only: u64,
    pub wall_s: f64,
    pub real_time_factor: f64,
    /// Every frame time's outcome (not in summary.json).
    #[serde(skip)]
    pub outcomes: Vec<FrameOutcome>,
}

/// Writes one frame to the daemon's frame stream.
pub(crate) fn send_frame(
    sock: &mut TcpStream,
    camera: u32,
    f: &Frame,
    buf: &mut Vec<u8>,
) -> std::io::Result<()> {
    buf.clear();
    fisheye_mocap::source::stream::encode_grey_frame(camera, f, buf);
    sock.write_all(buf)
}

/// Reads one acknowledgement from the daemon's frame stream.
pub(crate) fn read_ack(sock: &mut TcpStream) -> std::io::Result<(u32, u64)> {
    let mut b = [0u8; 16];
    sock.read_exact(&mut b)?;
    stream::decode_ack(&b)
}

/// A TCP frame stream to `address`, with the lockstep's settings.
pub(crate) fn connect_stream(address: std::net::SocketAddr) -> anyhow::Result<TcpStream> {
    let sock = TcpStream::connect(address).context("daemon frame stream")?;
    sock.set_nodelay(true)?;
    sock.set_read_timeout(Some(Duration::from_secs(5)))?;
    Ok(sock)
}

/// `--distributed`: a `fisheye-mocap camera-node` process per camera, each with a frame stream
/// of its own on loopback (stopped when dropped).
#[derive(Default)]
struct CameraNodes {
    procs: Vec<std::process::Child>,
    ports: Vec<u16>,
}

impl CameraNodes {
    fn start(
        exe: &std::path::Path,
        out: &std::path::Path,
        cfg: &fisheye_mocap::config::Config,
    ) -> anyhow::Result<CameraNodes> {
        anyhow::ensure!(
            exe.is_file(),
            "{}: the camera-node binary is missing; build it with `cargo build --release` (the workspace puts it beside the harness)",
            exe.display()
        );
        let mut nodes = CameraNodes::default();
        let config = out.join("daemon.toml");
        for c in &cfg.cameras {
            let port = std::net::TcpListener::bind("127.0.0.1:0")?
                .local_addr()?
                .port();
            let log = std::fs::File::create(out.join(format!("camera-node-{}.log", c.name)))?;
            let child = std::process::Command::new(exe)
                .arg("camera-node")
                .arg("--config")
                .arg(&config)
                .args(["--camera", &c.name])
                .args(["--stream-listen", &format!("127.0.0.1:{port}")])
                .stdout(std::process::Stdio::null())
                .stderr(log)
                .spawn()
                .with_context(|| format!("{}: cannot start a camera node", exe.display()))?;
            nodes.procs.push(child);
            nodes.ports.push(port);
        }
        Ok(nodes)
    }

    /// Each node's frame stream, once it listens and the fusion node sees its cameras.
    fn connect(&mut self) -> anyhow::Result<Vec<TcpStream>> {
        let deadline = Instant::now() + Duration::from_secs(30);
        let mut socks = Vec::new();
        for (k, port) in self.ports.iter().enumerate() {
            let address: std::net::SocketAddr = ([127, 0, 0, 1], *port).into();
            loop {
                if let Ok(s) = connect_stream(address) {
                    socks.push(s);
                    break;
                }
                if let Some(Ok(Some(status))) = self.procs.get_mut(k).map(|p| p.try_wait()) {
                    anyhow::bail!(
                        "camera node {k} exited ({status}); see its log in the run directory"
                    );
                }
                anyhow::ensure!(
                    Instant::now() < deadline,
                    "camera node {k} did not listen on 127.0.0.1:{port} within 30 s"
                );
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        // Their Zenoh sessions reach the fusion node's after the streams are up.
        std::thread::sleep(Duration::from_millis(500));
        Ok(socks)
    }

    /// SIGTERM, then a wait of at most 5 s each.
    fn stop(&mut self) {
        for p in &self.procs {
            // SAFETY: kill(2) on our own child's pid.
            unsafe { libc::kill(p.id() as i32, libc::SIGTERM) };
        }
        for p in &mut self.procs {
            let t = Instant::now();
            while t.elapsed() < Duration::from_secs(5) {
                if let Ok(Some(_)) = p.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = p.kill();
            let _ = p.wait();
        }
        self.procs.clear();
    }
}

impl Drop for CameraNodes {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A received message's first columns in `vision.csv`:
/// `capture_us,x_m,y_m,z_m,cxx,cxy,cxz,cyy,cyz,czz,reset_counter` (room frame, metres).
pub(crate) fn vision_columns(v: &crate::autopilot::endpoint::Vision) -> String {
    let p = v.pos_room;
    format!(
        "{},{:.6},{:.6},{:.6},{},{}",
        v.usec,
        p.x,
        p.y,
        p.z,
        cov_upper_csv(&v.cov_room),
        v.reset_counter
    )
}

/// The daemon of `cfg` in this process, on a runtime of its own, writing its estimates to
/// `estimates` (one file per vehicle with `[[vehicles]]`: `estimates-NAME.csv`).
pub(crate) fn start_daemon(
    cfg: &fisheye_mocap::config::Config,
    estimates: &std::path::Path,
) -> anyhow::Result<(tokio::runtime::Runtime, Daemon)> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let daemon = rt.block_on(Daemon::start(
        cfg,
        &DaemonOptions {
            dry_run: false,
            status_interval: Duration::from_secs(3600),
            estimates_csv: Some(estimates.to_owned()),
            ..DaemonOptions::default()
        },
    ))?;
    Ok((rt, daemon))
}

/// Flies the scenario in closed loop.
pub fn run(
    sc: &Scenario,
    opts: &ClosedLoopOptions,
    lenses: &[Lens],
    setup: &Setup,
) -> anyhow::Result<ClosedLoopSummary> {
    let wall = Instant::now();
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("{}: cannot create", opts.out.display()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed ^ 0x5eed_c105);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let track_cams: Vec<_> = sc.tracking_cameras();
    let pattern_lights = flight_pattern_lights(sc);

    let room = RoomToNed::new(0.0);
    let mut endpoint = Endpoint::bind(room).context("autopilot UDP socket")?;
    let mut cfg = daemon_config(
        sc,
        lenses,
        &setup.calibrated.ours,
        &setup.statics,
        endpoint.port()?,
    );
    // With camera nodes: every camera's detections over Zenoh, the frames' own (simulated)
    // stamps passed through.
    if opts.distributed.is_some() {
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let mut z = fisheye_mocap::net::ZenohSettings::loopback(
            &format!("sitl-{}", std::process::id()),
            Some(&endpoint),
            Some(&endpoint),
        );
        z.time_base = fisheye_mocap::net::TimeBaseSetting::Source;
        cfg.zenoh = Some(z);
        for c in &mut cfg.cameras {
            c.source = fisheye_mocap::config::CameraSource::Zenoh;
        }
    }
    std::fs::write(opts.out.join("daemon.toml"), toml::to_string(&cfg)?).context("daemon.toml")?;
    cfg.ui = opts
        .ui
        .as_deref()
        .map(fisheye_mocap::ui::UiSettings::loopback);
    cfg.vrpn = opts
        .vrpn
        .as_ref()
        .map(|listen| fisheye_mocap::vrpn::VrpnSettings {
            listen: listen.clone(),
            allow_remote: false,
        });

    // What the daemon made of each frame (pose or position only, its rays, the raw fix),
    // beside what the autopilot received (vision.csv).
    let (rt, daemon) = start_daemon(&cfg, &opts.out.join("estimates.csv"))?;
    // The frame streams: the daemon's, or one per camera node.
    let mut nodes = match &opts.distributed {
        Some(exe) => CameraNodes::start(exe, &opts.out, &cfg)?,
        None => CameraNodes::default(),
    };
    let mut socks = if nodes.procs.is_empty() {
        vec![connect_stream(
            daemon
                .listening
                .tcp()
                .context("the SITL streams frames over TCP")?,
        )?]
    } else {
        nodes.connect()?
    };

    let duration = sc.trajectory.flown(opts.duration);
    let rate = sc.cameras[0].rate_hz;
    let steps_per_frame = ((PHYSICS_HZ as f64 / rate).round() as u64).max(1);
    let dt = 1.0 / PHYSICS_HZ as f64;
    let exposure = sc.cameras[0].exposure_ms * 1e-3;
    let lights_flu = sc.vehicle.lights_flu();
    let start = sc.trajectory.state(0.0);
    let mut quad = Quad::hovering(QuadParams::default(), start.pos, sc.trajectory.yaw(0.0));
    // The AHRS's yaw over the last second (capture times come back delayed), and the heading
    // correction the latest vision yaw gave.
    let mut yaw_history: std::collections::VecDeque<(u64, f64)> =
        std::collections::VecDeque::with_capacity(PHYSICS_HZ as usize);
    let mut heading_offset = 0.0;
    let mut yaw_err = Vec::new();
    let mut tilt_err = Vec::new();
    let imu = ImuParams::default();
    // Without a compass nothing aligns the heading at start: the AHRS starts
    // `UNALIGNED_HEADING_DEG` off and our yaw must bring it in.
    // Our yaw is some ten times less noisy than the compass: the AHRS trusts it more.
    let mut ahrs = match opts.heading {
        HeadingSource::Compass => Ahrs::new(quad.s.att),
        HeadingSource::Vision => Ahrs::new(
            nalgebra::UnitQuaternion::from_euler_angles(
                0.0,
                0.0,
                UNALIGNED_HEADING_DEG.to_radians(),
            ) * quad.s.att,
        )
        .with_heading_gain(VISION_HEADING_GAIN),
    };
    let mut est = Estimator::new(start.pos, 0);
    let mut ctl = Controller::default();
    let mut frame = Frame::new();
    let mut wire = Vec::new();
    let n_steps = (duration * PHYSICS_HZ as f64).round() as u64;

    // What the autopilot received: capture time, the estimate, the truth at capture time, and the
    // wall-clock latency from the capture's last frame written to the socket to the message read.
    let mut vision_csv = String::from("capture_us,x_m,y_m,z_m,cxx,cxy,cxz,cyy,cyz,czz,reset_counter,latency_us,true_x,true_y,true_z,attitude_echoed\n");
    let mut sent: std::collections::VecDeque<(u64, Instant, Vector3<f64>)> =
        std::collections::VecDeque::with_capacity(64);
    let mut log_received =
        |v: &crate::autopilot::endpoint::Vision,
         sent: &std::collections::VecDeque<(u64, Instant, Vector3<f64>)>| {
            let Some((_, at, truth)) = sent.iter().find(|(t, _, _)| *t == v.usec) else {
                return;
            };
            let _ = writeln!(
                vision_csv,
                "{},{:.1},{:.6},{:.6},{:.6},{}",
                vision_columns(v),
                at.elapsed().as_secs_f64() * 1e6,
                truth.x,
                truth.y,
                truth.z,
                u8::from(v.yaw_var == f64::from(fisheye_mocap::link::messages::ECHOED_ANGLE_VAR))
            );
        };
    let mut csv = String::from("t_s,true_x,true_y,true_z,ref_x,ref_y,ref_z,est_x,est_y,est_z,vision_x,vision_y,vision_z,failsafe\n");
    let (mut track_err, mut est_err, mut vis_err) = (Vec::new(), Vec::new(), Vec::new());
    let (mut frames, mut received, mut failsafe_steps) = (0u64, 0u64, 0u64);
    let mut outcomes = Vec::new();
    // Frames held back by the fault suite's reordering, per camera.
    let mut held: Vec<Option<Frame>> = vec![None; track_cams.len()];
    let mut progress = crate::progress::Progress::new("closed loop", duration, opts.progress);
    for k in 0..n_steps {
        let t_us = k * 1_000_000 / PHYSICS_HZ;
        let t = t_us as f64 * 1e-6;
        let reference = sc.trajectory.state(t);
        let s = imu_sample(&quad, &imu, &mut rng);
        let (_, _, true_yaw) = quad.s.att.euler_angles();
        let noise: f64 = StandardNormal.sample(&mut rng);
        let (_, _, ahrs_yaw) = ahrs.q.euler_angles();
        let heading = match opts.heading {
            HeadingSource::Compass => true_yaw + HEADING_NOISE * noise,
            HeadingSource::Vision => ahrs_yaw + heading_offset,
        };
        ahrs.update(&s.gyro, &s.accel, &est.velocity(), heading, dt);
        if yaw_history.len() == PHYSICS_HZ as usize {
            yaw_history.pop_front();
        }
        yaw_history.push_back((t_us, ahrs.q.euler_angles().2));
        let mut on_vision = |v: &crate::autopilot::endpoint::Vision| {
            if opts.heading != HeadingSource::Vision {
                return;
            }
            let Some(measured) = vision_yaw_room(v) else {
                return;
            };
            if let Some((_, then)) = yaw_history.iter().min_by_key(|(t, _)| t.abs_diff(v.usec)) {
                heading_offset = wrap_angle(measured - then);
            }
        };
        est.predict(t_us, &s.accel, &ahrs.q.to_rotation_matrix());
        endpoint.cut = opts.faults.link_cut(t);

        let mut vision_now = None;
        if k % steps_per_frame == 0 {
            // The cameras expose around t; the lights move and turn with the vehicle.
            let drone: Vec<(Vector3<f64>, Vector3<f64>)> = lights_flu
                .iter()
                .map(|b| {
                    let light = quad.s.pos + quad.s.att * b;
                    let v = quad.s.vel + quad.s.att * quad.s.rates.cross(b);
                    let half = v * (exposure / 2.0);
                    (light - half, light + half)
                })
                .collect();
            let mut lights = scene_lights_of(sc, &pattern_lights, &drone);
            lights.extend(opts.faults.extra_lights(t, sc.vehicle.light_flux_e_at_1m));
            let mut acks = vec![0usize; socks.len()];
            for (i, cam) in track_cams.iter().enumerate() {
                let seen = if opts.faults.dark(i, t) {
                    &[]
                } else {
                    seen_by(sc, i, t, &lights)
                };
                renderer.render(cam, seen, &mut rng, &mut frame);
                frame.seq = frames;
                frame.timestamp_us = opts.faults.timestamp_us(i, t, t_us);
                let k = if socks.len() > 1 { i } else { 0 };
                let mut send = |f: &Frame| {
                    acks[k] += 1;
                    send_frame(&mut socks[k], i as u32, f, &mut wire)
                        .context("sending a frame to the daemon")
                };
                if opts.faults.reordered(i, t) {
                    // Every other frame is held back and sent after the next one.
                    match held[i].take() {
                        None => held[i] = Some(frame.clone()),
                        Some(h) => {
                            send(&frame)?;
                            send(&h)?;
                        }
                    }
                    continue;
                }
                if let Some(h) = held[i].take() {
                    send(&h)?;
                }
                send(&frame)?;
                if opts.faults.duplicated(i, t) {
                    send(&frame)?;
                }
            }
            if sent.len() == 64 {
                sent.pop_front();
            }
            sent.push_back((t_us, Instant::now(), quad.s.pos));
            for (sock, n) in socks.iter_mut().zip(&acks) {
                for _ in 0..*n {
                    read_ack(sock).context("waiting for the daemon's acknowledgement")?;
                }
            }
            frames += 1;
            // Wait for the estimate of this capture time (none can come over a cut link).
            let w = Instant::now();
            if endpoint.cut {
                // What was sent over the cut link is lost, not late.
                endpoint.poll(t_us);
            }
            'wait: while w.elapsed() < ESTIMATE_TIMEOUT && !endpoint.cut {
                for v in endpoint.poll(t_us) {
                    received += 1;
                    log_received(&v, &sent);
                    if v.usec == t_us {
                        vision_now = Some(v);
                    }
                    on_vision(&v);
                    est.fuse_position(v.usec, &v.pos_room, &v.cov_room);
                }
                if vision_now.is_some() {
                    break 'wait;
                }
                std::thread::sleep(Duration::from_micros(200));
            }
        } else {
            for v in endpoint.poll(t_us) {
                received += 1;
                log_received(&v, &sent);
                on_vision(&v);
                est.fuse_position(v.usec, &v.pos_room, &v.cov_room);
            }
        }
        if k % 12 == 0 {
            endpoint.send_attitude(&ahrs.q, &(s.gyro - ahrs.gyro_bias), t_us);
        }
        if k % PHYSICS_HZ == 0 {
            endpoint.send_heartbeat();
        }
        let age = match est.last_vision_us {
            Some(tv) => t_us.saturating_sub(tv),
            None if t < 1.0 => 0,
            None => t_us,
        };
        let cmd = ctl.update(
            &quad,
            &reference,
            sc.trajectory.yaw(t),
            &est.position(),
            &est.velocity(),
            &ahrs.q,
            &(s.gyro - ahrs.gyro_bias),
            age,
            dt,
        );
        failsafe_steps += u64::from(ctl.failsafe);

        if k % steps_per_frame == 0 {
            let p = quad.s.pos;
            let e = est.position();
            outcomes.push(FrameOutcome {
                t_us,
                vision: vision_now.is_some(),
                error_m: vision_now.map_or(f64::NAN, |v| (v.pos_room - p).norm()),
                sigma_m: vision_now.map_or(f64::NAN, |v| {
                    fisheye_mocap::link::messages::largest_sigma(&v.cov_room)
                }),
                reset_counter: vision_now.map_or(0, |v| v.reset_counter),
                autopilot_error_m: (e - p).norm(),
                failsafe: ctl.failsafe,
            });
            if t >= 1.0 {
                let (_, _, ay) = ahrs.q.euler_angles();
                yaw_err.push(wrap_angle(ay - quad.s.att.euler_angles().2).to_degrees());
                let up = |q: &nalgebra::UnitQuaternion<f64>| q * Vector3::z();
                tilt_err.push(up(&ahrs.q).angle(&up(&quad.s.att)).to_degrees());
                track_err.push(p - reference.pos);
                est_err.push(e - p);
                if let Some(v) = &vision_now {
                    vis_err.push(v.pos_room - p);
                }
            }
            let (vx, vy, vz) = vision_now
                .map(|v| (v.pos_room.x, v.pos_room.y, v.pos_room.z))
                .unwrap_or((f64::NAN, f64::NAN, f64::NAN));
            let _ = writeln!(
                csv,
                "{t:.4},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{vx:.5},{vy:.5},{vz:.5},{}",
                p.x, p.y, p.z, reference.pos.x, reference.pos.y, reference.pos.z, e.x, e.y, e.z, u8::from(ctl.failsafe)
            );
            if track_err.len() % 15 == 0 {
                let rms = (track_err
                    .iter()
                    .map(|e: &Vector3<f64>| e.norm_squared())
                    .sum::<f64>()
                    / track_err.len().max(1) as f64)
                    .sqrt();
                progress.update(t, "tracking RMS", rms);
            }
        }
        quad.step(&cmd, dt);
    }
    progress.finish();
    let (poses, position_only) = daemon
        .stats
        .fusion
        .lock()
        .map(|f| (f.poses, f.position_only))
        .unwrap_or_default();
    drop(socks);
    nodes.stop();
    rt.block_on(daemon.stop());
    rt.shutdown_timeout(Duration::from_secs(1));
    std::fs::write(opts.out.join("closed_loop.csv"), csv).context("closed_loop.csv")?;
    std::fs::write(opts.out.join("vision.csv"), vision_csv).context("vision.csv")?;
    let wall_s = wall.elapsed().as_secs_f64();
    Ok(ClosedLoopSummary {
        flight_s: duration,
        frames,
        estimates_received: received,
        poses,
        position_only,
        estimates_fused: est.fused,
        tracking: ErrorTable::of(&track_err),
        autopilot_estimate: ErrorTable::of(&est_err),
        daemon_estimate: ErrorTable::of(&vis_err),
        heading: opts.heading,
        autopilot_yaw_deg: fisheye_mocap::report::metrics::Moments::of(&yaw_err),
        autopilot_tilt_deg: fisheye_mocap::report::metrics::Moments::of(&tilt_err),
        failsafe_s: failsafe_steps as f64 / PHYSICS_HZ as f64,
        wall_s,
        real_time_factor: duration / wall_s,
        outcomes,
    })
}

/// The closed-loop summary as Markdown.
pub fn markdown(s: &ClosedLoopSummary) -> String {
    let mm = |v: f64| v * 1e3;
    let row = |name: &str, t: &ErrorTable| {
        format!(
            "| {name} | {} | {:.2} | {:.2} | {:.2} | {:.2} / {:.2} |\n",
            t.n,
            mm(t.x.rms),
            mm(t.y.rms),
            mm(t.z.rms),
            mm(t.total.mean),
            mm(t.total.rms)
        )
    };
    let mut m = String::new();
    let _ = writeln!(
        m,
        "## Closed loop (built-in autopilot flying on the daemon's VISION_POSITION_ESTIMATE)\n"
    );
    let _ = writeln!(m, "{:.1} s of flight, {} frames per camera, {} estimates received, {} fused; failsafe active {:.2} s; {:.1} s wall clock (real-time factor {:.2}).\n", s.flight_s, s.frames, s.estimates_received, s.estimates_fused, s.failsafe_s, s.wall_s, s.real_time_factor);
    let _ = writeln!(m, "| error (after the first second) | n | x RMS mm | y RMS mm | z RMS mm | total mean / RMS mm |");
    let _ = writeln!(m, "|---|---|---|---|---|---|");
    m.push_str(&row("true path vs reference (tracking)", &s.tracking));
    m.push_str(&row("autopilot estimate vs truth", &s.autopilot_estimate));
    m.push_str(&row("daemon estimate vs truth", &s.daemon_estimate));
    if s.poses + s.position_only > 0 {
        let _ = writeln!(
            m,
            "\nThe daemon's fixes: {} poses, {} position only (the autopilot's attitude and our rays, when no pose could be solved).",
            s.poses, s.position_only
        );
    }
    let _ = writeln!(
        m,
        "\nAutopilot heading from {}: its yaw against the truth, mean {:.4} deg, RMS {:.4} deg; its tilt (roll and pitch) against the truth, RMS {:.4} deg.",
        match s.heading {
            HeadingSource::Compass => "a compass (truth with 0.005 rad of noise)",
            HeadingSource::Vision => "our VISION_POSITION_ESTIMATE (no compass)",
        },
        s.autopilot_yaw_deg.mean,
        s.autopilot_yaw_deg.rms,
        s.autopilot_tilt_deg.rms
    );
    m
}
