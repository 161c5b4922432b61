//! `[web]`: the operator's page and its API ([`crate::web`]), served by `mavarm run` on
//! `listen`; `control = false` makes it read-only (every command refused with 403).

use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

use super::FieldError;

/// `[web]` as written. No `listen`: no page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WebConfig {
    /// `host:port` to serve the page on, e.g. `0.0.0.0:8088` on a vehicle, `127.0.0.1:8088`
    /// against the simulator; port 0 takes a free one (the start-up log says which).
    #[serde(default)]
    pub listen: Option<String>,
    /// Whether the page may command the arm (false: it only shows it).
    #[serde(default = "default_control")]
    pub control: bool,
    /// Commands taken from the page per second, all clients together (a protective stop is
    /// always taken).
    #[serde(default = "default_commands_per_s")]
    pub max_commands_per_s: f64,
    /// WebSocket clients served at once.
    #[serde(default = "default_max_clients")]
    pub max_clients: usize,
}

fn default_control() -> bool {
    true
}

fn default_commands_per_s() -> f64 {
    10.0
}

fn default_max_clients() -> usize {
    16
}

impl Default for WebConfig {
    fn default() -> Self {
        Self {
            listen: None,
            control: default_control(),
            max_commands_per_s: default_commands_per_s(),
            max_clients: default_max_clients(),
        }
    }
}

impl WebConfig {
    /// The address to serve on, if any.
    pub fn address(&self) -> Result<Option<SocketAddr>, FieldError> {
        match &self.listen {
            None => Ok(None),
            Some(s) => s.parse().map(Some).map_err(|e| {
                FieldError::new(
                    "web.listen",
                    format!(
                        "must be an IP address and port such as 127.0.0.1:8088, got {s:?}: {e}"
                    ),
                )
            }),
        }
    }

    pub fn validate(&self) -> Result<(), FieldError> {
        self.address()?;
        let r = self.max_commands_per_s;
        if !(r.is_finite() && (0.1..=1000.0).contains(&r)) {
            return Err(FieldError::new(
                "web.max_commands_per_s",
                format!("must be in [0.1, 1000] commands/s, got {r}"),
            ));
        }
        if !(1..=256).contains(&self.max_clients) {
            return Err(FieldError::new(
                "web.max_clients",
                format!("must be in [1, 256], got {}", self.max_clients),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<WebConfig, toml::de::Error> {
        toml::from_str(s)
    }

    #[test]
    fn defaults_serve_nothing_and_allow_control() {
        let c = parse("").unwrap();
        assert_eq!(c.address().unwrap(), None);
        assert!(c.control);
        c.validate().unwrap();
    }

    #[test]
    fn a_bad_address_names_the_field() {
        let c = parse("listen = \"localhost\"").unwrap();
        let e = c.validate().unwrap_err();
        assert_eq!(e.field, "web.listen");
        assert!(e.message.contains("localhost"), "{}", e.message);
    }

    #[test]
    fn unknown_keys_and_bad_rates_are_refused() {
        assert!(parse("listen = \"127.0.0.1:1\"\nport = 3").is_err());
        let c = parse("max_commands_per_s = 0").unwrap();
        assert_eq!(c.validate().unwrap_err().field, "web.max_commands_per_s");
        let c = parse("max_clients = 0").unwrap();
        assert_eq!(c.validate().unwrap_err().field, "web.max_clients");
    }
}
