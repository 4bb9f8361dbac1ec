//! Asymmetric PPO (Schulman et al. 2017) as rsl_rl runs it: a Gaussian actor with a learned,
//! state-independent log-std, a critic reading privileged observations, GAE, the clipped
//! surrogate with value clipping, an entropy bonus, gradient-norm clipping (policy and critic
//! apart) and the adaptive-KL learning rate. Read top to bottom: `act` -> `record` -> `returns` -> `update`.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::mlp::{matmul, serial, Activation, Mlp, MlpCache};
use crate::normalizer::Normalizer;
use crate::policy::Policy;
use crate::VecEnv;

/// Writes an `f32` setting as the shortest decimal that reads back as it (0.99, not the
/// 0.9900000095367432 of its widening to `f64`), so config files read as they were written.
fn short_f32<S: serde::Serializer>(x: &f32, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f64(x.to_string().parse().unwrap_or(*x as f64))
}

/// PPO hyperparameters; defaults are rsl_rl's and the paper's lineage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Rollout steps per environment per iteration.
    pub num_steps: usize,
    /// Passes over each rollout.
    pub epochs: usize,
    /// Minibatches per pass.
    pub minibatches: usize,
    /// Discount.
    #[serde(serialize_with = "short_f32")]
    pub gamma: f32,
    /// GAE lambda.
    #[serde(serialize_with = "short_f32")]
    pub lambda: f32,
    /// Surrogate (and value) clip range.
    #[serde(serialize_with = "short_f32")]
    pub clip: f32,
    /// Value loss coefficient (rsl_rl's `value_loss_coef`). The critic has its own Adam and
    /// its own gradient-norm clip here, and Adam's steps do not depend on a constant scale
    /// of the gradient, so this changes training only through Adam's epsilon and whether
    /// the clip engages; it does not trade the critic against the actor as in one shared
    /// optimiser.
    #[serde(serialize_with = "short_f32")]
    pub value_coef: f32,
    /// Clip the value loss as rsl_rl does (the value may move by at most `clip` from its
    /// rollout estimate per update; with returns in the thousands that stalls the critic).
    pub clip_value_loss: bool,
    /// Entropy bonus coefficient.
    #[serde(serialize_with = "short_f32")]
    pub entropy_coef: f32,
    /// Initial learning rate.
    #[serde(serialize_with = "short_f32")]
    pub learning_rate: f32,
    /// Adapt the learning rate to keep the KL near `desired_kl`.
    pub adaptive_lr: bool,
    /// KL target of the adaptive schedule.
    #[serde(serialize_with = "short_f32")]
    pub desired_kl: f32,
    /// Gradient-norm clip, applied to the policy and to the critic separately.
    #[serde(serialize_with = "short_f32")]
    pub max_grad_norm: f32,
    /// Initial action std.
    #[serde(serialize_with = "short_f32")]
    pub init_std: f32,
    /// Iterations over which the action std decays from `init_std` to `final_std`
    /// (geometrically), set by the schedule instead of learned. 0 (the paper's, and
    /// rsl_rl's) learns the log-std with the policy.
    pub std_decay_iterations: usize,
    /// Action std at the end of the decay (with `std_decay_iterations` > 0).
    #[serde(serialize_with = "short_f32")]
    pub final_std: f32,
    /// Actor hidden layers.
    pub actor_hidden: Vec<usize>,
    /// Critic hidden layers.
    pub critic_hidden: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Normalise actor and critic observations by their running mean and std (rsl_rl's
    /// `empirical_normalization`); the statistics are saved with the policy.
    pub obs_normalization: bool,
    /// Let the critic predict returns standardised by their running mean and std (rl_games'
    /// `normalize_value`): Eq. 4's returns run into the thousands, which an Adam-trained
    /// output layer takes thousands of steps to reach.
    pub value_normalization: bool,
    /// Weight of a temporal smoothness loss on the policy's mean (CAPS, Mysore et al. 2021):
    /// `smoothness_coef * |mu(s_t) - mu(s_t+1)|^2` over consecutive rollout states of one
    /// episode, added to the surrogate. 0 (the paper's, and rsl_rl's) turns it off; a policy
    /// whose mean jumps between targets at every step pays for it directly, not only through
    /// the sampled actions' action-rate reward.
    #[serde(serialize_with = "short_f32")]
    pub smoothness_coef: f32,
    /// Which difference of the mean the smoothness loss prices: 1, CAPS' `mu(s_t) -
    /// mu(s_t+1)`; 2, the second difference `mu(s_t-1) - 2 mu(s_t) + mu(s_t+1)` over three
    /// consecutive states of one episode. A mean that alternates between two targets at
    /// every step has a second difference twice its first; a swing at a steady rate has
    /// none. So against motion the second prices chatter more than the first does.
    pub smoothness_order: usize,
    /// Draw the action noise state-dependent (gSDE, Raffin et al. 2022) instead of white:
    /// `eps = theta^T z(s) / |z(s)|` over the actor's last hidden layer `z` (width `h`;
    /// the noise trains no feature), with a matrix `theta` per environment whose entries are
    /// N(0, s_ij^2), held for `sde_sample_steps`. The features are scaled to unit RMS, so an
    /// action's std, `sqrt(sum_i z_i^2 s_ij^2 / |z|^2)`, is a mean of its column's entries
    /// weighted by the state; the log-std becomes an `[h][actions]` matrix, `init_std` in
    /// every entry (so every state's std starts there). Between draws each environment runs
    /// a deterministic policy, so the rollouts meet the closed loop the mean makes, which
    /// white noise at every step masks. false (the paper's, and rsl_rl's) draws white noise.
    pub sde: bool,
    /// Rollout steps between fresh `theta` draws with `sde`; every rollout starts with one.
    /// 0: one draw per rollout.
    pub sde_sample_steps: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            num_steps: 24,
            epochs: 5,
            minibatches: 4,
            gamma: 0.99,
            lambda: 0.95,
            clip: 0.2,
            value_coef: 1.0,
            clip_value_loss: true,
            entropy_coef: 0.01,
            learning_rate: 1e-3,
            adaptive_lr: true,
            desired_kl: 0.01,
            max_grad_norm: 1.0,
            init_std: 1.0,
            std_decay_iterations: 0,
            final_std: 0.25,
            actor_hidden: vec![128, 128, 128],
            critic_hidden: vec![128, 128, 128],
            activation: Activation::Elu,
            obs_normalization: false,
            value_normalization: false,
            smoothness_coef: 0.0,
            smoothness_order: 1,
            sde: false,
            sde_sample_steps: 0,
        }
    }
}

impl PpoConfig {
    /// Rows of the actor's minibatch pass: the `mb` samples, followed (for the smoothness
    /// loss) by their successors and (second differences) their predecessors.
    fn actor_rows(&self, mb: usize) -> usize {
        if self.smoothness_coef > 0.0 {
            (1 + self.smoothness_order.clamp(1, 2)) * mb
        } else {
            mb
        }
    }

    /// Checks every number for the range PPO can run with; the error names the key (as in
    /// the training config, under `ppo.`).
    pub fn validate(&self) -> Result<(), String> {
        use uprise_task::config::require;
        let pos = |x: f32| x.is_finite() && x > 0.0;
        let unit = |x: f32| (0.0..=1.0).contains(&x);
        require(self.num_steps >= 1, "ppo.num_steps", ">= 1", self.num_steps)?;
        require(self.epochs >= 1, "ppo.epochs", ">= 1", self.epochs)?;
        require(
            self.minibatches >= 1,
            "ppo.minibatches",
            ">= 1",
            self.minibatches,
        )?;
        require(unit(self.gamma), "ppo.gamma", "in [0, 1]", self.gamma)?;
        require(unit(self.lambda), "ppo.lambda", "in [0, 1]", self.lambda)?;
        require(pos(self.clip), "ppo.clip", "> 0", self.clip)?;
        require(
            self.value_coef.is_finite() && self.value_coef >= 0.0,
            "ppo.value_coef",
            ">= 0",
            self.value_coef,
        )?;
        require(
            self.entropy_coef.is_finite(),
            "ppo.entropy_coef",
            "finite",
            self.entropy_coef,
        )?;
        require(
            pos(self.learning_rate),
            "ppo.learning_rate",
            "> 0",
            self.learning_rate,
        )?;
        require(
            pos(self.desired_kl),
            "ppo.desired_kl",
            "> 0",
            self.desired_kl,
        )?;
        require(
            pos(self.max_grad_norm),
            "ppo.max_grad_norm",
            "> 0",
            self.max_grad_norm,
        )?;
        require(pos(self.init_std), "ppo.init_std", "> 0", self.init_std)?;
        require(pos(self.final_std), "ppo.final_std", "> 0", self.final_std)?;
        require(
            self.smoothness_coef.is_finite() && self.smoothness_coef >= 0.0,
            "ppo.smoothness_coef",
            ">= 0",
            self.smoothness_coef,
        )?;
        require(
            (1..=2).contains(&self.smoothness_order),
            "ppo.smoothness_order",
            "1 or 2",
            self.smoothness_order,
        )?;
        require(
            !self.sde || !self.actor_hidden.is_empty(),
            "ppo.sde",
            "false without hidden layers (ppo.actor_hidden = [])",
            self.sde,
        )?;
        for (key, sizes) in [
            ("ppo.actor_hidden", &self.actor_hidden),
            ("ppo.critic_hidden", &self.critic_hidden),
        ] {
            // Past 4096 a layer's weights and Adam state run to gigabytes on this CPU
            // trainer (the paper's are 128 wide).
            require(
                sizes.iter().all(|&n| (1..=4096).contains(&n)),
                key,
                "layer widths in 1..=4096",
                sizes,
            )?;
        }
        Ok(())
    }
}

/// What one update measured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// Mean clipped value loss.
    pub value_loss: f32,
    /// Mean surrogate loss.
    pub surrogate: f32,
    /// Policy entropy (per sample).
    pub entropy: f32,
    /// Mean KL between the rollout policy and the updated one (last minibatch).
    pub kl: f32,
    /// Learning rate after the update.
    pub lr: f32,
    /// Fraction of samples whose ratio was clipped.
    pub clip_fraction: f32,
    /// Mean action std.
    pub action_std: f32,
    /// Mean `|mu(s_t) - mu(s_t+1)|^2` over the consecutive pairs of the minibatches, or of
    /// the second differences with `smoothness_order` 2 (NaN when `smoothness_coef` is 0: it
    /// is only computed for the loss).
    pub smoothness: f32,
}

/// Rollout buffers `[step][env][dim]`, filled through a cursor.
#[derive(Clone, Debug)]
struct Storage {
    obs: Vec<f32>,
    critic_obs: Vec<f32>,
    actions: Vec<f32>,
    mu: Vec<f32>,
    /// Each sample's action std (with `sde` only: it depends on the state).
    std: Vec<f32>,
    log_prob: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<f32>,
    returns: Vec<f32>,
    advantages: Vec<f32>,
    step: usize,
}

/// Minibatch scratch, allocated once. With the smoothness loss on, the actor's rows are the
/// minibatch's observations followed by their successors'.
#[derive(Clone, Debug)]
struct Batch {
    obs: Vec<f32>,
    /// Each sample's successor in the rollout (itself where the episode ends or the rollout
    /// does), and whether it is one.
    next: Vec<usize>,
    /// Each sample's predecessor (second differences), like `next`.
    prev: Vec<usize>,
    has_next: Vec<f32>,
    critic_obs: Vec<f32>,
    d_mu: Vec<f32>,
    d_v: Vec<f32>,
    index: Vec<usize>,
    /// The samples' actions, rollout means and (gSDE) rollout stds `[rows][actions]`, and
    /// their scalars.
    actions: Vec<f32>,
    old_mu: Vec<f32>,
    old_std_rows: Vec<f32>,
    samples: Vec<Sample>,
    /// Per action: the std (sampling), `1 / std` and `1 / std^2` now; the variance now and
    /// at the rollout, and the log of the stds' ratio (the loss).
    std: Vec<f32>,
    inv_std: Vec<f32>,
    inv_var: Vec<f32>,
    std_var: Vec<f32>,
    old_var: Vec<f32>,
    log_std_ratio: Vec<f32>,
    /// The log-std gradient of each half of the loss (see [`loss_rows`]).
    g_log_std: [Vec<f32>; 2],
    /// gSDE scratch: squared features `[rows][h]`, action variances and the log-std
    /// gradient's coefficients `[rows][actions]`, and `s^2 / h` `[h][actions]`.
    feat2: Vec<f32>,
    var: Vec<f32>,
    coef: Vec<f32>,
    std2: Vec<f32>,
}

/// The agent: actor, critic, optimiser state, rollout storage.
#[derive(Clone, Debug)]
pub struct Ppo {
    /// Hyperparameters.
    pub cfg: PpoConfig,
    /// Policy mean network (actor observation -> action mean).
    pub actor: Mlp,
    /// Value network (critic observation -> value).
    pub critic: Mlp,
    /// Log std of every action dimension (with `sde`, `[h][actions]`: see
    /// [`PpoConfig::sde`]).
    pub log_std: Vec<f32>,
    /// Optimiser of the actor, the critic and the log-std.
    pub opt: [Adam; 3],
    /// Current learning rate.
    pub lr: f32,
    /// Log std the stored rollout was sampled with.
    rollout_log_std: Vec<f32>,
    /// Running statistics of the actor's observations (when normalising).
    pub obs_norm: Option<Normalizer>,
    /// Running statistics of the critic's observations (when normalising).
    pub critic_norm: Option<Normalizer>,
    /// Running statistics of the returns (when normalising values).
    pub value_norm: Option<Normalizer>,
    /// Sampling and shuffling.
    pub rng: ChaCha8Rng,
    /// Update the critic only (a run started from a trained policy lets its fresh critic
    /// learn the returns before their advantages move the actor).
    pub critic_only: bool,
    n_envs: usize,
    n_obs: usize,
    n_critic: usize,
    n_act: usize,
    storage: Storage,
    batch: Batch,
    actor_cache: MlpCache,
    critic_cache: MlpCache,
    mb_actor: MlpCache,
    mb_critic: MlpCache,
    grads: [Vec<f32>; 3],
    norm_obs: Vec<f32>,
    norm_critic: Vec<f32>,
    /// gSDE: the width of the features (0 with white noise), and each environment's noise
    /// matrix `[env][h][actions]`.
    sde_h: usize,
    sde_theta: Vec<f32>,
}

/// A value in return units from the critic's output.
fn denormalize(norm: &Option<Normalizer>, v: f32) -> f32 {
    match norm {
        Some(nm) => nm.denormalize(0, v as f64) as f32,
        None => v,
    }
}

/// A return in the critic's output units.
fn normalize(norm: &Option<Normalizer>, v: f32) -> f32 {
    match norm {
        Some(nm) => nm.normalize(0, v as f64) as f32,
        None => v,
    }
}

/// Rows per task of the minibatch gathers.
const GATHER_ROWS: usize = 256;

/// `dst[r] = src[ids[r]]`, rows of `width` floats, copied on the thread pool.
fn gather_rows(dst: &mut [f32], src: &[f32], ids: &[usize], width: usize) {
    dst[..ids.len() * width]
        .par_chunks_mut(GATHER_ROWS * width)
        .zip(ids.par_chunks(GATHER_ROWS))
        .for_each(|(d, ids)| {
            for (d, &i) in d.chunks_exact_mut(width).zip(ids) {
                d.copy_from_slice(&src[i * width..(i + 1) * width]);
            }
        });
}

/// `x` normalised into `buf` when `norm` is set, else `x` itself.
fn normalized<'a>(
    norm: &Option<Normalizer>,
    x: &'a [f32],
    n: usize,
    buf: &'a mut Vec<f32>,
) -> &'a [f32] {
    match norm {
        Some(nm) => {
            let len = n * nm.dim();
            if buf.len() < len {
                buf.resize(len, 0.0);
            }
            nm.apply(&x[..len], n, &mut buf[..len]);
            &buf[..len]
        }
        None => x,
    }
}

const LOG_2PI: f32 = 1.837_877;

/// A sample's scalars the loss reads, gathered with its rows.
#[derive(Clone, Copy, Debug, Default)]
struct Sample {
    log_prob: f32,
    advantage: f32,
    /// Value at the rollout and return, normalised as the critic's outputs are.
    value: f32,
    ret: f32,
}

/// What [`loss_rows`] needs besides the rows: the config's coefficients and the per-action
/// terms of the state-independent std.
struct LossConsts<'a> {
    na: usize,
    sde: bool,
    clip: f32,
    inv_b: f32,
    entropy_coef: f32,
    value_coef: f32,
    clip_value_loss: bool,
    /// `sum log s + na/2 log 2 pi`.
    log_norm: f32,
    inv_std: &'a [f32],
    inv_var: &'a [f32],
    /// `s^2`, `s_old^2` and `log(s / s_old)` (the KL's terms).
    var: &'a [f32],
    old_var: &'a [f32],
    log_std_ratio: &'a [f32],
}

/// A minibatch's rows, contiguous: actions, rollout means, rollout stds and current variances
/// (gSDE only, else empty) `[rows][na]`; the samples; the current means and values.
struct LossRows<'a> {
    actions: &'a [f32],
    old_mu: &'a [f32],
    old_std: &'a [f32],
    var: &'a [f32],
    samples: &'a [Sample],
    mu: &'a [f32],
    v: &'a [f32],
}

/// Where [`loss_rows`] writes: `d L / d mu`, `d L / d v` and gSDE's variance coefficients
/// (else empty).
struct LossOut<'a> {
    d_mu: &'a mut [f32],
    d_v: &'a mut [f32],
    coef: &'a mut [f32],
}

/// `s.split_at(k)`, or two empty halves of an empty slice.
fn cut<T>(s: &[T], k: usize) -> (&[T], &[T]) {
    s.split_at(k.min(s.len()))
}

fn cut_mut<T>(s: &mut [T], k: usize) -> (&mut [T], &mut [T]) {
    s.split_at_mut(k.min(s.len()))
}

impl<'a> LossRows<'a> {
    /// Rows `..k` and `k..`.
    fn split(self, k: usize, na: usize) -> (LossRows<'a>, LossRows<'a>) {
        let (a0, a1) = cut(self.actions, k * na);
        let (m0, m1) = cut(self.old_mu, k * na);
        let (s0, s1) = cut(self.old_std, k * na);
        let (w0, w1) = cut(self.var, k * na);
        let (p0, p1) = cut(self.samples, k);
        let (u0, u1) = cut(self.mu, k * na);
        let (v0, v1) = cut(self.v, k);
        let half = |actions, old_mu, old_std, var, samples, mu, v| LossRows {
            actions,
            old_mu,
            old_std,
            var,
            samples,
            mu,
            v,
        };
        (
            half(a0, m0, s0, w0, p0, u0, v0),
            half(a1, m1, s1, w1, p1, u1, v1),
        )
    }
}

impl<'a> LossOut<'a> {
    /// Rows `..k` and `k..`.
    fn split(self, k: usize, na: usize) -> (LossOut<'a>, LossOut<'a>) {
        let (d0, d1) = cut_mut(self.d_mu, k * na);
        let (v0, v1) = cut_mut(self.d_v, k);
        let (c0, c1) = cut_mut(self.coef, k * na);
        let half = |d_mu, d_v, coef| LossOut { d_mu, d_v, coef };
        (half(d0, v0, c0), half(d1, v1, c1))
    }
}

/// Sums of one half of a minibatch's loss terms.
#[derive(Clone, Copy, Debug, Default)]
struct LossSums {
    surrogate: f32,
    value_loss: f32,
    kl: f32,
    clipped: f32,
}

/// The clipped surrogate, the (clipped) value loss and the KL to the rollout's policy over
/// `rows`, and their gradients with respect to the means, the values and (without gSDE) the
/// log-std, written into `g_log_std`. Runs on two halves of a minibatch side by side.
fn loss_rows(k: &LossConsts, rows: LossRows, out: LossOut, g_log_std: &mut [f32]) -> LossSums {
    let (na, clip, inv_b) = (k.na, k.clip, k.inv_b);
    g_log_std.iter_mut().for_each(|g| *g = 0.0);
    let mut sums = LossSums::default();
    for (r, smp) in rows.samples.iter().enumerate() {
        let span = r * na..(r + 1) * na;
        let (a, mu, mo) = (
            &rows.actions[span.clone()],
            &rows.mu[span.clone()],
            &rows.old_mu[span.clone()],
        );
        // log pi(a|s) under the current parameters.
        let lp = if k.sde {
            let var = &rows.var[span.clone()];
            let mut lp = -0.5 * na as f32 * LOG_2PI;
            for j in 0..na {
                let d = a[j] - mu[j];
                lp -= 0.5 * (d * d / var[j] + var[j].ln());
            }
            lp
        } else {
            let mut quad = 0.0;
            for j in 0..na {
                let z = (a[j] - mu[j]) * k.inv_std[j];
                quad += z * z;
            }
            -0.5 * quad - k.log_norm
        };
        let ratio = (lp - smp.log_prob).exp();
        let adv = smp.advantage;
        // L = -min(r A, clip(r) A); the gradient flows only where r A is the min.
        let unclipped = ratio * adv;
        let clipped_r = ratio.clamp(1.0 - clip, 1.0 + clip) * adv;
        sums.surrogate += -unclipped.min(clipped_r);
        let active = unclipped <= clipped_r;
        if (ratio - 1.0).abs() > clip {
            sums.clipped += 1.0;
        }
        // dL/d lp = -A r (active) ; d lp / d mu_j = (a - mu) / s^2 ; d lp / d log s_j = z^2 - 1.
        let dlp = if active { -adv * ratio * inv_b } else { 0.0 };
        let d_mu = &mut out.d_mu[span.clone()];
        if k.sde {
            // coef = 2 dL/d var: d lp / d var = (d^2 / var - 1) / (2 var), and the entropy
            // bonus -c / mb * log(var) / 2 per row adds -c / (2 mb var).
            let entropy = k.entropy_coef * inv_b;
            let (var, coef) = (&rows.var[span.clone()], &mut out.coef[span.clone()]);
            for j in 0..na {
                let diff = a[j] - mu[j];
                d_mu[j] = dlp * diff / var[j];
                coef[j] = (dlp * (diff * diff / var[j] - 1.0) - entropy) / var[j];
            }
        } else {
            for j in 0..na {
                let diff = a[j] - mu[j];
                d_mu[j] = dlp * diff * k.inv_var[j];
                g_log_std[j] += dlp * (diff * diff * k.inv_var[j] - 1.0);
            }
        }
        // Value: max((v - R)^2, (v_old + clip(v - v_old) - R)^2), or plain (v - R)^2.
        let (v, vo, ret) = (rows.v[r], smp.value, smp.ret);
        let dv = (v - vo).clamp(-clip, clip);
        let vc = vo + dv;
        let l1 = (v - ret).powi(2);
        let l2 = if k.clip_value_loss {
            (vc - ret).powi(2)
        } else {
            0.0
        };
        sums.value_loss += l1.max(l2);
        let dloss = if l1 >= l2 {
            2.0 * (v - ret)
        } else if (v - vo).abs() < clip {
            2.0 * (vc - ret)
        } else {
            0.0
        };
        out.d_v[r] = k.value_coef * dloss * inv_b;
        // KL(old || new) of diagonal Gaussians with the rollout's means.
        if k.sde {
            let (so, var) = (&rows.old_std[span.clone()], &rows.var[span]);
            for j in 0..na {
                let (vo, vn) = (so[j] * so[j], var[j]);
                sums.kl += 0.5 * (vn / vo).ln() + (vo + (mo[j] - mu[j]).powi(2)) / (2.0 * vn) - 0.5;
            }
        } else {
            // rsl_rl's form, term by term: at the rollout's own parameters every term is
            // exactly 0 (a sum of the means' part apart would leave rounding, and the
            // adaptive learning rate reads `kl > 0`).
            for j in 0..na {
                let d2 = (mo[j] - mu[j]).powi(2);
                sums.kl += k.log_std_ratio[j] + (k.old_var[j] + d2) / (2.0 * k.var[j]) - 0.5;
            }
        }
    }
    sums
}

/// gSDE: `s_ij^2 / h` of every entry of the log-std matrix `[h][actions]`, into `std2`.
fn sde_scaled_var(log_std: &[f32], h: usize, std2: &mut [f32]) {
    let inv_h = 1.0 / h as f32;
    for (s2, l) in std2.iter_mut().zip(log_std) {
        *s2 = (2.0 * l).exp() * inv_h;
    }
}

/// gSDE: every row's action variances `var[r][j] = sum_i u_ri^2 s_ij^2 / h` (the variance of
/// `theta^T u / sqrt(h)` over `theta`'s draws) for the features `z` (`[rows][h]`) scaled to
/// unit RMS, `u = z / rms(z)`, keeping `u^2` in `feat2` for the gradient
/// ([`sde_log_std_grad`]). The scaling makes each variance a weighted mean of its column's
/// `s_ij^2`: unscaled, the std grew with the features' size, which every step of the mean's
/// training moves, and the KL of those std changes held the adaptive learning rate at its
/// floor (KYON: KL 0.025 at lr 1e-5, the std rising from 1.0 to 1.8 in 40 iterations).
fn sde_variance(
    z: &[f32],
    std2: &[f32],
    rows: usize,
    h: usize,
    na: usize,
    feat2: &mut [f32],
    var: &mut [f32],
) {
    let feat2 = &mut feat2[..rows * h];
    for (f, x) in feat2.chunks_exact_mut(h).zip(z[..rows * h].chunks_exact(h)) {
        let inv_ms = 1.0 / sde_mean_square(x);
        f.iter_mut().zip(x).for_each(|(f, x)| *f = x * x * inv_ms);
    }
    let var = &mut var[..rows * na];
    matmul(
        rows,
        na,
        h,
        var,
        false,
        feat2,
        (h as isize, 1),
        std2,
        (na as isize, 1),
    );
}

/// gSDE: the mean square of one row of features, kept off zero.
#[inline]
fn sde_mean_square(z: &[f32]) -> f32 {
    (z.iter().map(|x| x * x).sum::<f32>() / z.len() as f32).max(1e-12)
}

/// gSDE: `d L / d log s_ij` into `grad` (`[h][actions]`) from each row's `coef[r][j] =
/// 2 dL/d var_rj` and the scaled squared features `u^2` in `feat2` ([`sde_variance`]):
/// `d var_rj / d log s_ij = 2 u_ri^2 s_ij^2 / h`, so the gradient is
/// `(s_ij^2 / h) sum_r u_ri^2 coef_rj`.
fn sde_log_std_grad(
    feat2: &[f32],
    coef: &[f32],
    std2: &[f32],
    rows: usize,
    h: usize,
    na: usize,
    grad: &mut [f32],
) {
    matmul(
        h,
        na,
        rows,
        grad,
        false,
        &feat2[..rows * h],
        (1, h as isize),
        &coef[..rows * na],
        (na as isize, 1),
    );
    grad.iter_mut().zip(std2).for_each(|(g, s2)| *g *= s2);
}

impl Ppo {
    /// A fresh agent for `env`'s sizes.
    pub fn new(
        cfg: PpoConfig,
        n_envs: usize,
        n_obs: usize,
        n_critic: usize,
        n_act: usize,
        seed: u64,
    ) -> Ppo {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sizes = |input: usize, hidden: &[usize], out: usize| {
            let mut s = vec![input];
            s.extend_from_slice(hidden);
            s.push(out);
            s
        };
        let actor = Mlp::new(
            &sizes(n_obs, &cfg.actor_hidden, n_act),
            cfg.activation,
            0.01,
            &mut rng,
        );
        let critic = Mlp::new(
            &sizes(n_critic, &cfg.critic_hidden, 1),
            cfg.activation,
            1.0,
            &mut rng,
        );
        let sde_h = match cfg.actor_hidden.last() {
            Some(&h) if cfg.sde => h,
            _ => 0,
        };
        let log_std = vec![cfg.init_std.ln(); n_act * sde_h.max(1)];
        let total = cfg.num_steps * n_envs;
        let mb = total / cfg.minibatches.max(1);
        let sde_rows = if sde_h > 0 { n_envs.max(mb) } else { 0 };
        let storage = Storage {
            obs: vec![0.0; total * n_obs],
            critic_obs: vec![0.0; total * n_critic],
            actions: vec![0.0; total * n_act],
            mu: vec![0.0; total * n_act],
            std: vec![0.0; if sde_h > 0 { total * n_act } else { 0 }],
            log_prob: vec![0.0; total],
            values: vec![0.0; total],
            rewards: vec![0.0; total],
            dones: vec![0.0; total],
            returns: vec![0.0; total],
            advantages: vec![0.0; total],
            step: 0,
        };
        let actor_rows = cfg.actor_rows(mb);
        let batch = Batch {
            obs: vec![0.0; actor_rows * n_obs],
            next: vec![0; mb],
            prev: vec![0; mb],
            has_next: vec![0.0; mb],
            critic_obs: vec![0.0; mb * n_critic],
            d_mu: vec![0.0; actor_rows * n_act],
            d_v: vec![0.0; mb],
            index: (0..total).collect(),
            actions: vec![0.0; mb * n_act],
            old_mu: vec![0.0; mb * n_act],
            old_std_rows: vec![0.0; if sde_h > 0 { mb * n_act } else { 0 }],
            samples: vec![Sample::default(); mb],
            std: vec![0.0; n_act],
            inv_std: vec![0.0; n_act],
            inv_var: vec![0.0; n_act],
            std_var: vec![0.0; n_act],
            old_var: vec![0.0; n_act],
            log_std_ratio: vec![0.0; n_act],
            g_log_std: [vec![0.0; n_act], vec![0.0; n_act]],
            feat2: vec![0.0; sde_rows * sde_h],
            var: vec![0.0; sde_rows * n_act],
            coef: vec![0.0; sde_rows * n_act],
            std2: vec![0.0; sde_h * n_act],
        };
        Ppo {
            opt: [
                Adam::new(actor.params.len()),
                Adam::new(critic.params.len()),
                Adam::new(log_std.len()),
            ],
            grads: [
                vec![0.0; actor.params.len()],
                vec![0.0; critic.params.len()],
                vec![0.0; log_std.len()],
            ],
            actor_cache: actor.cache(n_envs),
            critic_cache: critic.cache(n_envs),
            mb_actor: actor.cache(actor_rows),
            mb_critic: critic.cache(mb),
            lr: cfg.learning_rate,
            obs_norm: cfg.obs_normalization.then(|| Normalizer::new(n_obs)),
            critic_norm: cfg.obs_normalization.then(|| Normalizer::new(n_critic)),
            value_norm: cfg.value_normalization.then(|| Normalizer::new(1)),
            norm_obs: vec![0.0; n_envs * n_obs],
            norm_critic: vec![0.0; n_envs * n_critic],
            rollout_log_std: log_std.clone(),
            cfg,
            actor,
            critic,
            log_std,
            critic_only: false,
            rng,
            n_envs,
            n_obs,
            n_critic,
            n_act,
            storage,
            batch,
            sde_h,
            sde_theta: vec![0.0; n_envs * sde_h * n_act],
        }
    }

    /// Whether every parameter of the actor, the critic and the log-std is finite (a
    /// diverged update makes them NaN, and a NaN policy must not be saved over a good one).
    pub fn is_finite(&self) -> bool {
        // Everything a checkpoint holds: loading refuses a non-finite tensor.
        let nets = [&self.actor.params, &self.critic.params, &self.log_std];
        let adam = self.opt.iter().flat_map(|o| [&o.m, &o.v]);
        let norms = [&self.obs_norm, &self.critic_norm, &self.value_norm];
        nets.into_iter()
            .chain(adam)
            .all(|p| p.iter().all(|x| x.is_finite()))
            && norms
                .iter()
                .flat_map(|n| n.iter())
                .all(|n| n.count.is_finite() && n.mean.iter().chain(&n.var).all(|x| x.is_finite()))
    }

    /// A fresh agent sized for `env`.
    pub fn for_env(cfg: PpoConfig, env: &impl VecEnv, seed: u64) -> Ppo {
        let (n, obs, critic, act) = (
            env.num_envs(),
            env.num_obs(),
            env.num_critic_obs(),
            env.num_actions(),
        );
        Ppo::new(cfg, n, obs, critic, act, seed)
    }

    /// With a std schedule (`std_decay_iterations` > 0), sets every action dimension's std
    /// to its value at `iteration`: `init_std * (final_std / init_std)^(iteration / N)`,
    /// `final_std` from N on. Without one, does nothing (the std is learned).
    pub fn schedule_std(&mut self, iteration: usize) {
        let n = self.cfg.std_decay_iterations;
        if n == 0 {
            return;
        }
        let frac = (iteration as f64 / n as f64).min(1.0);
        let (a, b) = (
            (self.cfg.init_std as f64).ln(),
            (self.cfg.final_std as f64).ln(),
        );
        self.log_std.fill((a + frac * (b - a)) as f32);
    }

    /// Deterministic action (the mean) for `obs` (`[n][num_obs]`), into `out`.
    pub fn act_mean(&mut self, obs: &[f32], n: usize, out: &mut [f32]) {
        let obs = normalized(&self.obs_norm, obs, n, &mut self.norm_obs);
        if self.actor_cache.capacity() < n {
            self.actor_cache = self.actor.cache(n);
        }
        self.actor.forward(obs, n, &mut self.actor_cache);
        out[..n * self.n_act].copy_from_slice(self.actor.output(&self.actor_cache, n));
    }

    /// Samples actions for the current observations and stores the transition's first half.
    pub fn act(&mut self, obs: &[f32], critic_obs: &[f32], actions: &mut [f32]) {
        let (n, na) = (self.n_envs, self.n_act);
        let t = self.storage.step;
        assert!(
            t < self.cfg.num_steps,
            "rollout storage full: call returns() and update()"
        );
        // Each normaliser takes in the step and then applies itself, the two side by side
        // (both exist or neither: `ppo.obs_normalization` makes them).
        let merged = |norm: &mut Option<Normalizer>, x, buf| {
            if let Some(nm) = norm {
                nm.update(x, n);
            }
            normalized(norm, x, n, buf)
        };
        let (obs, critic_obs) = rayon::join(
            || merged(&mut self.obs_norm, obs, &mut self.norm_obs),
            || merged(&mut self.critic_norm, critic_obs, &mut self.norm_critic),
        );
        // The two networks side by side, one per core (see `mlp::serial`).
        let (actor, critic) = (&self.actor, &self.critic);
        let (ca, cc) = (&mut self.actor_cache, &mut self.critic_cache);
        rayon::join(
            || serial(|| actor.forward(obs, n, ca)),
            || serial(|| critic.forward(critic_obs, n, cc)),
        );
        let mu = self.actor.output(&self.actor_cache, n);
        let v = self.critic.output(&self.critic_cache, n);
        if t == 0 {
            self.rollout_log_std.copy_from_slice(&self.log_std);
        }
        let s = &mut self.storage;
        if self.sde_h > 0 {
            let h = self.sde_h;
            let every = self.cfg.sde_sample_steps;
            // `is_multiple_of(0)` holds at step 0 alone: one draw per rollout.
            if t.is_multiple_of(every) {
                let stds = self.log_std.iter().cycle();
                for (th, l) in self.sde_theta.iter_mut().zip(stds) {
                    let xi: f32 = StandardNormal.sample(&mut self.rng);
                    *th = l.exp() * xi;
                }
            }
            let z = self.actor.features(&self.actor_cache, n);
            let b = &mut self.batch;
            if t == 0 {
                // The log-std holds through a rollout (the update changes it, and uses
                // `std2` itself), so its variances are set once per rollout.
                sde_scaled_var(&self.log_std, h, &mut b.std2);
            }
            sde_variance(z, &b.std2, n, h, na, &mut b.feat2, &mut b.var);
            for e in 0..n {
                // eps = theta^T u / sqrt(h), u = z / rms(z), built in the action row.
                let a = &mut actions[e * na..(e + 1) * na];
                a.fill(0.0);
                let theta = &self.sde_theta[e * h * na..(e + 1) * h * na];
                let ze = &z[e * h..(e + 1) * h];
                for (zi, row) in ze.iter().zip(theta.chunks_exact(na)) {
                    a.iter_mut().zip(row).for_each(|(a, th)| *a += zi * th);
                }
                let scale = 1.0 / (h as f32 * sde_mean_square(ze)).sqrt();
                let i = t * n + e;
                let mut lp = -0.5 * na as f32 * LOG_2PI;
                for j in 0..na {
                    let eps = a[j] * scale;
                    let var = b.var[e * na + j];
                    a[j] = mu[e * na + j] + eps;
                    lp -= 0.5 * (eps * eps / var + var.ln());
                    s.std[i * na + j] = var.sqrt();
                }
                s.log_prob[i] = lp;
                s.values[i] = denormalize(&self.value_norm, v[e]);
            }
        } else {
            for (sd, l) in self.batch.std.iter_mut().zip(&self.log_std) {
                *sd = l.exp();
            }
            let std = &self.batch.std;
            let log_norm: f32 = self.log_std.iter().sum::<f32>() + 0.5 * na as f32 * LOG_2PI;
            for e in 0..n {
                let mut lp = 0.0;
                for j in 0..na {
                    let eps: f32 = StandardNormal.sample(&mut self.rng);
                    let a = mu[e * na + j] + std[j] * eps;
                    actions[e * na + j] = a;
                    lp -= 0.5 * eps * eps;
                }
                let i = t * n + e;
                s.log_prob[i] = lp - log_norm;
                s.values[i] = denormalize(&self.value_norm, v[e]);
            }
        }
        s.obs[t * n * self.n_obs..(t + 1) * n * self.n_obs].copy_from_slice(obs);
        s.critic_obs[t * n * self.n_critic..(t + 1) * n * self.n_critic]
            .copy_from_slice(critic_obs);
        s.actions[t * n * na..(t + 1) * n * na].copy_from_slice(&actions[..n * na]);
        s.mu[t * n * na..(t + 1) * n * na].copy_from_slice(mu);
    }

    /// Stores the step's rewards and episode ends. Every end here is a timeout, so its
    /// reward gets `gamma V(s)` added (rsl_rl's bootstrap with the value of the state the
    /// action was taken in).
    pub fn record(&mut self, rewards: &[f32], dones: &[bool]) {
        let n = self.n_envs;
        let t = self.storage.step;
        let s = &mut self.storage;
        for e in 0..n {
            let i = t * n + e;
            let timeout = if dones[e] { 1.0 } else { 0.0 };
            s.rewards[i] = rewards[e] + self.cfg.gamma * s.values[i] * timeout;
            s.dones[i] = timeout;
        }
        s.step += 1;
    }

    /// GAE over the full rollout, bootstrapped with `V(last critic obs)`; advantages are
    /// normalised over the batch.
    pub fn returns(&mut self, last_critic_obs: &[f32]) {
        let n = self.n_envs;
        let last_critic_obs =
            normalized(&self.critic_norm, last_critic_obs, n, &mut self.norm_critic);
        self.critic
            .forward(last_critic_obs, n, &mut self.critic_cache);
        let last: Vec<f32> = self
            .critic
            .output(&self.critic_cache, n)
            .iter()
            .map(|v| denormalize(&self.value_norm, *v))
            .collect();
        let (g, lam) = (self.cfg.gamma, self.cfg.lambda);
        let s = &mut self.storage;
        let steps = s.step;
        for e in 0..n {
            let mut adv = 0.0;
            for t in (0..steps).rev() {
                let i = t * n + e;
                let next_v = if t + 1 == steps {
                    last[e]
                } else {
                    s.values[i + n]
                };
                let live = 1.0 - s.dones[i];
                // delta_t = r_t + gamma V(s_t+1) (1 - done_t) - V(s_t)
                let delta = s.rewards[i] + g * next_v * live - s.values[i];
                // A_t = delta_t + gamma lambda (1 - done_t) A_t+1
                adv = delta + g * lam * live * adv;
                s.advantages[i] = adv;
                s.returns[i] = adv + s.values[i];
            }
        }
        let total = steps * n;
        if let Some(nm) = &mut self.value_norm {
            nm.update(&s.returns[..total], total);
        }
        let mean = s.advantages[..total].iter().sum::<f32>() / total as f32;
        let var = s.advantages[..total]
            .iter()
            .map(|a| (a - mean) * (a - mean))
            .sum::<f32>()
            / total as f32;
        let inv = 1.0 / (var.sqrt() + 1e-8);
        s.advantages[..total]
            .iter_mut()
            .for_each(|a| *a = (*a - mean) * inv);
    }

    /// Starts the actor from a trained policy: its weights and, when both normalise, its
    /// observation statistics, weighted as `samples` observations against those to come.
    /// The critic, the log-std (`init_std`) and the optimiser stay fresh. Errors say what
    /// does not match.
    pub fn init_actor(&mut self, policy: &Policy, samples: f64) -> Result<(), String> {
        if policy.actor.sizes != self.actor.sizes {
            return Err(format!(
                "actor layers {:?}, but this run's are {:?} (observation, ppo.actor_hidden, actions)",
                policy.actor.sizes, self.actor.sizes
            ));
        }
        if policy.actor.activation != self.actor.activation {
            return Err(format!(
                "activation {:?}, but this run's ppo.activation is {:?}",
                policy.actor.activation, self.actor.activation
            ));
        }
        match (&mut self.obs_norm, policy.obs_mean.is_empty()) {
            (Some(norm), false) => {
                *norm = Normalizer::from_affine(&policy.obs_mean, &policy.obs_inv_std, samples)
            }
            (None, true) => {}
            (Some(_), true) => {
                return Err(
                    "no observation normaliser, but this run's ppo.obs_normalization is true"
                        .into(),
                )
            }
            (None, false) => {
                return Err(
                    "an observation normaliser, but this run's ppo.obs_normalization is false"
                        .into(),
                )
            }
        }
        self.actor.params.copy_from_slice(&policy.actor.params);
        Ok(())
    }

    /// `epochs` passes of `minibatches` clipped-PPO steps over the stored rollout; empties the
    /// storage.
    pub fn update(&mut self) -> UpdateStats {
        let (n_obs, n_critic, na) = (self.n_obs, self.n_critic, self.n_act);
        let total = self.storage.step * self.n_envs;
        let mb = total / self.cfg.minibatches.max(1);
        let mut stats = UpdateStats::default();
        let mut count = 0.0f32;
        let (n_envs, coef) = (self.n_envs, self.cfg.smoothness_coef);
        let (smooth, order) = (coef > 0.0, self.cfg.smoothness_order.clamp(1, 2));
        let actor_rows = self.cfg.actor_rows(mb);
        if self.batch.obs.len() < actor_rows * n_obs {
            // The loss was switched on after this agent was made (its buffers are sized by
            // the config it was made with).
            self.batch.obs.resize(actor_rows * n_obs, 0.0);
            self.batch.d_mu.resize(actor_rows * na, 0.0);
            self.mb_actor = self.actor.cache(actor_rows);
        }
        for _ in 0..self.cfg.epochs {
            let index = &mut self.batch.index[..total];
            index.iter_mut().enumerate().for_each(|(k, i)| *i = k);
            index.shuffle(&mut self.rng);
            for m in 0..self.cfg.minibatches {
                let ids = &self.batch.index[m * mb..(m + 1) * mb];
                let s = &self.storage;
                gather_rows(&mut self.batch.obs, &s.obs, ids, n_obs);
                gather_rows(&mut self.batch.critic_obs, &s.critic_obs, ids, n_critic);
                gather_rows(&mut self.batch.actions, &s.actions, ids, na);
                gather_rows(&mut self.batch.old_mu, &s.mu, ids, na);
                if self.sde_h > 0 {
                    gather_rows(&mut self.batch.old_std_rows, &s.std, ids, na);
                }
                let value_norm = &self.value_norm;
                let samples = self.batch.samples[..mb].par_chunks_mut(GATHER_ROWS);
                samples
                    .zip(ids.par_chunks(GATHER_ROWS))
                    .for_each(|(d, ids)| {
                        for (d, &i) in d.iter_mut().zip(ids) {
                            *d = Sample {
                                log_prob: s.log_prob[i],
                                advantage: s.advantages[i],
                                value: normalize(value_norm, s.values[i]),
                                ret: normalize(value_norm, s.returns[i]),
                            };
                        }
                    });
                if smooth {
                    // A sample's successor is the same env's next step, unless its episode
                    // ended there (the next observation is a new fall's) or the rollout did;
                    // its predecessor the step before, unless that one ended an episode.
                    for (k, &i) in ids.iter().enumerate() {
                        let next = i + n_envs < total && s.dones[i] == 0.0;
                        let prev = i >= n_envs && s.dones[i.saturating_sub(n_envs)] == 0.0;
                        let has = next && (order == 1 || prev);
                        self.batch.next[k] = if has { i + n_envs } else { i };
                        self.batch.prev[k] = if has && order == 2 { i - n_envs } else { i };
                        self.batch.has_next[k] = if has { 1.0 } else { 0.0 };
                    }
                    let next = &self.batch.next[..mb];
                    gather_rows(&mut self.batch.obs[mb * n_obs..], &s.obs, next, n_obs);
                    if order == 2 {
                        let prev = &self.batch.prev[..mb];
                        let rows = &mut self.batch.obs[2 * mb * n_obs..];
                        gather_rows(rows, &s.obs, prev, n_obs);
                    }
                }
                // The two networks side by side, one per core (see `mlp::serial`).
                let (actor, critic) = (&self.actor, &self.critic);
                let (ca, cc) = (&mut self.mb_actor, &mut self.mb_critic);
                let (xa, xc) = (&self.batch.obs, &self.batch.critic_obs);
                rayon::join(
                    || serial(|| actor.forward(xa, actor_rows, ca)),
                    || serial(|| critic.forward(xc, mb, cc)),
                );
                let mu = self.actor.output(&self.mb_actor, actor_rows);
                let v = self.critic.output(&self.mb_critic, mb);
                let (sde, h) = (self.sde_h > 0, self.sde_h);
                if sde {
                    let z = self.actor.features(&self.mb_actor, actor_rows);
                    let std2 = &mut self.batch.std2;
                    sde_scaled_var(&self.log_std, h, std2);
                    let (feat2, var) = (&mut self.batch.feat2, &mut self.batch.var);
                    sde_variance(z, &self.batch.std2, mb, h, na, feat2, var);
                }
                self.grads
                    .iter_mut()
                    .for_each(|g| g.iter_mut().for_each(|x| *x = 0.0));
                // Per action (the std is state-independent without gSDE).
                let log_norm: f32 = self.log_std.iter().sum::<f32>() + 0.5 * na as f32 * LOG_2PI;
                for j in 0..na {
                    let (now, then) = (self.log_std[j].exp(), self.rollout_log_std[j].exp());
                    let b = &mut self.batch;
                    (b.inv_std[j], b.inv_var[j]) = (1.0 / now, 1.0 / (now * now));
                    (b.std_var[j], b.old_var[j]) = (now * now, then * then);
                    b.log_std_ratio[j] = (now / then).ln();
                }
                let b = &mut self.batch;
                let consts = LossConsts {
                    na,
                    sde,
                    clip: self.cfg.clip,
                    inv_b: 1.0 / mb as f32,
                    entropy_coef: self.cfg.entropy_coef,
                    value_coef: self.cfg.value_coef,
                    clip_value_loss: self.cfg.clip_value_loss,
                    log_norm,
                    inv_std: &b.inv_std,
                    inv_var: &b.inv_var,
                    var: &b.std_var,
                    old_var: &b.old_var,
                    log_std_ratio: &b.log_std_ratio,
                };
                let rows = LossRows {
                    actions: &b.actions[..mb * na],
                    old_mu: &b.old_mu[..mb * na],
                    old_std: &b.old_std_rows[..if sde { mb * na } else { 0 }],
                    var: &b.var[..if sde { mb * na } else { 0 }],
                    samples: &b.samples[..mb],
                    mu: &mu[..mb * na],
                    v,
                };
                let [g0, g1] = &mut b.g_log_std;
                let out = LossOut {
                    d_mu: &mut b.d_mu[..mb * na],
                    d_v: &mut b.d_v[..mb],
                    coef: &mut b.coef[..if sde { mb * na } else { 0 }],
                };
                // Two fixed halves, whatever the thread count, so the sums keep their bits.
                let (rows0, rows1) = rows.split(mb / 2, na);
                let (out0, out1) = out.split(mb / 2, na);
                let (s0, s1) = rayon::join(
                    || loss_rows(&consts, rows0, out0, g0),
                    || loss_rows(&consts, rows1, out1, g1),
                );
                if !sde {
                    let g = self.grads[2].iter_mut().zip(g0.iter().zip(g1.iter()));
                    g.for_each(|(g, (a, b))| *g += a + b);
                }
                let (surr_sum, vl_sum, kl_sum, clipped) = (
                    s0.surrogate + s1.surrogate,
                    s0.value_loss + s1.value_loss,
                    s0.kl + s1.kl,
                    s0.clipped + s1.clipped,
                );
                let inv_b = 1.0 / mb as f32;
                if smooth && order == 1 {
                    // L_s = coef / mb * sum over pairs |mu - mu_next|^2, on both ends of a pair.
                    let (d_now, d_next) = self.batch.d_mu[..2 * mb * na].split_at_mut(mb * na);
                    let (now, next) = mu.split_at(mb * na);
                    let (mut sum, mut pairs) = (0.0f32, 0.0f32);
                    let scale = 2.0 * coef * inv_b;
                    for r in 0..mb {
                        let has = self.batch.has_next[r];
                        pairs += has;
                        for j in r * na..(r + 1) * na {
                            let d = has * (now[j] - next[j]);
                            sum += d * d;
                            d_now[j] += scale * d;
                            d_next[j] = -scale * d;
                        }
                    }
                    stats.smoothness += sum / pairs.max(1.0);
                } else if smooth {
                    // L_s = coef / mb * sum over triples |mu_prev - 2 mu + mu_next|^2.
                    let (d_now, rest) = self.batch.d_mu[..3 * mb * na].split_at_mut(mb * na);
                    let (d_next, d_prev) = rest.split_at_mut(mb * na);
                    let (now, rest) = mu.split_at(mb * na);
                    let (next, prev) = rest.split_at(mb * na);
                    let (mut sum, mut triples) = (0.0f32, 0.0f32);
                    let scale = 2.0 * coef * inv_b;
                    for r in 0..mb {
                        let has = self.batch.has_next[r];
                        triples += has;
                        for j in r * na..(r + 1) * na {
                            let d = has * (prev[j] - 2.0 * now[j] + next[j]);
                            sum += d * d;
                            d_now[j] -= 2.0 * scale * d;
                            d_next[j] = scale * d;
                            d_prev[j] = scale * d;
                        }
                    }
                    stats.smoothness += sum / triples.max(1.0);
                }
                if sde {
                    let (feat2, coef) = (&self.batch.feat2, &self.batch.coef);
                    let grad = &mut self.grads[2];
                    sde_log_std_grad(feat2, coef, &self.batch.std2, mb, h, na, grad);
                } else {
                    // Entropy bonus: H = sum log s + const, so d(-c H)/d log s = -c.
                    for g in self.grads[2].iter_mut() {
                        *g -= self.cfg.entropy_coef;
                    }
                }
                let d_mu = &self.batch.d_mu[..actor_rows * na];
                let d_v = &self.batch.d_v[..mb];
                let (xa, xc) = (&self.batch.obs, &self.batch.critic_obs);
                let (ca, cc) = (&mut self.mb_actor, &mut self.mb_critic);
                let [ga, gc, _] = &mut self.grads;
                rayon::join(
                    || serial(|| actor.backward(xa, actor_rows, ca, d_mu, ga)),
                    || serial(|| critic.backward(xc, mb, cc, d_v, gc)),
                );
                // Gradient-norm clip, the policy (actor and log-std) and the critic apart: with
                // returns in the hundreds the value loss's gradient would otherwise set the
                // common scale and starve the policy (rsl_rl clips both together).
                let [ga, gc, gs] = &mut self.grads;
                let policy_norm = ga
                    .iter()
                    .chain(gs.iter())
                    .map(|x| x * x)
                    .sum::<f32>()
                    .sqrt();
                if policy_norm > self.cfg.max_grad_norm {
                    let s = self.cfg.max_grad_norm / policy_norm;
                    ga.iter_mut().chain(gs.iter_mut()).for_each(|x| *x *= s);
                }
                let critic_norm = gc.iter().map(|x| x * x).sum::<f32>().sqrt();
                if critic_norm > self.cfg.max_grad_norm {
                    let s = self.cfg.max_grad_norm / critic_norm;
                    gc.iter_mut().for_each(|x| *x *= s);
                }
                // Adaptive learning rate (rsl_rl): /1.5 above 2x the KL target, x1.5 below half.
                let kl = kl_sum / mb as f32;
                if self.cfg.adaptive_lr && !self.critic_only {
                    if kl > 2.0 * self.cfg.desired_kl {
                        self.lr = (self.lr / 1.5).max(1e-5);
                    } else if kl < 0.5 * self.cfg.desired_kl && kl > 0.0 {
                        self.lr = (self.lr * 1.5).min(1e-2);
                    }
                }
                let lr = self.lr;
                if !self.critic_only {
                    self.opt[0].step(&mut self.actor.params, &self.grads[0], lr);
                    // A scheduled std is not stepped. Its gradient still counts in the clip
                    // norm above, so that the schedule changes the std and nothing else.
                    if self.cfg.std_decay_iterations == 0 {
                        self.opt[2].step(&mut self.log_std, &self.grads[2], lr);
                    }
                }
                self.opt[1].step(&mut self.critic.params, &self.grads[1], lr);
                stats.surrogate += surr_sum * inv_b;
                stats.value_loss += vl_sum * inv_b;
                stats.clip_fraction += clipped * inv_b;
                stats.kl = kl;
                count += 1.0;
            }
        }
        stats.surrogate /= count;
        stats.value_loss /= count;
        stats.clip_fraction /= count;
        stats.smoothness = if smooth {
            stats.smoothness / count
        } else {
            f32::NAN
        };
        stats.lr = self.lr;
        if self.sde_h > 0 {
            // The rollout's stds: with gSDE they depend on the state.
            let std = &self.storage.std[..total * na];
            let log_sum: f64 = std.iter().map(|s| s.ln() as f64).sum();
            stats.entropy = (log_sum / total as f64) as f32 + na as f32 * (0.5 + 0.5 * LOG_2PI);
            stats.action_std =
                (std.iter().map(|&s| s as f64).sum::<f64>() / std.len() as f64) as f32;
        } else {
            stats.entropy = self.log_std.iter().map(|l| l + 0.5 + 0.5 * LOG_2PI).sum();
            stats.action_std = self.log_std.iter().map(|l| l.exp()).sum::<f32>() / na as f32;
        }
        self.storage.step = 0;
        stats
    }

    /// One iteration: `num_steps` environment steps with sampled actions, then the update.
    /// `after_step` sees the environment after each step (for logging). Returns the update's
    /// statistics and the mean reward per step.
    pub fn iteration<E: VecEnv>(
        &mut self,
        env: &mut E,
        actions: &mut Vec<f32>,
        mut after_step: impl FnMut(&E),
    ) -> (UpdateStats, f32) {
        actions.resize(self.n_envs * self.n_act, 0.0);
        let mut reward_sum = 0.0f64;
        for _ in 0..self.cfg.num_steps {
            self.act(env.obs(), env.critic_obs(), actions);
            let len = self.n_envs * self.n_act;
            let t = self.storage.step;
            let means = &self.storage.mu[t * len..(t + 1) * len];
            let (r, d) = env.step_observing(actions, means);
            reward_sum += r.iter().map(|x| *x as f64).sum::<f64>();
            self.record(r, d);
            after_step(env);
        }
        self.returns(env.critic_obs());
        let stats = self.update();
        (
            stats,
            (reward_sum / (self.cfg.num_steps * self.n_envs) as f64) as f32,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// A config file shows the settings as written, and reads back to the same bits.
    #[test]
    fn f32_settings_are_written_as_their_shortest_decimal() {
        let cfg = PpoConfig {
            learning_rate: 3e-4,
            ..PpoConfig::default()
        };
        let text = toml::to_string(&cfg).unwrap();
        assert!(text.contains("gamma = 0.99\n"), "{text}");
        assert!(text.contains("learning_rate = 0.0003\n"), "{text}");
        let back: PpoConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, cfg);
    }

    /// The gSDE log-std gradient against central differences of the loss it is the gradient
    /// of: `sum_r w_r lp_r - c / rows * sum_rj log(var_rj) / 2`, the surrogate's and the
    /// entropy bonus's dependence on the std.
    #[test]
    fn the_sde_log_std_gradient_matches_finite_differences() {
        let (rows, h, na, c) = (6, 5, 3, 0.3f32);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut draw = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..n).map(|_| rng.random_range(lo..hi)).collect()
        };
        let (z, diff, w) = (
            draw(rows * h, -1.0, 2.0),
            draw(rows * na, -1.5, 1.5),
            draw(rows, -1.0, 1.0),
        );
        let log_std = draw(h * na, -1.0, 0.5);
        let loss = |log_std: &[f32]| -> f64 {
            let (mut std2, mut feat2, mut var) =
                (vec![0.0; h * na], vec![0.0; rows * h], vec![0.0; rows * na]);
            sde_scaled_var(log_std, h, &mut std2);
            sde_variance(&z, &std2, rows, h, na, &mut feat2, &mut var);
            let mut l = 0.0f64;
            for r in 0..rows {
                for j in 0..na {
                    let (d, v) = (diff[r * na + j] as f64, var[r * na + j] as f64);
                    l += w[r] as f64 * -0.5 * (d * d / v + v.ln());
                    l -= c as f64 / rows as f64 * 0.5 * v.ln();
                }
            }
            l
        };
        let (mut std2, mut feat2, mut var) =
            (vec![0.0; h * na], vec![0.0; rows * h], vec![0.0; rows * na]);
        sde_scaled_var(&log_std, h, &mut std2);
        sde_variance(&z, &std2, rows, h, na, &mut feat2, &mut var);
        let mut coef = vec![0.0; rows * na];
        for r in 0..rows {
            for j in 0..na {
                let (d, v) = (diff[r * na + j], var[r * na + j]);
                coef[r * na + j] = (w[r] * (d * d / v - 1.0) - c / rows as f32) / v;
            }
        }
        let mut grad = vec![0.0; h * na];
        sde_log_std_grad(&feat2, &coef, &std2, rows, h, na, &mut grad);
        let eps = 1e-2;
        let scale = grad.iter().fold(0.0f32, |m, g| m.max(g.abs()));
        for k in 0..h * na {
            let (mut up, mut down) = (log_std.clone(), log_std.clone());
            up[k] += eps;
            down[k] -= eps;
            let fd = ((loss(&up) - loss(&down)) / (2.0 * eps as f64)) as f32;
            assert!(
                (fd - grad[k]).abs() < 2e-3 * scale.max(1.0),
                "entry {k}: analytic {}, finite differences {fd}",
                grad[k]
            );
        }
    }
}
