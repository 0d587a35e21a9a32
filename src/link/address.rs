//! MAVLink connection strings, in the forms MAVProxy and rust-mavlink use.

use std::net::ToSocketAddrs;

/// Why a connection string was refused; each message quotes it and says what was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AddressError {
    #[error("`{addr}`: expected KIND:..., e.g. udpout:127.0.0.1:14550")]
    NoKind { addr: String },
    #[error("`{addr}`: expected {kind}:HOST:PORT")]
    NoPort { addr: String, kind: String },
    #[error("`{addr}`: port `{port}` is not a number in 0..65535")]
    BadPort { addr: String, port: String },
    #[error("`{addr}`: host is empty")]
    EmptyHost { addr: String },
    #[error("`{addr}`: host `{host}` must be an IP address or localhost")]
    NotLiteral { addr: String, host: String },
    #[error("`{addr}`: {message}")]
    Unresolved { addr: String, message: String },
    #[error("`{addr}`: expected serial:DEVICE:BAUD, e.g. serial:/dev/ttyACM0:921600")]
    NoBaud { addr: String },
    #[error("`{addr}`: baud rate `{baud}` is not a number")]
    BadBaud { addr: String, baud: String },
    #[error("`{addr}`: device and a positive baud rate are needed")]
    NoDevice { addr: String },
    #[error("`{addr}`: unknown kind `{kind}` (udpin, udpout, tcpin, tcpout, serial)")]
    UnknownKind { addr: String, kind: String },
}

/// Checks a connection string.
pub fn validate(addr: &str) -> Result<(), AddressError> {
    let a = || addr.to_owned();
    let (kind, rest) = addr
        .split_once(':')
        .ok_or_else(|| AddressError::NoKind { addr: a() })?;
    match kind {
        "udpin" | "udpout" | "udpbcast" | "tcpin" | "tcpout" => {
            let (host, port) = rest.rsplit_once(':').ok_or_else(|| AddressError::NoPort {
                addr: a(),
                kind: kind.to_owned(),
            })?;
            let port: u16 = port.parse().map_err(|_| AddressError::BadPort {
                addr: a(),
                port: port.to_owned(),
            })?;
            if host.is_empty() {
                return Err(AddressError::EmptyHost { addr: a() });
            }
            // Resolve only literal addresses and localhost here (no network lookups at load).
            if host.parse::<std::net::IpAddr>().is_err() && host != "localhost" {
                return Err(AddressError::NotLiteral {
                    addr: a(),
                    host: host.to_owned(),
                });
            }
            (host, port)
                .to_socket_addrs()
                .map_err(|e| AddressError::Unresolved {
                    addr: a(),
                    message: e.to_string(),
                })?;
            Ok(())
        }
        "serial" => {
            let (dev, baud) = rest
                .rsplit_once(':')
                .ok_or_else(|| AddressError::NoBaud { addr: a() })?;
            let baud: u32 = baud.parse().map_err(|_| AddressError::BadBaud {
                addr: a(),
                baud: baud.to_owned(),
            })?;
            if dev.is_empty() || baud == 0 {
                return Err(AddressError::NoDevice { addr: a() });
            }
            Ok(())
        }
        other => Err(AddressError::UnknownKind {
            addr: a(),
            kind: other.to_owned(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_the_usual_forms_and_names_what_is_wrong() {
        for ok in [
            "udpout:127.0.0.1:14550",
            "udpin:0.0.0.0:14540",
            "tcpout:127.0.0.1:5760",
            "serial:/dev/ttyACM0:921600",
            "udpout:localhost:14550",
        ] {
            assert_eq!(validate(ok), Ok(()), "{ok}");
        }
        assert!(matches!(
            validate("udp:1.2.3.4:5"),
            Err(AddressError::UnknownKind { kind, .. }) if kind == "udp"
        ));
        assert!(matches!(
            validate("udpout:127.0.0.1:99999"),
            Err(AddressError::BadPort { port, .. }) if port == "99999"
        ));
        assert!(matches!(
            validate("serial:/dev/ttyS0:fast"),
            Err(AddressError::BadBaud { .. })
        ));
        let e = validate("tcpout:127.0.0.1").unwrap_err();
        assert!(e.to_string().contains("HOST:PORT"), "{e}");
        assert_eq!(
            validate("nothing"),
            Err(AddressError::NoKind {
                addr: "nothing".into()
            })
        );
    }
}
