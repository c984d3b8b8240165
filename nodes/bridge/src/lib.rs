//! `dem-bridge`: the DDS bridge of the DEM node system (ros2-client, pure-Rust DDS).
//!
//! Chosen iceoryx2 topics of a run cross to ROS 2 and back, 1:1 by name and type:
//! `/dem/<run>/cell_state` is the DDS topic `rt/dem/<run>/cell_state` of type
//! `dem_msgs::msg::dds_::CellState_`. Each topic has a direction, a rate limit and a DDS QoS
//! ([`config`]). Commands from ROS 2 are decoded field by field ([`decode`]) and validated like
//! local ones before they reach shared memory. The ROS 2 node is `dem_bridge` in namespace
//! `/dem/<run>`. [`dem_msgs::package`] writes the matching ROS 2 interface package.
//!
//! [`remote`] carries the orchestrator's job protocol to sim workers on other hosts
//! (`dem-bridge worker`, `dem-bridge link`).
//!
//! Nothing else depends on this crate: a build or a launch without it runs unchanged.

pub mod bridge;
pub mod config;
pub mod decode;
pub mod kinds;
pub mod remote;

pub use bridge::{Bridge, CODE_BRIDGE_REJECTED, Stats};
pub use config::Config;
pub use kinds::Kind;
