//! Live V4L2 cameras (Linux video capture devices, USB UVC cameras among them), behind the
//! `v4l2` cargo feature (it needs libclang at build time for the kernel headers' bindings).
//!
//! A camera with `device = "/dev/video0"` in its config is opened at its configured size in one
//! of three pixel formats: `GREY` (8-bit luma, as machine-vision cameras give), `YUYV` (the
//! luma is taken) or `MJPG` (decoded, then its luma). Frames are streamed through memory-mapped
//! buffers; each frame's capture time is the kernel's buffer timestamp (CLOCK_MONOTONIC, set by
//! the driver: for UVC cameras, when the first packet of the frame arrived), mapped onto the
//! daemon's clock by its age at dequeue. A device that fails or disappears is reopened every
//! two seconds; the daemon keeps running meanwhile.
//!
//! The conversions ([`decode`]) are always compiled and tested; the capture loop needs a real
//! device and is compiled only with the feature.

use crate::detect::{Frame, FrameError};

/// Pixel formats the daemon asks a device for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    Grey,
    Yuyv,
    Mjpeg,
}

impl PixelFormat {
    /// From the config's name (`GREY`, `YUYV`, `MJPG`).
    pub fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_uppercase().as_str() {
            "GREY" | "GRAY" | "Y8" => Some(PixelFormat::Grey),
            "YUYV" => Some(PixelFormat::Yuyv),
            "MJPG" | "MJPEG" => Some(PixelFormat::Mjpeg),
            _ => None,
        }
    }

    /// The V4L2 four-character code.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            PixelFormat::Grey => *b"GREY",
            PixelFormat::Yuyv => *b"YUYV",
            PixelFormat::Mjpeg => *b"MJPG",
        }
    }
}

/// Why a buffer could not become a frame.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error("MJPEG frame: {0}")]
    Jpeg(#[from] image::ImageError),
    #[error("MJPEG frame of {got_w}x{got_h}, the device was set to {want_w}x{want_h}")]
    Size {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
}

/// One captured buffer into `frame`: `stride` is the device's bytes per line (unused for MJPEG).
pub fn decode(
    format: PixelFormat,
    width: u32,
    height: u32,
    stride: usize,
    data: &[u8],
    frame: &mut Frame,
) -> Result<(), DecodeError> {
    match format {
        PixelFormat::Grey => frame.set_grey(width, height, data, stride.max(width as usize))?,
        PixelFormat::Yuyv => frame.set_yuyv(width, height, data, stride.max(2 * width as usize))?,
        PixelFormat::Mjpeg => {
            let img = image::load_from_memory_with_format(data, image::ImageFormat::Jpeg)?;
            let grey = img.to_luma8();
            if (grey.width(), grey.height()) != (width, height) {
                return Err(DecodeError::Size {
                    got_w: grey.width(),
                    got_h: grey.height(),
                    want_w: width,
                    want_h: height,
                });
            }
            frame.set_grey(width, height, grey.as_raw(), width as usize)?;
        }
    }
    Ok(())
}

/// The capture loop (feature `v4l2`).
#[cfg(feature = "v4l2")]
pub mod capture {
    use std::path::PathBuf;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use std::time::Duration;

    use v4l::buffer::Type;
    use v4l::io::traits::CaptureStream;
    use v4l::prelude::*;
    use v4l::video::Capture;

    use super::{decode, PixelFormat};
    use crate::clock;
    use crate::detect::Frame;

    /// What to open.
    #[derive(Debug, Clone)]
    pub struct DeviceSpec {
        pub path: PathBuf,
        pub width: u32,
        pub height: u32,
        pub format: PixelFormat,
        pub camera: u32,
    }

    /// Microseconds of CLOCK_MONOTONIC now (the clock of V4L2's buffer timestamps).
    fn monotonic_us() -> i64 {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime writes one timespec through a valid pointer.
        unsafe {
            libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
        }
        ts.tv_sec * 1_000_000 + ts.tv_nsec / 1000
    }

    /// The longest wait for one frame before the device is reopened.
    const FRAME_TIMEOUT: Duration = Duration::from_secs(2);

    fn stream_once(
        spec: &DeviceSpec,
        stop: &AtomicBool,
        sink: &mut dyn FnMut(Frame) -> Option<Frame>,
    ) -> std::io::Result<()> {
        let dev = Device::with_path(&spec.path)?;
        let mut want = dev.format()?;
        want.width = spec.width;
        want.height = spec.height;
        want.fourcc = v4l::FourCC::new(&spec.format.fourcc());
        let got = dev.set_format(&want)?;
        if got.width != spec.width || got.height != spec.height || got.fourcc != want.fourcc {
            return Err(std::io::Error::other(format!(
                "the device gives {}x{} {} instead of {}x{} {}",
                got.width, got.height, got.fourcc, spec.width, spec.height, want.fourcc
            )));
        }
        tracing::info!(device = %spec.path.display(), camera = spec.camera, "capturing {}x{} {}", got.width, got.height, got.fourcc);
        let mut stream = MmapStream::with_buffers(&dev, Type::VideoCapture, 4)?;
        // A device that stops delivering (unplugged, a stalled driver) must not block this
        // thread for ever: after FRAME_TIMEOUT the error reopens the device, and `stop` is seen.
        stream.set_timeout(FRAME_TIMEOUT);
        let mut spare: Option<Frame> = None;
        while !stop.load(Ordering::Relaxed) {
            let (buf, meta) = stream.next()?;
            let ts = meta.timestamp.sec * 1_000_000 + meta.timestamp.usec;
            let age = (monotonic_us() - ts).max(0) as u64;
            let mut frame = spare.take().unwrap_or_default();
            let used = (meta.bytesused as usize).min(buf.len());
            match decode(
                spec.format,
                spec.width,
                spec.height,
                got.stride as usize,
                &buf[..used],
                &mut frame,
            ) {
                Ok(()) => {
                    frame.camera = spec.camera;
                    frame.seq = u64::from(meta.sequence);
                    frame.timestamp_us = clock::now_us().saturating_sub(age);
                    spare = sink(frame);
                }
                Err(e) => {
                    tracing::warn!(device = %spec.path.display(), "frame {} dropped: {e}", meta.sequence);
                    spare = Some(frame);
                }
            }
        }
        Ok(())
    }

    /// Streams `spec` into `sink` (which hands back a frame to reuse, if it has one) until
    /// `stop`, reopening the device after any error.
    pub fn spawn(
        spec: DeviceSpec,
        stop: Arc<AtomicBool>,
        mut sink: impl FnMut(Frame) -> Option<Frame> + Send + 'static,
    ) -> std::io::Result<std::thread::JoinHandle<()>> {
        std::thread::Builder::new()
            .name(format!("v4l2-{}", spec.camera))
            .spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    if let Err(e) = stream_once(&spec, &stop, &mut sink) {
                        tracing::warn!(device = %spec.path.display(), "{e}; reopening in 2 s");
                        std::thread::sleep(Duration::from_secs(2));
                    }
                }
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grey_yuyv_and_mjpeg_buffers_become_the_same_luma() {
        let (w, h) = (64u32, 48u32);
        let luma: Vec<u8> = (0..w * h).map(|i| ((i * 7) % 251) as u8).collect();
        let mut f = Frame::new();
        // GREY with a padded stride.
        let stride = 80usize;
        let mut grey = vec![0u8; stride * h as usize];
        for y in 0..h as usize {
            grey[y * stride..y * stride + w as usize]
                .copy_from_slice(&luma[y * w as usize..(y + 1) * w as usize]);
        }
        decode(PixelFormat::Grey, w, h, stride, &grey, &mut f).unwrap();
        assert_eq!(f.packed(), luma);
        // YUYV: Y0 U Y1 V.
        let yuyv: Vec<u8> = luma.iter().flat_map(|y| [*y, 128]).collect();
        decode(PixelFormat::Yuyv, w, h, 2 * w as usize, &yuyv, &mut f).unwrap();
        assert_eq!(f.packed(), luma);
        // MJPEG of a flat grey image decodes to that grey (JPEG is lossy elsewhere).
        let flat = image::GrayImage::from_pixel(w, h, image::Luma([90u8]));
        let mut jpeg = Vec::new();
        image::DynamicImage::ImageLuma8(flat)
            .write_to(
                &mut std::io::Cursor::new(&mut jpeg),
                image::ImageFormat::Jpeg,
            )
            .unwrap();
        decode(PixelFormat::Mjpeg, w, h, 0, &jpeg, &mut f).unwrap();
        assert!(f.packed().iter().all(|v| v.abs_diff(90) <= 1));
        // A truncated buffer and a JPEG of the wrong size are errors, not frames.
        assert!(decode(PixelFormat::Grey, w, h, w as usize, &luma[..100], &mut f).is_err());
        let err = decode(PixelFormat::Mjpeg, w * 2, h, 0, &jpeg, &mut f).unwrap_err();
        assert!(err.to_string().contains("64x48"), "{err}");
        assert_eq!(PixelFormat::parse("mjpg"), Some(PixelFormat::Mjpeg));
        assert_eq!(PixelFormat::parse("RGB3"), None);
    }
}
