//! # uprise-task
//!
//! The recovery task of *Learning to Recover* (Deng et al.), batched: a robot dropped from
//! 1.1 m in a random pose must stand up within 5 s. [`config`] holds every number (the
//! paper's defaults), [`reward`] Table I with the episode factor and curriculum weight,
//! [`success`] the recovery criterion, [`env`] the batched environment.
#![warn(missing_docs)]

pub mod config;
pub mod env;
pub mod reward;
pub mod success;

pub use config::TaskConfig;
pub use env::{EpisodeResult, Randomization, RecoveryEnv, World};
