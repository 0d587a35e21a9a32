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
