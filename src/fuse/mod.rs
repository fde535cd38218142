//! Fusion of the live sensor streams (pure): clock maps, the fuser with its delayed horizon and output
//! predictor, and the raw recording format. No clock is read here: the node stamps every chunk on
//! arrival and hands it in, so a recording replays to the same outputs bit for bit.

pub mod clockmap;
pub mod fuser;
pub mod record;

pub use fuser::{Fuser, FuserConfig, Input, Output, PortKind, PortSpec};
