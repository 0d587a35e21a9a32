//! Captures from a V4L2 device through the daemon's capture loop and checks what arrives: the
//! size, the pixel content, and that the kernel timestamps map to recent, increasing capture
//! times at the device's rate. `scripts/v4l2_vivid_test.sh` runs it inside a virtual machine
//! against the kernel's own virtual camera driver (vivid), since this machine has no camera.
//!
//! `cargo run --release --features v4l2 --example v4l2_probe -- /dev/video0 640 360 GREY`

use std::sync::atomic::AtomicBool;
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

use fisheye_mocap::clock;
use fisheye_mocap::source::v4l2::{capture, PixelFormat};

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).cloned().unwrap_or_else(|| "/dev/video0".into());
    let width: u32 = args.get(2).and_then(|v| v.parse().ok()).unwrap_or(640);
    let height: u32 = args.get(3).and_then(|v| v.parse().ok()).unwrap_or(360);
    let format = args
        .get(4)
        .and_then(|v| PixelFormat::parse(v))
        .unwrap_or(PixelFormat::Grey);
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = mpsc::channel();
    let spec = capture::DeviceSpec {
        path: path.clone().into(),
        width,
        height,
        format,
        camera: 7,
    };
    let handle = match capture::spawn(spec, stop.clone(), move |f| {
        let _ = tx.send((f, clock::now_us()));
        None
    }) {
        Ok(h) => h,
        Err(e) => {
            println!("V4L2 PROBE FAILED: cannot start: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    let mut frames = Vec::new();
    while frames.len() < 40 {
        match rx.recv_timeout(Duration::from_secs(5)) {
            Ok(x) => frames.push(x),
            Err(_) => break,
        }
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    drop(handle);
    let mut problems = Vec::new();
    if frames.len() < 40 {
        problems.push(format!("{} frames in time", frames.len()));
    }
    let mut steps = Vec::new();
    for (k, (f, got_at)) in frames.iter().enumerate() {
        if (f.width(), f.height()) != (width, height) || f.camera != 7 {
            problems.push(format!(
                "frame {k}: {}x{} camera {}",
                f.width(),
                f.height(),
                f.camera
            ));
        }
        let age = got_at.saturating_sub(f.timestamp_us);
        if age > 200_000 {
            problems.push(format!(
                "frame {k}: captured {age} us before it was handed over"
            ));
        }
        if k > 0 {
            steps.push(f.timestamp_us as i64 - frames[k - 1].0.timestamp_us as i64);
        }
    }
    let px = frames.last().map(|(f, _)| f.packed()).unwrap_or_default();
    let (lo, hi) = (
        px.iter().copied().min().unwrap_or(0),
        px.iter().copied().max().unwrap_or(0),
    );
    if hi <= lo {
        problems.push(format!("flat image ({lo})"));
    }
    steps.sort_unstable();
    let median = steps.get(steps.len() / 2).copied().unwrap_or(0);
    if steps.first().is_some_and(|s| *s <= 0) {
        problems.push("capture times not increasing".into());
    }
    println!(
        "{path} {width}x{height} {format:?}: {} frames, median step {median} us ({:.1} fps), luma {lo}..{hi}, sequence {}..{}",
        frames.len(),
        if median > 0 { 1e6 / median as f64 } else { 0.0 },
        frames.first().map(|x| x.0.seq).unwrap_or(0),
        frames.last().map(|x| x.0.seq).unwrap_or(0)
    );
    if problems.is_empty() {
        println!("V4L2 PROBE OK");
        std::process::ExitCode::SUCCESS
    } else {
        println!("V4L2 PROBE FAILED: {}", problems.join("; "));
        std::process::ExitCode::FAILURE
    }
}
