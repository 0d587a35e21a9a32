//! Typed points and directions in the three frames the library uses.
//!
//! * room frame: right-handed, Z up, metres ([`RoomPoint`], [`RoomDir`]);
//! * camera frame: OpenCV's, x right, y down, z forward along the optical axis, metres
//!   ([`CamPoint`], [`CamDir`]);
//! * pixels: `u` right, `v` down, `(0, 0)` at the centre of the top-left pixel ([`Pixel`]).
//!
//! A [`CameraPose`] holds the rotation camera -> room and the camera centre in the room:
//! `room = R * cam + centre`.

use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// A position on the image, in pixels; `(0, 0)` is the centre of the top-left pixel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pixel {
    pub u: f64,
    pub v: f64,
}

impl Pixel {
    pub const fn new(u: f64, v: f64) -> Self {
        Self { u, v }
    }

    pub fn is_finite(&self) -> bool {
        self.u.is_finite() && self.v.is_finite()
    }

    /// Euclidean distance to another pixel.
    pub fn distance(&self, other: &Pixel) -> f64 {
        (self.u - other.u).hypot(self.v - other.v)
    }
}

macro_rules! point_type {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
        #[serde(transparent)]
        pub struct $name(pub Vector3<f64>);

        impl $name {
            pub fn new(x: f64, y: f64, z: f64) -> Self {
                Self(Vector3::new(x, y, z))
            }
            pub fn coords(&self) -> &Vector3<f64> {
                &self.0
            }
            pub fn is_finite(&self) -> bool {
                self.0.iter().all(|c| c.is_finite())
            }
        }
    };
}

macro_rules! dir_type {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
        #[serde(transparent)]
        pub struct $name(Vector3<f64>);

        impl $name {
            /// Normalises `v`; `None` for a zero or non-finite vector.
            pub fn new_normalize(v: Vector3<f64>) -> Option<Self> {
                let n = v.norm();
                (n.is_finite() && n > 0.0).then(|| Self(v / n))
            }
            /// The unit vector.
            pub fn as_vector(&self) -> &Vector3<f64> {
                &self.0
            }
            /// Angle to another direction of the same frame, radians, accurate near zero.
            pub fn angle_to(&self, other: &Self) -> f64 {
                let c = self.0.cross(&other.0).norm();
                let d = self.0.dot(&other.0);
                c.atan2(d)
            }
        }
    };
}

point_type!(
    /// A point in the room frame (right-handed, Z up, metres).
    RoomPoint
);
point_type!(
    /// A point in a camera frame (OpenCV: x right, y down, z forward, metres).
    CamPoint
);
point_type!(
    /// A point in the autopilot's local frame: north, east, down, metres from the room's origin
    /// (MAVLink's LOCAL_NED, what VISION_POSITION_ESTIMATE carries).
    NedPoint
);
point_type!(
    /// A vector in the vehicle's body frame FRD (forward, right, down), metres: the light's
    /// offset from the centre of gravity.
    FrdVector
);
point_type!(
    /// A velocity in the room frame, metres per second (the filter's, what fusion sends on).
    RoomVelocity
);
point_type!(
    /// A velocity in the autopilot's local NED frame, metres per second.
    NedVelocity
);
point_type!(
    /// A velocity in the vehicle's body frame FRD, metres per second (ODOMETRY's twist).
    FrdVelocity
);
dir_type!(
    /// A unit direction in the room frame.
    RoomDir
);
dir_type!(
    /// A unit direction in a camera frame (a bearing vector).
    CamDir
);

/// Where a camera is and where it looks: `room = rot_cam_to_room * cam + centre`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraPose {
    /// Rotation taking camera-frame vectors to room-frame vectors.
    pub rot_cam_to_room: Rotation3<f64>,
    /// Camera centre (the lens' projection centre) in the room frame, metres.
    pub centre: RoomPoint,
}

impl CameraPose {
    pub fn new(rot_cam_to_room: Rotation3<f64>, centre: RoomPoint) -> Self {
        Self {
            rot_cam_to_room,
            centre,
        }
    }

    /// From OpenCV's world -> camera convention (`cam = R * world + t`, as in `solvePnP`).
    pub fn from_world_to_cam(r_world_to_cam: Rotation3<f64>, t: Vector3<f64>) -> Self {
        let r = r_world_to_cam.inverse();
        Self {
            rot_cam_to_room: r,
            centre: RoomPoint(-(r * t)),
        }
    }

    /// OpenCV's world -> camera rotation and translation.
    pub fn to_world_to_cam(&self) -> (Rotation3<f64>, Vector3<f64>) {
        let r = self.rot_cam_to_room.inverse();
        (r, -(r * self.centre.0))
    }

    pub fn room_to_cam(&self, p: &RoomPoint) -> CamPoint {
        CamPoint(
            self.rot_cam_to_room
                .inverse_transform_vector(&(p.0 - self.centre.0)),
        )
    }

    pub fn cam_to_room(&self, p: &CamPoint) -> RoomPoint {
        RoomPoint(self.rot_cam_to_room * p.0 + self.centre.0)
    }

    pub fn dir_to_room(&self, d: &CamDir) -> RoomDir {
        RoomDir(self.rot_cam_to_room * d.0)
    }

    pub fn dir_to_cam(&self, d: &RoomDir) -> CamDir {
        CamDir(self.rot_cam_to_room.inverse_transform_vector(&d.0))
    }

    /// The optical axis (camera +z) in the room frame.
    pub fn optical_axis(&self) -> RoomDir {
        RoomDir(self.rot_cam_to_room * Vector3::z())
    }

    /// Position difference (metres) and rotation angle difference (radians) to another pose.
    pub fn difference(&self, other: &CameraPose) -> (f64, f64) {
        let dp = (self.centre.0 - other.centre.0).norm();
        let da = super::rotation::rotation_angle(
            &(self.rot_cam_to_room.inverse() * other.rot_cam_to_room),
        );
        (dp, da)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_round_trips_points_and_directions() {
        let r = Rotation3::from_euler_angles(0.3, -1.1, 2.0);
        let pose = CameraPose::new(r, RoomPoint::new(1.0, -2.0, 0.5));
        let p = RoomPoint::new(0.2, 0.4, 1.7);
        let back = pose.cam_to_room(&pose.room_to_cam(&p));
        assert!((back.0 - p.0).norm() < 1e-12);
        let (rw, t) = pose.to_world_to_cam();
        let again = CameraPose::from_world_to_cam(rw, t);
        let (dp, da) = pose.difference(&again);
        assert!(dp < 1e-12 && da < 1e-12);
        // The camera centre maps to the camera-frame origin.
        assert!(pose.room_to_cam(&pose.centre).0.norm() < 1e-12);
    }

    #[test]
    fn direction_angle_is_accurate_near_zero() {
        let a = CamDir::new_normalize(Vector3::new(0.0, 0.0, 1.0)).unwrap();
        let b = CamDir::new_normalize(Vector3::new(1e-9, 0.0, 1.0)).unwrap();
        assert!((a.angle_to(&b) - 1e-9).abs() < 1e-18);
        assert!(CamDir::new_normalize(Vector3::zeros()).is_none());
        assert!(CamDir::new_normalize(Vector3::new(f64::NAN, 0.0, 1.0)).is_none());
    }
}
