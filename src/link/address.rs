//! MAVLink connection strings, in the forms MAVProxy and rust-mavlink use.

use std::net::ToSocketAddrs;

/// Checks a connection string; the message says what was expected.
pub fn validate(addr: &str) -> Result<(), String> {
    let (kind, rest) = addr
        .split_once(':')
        .ok_or_else(|| format!("`{addr}`: expected KIND:..., e.g. udpout:127.0.0.1:14550"))?;
    match kind {
        "udpin" | "udpout" | "udpbcast" | "tcpin" | "tcpout" => {
            let (host, port) = rest
                .rsplit_once(':')
                .ok_or_else(|| format!("`{addr}`: expected {kind}:HOST:PORT"))?;
            let port: u16 = port
                .parse()
                .map_err(|_| format!("`{addr}`: port `{port}` is not a number in 0..65535"))?;
            if host.is_empty() {
                return Err(format!("`{addr}`: host is empty"));
            }
            // Resolve only literal addresses and localhost here (no network lookups at load).
            if host.parse::<std::net::IpAddr>().is_err() && host != "localhost" {
                return Err(format!(
                    "`{addr}`: host `{host}` must be an IP address or localhost"
                ));
            }
            (host, port)
                .to_socket_addrs()
                .map_err(|e| format!("`{addr}`: {e}"))?;
            Ok(())
        }
        "serial" => {
            let (dev, baud) = rest.rsplit_once(':').ok_or_else(|| {
                format!("`{addr}`: expected serial:DEVICE:BAUD, e.g. serial:/dev/ttyACM0:921600")
            })?;
            let baud: u32 = baud
                .parse()
                .map_err(|_| format!("`{addr}`: baud rate `{baud}` is not a number"))?;
            if dev.is_empty() || baud == 0 {
                return Err(format!(
                    "`{addr}`: device and a positive baud rate are needed"
                ));
            }
            Ok(())
        }
        other => Err(format!(
            "`{addr}`: unknown kind `{other}` (udpin, udpout, tcpin, tcpout, serial)"
        )),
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
        assert!(validate("udp:1.2.3.4:5")
            .unwrap_err()
            .contains("unknown kind"));
        assert!(validate("udpout:127.0.0.1:99999")
            .unwrap_err()
            .contains("port"));
        assert!(validate("serial:/dev/ttyS0:fast")
            .unwrap_err()
            .contains("baud"));
        assert!(validate("tcpout:127.0.0.1")
            .unwrap_err()
            .contains("HOST:PORT"));
        assert!(validate("nothing").is_err());
    }
}
