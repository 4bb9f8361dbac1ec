//! # uprise-robot
//!
//! Robot descriptions: URDF files into [`uprise_sim::Model`]s ([`urdf`]), per-robot settings
//! ([`settings`]) and the two together ([`robot`]). Go2-W and KYON are built in.
#![warn(missing_docs)]

pub mod robot;
pub mod settings;
pub mod urdf;

pub use robot::{builtin_names, Robot, RobotError, WheelMode};
pub use settings::{RobotSettings, SettingsError};
pub use urdf::{load_urdf, parse_urdf, LoadOptions, UrdfError};
