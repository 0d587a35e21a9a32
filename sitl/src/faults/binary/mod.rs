//! The fault cases run against the daemon binary (`fisheye-mocap run`), as its own process and in
//! real time, the way users run it: a good source feeds the frame stream of the paper room (the
//! drone's light still at a known place) while other connections attack the stream; a fake
//! autopilot on UDP, TCP or a serial line (a pty) garbles, cuts and restarts the MAVLink link;
//! and every numeric config field is set out of range.
//!
//! Every case also checks what holds in all of them: the daemon is still running at the end and
//! stops cleanly on SIGINT, nothing non-finite reached the autopilot, and no estimate was further
//! than [`ERROR_BOUND_M`] from the light.

use std::io::{ErrorKind, Read};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use fisheye_mocap::config::{Config, OriginConfig};
use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::CameraPose;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{Verdict, ERROR_BOUND_M};
use crate::daemon_config::daemon_config;
use crate::measure::{flight_pattern_lights, learn_static_lights, scene_lights};
use crate::render::Renderer;
use crate::scenario::Scenario;

/// Where the drone's light hangs, room frame, metres.
const LIGHT_M: [f64; 3] = [0.3, -0.2, 1.0];
/// Noise realisations rendered per camera and cycled by the feeder.
const FRAMES_PER_CAMERA: usize = 6;

mod autopilot;
mod config_case;
mod feeder;
mod link_cases;
mod stream_cases;
mod zenoh_cases;

use autopilot::{FakeAutopilot, Received, Transport};
use feeder::{FeedStats, Feeder};

/// One case of this group.
pub struct BinaryCase {
    pub name: &'static str,
    pub expectation: &'static str,
    run: fn(&Rig) -> anyhow::Result<Result<String, String>>,
}

/// What every case needs: the daemon binary, the base config and pre-rendered frames.
pub struct Rig {
    exe: PathBuf,
    out: PathBuf,
    base: Config,
    frames: Arc<Vec<Vec<Frame>>>,
    truth: Vector3<f64>,
    rate_hz: f64,
}

impl Rig {
    /// Renders the frames of the paper room with the light at [`LIGHT_M`].
    pub fn new(exe: &Path, out: &Path) -> anyhow::Result<Self> {
        anyhow::ensure!(
            exe.is_file(),
            "{}: the daemon binary is missing; build it first with `cargo build --release` \
             (the workspace builds it beside the harness), or name it with --daemon",
            exe.display()
        );
        let sc = Scenario::load(&super::scenario_dir().join("paper.toml"))?;
        let lenses = crate::measure::true_lenses(&sc);
        let cams = sc.tracking_cameras();
        let poses: Vec<CameraPose> = cams.iter().map(|c| c.pose).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(0xfa17_b1a5);
        let mut renderer = Renderer::new(sc.sensor, &mut rng);
        let fixed = flight_pattern_lights(&sc);
        let statics = learn_static_lights(&cams, &fixed, &mut renderer, &mut rng);
        let mut base = daemon_config(&sc, &lenses, &poses, &statics, 9);
        // The light is where the estimate is judged: no lever arm (no ATTITUDE is sent).
        base.vehicle.light_offset_frd_m = Some([0.0; 3]);
        base.room.origin = Some(OriginConfig {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 0.0,
        });
        // Real time: the daemon's own rate limit applies.
        base.link.rate_hz = 100.0;
        let truth = Vector3::from(LIGHT_M);
        let lights = scene_lights(&sc, &fixed, truth, truth);
        let mut frames = Vec::new();
        for cam in &cams {
            let mut v = Vec::new();
            for _ in 0..FRAMES_PER_CAMERA {
                let mut f = Frame::new();
                renderer.render(cam, &lights, &mut rng, &mut f);
                v.push(f);
            }
            frames.push(v);
        }
        Ok(Self {
            exe: exe.to_owned(),
            out: out.to_owned(),
            base,
            frames: Arc::new(frames),
            truth,
            rate_hz: sc.cameras[0].rate_hz,
        })
    }

    /// Writes the case's config and starts the daemon on it.
    fn start(&self, case: &str, edit: impl FnOnce(&mut Config)) -> anyhow::Result<Running> {
        let dir = self.out.join(case);
        std::fs::create_dir_all(&dir).with_context(|| format!("{}", dir.display()))?;
        let mut cfg = self.base.clone();
        let stream = SocketAddr::from(([127, 0, 0, 1], free_tcp_port()?));
        cfg.stream.listen = stream.to_string();
        edit(&mut cfg);
        let path = dir.join("daemon.toml");
        std::fs::write(&path, toml::to_string(&cfg)?)
            .with_context(|| format!("{}", path.display()))?;
        let log_path = dir.join("daemon.log");
        let log = std::fs::File::create(&log_path)?;
        let child = Command::new(&self.exe)
            .arg("run")
            .arg("--config")
            .arg(&path)
            .args(["--status-every", "1"])
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {}", self.exe.display()))?;
        let mut r = Running {
            child,
            stream,
            log: log_path,
            t0: Instant::now(),
            stopped: None,
        };
        // Ready when its frame stream accepts.
        let deadline = Instant::now() + Duration::from_secs(15);
        while TcpStream::connect(stream).is_err() {
            if let Some(s) = r.child.try_wait()? {
                anyhow::bail!("the daemon exited at start-up ({s}): {}", r.log_tail());
            }
            anyhow::ensure!(
                Instant::now() < deadline,
                "the daemon's frame stream {stream} did not open in 15 s"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(r)
    }

    fn feed(&self, r: &Running) -> Feeder {
        Feeder::start(r.stream, self.frames.clone(), self.rate_hz, r.t0)
    }
}

/// The daemon process of one case.
struct Running {
    child: Child,
    stream: SocketAddr,
    log: PathBuf,
    /// The capture clock's zero: frames are stamped with microseconds since then.
    t0: Instant,
    stopped: Option<Result<(), String>>,
}

impl Running {
    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The daemon's peak resident memory, bytes.
    fn peak_rss(&self) -> u64 {
        let s = std::fs::read_to_string(format!("/proc/{}/status", self.pid())).unwrap_or_default();
        s.lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .map_or(0, |kb| kb * 1024)
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn log_tail(&self) -> String {
        let t = self.log_text();
        let lines: Vec<&str> = t.lines().collect();
        lines[lines.len().saturating_sub(5)..].join(" | ")
    }

    /// Whether the daemon still runs; then SIGINT and a clean exit within 10 s.
    fn stop(&mut self) -> Result<(), String> {
        if let Some(s) = &self.stopped {
            return s.clone();
        }
        let r = (|| {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Err(format!("the daemon died ({s}): {}", self.log_tail()));
            }
            // SAFETY: kill with a pid of our own child and a valid signal number.
            unsafe { libc::kill(self.pid() as libc::pid_t, libc::SIGINT) };
            let deadline = Instant::now() + Duration::from_secs(10);
            loop {
                match self.child.try_wait() {
                    Ok(Some(s)) if s.success() => return Ok(()),
                    Ok(Some(s)) => return Err(format!("the daemon exited with {s} on SIGINT")),
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    _ => {
                        let _ = self.child.kill();
                        let _ = self.child.wait();
                        return Err("the daemon did not stop within 10 s of SIGINT".into());
                    }
                }
            }
        })();
        self.stopped = Some(r.clone());
        r
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if self.stopped.is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn free_tcp_port() -> std::io::Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

fn free_udp_port() -> std::io::Result<u16> {
    Ok(UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// The good source and the fake autopilot around one case, and what the daemon did.
struct Outcome {
    feed: FeedStats,
    received: Received,
    stopped: Result<(), String>,
    log: String,
}

impl Outcome {
    /// What holds in every case: still running and stopped cleanly, nothing non-finite, no
    /// estimate beyond the bound.
    fn basics(&self) -> Result<String, String> {
        self.stopped.clone()?;
        if self.received.nonfinite > 0 {
            return Err(format!(
                "{} messages with non-finite fields",
                self.received.nonfinite
            ));
        }
        let worst = self
            .received
            .vision
            .iter()
            .map(|g| g.error_m)
            .fold(0.0, f64::max);
        if worst > ERROR_BOUND_M {
            return Err(format!("an estimate {:.1} mm off", worst * 1e3));
        }
        if self.received.vision.is_empty() {
            return Err("no estimate reached the autopilot".into());
        }
        Ok(format!(
            "{} estimates, worst {:.2} mm, none non-finite",
            self.received.vision.len(),
            worst * 1e3
        ))
    }

    /// The longest time without an estimate between `from` and `to` (since the clock's zero).
    fn max_gap(&self, from: Duration, to: Duration) -> Duration {
        let mut prev = from;
        let mut gap = Duration::ZERO;
        for g in self
            .received
            .vision
            .iter()
            .filter(|g| g.at >= from && g.at <= to)
        {
            gap = gap.max(g.at - prev);
            prev = g.at;
        }
        gap.max(to.saturating_sub(prev))
    }

    /// The good source's frames: none lost, the longest wait between acknowledgements.
    fn feed_ok(&self) -> Result<Duration, String> {
        match &self.feed.error {
            Some(e) => Err(format!("the good source failed: {e}")),
            None => Ok(self.feed.max_ack_gap),
        }
    }
}

/// Runs `attack` while the good source feeds a daemon that sends to a fake autopilot.
fn with_daemon(
    rig: &Rig,
    case: &str,
    transport: Transport,
    attack: impl FnOnce(&Running, &FakeAutopilot) -> anyhow::Result<String>,
) -> anyhow::Result<(Outcome, String)> {
    with_daemon_edit(rig, case, transport, |_| {}, attack)
}

/// [`with_daemon`] with the case's config edited first.
fn with_daemon_edit(
    rig: &Rig,
    case: &str,
    transport: Transport,
    edit: impl FnOnce(&mut Config),
    attack: impl FnOnce(&Running, &FakeAutopilot) -> anyhow::Result<String>,
) -> anyhow::Result<(Outcome, String)> {
    let t0 = Instant::now();
    let ap = FakeAutopilot::start(transport, rig.truth, t0)?;
    let addr = ap.address.clone();
    let mut d = rig.start(case, |c| {
        c.link.address = addr;
        edit(c);
    })?;
    d.t0 = t0;
    let feeder = rig.feed(&d);
    let note = attack(&d, &ap);
    let feed = feeder.finish();
    let stopped = d.stop();
    let received = ap.finish()?;
    let note = note?;
    Ok((
        Outcome {
            feed,
            received,
            stopped,
            log: d.log_text(),
        },
        note,
    ))
}

fn secs(s: f64) -> Duration {
    Duration::from_secs_f64(s)
}

/// Whether `sock` was closed by the daemon within `within`.
fn closed_within(sock: &mut TcpStream, within: Duration) -> Option<Duration> {
    let start = Instant::now();
    let mut b = [0u8; 64];
    while start.elapsed() < within {
        let _ = sock.set_read_timeout(Some(Duration::from_millis(50)));
        match sock.read(&mut b) {
            Ok(0) => return Some(start.elapsed()),
            Ok(_) => {}
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(_) => return Some(start.elapsed()),
        }
    }
    None
}

/// The gap bound while other connections attack the stream: a few frames.
fn stream_gap_bound(rate_hz: f64) -> Duration {
    secs(6.0 / rate_hz).max(Duration::from_millis(200))
}

fn judge_stream(rate_hz: f64, o: &Outcome, note: String) -> Result<String, String> {
    let base = o.basics()?;
    let ack_gap = o.feed_ok()?;
    let gap = o.max_gap(
        secs(1.0),
        o.received.vision.last().map_or(secs(1.0), |g| g.at),
    );
    let bound = stream_gap_bound(rate_hz);
    if gap > bound {
        return Err(format!(
            "{note}; the output stopped for {:.0} ms (bound {:.0} ms)",
            gap.as_secs_f64() * 1e3,
            bound.as_secs_f64() * 1e3
        ));
    }
    Ok(format!(
        "{note}; longest gap in the output {:.0} ms, in the good source's acks {:.0} ms; {base}",
        gap.as_secs_f64() * 1e3,
        ack_gap.as_secs_f64() * 1e3
    ))
}

/// The cases of this group.
pub fn cases() -> Vec<BinaryCase> {
    vec![
        BinaryCase {
            name: "stream-garbage",
            expectation: "4 connections send random bytes: each closed, the log says why, the good source's output unbroken",
            run: stream_cases::stream_garbage,
        },
        BinaryCase {
            name: "stream-truncated",
            expectation: "half a frame, a partial header, a half frame left open: each dropped (the last within frame_timeout_ms), output unbroken",
            run: stream_cases::stream_truncated,
        },
        BinaryCase {
            name: "stream-oversized",
            expectation: "8 headers announcing 192 MiB frames: closed at once, peak memory grows < 32 MiB, output unbroken",
            run: stream_cases::stream_oversized,
        },
        BinaryCase {
            name: "stream-wrong-size",
            expectation: "frames whose size differs from the camera's config: refused, no wrong fix, output unbroken",
            run: stream_cases::stream_wrong_size,
        },
        BinaryCase {
            name: "stream-100-connections",
            expectation: "100 connections at once: those beyond max_connections refused at once, slots come back, output unbroken",
            run: stream_cases::stream_many_connections,
        },
        BinaryCase {
            name: "stream-slow-sender",
            expectation: "a sender of one byte a second: dropped within frame_timeout_ms + 1 s, output unbroken",
            run: stream_cases::stream_slow_sender,
        },
        BinaryCase {
            name: "link-garbage",
            expectation: "random bytes and broken MAVLink frames from the autopilot for 9 s: output unbroken, heartbeats still understood (origin sent)",
            run: link_cases::link_garbage,
        },
        BinaryCase {
            name: "link-lost-udp",
            expectation: "the autopilot's UDP port closed for 5 s: fresh estimates within 1.5 s of its return, none over 1 s old, the frame stream never waits",
            run: link_cases::link_lost_udp,
        },
        BinaryCase {
            name: "link-lost-tcp",
            expectation: "the autopilot's TCP server gone for 5 s: the daemon connects again, fresh estimates within 1.5 s, none over 1 s old",
            run: link_cases::link_lost_tcp,
        },
        BinaryCase {
            name: "link-lost-serial",
            expectation: "a serial line (pty) whose far end is gone for 5 s (what the daemon sends is lost, nothing comes back): fresh estimates within 1.5 s of its return, none over 1 s old, the frame stream never waits",
            run: link_cases::link_lost_serial,
        },
        BinaryCase {
            name: "autopilot-reboot",
            expectation: "the autopilot (TCP) drops for 2 s and comes back with its clock restarted: the origin is sent again, estimates go on",
            run: link_cases::autopilot_reboot,
        },
        BinaryCase {
            name: "zenoh-stopped-clock",
            expectation: "a camera node whose clock stops answering for 9 s while it publishes: refused once its last measurement is 6 s old, taken back when it answers; the other cameras' output unbroken",
            run: zenoh_cases::zenoh_stopped_clock,
        },
        BinaryCase {
            name: "zenoh-wrong-time-base",
            expectation: "a camera node stamping \"source\" times at a shared-time fusion node: every message refused and counted, output unbroken",
            run: zenoh_cases::zenoh_wrong_time_base,
        },
        BinaryCase {
            name: "zenoh-bad-messages",
            expectation: "600 malformed, oversized (to 1 MiB) and out-of-range messages from a camera node: counted, memory grows < 32 MiB, output unbroken",
            run: zenoh_cases::zenoh_bad_messages,
        },
        BinaryCase {
            name: "zenoh-node-restart",
            expectation: "a camera node killed for 3 s and started again: dropped and taken back (its camera at its rate again), output unbroken",
            run: zenoh_cases::zenoh_node_restart,
        },
        BinaryCase {
            name: "config-out-of-range",
            expectation: "every numeric config field set to nan, inf, -1 or just out of range: exit 2, one line naming the file and the field",
            run: config_case::config_out_of_range,
        },
    ]
}

/// Runs one case.
pub fn run_case(case: &BinaryCase, rig: &Rig) -> anyhow::Result<Verdict> {
    Ok(Verdict::new(case.name, case.expectation, (case.run)(rig)?))
}

/// The daemon binary beside this one (`target/release/fisheye-mocap` beside
/// `target/release/fisheye-mocap-sitl`).
pub fn default_daemon() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(|d| d.join("fisheye-mocap")))
        .unwrap_or_else(|| PathBuf::from("fisheye-mocap"))
}
