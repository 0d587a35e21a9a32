//! The encoding of one camera's [`Detections`] on the Zenoh key
//! `fisheye-mocap/<rig>/<camera>/blobs` (issue 16), documented in `docs/wire.md`: compact,
//! little-endian, versioned, with every length checked before it is read, so that a truncated,
//! garbled or foreign message is refused with the reason and never panics.
//!
//! ```text
//! offset size field
//!  0      4   magic "FMBL"
//!  4      1   version (1)
//!  5      1   time base: 0 the shared clock (CLOCK_REALTIME, us since the Unix epoch),
//!                        1 the source's own (a recording, a simulator's stream)
//!  6      1   status: 0 tracked, 1 coasting, 2 lost, 3 waiting for the pattern pose
//!  7      1   blob count N (at most 12)
//!  8      4   camera id (u32)
//! 12      8   sequence (u64)
//! 20      8   capture time, us (u64), in the time base
//! 28      4   candidates in the searched region (u32)
//! 32      4   static lights seen (u32)
//! 36      4   detection time, us (u32)
//! 40   N*48   blobs: centroid u, v (f64, px), covariance xx, xy, yy (f64, px^2),
//!             flux (f32), area (u32)
//! ```

use crate::geometry::Pixel;
use crate::pipeline::detections::MAX_BLOBS;
use crate::pipeline::{DetectedBlob, Detections, TrackStatus};

/// The first four bytes of every message.
pub const MAGIC: [u8; 4] = *b"FMBL";
/// The version this build writes and reads.
pub const VERSION: u8 = 1;
/// Header bytes before the blobs.
pub const HEADER_LEN: usize = 40;
/// Bytes per blob.
pub const BLOB_LEN: usize = 48;
/// The longest message: the header and [`MAX_BLOBS`] blobs.
pub const MAX_MESSAGE_LEN: usize = HEADER_LEN + MAX_BLOBS * BLOB_LEN;

/// Which clock a message's capture time is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeBase {
    /// CLOCK_REALTIME, microseconds since the Unix epoch, kept in step across hosts by chrony
    /// or PTP: the fusion node maps it onto its own clock.
    Shared,
    /// The source's own stamps (a recording, a simulator's frame stream), used as they are, as
    /// the daemon uses a local frame stream's.
    Source,
}

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("{len} bytes: shorter than the {HEADER_LEN}-byte header")]
    Short { len: usize },
    #[error("not a fisheye-mocap blobs message (magic {0:02x?})")]
    Magic([u8; 4]),
    #[error("version {0}, this build reads version {VERSION}")]
    Version(u8),
    #[error("time base {0} (0 shared, 1 source)")]
    TimeBase(u8),
    #[error("status {0} (0 tracked, 1 coasting, 2 lost, 3 pattern)")]
    Status(u8),
    #[error("{0} blobs, at most {MAX_BLOBS}")]
    TooManyBlobs(usize),
    #[error("{len} bytes for {blobs} blobs: {expected} expected")]
    Length {
        len: usize,
        blobs: usize,
        expected: usize,
    },
    #[error("blob {index}: {what} is not finite")]
    NotFinite { index: usize, what: &'static str },
}

/// One message: the detections and the clock of their capture time.
#[derive(Debug, Clone, PartialEq)]
pub struct BlobsMessage {
    pub time_base: TimeBase,
    pub detections: Detections,
}

fn status_code(s: TrackStatus) -> u8 {
    match s {
        TrackStatus::Tracked => 0,
        TrackStatus::Coasting => 1,
        TrackStatus::Lost => 2,
        TrackStatus::PatternPending => 3,
    }
}

impl BlobsMessage {
    /// The bytes ([`encode`]).
    pub fn encode(&self) -> Vec<u8> {
        encode(self.time_base, &self.detections, self.detections.capture_us)
    }

    /// Reads a message, refusing anything that is not exactly one.
    pub fn decode(b: &[u8]) -> Result<BlobsMessage, WireError> {
        if b.len() < HEADER_LEN {
            return Err(WireError::Short { len: b.len() });
        }
        let magic = [b[0], b[1], b[2], b[3]];
        if magic != MAGIC {
            return Err(WireError::Magic(magic));
        }
        if b[4] != VERSION {
            return Err(WireError::Version(b[4]));
        }
        let time_base = match b[5] {
            0 => TimeBase::Shared,
            1 => TimeBase::Source,
            t => return Err(WireError::TimeBase(t)),
        };
        let status = match b[6] {
            0 => TrackStatus::Tracked,
            1 => TrackStatus::Coasting,
            2 => TrackStatus::Lost,
            3 => TrackStatus::PatternPending,
            s => return Err(WireError::Status(s)),
        };
        let n = b[7] as usize;
        if n > MAX_BLOBS {
            return Err(WireError::TooManyBlobs(n));
        }
        let expected = HEADER_LEN + n * BLOB_LEN;
        if b.len() != expected {
            return Err(WireError::Length {
                len: b.len(),
                blobs: n,
                expected,
            });
        }
        let mut r = Reader { b, at: 8 };
        let camera_id = r.u32();
        let seq = r.u64();
        let capture_us = r.u64();
        let candidates = r.u32();
        let static_lights_seen = r.u32();
        let detect_us = r.u32();
        let mut blobs = Vec::with_capacity(n);
        for index in 0..n {
            let (u, v) = (r.f64(), r.f64());
            let cov = [r.f64(), r.f64(), r.f64()];
            let flux = r.f32() as f64;
            let area = r.u32();
            if !(u.is_finite() && v.is_finite()) {
                return Err(WireError::NotFinite {
                    index,
                    what: "the centroid",
                });
            }
            if !cov.iter().all(|c| c.is_finite()) {
                return Err(WireError::NotFinite {
                    index,
                    what: "the covariance",
                });
            }
            if !flux.is_finite() {
                return Err(WireError::NotFinite {
                    index,
                    what: "the flux",
                });
            }
            blobs.push(DetectedBlob {
                centroid: Pixel::new(u, v),
                covariance_px2: cov,
                flux,
                area,
            });
        }
        Ok(BlobsMessage {
            time_base,
            detections: Detections {
                camera_id,
                seq,
                capture_us,
                status,
                blobs,
                candidates,
                static_lights_seen,
                detect_us,
            },
        })
    }
}

/// The bytes of `d` with capture time `capture_us` on `time_base` (a camera node sends its
/// detections with the capture time mapped to the shared clock without copying them); blobs
/// beyond [`MAX_BLOBS`] are left out (the brightest come first).
pub fn encode(time_base: TimeBase, d: &Detections, capture_us: u64) -> Vec<u8> {
    let blobs = &d.blobs[..d.blobs.len().min(MAX_BLOBS)];
    let mut b = Vec::with_capacity(HEADER_LEN + blobs.len() * BLOB_LEN);
    b.extend_from_slice(&MAGIC);
    b.push(VERSION);
    b.push(match time_base {
        TimeBase::Shared => 0,
        TimeBase::Source => 1,
    });
    b.push(status_code(d.status));
    b.push(blobs.len() as u8);
    b.extend_from_slice(&d.camera_id.to_le_bytes());
    b.extend_from_slice(&d.seq.to_le_bytes());
    b.extend_from_slice(&capture_us.to_le_bytes());
    b.extend_from_slice(&d.candidates.to_le_bytes());
    b.extend_from_slice(&d.static_lights_seen.to_le_bytes());
    b.extend_from_slice(&d.detect_us.to_le_bytes());
    for x in blobs {
        for v in [
            x.centroid.u,
            x.centroid.v,
            x.covariance_px2[0],
            x.covariance_px2[1],
            x.covariance_px2[2],
        ] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(&(x.flux as f32).to_le_bytes());
        b.extend_from_slice(&x.area.to_le_bytes());
    }
    b
}

/// Reads little-endian fields from a slice whose length was checked.
struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.b[self.at..self.at + N]);
        self.at += N;
        out
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: usize) -> BlobsMessage {
        let mut d = Detections::empty(
            7,
            123_456_789_012,
            1_765_000_000_123_456,
            TrackStatus::Tracked,
        );
        d.candidates = 2;
        d.static_lights_seen = 5;
        d.detect_us = 61;
        d.blobs = (0..n)
            .map(|i| {
                DetectedBlob::isotropic(
                    Pixel::new(640.123456789 + i as f64, 399.987654321),
                    0.0123 * (i + 1) as f64,
                    1500.5,
                    17 + i as u32,
                )
            })
            .collect();
        BlobsMessage {
            time_base: TimeBase::Shared,
            detections: d,
        }
    }

    #[test]
    fn round_trips_exactly_and_has_the_documented_layout() {
        for n in [0, 1, 4, MAX_BLOBS] {
            let m = sample(n);
            let b = m.encode();
            assert_eq!(b.len(), HEADER_LEN + n * BLOB_LEN);
            assert_eq!(&b[0..4], b"FMBL");
            assert_eq!(b[4], 1);
            assert_eq!(b[7] as usize, n);
            assert_eq!(u32::from_le_bytes(b[8..12].try_into().unwrap()), 7);
            assert_eq!(
                u64::from_le_bytes(b[20..28].try_into().unwrap()),
                1_765_000_000_123_456
            );
            let back = BlobsMessage::decode(&b).unwrap();
            assert_eq!(back, m);
            if n > 0 {
                assert_eq!(
                    f64::from_le_bytes(b[40..48].try_into().unwrap()),
                    640.123456789
                );
                assert_eq!(back.detections.blobs[0].sigma_px(), 0.0123);
            }
        }
    }

    #[test]
    fn refuses_what_is_not_one_message_with_the_reason() {
        let good = sample(2).encode();
        assert_eq!(
            BlobsMessage::decode(&good[..10]),
            Err(WireError::Short { len: 10 })
        );
        assert!(matches!(
            BlobsMessage::decode(&good[..good.len() - 1]),
            Err(WireError::Length { .. })
        ));
        let mut b = good.clone();
        b[0] = b'X';
        assert!(matches!(BlobsMessage::decode(&b), Err(WireError::Magic(_))));
        let mut b = good.clone();
        b[4] = 2;
        assert_eq!(BlobsMessage::decode(&b), Err(WireError::Version(2)));
        let mut b = good.clone();
        b[6] = 9;
        assert_eq!(BlobsMessage::decode(&b), Err(WireError::Status(9)));
        let mut b = good.clone();
        b[7] = 13;
        assert_eq!(BlobsMessage::decode(&b), Err(WireError::TooManyBlobs(13)));
        let mut b = good.clone();
        b[40..48].copy_from_slice(&f64::NAN.to_le_bytes());
        assert_eq!(
            BlobsMessage::decode(&b),
            Err(WireError::NotFinite {
                index: 0,
                what: "the centroid"
            })
        );
    }

    #[test]
    fn arbitrary_bytes_never_panic() {
        let mut x = 0x9E3779B97F4A7C15u64;
        let good = sample(3).encode();
        for len in 0..good.len() + 8 {
            for _ in 0..50 {
                let mut b: Vec<u8> = (0..len)
                    .map(|i| {
                        x ^= x << 13;
                        x ^= x >> 7;
                        x ^= x << 17;
                        if i < good.len() && x % 3 != 0 {
                            good[i]
                        } else {
                            x as u8
                        }
                    })
                    .collect();
                let _ = BlobsMessage::decode(&b);
                b.truncate(len / 2);
                let _ = BlobsMessage::decode(&b);
            }
        }
    }
}
