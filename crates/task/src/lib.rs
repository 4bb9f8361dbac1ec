//! # uprise-task
//!
//! The recovery task of *Learning to Recover* (Deng et al.), batched: a robot dropped from
//! 1.1 m in a random pose must stand up within 5 s. [`config`] holds every number (the
//! paper's defaults), [`reward`] Table I with the episode factor and curriculum weight,
//! [`success`] the recovery criterion, [`env`](mod@env) the batched environment.
//!
//! The environment's loop, as a learner drives it (here with zero actions: legs held at the
//! default pose, wheels still):
//!
//! ```
//! use std::sync::Arc;
//! use uprise_robot::{Robot, WheelMode};
//! use uprise_sim::{model::Options, Plane};
//! use uprise_task::{RecoveryEnv, TaskConfig, World};
//!
//! let robot = Arc::new(Robot::load("go2w", WheelMode::Active, Options::default()).unwrap());
//! let world = Arc::new(World::Flat(Plane::flat()));
//! let mut cfg = TaskConfig::default();
//! cfg.episode.episode_s = 0.2; // 10 control steps instead of the paper's 250
//! let mut env = RecoveryEnv::new(cfg, robot, world, 4, 0);
//! env.reset(); // drops every robot into a random fall
//! assert_eq!((env.num_obs, env.num_critic_obs, env.num_actions), (90, 146, 16));
//! let actions = vec![0.0f32; 4 * env.num_actions];
//! let mut finished = 0;
//! for _ in 0..10 {
//!     env.step(&actions); // 4 physics substeps each, then observations and rewards
//!     assert!(env.rewards.iter().all(|r| r.is_finite()));
//!     finished += env.finished().count();
//! }
//! // Each episode ends by timeout (the envs' counters start staggered, so resets spread
//! // over the steps), and the next one starts at once: one ending per env in 10 steps.
//! assert_eq!(finished, 4);
//! ```
#![warn(missing_docs)]

pub mod config;
pub mod env;
pub mod reward;
pub mod success;

pub use config::TaskConfig;
pub use env::{EpisodeResult, Randomization, RecoveryEnv, Sizes, World};
