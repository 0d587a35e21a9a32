//! Every field's range: the first field out of range is named, with the file.

use std::path::Path;

use super::{Config, ConfigError, PoseSource};

/// A field that is out of range, and why.
type Invalid = (String, String);

/// One section's check.
type Check = fn(&Config) -> Result<(), Invalid>;

fn bad(field: String, message: String) -> Invalid {
    (field, message)
}

/// A vehicle's name, `field`: VRPN names travel NUL-terminated and clients key on them, so 1
/// to 100 printable characters.
fn tracker_name(name: &str, field: &str) -> Result<(), Invalid> {
    if name.is_empty() || name.len() > 100 || name.chars().any(|c| c.is_control()) {
        return Err(bad(
            field.into(),
            format!("{name:?}: 1 to 100 printable characters"),
        ));
    }
    Ok(())
}

/// What two links collide on: a serial device, or the kind and port of a socket (two that
/// listen on one port, or two that send to one address and port; `localhost` and `127.0.0.1`
/// alike).
fn link_key(address: &str) -> String {
    let (kind, rest) = address.split_once(':').unwrap_or(("", address));
    match kind {
        "serial" => {
            let device = rest.rsplit_once(':').map_or(rest, |(d, _)| d);
            format!("serial:{device}")
        }
        "udpin" | "tcpin" => {
            let port = rest.rsplit_once(':').map_or(rest, |(_, p)| p);
            format!("{kind}:{port}")
        }
        _ => {
            let (host, port) = rest.rsplit_once(':').unwrap_or((rest, ""));
            let host = if host == "localhost" {
                "127.0.0.1"
            } else {
                host
            };
            format!("{kind}:{host}:{port}")
        }
    }
}

impl Config {
    pub(super) fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        // Section by section, in the order the file is read; the first bad field is named.
        let checks: [Check; 9] = [
            Config::validate_ui,
            Config::validate_vrpn,
            Config::validate_zenoh,
            Config::validate_room,
            Config::validate_cameras,
            Config::validate_vehicle,
            Config::validate_link,
            Config::validate_parameters,
            Config::validate_stream,
        ];
        for check in checks {
            check(self).map_err(|(field, message)| ConfigError::Invalid {
                path: path.to_owned(),
                field,
                message,
            })?;
        }
        Ok(())
    }

    /// Listen for frames at `listen` instead of the file's `[stream] listen` (a camera node's
    /// `--stream-listen`), checked as the file's would be: `path` names where the rest came from.
    pub fn set_stream_listen(&mut self, listen: String, path: &Path) -> Result<(), ConfigError> {
        self.stream.listen = listen;
        self.validate_stream()
            .map_err(|(field, message)| ConfigError::Invalid {
                path: path.to_owned(),
                field: format!("{field} (--stream-listen)"),
                message,
            })
    }

    /// `ui`: the live view.
    fn validate_ui(&self) -> Result<(), Invalid> {
        if let Some(ui) = &self.ui {
            if let Err(e) = ui.address() {
                return Err(bad(e.field().into(), e.to_string()));
            }
        }
        Ok(())
    }

    /// `vrpn`: the VRPN server (loopback unless `allow_remote`), and the tracker's name.
    fn validate_vrpn(&self) -> Result<(), Invalid> {
        if let Some(v) = &self.vrpn {
            if let Err(e) = v.address() {
                let msg = e.to_string();
                let msg = msg.strip_prefix("vrpn.listen: ").unwrap_or(&msg).to_owned();
                return Err(bad("vrpn.listen".into(), msg));
            }
        }
        match (&self.vehicle.name, self.is_fleet()) {
            (Some(n), false) => tracker_name(n, "vehicle.name"),
            _ => Ok(()),
        }
    }

    /// `zenoh`: camera nodes; needed when a camera's detections come from one, whose pose must
    /// then be in the file (a pose from the pattern is solved where the frames are).
    fn validate_zenoh(&self) -> Result<(), Invalid> {
        if let Some(z) = &self.zenoh {
            if let Err(e) = z.validate() {
                return Err(bad(e.field().into(), e.to_string()));
            }
        }
        for (i, c) in self.cameras.iter().enumerate() {
            if c.source != super::CameraSource::Zenoh {
                continue;
            }
            if self.zenoh.is_none() {
                return Err(bad(
                    format!("cameras[{i}].source"),
                    "\"zenoh\" needs a [zenoh] section (rig, listen or connect)".into(),
                ));
            }
            if c.pose == PoseSource::FromPattern {
                return Err(bad(
                    format!("cameras[{i}].pose"),
                    "a camera on a camera node needs its pose in the file (\"from pattern\" is solved where the frames are: run `calibrate` and write the pose)".into(),
                ));
            }
            if !crate::net::settings::is_key_chunk(&c.name) {
                return Err(bad(
                    format!("cameras[{i}].name"),
                    format!(
                        "{:?}: a camera on a camera node is named in Zenoh keys: letters, digits, '-' and '_'",
                        c.name
                    ),
                ));
            }
        }
        // Who may publish which camera: only cameras of camera nodes, and each of them by
        // some host (else its detections would never be let in).
        let hosts = self
            .zenoh
            .as_ref()
            .and_then(|z| z.tls.as_ref())
            .map(|t| &t.hosts)
            .filter(|h| !h.is_empty());
        if let Some(hosts) = hosts {
            let remote = |name: &str| {
                self.cameras
                    .iter()
                    .any(|c| c.name == name && c.source == super::CameraSource::Zenoh)
            };
            for (host, cameras) in hosts {
                if let Some(c) = cameras.iter().find(|c| !remote(c)) {
                    return Err(bad(
                        "zenoh.tls.hosts".into(),
                        format!("{host:?}: {c:?} is not a camera with source = \"zenoh\""),
                    ));
                }
            }
            for (i, c) in self.cameras.iter().enumerate() {
                if c.source == super::CameraSource::Zenoh
                    && !hosts.values().any(|cams| cams.contains(&c.name))
                {
                    return Err(bad(
                        format!("cameras[{i}].source"),
                        format!(
                            "no host in zenoh.tls.hosts may publish {:?}: its detections would be refused",
                            c.name
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// `room`: the room.
    fn validate_room(&self) -> Result<(), Invalid> {
        if !self.room.heading_deg.is_finite() {
            return Err(bad(
                "room.heading_deg".into(),
                "must be a finite number of degrees".into(),
            ));
        }
        if let Some(o) = &self.room.origin {
            for (field, ok, want) in [
                ("lat_deg", o.lat_deg.abs() <= 90.0, "in [-90, 90] degrees"),
                (
                    "lon_deg",
                    o.lon_deg.abs() <= 180.0,
                    "in [-180, 180] degrees",
                ),
                ("alt_m", o.alt_m.is_finite(), "finite metres"),
            ] {
                if !ok {
                    return Err(bad(
                        format!("room.origin.{field}"),
                        format!("must be {want}"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// `cameras`: every camera.
    fn validate_cameras(&self) -> Result<(), Invalid> {
        if self.cameras.len() < 2 {
            return Err(bad(
                "cameras".into(),
                format!(
                    "at least 2 cameras are needed to triangulate, found {}",
                    self.cameras.len()
                ),
            ));
        }
        for (i, c) in self.cameras.iter().enumerate() {
            let f = |name: &str| format!("cameras[{i}].{name}");
            if c.width == 0 || c.height == 0 || c.width > 16384 || c.height > 16384 {
                return Err(bad(
                    f("width"),
                    format!(
                        "image size {}x{} must be within 1..16384",
                        c.width, c.height
                    ),
                ));
            }
            if self.cameras[..i].iter().any(|o| o.id == c.id) {
                return Err(bad(
                    f("id"),
                    format!("id {} is used by another camera", c.id),
                ));
            }
            if let Some([w, h]) = c.lens_resolution {
                if w == 0 || h == 0 {
                    return Err(bad(f("lens_resolution"), "must be positive".into()));
                }
            }
            match &c.pose {
                PoseSource::Known(p) => {
                    if !p.centre_m.iter().all(|v| v.is_finite()) {
                        return Err(bad(f("pose.centre_m"), "must be finite".into()));
                    }
                    let q = p.rotation_wxyz;
                    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                    if !(n.is_finite() && (n - 1.0).abs() < 1e-3) {
                        return Err(bad(
                            f("pose.rotation_wxyz"),
                            format!("must be a unit quaternion [w, x, y, z], its norm is {n}"),
                        ));
                    }
                }
                PoseSource::FromPattern => match &self.pattern {
                    None => {
                        return Err(bad(
                            f("pose"),
                            "\"from pattern\" needs a [pattern] section with lights_m".into(),
                        ))
                    }
                    Some(p) => {
                        p.pattern().map_err(|e| {
                            bad(
                                "pattern.lights_m".into(),
                                crate::calib::LightPattern::lights_m_message(&e),
                            )
                        })?;
                        if p.frames == 0 {
                            return Err(bad("pattern.frames".into(), "must be at least 1".into()));
                        }
                    }
                },
            }
            if let Some(pf) = &c.pixel_format {
                if crate::source::v4l2::PixelFormat::parse(pf).is_none() {
                    return Err(bad(
                        f("pixel_format"),
                        format!("`{pf}`: expected GREY, YUYV or MJPG"),
                    ));
                }
                if c.device.is_none() {
                    return Err(bad(
                        f("pixel_format"),
                        "only applies to a camera with a `device`".into(),
                    ));
                }
            }
            if !(c.centroid_sigma_px.is_finite() && c.centroid_sigma_px > 0.0) {
                return Err(bad(f("centroid_sigma_px"), "must be positive".into()));
            }
            // A light whose numbers are not finite would never match a blob: the pattern's
            // light would then be taken for the drone.
            for (k, l) in c.static_lights.iter().enumerate() {
                for (name, v, lowest) in [
                    ("u", l.u, None),
                    ("v", l.v, None),
                    ("radius", l.radius, Some((0.0, false))),
                    ("flux", l.flux, Some((0.0, true))),
                    ("area", l.area, Some((0.0, true))),
                ] {
                    let ok = v.is_finite()
                        && lowest.is_none_or(|(lo, inclusive)| v > lo || (inclusive && v == lo));
                    if !ok {
                        return Err(bad(
                            f(&format!("static_lights[{k}].{name}")),
                            format!(
                                "{v} must be finite{}",
                                match lowest {
                                    None => "",
                                    Some((_, true)) => " and not negative",
                                    Some((_, false)) => " and positive",
                                }
                            ),
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// `vehicle`, or each of `vehicles`: its light(s); with `[[vehicles]]`, also names unique,
    /// take-off pads apart, and no `[vehicle]` or `[link]` beside them.
    fn validate_vehicle(&self) -> Result<(), Invalid> {
        if self.is_fleet() {
            if !self.vehicle.is_absent() {
                return Err(bad(
                    "vehicle".into(),
                    "with [[vehicles]] each vehicle is an entry of its own: leave [vehicle] out"
                        .into(),
                ));
            }
            if !self.link.is_absent() {
                return Err(bad(
                    "link".into(),
                    "with [[vehicles]] each vehicle has its own link ([vehicles.link]): leave [link] out".into(),
                ));
            }
        }
        for (i, v) in self.vehicles.iter().enumerate() {
            let f = format!("vehicles[{i}]");
            tracker_name(&v.name, &format!("{f}.name"))?;
            if let Some(j) = self.vehicles[..i].iter().position(|w| w.name == v.name) {
                return Err(bad(
                    format!("{f}.name"),
                    format!("{:?} is vehicles[{j}]'s name too: names must be unique (each is a VRPN tracker)", v.name),
                ));
            }
            let pad = match (v.start_position_m, &v.lights_frd_m) {
                (Some(p), _) => Some(p),
                (None, Some(_)) => None,
                (None, None) => {
                    return Err(bad(
                        format!("{f}.start_position_m"),
                        "missing: a single light's take-off pad (room frame, metres), where it is told from the other lights at take-off (a constellation needs none)".into(),
                    ))
                }
            };
            if let Some(p) = pad {
                if !p.iter().all(|x| x.is_finite() && x.abs() < 1000.0) {
                    return Err(bad(
                        format!("{f}.start_position_m"),
                        "must be finite metres (the take-off pad, room frame)".into(),
                    ));
                }
            }
            if !(v.start_sigma_m.is_finite() && v.start_sigma_m > 0.0 && v.start_sigma_m <= 10.0) {
                return Err(bad(
                    format!("{f}.start_sigma_m"),
                    "must be in (0, 10] metres".into(),
                ));
            }
            // Two single lights' pads within their doubt of each other: which light took off
            // from which pad could not be told (constellations tell themselves apart).
            let single_pad = |w: &super::FleetVehicleConfig| {
                w.start_position_m.filter(|_| w.lights_frd_m.is_none())
            };
            for (j, w) in self.vehicles[..i].iter().enumerate() {
                let (Some(a), Some(b)) = (single_pad(v), single_pad(w)) else {
                    continue;
                };
                let d = (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt();
                let need = 3.0 * v.start_sigma_m.max(w.start_sigma_m);
                if d < need {
                    return Err(bad(
                        format!("{f}.start_position_m"),
                        format!("{d:.3} m from vehicles[{j}] ({:?})'s pad: pads must be {need:.3} m apart (3 start_sigma_m) to tell the lights apart at take-off", w.name),
                    ));
                }
            }
        }
        for e in self.vehicle_entries() {
            Self::validate_one_vehicle(&e.vehicle, &e.vehicle_field)?;
        }
        self.validate_constellations_apart()
    }

    /// Two vehicles' constellations whose LEDs distances alone cannot tell apart (a triangle
    /// of one with the sides of a triangle of the other) are refused: a cold start could take
    /// one vehicle's LEDs for the other's.
    fn validate_constellations_apart(&self) -> Result<(), Invalid> {
        let constellations: Vec<Option<crate::fusion::Constellation>> = self
            .vehicles
            .iter()
            .map(|v| {
                v.lights_frd_m
                    .as_ref()
                    .and_then(|l| crate::fusion::Constellation::new(l).ok())
            })
            .collect();
        for (i, a) in constellations.iter().enumerate() {
            for (j, b) in constellations[..i].iter().enumerate() {
                if let (Some(a), Some(b)) = (a, b) {
                    if let Some((mine, theirs)) = a.confusable_with(b) {
                        return Err(bad(
                            format!("vehicles[{i}].lights_frd_m"),
                            format!(
                                "LEDs {mine:?} of {:?} are as far apart as LEDs {theirs:?} of vehicles[{j}] ({:?}) (each distance within {} m): distances alone cannot tell the two vehicles apart; move one of those LEDs",
                                self.vehicles[i].name,
                                self.vehicles[j].name,
                                crate::fusion::constellation::MIN_DISTANCE_GAP_M
                            ),
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// One vehicle's light(s), its fields under `field`.
    fn validate_one_vehicle(v: &super::VehicleConfig, field: &str) -> Result<(), Invalid> {
        match (&v.light_offset_frd_m, &v.lights_frd_m) {
            (Some(_), Some(_)) => Err(bad(
                format!("{field}.lights_frd_m"),
                "give either light_offset_frd_m (one light) or lights_frd_m (a constellation), not both".into(),
            )),
            (None, None) => Err(bad(
                format!("{field}.light_offset_frd_m"),
                "missing: the light's offset from the centre of gravity (or lights_frd_m for a constellation)".into(),
            )),
            (Some(o), None) => {
                if o.iter().all(|v| v.is_finite() && v.abs() < 10.0) {
                    Ok(())
                } else {
                    Err(bad(
                        format!("{field}.light_offset_frd_m"),
                        "must be finite metres".into(),
                    ))
                }
            }
            (None, Some(lights)) => crate::fusion::Constellation::new(lights)
                .map(|_| ())
                .map_err(|e| bad(format!("{field}.lights_frd_m"), e.to_string())),
        }
    }

    /// `link`, or each vehicle's: its fields; with several vehicles, no two links that would
    /// collide (the same address, or two listening on one port).
    fn validate_link(&self) -> Result<(), Invalid> {
        let entries = self.vehicle_entries();
        for (i, e) in entries.iter().enumerate() {
            Self::validate_one_link(&e.link, &e.link_field)?;
            let key = link_key(&e.link.address);
            for (j, other) in entries[..i].iter().enumerate() {
                if link_key(&other.link.address) == key {
                    return Err(bad(
                        format!("{}.address", e.link_field),
                        format!(
                            "`{}` collides with vehicles[{j}]'s `{}`: each autopilot needs a link of its own (VISION_POSITION_ESTIMATE names no target system)",
                            e.link.address, other.link.address
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// One link's fields, under `field`.
    fn validate_one_link(l: &super::LinkConfig, field: &str) -> Result<(), Invalid> {
        if !(l.rate_hz.is_finite() && l.rate_hz > 0.0 && l.rate_hz <= 1000.0) {
            return Err(bad(
                format!("{field}.rate_hz"),
                "must be in (0, 1000] Hz".into(),
            ));
        }
        if !(l.max_sigma_m.is_finite() && l.max_sigma_m > 0.0 && l.max_sigma_m <= 10.0) {
            return Err(bad(
                format!("{field}.max_sigma_m"),
                "must be in (0, 10] metres".into(),
            ));
        }
        if !(l.attitude_rate_hz.is_finite() && l.attitude_rate_hz > 0.0) {
            return Err(bad(
                format!("{field}.attitude_rate_hz"),
                "must be positive".into(),
            ));
        }
        if l.is_absent() {
            return Err(bad(
                format!("{field}.address"),
                "missing: where the autopilot is (e.g. \"udpout:127.0.0.1:14550\", \"serial:/dev/ttyACM0:921600\")".into(),
            ));
        }
        crate::link::address::validate(&l.address)
            .map_err(|e| bad(format!("{field}.address"), e.to_string()))?;
        if !(1..=60_000).contains(&l.lost_timeout_ms) {
            return Err(bad(
                format!("{field}.lost_timeout_ms"),
                format!("{} must be in 1..=60000 ms", l.lost_timeout_ms),
            ));
        }
        Ok(())
    }

    /// `stream`: the frame stream.
    fn validate_stream(&self) -> Result<(), Invalid> {
        let st = &self.stream;
        if !(1..=1024).contains(&st.max_connections) {
            return Err(bad(
                "stream.max_connections".into(),
                format!("{} must be in 1..=1024", st.max_connections),
            ));
        }
        if !(1..=60_000).contains(&st.frame_timeout_ms) {
            return Err(bad(
                "stream.frame_timeout_ms".into(),
                format!("{} must be in 1..=60000 ms", st.frame_timeout_ms),
            ));
        }
        if !(1..=86_400).contains(&st.idle_timeout_s) {
            return Err(bad(
                "stream.idle_timeout_s".into(),
                format!("{} must be in 1..=86400 s", st.idle_timeout_s),
            ));
        }
        match self.stream.listen.strip_prefix("unix:") {
            Some("") => {
                return Err(bad(
                    "stream.listen".into(),
                    "`unix:` needs a socket path, e.g. unix:/run/fisheye-mocap/frames.sock".into(),
                ))
            }
            Some(_) => {}
            None => match self.stream.listen.parse::<std::net::SocketAddr>() {
                Err(_) => {
                    return Err(bad(
                        "stream.listen".into(),
                        format!(
                            "`{}` is not an address:port or unix:PATH",
                            self.stream.listen
                        ),
                    ))
                }
                Ok(a) if !a.ip().is_loopback() && !st.allow_remote => {
                    return Err(bad(
                        "stream.listen".into(),
                        format!(
                            "{} is beyond loopback and the frame stream has no authentication: \
                             frames from the network would fly the vehicle; keep it on 127.0.0.1 \
                             (or unix:PATH), or set stream.allow_remote = true on a network only \
                             your cameras reach",
                            self.stream.listen
                        ),
                    ))
                }
                Ok(_) => {}
            },
        }
        Ok(())
    }

    /// The detector, tracker, triangulation and fusion parameters: `(field, reason)` for the
    /// first out of range.
    fn validate_parameters(&self) -> Result<(), Invalid> {
        fn range<T: PartialOrd + std::fmt::Display + Copy>(
            field: &str,
            v: T,
            lo: T,
            hi: T,
            unit: &str,
        ) -> Result<(), (String, String)> {
            // `!(lo <= v && v <= hi)` is also true for NaN.
            if !(lo <= v && v <= hi) {
                return Err((field.into(), format!("{v} must be in [{lo}, {hi}]{unit}")));
            }
            Ok(())
        }
        let d = &self.detector;
        if let crate::detect::Threshold::Auto { k, min_delta } = d.threshold {
            range("detector.threshold.auto.k", k, 0.5, 100.0, "")?;
            range("detector.threshold.auto.min_delta", min_delta, 1, 254, "")?;
        }
        range("detector.min_area", d.min_area, 1, 1 << 20, " pixels")?;
        range(
            "detector.max_area",
            d.max_area,
            d.min_area.max(1),
            1 << 24,
            " pixels (and >= min_area)",
        )?;
        range("detector.max_elongation", d.max_elongation, 1.0, 100.0, "")?;
        range(
            "detector.gain_e_per_dn",
            d.gain_e_per_dn,
            0.01,
            1e6,
            " electrons per DN",
        )?;
        for (i, c) in self.cameras.iter().enumerate() {
            if let Some(g) = c.gain_e_per_dn {
                range(
                    &format!("cameras[{i}].gain_e_per_dn"),
                    g,
                    0.01,
                    1e6,
                    " electrons per DN",
                )?;
            }
        }
        let t = &self.tracker;
        range("tracker.window_fraction", t.window_fraction, 0.01, 1.0, "")?;
        range("tracker.coast_frames", t.coast_frames, 0, 1000, " frames")?;
        let f = &self.fusion;
        range(
            "fusion.group_window_us",
            f.group_window_us,
            1,
            1_000_000,
            " us",
        )?;
        range(
            "fusion.group_timeout_us",
            f.group_timeout_us,
            f.group_window_us,
            10_000_000,
            " us (and >= group_window_us)",
        )?;
        range("fusion.accel_noise", f.accel_noise, 1e-3, 1e3, " m/s^2")?;
        range("fusion.gate_sigma", f.gate_sigma, 1.0, 1e3, " sigmas")?;
        let tr = &f.triangulation;
        range(
            "fusion.triangulation.min_parallax_deg",
            tr.min_parallax_deg,
            0.0,
            90.0,
            " degrees",
        )?;
        range(
            "fusion.triangulation.max_residual_deg",
            tr.max_residual_deg,
            1e-6,
            45.0,
            " degrees",
        )?;
        range(
            "fusion.triangulation.outlier_sigma",
            tr.outlier_sigma,
            1.0,
            1e3,
            " sigmas",
        )?;
        range(
            "fusion.angular_accel_noise",
            f.angular_accel_noise,
            1e-3,
            1e4,
            " rad/s^2",
        )?;
        let c = &f.constellation;
        range(
            "fusion.constellation.match_tolerance_m",
            c.match_tolerance_m,
            1e-4,
            0.1,
            " m",
        )?;
        range(
            "fusion.constellation.predicted_gate_deg",
            c.predicted_gate_deg,
            1e-3,
            30.0,
            " degrees",
        )?;
        range(
            "fusion.constellation.resolve_deg",
            c.resolve_deg,
            0.0,
            30.0,
            " degrees",
        )?;
        // The cold start's work per frame: 0 turns it off (no pose without three LEDs that
        // triangulate); 100 000 is some 0.5 s on one core.
        range(
            "fusion.constellation.max_minimal_solves",
            c.max_minimal_solves,
            0,
            100_000,
            "",
        )?;
        range(
            "fusion.constellation.min_range_m",
            c.min_range_m,
            0.01,
            100.0,
            " m",
        )?;
        range(
            "fusion.constellation.max_range_m",
            c.max_range_m,
            c.min_range_m.max(0.01),
            1000.0,
            " m (and beyond min_range_m)",
        )?;
        range(
            "fusion.constellation.autopilot_attitude_sigma_deg",
            c.autopilot_attitude_sigma_deg,
            1e-3,
            30.0,
            " degrees",
        )?;
        Ok(())
    }
}
