//! Chessboard targets rendered in the true camera, for intrinsic calibration.
//!
//! Each sub-pixel sample's ray (interpolated from a table of rays through the pixel corners,
//! computed once per camera through the true lens) is intersected with the board's plane; the
//! sample takes the colour of the square it lands on (white margin around the squares, a dim
//! background off the board). Samples are averaged over the pixel (anti-aliasing), then the
//! sensor's noise and quantisation are applied.

use fisheye_mocap::camera::{Camera, LensModel};
use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::Pixel;
use nalgebra::{Isometry3, Vector3};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// A printed chessboard: `cols x rows` inner corners, squares of `square` metres, a white margin.
#[derive(Debug, Clone, Copy)]
pub struct Board {
    pub cols: u32,
    pub rows: u32,
    pub square: f64,
    pub margin: f64,
}

impl Board {
    /// Inner corner `(i, j)` in board coordinates (metres, z = 0).
    pub fn corner(&self, i: u32, j: u32) -> Vector3<f64> {
        Vector3::new(
            f64::from(i + 1) * self.square,
            f64::from(j + 1) * self.square,
            0.0,
        )
    }

    /// Board size without margin, metres.
    pub fn size(&self) -> (f64, f64) {
        (
            f64::from(self.cols + 1) * self.square,
            f64::from(self.rows + 1) * self.square,
        )
    }

    /// Reflectance at board coordinates, `None` off the board.
    fn shade(&self, x: f64, y: f64) -> Option<f64> {
        let (w, h) = self.size();
        if x < -self.margin || y < -self.margin || x > w + self.margin || y > h + self.margin {
            return None;
        }
        if x < 0.0 || y < 0.0 || x > w || y > h {
            return Some(1.0);
        }
        let parity = ((x / self.square).floor() as i64 + (y / self.square).floor() as i64) & 1;
        Some(if parity == 0 { 0.08 } else { 1.0 })
    }
}

/// Rays through pixel corners, for one camera.
pub struct RayTable {
    w: usize,
    h: usize,
    /// `(w + 1) x (h + 1)` room-frame unit rays (zero where the lens has none).
    rays: Vec<Vector3<f32>>,
}

impl RayTable {
    pub fn new(cam: &Camera) -> Self {
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut rays = Vec::with_capacity((w + 1) * (h + 1));
        for y in 0..=h {
            for x in 0..=w {
                let px = Pixel::new(x as f64 - 0.5, y as f64 - 0.5);
                let r = cam
                    .lens
                    .unproject(&px)
                    .map(|d| cam.pose.dir_to_room(&d).as_vector().cast::<f32>())
                    .unwrap_or_else(Vector3::zeros);
                rays.push(r);
            }
        }
        Self { w, h, rays }
    }
}

/// Renders a board at `board_to_room` into `frame`: `white` and `black` are the grey levels of
/// the board's paper and squares, `background` off the board; `ss` samples per pixel side.
#[allow(clippy::too_many_arguments)]
pub fn render_board<R: Rng>(
    cam: &Camera,
    table: &RayTable,
    board: &Board,
    board_to_room: &Isometry3<f64>,
    (white, background): (f64, f64),
    noise: f64,
    ss: usize,
    rng: &mut R,
    frame: &mut Frame,
) {
    let c = cam.pose.centre.0;
    let inv = board_to_room.inverse();
    // Camera centre and ray directions in board coordinates.
    let cb = inv * nalgebra::Point3::from(c);
    let rot = inv.rotation.to_rotation_matrix();
    let _ = frame.resize(cam.width, cam.height);
    let n = ss.max(1);
    for y in 0..table.h {
        let row = frame.row_mut(y as u32);
        for (x, px) in row.iter_mut().enumerate() {
            let r00 = table.rays[y * (table.w + 1) + x];
            let r10 = table.rays[y * (table.w + 1) + x + 1];
            let r01 = table.rays[(y + 1) * (table.w + 1) + x];
            let r11 = table.rays[(y + 1) * (table.w + 1) + x + 1];
            let mut acc = 0.0;
            if r00 == Vector3::zeros() || r11 == Vector3::zeros() {
                acc = background * (n * n) as f64;
            } else {
                for sy in 0..n {
                    let fy = (sy as f32 + 0.5) / n as f32;
                    for sx in 0..n {
                        let fx = (sx as f32 + 0.5) / n as f32;
                        let r = (r00 * (1.0 - fx) + r10 * fx) * (1.0 - fy)
                            + (r01 * (1.0 - fx) + r11 * fx) * fy;
                        let d = rot * r.cast::<f64>();
                        // Intersect with the board plane z = 0.
                        let v = if d.z.abs() > 1e-12 {
                            let t = -cb.z / d.z;
                            if t > 0.0 {
                                board
                                    .shade(cb.x + t * d.x, cb.y + t * d.y)
                                    .map(|s| s * white)
                            } else {
                                None
                            }
                        } else {
                            None
                        };
                        acc += v.unwrap_or(background);
                    }
                }
            }
            let mean = acc / (n * n) as f64;
            let g: f64 = StandardNormal.sample(rng);
            *px = (mean + noise * g).round().clamp(0.0, 255.0) as u8;
        }
    }
}
