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
        let mut sums = vec![0u32; tw as usize];
        let area = k * k;
        for ty in 0..th {
            sums.iter_mut().for_each(|s| *s = 0);
            for y in ty * k..(ty + 1) * k {
                let row = frame.row(y);
                for (tx, s) in sums.iter_mut().enumerate() {
                    let x0 = tx * k as usize;
                    *s += row[x0..x0 + k as usize]
                        .iter()
                        .map(|&v| u32::from(v))
                        .sum::<u32>();
                }
            }
            let out = &mut self.pixels[(ty * tw) as usize..((ty + 1) * tw) as usize];
            for (o, s) in out.iter_mut().zip(&sums) {
                *o = ((s + area / 2) / area).min(255) as u8;
            }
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
}
