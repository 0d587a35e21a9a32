//! From rays of several cameras to a position with its uncertainty.
//!
//! * [`triangulate`]: the seed's point nearest to N lines, and ours: weighted by the angular
//!   noise and range of each ray, with a covariance and clear refusals.

pub mod triangulate;

pub use triangulate::{
    nearest_point_seed, triangulate, Fix, Ray, TriangulationError, TriangulationParams,
};
