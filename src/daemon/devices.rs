//! V4L2 cameras as frame sources (with the `v4l2` feature; without it, a clear error).

use std::sync::mpsc::SyncSender;
use std::sync::Arc;

use super::{DaemonError, DaemonStats, Job};

/// A V4L2 camera's capture thread, feeding its camera's queue (a full queue drops the frame).
#[cfg(feature = "v4l2")]
pub(super) fn spawn_device(
    c: &crate::config::CameraConfig,
    queue: SyncSender<Job>,
    stats: Arc<DaemonStats>,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, DaemonError> {
    use std::sync::atomic::Ordering;
    use std::sync::mpsc::TrySendError;

    use crate::clock;
    use crate::detect::Frame;
    use crate::source::v4l2::{capture, PixelFormat};
    let device = |message: String| DaemonError::Device {
        camera: c.name.clone(),
        message,
    };
    let format = PixelFormat::parse(c.pixel_format.as_deref().unwrap_or("GREY"))
        .ok_or_else(|| device("unknown pixel_format".into()))?;
    let spec = capture::DeviceSpec {
        path: c.device.clone().unwrap_or_default(),
        width: c.width,
        height: c.height,
        format,
        camera: c.id,
    };
    let (recycle_tx, recycle_rx) = std::sync::mpsc::channel::<Frame>();
    capture::spawn(spec, stop, move |frame| {
        let job = Job {
            frame,
            arrival_us: clock::now_us(),
            ack: None,
            recycle: recycle_tx.clone(),
        };
        match queue.try_send(job) {
            Ok(()) => recycle_rx.try_recv().ok(),
            Err(TrySendError::Full(job)) | Err(TrySendError::Disconnected(job)) => {
                stats.frames_dropped.fetch_add(1, Ordering::Relaxed);
                Some(job.frame)
            }
        }
    })
    .map_err(|e| device(e.to_string()))
}

#[cfg(not(feature = "v4l2"))]
pub(super) fn spawn_device(
    c: &crate::config::CameraConfig,
    _queue: SyncSender<Job>,
    _stats: Arc<DaemonStats>,
    _stop: Arc<std::sync::atomic::AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, DaemonError> {
    Err(DaemonError::Device {
        camera: c.name.clone(),
        message: format!(
            "device = {:?} needs a build with V4L2 support: cargo build --release --features v4l2",
            c.device.as_deref().unwrap_or(std::path::Path::new(""))
        ),
    })
}
