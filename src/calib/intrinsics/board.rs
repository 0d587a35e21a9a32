//! The chessboard of one image: its inner corners found by `calib-targets` (ChESS corners with
//! the saddle-point refiner, labelled on a grid), and each corner's board point `(u s, v s, 0)`.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::IntrinsicsError;
use crate::geometry::Pixel;

/// The board: inner corners and square size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoardSpec {
    pub cols: u32,
    pub rows: u32,
    pub square_m: f64,
}

/// One image's corners.
#[derive(Debug, Clone)]
pub struct View {
    pub name: String,
    pub pixels: Vec<Pixel>,
    pub points: Vec<Vector3<f64>>,
}

/// Detects the chessboard's corners in an image.
pub fn detect_view(
    name: &str,
    img: &image::GrayImage,
    board: &BoardSpec,
) -> Result<View, IntrinsicsError> {
    use calib_targets::detect::{self, ImageRefiner};
    let cfg = detect::default_chess_config().with_refiner(ImageRefiner::saddle_point());
    let params = calib_targets::chessboard::ChessboardParams::default();
    let det =
        detect::detect_chessboard(img, &cfg, &params).map_err(|e| IntrinsicsError::NoBoard {
            image: name.into(),
            reason: e.to_string(),
        })?;
    let max_side = board.cols.max(board.rows) as i32;
    let (umax, vmax) = det
        .corners
        .iter()
        .fold((0, 0), |(a, b), c| (a.max(c.grid.u), b.max(c.grid.v)));
    if det.corners.len() > (board.cols * board.rows) as usize
        || umax >= max_side
        || vmax >= max_side
    {
        return Err(IntrinsicsError::TooManyCorners {
            image: name.into(),
            found: det.corners.len(),
            cols: board.cols,
            rows: board.rows,
        });
    }
    if det.corners.len() < 8 {
        return Err(IntrinsicsError::NoBoard {
            image: name.into(),
            reason: format!("only {} corners", det.corners.len()),
        });
    }
    // calib-targets' pixel origin is the top-left pixel's centre, as ours.
    let pixels = det
        .corners
        .iter()
        .map(|c| Pixel::new(f64::from(c.position.x), f64::from(c.position.y)))
        .collect();
    let points = det
        .corners
        .iter()
        .map(|c| {
            Vector3::new(
                f64::from(c.grid.u) * board.square_m,
                f64::from(c.grid.v) * board.square_m,
                0.0,
            )
        })
        .collect();
    Ok(View {
        name: name.into(),
        pixels,
        points,
    })
}
