//! Frames, rotations and small shared math.
//!
//! The conventions are written down once, in `docs/conventions.md`; this module is where they
//! live in code. Points and directions carry their frame in their type ([`RoomPoint`],
//! [`CamPoint`], ...) so that a camera-frame vector cannot be passed where a room-frame one is
//! expected (the idea of strawlab's cam-geom).

pub mod frames;
pub mod geodetic;
pub mod math;
pub mod ned;
pub mod rotation;

pub use frames::{
    CamDir, CamPoint, CameraPose, FrdVector, FrdVelocity, NedPoint, NedVelocity, Pixel, RoomDir,
    RoomPoint, RoomVelocity,
};
pub use ned::RoomToNed;
