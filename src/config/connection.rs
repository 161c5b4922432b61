//! The MAVLink values the configuration names: a connection's address and a signing key.
//! They are the schema's (validated when the file is loaded); `link` opens the connections
//! and signs with the keys.

use std::path::{Path, PathBuf};

/// One connection, parsed from the mavlink-style address.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Address {
    /// Send to HOST:PORT from an ephemeral port; answers come back to it.
    UdpOut(String),
    /// Listen on HOST:PORT; send to every peer heard from.
    UdpIn(String),
    /// Connect to HOST:PORT, reconnect with back-off when the connection drops.
    TcpOut(String),
    /// Listen on HOST:PORT for one ground station at a time (a new client replaces the old).
    TcpIn(String),
    /// A serial port (a telemetry radio, an autopilot's TELEM port): the device and its baud
    /// rate, reopened with back-off when it goes away.
    Serial { device: String, baud: u32 },
}

/// An address that is not one of the forms [`Address::parse`] takes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "bad MAVLink address {0:?} (udpout:HOST:PORT, udpin:HOST:PORT, tcpout:HOST:PORT, \
     tcpin:HOST:PORT, serial:DEVICE:BAUD)"
)]
pub struct AddressError(pub String);

impl Address {
    pub fn parse(s: &str) -> Result<Self, AddressError> {
        let (kind, rest) = s
            .split_once(':')
            .ok_or_else(|| AddressError(s.to_owned()))?;
        if kind == "serial" {
            let (device, baud) = rest
                .rsplit_once(':')
                .ok_or_else(|| AddressError(s.to_owned()))?;
            let baud: u32 = baud.parse().map_err(|_| AddressError(s.to_owned()))?;
            if device.is_empty() || baud == 0 {
                return Err(AddressError(s.to_owned()));
            }
            return Ok(Self::Serial {
                device: device.to_owned(),
                baud,
            });
        }
        if rest
            .rsplit_once(':')
            .is_none_or(|(h, p)| h.is_empty() || p.parse::<u16>().is_err())
        {
            return Err(AddressError(s.to_owned()));
        }
        match kind {
            "udpout" | "udp" => Ok(Self::UdpOut(rest.to_owned())),
            "udpin" => Ok(Self::UdpIn(rest.to_owned())),
            "tcpout" | "tcp" => Ok(Self::TcpOut(rest.to_owned())),
            "tcpin" => Ok(Self::TcpIn(rest.to_owned())),
            _ => Err(AddressError(s.to_owned())),
        }
    }
}

/// A signing key file that cannot be read or does not hold a key.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("signing key {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "signing key {path}: expected 64 hex digits (optionally followed by a newline) or \
         exactly 32 raw bytes, found {len} bytes"
    )]
    Format { path: PathBuf, len: usize },
}

/// A 32-byte secret key.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey(pub [u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // never print the secret
        f.write_str("SigningKey(..)")
    }
}

impl SigningKey {
    /// The key in a file: 64 hex digits (surrounding whitespace ignored) or 32 raw bytes.
    pub fn load(path: &Path) -> Result<Self, KeyError> {
        let bytes = std::fs::read(path).map_err(|source| KeyError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&bytes).ok_or_else(|| KeyError::Format {
            path: path.to_owned(),
            len: bytes.len(),
        })
    }

    /// 64 hex digits (surrounding ASCII whitespace ignored), else exactly 32 raw bytes.
    pub fn parse(bytes: &[u8]) -> Option<Self> {
        let trimmed = bytes.trim_ascii();
        if trimmed.len() == 64 && trimmed.iter().all(u8::is_ascii_hexdigit) {
            let mut k = [0u8; 32];
            for (i, pair) in trimmed.chunks_exact(2).enumerate() {
                let s = std::str::from_utf8(pair).ok()?;
                k[i] = u8::from_str_radix(s, 16).ok()?;
            }
            return Some(Self(k));
        }
        <[u8; 32]>::try_from(bytes).ok().map(Self)
    }
}
