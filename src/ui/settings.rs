//! The live view's settings (`[ui]`): where it listens, and the token it asks for when it
//! listens beyond loopback.

use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

/// `[ui]`: off unless the section is there.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UiSettings {
    /// Address and port to serve the page on, e.g. "127.0.0.1:8080".
    pub listen: String,
    /// Asked of every request (`?token=...`) when `listen` is not a loopback address; optional
    /// on loopback.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub token: Option<String>,
}

/// Shortest token accepted, characters.
pub const MIN_TOKEN_LEN: usize = 16;

/// Why the `[ui]` settings were refused; `field` is the config field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UiSettingsError {
    #[error("{listen:?} is not an address and port such as 127.0.0.1:8080")]
    BadListen { listen: String },
    #[error("{listen} is not a loopback address: set ui.token (at least {MIN_TOKEN_LEN} characters), which the page then asks for")]
    TokenNeeded { listen: String },
    #[error("the token must be at least {MIN_TOKEN_LEN} printable characters without spaces")]
    WeakToken,
}

impl UiSettingsError {
    /// The config field the error is about.
    pub fn field(&self) -> &'static str {
        match self {
            Self::BadListen { .. } | Self::TokenNeeded { .. } => "ui.listen",
            Self::WeakToken => "ui.token",
        }
    }
}

impl UiSettings {
    /// On loopback, with no token.
    pub fn loopback(listen: &str) -> Self {
        Self {
            listen: listen.to_string(),
            token: None,
        }
    }

    /// The address to bind, checked: beyond loopback a token is required.
    pub fn address(&self) -> Result<SocketAddr, UiSettingsError> {
        let addr: SocketAddr = self
            .listen
            .parse()
            .map_err(|_| UiSettingsError::BadListen {
                listen: self.listen.clone(),
            })?;
        if let Some(t) = &self.token {
            if t.chars().count() < MIN_TOKEN_LEN
                || t.chars().any(|c| c.is_whitespace() || c.is_control())
            {
                return Err(UiSettingsError::WeakToken);
            }
        }
        if !addr.ip().is_loopback() && self.token.is_none() {
            return Err(UiSettingsError::TokenNeeded {
                listen: self.listen.clone(),
            });
        }
        Ok(addr)
    }

    /// Whether a request that gave `given` may see the page.
    pub fn admits(&self, given: Option<&str>) -> bool {
        match &self.token {
            None => true,
            Some(want) => given.is_some_and(|g| constant_time_eq(want.as_bytes(), g.as_bytes())),
        }
    }
}

/// Why a request's origin is refused ([`UiSettings::check_origin`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OriginRefused {
    /// `Origin` names another site than the one the page was loaded from (`Host`).
    CrossOrigin,
    /// Without a token, `Host` must be an address or `localhost`: any other name may be a
    /// rebinding DNS name pointing at this address from another site's page.
    HostNotAnAddress,
}

impl OriginRefused {
    pub fn why(self) -> &'static str {
        match self {
            Self::CrossOrigin => {
                "cross-origin request refused: the page must come from this server"
            }
            Self::HostNotAnAddress => {
                "without ui.token the view answers only to an address or localhost in Host"
            }
        }
    }
}

impl UiSettings {
    /// Where a request comes from. A browser sends `Origin` with every WebSocket upgrade (and
    /// cross-site request): it must be this server's own `http://` or `https://` + `Host`, so
    /// that a page of another site open in the same browser cannot read the feed. Without a
    /// token (loopback) `Host` must also be an IP address or `localhost`: otherwise a DNS
    /// name rebound to 127.0.0.1 would make that other site same-origin with the view. A
    /// client that sends no `Origin` is not a browser page, and no `Host` is HTTP/1.0: both
    /// are left to the token.
    pub fn check_origin(
        &self,
        host: Option<&str>,
        origin: Option<&str>,
    ) -> Result<(), OriginRefused> {
        if let Some(o) = origin {
            let authority = o
                .strip_prefix("http://")
                .or_else(|| o.strip_prefix("https://"));
            let same = match (authority, host) {
                (Some(a), Some(h)) => a.eq_ignore_ascii_case(h),
                _ => false,
            };
            if !same {
                return Err(OriginRefused::CrossOrigin);
            }
        }
        if self.token.is_none() {
            if let Some(h) = host {
                if !host_is_address(h) {
                    return Err(OriginRefused::HostNotAnAddress);
                }
            }
        }
        Ok(())
    }
}

/// Whether a `Host` header (`name[:port]`, `[v6][:port]`) names an IP address or localhost.
fn host_is_address(host: &str) -> bool {
    let name = if let Some(rest) = host.strip_prefix('[') {
        match rest.split_once(']') {
            Some((v6, tail)) if tail.is_empty() || tail.starts_with(':') => v6,
            _ => return false,
        }
    } else {
        match host.rsplit_once(':') {
            Some((n, port)) if port.chars().all(|c| c.is_ascii_digit()) => n,
            _ => host,
        }
    };
    name.eq_ignore_ascii_case("localhost") || name.parse::<std::net::IpAddr>().is_ok()
}

/// Compares without an early exit on the first differing byte.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let mut diff = a.len() ^ b.len();
    for (i, x) in a.iter().enumerate() {
        diff |= usize::from(x ^ b.get(i).copied().unwrap_or(!x));
    }
    diff == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_page_of_another_site_or_a_rebound_name_is_refused() {
        let open = UiSettings::loopback("127.0.0.1:8080");
        let ok = |h, o| open.check_origin(h, o);
        assert_eq!(
            ok(Some("127.0.0.1:8080"), Some("http://127.0.0.1:8080")),
            Ok(())
        );
        assert_eq!(
            ok(Some("localhost:8080"), Some("http://localhost:8080")),
            Ok(())
        );
        assert_eq!(ok(Some("[::1]:8080"), Some("http://[::1]:8080")), Ok(()));
        assert_eq!(ok(Some("127.0.0.1:8080"), None), Ok(()));
        assert_eq!(
            ok(Some("127.0.0.1:8080"), Some("http://evil.example")),
            Err(OriginRefused::CrossOrigin)
        );
        assert_eq!(
            ok(Some("127.0.0.1:8080"), Some("null")),
            Err(OriginRefused::CrossOrigin)
        );
        assert_eq!(
            ok(Some("127.0.0.1:8080"), Some("http://127.0.0.1:9999")),
            Err(OriginRefused::CrossOrigin)
        );
        // DNS rebinding: same-origin, but a name, and no token.
        assert_eq!(
            ok(
                Some("rebind.evil.example:8080"),
                Some("http://rebind.evil.example:8080")
            ),
            Err(OriginRefused::HostNotAnAddress)
        );
        assert_eq!(ok(Some("[::1"), None), Err(OriginRefused::HostNotAnAddress));
        // With a token a name is fine (the token is the protection), a foreign origin is not.
        let tok = UiSettings {
            listen: "0.0.0.0:8080".into(),
            token: Some("0123456789abcdef".into()),
        };
        assert_eq!(
            tok.check_origin(Some("mocap.lab:8080"), Some("http://mocap.lab:8080")),
            Ok(())
        );
        assert_eq!(
            tok.check_origin(Some("mocap.lab:8080"), Some("http://evil.example")),
            Err(OriginRefused::CrossOrigin)
        );
    }

    #[test]
    fn loopback_needs_no_token_and_anything_else_does() {
        assert!(UiSettings::loopback("127.0.0.1:8080").address().is_ok());
        assert!(UiSettings::loopback("[::1]:8080").address().is_ok());
        let open = UiSettings::loopback("0.0.0.0:8080");
        assert_eq!(
            open.address().unwrap_err().field(),
            "ui.listen",
            "beyond loopback without a token"
        );
        let with = UiSettings {
            listen: "0.0.0.0:8080".into(),
            token: Some("correct horse battery staple".replace(' ', "-")),
        };
        assert!(with.address().is_ok());
        let weak = UiSettings {
            token: Some("short".into()),
            ..with.clone()
        };
        assert_eq!(weak.address().unwrap_err(), UiSettingsError::WeakToken);
        assert!(matches!(
            UiSettings::loopback("localhost").address(),
            Err(UiSettingsError::BadListen { .. })
        ));
    }

    #[test]
    fn only_the_exact_token_is_admitted() {
        let s = UiSettings {
            listen: "0.0.0.0:1".into(),
            token: Some("0123456789abcdef".into()),
        };
        assert!(s.admits(Some("0123456789abcdef")));
        assert!(!s.admits(Some("0123456789abcdeF")));
        assert!(!s.admits(Some("0123456789abcde")));
        assert!(!s.admits(Some("0123456789abcdef0")));
        assert!(!s.admits(None));
        assert!(UiSettings::loopback("127.0.0.1:1").admits(None));
    }
}
