//! # uprise-learn
//!
//! Asymmetric PPO as rsl_rl runs it: [`mlp`] (hand-written networks on `gemm`), [`adam`],
//! [`ppo`] (rollout storage, GAE, the clipped update with the adaptive-KL learning rate) and
//! the [`VecEnv`] interface the trainer steps.
#![warn(missing_docs)]
#![allow(clippy::needless_range_loop)]

pub mod adam;
pub mod checkpoint;
pub mod mlp;
pub mod normalizer;
pub mod onnx;
pub mod policy;
pub mod ppo;

/// A batch of environments as the trainer sees it. Every episode ends by timeout, which the
/// trainer bootstraps.
pub trait VecEnv {
    /// Number of environments.
    fn num_envs(&self) -> usize;
    /// Actor observation size.
    fn num_obs(&self) -> usize;
    /// Critic observation size.
    fn num_critic_obs(&self) -> usize;
    /// Action size.
    fn num_actions(&self) -> usize;
    /// Starts every environment; observations are then current.
    fn reset(&mut self);
    /// Actor observations `[envs][num_obs]`.
    fn obs(&self) -> &[f32];
    /// Critic observations `[envs][num_critic_obs]`.
    fn critic_obs(&self) -> &[f32];
    /// Steps with `actions`; returns rewards and episode ends (timeouts).
    fn step(&mut self, actions: &[f32]) -> (&[f32], &[bool]);
    /// [`VecEnv::step`] with the policy's mean actions behind the sampled `actions`, for an
    /// environment that may show them in its next observations.
    fn step_observing(&mut self, actions: &[f32], means: &[f32]) -> (&[f32], &[bool]) {
        let _ = means;
        self.step(actions)
    }
}

impl VecEnv for uprise_task::RecoveryEnv {
    fn num_envs(&self) -> usize {
        self.len()
    }
    fn num_obs(&self) -> usize {
        self.num_obs
    }
    fn num_critic_obs(&self) -> usize {
        self.num_critic_obs
    }
    fn num_actions(&self) -> usize {
        self.num_actions
    }
    fn reset(&mut self) {
        uprise_task::RecoveryEnv::reset(self)
    }
    fn obs(&self) -> &[f32] {
        &self.obs
    }
    fn critic_obs(&self) -> &[f32] {
        &self.critic_obs
    }
    fn step(&mut self, actions: &[f32]) -> (&[f32], &[bool]) {
        uprise_task::RecoveryEnv::step(self, actions);
        (&self.rewards, &self.dones)
    }
    fn step_observing(&mut self, actions: &[f32], means: &[f32]) -> (&[f32], &[bool]) {
        uprise_task::RecoveryEnv::step_observing(self, actions, means);
        (&self.rewards, &self.dones)
    }
}
