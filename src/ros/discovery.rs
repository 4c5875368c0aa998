//! Where the node's DDS participant announces itself, as ROS 2 Jazzy's environment says:
//! `ROS_AUTOMATIC_DISCOVERY_RANGE` (`LOCALHOST`, `SUBNET`, `OFF`, `SYSTEM_DEFAULT`), else the
//! older `ROS_LOCALHOST_ONLY=1`, and `discovery.interface` in node.toml (one of this host's IP
//! addresses). What RustDDS offers for it is an address filter on the interfaces it joins
//! multicast on and advertises (`DomainParticipantBuilder::with_only_networks`) and a switch for
//! same-host loopback discovery; its unicast sockets still bind every address, and it has no
//! initial-peers list, so `ROS_STATIC_PEERS` cannot be honoured and is reported as ignored.

use std::net::{IpAddr, Ipv4Addr};
use thiserror::Error;

/// A discovery setting that is not one ROS 2 defines.
#[derive(Debug, Error)]
pub enum DiscoveryError {
    #[error("ROS_AUTOMATIC_DISCOVERY_RANGE={0:?} is not LOCALHOST, SUBNET, OFF or SYSTEM_DEFAULT")]
    Range(String),
    #[error("discovery.interface = {0:?} is not an IP address of an interface")]
    Interface(String),
}

impl DiscoveryError {
    pub fn is_input_error(&self) -> bool {
        true
    }
}

/// `ROS_AUTOMATIC_DISCOVERY_RANGE`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Range {
    Localhost,
    Subnet,
    Off,
    SystemDefault,
}

/// What the participant is built with, and the line the node prints about it.
#[derive(Debug, Clone, PartialEq)]
pub struct Discovery {
    pub range: Range,
    /// The addresses RustDDS may announce and join multicast on (None: every interface).
    pub only_networks: Option<Vec<IpAddr>>,
    /// Same-host discovery over loopback.
    pub same_host_loopback: bool,
    /// `ROS_STATIC_PEERS`, which RustDDS cannot use.
    pub ignored_static_peers: Option<String>,
}

impl Discovery {
    /// The choice from the environment (`env`) and `discovery.interface` (empty: none).
    pub fn choose(
        env: impl Fn(&str) -> Option<String>,
        interface: &str,
    ) -> Result<Discovery, DiscoveryError> {
        let set = |k: &str| {
            env(k)
                .map(|v| v.trim().to_string())
                .filter(|v| !v.is_empty())
        };
        let range = match set("ROS_AUTOMATIC_DISCOVERY_RANGE") {
            Some(v) => match v.to_ascii_uppercase().as_str() {
                "LOCALHOST" => Range::Localhost,
                "SUBNET" => Range::Subnet,
                "OFF" => Range::Off,
                "SYSTEM_DEFAULT" => Range::SystemDefault,
                _ => return Err(DiscoveryError::Range(v)),
            },
            None if set("ROS_LOCALHOST_ONLY").as_deref() == Some("1") => Range::Localhost,
            None => Range::SystemDefault,
        };
        let interface = interface.trim();
        let chosen: Option<IpAddr> = if interface.is_empty() {
            None
        } else {
            Some(
                interface
                    .parse()
                    .map_err(|_| DiscoveryError::Interface(interface.to_string()))?,
            )
        };
        let (only_networks, same_host_loopback) = match range {
            Range::Localhost => (Some(vec![IpAddr::V4(Ipv4Addr::LOCALHOST)]), true),
            Range::Off => (Some(vec![]), false),
            Range::Subnet | Range::SystemDefault => (chosen.map(|ip| vec![ip]), true),
        };
        Ok(Discovery {
            range,
            only_networks,
            same_host_loopback,
            ignored_static_peers: set("ROS_STATIC_PEERS"),
        })
    }

    /// What the node prints at start.
    pub fn describe(&self) -> String {
        let nets = match &self.only_networks {
            None => "every interface".to_string(),
            Some(v) if v.is_empty() => "no interface (no multicast, no advertised locators)".into(),
            Some(v) => v
                .iter()
                .map(IpAddr::to_string)
                .collect::<Vec<_>>()
                .join(", "),
        };
        let mut s = format!("discovery range {:?}: announcing on {nets}", self.range);
        if let Some(p) = &self.ignored_static_peers {
            s.push_str(&format!(
                "; ROS_STATIC_PEERS={p:?} ignored (RustDDS has no initial-peers list)"
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| {
            pairs
                .iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn ranges_follow_the_jazzy_environment() {
        let d =
            Discovery::choose(env(&[("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")]), "").unwrap();
        assert_eq!(d.only_networks, Some(vec![IpAddr::V4(Ipv4Addr::LOCALHOST)]));
        let d = Discovery::choose(env(&[("ROS_LOCALHOST_ONLY", "1")]), "").unwrap();
        assert_eq!(d.range, Range::Localhost);
        let d = Discovery::choose(
            env(&[
                ("ROS_AUTOMATIC_DISCOVERY_RANGE", "off"),
                ("ROS_LOCALHOST_ONLY", "1"),
            ]),
            "",
        )
        .unwrap();
        assert_eq!(
            (d.range, d.only_networks, d.same_host_loopback),
            (Range::Off, Some(vec![]), false)
        );
        let d = Discovery::choose(env(&[("ROS_STATIC_PEERS", "10.0.0.2")]), "10.0.0.1").unwrap();
        assert_eq!(d.range, Range::SystemDefault);
        assert_eq!(d.only_networks, Some(vec!["10.0.0.1".parse().unwrap()]));
        assert!(
            d.describe().contains("ROS_STATIC_PEERS"),
            "{}",
            d.describe()
        );
        assert!(Discovery::choose(env(&[("ROS_AUTOMATIC_DISCOVERY_RANGE", "LAN")]), "").is_err());
        assert!(Discovery::choose(env(&[]), "eth0").is_err());
    }
}
