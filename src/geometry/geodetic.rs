//! Geodetic positions (latitude, longitude, altitude) to north/east/down about an origin, the
//! way each simulator computes its local frame, so that its truth and our room agree.
//!
//! * PX4: azimuthal equidistant projection on a sphere of 6 371 000 m (its `MapProjection`).
//! * ArduPilot: `Location::get_distance_NE`: 0.011131884502145034 m per 1e-7 degree of
//!   latitude (a 6 378 100 m sphere), longitude scaled by the cosine of the mean latitude.

use nalgebra::Vector3;

/// Whose local projection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Projection {
    Px4,
    ArduPilot,
}

/// A geodetic origin: latitude and longitude in degrees, altitude in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

/// North, east, down of `p` about `origin`.
pub fn to_ned(projection: Projection, p: &Geodetic, origin: &Geodetic) -> Vector3<f64> {
    let down = -(p.alt_m - origin.alt_m);
    match projection {
        Projection::Px4 => {
            const R: f64 = 6_371_000.0;
            let (la, lo) = (p.lat_deg.to_radians(), p.lon_deg.to_radians());
            let (la0, lo0) = (origin.lat_deg.to_radians(), origin.lon_deg.to_radians());
            let cos_d_lon = (lo - lo0).cos();
            let arg = (la0.sin() * la.sin() + la0.cos() * la.cos() * cos_d_lon).clamp(-1.0, 1.0);
            let c = arg.acos();
            let k = if c.abs() > 0.0 { c / c.sin() } else { 1.0 };
            Vector3::new(
                k * (la0.cos() * la.sin() - la0.sin() * la.cos() * cos_d_lon) * R,
                k * la.cos() * (lo - lo0).sin() * R,
                down,
            )
        }
        Projection::ArduPilot => {
            const SCALE: f64 = 0.011_131_884_502_145_034;
            let mean_lat = (p.lat_deg + origin.lat_deg) / 2.0;
            Vector3::new(
                (p.lat_deg - origin.lat_deg) * 1e7 * SCALE,
                (p.lon_deg - origin.lon_deg) * 1e7 * SCALE * mean_lat.to_radians().cos(),
                down,
            )
        }
    }
}

/// Latitude or longitude of a SIM_STATE message, degrees: its `*_int` field (degE7) when set;
/// else the float field, which holds degE7 too in some ArduPilot versions.
pub fn sim_state_degrees(int: i32, float: f32) -> f64 {
    if int != 0 {
        f64::from(int) * 1e-7
    } else if f64::from(float).abs() > 360.0 {
        f64::from(float) * 1e-7
    } else {
        f64::from(float)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_projections_agree_near_the_origin_and_px4_matches_a_known_distance() {
        let o = Geodetic {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        };
        // 10 m north, 5 m east, 2 m up on the PX4 sphere.
        let p = Geodetic {
            lat_deg: o.lat_deg + (10.0 / 6_371_000.0f64).to_degrees(),
            lon_deg: o.lon_deg + (5.0 / (6_371_000.0 * o.lat_deg.to_radians().cos())).to_degrees(),
            alt_m: o.alt_m + 2.0,
        };
        let px4 = to_ned(Projection::Px4, &p, &o);
        assert!((px4 - Vector3::new(10.0, 5.0, -2.0)).norm() < 1e-3, "{px4}");
        let ap = to_ned(Projection::ArduPilot, &p, &o);
        // ArduPilot's sphere is 6 378 100 m: 0.11 % longer.
        assert!(
            (ap.x / px4.x - 6_378_100.0 / 6_371_000.0).abs() < 1e-5,
            "{ap} {px4}"
        );
        assert_eq!(ap.z, px4.z);
        assert_eq!(sim_state_degrees(480_000_000, 0.0), 48.0);
        assert_eq!(sim_state_degrees(0, 4.8e8), 48.0);
        assert_eq!(sim_state_degrees(0, 48.0), 48.0);
    }
}
