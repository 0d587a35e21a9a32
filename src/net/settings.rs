//! `[zenoh]` of the config: the session that camera nodes and the fusion node share
//! (issue 16), checked so that nothing beyond loopback goes without TLS and client
//! certificates.

use std::collections::BTreeMap;
use std::net::IpAddr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// `[zenoh]`: needed by `camera-node` and by a daemon with `source = "zenoh"` cameras.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSettings {
    /// The rig's name: keys are `fisheye-mocap/<rig>/<camera>/...`, so two rigs can share a
    /// network.
    #[serde(default = "default_rig")]
    pub rig: String,
    /// Endpoints the fusion node (`run`) listens on, e.g. `"tcp/127.0.0.1:7447"` or
    /// `"tls/0.0.0.0:7447"`.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `"tls/fusion.lab:7447"`: camera nodes connect to these
    /// (and do not listen), the fusion node to those it does not listen on.
    #[serde(default)]
    pub connect: Vec<String>,
    /// A camera node's capture times differ from the fusion node's clock by at most this much
    /// (measured over Zenoh every 2 s), milliseconds; a node beyond it is out of sync and its
    /// detections are refused until it is back within. Only for the shared time base.
    #[serde(default = "default_max_clock_offset_ms")]
    pub max_clock_offset_ms: f64,
    /// What a camera node stamps its detections with: `"shared"` (its capture times,
    /// CLOCK_MONOTONIC, mapped to CLOCK_REALTIME, which chrony or PTP keeps in step across the
    /// hosts) or `"source"` (the frames' own stamps as they come: a simulator's stream).
    #[serde(default)]
    pub time_base: TimeBaseSetting,
    /// TLS with client certificates: required for any endpoint beyond loopback.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tls: Option<TlsSettings>,
}

/// The largest message the session reassembles from fragments, bytes: the blobs message at
/// its longest ([`super::wire::MAX_MESSAGE_LEN`], 616 bytes) and Zenoh's framing fit many
/// times over; nothing of ours is ever fragmented.
pub const MAX_ZENOH_MESSAGE: usize = 4096;
const _: () = assert!(super::wire::MAX_MESSAGE_LEN * 4 <= MAX_ZENOH_MESSAGE);

/// `zenoh.time_base`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimeBaseSetting {
    #[default]
    Shared,
    Source,
}

/// `[zenoh.tls]`: every node has a certificate signed by the rig's CA and checks the other
/// side's against it (mutual TLS); a node without one is refused at the handshake.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsSettings {
    /// The rig's certificate authority (PEM).
    pub ca: PathBuf,
    /// This host's certificate (PEM), signed by `ca`.
    pub certificate: PathBuf,
    /// Its private key (PEM).
    pub private_key: PathBuf,
    /// Check that the certificate of the host connected to names it (its DNS name or IP in
    /// the subject alternative names); default true.
    #[serde(default = "default_true")]
    pub verify_name: bool,
    /// Which host may publish which cameras: the common name (CN) of a host's certificate ->
    /// the cameras it runs. When given, the fusion node enforces it with Zenoh's access
    /// control: a host's detections, liveliness and clock answers are taken on its own cameras'
    /// keys only, and nothing else comes in, so a host holding a rig certificate cannot speak
    /// for another's camera. Without it, any host with a certificate of the rig's CA may.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub hosts: BTreeMap<String, Vec<String>>,
}

/// Whether `name` can be one chunk of a Zenoh key (a rig's or a camera's name): letters,
/// digits, '-' and '_'.
pub fn is_key_chunk(name: &str) -> bool {
    !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

fn default_rig() -> String {
    "default".into()
}

fn default_max_clock_offset_ms() -> f64 {
    2.0
}

fn default_true() -> bool {
    true
}

/// Why `[zenoh]` was refused; [`ZenohSettingsError::field`] names the config field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ZenohSettingsError {
    #[error("{rig:?}: a rig name is letters, digits, '-' and '_' (it is part of every key)")]
    Rig { rig: String },
    #[error("{endpoint:?}: an endpoint is tcp/HOST:PORT or tls/HOST:PORT")]
    Endpoint {
        field: &'static str,
        endpoint: String,
    },
    #[error("{endpoint} is beyond loopback: use tls/ with [zenoh.tls] (client certificates), positions that fly a vehicle must not be injectable")]
    Plaintext {
        field: &'static str,
        endpoint: String,
    },
    #[error("{endpoint}: tls/ needs [zenoh.tls] (ca, certificate, private_key)")]
    TlsMissing {
        field: &'static str,
        endpoint: String,
    },
    #[error("{path}: cannot read: {why}")]
    TlsFile {
        field: &'static str,
        path: String,
        why: String,
    },
    #[error("{host:?}: {why}")]
    Hosts { host: String, why: String },
    #[error("{0} must be a positive number of milliseconds")]
    Offset(f64),
    #[error("neither listen nor connect has an endpoint: the session would find no one")]
    NoEndpoint,
}

impl ZenohSettingsError {
    pub fn field(&self) -> &'static str {
        match self {
            Self::Rig { .. } => "zenoh.rig",
            Self::Endpoint { field, .. }
            | Self::Plaintext { field, .. }
            | Self::TlsMissing { field, .. }
            | Self::TlsFile { field, .. } => field,
            Self::Hosts { .. } => "zenoh.tls.hosts",
            Self::Offset(_) => "zenoh.max_clock_offset_ms",
            Self::NoEndpoint => "zenoh.listen",
        }
    }
}

/// An endpoint split: protocol (`tcp`, `tls`), host, port.
fn split(endpoint: &str) -> Option<(&str, &str, u16)> {
    let (proto, rest) = endpoint.split_once('/')?;
    let (host, port) = rest.rsplit_once(':')?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let port: u16 = port.parse().ok()?;
    if host.is_empty() || !matches!(proto, "tcp" | "tls") {
        return None;
    }
    Some((proto, host, port))
}

/// Whether `host` is a loopback address (or `localhost`).
fn loopback(host: &str) -> bool {
    host == "localhost" || host.parse::<IpAddr>().is_ok_and(|a| a.is_loopback())
}

impl ZenohSettings {
    /// On loopback: the fusion node listening on `listen`, or a node connecting to it.
    pub fn loopback(rig: &str, listen: Option<&str>, connect: Option<&str>) -> Self {
        Self {
            rig: rig.into(),
            listen: listen.map(|l| vec![l.to_string()]).unwrap_or_default(),
            connect: connect.map(|c| vec![c.to_string()]).unwrap_or_default(),
            max_clock_offset_ms: default_max_clock_offset_ms(),
            time_base: TimeBaseSetting::Shared,
            tls: None,
        }
    }

    /// Checks every field (the TLS files are read, not just named).
    pub fn validate(&self) -> Result<(), ZenohSettingsError> {
        if !is_key_chunk(&self.rig) {
            return Err(ZenohSettingsError::Rig {
                rig: self.rig.clone(),
            });
        }
        if !(self.max_clock_offset_ms.is_finite() && self.max_clock_offset_ms > 0.0) {
            return Err(ZenohSettingsError::Offset(self.max_clock_offset_ms));
        }
        if self.listen.is_empty() && self.connect.is_empty() {
            return Err(ZenohSettingsError::NoEndpoint);
        }
        let all = self
            .listen
            .iter()
            .map(|e| ("zenoh.listen", e))
            .chain(self.connect.iter().map(|e| ("zenoh.connect", e)));
        for (field, e) in all {
            let Some((proto, host, _)) = split(e) else {
                return Err(ZenohSettingsError::Endpoint {
                    field,
                    endpoint: e.clone(),
                });
            };
            if proto == "tcp" && !loopback(host) {
                return Err(ZenohSettingsError::Plaintext {
                    field,
                    endpoint: e.clone(),
                });
            }
            if proto == "tls" && self.tls.is_none() {
                return Err(ZenohSettingsError::TlsMissing {
                    field,
                    endpoint: e.clone(),
                });
            }
        }
        if let Some(t) = &self.tls {
            for (field, path) in [
                ("zenoh.tls.ca", &t.ca),
                ("zenoh.tls.certificate", &t.certificate),
                ("zenoh.tls.private_key", &t.private_key),
            ] {
                if let Err(e) = std::fs::metadata(path).and_then(|m| {
                    if m.is_file() {
                        Ok(())
                    } else {
                        Err(std::io::Error::other("not a file"))
                    }
                }) {
                    return Err(ZenohSettingsError::TlsFile {
                        field,
                        path: path.display().to_string(),
                        why: e.to_string(),
                    });
                }
            }
            for (host, cameras) in &t.hosts {
                let why = if host.trim().is_empty() || host.chars().any(char::is_control) {
                    Some("a certificate's common name, not empty".to_string())
                } else if cameras.is_empty() {
                    Some("names no camera".into())
                } else {
                    cameras
                        .iter()
                        .find(|c| !is_key_chunk(c))
                        .map(|c| format!("{c:?} is not a camera name (letters, digits, '-', '_')"))
                };
                if let Some(why) = why {
                    return Err(ZenohSettingsError::Hosts {
                        host: host.clone(),
                        why,
                    });
                }
            }
        }
        Ok(())
    }

    /// Zenoh's access control for the fusion node from `[zenoh.tls.hosts]` (`None` without
    /// it): nothing comes in but what each host is allowed (by its certificate's common name):
    /// the detections (`put`) and liveliness token of its own cameras, and its clock queryable
    /// and answers; the fusion node's own declarations and queries go out to every host.
    fn access_control(&self) -> Option<serde_json::Value> {
        let hosts = &self.tls.as_ref()?.hosts;
        if hosts.is_empty() {
            return None;
        }
        let mut rules = vec![serde_json::json!({
            "id": "fusion-out",
            "permission": "allow",
            "flows": ["egress"],
            "messages": [
                "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
            ],
            "key_exprs": ["**"],
        })];
        let mut subjects = vec![serde_json::json!({ "id": "anyone" })];
        let mut policies = vec![serde_json::json!({
            "rules": ["fusion-out"], "subjects": ["anyone"],
        })];
        for (i, (host, cameras)) in hosts.iter().enumerate() {
            let keys = |f: fn(&str, &str) -> String| -> Vec<String> {
                cameras.iter().map(|c| f(&self.rig, c)).collect()
            };
            let rule = |what: &str, messages: &[&str], key_exprs: Vec<String>| {
                serde_json::json!({
                    "id": format!("host{i}-{what}"),
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": messages,
                    "key_exprs": key_exprs,
                })
            };
            let mine = [
                rule("blobs", &["put"], keys(super::blobs_key)),
                rule("alive", &["liveliness_token"], keys(super::alive_key)),
                rule(
                    "clock",
                    &["declare_queryable", "reply"],
                    keys(super::clock_key),
                ),
            ];
            let ids: Vec<serde_json::Value> = mine.iter().map(|r| r["id"].clone()).collect();
            rules.extend(mine);
            subjects.push(serde_json::json!({
                "id": format!("host{i}"),
                "cert_common_names": [host],
            }));
            policies.push(serde_json::json!({
                "rules": ids, "subjects": [format!("host{i}")],
            }));
        }
        Some(serde_json::json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        }))
    }

    /// The Zenoh session's configuration: peer mode, these endpoints, TLS with mutual
    /// authentication when set, and nothing that Zenoh would do beyond that by default:
    /// - no multicast scouting (nothing is sent beyond the endpoints named);
    /// - no gossip scouting: with it a peer learns other peers' locators from the peers it is
    ///   connected to and connects to them itself, so one peer with a rig certificate could hand
    ///   out a plain `tcp/` locator of its own and have the others connect to it there, around
    ///   the check that allows only `tls/` beyond loopback (and, without `[zenoh.tls.hosts]`,
    ///   its messages on that link would be taken);
    /// - a message reassembled from fragments is at most [`MAX_ZENOH_MESSAGE`] bytes (Zenoh's
    ///   default is 1 GiB, which any peer could make the fusion node buffer).
    ///
    /// The fusion node (`listen` true) listens on `listen` and connects to the `connect`
    /// endpoints it does not listen on itself; a camera node only connects, so that one config
    /// serves every host (and several nodes on one host do not fight over a port).
    pub fn zenoh_config(&self, listen: bool) -> Result<zenoh::Config, zenoh::Error> {
        let fusion = listen;
        let (listen, connect): (Vec<&String>, Vec<&String>) = if fusion {
            (
                self.listen.iter().collect(),
                self.connect
                    .iter()
                    .filter(|c| !self.listen.contains(c))
                    .collect(),
            )
        } else {
            (Vec::new(), self.connect.iter().collect())
        };
        let mut c = serde_json::json!({
            "mode": "peer",
            "scouting": {
                "multicast": { "enabled": false },
                "gossip": { "enabled": false },
            },
            "listen": { "endpoints": listen },
            // Keep trying a fusion node that is not up yet, or restarts.
            "connect": {
                "endpoints": connect,
                "timeout_ms": 0,
                "exit_on_failure": false,
                "retry": { "period_init_ms": 200, "period_max_ms": 1000 },
            },
        });
        c["transport"] = serde_json::json!({ "link": { "rx": {
            "max_message_size": MAX_ZENOH_MESSAGE,
        } } });
        if let Some(t) = &self.tls {
            let path = |p: &PathBuf| p.display().to_string();
            c["transport"]["link"]["tls"] = serde_json::json!({
                "root_ca_certificate": path(&t.ca),
                "listen_certificate": path(&t.certificate),
                "listen_private_key": path(&t.private_key),
                "connect_certificate": path(&t.certificate),
                "connect_private_key": path(&t.private_key),
                "enable_mtls": true,
                "verify_name_on_connect": t.verify_name,
            });
        }
        if fusion {
            if let Some(acl) = self.access_control() {
                c["access_control"] = acl;
            }
        }
        zenoh::Config::from_json5(&c.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beyond_loopback_only_tls_with_certificates() {
        let mut s = ZenohSettings::loopback("lab", Some("tcp/127.0.0.1:7447"), None);
        assert_eq!(s.validate(), Ok(()));
        s.connect = vec!["tcp/[::1]:7447".into(), "tcp/localhost:7000".into()];
        assert_eq!(s.validate(), Ok(()));
        s.connect = vec!["tcp/192.168.1.20:7447".into()];
        let e = s.validate().unwrap_err();
        assert_eq!(e.field(), "zenoh.connect");
        assert!(e.to_string().contains("use tls/"), "{e}");
        s.connect = vec!["tls/192.168.1.20:7447".into()];
        assert!(matches!(
            s.validate(),
            Err(ZenohSettingsError::TlsMissing { .. })
        ));
        s.tls = Some(TlsSettings {
            ca: "/nonexistent/ca.pem".into(),
            certificate: "/nonexistent/c.pem".into(),
            private_key: "/nonexistent/k.pem".into(),
            verify_name: true,
            hosts: BTreeMap::new(),
        });
        let e = s.validate().unwrap_err();
        assert_eq!(e.field(), "zenoh.tls.ca");
        s.connect = vec!["udp/1.2.3.4:5".into()];
        assert_eq!(s.validate().unwrap_err().field(), "zenoh.connect");
        let mut s = ZenohSettings::loopback("lab rig", Some("tcp/127.0.0.1:7447"), None);
        assert_eq!(s.validate().unwrap_err().field(), "zenoh.rig");
        s.rig = "lab".into();
        s.max_clock_offset_ms = f64::NAN;
        assert_eq!(
            s.validate().unwrap_err().field(),
            "zenoh.max_clock_offset_ms"
        );
        s.max_clock_offset_ms = 1.0;
        s.listen.clear();
        assert_eq!(s.validate(), Err(ZenohSettingsError::NoEndpoint));
    }

    #[test]
    fn the_session_config_has_what_was_asked() {
        let s = ZenohSettings::loopback("lab", Some("tcp/127.0.0.1:7447"), None);
        let c = s.zenoh_config(true).unwrap();
        let json = format!("{c}");
        assert!(json.contains("127.0.0.1:7447"), "{json}");
        // Zenoh's own defaults that undercut the endpoint rules are off, as Zenoh reads them.
        for (key, want) in [
            ("scouting/multicast/enabled", "false"),
            ("scouting/gossip/enabled", "false"),
            (
                "transport/link/rx/max_message_size",
                &MAX_ZENOH_MESSAGE.to_string(),
            ),
        ] {
            for listen in [true, false] {
                let c = s.zenoh_config(listen).unwrap();
                assert_eq!(c.get_json(key).unwrap(), want, "{key}");
            }
        }
    }

    fn with_hosts(hosts: &[(&str, &[&str])]) -> ZenohSettings {
        let dir = std::env::temp_dir().join(format!("fm-acl-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = |n: &str| {
            let p = dir.join(n);
            std::fs::write(&p, "").unwrap();
            p
        };
        let mut s = ZenohSettings::loopback("lab", Some("tls/127.0.0.1:7447"), None);
        s.tls = Some(TlsSettings {
            ca: f("ca.pem"),
            certificate: f("c.pem"),
            private_key: f("k.pem"),
            verify_name: true,
            hosts: hosts
                .iter()
                .map(|(h, c)| (h.to_string(), c.iter().map(|c| c.to_string()).collect()))
                .collect(),
        });
        s
    }

    #[test]
    fn hosts_become_access_control_on_the_fusion_node_only() {
        let s = with_hosts(&[("node-a", &["left", "right"]), ("node-b", &["front"])]);
        assert_eq!(s.validate(), Ok(()));
        let acl = s.access_control().unwrap();
        assert_eq!(acl["default_permission"], "deny");
        let rules = acl["rules"].as_array().unwrap();
        let keys_of = |id: &str| {
            rules.iter().find(|r| r["id"] == id).unwrap()["key_exprs"]
                .as_array()
                .unwrap()
                .clone()
        };
        assert_eq!(
            keys_of("host0-blobs"),
            vec![
                "fisheye-mocap/lab/left/blobs",
                "fisheye-mocap/lab/right/blobs"
            ]
        );
        assert_eq!(
            keys_of("host1-alive"),
            vec!["fisheye-mocap/lab/front/alive"]
        );
        let subjects = acl["subjects"].as_array().unwrap();
        assert!(subjects
            .iter()
            .any(|s| s["id"] == "host1" && s["cert_common_names"][0] == "node-b"));
        // Zenoh takes it; the camera nodes' sessions have none.
        assert!(format!("{}", s.zenoh_config(true).unwrap()).contains("node-b"));
        assert!(!format!("{}", s.zenoh_config(false).unwrap()).contains("node-b"));
        assert!(with_hosts(&[]).access_control().is_none());
        for bad in [
            with_hosts(&[("", &["left"])]),
            with_hosts(&[("node-a", &[])]),
            with_hosts(&[("node-a", &["left/*"])]),
        ] {
            assert_eq!(bad.validate().unwrap_err().field(), "zenoh.tls.hosts");
        }
    }
}
