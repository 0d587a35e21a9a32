//! The live frame stream: a versioned, length-prefixed protocol over TCP.
//!
//! Each frame is a 40-byte little-endian header followed by its pixels:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `FMFR` |
//! | 4 | 2 | version (1) |
//! | 6 | 2 | pixel format: 0 = GREY8, 1 = RGB8, 2 = YUYV |
//! | 8 | 4 | camera id |
//! | 12 | 4 | width |
//! | 16 | 4 | height |
//! | 20 | 8 | sequence number |
//! | 28 | 8 | capture timestamp, microseconds (mid-exposure) |
//! | 36 | 4 | payload length in bytes (must equal width x height x bytes per pixel) |
//!
//! A receiver that acknowledges (the SITL's lockstep) answers each processed frame with 16
//! bytes: magic `FMAK`, camera id (u32), sequence number (u64).
//!
//! The receiver trusts nothing in a header before checking it against its configuration
//! ([`read_frame`] with a [`Receiver`]): a malformed header, a size other than the camera's
//! configured width and height, a truncated header or payload, or a frame that does not complete
//! within the frame timeout is an error (the daemon logs it and drops that connection; the
//! listener stays up). No buffer is sized from a header before that check, so a header alone
//! can make the receiver allocate at most one configured frame. A frame of a camera id the
//! configuration does not have is read into a small fixed buffer and discarded.

use std::io;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

use crate::detect::{Frame, FrameError};

pub const MAGIC: [u8; 4] = *b"FMFR";
pub const ACK_MAGIC: [u8; 4] = *b"FMAK";
pub const VERSION: u16 = 1;
pub const HEADER_LEN: usize = 40;
/// Largest accepted side, pixels.
pub const MAX_SIDE: u32 = 8192;

/// Pixel formats on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    Grey8 = 0,
    Rgb8 = 1,
    Yuyv = 2,
}

impl PixelFormat {
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Grey8 => 1,
            PixelFormat::Rgb8 => 3,
            PixelFormat::Yuyv => 2,
        }
    }
}

/// A decoded header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    pub format: PixelFormat,
    pub camera: u32,
    pub width: u32,
    pub height: u32,
    pub seq: u64,
    pub timestamp_us: u64,
    pub payload_len: u32,
}

/// Why a frame was refused.
#[derive(Debug, thiserror::Error)]
pub enum StreamError {
    #[error("bad magic {0:02x?} (expected \"FMFR\")")]
    BadMagic([u8; 4]),
    #[error("unsupported protocol version {0} (this daemon speaks {VERSION})")]
    BadVersion(u16),
    #[error("unknown pixel format {0}")]
    BadFormat(u16),
    #[error("frame size {width}x{height} out of range (1..{MAX_SIDE})")]
    BadSize { width: u32, height: u32 },
    #[error("payload length {got} does not match {width}x{height} {format:?} ({want} bytes)")]
    BadLength {
        got: u32,
        want: u64,
        width: u32,
        height: u32,
        format: PixelFormat,
    },
    #[error(
        "camera id {camera}: frame is {width}x{height}, the config says {want_width}x{want_height}"
    )]
    WrongSize {
        camera: u32,
        width: u32,
        height: u32,
        want_width: u32,
        want_height: u32,
    },
    #[error("connection closed {got} bytes into a {want}-byte header")]
    TruncatedHeader { got: usize, want: usize },
    #[error("connection closed inside the payload of camera {camera} frame {seq}")]
    TruncatedPayload { camera: u32, seq: u64 },
    #[error("frame not complete {0} ms after its first byte")]
    FrameTimeout(u64),
    #[error("no frame for {0} s")]
    Idle(u64),
    #[error("pixels: {0}")]
    Frame(#[from] FrameError),
    #[error("{0}")]
    Io(#[from] io::Error),
}

impl Header {
    pub fn encode(&self) -> [u8; HEADER_LEN] {
        let mut b = [0u8; HEADER_LEN];
        b[0..4].copy_from_slice(&MAGIC);
        b[4..6].copy_from_slice(&VERSION.to_le_bytes());
        b[6..8].copy_from_slice(&(self.format as u16).to_le_bytes());
        b[8..12].copy_from_slice(&self.camera.to_le_bytes());
        b[12..16].copy_from_slice(&self.width.to_le_bytes());
        b[16..20].copy_from_slice(&self.height.to_le_bytes());
        b[20..28].copy_from_slice(&self.seq.to_le_bytes());
        b[28..36].copy_from_slice(&self.timestamp_us.to_le_bytes());
        b[36..40].copy_from_slice(&self.payload_len.to_le_bytes());
        b
    }

    pub fn decode(b: &[u8; HEADER_LEN]) -> Result<Header, StreamError> {
        let u16_at = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let u64_at = |i: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[i..i + 8]);
            u64::from_le_bytes(a)
        };
        let magic = [b[0], b[1], b[2], b[3]];
        if magic != MAGIC {
            return Err(StreamError::BadMagic(magic));
        }
        let version = u16_at(4);
        if version != VERSION {
            return Err(StreamError::BadVersion(version));
        }
        let format = match u16_at(6) {
            0 => PixelFormat::Grey8,
            1 => PixelFormat::Rgb8,
            2 => PixelFormat::Yuyv,
            f => return Err(StreamError::BadFormat(f)),
        };
        let (width, height) = (u32_at(12), u32_at(16));
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
            return Err(StreamError::BadSize { width, height });
        }
        let payload_len = u32_at(36);
        let want = u64::from(width) * u64::from(height) * format.bytes_per_pixel() as u64;
        if u64::from(payload_len) != want {
            return Err(StreamError::BadLength {
                got: payload_len,
                want,
                width,
                height,
                format,
            });
        }
        Ok(Header {
            format,
            camera: u32_at(8),
            width,
            height,
            seq: u64_at(20),
            timestamp_us: u64_at(28),
            payload_len,
        })
    }
}

/// Appends one grey frame (header and pixels) to `out`.
pub fn encode_grey_frame(camera: u32, frame: &Frame, out: &mut Vec<u8>) {
    let h = Header {
        format: PixelFormat::Grey8,
        camera,
        width: frame.width(),
        height: frame.height(),
        seq: frame.seq,
        timestamp_us: frame.timestamp_us,
        payload_len: frame.width() * frame.height(),
    };
    out.reserve(HEADER_LEN + h.payload_len as usize);
    out.extend_from_slice(&h.encode());
    for y in 0..frame.height() {
        out.extend_from_slice(frame.row(y));
    }
}

/// Writes one grey frame.
pub async fn write_grey_frame<W: AsyncWrite + Unpin>(
    w: &mut W,
    camera: u32,
    frame: &Frame,
) -> io::Result<()> {
    let mut buf = Vec::new();
    encode_grey_frame(camera, frame, &mut buf);
    w.write_all(&buf).await
}

/// What a receiver expects: the configured size of each camera id and the timeouts.
pub trait Receiver {
    /// The configured `(width, height)` of camera `id`, or `None` for an id it does not have.
    fn size_of(&self, camera: u32) -> Option<(u32, u32)>;
    /// A frame must be complete this long after its first byte.
    fn frame_timeout(&self) -> std::time::Duration;
    /// A connection with no frame started for this long is closed.
    fn idle_timeout(&self) -> std::time::Duration;
}

/// What [`read_frame`] read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Read {
    /// A frame of a configured camera, now in `frame`.
    Frame(Header),
    /// A well-formed frame of a camera id the receiver does not have; its payload was discarded.
    UnknownCamera(Header),
    /// The sender closed the connection between frames.
    End,
}

/// Reads one frame into `frame` (its buffer is reused; `scratch` holds colour payloads), after
/// checking its header against `rx`.
pub async fn read_frame<R: AsyncRead + Unpin>(
    r: &mut R,
    frame: &mut Frame,
    scratch: &mut Vec<u8>,
    rx: &impl Receiver,
) -> Result<Read, StreamError> {
    let mut hb = [0u8; HEADER_LEN];
    // The first byte may take up to the idle timeout; the rest of the frame the frame timeout.
    let idle = rx.idle_timeout();
    let n = match tokio::time::timeout(idle, r.read(&mut hb[..1])).await {
        Err(_) => return Err(StreamError::Idle(idle.as_secs())),
        Ok(r) => r?,
    };
    if n == 0 {
        return Ok(Read::End);
    }
    let ft = rx.frame_timeout();
    match tokio::time::timeout(ft, read_rest(r, &mut hb, frame, scratch, rx)).await {
        Err(_) => Err(StreamError::FrameTimeout(ft.as_millis() as u64)),
        Ok(r) => r,
    }
}

async fn read_rest<R: AsyncRead + Unpin>(
    r: &mut R,
    hb: &mut [u8; HEADER_LEN],
    frame: &mut Frame,
    scratch: &mut Vec<u8>,
    rx: &impl Receiver,
) -> Result<Read, StreamError> {
    let mut got = 1;
    while got < HEADER_LEN {
        match r.read(&mut hb[got..]).await? {
            0 => {
                return Err(StreamError::TruncatedHeader {
                    got,
                    want: HEADER_LEN,
                })
            }
            n => got += n,
        }
    }
    let h = Header::decode(hb)?;
    let truncated = |e: io::Error| {
        if e.kind() == io::ErrorKind::UnexpectedEof {
            StreamError::TruncatedPayload {
                camera: h.camera,
                seq: h.seq,
            }
        } else {
            StreamError::Io(e)
        }
    };
    let Some((want_width, want_height)) = rx.size_of(h.camera) else {
        // Discard through a fixed buffer: an unknown id costs no allocation.
        let mut sink = [0u8; 16 * 1024];
        let mut left = h.payload_len as usize;
        while left > 0 {
            let n = left.min(sink.len());
            r.read_exact(&mut sink[..n]).await.map_err(truncated)?;
            left -= n;
        }
        return Ok(Read::UnknownCamera(h));
    };
    if (h.width, h.height) != (want_width, want_height) {
        return Err(StreamError::WrongSize {
            camera: h.camera,
            width: h.width,
            height: h.height,
            want_width,
            want_height,
        });
    }
    let w = h.width as usize;
    match h.format {
        // Grey pixels go straight from the socket into the frame (a 1280x800 frame's copy
        // was a fifth of the daemon's time at 4 x 120 Hz).
        PixelFormat::Grey8 => {
            frame.resize(h.width, h.height)?;
            r.read_exact(frame.packed_mut()).await.map_err(truncated)?;
        }
        PixelFormat::Rgb8 | PixelFormat::Yuyv => {
            scratch.resize(h.payload_len as usize, 0);
            r.read_exact(scratch).await.map_err(truncated)?;
            if h.format == PixelFormat::Rgb8 {
                frame.set_rgb8(h.width, h.height, scratch, 3 * w)?;
            } else {
                frame.set_yuyv(h.width, h.height, scratch, 2 * w)?;
            }
        }
    }
    frame.camera = h.camera;
    frame.seq = h.seq;
    frame.timestamp_us = h.timestamp_us;
    Ok(Read::Frame(h))
}

/// Writes an acknowledgement.
pub async fn write_ack<W: AsyncWrite + Unpin>(w: &mut W, camera: u32, seq: u64) -> io::Result<()> {
    let mut b = [0u8; 16];
    b[0..4].copy_from_slice(&ACK_MAGIC);
    b[4..8].copy_from_slice(&camera.to_le_bytes());
    b[8..16].copy_from_slice(&seq.to_le_bytes());
    w.write_all(&b).await
}

/// Reads an acknowledgement: `(camera, seq)`.
pub async fn read_ack<R: AsyncRead + Unpin>(r: &mut R) -> io::Result<(u32, u64)> {
    let mut b = [0u8; 16];
    r.read_exact(&mut b).await?;
    decode_ack(&b)
}

/// Decodes the 16 bytes of an acknowledgement: `(camera, seq)`.
pub fn decode_ack(b: &[u8; 16]) -> io::Result<(u32, u64)> {
    if b[0..4] != ACK_MAGIC {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            "bad acknowledgement magic",
        ));
    }
    let camera = u32::from_le_bytes([b[4], b[5], b[6], b[7]]);
    let mut s = [0u8; 8];
    s.copy_from_slice(&b[8..16]);
    Ok((camera, u64::from_le_bytes(s)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    /// Cameras 0..4 at 8x4, short timeouts.
    struct Rx;
    impl Receiver for Rx {
        fn size_of(&self, camera: u32) -> Option<(u32, u32)> {
            (camera < 4).then_some((8, 4))
        }
        fn frame_timeout(&self) -> Duration {
            Duration::from_millis(200)
        }
        fn idle_timeout(&self) -> Duration {
            Duration::from_millis(400)
        }
    }

    fn test_frame(w: u32, h: u32) -> Frame {
        let mut f = Frame::black(w, h).unwrap();
        f.seq = 5;
        f.timestamp_us = 999;
        f
    }

    #[test]
    fn header_round_trips_and_bad_headers_are_named() {
        let h = Header {
            format: PixelFormat::Grey8,
            camera: 3,
            width: 800,
            height: 600,
            seq: 77,
            timestamp_us: 123_456_789,
            payload_len: 480_000,
        };
        assert_eq!(Header::decode(&h.encode()).unwrap(), h);
        let mut b = h.encode();
        b[0] = b'X';
        assert!(matches!(Header::decode(&b), Err(StreamError::BadMagic(_))));
        let mut b = h.encode();
        b[4] = 9;
        assert!(matches!(
            Header::decode(&b),
            Err(StreamError::BadVersion(9))
        ));
        let mut b = h.encode();
        b[36..40].copy_from_slice(&5u32.to_le_bytes());
        assert!(matches!(
            Header::decode(&b),
            Err(StreamError::BadLength { .. })
        ));
        let mut b = h.encode();
        b[12..16].copy_from_slice(&100_000u32.to_le_bytes());
        assert!(matches!(
            Header::decode(&b),
            Err(StreamError::BadSize { .. })
        ));
    }

    #[tokio::test]
    async fn frames_round_trip_through_a_byte_stream() {
        let mut f = test_frame(8, 4);
        for y in 0..4 {
            for (x, v) in f.row_mut(y).iter_mut().enumerate() {
                *v = (x as u32 + 10 * y) as u8;
            }
        }
        let mut buf = Vec::new();
        write_grey_frame(&mut buf, 2, &f).await.unwrap();
        write_ack(&mut buf, 2, 5).await.unwrap();
        let mut r = buf.as_slice();
        let mut g = Frame::new();
        let mut scratch = Vec::new();
        let Read::Frame(h) = read_frame(&mut r, &mut g, &mut scratch, &Rx).await.unwrap() else {
            panic!("expected a frame")
        };
        assert_eq!(h.camera, 2);
        assert_eq!(g.row(3), f.row(3));
        assert_eq!((g.seq, g.timestamp_us, g.camera), (5, 999, 2));
        assert_eq!(read_ack(&mut r).await.unwrap(), (2, 5));
        assert_eq!(
            read_frame(&mut r, &mut g, &mut scratch, &Rx).await.unwrap(),
            Read::End
        );
    }

    #[tokio::test]
    async fn a_frame_of_another_size_than_configured_is_refused_before_any_allocation() {
        // A header alone for 8192 x 8192 RGB (201 MB) on a camera configured 8 x 4.
        let h = Header {
            format: PixelFormat::Rgb8,
            camera: 1,
            width: 8192,
            height: 8192,
            seq: 0,
            timestamp_us: 0,
            payload_len: 8192 * 8192 * 3,
        };
        let b = h.encode();
        let mut r = &b[..];
        let (mut g, mut scratch) = (Frame::new(), Vec::new());
        let e = read_frame(&mut r, &mut g, &mut scratch, &Rx)
            .await
            .unwrap_err();
        assert!(matches!(e, StreamError::WrongSize { camera: 1, .. }), "{e}");
        assert_eq!(
            e.to_string(),
            "camera id 1: frame is 8192x8192, the config says 8x4"
        );
        assert_eq!(scratch.capacity(), 0);
    }

    #[tokio::test]
    async fn an_unknown_camera_is_skipped_and_the_next_frame_read() {
        let mut buf = Vec::new();
        write_grey_frame(&mut buf, 9, &test_frame(64, 64))
            .await
            .unwrap();
        write_grey_frame(&mut buf, 3, &test_frame(8, 4))
            .await
            .unwrap();
        let mut r = buf.as_slice();
        let (mut g, mut scratch) = (Frame::new(), Vec::new());
        let first = read_frame(&mut r, &mut g, &mut scratch, &Rx).await.unwrap();
        assert!(matches!(
            first,
            Read::UnknownCamera(Header { camera: 9, .. })
        ));
        assert_eq!(
            scratch.capacity(),
            0,
            "an unknown camera's payload is not buffered"
        );
        let second = read_frame(&mut r, &mut g, &mut scratch, &Rx).await.unwrap();
        assert!(matches!(second, Read::Frame(Header { camera: 3, .. })));
    }

    #[tokio::test]
    async fn truncation_is_an_error_not_a_clean_end() {
        let mut buf = Vec::new();
        write_grey_frame(&mut buf, 0, &test_frame(8, 4))
            .await
            .unwrap();
        let (mut g, mut scratch) = (Frame::new(), Vec::new());
        let mut r = &buf[..17];
        let e = read_frame(&mut r, &mut g, &mut scratch, &Rx)
            .await
            .unwrap_err();
        assert!(
            matches!(e, StreamError::TruncatedHeader { got: 17, .. }),
            "{e}"
        );
        let mut r = &buf[..HEADER_LEN + 3];
        let e = read_frame(&mut r, &mut g, &mut scratch, &Rx)
            .await
            .unwrap_err();
        assert!(
            matches!(e, StreamError::TruncatedPayload { camera: 0, seq: 5 }),
            "{e}"
        );
    }

    #[tokio::test]
    async fn a_slow_sender_times_out_and_a_silent_one_is_closed() {
        let mut buf = Vec::new();
        write_grey_frame(&mut buf, 0, &test_frame(8, 4))
            .await
            .unwrap();
        // One byte every 100 ms: the frame cannot complete in 200 ms.
        let (mut client, mut server) = tokio::io::duplex(64);
        let bytes = buf.clone();
        let slow = tokio::spawn(async move {
            for b in bytes {
                if client.write_all(&[b]).await.is_err() {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        });
        let (mut g, mut scratch) = (Frame::new(), Vec::new());
        let e = read_frame(&mut server, &mut g, &mut scratch, &Rx)
            .await
            .unwrap_err();
        assert!(matches!(e, StreamError::FrameTimeout(200)), "{e}");
        drop(server);
        let _ = slow.await;
        let (_client, mut server) = tokio::io::duplex(64);
        let e = read_frame(&mut server, &mut g, &mut scratch, &Rx)
            .await
            .unwrap_err();
        assert!(matches!(e, StreamError::Idle(_)), "{e}");
    }
}
