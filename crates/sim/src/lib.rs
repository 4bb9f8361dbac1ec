//! # uprise-sim
//!
//! A physics engine specialised for floating-base trees of rigid bodies touching the ground:
//! wheeled-legged robots falling and getting up.
//!
//! The pipeline follows MuJoCo's split between a read-only [`Model`] and a per-environment
//! [`Data`]; every stage is `fn(&Model, &mut Data)`:
//!
//! | stage | module | computes |
//! |---|---|---|
//! | position | [`kinematics`] | body poses |
//! | velocity | [`kinematics`] | body velocities |
//! | actuation | [`actuation`] | PD / velocity-control torques, implicit gains |
//! | smooth dynamics | [`crba`], [`rnea`] | mass matrix, its sparse factor, bias forces |
//! | collision | [`collision`] | ground contacts |
//! | constraint | [`constraint`] | contact, limit and friction impulses (PGS) |
//! | integration | [`integrate`] | semi-implicit Euler on the configuration manifold |
//!
//! [`aba`] gives O(n) forward dynamics for callers that need no constraints, [`rnea`] inverse
//! dynamics, [`batch`] steps many environments in parallel. See `docs/physics.md`.
#![warn(missing_docs)]
// Numeric kernels index several arrays with one loop variable; iterator chains would hide it.
#![allow(clippy::needless_range_loop)]

pub mod aba;
pub mod actuation;
pub mod batch;
pub mod collision;
pub mod constraint;
pub mod crba;
pub mod data;
pub mod forward;
pub mod integrate;
pub mod kinematics;
pub mod model;
pub mod rnea;
pub mod spatial;
pub mod state;
pub mod terrain;
mod trig;

pub use batch::Batch;
pub use collision::{Ground, Plane};
pub use data::{Contact, Data};
pub use forward::{step, step_n};
pub use model::{
    Actuator, BodySpec, DofProps, Geom, Integrator, JointKind, Model, Options, Shape, SolverSpace,
    WORLD,
};
pub use terrain::{Heightfield, Terrain, TerrainConfig, TerrainKind};
