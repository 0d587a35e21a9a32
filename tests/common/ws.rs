//! A minimal WebSocket client for the live view's tests and bench (RFC 6455): the upgrade
//! request, then the server's frames, which are never masked (section 5.1).
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::time::Duration;

/// The headers of an upgrade request (the key is the RFC's example; the server only echoes it).
pub const UPGRADE_HEADERS: &str = "Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n";

/// Asks `addr` to upgrade `path`; the response's status and, past its headers, the stream.
pub fn connect(
    addr: &str,
    path: &str,
    timeout: Duration,
) -> std::io::Result<(u16, BufReader<TcpStream>)> {
    connect_as(addr, path, addr, None, timeout)
}

/// [`connect`] with the `Host` a browser would send and, as a browser's page does, an `Origin`.
pub fn connect_as(
    addr: &str,
    path: &str,
    host: &str,
    origin: Option<&str>,
    timeout: Duration,
) -> std::io::Result<(u16, BufReader<TcpStream>)> {
    let mut s = TcpStream::connect(addr)?;
    s.set_read_timeout(Some(timeout))?;
    let origin = origin
        .map(|o| format!("Origin: {o}\r\n"))
        .unwrap_or_default();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {host}\r\n{origin}{UPGRADE_HEADERS}\r\n"
    )?;
    let mut r = BufReader::new(s);
    let mut line = String::new();
    r.read_line(&mut line)?;
    let status = line
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    loop {
        line.clear();
        if r.read_line(&mut line)? == 0 || line == "\r\n" {
            break;
        }
    }
    Ok((status, r))
}

/// One frame: its opcode and payload.
pub fn read_frame(r: &mut impl Read) -> std::io::Result<(u8, Vec<u8>)> {
    let mut head = [0u8; 2];
    r.read_exact(&mut head)?;
    let len = match head[1] & 0x7f {
        126 => {
            let mut b = [0u8; 2];
            r.read_exact(&mut b)?;
            u64::from(u16::from_be_bytes(b))
        }
        127 => {
            let mut b = [0u8; 8];
            r.read_exact(&mut b)?;
            u64::from_be_bytes(b)
        }
        n => u64::from(n),
    };
    let mut payload = vec![0u8; len as usize];
    r.read_exact(&mut payload)?;
    Ok((head[0] & 0x0f, payload))
}
