//! The frame stream attacked from other connections while the good source feeds it.

use std::io::Write as _;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use fisheye_mocap::detect::Frame;
use fisheye_mocap::source::stream;
use fisheye_mocap::source::stream::{Header, PixelFormat};
use rand::{RngCore as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use super::autopilot::Transport;
use super::{closed_within, judge_stream, secs, with_daemon, Rig};

pub(super) fn stream_garbage(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let (o, note) = with_daemon(rig, "stream-garbage", Transport::Udp, |d, _| {
        std::thread::sleep(secs(1.5));
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut closed = Vec::new();
        for _ in 0..4 {
            let mut s = TcpStream::connect(d.stream)?;
            let mut g = vec![0u8; 256 * 1024];
            rng.fill_bytes(&mut g);
            // The daemon may close before all is written.
            let _ = s.write_all(&g);
            closed.push(closed_within(&mut s, secs(2.0)));
        }
        std::thread::sleep(secs(1.5));
        let worst = closed.iter().flatten().max().copied();
        anyhow::ensure!(
            closed.iter().all(Option::is_some),
            "a connection sending 256 kB of random bytes was not closed within 2 s"
        );
        Ok(format!(
            "4 connections of 256 kB random bytes, each closed within {:.0} ms",
            worst.unwrap_or_default().as_secs_f64() * 1e3
        ))
    })?;
    if !o.log.contains("bad magic") {
        return Ok(Err("the log does not say why (bad magic)".into()));
    }
    Ok(judge_stream(rig.rate_hz, &o, note))
}

pub(super) fn stream_truncated(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let frame = rig.frames[0][0].clone();
    let (o, note) = with_daemon(rig, "stream-truncated", Transport::Udp, |d, _| {
        std::thread::sleep(secs(1.5));
        let mut wire = Vec::new();
        stream::encode_grey_frame(0, &frame, &mut wire);
        // Half a frame, then the sender goes away.
        let mut s = TcpStream::connect(d.stream)?;
        s.write_all(&wire[..wire.len() / 2])?;
        drop(s);
        // 20 bytes of a header, then the sender goes away.
        let mut s = TcpStream::connect(d.stream)?;
        s.write_all(&wire[..20])?;
        drop(s);
        // Half a frame, and the sender stays: the frame timeout drops it.
        let mut s = TcpStream::connect(d.stream)?;
        s.write_all(&wire[..wire.len() / 2])?;
        let t = closed_within(&mut s, secs(5.0));
        std::thread::sleep(secs(1.0));
        let t =
            t.ok_or_else(|| anyhow::anyhow!("a half frame left open was not dropped in 5 s"))?;
        Ok(format!(
            "half frame and 20-byte header then closed; a half frame left open dropped after {:.2} s",
            t.as_secs_f64()
        ))
    })?;
    for why in [
        "inside the payload",
        "bytes into a 40-byte header",
        "not complete",
    ] {
        if !o.log.contains(why) {
            return Ok(Err(format!("the log does not say `{why}`")));
        }
    }
    Ok(judge_stream(rig.rate_hz, &o, note))
}

pub(super) fn stream_oversized(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let (o, note) = with_daemon(rig, "stream-oversized", Transport::Udp, |d, _| {
        std::thread::sleep(secs(1.5));
        let before = d.peak_rss();
        let h = Header {
            format: PixelFormat::Rgb8,
            camera: 0,
            width: stream::MAX_SIDE,
            height: stream::MAX_SIDE,
            seq: 1,
            timestamp_us: 1,
            payload_len: 3 * stream::MAX_SIDE * stream::MAX_SIDE,
        };
        let mut socks = Vec::new();
        for _ in 0..8 {
            let mut s = TcpStream::connect(d.stream)?;
            s.write_all(&h.encode())?;
            let _ = s.write_all(&[0u8; 1024]);
            socks.push(s);
        }
        let closed: Vec<_> = socks
            .iter_mut()
            .map(|s| closed_within(s, secs(2.0)))
            .collect();
        std::thread::sleep(secs(1.0));
        let grew = d.peak_rss().saturating_sub(before);
        anyhow::ensure!(
            closed.iter().all(Option::is_some),
            "a connection announcing a 192 MiB frame was not closed within 2 s"
        );
        anyhow::ensure!(
            grew < 32 << 20,
            "the daemon's peak memory grew by {} MiB",
            grew >> 20
        );
        Ok(format!(
            "8 headers announcing 8192x8192 RGB (192 MiB each): all closed, peak memory +{:.1} MiB",
            grew as f64 / (1 << 20) as f64
        ))
    })?;
    if !o.log.contains("the config says") {
        return Ok(Err("the log does not say why (the config's size)".into()));
    }
    Ok(judge_stream(rig.rate_hz, &o, note))
}

pub(super) fn stream_wrong_size(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let f = &rig.frames[0][0];
    // The same picture cut to 3/4 of its side: the light at other pixels.
    let (w, h) = (f.width() * 3 / 4, f.height() * 3 / 4);
    let mut small = Frame::new();
    small.resize(w, h)?;
    for y in 0..h {
        let row = f.row(y)[..w as usize].to_vec();
        small.row_mut(y).copy_from_slice(&row);
    }
    let (o, note) = with_daemon(rig, "stream-wrong-size", Transport::Udp, |d, _| {
        std::thread::sleep(secs(1.5));
        let mut closed = Vec::new();
        for k in 0..5u64 {
            let mut s = TcpStream::connect(d.stream)?;
            small.seq = k;
            small.timestamp_us = d.t0.elapsed().as_micros() as u64;
            let mut wire = Vec::new();
            stream::encode_grey_frame(0, &small, &mut wire);
            let _ = s.write_all(&wire);
            closed.push(closed_within(&mut s, secs(2.0)));
        }
        std::thread::sleep(secs(1.0));
        anyhow::ensure!(
            closed.iter().all(Option::is_some),
            "a connection sending a {w}x{h} frame for an {}x{} camera was not closed",
            f.width(),
            f.height()
        );
        Ok(format!(
            "5 frames of {w}x{h} for an {}x{} camera: each refused and its connection closed",
            f.width(),
            f.height()
        ))
    })?;
    if !o.log.contains("the config says") {
        return Ok(Err("the log does not say why (the config's size)".into()));
    }
    Ok(judge_stream(rig.rate_hz, &o, note))
}

pub(super) fn stream_many_connections(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let max = rig.base.stream.max_connections;
    let (o, note) = with_daemon(rig, "stream-100-connections", Transport::Udp, |d, _| {
        std::thread::sleep(secs(1.5));
        let mut socks: Vec<TcpStream> = (0..100)
            .map(|_| TcpStream::connect(d.stream))
            .collect::<Result<_, _>>()?;
        let refused = socks
            .iter_mut()
            .filter_map(|s| closed_within(s, Duration::from_millis(300)))
            .count();
        drop(socks);
        std::thread::sleep(secs(0.5));
        // The slots come back.
        let mut again = TcpStream::connect(d.stream)?;
        let kept = closed_within(&mut again, secs(1.0)).is_none();
        std::thread::sleep(secs(1.0));
        let want = 100 - (max - 1);
        anyhow::ensure!(
            refused == want,
            "{refused} of 100 connections refused, expected {want} (max_connections {max}, one taken by the good source)"
        );
        anyhow::ensure!(kept, "a new connection after the 100 closed was refused");
        Ok(format!(
            "100 connections at once: {refused} refused at once, {} kept (max_connections {max}); a new one accepted after they closed",
            100 - refused
        ))
    })?;
    if !o.log.contains("stream.max_connections are open") {
        return Ok(Err("the log does not say why (max_connections)".into()));
    }
    Ok(judge_stream(rig.rate_hz, &o, note))
}

pub(super) fn stream_slow_sender(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let timeout_ms = rig.base.stream.frame_timeout_ms;
    let frame = rig.frames[0][0].clone();
    let (o, note) = with_daemon(rig, "stream-slow-sender", Transport::Udp, |d, _| {
        std::thread::sleep(secs(1.5));
        let mut wire = Vec::new();
        stream::encode_grey_frame(0, &frame, &mut wire);
        let mut s = TcpStream::connect(d.stream)?;
        let start = Instant::now();
        let mut closed = None;
        for b in wire.iter().take(10) {
            if s.write_all(&[*b]).is_err() {
                closed = Some(start.elapsed());
                break;
            }
            if let Some(t) = closed_within(&mut s, secs(1.0)) {
                closed = Some(start.elapsed() - secs(1.0) + t);
                break;
            }
        }
        let t = closed.ok_or_else(|| {
            anyhow::anyhow!("a sender of one byte a second was not dropped in 10 s")
        })?;
        let bound = secs(timeout_ms as f64 * 1e-3 + 1.0);
        anyhow::ensure!(
            t <= bound,
            "a sender of one byte a second was dropped after {:.1} s (frame_timeout_ms {timeout_ms})",
            t.as_secs_f64()
        );
        std::thread::sleep(secs(1.0));
        Ok(format!(
            "one byte a second: dropped {:.2} s after its first byte (frame_timeout_ms {timeout_ms})",
            t.as_secs_f64()
        ))
    })?;
    Ok(judge_stream(rig.rate_hz, &o, note))
}
