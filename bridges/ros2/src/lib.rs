//! The pure part of the ROS 2 bridge: rmw_zenoh's names ([`graph`]) and the messages with their
//! frame conversions and CDR encoding ([`msgs`]); the binary adds Zenoh and the command line.

pub mod graph;
pub mod msgs;
