//! # uprise-robot
//!
//! Robot descriptions: URDF files into [`uprise_sim::Model`]s ([`urdf`]), per-robot settings
//! ([`settings`]) and the two together ([`robot`]). Go2-W and KYON are built in.
//!
//! Simulating a robot with the engine directly, without the recovery task:
//!
//! ```
//! use uprise_robot::{Robot, WheelMode};
//! use uprise_sim::{model::Options, step, Data, Plane};
//!
//! // Go2-W, built in (a settings file's path loads your own URDF the same way).
//! let robot = Robot::load("go2w", WheelMode::Active, Options::default()).unwrap();
//! let model = &robot.model;
//! let mut data = Data::new(model);
//! data.qpos.copy_from_slice(&robot.standing_qpos());
//! // PD targets for the legs (the default pose), velocity targets for the wheels (rest).
//! for (k, &d) in robot.leg_dofs.iter().enumerate() {
//!     data.ctrl[d] = robot.default_leg_pos[k];
//! }
//! let ground = Plane::flat();
//! for _ in 0..200 {
//!     step(model, &mut data, &ground); // 5 ms each: 1 s
//! }
//! // The base sags a little under the RL gains but stays up, carried by its four wheels.
//! let height = data.qpos[2];
//! assert!(height > 0.2 && height < robot.settings.standing_height + 0.01);
//! let wheel_load: f64 = robot.wheel_dofs.iter()
//!     .map(|&d| data.body_contact_force[model.dof_body[d]].z)
//!     .sum();
//! let weight = model.total_mass() * 9.81;
//! assert!((wheel_load - weight).abs() < 0.1 * weight, "{wheel_load} N against {weight} N");
//! // The torque every joint applied in the last step.
//! let hip = data.qfrc_actuator[robot.leg_dofs[0]];
//! assert!(hip.is_finite());
//! ```
#![warn(missing_docs)]

pub mod robot;
pub mod settings;
pub mod urdf;

pub use robot::{builtin_names, Robot, RobotError, WheelMode};
pub use settings::{RobotSettings, SettingsError};
pub use urdf::{load_urdf, parse_urdf, LoadOptions, UrdfError};
