//! Frames from image files: PNG and PGM/PPM through the `image` crate.
//!
//! Grey images are taken as they are (16-bit ones keep their high byte); colour images are
//! converted with the seed method's luma weights ([`crate::detect::Frame::set_rgb8`]), not the
//! `image` crate's Rec. 709 ones.

use std::path::{Path, PathBuf};

use image::DynamicImage;

use crate::detect::{Frame, FrameError};

/// Why an image file could not become a frame.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("{path}: cannot read image: {source}")]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("{path}: {source}")]
    Frame {
        path: PathBuf,
        #[source]
        source: FrameError,
    },
    #[error("{path}: cannot write image: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
}

/// The frame as an 8-bit grey image.
pub fn to_gray_image(frame: &Frame) -> image::GrayImage {
    let (w, h) = (frame.width(), frame.height());
    // `packed` has exactly w x h bytes, which is all `from_raw` checks.
    image::GrayImage::from_raw(w, h, frame.packed()).unwrap_or_else(|| image::GrayImage::new(w, h))
}

/// Saves a frame as an image file, the format chosen by the extension (PNG, PGM).
pub fn save_frame(path: &Path, frame: &Frame) -> Result<(), SourceError> {
    to_gray_image(frame)
        .save(path)
        .map_err(|source| SourceError::Write {
            path: path.to_owned(),
            source,
        })
}

/// Loads an image file into `frame` (reusing its buffer).
pub fn load_frame(path: &Path, frame: &mut Frame) -> Result<(), SourceError> {
    let img = image::open(path).map_err(|source| SourceError::Image {
        path: path.to_owned(),
        source,
    })?;
    let (w, h) = (img.width(), img.height());
    let res = match img {
        DynamicImage::ImageLuma8(g) => frame.set_grey(w, h, g.as_raw(), w as usize),
        DynamicImage::ImageLuma16(g) => {
            let bytes: Vec<u8> = g.as_raw().iter().map(|v| (v >> 8) as u8).collect();
            frame.set_grey(w, h, &bytes, w as usize)
        }
        DynamicImage::ImageRgb8(c) => frame.set_rgb8(w, h, c.as_raw(), 3 * w as usize),
        other => {
            let c = other.to_rgb8();
            frame.set_rgb8(w, h, c.as_raw(), 3 * w as usize)
        }
    };
    res.map_err(|source| SourceError::Frame {
        path: path.to_owned(),
        source,
    })
}
