//! The grey-scale frame that detection reads.
//!
//! 8-bit grey pixels in a buffer that is reused from frame to frame (no allocation once it
//! has grown to the camera's size). Colour input converts with the seed method's weights
//! `Y = 0.299 R + 0.587 G + 0.114 B` (ITU-R BT.601), in 14-bit fixed point as OpenCV's
//! `cvtColor` does; YUYV (YUY2) frames already carry that luma and only their Y bytes are kept.

/// Why a frame buffer could not be taken.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FrameError {
    #[error("frame size {width}x{height} is invalid")]
    InvalidSize { width: u32, height: u32 },
    #[error("row stride {stride} is smaller than the row ({row} bytes)")]
    StrideTooSmall { stride: usize, row: usize },
    #[error("buffer of {got} bytes is too small for the frame ({needed} bytes)")]
    BufferTooSmall { needed: usize, got: usize },
    #[error("YUYV frames need an even width, got {width}")]
    OddYuyvWidth { width: u32 },
}

/// BT.601 luma weights in 14-bit fixed point (sum 16384).
const WR: u32 = 4899;
const WG: u32 = 9617;
const WB: u32 = 1868;

/// A grey-scale frame of one camera.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Frame {
    /// Camera index in the config.
    pub camera: u32,
    /// Sequence number from the source.
    pub seq: u64,
    /// Capture time, microseconds at mid-exposure, on the source's clock.
    pub timestamp_us: u64,
    width: u32,
    height: u32,
    stride: usize,
    data: Vec<u8>,
}

fn needed(
    width: u32,
    height: u32,
    stride: usize,
    bytes_per_px: usize,
) -> Result<usize, FrameError> {
    if width == 0 || height == 0 {
        return Err(FrameError::InvalidSize { width, height });
    }
    let row = width as usize * bytes_per_px;
    if stride < row {
        return Err(FrameError::StrideTooSmall { stride, row });
    }
    Ok(stride * (height as usize - 1) + row)
}

/// Checks that `src` holds a `width x height` image of `bytes_per_px` with rows `stride` apart.
fn check_source(
    width: u32,
    height: u32,
    src: &[u8],
    stride: usize,
    bytes_per_px: usize,
) -> Result<(), FrameError> {
    let n = needed(width, height, stride, bytes_per_px)?;
    if src.len() < n {
        return Err(FrameError::BufferTooSmall {
            needed: n,
            got: src.len(),
        });
    }
    Ok(())
}

impl Frame {
    /// An empty frame; buffers grow on first use.
    pub fn new() -> Self {
        Self::default()
    }

    /// A black frame of the given size.
    pub fn black(width: u32, height: u32) -> Result<Self, FrameError> {
        let mut f = Self::new();
        f.resize(width, height)?;
        Ok(f)
    }

    /// Takes ownership of a grey buffer without copying.
    pub fn from_grey(
        width: u32,
        height: u32,
        stride: usize,
        data: Vec<u8>,
    ) -> Result<Self, FrameError> {
        let n = needed(width, height, stride, 1)?;
        if data.len() < n {
            return Err(FrameError::BufferTooSmall {
                needed: n,
                got: data.len(),
            });
        }
        Ok(Self {
            width,
            height,
            stride,
            data,
            ..Self::default()
        })
    }

    /// Sets the size (packed rows), keeping the buffer's allocation when it is large enough.
    /// Pixel values are unspecified afterwards.
    pub fn resize(&mut self, width: u32, height: u32) -> Result<(), FrameError> {
        let n = needed(width, height, width as usize, 1)?;
        self.width = width;
        self.height = height;
        self.stride = width as usize;
        self.data.resize(n, 0);
        Ok(())
    }

    /// Copies grey pixels in.
    pub fn set_grey(
        &mut self,
        width: u32,
        height: u32,
        src: &[u8],
        src_stride: usize,
    ) -> Result<(), FrameError> {
        check_source(width, height, src, src_stride, 1)?;
        self.resize(width, height)?;
        let w = width as usize;
        for y in 0..height as usize {
            self.data[y * w..(y + 1) * w].copy_from_slice(&src[y * src_stride..y * src_stride + w]);
        }
        Ok(())
    }

    /// Converts packed RGB8 in: `Y = 0.299 R + 0.587 G + 0.114 B`, rounded.
    pub fn set_rgb8(
        &mut self,
        width: u32,
        height: u32,
        src: &[u8],
        src_stride: usize,
    ) -> Result<(), FrameError> {
        check_source(width, height, src, src_stride, 3)?;
        self.resize(width, height)?;
        let w = width as usize;
        for y in 0..height as usize {
            let s = &src[y * src_stride..y * src_stride + 3 * w];
            let d = &mut self.data[y * w..(y + 1) * w];
            for (px, rgb) in d.iter_mut().zip(s.chunks_exact(3)) {
                let v = u32::from(rgb[0]) * WR + u32::from(rgb[1]) * WG + u32::from(rgb[2]) * WB;
                *px = ((v + (1 << 13)) >> 14) as u8;
            }
        }
        Ok(())
    }

    /// Takes the luma of YUYV (Y0 U Y1 V) pixels.
    pub fn set_yuyv(
        &mut self,
        width: u32,
        height: u32,
        src: &[u8],
        src_stride: usize,
    ) -> Result<(), FrameError> {
        if width % 2 != 0 {
            return Err(FrameError::OddYuyvWidth { width });
        }
        check_source(width, height, src, src_stride, 2)?;
        self.resize(width, height)?;
        let w = width as usize;
        for y in 0..height as usize {
            let s = &src[y * src_stride..y * src_stride + 2 * w];
            let d = &mut self.data[y * w..(y + 1) * w];
            for (px, yu) in d.iter_mut().zip(s.chunks_exact(2)) {
                *px = yu[0];
            }
        }
        Ok(())
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Row `y` (its `width` pixels). Panics if `y >= height`, like slice indexing.
    #[inline]
    pub fn row(&self, y: u32) -> &[u8] {
        let s = y as usize * self.stride;
        &self.data[s..s + self.width as usize]
    }

    /// Mutable row `y`.
    #[inline]
    pub fn row_mut(&mut self, y: u32) -> &mut [u8] {
        let s = y as usize * self.stride;
        let w = self.width as usize;
        &mut self.data[s..s + w]
    }

    /// Pixel at `(x, y)`, or `None` outside.
    pub fn get(&self, x: u32, y: u32) -> Option<u8> {
        (x < self.width && y < self.height)
            .then(|| self.data[y as usize * self.stride + x as usize])
    }

    /// The pixels of a frame whose rows are packed (as [`Self::resize`] leaves them), to be
    /// written in place: a grey frame read straight from a socket into its buffer.
    pub fn packed_mut(&mut self) -> &mut [u8] {
        let n = (self.stride * self.height as usize).min(self.data.len());
        &mut self.data[..n]
    }

    /// The whole buffer (rows `stride` apart).
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// The pixels row after row without the stride's padding (`width x height` bytes).
    pub fn packed(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize);
        for y in 0..self.height {
            out.extend_from_slice(self.row(y));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_converts_with_bt601_weights() {
        let mut f = Frame::new();
        let src = [255, 0, 0, 0, 255, 0, 0, 0, 255, 200, 100, 50];
        f.set_rgb8(4, 1, &src, 12).unwrap();
        let want = [
            0.299 * 255.0,
            0.587 * 255.0,
            0.114 * 255.0,
            0.299 * 200.0 + 0.587 * 100.0 + 0.114 * 50.0,
        ];
        for (got, w) in f.row(0).iter().zip(want) {
            assert!((f64::from(*got) - w).abs() <= 0.5, "{got} vs {w}");
        }
    }

    #[test]
    fn yuyv_keeps_luma_and_strides_are_honoured() {
        let mut f = Frame::new();
        // 2x2 with a padded stride of 6 bytes.
        let src = [10, 128, 20, 128, 0, 0, 30, 128, 40, 128];
        f.set_yuyv(2, 2, &src, 6).unwrap();
        assert_eq!(f.row(0), &[10, 20]);
        assert_eq!(f.row(1), &[30, 40]);
        assert_eq!(
            f.set_yuyv(3, 1, &src, 6),
            Err(FrameError::OddYuyvWidth { width: 3 })
        );
        assert!(matches!(
            f.set_grey(4, 4, &src, 4),
            Err(FrameError::BufferTooSmall { .. })
        ));
        assert!(matches!(
            f.set_grey(0, 4, &src, 4),
            Err(FrameError::InvalidSize { .. })
        ));
    }

    #[test]
    fn buffer_is_reused() {
        let mut f = Frame::black(64, 64).unwrap();
        let ptr = f.data().as_ptr();
        let src = vec![7u8; 64 * 64];
        f.set_grey(64, 64, &src, 64).unwrap();
        assert_eq!(f.data().as_ptr(), ptr);
        assert_eq!(f.get(63, 63), Some(7));
        assert_eq!(f.get(64, 0), None);
    }
}
