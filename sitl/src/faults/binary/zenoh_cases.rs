//! Camera nodes that misbehave (issue 29): the daemon runs the paper room's two cameras from the
//! good source and a third camera, `node`, from a camera node over Zenoh on loopback. The node is
//! played here, in process, with the daemon's own `net` keys and messages: a clock that stops
//! answering, the wrong time base, malformed and oversized messages, and a node killed and
//! started again. In each the fusion node must keep fusing the other cameras (output unbroken,
//! every estimate within the bound) and count what it refused in its status line.

use std::time::{Duration, Instant};

use anyhow::Context as _;
use fisheye_mocap::config::{CameraSource, Config};
use fisheye_mocap::geometry::{Pixel, RoomPoint};
use fisheye_mocap::net::{self, wire, TimeBase, ZenohSettings};
use fisheye_mocap::pipeline::{DetectedBlob, Detections, TrackStatus};
use rand::{RngCore as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use zenoh::Wait as _;

use super::autopilot::Transport;
use super::{free_tcp_port, judge_stream, secs, with_daemon_edit, Rig, Running};

/// The rig's name on the Zenoh keys.
const RIG: &str = "faults";
/// The remote camera's name and id.
const NODE: &str = "node";
const NODE_ID: u32 = 7;

/// The remote camera: a copy of the first camera (same lens and pose), from a camera node.
fn with_node(c: &mut Config, endpoint: &str) {
    let mut cam = c.cameras[0].clone();
    cam.name = NODE.into();
    cam.id = NODE_ID;
    cam.source = CameraSource::Zenoh;
    cam.static_lights.clear();
    c.cameras.push(cam);
    c.zenoh = Some(ZenohSettings::loopback(RIG, Some(endpoint), Some(endpoint)));
}

/// Where the light is in the node's camera (the first camera's view of it), or `offset_px` away.
fn light_pixel(rig: &Rig, offset_px: f64) -> anyhow::Result<Pixel> {
    let setup = rig.base.pipeline_setup()?;
    let cam = &setup
        .cameras
        .first()
        .context("the rig has no camera")?
        .camera;
    let p = cam
        .project_room(&RoomPoint(rig.truth))
        .context("the light is outside the first camera")?;
    Ok(Pixel::new(p.u + offset_px, p.v))
}

/// One frame's detections of the light at `at`, captured now (this host's monotonic clock).
fn detections(at: Pixel, seq: u64) -> Detections {
    Detections {
        camera_id: NODE_ID,
        seq,
        capture_us: fisheye_mocap::clock::now_us(),
        status: TrackStatus::Tracked,
        blobs: vec![DetectedBlob::isotropic(at, 0.02, 2500.0, 20)],
        candidates: 1,
        static_lights_seen: 0,
        detect_us: 50,
    }
}

/// A camera node of our own on `endpoint`: its session, liveliness token and (optionally) its
/// clock queryable; dropping a part undeclares it, dropping the session kills the node.
struct Node {
    session: zenoh::Session,
    alive: Option<zenoh::liveliness::LivelinessToken>,
    clock: Option<zenoh::query::Queryable<()>>,
}

impl Node {
    fn open(endpoint: &str) -> anyhow::Result<Node> {
        let s = ZenohSettings::loopback(RIG, None, Some(endpoint));
        let config = s
            .zenoh_config(false)
            .map_err(|e| anyhow::anyhow!("zenoh config: {e}"))?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        let alive = session
            .liveliness()
            .declare_token(net::alive_key(RIG, NODE))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        let mut n = Node {
            session,
            alive: Some(alive),
            clock: None,
        };
        n.answer_clock(true)?;
        Ok(n)
    }

    /// Answers the fusion node's clock queries (true), as a camera node does, or stops.
    fn answer_clock(&mut self, on: bool) -> anyhow::Result<()> {
        if !on {
            self.clock = None;
            return Ok(());
        }
        let q = self
            .session
            .declare_queryable(net::clock_key(RIG, NODE))
            .callback(|q| {
                let mut b = vec![wire::VERSION];
                b.extend_from_slice(&fisheye_mocap::clock::realtime_us().to_le_bytes());
                let _ = q.reply(q.key_expr().clone(), b).wait();
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        self.clock = Some(q);
        Ok(())
    }

    fn put(&self, bytes: Vec<u8>) {
        let _ = self.session.put(net::blobs_key(RIG, NODE), bytes).wait();
    }

    /// Publishes the light at `at` at `hz` for `s` seconds, in `time_base`.
    fn publish_for(&self, at: Pixel, time_base: TimeBase, hz: f64, s: f64) {
        let end = Instant::now() + secs(s);
        let mut seq = 0;
        while Instant::now() < end {
            seq += 1;
            let d = detections(at, seq);
            let t = match time_base {
                TimeBase::Shared => net::to_shared(d.capture_us),
                TimeBase::Source => d.capture_us,
            };
            self.put(wire::encode(time_base, &d, t));
            std::thread::sleep(secs(1.0 / hz));
        }
    }

    fn kill(mut self) {
        self.clock = None;
        self.alive = None;
        let _ = self.session.close().wait();
    }
}

/// The node camera's counters in the daemon's last status line that has them:
/// (refused out of sync, in another time base, capture time far from arrival, bad, dropped).
fn node_counters(log: &str) -> Option<[u64; 5]> {
    let line = log
        .lines()
        .rev()
        .find(|l| l.contains("refused out of sync"))?;
    let part = &line[line.find(&format!("{NODE}: "))?..];
    let part = &part[part.find("; ")?..];
    let num_before = |what: &str| -> Option<u64> {
        let i = part.find(what)?;
        part[..i].split_whitespace().last()?.parse().ok()
    };
    let dropped = {
        let i = part.find("dropped ")? + "dropped ".len();
        part[i..].split_whitespace().next()?.parse().ok()?
    };
    Some([
        num_before(" refused out of sync")?,
        num_before(" in another time base")?,
        num_before(" with a capture time far from arrival")?,
        num_before(" bad")?,
        dropped,
    ])
}

/// The node camera's fps in the daemon's last status line.
fn node_fps(log: &str) -> Option<f64> {
    let line = log
        .lines()
        .rev()
        .find(|l| l.contains(&format!("{NODE}: ")))?;
    let part = &line[line.find(&format!("{NODE}: "))? + NODE.len() + 2..];
    part.split_whitespace().next()?.parse().ok()
}

/// Runs `node` beside the good source against a daemon with the node's camera.
fn with_node_daemon(
    rig: &Rig,
    case: &str,
    node: impl FnOnce(&Running, &str) -> anyhow::Result<String>,
) -> anyhow::Result<(super::Outcome, String)> {
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port()?);
    with_daemon_edit(
        rig,
        case,
        Transport::Udp,
        |c| with_node(c, &endpoint),
        |d, _| node(d, &endpoint),
    )
}

fn judge(rig: &Rig, o: &super::Outcome, note: String) -> Result<String, String> {
    judge_stream(rig.rate_hz, o, note)
}

pub(super) fn zenoh_stopped_clock(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let at = light_pixel(rig, 0.0)?;
    let mut phases = Vec::new();
    let mut fps_back = None;
    let (o, note) = with_node_daemon(rig, "zenoh-stopped-clock", |d, endpoint| {
        let mut node = Node::open(endpoint)?;
        // In step: measured and taken.
        node.publish_for(at, TimeBase::Shared, 30.0, 4.0);
        phases.push(node_counters(&d.log_text()));
        // The clock stops answering: refused once the last measurement is older than the
        // stated age (6 s), while its detections keep coming.
        node.answer_clock(false)?;
        node.publish_for(at, TimeBase::Shared, 30.0, 9.0);
        phases.push(node_counters(&d.log_text()));
        // It answers again, within the bound: taken back.
        node.answer_clock(true)?;
        node.publish_for(at, TimeBase::Shared, 30.0, 4.0);
        fps_back = node_fps(&d.log_text());
        phases.push(node_counters(&d.log_text()));
        node.kill();
        std::thread::sleep(secs(1.0));
        Ok("clock answered 4 s, silent 9 s, answered again 4 s".into())
    })?;
    let refused = |p: &Option<[u64; 5]>| p.map(|c| c[0]);
    let (a, b, c) = (
        refused(&phases[0]),
        refused(&phases[1]),
        refused(&phases[2]),
    );
    let (Some(a), Some(b), Some(c)) = (a, b, c) else {
        return Ok(Err(format!(
            "no node counters in the status line: {phases:?}"
        )));
    };
    if b <= a + 30 {
        return Ok(Err(format!(
            "a node whose clock stopped answering was not refused: {a} then {b} refused"
        )));
    }
    // The last phase's status line covers its last second: refusals stop growing much.
    if c > b + 60 {
        return Ok(Err(format!(
            "not taken back when the clock answered again: {b} then {c} refused"
        )));
    }
    let back = fps_back.unwrap_or(0.0);
    if back < 20.0 {
        return Ok(Err(format!(
            "the node's camera at {back:.1} fps after its clock answered again (30 sent)"
        )));
    }
    Ok(judge(
        rig,
        &o,
        format!("{note}; refused out of sync {a} -> {b} -> {c}, back at {back:.1} fps"),
    ))
}

pub(super) fn zenoh_wrong_time_base(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    // 40 px off: if its messages were fused at the time they claim, rays would disagree.
    let at = light_pixel(rig, 40.0)?;
    let (o, note) = with_node_daemon(rig, "zenoh-wrong-time-base", |_, endpoint| {
        let node = Node::open(endpoint)?;
        node.publish_for(at, TimeBase::Source, 30.0, 6.0);
        node.kill();
        std::thread::sleep(secs(1.0));
        Ok(
            "the node published 6 s of detections stamped \"source\" to a shared-time fusion node"
                .into(),
        )
    })?;
    let Some(c) = node_counters(&o.log) else {
        return Ok(Err("no node counters in the status line".into()));
    };
    if c[1] < 100 {
        return Ok(Err(format!(
            "only {} messages refused for their time base",
            c[1]
        )));
    }
    if !o.log.contains("another time base") {
        return Ok(Err("the log does not say why".into()));
    }
    Ok(judge(
        rig,
        &o,
        format!("{note}: {} refused and counted", c[1]),
    ))
}

pub(super) fn zenoh_bad_messages(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let at = light_pixel(rig, 0.0)?;
    let mut rss = (0, 0);
    let (o, note) = with_node_daemon(rig, "zenoh-bad-messages", |d, endpoint| {
        let node = Node::open(endpoint)?;
        node.publish_for(at, TimeBase::Shared, 30.0, 2.0);
        rss.0 = d.peak_rss();
        let mut rng = ChaCha8Rng::seed_from_u64(29);
        let mut sent = 0;
        for k in 0..600 {
            let mut good = wire::encode(TimeBase::Shared, &detections(at, k), 0);
            let bytes = match k % 6 {
                // Noise of any length up to a blobs message's.
                0 => {
                    let mut b = vec![0u8; (rng.next_u32() % 700) as usize];
                    rng.fill_bytes(&mut b);
                    b
                }
                // A good message with bytes changed.
                1 => {
                    for _ in 0..4 {
                        let i = rng.next_u32() as usize % good.len();
                        good[i] = rng.next_u32() as u8;
                    }
                    good
                }
                // Another camera's id on this camera's key.
                2 => {
                    let mut d = detections(at, k);
                    d.camera_id = 0;
                    wire::encode(TimeBase::Shared, &d, net::to_shared(d.capture_us))
                }
                // A capture time at the end of the clock (it overflowed before).
                3 => wire::encode(TimeBase::Shared, &detections(at, k), u64::MAX),
                // Oversized: 64 KiB and 1 MiB (Zenoh reassembles at most 4 KiB).
                4 => vec![0xA5; if k % 12 == 4 { 1 << 20 } else { 64 << 10 }],
                // Truncated.
                _ => good[..good.len() / 2].to_vec(),
            };
            node.put(bytes);
            sent += 1;
            std::thread::sleep(Duration::from_millis(5));
        }
        std::thread::sleep(secs(1.5));
        rss.1 = d.peak_rss();
        node.kill();
        std::thread::sleep(secs(0.5));
        Ok(format!("{sent} bad messages (noise, flipped bytes, another camera's id, a capture time of u64::MAX, 64 KiB and 1 MiB, truncated) over 3 s"))
    })?;
    let Some(c) = node_counters(&o.log) else {
        return Ok(Err("no node counters in the status line".into()));
    };
    let grown = rss.1.saturating_sub(rss.0) as f64 / (1 << 20) as f64;
    if grown > 32.0 {
        return Ok(Err(format!("peak memory grew {grown:.1} MiB")));
    }
    if c[3] < 100 {
        return Ok(Err(format!("only {} bad messages counted", c[3])));
    }
    if c[2] == 0 {
        return Ok(Err("the capture time of u64::MAX was not refused".into()));
    }
    Ok(judge(
        rig,
        &o,
        format!(
            "{note}: {} counted bad, {} refused for their capture time, peak memory +{grown:.1} MiB",
            c[3], c[2]
        ),
    ))
}

pub(super) fn zenoh_node_restart(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let at = light_pixel(rig, 0.0)?;
    let mut fps = (None, None);
    let (o, note) = with_node_daemon(rig, "zenoh-node-restart", |d, endpoint| {
        let node = Node::open(endpoint)?;
        node.publish_for(at, TimeBase::Shared, 30.0, 4.0);
        fps.0 = node_fps(&d.log_text());
        node.kill();
        std::thread::sleep(secs(3.0));
        let node = Node::open(endpoint)?;
        node.publish_for(at, TimeBase::Shared, 30.0, 5.0);
        fps.1 = node_fps(&d.log_text());
        node.kill();
        std::thread::sleep(secs(0.5));
        Ok("a good node published 4 s, was killed for 3 s, started again and published 5 s".into())
    })?;
    let Some(c) = node_counters(&o.log) else {
        return Ok(Err("no node counters in the status line".into()));
    };
    for want in ["camera node gone", "camera node up"] {
        if !o.log.contains(want) {
            return Ok(Err(format!("the log does not say `{want}`")));
        }
    }
    let (Some(before), Some(after)) = fps else {
        return Ok(Err("no fps of the node's camera in the status line".into()));
    };
    if before < 20.0 || after < 20.0 {
        return Ok(Err(format!(
            "the node's camera at {before:.1} fps before and {after:.1} after its restart (30 sent)"
        )));
    }
    if c[4] < 1 {
        return Ok(Err("the node's going was not counted".into()));
    }
    Ok(judge(
        rig,
        &o,
        format!(
            "{note}: its camera at {before:.1} fps, dropped {} time(s), back at {after:.1} fps",
            c[4]
        ),
    ))
}
