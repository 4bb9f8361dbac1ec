//! PPO on a small control task in our simulator: a torque-limited pendulum that must hold
//! itself horizontal from random starts.
#![allow(clippy::needless_range_loop)]

use glam::{DMat3, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uprise_learn::ppo::{Ppo, PpoConfig};
use uprise_learn::VecEnv;
use uprise_sim::model::{Actuator, BodySpec, DofProps, JointKind, Model, Options, WORLD};
use uprise_sim::spatial::RigidInertia;
use uprise_sim::{step, Data, Plane};

const TARGET: f64 = std::f64::consts::FRAC_PI_2;
const EPISODE: usize = 100;

struct Pendulum {
    model: Model,
    data: Vec<Data>,
    steps: Vec<usize>,
    rng: ChaCha8Rng,
    obs: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
}

impl Pendulum {
    fn new(n: usize, seed: u64) -> Pendulum {
        let base = BodySpec {
            name: "base".into(),
            parent: WORLD,
            joint: JointKind::Fixed,
            joint_name: "base".into(),
            pos: DVec3::ZERO,
            rot: DMat3::IDENTITY,
            inertia: RigidInertia::default(),
            dof: DofProps::default(),
        };
        let i = DMat3::from_diagonal(DVec3::splat(1e-3));
        let bob = BodySpec {
            name: "bob".into(),
            parent: 0,
            joint: JointKind::Revolute { axis: DVec3::Y },
            joint_name: "hinge".into(),
            pos: DVec3::ZERO,
            rot: DMat3::IDENTITY,
            inertia: RigidInertia::from_com(1.0, DVec3::new(0.0, 0.0, -0.5), i),
            dof: DofProps {
                effort: 6.0,
                damping: 0.05,
                ..DofProps::default()
            },
        };
        let mut model = Model::new(vec![base, bob], vec![], Options::default());
        model.dof_actuator[0] = Actuator::Torque;
        let data = (0..n).map(|_| Data::new(&model)).collect();
        Pendulum {
            model,
            data,
            steps: vec![0; n],
            rng: ChaCha8Rng::seed_from_u64(seed),
            obs: vec![0.0; n * 3],
            rewards: vec![0.0; n],
            dones: vec![false; n],
        }
    }

    fn start(&mut self, k: usize) {
        let d = &mut self.data[k];
        d.qpos[0] = self.rng.random_range(-2.0..2.0);
        d.qvel[0] = self.rng.random_range(-1.0..1.0);
        self.steps[k] = 0;
    }

    fn observe(&mut self, k: usize) {
        let (q, v) = (self.data[k].qpos[0], self.data[k].qvel[0]);
        let e = q - TARGET;
        self.obs[3 * k..3 * k + 3].copy_from_slice(&[
            e.sin() as f32,
            e.cos() as f32,
            (0.1 * v) as f32,
        ]);
    }
}

impl VecEnv for Pendulum {
    fn num_envs(&self) -> usize {
        self.data.len()
    }
    fn num_obs(&self) -> usize {
        3
    }
    fn num_critic_obs(&self) -> usize {
        3
    }
    fn num_actions(&self) -> usize {
        1
    }
    fn reset(&mut self) {
        for k in 0..self.data.len() {
            self.start(k);
            self.observe(k);
        }
    }
    fn obs(&self) -> &[f32] {
        &self.obs
    }
    fn critic_obs(&self) -> &[f32] {
        &self.obs
    }
    fn step(&mut self, actions: &[f32]) -> (&[f32], &[bool]) {
        for k in 0..self.data.len() {
            let tau = (3.0 * actions[k] as f64).clamp(-6.0, 6.0);
            self.data[k].ctrl[0] = tau;
            for _ in 0..4 {
                step(&self.model, &mut self.data[k], &Plane::flat());
            }
            let (q, v) = (self.data[k].qpos[0], self.data[k].qvel[0]);
            let e = (q - TARGET).sin().atan2((q - TARGET).cos());
            self.rewards[k] = (-(e * e) - 0.05 * v * v - 0.01 * tau * tau) as f32;
            self.steps[k] += 1;
            self.dones[k] = self.steps[k] >= EPISODE;
            if self.dones[k] {
                self.start(k);
            }
            self.observe(k);
        }
        (&self.rewards, &self.dones)
    }
}

fn small_config() -> PpoConfig {
    PpoConfig {
        actor_hidden: vec![32, 32],
        critic_hidden: vec![32, 32],
        ..PpoConfig::default()
    }
}

/// Mean reward per step of the deterministic policy over one full episode of every env.
fn evaluate(ppo: &mut Ppo, seed: u64) -> f32 {
    let mut env = Pendulum::new(64, seed);
    env.reset();
    let mut actions = vec![0.0; 64];
    let mut total = 0.0;
    for _ in 0..EPISODE {
        let obs = env.obs.clone();
        ppo.act_mean(&obs, 64, &mut actions);
        let (r, _) = env.step(&actions);
        total += r.iter().sum::<f32>();
    }
    total / (64 * EPISODE) as f32
}

#[test]
fn ppo_learns_to_hold_a_pendulum_horizontal() {
    learns(small_config());
}

#[test]
fn ppo_learns_with_observation_and_value_normalisation() {
    learns(PpoConfig {
        obs_normalization: true,
        value_normalization: true,
        ..small_config()
    });
}

fn learns(cfg: PpoConfig) {
    let mut env = Pendulum::new(64, 1);
    env.reset();
    let mut ppo = Ppo::new(cfg, 64, 3, 3, 1, 7);
    // Before training: the initial policy outputs about zero torque, like doing nothing.
    let before = evaluate(&mut ppo, 99);
    let mut random_env = Pendulum::new(64, 99);
    random_env.reset();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut random = 0.0;
    for _ in 0..EPISODE {
        let a: Vec<f32> = (0..64).map(|_| rng.random_range(-1.0..1.0)).collect();
        random += random_env.step(&a).0.iter().sum::<f32>();
    }
    let random = random / (64 * EPISODE) as f32;
    let mut actions = Vec::new();
    for it in 0..150 {
        let (stats, reward) = ppo.iteration(&mut env, &mut actions, |_| {});
        if it % 25 == 0 {
            eprintln!("iteration {it}: reward/step {reward:.3}, value loss {:.3}, kl {:.4}, lr {:.2e}, std {:.3}", stats.value_loss, stats.kl, stats.lr, stats.action_std);
        }
    }
    let after = evaluate(&mut ppo, 99);
    eprintln!(
        "mean reward per step: random {random:.3}, untrained {before:.3}, trained {after:.3}"
    );
    // Stated margin: training removes at least 60% of the random policy's cost.
    assert!(after > 0.4 * random, "trained {after} vs random {random}");
    assert!(after > before, "no improvement over the untrained policy");
}

fn train_params(threads: usize) -> Vec<f32> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut env = Pendulum::new(64, 2);
        env.reset();
        let cfg = PpoConfig {
            actor_hidden: vec![128, 128],
            critic_hidden: vec![128, 128],
            ..PpoConfig::default()
        };
        let mut ppo = Ppo::new(cfg, 64, 3, 3, 1, 5);
        let mut actions = Vec::new();
        for _ in 0..3 {
            ppo.iteration(&mut env, &mut actions, |_| {});
        }
        let mut p = ppo.actor.params.clone();
        p.extend_from_slice(&ppo.critic.params);
        p.extend_from_slice(&ppo.log_std);
        p
    })
}

#[test]
fn same_seed_same_training_with_one_or_two_threads() {
    let a = train_params(1);
    let b = train_params(2);
    assert!(
        a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
        "parameters differ between 1 and 2 threads"
    );
}

#[test]
fn checkpoints_round_trip_and_bad_files_name_the_problem() {
    use uprise_learn::checkpoint::{load, save};
    let dir = std::env::temp_dir().join(format!("uprise-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut env = Pendulum::new(64, 4);
    env.reset();
    let mut ppo = Ppo::new(small_config(), 64, 3, 3, 1, 1);
    let mut actions = Vec::new();
    ppo.iteration(&mut env, &mut actions, |_| {});
    let path = dir.join("model.safetensors");
    save(&ppo, 1, &[("robot", "pendulum".into())], &path).unwrap();
    let mut fresh = Ppo::new(small_config(), 64, 3, 3, 1, 99);
    let (it, meta) = load(&mut fresh, &path).unwrap();
    assert_eq!(it, 1);
    assert_eq!(meta["robot"], "pendulum");
    assert_eq!(fresh.actor.params, ppo.actor.params);
    assert_eq!(fresh.critic.params, ppo.critic.params);
    assert_eq!(fresh.opt[0].m, ppo.opt[0].m);
    assert_eq!((fresh.lr, fresh.opt[1].t), (ppo.lr, ppo.opt[1].t));
    // The same state, written again (its metadata built in a new map, whose iteration
    // order is the hasher's), gives the same bytes.
    let again = dir.join("again.safetensors");
    save(&fresh, 1, &[("robot", "pendulum".into())], &again).unwrap();
    assert!(
        std::fs::read(&again).unwrap() == std::fs::read(&path).unwrap(),
        "the same checkpoint written twice differs"
    );
    // Truncated file.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let before = fresh.actor.params.clone();
    let e = load(&mut fresh, &cut).unwrap_err().to_string();
    assert!(
        e.contains("cut.safetensors") && e.contains("not a valid safetensors"),
        "{e}"
    );
    assert_eq!(
        fresh.actor.params, before,
        "a failed load changed the agent"
    );
    // Wrong shape: a wider network's checkpoint.
    let wide = Ppo::new(
        PpoConfig {
            actor_hidden: vec![48, 32],
            ..small_config()
        },
        64,
        3,
        3,
        1,
        2,
    );
    let wide_path = dir.join("wide.safetensors");
    save(&wide, 0, &[], &wide_path).unwrap();
    let e = load(&mut fresh, &wide_path).unwrap_err().to_string();
    assert!(
        e.contains("wide.safetensors") && e.contains("actor.0.weight") && e.contains("shape"),
        "{e}"
    );
    // Non-finite weights (a diverged run, a corrupted file) and a bad learning rate are
    // refused, naming the tensor or the field, and change nothing.
    let mut nan = ppo.clone();
    nan.critic.params[3] = f32::NAN;
    let nan_path = dir.join("nan.safetensors");
    save(&nan, 1, &[], &nan_path).unwrap();
    let e = load(&mut fresh, &nan_path).unwrap_err().to_string();
    assert!(
        e.contains("nan.safetensors") && e.contains("tensor 'critic.0.weight' holds NaN"),
        "{e}"
    );
    let mut bad_lr = ppo.clone();
    bad_lr.lr = -1.0;
    save(&bad_lr, 1, &[], &nan_path).unwrap();
    let e = load(&mut fresh, &nan_path).unwrap_err().to_string();
    assert!(e.contains("metadata 'lr' is not a positive number"), "{e}");
    assert_eq!(
        fresh.actor.params, before,
        "a failed load changed the agent"
    );
    // Missing file.
    let e = load(&mut fresh, &dir.join("nope.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope.safetensors"), "{e}");
    // No temporary file left behind by the atomic write.
    assert!(!dir.join("model.safetensors.tmp").exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_agent_started_from_a_saved_policy_acts_like_it_and_first_trains_only_its_critic() {
    use uprise_learn::policy::{Policy, PolicyMeta};
    let cfg = PpoConfig {
        obs_normalization: true,
        value_normalization: true,
        ..small_config()
    };
    let mut env = Pendulum::new(64, 6);
    env.reset();
    let mut trained = Ppo::new(cfg.clone(), 64, 3, 3, 1, 11);
    let mut actions = Vec::new();
    for _ in 0..20 {
        trained.iteration(&mut env, &mut actions, |_| {});
    }
    let meta = PolicyMeta {
        robot: "pendulum".into(),
        wheels: uprise_robot::WheelMode::Active,
        task: uprise_task::TaskConfig::default(),
        iteration: 20,
        robot_fingerprint: None,
    };
    let policy = Policy::from_ppo(&trained, meta);

    // A fresh agent (another seed) started from the policy gives its mean actions.
    let mut fresh = Ppo::new(cfg.clone(), 64, 3, 3, 1, 12);
    fresh.init_actor(&policy, 1e6).unwrap();
    let obs = env.obs.clone();
    let (mut want, mut got) = (vec![0.0; 64], vec![0.0; 64]);
    trained.act_mean(&obs, 64, &mut want);
    fresh.act_mean(&obs, 64, &mut got);
    let worst = want
        .iter()
        .zip(&got)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "actions differ by {worst}");
    assert!(want.iter().any(|a| a.abs() > 1e-3), "a trained policy acts");

    // Critic-only iterations leave the actor and its std bit for bit, and move the critic.
    fresh.critic_only = true;
    let (actor, log_std, critic) = (
        fresh.actor.params.clone(),
        fresh.log_std.clone(),
        fresh.critic.params.clone(),
    );
    for _ in 0..2 {
        fresh.iteration(&mut env, &mut actions, |_| {});
    }
    assert_eq!(fresh.actor.params, actor);
    assert_eq!(fresh.log_std, log_std);
    assert_ne!(fresh.critic.params, critic);
    fresh.critic_only = false;
    fresh.iteration(&mut env, &mut actions, |_| {});
    assert_ne!(fresh.actor.params, actor);

    // Layers or normalisation that do not match are refused, naming what differs.
    let mut wider = Ppo::new(
        PpoConfig {
            actor_hidden: vec![64, 32],
            ..cfg.clone()
        },
        64,
        3,
        3,
        1,
        1,
    );
    let e = wider.init_actor(&policy, 1e6).unwrap_err();
    assert!(
        e.contains("actor layers") && e.contains("ppo.actor_hidden"),
        "{e}"
    );
    let mut plain = Ppo::new(
        PpoConfig {
            obs_normalization: false,
            ..cfg
        },
        64,
        3,
        3,
        1,
        1,
    );
    let e = plain.init_actor(&policy, 1e6).unwrap_err();
    assert!(e.contains("ppo.obs_normalization"), "{e}");
}

/// The pendulum, recording what each step is handed.
struct Recording {
    env: Pendulum,
    seen: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)>,
}

impl VecEnv for Recording {
    fn num_envs(&self) -> usize {
        self.env.num_envs()
    }
    fn num_obs(&self) -> usize {
        3
    }
    fn num_critic_obs(&self) -> usize {
        3
    }
    fn num_actions(&self) -> usize {
        1
    }
    fn reset(&mut self) {
        self.env.reset()
    }
    fn obs(&self) -> &[f32] {
        self.env.obs()
    }
    fn critic_obs(&self) -> &[f32] {
        self.env.critic_obs()
    }
    fn step(&mut self, actions: &[f32]) -> (&[f32], &[bool]) {
        self.env.step(actions)
    }
    fn step_observing(&mut self, actions: &[f32], means: &[f32]) -> (&[f32], &[bool]) {
        let obs = self.env.obs().to_vec();
        self.seen.push((obs, actions.to_vec(), means.to_vec()));
        self.env.step(actions)
    }
}

#[test]
fn each_step_is_handed_the_policys_mean_behind_its_sampled_actions() {
    let mut env = Recording {
        env: Pendulum::new(16, 4),
        seen: Vec::new(),
    };
    env.reset();
    // A zero learning rate keeps the policy as it acted, so its means can be recomputed.
    let cfg = PpoConfig {
        learning_rate: 0.0,
        adaptive_lr: false,
        ..small_config()
    };
    let mut ppo = Ppo::new(cfg.clone(), 16, 3, 3, 1, 3);
    let mut actions = Vec::new();
    ppo.iteration(&mut env, &mut actions, |_| {});
    assert_eq!(env.seen.len(), cfg.num_steps);
    let mut mean = vec![0.0; 16];
    for (obs, sampled, means) in &env.seen {
        ppo.act_mean(obs, 16, &mut mean);
        assert_eq!(&mean, means, "the step was not handed the policy's means");
        assert!(
            sampled.iter().zip(means).any(|(a, m)| a != m),
            "no exploration noise"
        );
    }
}

/// A bandit whose observation flips sign at every step: the reward `-(a - s)^2` asks the
/// action to flip with it, the chatter the smoothness loss exists to price.
struct Flicker {
    n: usize,
    /// Steps per episode.
    episode: usize,
    t: usize,
    obs: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
}

impl Flicker {
    fn new(n: usize, episode: usize) -> Flicker {
        Flicker {
            n,
            episode,
            t: 0,
            obs: vec![0.0; 2 * n],
            rewards: vec![0.0; n],
            dones: vec![false; n],
        }
    }
    fn sign(&self, e: usize) -> f32 {
        if (self.t + e).is_multiple_of(2) {
            1.0
        } else {
            -1.0
        }
    }
    fn observe(&mut self) {
        for e in 0..self.n {
            self.obs[2 * e] = self.sign(e);
            self.obs[2 * e + 1] = 1.0;
        }
    }
}

impl VecEnv for Flicker {
    fn num_envs(&self) -> usize {
        self.n
    }
    fn num_obs(&self) -> usize {
        2
    }
    fn num_critic_obs(&self) -> usize {
        2
    }
    fn num_actions(&self) -> usize {
        1
    }
    fn reset(&mut self) {
        self.t = 0;
        self.observe();
    }
    fn obs(&self) -> &[f32] {
        &self.obs
    }
    fn critic_obs(&self) -> &[f32] {
        &self.obs
    }
    fn step(&mut self, actions: &[f32]) -> (&[f32], &[bool]) {
        for e in 0..self.n {
            self.rewards[e] = -(actions[e] - self.sign(e)).powi(2);
        }
        self.t += 1;
        let done = self.t.is_multiple_of(self.episode);
        self.dones.iter_mut().for_each(|d| *d = done);
        self.observe();
        (&self.rewards, &self.dones)
    }
}

/// The largest entry-wise difference of two parameter vectors.
fn largest_change(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max)
}

/// Trains on `Flicker` and returns the actor's parameters, the last update's statistics and
/// the deterministic actions' jump `|mu(+1) - mu(-1)|`.
fn train_flicker(coef: f32, episode: usize, iterations: usize) -> (Vec<f32>, f32, f32) {
    train_flicker_order(coef, 1, episode, iterations)
}

/// [`train_flicker`] with the smoothness loss of the given order.
fn train_flicker_order(
    coef: f32,
    order: usize,
    episode: usize,
    iterations: usize,
) -> (Vec<f32>, f32, f32) {
    let mut env = Flicker::new(32, episode);
    env.reset();
    let cfg = PpoConfig {
        smoothness_coef: coef,
        smoothness_order: order,
        ..small_config()
    };
    let mut ppo = Ppo::new(cfg, 32, 2, 2, 1, 5);
    let (mut actions, mut smoothness) = (Vec::new(), f32::NAN);
    for _ in 0..iterations {
        smoothness = ppo.iteration(&mut env, &mut actions, |_| {}).0.smoothness;
    }
    let mut mu = [0.0; 2];
    ppo.act_mean(&[1.0, 1.0, -1.0, 1.0], 2, &mut mu);
    (ppo.actor.params.clone(), smoothness, (mu[0] - mu[1]).abs())
}

#[test]
fn the_smoothness_loss_prices_a_mean_that_jumps_between_steps_of_one_episode() {
    let (_, off, jump_off) = train_flicker(0.0, 1000, 60);
    let (_, on, jump_on) = train_flicker(2.0, 1000, 60);
    eprintln!("jump without the loss {jump_off:.3}, with {jump_on:.3} (|dmu|^2 {on:.4})");
    assert!(off.is_nan(), "the loss is not computed when off ({off})");
    // Alone, PPO follows the flips (the optimum jumps by 2); with the loss the two means
    // come together: the loss, 2 |dmu|^2, outweighs the reward's (1 -/+ mu)^2.
    assert!(
        jump_off > 1.0,
        "PPO did not learn to follow the flips: {jump_off}"
    );
    assert!(
        jump_on < 0.5 * jump_off,
        "the smoothness loss did not pull the means together: {jump_on} vs {jump_off}"
    );
    assert!(
        (on - jump_on * jump_on).abs() < 0.1 + 0.5 * on,
        "{on} vs {jump_on}"
    );
    // Episodes of one step have no consecutive pairs: the loss is zero and the training is
    // that without it, up to the rounding of the actor's longer batch (which chaotic training
    // grows: 3e-8 after 1 iteration, 1e-3 after 20); with pairs, two iterations move it by more.
    let (p_off, _, _) = train_flicker(0.0, 1, 2);
    let (p_on, none, _) = train_flicker(2.0, 1, 2);
    assert_eq!(none, 0.0, "pairs across an episode's end were counted");
    let without_pairs = largest_change(&p_off, &p_on);
    let (p_off, _, _) = train_flicker(0.0, 1000, 2);
    let (p_on, _, _) = train_flicker(2.0, 1000, 2);
    let with_pairs = largest_change(&p_off, &p_on);
    eprintln!("largest parameter change from the loss: {without_pairs:e} without pairs, {with_pairs:e} with");
    assert!(
        without_pairs < 1e-6,
        "a loss with no pairs changed the training: {without_pairs}"
    );
    assert!(
        with_pairs > 1e-4,
        "the loss hardly moved the actor: {with_pairs}"
    );
}

#[test]
fn a_std_schedule_sets_the_std_by_iteration_and_the_update_leaves_it() {
    let cfg = PpoConfig {
        init_std: 1.0,
        std_decay_iterations: 4,
        final_std: 0.25,
        ..small_config()
    };
    let mut env = Flicker::new(32, 1000);
    env.reset();
    let mut ppo = Ppo::new(cfg, 32, 2, 2, 1, 5);
    let mut actions = Vec::new();
    // Geometric: 1.0, 0.707, 0.5, 0.354, then 0.25 from iteration 4 on.
    for (it, want) in [1.0f32, 0.70710677, 0.5, 0.35355338, 0.25, 0.25]
        .into_iter()
        .enumerate()
    {
        ppo.schedule_std(it);
        let stats = ppo.iteration(&mut env, &mut actions, |_| {}).0;
        let std = ppo.log_std[0].exp();
        assert!(
            (std - want).abs() < 1e-5,
            "iteration {it}: std {std}, want {want}"
        );
        assert!(
            (stats.action_std - want).abs() < 1e-5,
            "{}",
            stats.action_std
        );
    }
    // Without a schedule the update moves the learned log-std, and `schedule_std` does not.
    let mut ppo = Ppo::new(small_config(), 32, 2, 2, 1, 5);
    let before = ppo.log_std.clone();
    ppo.schedule_std(3);
    assert_eq!(ppo.log_std, before);
    ppo.iteration(&mut env, &mut actions, |_| {});
    assert_ne!(ppo.log_std, before, "the learned log-std did not move");
    let bad = PpoConfig {
        final_std: 0.0,
        ..small_config()
    };
    let err = bad.validate().unwrap_err();
    assert!(err.contains("ppo.final_std"), "{err}");
}

/// The std of one action dimension under gSDE for `obs`, from the actor's features `z`:
/// `sqrt(sum_i z_i^2 s_ij^2 / |z|^2)`.
fn sde_std(ppo: &Ppo, obs: &[f32], j: usize) -> f32 {
    let mut cache = ppo.actor.cache(1);
    ppo.actor.forward(obs, 1, &mut cache);
    let z = ppo.actor.features(&cache, 1);
    let (h, na) = (z.len(), ppo.actor.io().1);
    let sum: f32 = (0..h)
        .map(|i| z[i] * z[i] * (2.0 * ppo.log_std[i * na + j]).exp())
        .sum();
    (sum / z.iter().map(|x| x * x).sum::<f32>()).sqrt()
}

#[test]
fn sde_noise_has_its_state_dependent_std_and_is_held_between_draws() {
    let n = 4096;
    let obs_one = [0.3f32, -0.5, 0.8];
    let obs: Vec<f32> = obs_one.iter().copied().cycle().take(3 * n).collect();
    let cfg = |every: usize| PpoConfig {
        sde: true,
        sde_sample_steps: every,
        init_std: 0.5,
        num_steps: 4,
        ..small_config()
    };
    let (rewards, dones) = (vec![0.0; n], vec![false; n]);
    let mut mean = vec![0.0; 2];
    for every in [0, 1] {
        let mut ppo = Ppo::new(cfg(every), n, 3, 3, 2, 11);
        assert_eq!(
            ppo.log_std.len(),
            32 * 2,
            "one log-std per feature and action"
        );
        // Every entry at init_std: every state's std is init_std.
        assert!((sde_std(&ppo, &obs_one, 1) - 0.5).abs() < 1e-5);
        // Entries apart, so that the std depends on the state.
        for (k, l) in ppo.log_std.iter_mut().enumerate() {
            *l = -1.5 + 0.1 * (k % 17) as f32;
        }
        let elsewhere = sde_std(&ppo, &[-0.9, 0.2, -0.4], 0);
        assert!(
            (elsewhere / sde_std(&ppo, &obs_one, 0) - 1.0).abs() > 0.01,
            "the std does not depend on the state"
        );
        ppo.act_mean(&obs_one, 1, &mut mean);
        let (mut first, mut second) = (vec![0.0; 2 * n], vec![0.0; 2 * n]);
        ppo.act(&obs, &obs, &mut first);
        ppo.record(&rewards, &dones);
        ppo.act(&obs, &obs, &mut second);
        // Over the environments' draws, the same state's noise has the std gSDE gives it.
        for j in 0..2 {
            let want = sde_std(&ppo, &obs_one, j);
            let var: f32 = (0..n)
                .map(|e| (first[2 * e + j] - mean[j]).powi(2))
                .sum::<f32>()
                / n as f32;
            let got = var.sqrt();
            assert!(
                (got / want - 1.0).abs() < 0.05,
                "action {j}: noise std {got}, gSDE std {want}"
            );
        }
        let same = first.iter().zip(&second).filter(|(a, b)| a == b).count();
        if every == 0 {
            assert_eq!(
                same,
                2 * n,
                "one draw per rollout: the same state, the same action"
            );
        } else {
            assert_eq!(same, 0, "a draw every step: the same state, new noise");
        }
    }
    // The rollout's log-probabilities are the update's: with a step too small to move the
    // policy, no ratio leaves the clip range and the KL is zero.
    let mut env = Pendulum::new(64, 3);
    env.reset();
    let mut ppo = Ppo::new(
        PpoConfig {
            sde: true,
            learning_rate: 1e-12,
            adaptive_lr: false,
            epochs: 1,
            minibatches: 1,
            ..small_config()
        },
        64,
        3,
        3,
        1,
        5,
    );
    let mut actions = Vec::new();
    let stats = ppo.iteration(&mut env, &mut actions, |_| {}).0;
    assert_eq!(stats.clip_fraction, 0.0);
    assert!(stats.kl.abs() < 1e-5, "kl {}", stats.kl);
    assert!(stats.action_std > 0.0 && stats.action_std.is_finite());
    // Features are needed: a network without hidden layers is refused by name.
    let bad = PpoConfig {
        sde: true,
        actor_hidden: vec![],
        ..small_config()
    };
    let err = bad.validate().unwrap_err();
    assert!(err.contains("ppo.sde"), "{err}");
}

#[test]
fn ppo_learns_with_state_dependent_exploration() {
    learns(PpoConfig {
        sde: true,
        ..small_config()
    });
}

#[test]
fn an_sde_run_resumed_from_its_checkpoint_continues_bit_for_bit() {
    use uprise_learn::checkpoint::{load, save};
    let dir = std::env::temp_dir().join(format!("uprise-sde-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = PpoConfig {
        sde: true,
        sde_sample_steps: 7,
        ..small_config()
    };
    let bits = |p: &Ppo| -> Vec<u32> {
        let params = p.actor.params.iter().chain(&p.critic.params);
        params.chain(&p.log_std).map(|x| x.to_bits()).collect()
    };
    let mut actions = Vec::new();
    // Unstopped: three iterations.
    let mut env = Pendulum::new(64, 8);
    env.reset();
    let mut whole = Ppo::new(cfg.clone(), 64, 3, 3, 1, 3);
    for _ in 0..3 {
        whole.iteration(&mut env, &mut actions, |_| {});
    }
    // Stopped after two, loaded into a fresh agent, one more. The pendulum's own state is
    // carried over as it is (the trainer saves the environments beside the checkpoint).
    let mut env = Pendulum::new(64, 8);
    env.reset();
    let mut first = Ppo::new(cfg.clone(), 64, 3, 3, 1, 3);
    for _ in 0..2 {
        first.iteration(&mut env, &mut actions, |_| {});
    }
    let path = dir.join("sde.safetensors");
    save(&first, 2, &[], &path).unwrap();
    let mut resumed = Ppo::new(cfg, 64, 3, 3, 1, 77);
    load(&mut resumed, &path).unwrap();
    resumed.iteration(&mut env, &mut actions, |_| {});
    assert!(bits(&resumed) == bits(&whole), "the resumed run differs");
    // A white-noise agent's checkpoint does not fit an sde agent, and the error says where.
    let white = Ppo::new(small_config(), 64, 3, 3, 1, 3);
    let white_path = dir.join("white.safetensors");
    save(&white, 0, &[], &white_path).unwrap();
    let e = load(&mut resumed, &white_path).unwrap_err().to_string();
    assert!(
        e.contains("white.safetensors") && e.contains("log_std"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_second_difference_loss_prices_chatter_and_needs_three_steps_of_one_episode() {
    let (_, _, jump_off) = train_flicker(0.0, 1000, 60);
    let (_, on, jump_on) = train_flicker_order(0.5, 2, 1000, 60);
    eprintln!("jump without the loss {jump_off:.3}, with the second difference {jump_on:.3} (|d2mu|^2 {on:.4})");
    assert!(
        jump_on < 0.5 * jump_off,
        "the second-difference loss did not pull the means together: {jump_on} vs {jump_off}"
    );
    // A mean alternating by J has second differences of 2 J.
    assert!(
        (on - 4.0 * jump_on * jump_on).abs() < 0.1 + 0.5 * on,
        "{on} vs {jump_on}"
    );
    // Episodes of two steps have pairs but no triples: the loss is zero, and the training
    // is that without it (up to the rounding of the actor's longer batch).
    let (p_off, _, _) = train_flicker(0.0, 2, 2);
    let (p_on, none, _) = train_flicker_order(2.0, 2, 2, 2);
    assert_eq!(none, 0.0, "triples across an episode's end were counted");
    let change = largest_change(&p_off, &p_on);
    assert!(
        change < 1e-6,
        "a loss with no triples changed the training: {change}"
    );
    let (p_pairs, _, _) = train_flicker_order(2.0, 1, 2, 2);
    let pairs_change = largest_change(&p_off, &p_pairs);
    assert!(
        pairs_change > 1e-4,
        "the first difference has pairs here: {pairs_change}"
    );
    let bad = PpoConfig {
        smoothness_order: 3,
        ..small_config()
    };
    let err = bad.validate().unwrap_err();
    assert!(err.contains("ppo.smoothness_order"), "{err}");
}
