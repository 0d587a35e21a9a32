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

    pub fn contains(&self, p: Pixel) -> bool {
        p.u >= f64::from(self.x) - 0.5
            && p.v >= f64::from(self.y) - 0.5
            && p.u < f64::from(self.x + self.w) - 0.5
            && p.v < f64::from(self.y + self.h) - 0.5
    }
}
