//! What was understood, in words (`fisheye-mocap check`).

use nalgebra::Vector3;

use super::{Config, LeverArm};
use crate::camera::LensModel;

impl Config {
    /// A human-readable account of what was understood (`fisheye-mocap check`).
    pub fn describe(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!(
            "room: X axis heading {:.2} deg from north",
            self.room.heading_deg
        ));
        match &self.room.origin {
            Some(o) => s.push_str(&format!(
                ", EKF origin {:.7} {:.7} alt {:.2} m\n",
                o.lat_deg, o.lon_deg, o.alt_m
            )),
            None => s.push_str(", no EKF origin (ArduPilot needs one)\n"),
        }
        for (i, c) in self.cameras.iter().enumerate() {
            match self.camera_at_start(i) {
                Ok((cam, known)) => {
                    let pose = if known {
                        let a = *cam.pose.optical_axis().as_vector();
                        format!(
                            "centre ({:.3}, {:.3}, {:.3}) m, looking ({:.3}, {:.3}, {:.3})",
                            cam.pose.centre.0.x,
                            cam.pose.centre.0.y,
                            cam.pose.centre.0.z,
                            a.x,
                            a.y,
                            a.z
                        )
                    } else {
                        format!(
                            "pose from the pattern at start-up (its first {} frames showing exactly the 5 pattern lights)",
                            self.pattern.as_ref().map(|p| p.frames).unwrap_or(0)
                        )
                    };
                    let source = match (&c.device, c.source) {
                        (_, super::CameraSource::Zenoh) => format!(
                            "a camera node over Zenoh (key fisheye-mocap/{}/{}/blobs)",
                            self.zenoh.as_ref().map(|z| z.rig.as_str()).unwrap_or("?"),
                            c.name
                        ),
                        (Some(d), _) => format!(
                            "V4L2 {} ({}){}",
                            d.display(),
                            c.pixel_format.as_deref().unwrap_or("GREY"),
                            if cfg!(feature = "v4l2") {
                                ""
                            } else {
                                ", NOT in this build (rebuild with --features v4l2)"
                            }
                        ),
                        (None, _) => "frame stream".into(),
                    };
                    s.push_str(&format!(
                        "camera {} (id {}): {}x{} {}, field of view {}, {pose}, {} static lights, frames from {source}\n",
                        c.name,
                        c.id,
                        c.width,
                        c.height,
                        cam.lens.name(),
                        field_of_view(&cam.lens, cam.width, cam.height),
                        c.static_lights.len()
                    ));
                }
                Err(e) => s.push_str(&format!("cameras: {e}\n")),
            }
        }
        let entries = self.vehicle_entries();
        if self.is_fleet() {
            let bodies = self
                .vehicles
                .iter()
                .filter(|v| v.lights_frd_m.is_some())
                .count();
            let how = match (bodies, entries.len() - bodies) {
                (0, _) => "one light each, each light's blobs shared out frame by frame by the predicted positions (none swapped silently)".to_string(),
                (_, 0) => "an LED constellation each, each camera's blobs claimed by the vehicle whose predicted LEDs they are near (a blob two vehicles' LEDs want goes to neither)".to_string(),
                (b, l) => format!("{b} with an LED constellation (claiming the blobs near their predicted LEDs), {l} with one light (sharing out the rest by the predicted positions); none swapped silently"),
            };
            s.push_str(&format!("vehicles: {}, {how}\n", entries.len()));
        }
        for e in &entries {
            s.push_str(&describe_vehicle(e));
        }
        s.push_str(&format!(
            "frame stream: listening on {}{}\n",
            self.stream.listen,
            if self.stream.ack {
                ", acknowledging frames"
            } else {
                ""
            }
        ));
        for e in &entries {
            let l = &e.link;
            let who = if self.is_fleet() {
                format!("{} ", e.vehicle.name())
            } else {
                String::new()
            };
            s.push_str(&format!(
                "{who}link: {} as system {} component {}, target system {}, {} Hz, {}{}, timestamps from {:?}, {}\n",
                l.address,
                l.system_id.unwrap_or(l.target_system),
                l.component_id,
                l.target_system,
                l.rate_hz,
                if l.send_vision_position_estimate { "VISION_POSITION_ESTIMATE" } else { "" },
                if l.send_odometry { " + ODOMETRY" } else { "" },
                l.timestamps,
                if l.signing_key.is_some() { "signed" } else { "unsigned" }
            ));
        }
        if let Some(z) = &self.zenoh {
            let list = |v: &[String]| {
                if v.is_empty() {
                    "none".to_string()
                } else {
                    v.join(", ")
                }
            };
            s.push_str(&format!(
                "zenoh: rig {}, listen {}, connect {}, time base {}, clock offset at most {} ms, {}\n",
                z.rig,
                list(&z.listen),
                list(&z.connect),
                match z.time_base {
                    crate::net::settings::TimeBaseSetting::Shared => "shared (CLOCK_REALTIME)",
                    crate::net::settings::TimeBaseSetting::Source => "source (the frames' stamps)",
                },
                z.max_clock_offset_ms,
                match &z.tls {
                    Some(t) => format!(
                        "mutual TLS (CA {}{}), {}",
                        t.ca.display(),
                        if t.verify_name { "" } else { ", host names not checked" },
                        if t.hosts.is_empty() {
                            "any host of the rig's CA may publish any camera".to_string()
                        } else {
                            let who: Vec<String> = t
                                .hosts
                                .iter()
                                .map(|(h, c)| format!("{h} publishes {}", c.join(", ")))
                                .collect();
                            format!("access control: {}", who.join("; "))
                        }
                    ),
                    None => "no TLS (loopback only)".into(),
                }
            ));
        }
        match &self.ui {
            Some(u) => s.push_str(&format!(
                "live view: http://{}/{}\n",
                u.listen,
                if u.token.is_some() {
                    "?token=... (the config's token)"
                } else {
                    ""
                }
            )),
            None => s.push_str("live view: off (no [ui])\n"),
        }
        match &self.vrpn {
            Some(v) => s.push_str(&format!(
                "VRPN server: {} (TCP and UDP), {}\n",
                v.listen,
                entries
                    .iter()
                    .map(|e| format!(
                        "tracker \"{}\" (sensor 0){}",
                        e.vehicle.name(),
                        if e.vehicle.lights_frd_m.is_some() {
                            ": the centre of gravity and the attitude, body FLU -> room"
                        } else {
                            ": the light's position, identity quaternion (one light has no attitude)"
                        }
                    ))
                    .collect::<Vec<_>>()
                    .join("; ")
            )),
            None => s.push_str("VRPN server: off (no [vrpn])\n"),
        }
        s.push_str(&self.security_summary());
        s.push('\n');
        s
    }

    /// One line: what listens where (or connects where) and with what authentication
    /// (docs/security.md says the same at length).
    pub fn security_summary(&self) -> String {
        let mut parts = Vec::new();
        let st = &self.stream.listen;
        parts.push(match st.strip_prefix("unix:") {
            Some(p) => format!("frame stream on Unix socket {p} (mode 0660)"),
            None => match st.parse::<std::net::SocketAddr>() {
                Ok(a) if a.ip().is_loopback() => {
                    format!("frame stream on {st} (loopback: this host only, no authentication)")
                }
                _ => format!(
                    "frame stream on {st} BEYOND LOOPBACK WITHOUT AUTHENTICATION (stream.allow_remote): whoever reaches it can fly the vehicle"
                ),
            },
        });
        for e in self.vehicle_entries() {
            parts.push(link_security(&e.link));
        }
        parts.push(match &self.ui {
            None => "live view off".into(),
            Some(u) => match &u.token {
                Some(_) => format!(
                    "live view on {} (token; other sites' pages refused)",
                    u.listen
                ),
                None => format!(
                    "live view on {} (loopback, no token; other sites' pages and names other than an address refused)",
                    u.listen
                ),
            },
        });
        parts.push(match &self.vrpn {
            None => "VRPN off".into(),
            Some(v) if v.allow_remote => format!(
                "VRPN on {} beyond loopback (no authentication: anyone who reaches it reads the poses)",
                v.listen
            ),
            Some(v) => format!("VRPN on {} (loopback)", v.listen),
        });
        parts.push(match &self.zenoh {
            None => "no camera nodes".into(),
            Some(z) => {
                let ends: Vec<&String> = z.listen.iter().chain(z.connect.iter()).collect();
                let ends = ends
                    .iter()
                    .map(|e| e.as_str())
                    .collect::<Vec<_>>()
                    .join(", ");
                match &z.tls {
                    Some(t) if t.hosts.is_empty() => format!(
                        "camera nodes over Zenoh at {ends} (mutual TLS; any host of the rig's CA may publish any camera)"
                    ),
                    Some(_) => format!(
                        "camera nodes over Zenoh at {ends} (mutual TLS; each host only its own cameras)"
                    ),
                    None => format!("camera nodes over Zenoh at {ends} (loopback, no TLS)"),
                }
            }
        });
        format!("security: {}", parts.join("; "))
    }
}

/// One line on a link's exposure (`security_summary`).
fn link_security(l: &super::LinkConfig) -> String {
    let (kind, rest) = l.address.split_once(':').unwrap_or(("", &l.address));
    let host = rest.rsplit_once(':').map(|(h, _)| h).unwrap_or(rest);
    let loopback = host
        .trim_matches(|c| c == '[' || c == ']')
        .parse::<std::net::IpAddr>()
        .is_ok_and(|ip| ip.is_loopback());
    let signed = if l.signing_key.is_some() {
        "signed"
    } else {
        "unsigned"
    };
    match kind {
        "serial" => format!("MAVLink on serial {rest} ({signed})"),
        "udpin" | "tcpin" if loopback => {
            format!("MAVLink listening on {rest} (loopback, {signed})")
        }
        "udpin" | "tcpin" => format!(
            "MAVLink listening on {rest} beyond loopback ({signed}{})",
            if l.signing_key.is_some() {
                ""
            } else {
                ": whoever reaches it can talk to the link; set link.signing_key"
            }
        ),
        _ => format!("MAVLink to {rest} ({signed})"),
    }
}

/// One vehicle's line of `describe`.
fn describe_vehicle(e: &super::VehicleEntry) -> String {
    let v = &e.vehicle;
    let name = if e.vehicle_field.starts_with("vehicles[") {
        format!("vehicle {}", v.name())
    } else {
        "vehicle".into()
    };
    let pad = match e.start {
        Some((p, sigma)) => format!(
            ", take-off pad ({:.3}, {:.3}, {:.3}) m +- {:.3} m",
            p[0], p[1], p[2], sigma
        ),
        None => String::new(),
    };
    let what = match &v.lights_frd_m {
        Some(lights) => format!(
            "{} LEDs tracked as a rigid body (position of the centre of gravity and attitude)",
            lights.len()
        ),
        None => {
            let o = v.lever_offset_frd_m();
            format!(
                "light at ({:.3}, {:.3}, {:.3}) m FRD from the centre of gravity, lever arm removed by the {}",
                o[0],
                o[1],
                o[2],
                match v.lever_arm {
                    LeverArm::Daemon => "daemon",
                    LeverArm::Autopilot => "autopilot",
                }
            )
        }
    };
    format!("{name}: {what}{pad}\n")
}

/// Horizontal x vertical (diagonal) field of view seen by the sensor, from the rays through the
/// middles of its edges and its corners.
pub fn field_of_view(lens: &crate::camera::Lens, width: u32, height: u32) -> String {
    use crate::geometry::Pixel;
    let (w, h) = (f64::from(width) - 1.0, f64::from(height) - 1.0);
    let axis = crate::geometry::CamDir::new_normalize(Vector3::z());
    let ang = |u: f64, v: f64| -> Option<f64> {
        let d = lens.unproject(&Pixel::new(u, v))?;
        axis.map(|a| a.angle_to(&d).to_degrees())
    };
    let (cx, cy) = (w / 2.0, h / 2.0);
    let pair = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => format!("{:.1}", a + b),
        _ => "beyond the lens model".into(),
    };
    format!(
        "{} x {} deg (diagonal {})",
        pair(ang(0.0, cy), ang(w, cy)),
        pair(ang(cx, 0.0), ang(cx, h)),
        pair(ang(0.0, 0.0), ang(w, h))
    )
}
