//! The missions the pilot flies: from the floor to a hold, a square of waypoints, landing; or
//! a reboot of the autopilot on the ground first (`--mission`, or a TOML file).

use std::path::Path;

use serde::Deserialize;

use super::{REBOOT_TIMEOUT_S, TAKEOFF_TIMEOUT_S};

/// A mission: take off to `altitude_m`, hold, fly `waypoints` (north, east offsets from the
/// take-off point, metres) at `speed_mps` with `dwell_s` at each, land.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Mission {
    /// Seconds on the ground, armed or not, before the take-off (the estimator settles).
    #[serde(default = "default_ground")]
    pub ground_s: f64,
    pub altitude_m: f64,
    pub hold_s: f64,
    #[serde(default)]
    pub waypoints: Vec<[f64; 2]>,
    #[serde(default = "default_speed")]
    pub speed_mps: f64,
    #[serde(default)]
    pub dwell_s: f64,
    /// Seconds recorded on the ground after the autopilot disarmed.
    #[serde(default = "default_after")]
    pub after_s: f64,
    /// Reboot the autopilot on the ground (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) after
    /// `ground_s`, wait for it to come back, and `ground_s` again before the take-off: what a
    /// user does after changing its parameters, with the daemon running throughout.
    #[serde(default)]
    pub reboot_on_ground: bool,
    /// Turn the heading through this many degrees (clockwise seen from above) at
    /// [`YAW_TURN_RATE_DEG_S`] after the hold, in place: with an LED constellation, a full
    /// turn on our yaw alone.
    #[serde(default)]
    pub yaw_turn_deg: f64,
}

/// The rate of the mission's yaw turn, degrees per second.
pub const YAW_TURN_RATE_DEG_S: f64 = 30.0;

fn default_ground() -> f64 {
    5.0
}
fn default_speed() -> f64 {
    0.5
}
fn default_after() -> f64 {
    3.0
}

impl Mission {
    /// Take off to 1 m, hold 30 s, land.
    pub fn hover() -> Mission {
        Mission {
            ground_s: default_ground(),
            altitude_m: 1.0,
            hold_s: 30.0,
            waypoints: Vec::new(),
            speed_mps: default_speed(),
            dwell_s: 0.0,
            after_s: default_after(),
            reboot_on_ground: false,
            yaw_turn_deg: 0.0,
        }
    }

    /// The autopilot rebooted on the ground, then take off to 1 m, hold 10 s, land.
    pub fn reboot() -> Mission {
        Mission {
            hold_s: 10.0,
            reboot_on_ground: true,
            ..Mission::hover()
        }
    }

    /// The default: take off to 1 m, hold 30 s, a 1 m square at 0.5 m/s with 5 s at each
    /// corner, land.
    pub fn square() -> Mission {
        Mission {
            waypoints: vec![[1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]],
            dwell_s: 5.0,
            ..Mission::hover()
        }
    }

    /// `square` with a full turn of the heading in place after the hold (the mission of a
    /// vehicle with an LED constellation, flown without a compass).
    pub fn square_turn() -> Mission {
        Mission {
            yaw_turn_deg: 360.0,
            ..Mission::square()
        }
    }

    /// `hover`, `square`, `square-turn`, `reboot`, or a TOML file with the fields of
    /// [`Mission`].
    pub fn parse(s: &str) -> Result<Mission, String> {
        let m = match s {
            "hover" => Mission::hover(),
            "square" => Mission::square(),
            "square-turn" => Mission::square_turn(),
            "reboot" => Mission::reboot(),
            path => {
                let text = std::fs::read_to_string(Path::new(path))
                    .map_err(|e| format!("{path}: cannot read the mission: {e}"))?;
                toml::from_str(&text).map_err(|e| format!("{path}: {}", e.message()))?
            }
        };
        m.validate().map_err(|e| format!("mission {s}: {e}"))?;
        Ok(m)
    }

    fn validate(&self) -> Result<(), String> {
        let pos = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(format!("{name} must be in [{lo}, {hi}], got {v}"))
            }
        };
        pos("ground_s", self.ground_s, 0.0, 600.0)?;
        pos("altitude_m", self.altitude_m, 0.2, 3.0)?;
        pos("hold_s", self.hold_s, 0.0, 3600.0)?;
        pos("speed_mps", self.speed_mps, 0.05, 3.0)?;
        pos("dwell_s", self.dwell_s, 0.0, 600.0)?;
        pos("after_s", self.after_s, 0.0, 600.0)?;
        pos("yaw_turn_deg", self.yaw_turn_deg, -3600.0, 3600.0)?;
        for (i, w) in self.waypoints.iter().enumerate() {
            pos(&format!("waypoints[{i}] north"), w[0], -5.0, 5.0)?;
            pos(&format!("waypoints[{i}] east"), w[1], -5.0, 5.0)?;
        }
        Ok(())
    }

    /// Seconds the mission flies (from the take-off command to the landing command), for
    /// timeouts and the harness's own duration.
    pub fn flight_s(&self) -> f64 {
        let mut len = 0.0;
        let mut at = [0.0, 0.0];
        for w in &self.waypoints {
            len += ((w[0] - at[0]).powi(2) + (w[1] - at[1]).powi(2)).sqrt();
            at = *w;
        }
        TAKEOFF_TIMEOUT_S
            + if self.reboot_on_ground {
                REBOOT_TIMEOUT_S + self.ground_s
            } else {
                0.0
            }
            + self.hold_s
            + self.yaw_turn_deg.abs() / YAW_TURN_RATE_DEG_S
            + len / self.speed_mps
            + self.dwell_s * self.waypoints.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missions_parse_and_bad_ones_name_the_field() {
        assert_eq!(Mission::parse("square").unwrap().waypoints.len(), 4);
        assert!(Mission::parse("hover").unwrap().waypoints.is_empty());
        let dir = std::env::temp_dir().join(format!("fm-mission-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("m.toml");
        std::fs::write(
            &p,
            "altitude_m = 1.5\nhold_s = 10\nwaypoints = [[0.5, 0.0]]\n",
        )
        .unwrap();
        let m = Mission::parse(p.to_str().unwrap()).unwrap();
        assert_eq!(m.altitude_m, 1.5);
        assert_eq!(m.speed_mps, 0.5);
        std::fs::write(&p, "altitude_m = 9\nhold_s = 10\n").unwrap();
        let e = Mission::parse(p.to_str().unwrap()).unwrap_err();
        assert!(e.contains("altitude_m"), "{e}");
        std::fs::write(&p, "altitude_m = 1\nhold = 10\n").unwrap();
        assert!(Mission::parse(p.to_str().unwrap()).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
        // 25 s take-off budget + 30 s hold + 4 m at 0.5 m/s + 4 x 5 s.
        assert!((Mission::square().flight_s() - (25.0 + 30.0 + 8.0 + 20.0)).abs() < 1e-9);
    }
}
