//! The MAVLink 2 message-signing key (mavlink.io/en/guide/message_signing.html): 32 bytes, raw or
//! as 64 hexadecimal digits, from a file no other user can read.

use std::path::Path;

/// Why a signing key was refused.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("{path}: cannot read signing key: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: signing key is readable by other users (mode {mode:o}); chmod 600 it")]
    TooOpen { path: String, mode: u32 },
    #[error("{path}: signing key must be 32 bytes, or 64 hexadecimal digits")]
    BadLength { path: String },
}

/// Reads a 32-byte key (raw, or 64 hex digits), refusing files others can read.
pub fn read_signing_key(path: &Path) -> Result<[u8; 32], KeyError> {
    let p = path.display().to_string();
    let meta = std::fs::metadata(path).map_err(|source| KeyError::Read {
        path: p.clone(),
        source,
    })?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(KeyError::TooOpen { path: p, mode });
        }
    }
    #[cfg(not(unix))]
    let _ = meta;
    let bytes = std::fs::read(path).map_err(|source| KeyError::Read {
        path: p.clone(),
        source,
    })?;
    if bytes.len() == 32 {
        let mut k = [0u8; 32];
        k.copy_from_slice(&bytes);
        return Ok(k);
    }
    let text = String::from_utf8_lossy(&bytes);
    let hex = text.trim();
    if hex.len() != 64 {
        return Err(KeyError::BadLength { path: p });
    }
    let mut k = [0u8; 32];
    for (i, slot) in k.iter_mut().enumerate() {
        *slot = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16)
            .map_err(|_| KeyError::BadLength { path: p.clone() })?;
    }
    Ok(k)
}
