//! A frame shrunk for the live view: the mean of each `k x k` block of pixels (a box filter,
//! which keeps a small bright light visible as a grey dot), at most [`MAX_SIDE`] pixels on the
//! longer side.

use crate::detect::Frame;

/// The thumbnail's longer side, at most, pixels.
pub const MAX_SIDE: u32 = 240;

/// A grey thumbnail and the factor it was shrunk by.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Thumbnail {
    pub width: u32,
    pub height: u32,
    /// Frame pixels per thumbnail pixel (the same on both axes).
    pub factor: u32,
    pub pixels: Vec<u8>,
}

impl Thumbnail {
    /// Shrinks `frame` into `self`, reusing its buffer.
    pub fn shrink_from(&mut self, frame: &Frame) {
        let (w, h) = (frame.width(), frame.height());
        let k = w.max(h).div_ceil(MAX_SIDE).max(1);
        let (tw, th) = (w / k, h / k);
        self.width = tw;
        self.height = th;
        self.factor = k;
        self.pixels.clear();
        self.pixels.resize((tw * th) as usize, 0);
        if tw == 0 || th == 0 {
            return;
        }
        // Sums of k rows fit 16 bits up to k = 257 (a frame side of 61 680 pixels).
        if k * 255 <= u32::from(u16::MAX) {
            shrink_into::<u16>(frame, k, tw, th, &mut self.pixels);
        } else {
            shrink_into::<u32>(frame, k, tw, th, &mut self.pixels);
        }
    }
}

/// Each block row: the k frame rows added column by column (a straight run the compiler
/// vectorises), then each k columns of those sums into one pixel. Reading the frame once, row
/// by row, costs a few frame copies; block by block it cost ten detections.
fn shrink_into<T>(frame: &Frame, k: u32, tw: u32, th: u32, pixels: &mut [u8])
where
    T: Copy + Default + std::ops::AddAssign + From<u8> + Into<u32>,
{
    let used = (tw * k) as usize;
    let mut columns = vec![T::default(); used];
    // The rounded mean (s + area/2) / area by a multiplication: the quotient is at most 255,
    // so the product's error (2^-52 relative, under 2^-44) stays below the 1/area that
    // separates a fraction from the next integer for any area below 2^44, and the truncation
    // is the exact integer quotient; an integer division per pixel cost as much as the sums.
    let area = k * k;
    let (half, inv) = (f64::from(area / 2), 1.0 / f64::from(area));
    for ty in 0..th {
        columns.iter_mut().for_each(|c| *c = T::default());
        for y in ty * k..(ty + 1) * k {
            for (c, &v) in columns.iter_mut().zip(&frame.row(y)[..used]) {
                *c += T::from(v);
            }
        }
        let out = &mut pixels[(ty * tw) as usize..((ty + 1) * tw) as usize];
        for (o, block) in out.iter_mut().zip(columns.chunks_exact(k as usize)) {
            let s: u32 = block.iter().map(|&c| c.into()).sum();
            *o = ((f64::from(s) + half) * inv) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_are_averaged_and_the_size_follows_the_longer_side() {
        let mut f = Frame::black(800, 600).unwrap();
        // One 4x4 block of 200 at the top left: the first thumbnail pixel is 200 at factor 4.
        for y in 0..4 {
            for x in 0..4 {
                f.row_mut(y)[x] = 200;
            }
        }
        // One pixel of 160 in the next block: its mean is 10.
        f.row_mut(0)[4] = 160;
        let mut t = Thumbnail::default();
        t.shrink_from(&f);
        assert_eq!((t.width, t.height, t.factor), (200, 150, 4));
        assert_eq!(t.pixels[0], 200);
        assert_eq!(t.pixels[1], 10);
        assert_eq!(t.pixels[2], 0);
        assert_eq!(t.pixels.len(), 200 * 150);
        let mut small = Frame::black(100, 50).unwrap();
        small.row_mut(49)[99] = 7;
        t.shrink_from(&small);
        assert_eq!((t.width, t.height, t.factor), (100, 50, 1));
        assert_eq!(t.pixels[49 * 100 + 99], 7);
    }

    #[test]
    fn every_pixel_is_the_rounded_mean_of_its_block_on_an_uneven_frame() {
        // 1283 x 801: factor 6, the last 5 columns and 3 rows fall outside every block.
        let mut f = Frame::black(1283, 801).unwrap();
        let mut x: u32 = 12345;
        for y in 0..801 {
            for p in f.row_mut(y).iter_mut() {
                x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
                *p = (x >> 16) as u8;
            }
        }
        let mut t = Thumbnail::default();
        t.shrink_from(&f);
        assert_eq!((t.width, t.height, t.factor), (213, 133, 6));
        for ty in 0..133u32 {
            for tx in 0..213usize {
                let s: u32 = (ty * 6..ty * 6 + 6)
                    .map(|y| {
                        f.row(y)[tx * 6..tx * 6 + 6]
                            .iter()
                            .map(|&v| u32::from(v))
                            .sum::<u32>()
                    })
                    .sum();
                let want = ((s + 18) / 36) as u8;
                assert_eq!(t.pixels[ty as usize * 213 + tx], want, "pixel ({tx}, {ty})");
            }
        }
    }
}
