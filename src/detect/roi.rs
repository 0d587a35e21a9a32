//! A rectangle of the image (the tracking window), in whole pixels, clipped to the frame.

use serde::{Deserialize, Serialize};

use crate::geometry::Pixel;

/// A rectangle of the image: `x, y` top-left pixel, `w x h` pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Roi {
    pub x: u32,
    pub y: u32,
    pub w: u32,
    pub h: u32,
}

impl Roi {
    /// The rectangle clipped to a `width x height` image; `None` if nothing is left.
    pub fn clip(&self, width: u32, height: u32) -> Option<Roi> {
        let x0 = self.x.min(width);
        let y0 = self.y.min(height);
        let x1 = self.x.saturating_add(self.w).min(width);
        let y1 = self.y.saturating_add(self.h).min(height);
        (x1 > x0 && y1 > y0).then_some(Roi {
            x: x0,
            y: y0,
            w: x1 - x0,
            h: y1 - y0,
        })
    }

    /// A square of side `side` centred on `c`, clipped to the image.
    pub fn centred(c: Pixel, side: u32, width: u32, height: u32) -> Option<Roi> {
        let half = f64::from(side) / 2.0;
        let x0 = (c.u - half).round().max(0.0);
        let y0 = (c.v - half).round().max(0.0);
        if !(x0.is_finite() && y0.is_finite()) || x0 >= f64::from(width) || y0 >= f64::from(height)
        {
            return None;
        }
        Roi {
            x: x0 as u32,
            y: y0 as u32,
            w: side,
            h: side,
        }
        .clip(width, height)
    }

    /// What is left of this rectangle outside `other`: up to four rectangles (the rows above
    /// it, the rows below it, and left and right of it in between).
    pub fn minus(&self, other: &Roi) -> [Option<Roi>; 4] {
        let (ax1, ay1) = (self.x + self.w, self.y + self.h);
        let (bx1, by1) = (other.x + other.w, other.y + other.h);
        // Rows of `self` that `other` spans.
        let (my0, my1) = (self.y.max(other.y), ay1.min(by1));
        if my0 >= my1 || self.x.max(other.x) >= ax1.min(bx1) {
            return [Some(*self), None, None, None];
        }
        let rect = |x: u32, y: u32, x1: u32, y1: u32| {
            (x1 > x && y1 > y).then_some(Roi {
                x,
                y,
                w: x1 - x,
                h: y1 - y,
            })
        };
        [
            rect(self.x, self.y, ax1, my0),
            rect(self.x, my1, ax1, ay1),
            rect(self.x, my0, other.x.min(ax1), my1),
            rect(bx1.max(self.x), my0, ax1, my1),
        ]
    }

    pub fn contains(&self, p: Pixel) -> bool {
        p.u >= f64::from(self.x) - 0.5
            && p.v >= f64::from(self.y) - 0.5
            && p.u < f64::from(self.x + self.w) - 0.5
            && p.v < f64::from(self.y + self.h) - 0.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_is_left_outside_another_rectangle_covers_every_pixel_once() {
        let a = Roi {
            x: 3,
            y: 2,
            w: 20,
            h: 12,
        };
        let others = [
            Roi {
                x: 8,
                y: 5,
                w: 4,
                h: 3,
            }, // inside
            Roi {
                x: 0,
                y: 0,
                w: 6,
                h: 40,
            }, // over the left side
            Roi {
                x: 10,
                y: 10,
                w: 30,
                h: 30,
            }, // a corner
            Roi {
                x: 30,
                y: 0,
                w: 5,
                h: 5,
            }, // apart
            Roi {
                x: 0,
                y: 0,
                w: 50,
                h: 50,
            }, // all of it
            Roi {
                x: 3,
                y: 2,
                w: 20,
                h: 1,
            }, // its first row
        ];
        for b in others {
            let parts = a.minus(&b);
            for y in 0..30u32 {
                for x in 0..40u32 {
                    let p = Pixel::new(f64::from(x), f64::from(y));
                    let n = parts.iter().flatten().filter(|r| r.contains(p)).count();
                    let want = usize::from(a.contains(p) && !b.contains(p));
                    assert_eq!(n, want, "pixel ({x}, {y}) of {a:?} minus {b:?}: {parts:?}");
                }
            }
        }
    }
}
