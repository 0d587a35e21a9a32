//! From rays of several cameras to a position with its uncertainty.
//!
//! * [`triangulate`]: the seed's point nearest to N lines, and ours: weighted by the angular
//!   noise and range of each ray, with a covariance and clear refusals;
//! * [`associate`]: grouping rays of several cameras by capture time, rejecting outlier rays;
//! * [`filter`]: the constant-velocity Kalman filter on the position;
//! * [`constellation`], [`pose6`], [`attitude_filter`]: a rigid body of several LEDs (which
//!   ray sees which LED, the pose with its 6x6 covariance, the attitude filter);
//! * [`gp3p`], [`hypotheses`]: a pose from any three rays of any cameras, and the cold start
//!   that tries them against every ray there is;
//! * [`assign`]: sharing each camera's blobs out among several single-light vehicles, never
//!   swapping two silently; [`claim`]: which blobs are which constellation's;
//! * [`external_attitude`]: the autopilot's ATTITUDE on the capture clock, for a
//!   constellation's position-only fixes when no pose can be solved;
//! * [`estimate`]: what fusion hands to the link ([`OutgoingEstimate`]);
//! * [`settings`]: `[fusion]` of the config ([`FusionConfig`]).

pub mod assign;
pub mod associate;
pub mod attitude_filter;
pub mod claim;
pub mod constellation;
pub mod estimate;
pub mod external_attitude;
pub mod filter;
pub mod gp3p;
pub mod hypotheses;
pub mod joint_labels;
pub mod pose6;
pub mod settings;
pub mod triangulate;

pub use associate::{Associator, GroupResult, Observation};
pub use attitude_filter::AttitudeFilter;
pub use constellation::{AssociationParams, CameraRays, Constellation, ConstellationError};
pub use estimate::{BodyAttitude, FixKind, OutgoingEstimate};
pub use filter::{PositionFilter, Update};
pub use pose6::{LightRay, Pose6, PoseError};
pub use settings::FusionConfig;

pub use triangulate::{
    nearest_point_seed, triangulate, Fix, Ray, TriangulationError, TriangulationParams,
};
