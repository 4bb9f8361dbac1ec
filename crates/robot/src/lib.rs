//! # uprise-robot
//!
//! Robot descriptions: URDF files into [`uprise_sim::Model`]s ([`urdf`]).
#![warn(missing_docs)]

pub mod urdf;

pub use urdf::{load_urdf, parse_urdf, LoadOptions, UrdfError};
