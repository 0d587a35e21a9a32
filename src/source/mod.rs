//! Where frames come from: image files, recorded sequences, the live frame stream, V4L2
//! cameras.

pub mod image_file;
pub mod sequence;
pub mod stream;
pub mod v4l2;

pub use image_file::{load_frame, save_frame, to_gray_image, SourceError};
