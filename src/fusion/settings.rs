//! Fusion's own settings (`[fusion]` of the config): grouping rays by capture time, the
//! triangulation's refusals, and the filter's noise and gate.

use serde::{Deserialize, Serialize};

use super::{AssociationParams, TriangulationParams};

/// Fusion settings.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Rays whose capture times differ by less than this are one observation, microseconds.
    pub group_window_us: u64,
    /// How long to wait for the other cameras of a group, microseconds of capture time.
    pub group_timeout_us: u64,
    pub triangulation: TriangulationParams,
    /// White-acceleration noise of the constant-velocity filter, m/s^2 (one sigma).
    pub accel_noise: f64,
    /// Fixes further than this many sigmas from the filter's prediction are rejected.
    pub gate_sigma: f64,
    /// White angular-acceleration noise of the attitude filter (with `vehicle.lights_frd_m`),
    /// rad/s^2 (one sigma).
    pub angular_accel_noise: f64,
    /// Matching the rays to the LEDs (with `vehicle.lights_frd_m`).
    pub constellation: AssociationParams,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            group_window_us: 2_000,
            group_timeout_us: 20_000,
            triangulation: TriangulationParams::default(),
            accel_noise: 4.0,
            gate_sigma: 5.0,
            angular_accel_noise: 20.0,
            constellation: AssociationParams::default(),
        }
    }
}
