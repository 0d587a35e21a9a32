//! From rays of several cameras to a position with its uncertainty.
//!
//! * [`triangulate`]: the seed's point nearest to N lines, and ours: weighted by the angular
//!   noise and range of each ray, with a covariance and clear refusals;
//! * [`associate`]: grouping rays of several cameras by capture time, rejecting outlier rays;
//! * [`filter`]: the constant-velocity Kalman filter on the position;
//! * [`estimate`]: what fusion hands to the link ([`OutgoingEstimate`]);
//! * [`settings`]: `[fusion]` of the config ([`FusionConfig`]).

pub mod associate;
pub mod estimate;
pub mod filter;
pub mod settings;
pub mod triangulate;

pub use associate::{Associator, GroupResult, Observation};
pub use estimate::OutgoingEstimate;
pub use filter::{PositionFilter, Update};
pub use settings::FusionConfig;

pub use triangulate::{
    nearest_point_seed, triangulate, Fix, Ray, TriangulationError, TriangulationParams,
};
