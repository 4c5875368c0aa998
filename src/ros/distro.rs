//! Which ROS 2 distributions the node's graph messages suit, and the warning a mismatch earns.
//!
//! Graph introspection (`ros2 node list`, a node's publishers and subscribers) runs on the
//! `ros_discovery_info` topic (`rmw_dds_common/msg/ParticipantEntitiesInfo`), which ros2-client
//! reads and writes itself. Its `Gid` has a fixed length chosen when ros2-client is compiled
//! (`GID_LENGTH` in its `gid.rs`): 16 bytes from Iron on, 24 bytes in Galactic and Humble. One
//! build cannot read both, and the type is ros2-client's, so the layout cannot be switched at
//! run time from outside it. faultmargin builds ros2-client for Jazzy: with Humble peers topics
//! and QoS work (DDS discovery does not depend on the distribution), but neither side's graph
//! view shows the other's nodes. This module says so at start, instead of only the
//! per-message parse errors ros2-client logs.

use ros2_client::distributions::COMPILED_ROS_DISTRO;

/// The gid length of this build's graph messages (bytes).
pub const GID_BYTES: usize = ros2_client::gid::GID_LENGTH;

/// The gid length a distribution's graph messages carry (bytes), if it is one this code knows.
pub fn gid_bytes_of(ros_distro: &str) -> Option<usize> {
    match ros_distro {
        "galactic" | "humble" => Some(24),
        "iron" | "jazzy" | "kilted" | "lyrical" | "rolling" => Some(16),
        _ => None,
    }
}

/// The warning for a `ROS_DISTRO` whose graph layout this build does not share (None when it
/// does, or when the variable is unset or names no distribution this code knows).
pub fn graph_warning(ros_distro: Option<&str>) -> Option<String> {
    let distro = ros_distro?.trim();
    let theirs = gid_bytes_of(distro)?;
    if theirs == GID_BYTES {
        return None;
    }
    Some(format!(
        "ROS_DISTRO={distro}: its graph messages (ros_discovery_info) carry {theirs}-byte gids, \
         this build's carry {GID_BYTES} ({built} layout); topics work, but {distro}'s `ros2 node \
         list` will not show this node. Graph introspection is tested with the {built} layout \
         only.",
        built = built_for()
    ))
}

/// The distribution ros2-client was compiled for (`jazzy`).
pub fn built_for() -> &'static str {
    COMPILED_ROS_DISTRO.as_str()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn humble_is_warned_about_and_jazzy_is_not() {
        assert_eq!(built_for(), "jazzy");
        assert_eq!(GID_BYTES, 16);
        let w = graph_warning(Some("humble")).expect("Humble's gids are 24 bytes");
        assert!(
            w.contains("24-byte") && w.contains("16") && w.contains("jazzy"),
            "{w}"
        );
        assert!(graph_warning(Some("galactic")).is_some());
        for same in ["jazzy", "iron", "kilted", "rolling"] {
            assert_eq!(graph_warning(Some(same)), None, "{same}");
        }
        assert_eq!(graph_warning(None), None);
        assert_eq!(graph_warning(Some("foxy-ish")), None);
    }
}
