//! The benches' four single-light vehicles (issue 28): one light each at the corners of a
//! 0.6 m square around the room centre, each on a UDP link of its own.

use fisheye_mocap::config::{Config, FleetVehicleConfig, LinkConfig, VehicleConfig};

/// The lights' room (x, y) offsets, metres.
pub const CORNERS: [(f64, f64); 4] = [(-0.3, -0.3), (0.3, -0.3), (0.3, 0.3), (-0.3, 0.3)];

/// `cfg` with its one vehicle and link replaced by the four of [`CORNERS`] (`[[vehicles]]`
/// `v0` to `v3`, each on its pad 0.1 m north of its corner at 1 m, with `cfg`'s light offset
/// and lever arm), vehicle `i`'s link `udpout:127.0.0.1:ports[i]` with `cfg`'s other link
/// settings.
pub fn four_vehicles(cfg: &Config, ports: [u16; 4]) -> Config {
    let mut fleet = cfg.clone();
    fleet.vehicles = CORNERS
        .iter()
        .zip(ports)
        .enumerate()
        .map(|(i, (c, port))| {
            let mut link = cfg.link.clone();
            link.address = format!("udpout:127.0.0.1:{port}");
            FleetVehicleConfig {
                name: format!("v{i}"),
                light_offset_frd_m: cfg.vehicle.light_offset_frd_m,
                lights_frd_m: None,
                lever_arm: cfg.vehicle.lever_arm,
                start_position_m: Some([c.0, c.1 + 0.1, 1.0]),
                start_sigma_m: 0.1,
                link,
            }
        })
        .collect();
    fleet.vehicle = VehicleConfig::absent();
    fleet.link = LinkConfig::absent();
    fleet
}
