//! Where frames come from. For now: image files (PNG, PGM/PPM).

pub mod image_file;

pub use image_file::{load_frame, SourceError};
