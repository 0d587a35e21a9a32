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
//! bytes: magic `FMAK`, camera id (u32), sequence number (u64). A malformed or oversized header
//! is rejected with a logged reason and the connection dropped; the listener stays up.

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

/// Reads one frame into `frame` (its buffer is reused; `scratch` holds colour payloads).
/// `Ok(None)` at a clean end of stream.
pub async fn read_frame<R: AsyncRead + Unpin>(
    r: &mut R,
    frame: &mut Frame,
    scratch: &mut Vec<u8>,
) -> Result<Option<Header>, StreamError> {
    let mut hb = [0u8; HEADER_LEN];
    match r.read_exact(&mut hb).await {
        Ok(_) => {}
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e.into()),
    }
    let h = Header::decode(&hb)?;
    scratch.resize(h.payload_len as usize, 0);
    r.read_exact(scratch).await?;
    let w = h.width as usize;
    match h.format {
        PixelFormat::Grey8 => frame.set_grey(h.width, h.height, scratch, w)?,
        PixelFormat::Rgb8 => frame.set_rgb8(h.width, h.height, scratch, 3 * w)?,
        PixelFormat::Yuyv => frame.set_yuyv(h.width, h.height, scratch, 2 * w)?,
    }
    frame.camera = h.camera;
    frame.seq = h.seq;
    frame.timestamp_us = h.timestamp_us;
    Ok(Some(h))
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
        let mut f = Frame::black(8, 4).unwrap();
        for y in 0..4 {
            for (x, v) in f.row_mut(y).iter_mut().enumerate() {
                *v = (x as u32 + 10 * y) as u8;
            }
        }
        f.seq = 5;
        f.timestamp_us = 999;
        let mut buf = Vec::new();
        write_grey_frame(&mut buf, 2, &f).await.unwrap();
        write_ack(&mut buf, 2, 5).await.unwrap();
        let mut r = buf.as_slice();
        let mut g = Frame::new();
        let mut scratch = Vec::new();
        let h = read_frame(&mut r, &mut g, &mut scratch)
            .await
            .unwrap()
            .unwrap();
        assert_eq!(h.camera, 2);
        assert_eq!(g.row(3), f.row(3));
        assert_eq!((g.seq, g.timestamp_us, g.camera), (5, 999, 2));
        assert_eq!(read_ack(&mut r).await.unwrap(), (2, 5));
        assert!(read_frame(&mut r, &mut g, &mut scratch)
            .await
            .unwrap()
            .is_none());
    }
}
