//! The batched recovery environment: `reset`, `step(actions)`, observations for the actor and
//! the privileged critic, rewards, timeouts, success, on the simulator's parallel stepping.
//! Every environment owns its random stream, so results do not depend on the thread count.

use std::sync::Arc;

use glam::{DQuat, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use uprise_robot::robot::lowest_point;
use uprise_robot::Robot;
use uprise_sim::kinematics::fwd_position;
use uprise_sim::model::{set_free_pose, Actuator};
use uprise_sim::state::{StateError, StateReader, StateWriter};
use uprise_sim::{step, Data, Ground, Plane, Terrain};

use crate::config::TaskConfig;
use crate::reward::{
    curriculum_weight, episode_factor, reward_terms, RewardInputs, RewardTerms, NUM_TERMS,
};

/// The ground of every environment.
pub enum World {
    /// Flat ground at z = 0.
    Flat(Plane),
    /// Generated terrain; environment `k` falls onto tile `k % tiles`.
    Terrain(Terrain),
}

impl Ground for World {
    #[inline]
    fn height_normal(&self, x: f64, y: f64) -> (f64, DVec3) {
        match self {
            World::Flat(p) => p.height_normal(x, y),
            World::Terrain(t) => t.height_normal(x, y),
        }
    }

    fn for_each_vertex_near(&self, x: f64, y: f64, radius: f64, f: &mut dyn FnMut(usize, DVec3)) {
        if let World::Terrain(t) = self {
            t.for_each_vertex_near(x, y, radius, f)
        }
    }

    fn for_each_normal_near(&self, x: f64, y: f64, radius: f64, f: &mut dyn FnMut(DVec3)) {
        match self {
            World::Flat(p) => p.for_each_normal_near(x, y, radius, f),
            World::Terrain(t) => t.for_each_normal_near(x, y, radius, f),
        }
    }

    fn for_each_edge_near(
        &self,
        x: f64,
        y: f64,
        half_side: f64,
        f: &mut dyn FnMut(usize, DVec3, DVec3),
    ) {
        if let World::Terrain(t) = self {
            t.for_each_edge_near(x, y, half_side, f)
        }
    }

    fn max_height_near(&self, x: f64, y: f64, half_side: f64) -> f64 {
        match self {
            World::Flat(p) => p.max_height_near(x, y, half_side),
            World::Terrain(t) => t.max_height_near(x, y, half_side),
        }
    }

    fn depth(&self, p: DVec3) -> Option<(f64, DVec3)> {
        match self {
            World::Flat(_) => None,
            World::Terrain(t) => t.depth(p),
        }
    }

    fn is_planar(&self) -> bool {
        matches!(self, World::Flat(_))
    }
}

/// One episode's domain-randomisation draw.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Randomization {
    /// Base mass offset (kg).
    pub base_mass: f64,
    /// Mean link-mass scale (the per-link scales average to this).
    pub link_mass: f64,
    /// Ground friction coefficient.
    pub friction: f64,
    /// PD stiffness offset, mean over the legs (N m / rad).
    pub kp: f64,
    /// PD damping offset, mean over the legs (N m s / rad).
    pub kd: f64,
}

/// What one finished episode left behind.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeResult {
    /// The paper's success test at the final step.
    pub success: bool,
    /// Sum of rewards.
    pub ret: f64,
}

/// The read-only context of `$env`, borrowing only the fields it needs (so the mutable
/// buffers stay free for the parallel loops).
macro_rules! ctx {
    ($env:expr) => {
        Ctx {
            cfg: &$env.cfg,
            robot: &$env.robot,
            world: &$env.world,
            training: $env.training,
            reading_len: $env.reading_len,
            num_obs: $env.num_obs,
            num_critic_obs: $env.num_critic_obs,
        }
    };
}

/// Per-environment state besides the simulator's.
#[derive(Clone)]
struct EnvState {
    data: Data,
    rng: ChaCha8Rng,
    step: usize,
    resets: u32,
    action: Vec<f32>,
    prev_action: Vec<f32>,
    prev_leg_vel: Vec<f64>,
    /// Past readings, newest first, `[history + 1][reading]`.
    readings: Vec<f64>,
    dr: Randomization,
    origin: (f64, f64),
    ret: f64,
    terms: [f64; NUM_TERMS],
    finished: Option<EpisodeResult>,
    scratch: Scratch,
}

/// Per-step work space of one environment, sized to the robot once: no allocation per
/// step, and no limit on a robot's joints, wheels or collision bodies. Every entry is
/// written before it is read in a step, so it carries nothing between steps.
#[derive(Clone)]
struct Scratch {
    /// One sensor reading, `[reading]`.
    reading: Vec<f64>,
    /// Noise std of each reading entry, `[reading]`.
    noise_std: Vec<f64>,
    /// Leg joints' deviation from default, speed, acceleration and torque, `[legs]` each.
    dev: Vec<f64>,
    vel: Vec<f64>,
    acc: Vec<f64>,
    tau: Vec<f64>,
    /// Wheel speeds, `[wheels]`.
    wheel: Vec<f64>,
    /// Contact force on each collision-penalty body, `[bodies]`.
    forces: Vec<DVec3>,
}

impl Scratch {
    fn new(robot: &Robot, reading_len: usize) -> Scratch {
        let nl = robot.leg_dofs.len();
        Scratch {
            reading: vec![0.0; reading_len],
            noise_std: vec![0.0; reading_len],
            dev: vec![0.0; nl],
            vel: vec![0.0; nl],
            acc: vec![0.0; nl],
            tau: vec![0.0; nl],
            wheel: vec![0.0; robot.wheel_dofs.len()],
            forces: vec![DVec3::ZERO; robot.collision_bodies.len()],
        }
    }
}

/// A batch of recovery environments.
pub struct RecoveryEnv {
    /// The task configuration.
    pub cfg: TaskConfig,
    /// The robot (its model is the nominal, un-randomised one).
    pub robot: Arc<Robot>,
    /// The ground.
    pub world: Arc<World>,
    /// Whether to add action noise and randomise (training) or not (evaluation).
    pub training: bool,
    envs: Vec<EnvState>,
    /// Pre-dropped fallen states, one slot per environment.
    pool: Vec<Fall>,
    pool_rng: Vec<ChaCha8Rng>,
    /// Episodes started from each pool slot since it was last dropped.
    uses: Vec<usize>,
    reading_len: usize,
    /// Actor observation size.
    pub num_obs: usize,
    /// Critic observation size.
    pub num_critic_obs: usize,
    /// Action size (legs, then wheels).
    pub num_actions: usize,
    /// Actor observations `[envs][num_obs]`.
    pub obs: Vec<f32>,
    /// Critic observations `[envs][num_critic_obs]`.
    pub critic_obs: Vec<f32>,
    /// Rewards of the last step `[envs]`.
    pub rewards: Vec<f32>,
    /// Episode ended at the last step (always by timeout) `[envs]`.
    pub dones: Vec<bool>,
    /// Mean of each reward term over the batch at the last step (with `ed`/`cw` applied as
    /// in Eq. 4).
    pub term_means: [f64; NUM_TERMS],
}

fn uniform_quat(rng: &mut ChaCha8Rng) -> DQuat {
    // A normalised 4D Gaussian is uniform on SO(3).
    let v: [f64; 4] = std::array::from_fn(|_| StandardNormal.sample(rng));
    DQuat::from_xyzw(v[0], v[1], v[2], v[3]).normalize()
}

/// The sizes of an environment's actor observation, critic observation and action, for a
/// task and robot, without building one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sizes {
    /// Actor observation length.
    pub num_obs: usize,
    /// Critic (privileged) observation length.
    pub num_critic_obs: usize,
    /// Action length: leg targets, then wheel targets.
    pub num_actions: usize,
    /// One sensor reading's length (the actor observation holds `history + 1` of them).
    pub reading_len: usize,
}

impl Sizes {
    /// What [`RecoveryEnv::new`] gives for `cfg` and `robot`.
    pub fn of(cfg: &TaskConfig, robot: &Robot) -> Sizes {
        let nl = robot.leg_dofs.len();
        let nw = robot.wheel_dofs.len();
        let lin = if cfg.observation.base_lin_vel { 3 } else { 0 };
        let reading_len = 3 + lin + 3 + 2 * nl + nw;
        let num_actions = nl + nw;
        let hist = cfg.observation.history + 1;
        let shown_actions = if cfg.observation.previous_action {
            num_actions
        } else {
            0
        };
        let nb = robot.collision_bodies.len();
        Sizes {
            num_obs: reading_len * hist + shown_actions,
            // Clean readings (always with linear velocity), contacts, vector-to-go, height,
            // randomisation, episode phase and curriculum weight.
            num_critic_obs: (3 + 3 + 3 + 2 * nl + nw) * hist
                + num_actions
                + 4 * nb
                + nl
                + 1
                + 5
                + 2,
            num_actions,
            reading_len,
        }
    }
}

impl RecoveryEnv {
    /// `n` environments of `robot` on `world`, seeded by `seed`.
    pub fn new(
        cfg: TaskConfig,
        robot: Arc<Robot>,
        world: Arc<World>,
        n: usize,
        seed: u64,
    ) -> RecoveryEnv {
        let nl = robot.leg_dofs.len();
        let hist = cfg.observation.history + 1;
        let Sizes {
            num_obs,
            num_critic_obs,
            num_actions,
            reading_len,
        } = Sizes::of(&cfg, &robot);
        let mut root = ChaCha8Rng::seed_from_u64(seed);
        let envs: Vec<EnvState> = (0..n)
            .map(|k| {
                let mut rng = ChaCha8Rng::seed_from_u64(root.random::<u64>() ^ k as u64);
                let origin = match &*world {
                    World::Flat(_) => (0.0, 0.0),
                    World::Terrain(t) => {
                        let (cx, cy) = t.tile_center(k);
                        let s = 0.3 * t.tile_size;
                        (cx + rng.random_range(-s..s), cy + rng.random_range(-s..s))
                    }
                };
                EnvState {
                    data: Data::new(&robot.model),
                    rng,
                    step: 0,
                    resets: 0,
                    action: vec![0.0; num_actions],
                    prev_action: vec![0.0; num_actions],
                    prev_leg_vel: vec![0.0; nl],
                    readings: vec![0.0; reading_len * hist],
                    dr: Randomization::default(),
                    origin,
                    ret: 0.0,
                    terms: [0.0; NUM_TERMS],
                    finished: None,
                    scratch: Scratch::new(&robot, reading_len),
                }
            })
            .collect();
        let pool_rng: Vec<ChaCha8Rng> = (0..n)
            .map(|k| ChaCha8Rng::seed_from_u64(root.random::<u64>() ^ (k as u64) << 1))
            .collect();
        let mut env = RecoveryEnv {
            cfg,
            robot,
            world,
            training: true,
            envs,
            pool: vec![Fall::default(); n],
            pool_rng,
            uses: vec![usize::MAX; n],
            reading_len,
            num_obs,
            num_critic_obs,
            num_actions,
            obs: vec![0.0; n * num_obs],
            critic_obs: vec![0.0; n * num_critic_obs],
            rewards: vec![0.0; n],
            dones: vec![false; n],
            term_means: [0.0; NUM_TERMS],
        };
        env.refresh_pool();
        env
    }

    /// [`RecoveryEnv::new`], or an error when a fall of the first pool went non-finite in
    /// each of its [`DROP_DRAWS`] draws: a model that cannot be simulated at its step (a
    /// mass or inertia far out of proportion), which training would read as divergence.
    pub fn try_new(
        cfg: TaskConfig,
        robot: Arc<Robot>,
        world: Arc<World>,
        n: usize,
        seed: u64,
    ) -> Result<RecoveryEnv, String> {
        let env = RecoveryEnv::new(cfg, robot, world, n, seed);
        let finite = |x: &[f64]| x.iter().all(|v| v.is_finite());
        if env
            .pool
            .iter()
            .any(|f| !finite(&f.qpos) || !finite(&f.qvel))
        {
            return Err(unstable_robot(&env.robot));
        }
        Ok(env)
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether there are no environments.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Simulator state of environment `k`.
    pub fn data(&self, k: usize) -> &Data {
        &self.envs[k].data
    }

    /// This episode's randomisation draw of environment `k`.
    pub fn randomization(&self, k: usize) -> Randomization {
        self.envs[k].dr
    }

    /// Curriculum weight of environment `k`.
    pub fn curriculum_weight(&self, k: usize) -> f64 {
        curriculum_weight(&self.cfg.reward, self.envs[k].resets)
    }

    /// Steps taken in environment `k`'s current episode.
    pub fn episode_step(&self, k: usize) -> usize {
        self.envs[k].step
    }

    /// Episodes finished at the last step: `(env, result)`.
    pub fn finished(&self) -> impl Iterator<Item = (usize, EpisodeResult)> + '_ {
        self.envs
            .iter()
            .enumerate()
            .filter_map(|(k, e)| e.finished.map(|r| (k, r)))
    }

    /// How many episodes one pool slot starts: `fall_reuse` when training; evaluation
    /// draws a fresh fall for every episode.
    fn reuse(&self) -> usize {
        if self.training {
            self.cfg.episode.fall_reuse.max(1)
        } else {
            1
        }
    }

    /// Drops every spent pool slot (see [`refill_slot`]).
    fn refresh_pool(&mut self) {
        let (robot, world, cfg, reuse) = (&*self.robot, &*self.world, &self.cfg, self.reuse());
        self.pool
            .par_iter_mut()
            .zip(self.pool_rng.par_iter_mut())
            .zip(self.uses.par_iter_mut())
            .zip(self.envs.par_iter())
            .for_each(|(((slot, rng), uses), e)| {
                refill_slot(robot, world, cfg, reuse, e.origin, slot, rng, uses);
            });
    }

    /// Starts a new episode in every environment (episode counters staggered so that resets
    /// spread over time, as rsl_rl's random initial episode length).
    pub fn reset(&mut self) {
        let steps = self.cfg.episode_steps();
        let reuse = self.cfg.episode.fall_reuse.max(1);
        let stagger = self.training;
        for k in 0..self.envs.len() {
            if stagger {
                // Slots start part-used too, so re-drops spread evenly over time.
                self.uses[k] = self.envs[k].rng.random_range(0..reuse);
            }
            self.start_episode(k);
            if stagger {
                self.envs[k].step = self.envs[k].rng.random_range(0..steps);
            }
        }
        self.refresh_pool();
        self.observe();
    }

    /// Recomputes every observation from the current states (fresh noise when training).
    pub fn observe(&mut self) {
        let ctx = ctx!(self);
        let (obs, critic) = (&mut self.obs, &mut self.critic_obs);
        self.envs
            .par_iter_mut()
            .zip(obs.par_chunks_mut(ctx.num_obs))
            .zip(critic.par_chunks_mut(ctx.num_critic_obs))
            .for_each(|((e, o), c)| ctx.observe(e, o, c, None));
    }

    /// Mutable simulator state of environment `k` (for tests and tools that set up a state;
    /// call [`RecoveryEnv::sync_readings`] and [`RecoveryEnv::observe`] afterwards).
    pub fn data_mut(&mut self, k: usize) -> &mut Data {
        &mut self.envs[k].data
    }

    /// Fills environment `k`'s sensor history with readings of its current state.
    pub fn sync_readings(&mut self, k: usize) {
        let len = self.reading_len;
        let e = &mut self.envs[k];
        let mut first = vec![0.0; len];
        read_sensors(&self.robot, &self.cfg, &e.data, &mut first);
        for chunk in e.readings.chunks_mut(len) {
            chunk.copy_from_slice(&first);
        }
    }

    /// The success criterion on environment `k`'s current state.
    pub fn success_now(&self, k: usize) -> bool {
        let robot = &*self.robot;
        let model = &robot.model;
        let data = &self.envs[k].data;
        let (pos, rot) = base_pose(data);
        let (gh, _) = self.world.height_normal(pos.x, pos.y);
        let dev: Vec<f64> = robot
            .leg_dofs
            .iter()
            .enumerate()
            .map(|(i, &d)| data.qpos[model.dof_qposadr(d)] - robot.default_leg_pos[i])
            .collect();
        let vel: Vec<f64> = robot.leg_dofs.iter().map(|&d| data.qvel[d]).collect();
        crate::success::recovered(
            &self.cfg.success,
            robot.settings.success_height,
            pos.z - gh,
            &dev,
            &vel,
            rot.transpose() * DVec3::new(0.0, 0.0, -1.0),
            matches!(&*self.world, World::Terrain(_)),
        )
    }

    /// Takes pool slot `k` into environment `k`, with a fresh randomisation.
    fn start_episode(&mut self, k: usize) {
        let fall = &self.pool[k];
        let (qpos, qvel) = (&fall.qpos, &fall.qvel);
        self.uses[k] = self.uses[k].saturating_add(1);
        let robot = &*self.robot;
        let cfg = &self.cfg;
        let training = self.training;
        let e = &mut self.envs[k];
        let model = &robot.model;
        let d = &mut e.data;
        d.time = 0.0;
        d.qpos.copy_from_slice(qpos);
        d.qvel.copy_from_slice(qvel);
        d.qacc.iter_mut().for_each(|x| *x = 0.0);
        d.qfrc_applied.iter_mut().for_each(|x| *x = 0.0);
        d.body_inertia.copy_from_slice(&model.body_inertia);
        d.dof_actuator.copy_from_slice(&model.dof_actuator);
        d.friction = model.opt.friction;
        // The solver starts cold, as it does for the first episode, so that no episode
        // depends on the one before it in this slot; the critic's first contact forces are
        // those the fall ended with.
        d.clear_warm_start();
        d.body_contact_force.copy_from_slice(&fall.contact_force);
        e.data.ctrl.copy_from_slice(&robot.default_ctrl());
        e.step = 0;
        e.ret = 0.0;
        e.action.iter_mut().for_each(|a| *a = 0.0);
        e.prev_action.iter_mut().for_each(|a| *a = 0.0);
        for (v, &d) in e.prev_leg_vel.iter_mut().zip(&robot.leg_dofs) {
            *v = qvel[d];
        }
        let r = &cfg.randomization;
        e.dr = Randomization {
            base_mass: 0.0,
            link_mass: 1.0,
            friction: model.opt.friction,
            kp: 0.0,
            kd: 0.0,
        };
        if training && r.enabled {
            let rng = &mut e.rng;
            let dm = rng.random_range(-r.base_mass..=r.base_mass);
            let base = model.body_inertia[robot.base_body];
            let scale = ((base.mass + dm) / base.mass).max(0.1);
            e.data.body_inertia[robot.base_body] = scale_inertia(base, scale);
            let mut link_sum = 0.0;
            for b in 0..model.nbody() {
                if b == robot.base_body {
                    continue;
                }
                let s = rng.random_range(1.0 - r.link_mass..=1.0 + r.link_mass);
                link_sum += s;
                e.data.body_inertia[b] = scale_inertia(model.body_inertia[b], s);
            }
            let friction = rng.random_range(r.friction[0]..=r.friction[1]);
            e.data.friction = friction;
            let (mut kp_sum, mut kd_sum) = (0.0, 0.0);
            for &d in &robot.leg_dofs {
                if let Actuator::Position { kp, kd } = model.dof_actuator[d] {
                    let (dp, dd) = (
                        rng.random_range(-r.kp..=r.kp),
                        rng.random_range(-r.kd..=r.kd),
                    );
                    kp_sum += dp;
                    kd_sum += dd;
                    e.data.dof_actuator[d] = Actuator::Position {
                        kp: (kp + dp).max(0.0),
                        kd: (kd + dd).max(0.0),
                    };
                }
            }
            let nl = robot.leg_dofs.len().max(1) as f64;
            e.dr = Randomization {
                base_mass: dm,
                link_mass: link_sum / (model.nbody() - 1).max(1) as f64,
                friction,
                kp: kp_sum / nl,
                kd: kd_sum / nl,
            };
        }
        // The history starts as copies of the first reading.
        fwd_position(model, &mut e.data);
        uprise_sim::kinematics::fwd_velocity(model, &mut e.data);
        self.sync_readings(k);
    }

    /// Applies `actions` (`[envs][num_actions]`), advances every environment by one control
    /// step, computes rewards, resets finished episodes and writes the next observations.
    pub fn step(&mut self, actions: &[f32]) {
        self.step_observing(actions, actions);
    }

    /// [`RecoveryEnv::step`], where the observations' previous-action term shows `means`
    /// (the policy's mean actions behind the sampled `actions`) if the configuration's
    /// `observation.mean_previous_action` says so, and the applied actions otherwise.
    pub fn step_observing(&mut self, actions: &[f32], means: &[f32]) {
        assert_eq!(
            actions.len(),
            self.envs.len() * self.num_actions,
            "actions: wrong length"
        );
        assert_eq!(means.len(), actions.len(), "means: wrong length");
        let ctx = ctx!(self);
        let na = self.num_actions;
        let show_means = self.cfg.observation.mean_previous_action;
        let reuse = self.reuse();
        let (obs, critic, rewards, dones) = (
            &mut self.obs,
            &mut self.critic_obs,
            &mut self.rewards,
            &mut self.dones,
        );
        let slots = self
            .pool
            .par_iter_mut()
            .zip(self.pool_rng.par_iter_mut())
            .zip(self.uses.par_iter_mut());
        self.envs
            .par_iter_mut()
            .zip(actions.par_chunks(na).zip(means.par_chunks(na)))
            .zip(obs.par_chunks_mut(ctx.num_obs))
            .zip(critic.par_chunks_mut(ctx.num_critic_obs))
            .zip(rewards.par_iter_mut().zip(dones.par_iter_mut()))
            .zip(slots)
            // Small tasks, so that a step that also drops a fall (hundreds of physics steps)
            // is balanced by stealing instead of holding up a quarter of the batch.
            .with_max_len(8)
            .for_each(
                |(((((e, (a, m)), o), c), (r, done)), ((slot, rng), uses))| {
                    // The slot the last step's resets spent is dropped again here, among the
                    // other environments' steps, not alone after the step, where its 2-6 s fall
                    // had one core to itself (with 1024 envs about one fall per step). Its next
                    // reset is an episode away, and the fall is the same one either way.
                    refill_slot(
                        ctx.robot, ctx.world, ctx.cfg, reuse, e.origin, slot, rng, uses,
                    );
                    let (reward, finished) = ctx.advance(e, a);
                    *r = reward as f32;
                    *done = finished;
                    if !finished {
                        ctx.observe(e, o, c, show_means.then_some(m));
                    }
                },
            );
        // Finished episodes: the curriculum weight steps before the reset (Eq. 3).
        for k in 0..self.envs.len() {
            if self.dones[k] {
                self.envs[k].resets += 1;
                self.start_episode(k);
                let ctx = ctx!(self);
                let (o, c) = (
                    &mut self.obs[k * ctx.num_obs..(k + 1) * ctx.num_obs],
                    &mut self.critic_obs[k * ctx.num_critic_obs..(k + 1) * ctx.num_critic_obs],
                );
                ctx.observe(&mut self.envs[k], o, c, None);
            }
        }
        let n = self.envs.len().max(1) as f64;
        let mut means = [0.0; NUM_TERMS];
        for e in &self.envs {
            for (m, t) in means.iter_mut().zip(e.terms) {
                *m += t / n;
            }
        }
        self.term_means = means;
    }
}

/// Scales a body's mass (and so its inertia) keeping its centre of mass.
fn scale_inertia(
    i: uprise_sim::spatial::RigidInertia,
    s: f64,
) -> uprise_sim::spatial::RigidInertia {
    uprise_sim::spatial::RigidInertia {
        mass: i.mass * s,
        h: i.h * s,
        io: i.io * s,
    }
}

/// A pre-dropped fallen state: where the fall ended, and the contact forces of its last step.
#[derive(Clone, Debug, Default)]
struct Fall {
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    contact_force: Vec<DVec3>,
}

/// Drops pool slot `slot` again if it has started `reuse` episodes: random orientation and
/// joint angles, zero torque, from the configured height, for the configured time.
#[allow(clippy::too_many_arguments)]
fn refill_slot(
    robot: &Robot,
    world: &World,
    cfg: &TaskConfig,
    reuse: usize,
    origin: (f64, f64),
    slot: &mut Fall,
    rng: &mut ChaCha8Rng,
    uses: &mut usize,
) {
    if *uses < reuse {
        return;
    }
    let d = drop_robot(robot, world, cfg, origin, rng, &mut |_, _| {});
    *slot = Fall {
        qpos: d.qpos,
        qvel: d.qvel,
        contact_force: d.body_contact_force,
    };
    *uses = 0;
}

/// A fall's starting pose: uniform random orientation, leg joints uniform within their
/// limits; returns `(orientation, leg angles)`.
pub fn sample_fall_pose(robot: &Robot, rng: &mut ChaCha8Rng) -> (DQuat, Vec<f64>) {
    let quat = uniform_quat(rng);
    let model = &robot.model;
    let joints = robot
        .leg_dofs
        .iter()
        .map(|&d| {
            let (lo, hi) = model.dof[d].range.unwrap_or((-1.0, 1.0));
            rng.random_range(lo..=hi)
        })
        .collect();
    (quat, joints)
}

/// One draw of [`drop_robot`].
fn drop_once(
    robot: &Robot,
    world: &World,
    cfg: &TaskConfig,
    origin: (f64, f64),
    rng: &mut ChaCha8Rng,
    on_step: &mut dyn FnMut(usize, &Data),
) -> Data {
    let model = &robot.model;
    let mut data = Data::new(model);
    for a in data.dof_actuator.iter_mut() {
        *a = Actuator::None;
    }
    let (quat, joints) = sample_fall_pose(robot, rng);
    for (&d, q) in robot.leg_dofs.iter().zip(joints) {
        data.qpos[model.dof_qposadr(d)] = q;
    }
    set_free_pose(&mut data.qpos, DVec3::new(origin.0, origin.1, 0.0), quat);
    fwd_position(model, &mut data);
    // The base starts at the drop height, raised if needed so that nothing starts inside the
    // ground.
    let (h, _) = world.height_normal(origin.0, origin.1);
    let clearance = lowest_point(model, &data);
    data.qpos[2] = (h + cfg.episode.drop_height).max(h + 0.02 - clearance);
    on_step(0, &data);
    let steps = (cfg.episode.drop_s / model.opt.dt).round() as usize;
    let max_steps = (cfg.episode.drop_max_s / model.opt.dt).round() as usize;
    for k in 0..max_steps.max(steps) {
        step(model, &mut data, world);
        on_step(k + 1, &data);
        let speed = DVec3::from_slice(&data.qvel[..3]).length();
        // A non-finite fall is redrawn: no use stepping it on.
        if (k + 1 >= steps && speed < 0.05) || !speed.is_finite() {
            break;
        }
    }
    data
}

/// Draws of one fall before it is given up as non-finite ([`RecoveryEnv::try_new`] then
/// names the robot).
pub const DROP_DRAWS: usize = 20;

/// The error for a robot whose fall went non-finite in each of its [`DROP_DRAWS`] draws.
pub fn unstable_robot(robot: &Robot) -> String {
    format!(
        "robot '{}': a fall went non-finite in each of {DROP_DRAWS} draws, so its model cannot be simulated at dt {} s; check the URDF's masses and inertias",
        robot.name, robot.model.opt.dt
    )
}

/// One fall of the reset distribution: a random pose (uniform orientation, leg angles
/// uniform within limits) at the drop height above `origin`, zero torque, simulated for
/// `drop_s` (longer, up to `drop_max_s`, while the base still moves). `on_step(k, data)`
/// sees the state before the first step (k = 0) and after each step k; a fall that went
/// non-finite (never observed with the shipped robots) is redrawn, starting again at
/// k = 0, up to [`DROP_DRAWS`] times; the last draw is returned either way.
pub fn drop_robot(
    robot: &Robot,
    world: &World,
    cfg: &TaskConfig,
    origin: (f64, f64),
    rng: &mut ChaCha8Rng,
    on_step: &mut dyn FnMut(usize, &Data),
) -> Data {
    let mut data = drop_once(robot, world, cfg, origin, rng, on_step);
    for _ in 1..DROP_DRAWS {
        if data.is_finite() {
            break;
        }
        data = drop_once(robot, world, cfg, origin, rng, on_step);
    }
    data
}

/// The sensors of one reading: angular velocity, linear velocity (optional), projected
/// gravity, leg positions relative to default, leg velocities, wheel velocities; scaled,
/// noise-free.
fn read_sensors(robot: &Robot, cfg: &TaskConfig, data: &Data, out: &mut [f64]) {
    let o = &cfg.observation;
    let (_, rot) = base_pose(data);
    let w = DVec3::from_slice(&data.qvel[3..6]);
    let v = rot.transpose() * DVec3::from_slice(&data.qvel[0..3]);
    let g = rot.transpose() * DVec3::new(0.0, 0.0, -1.0);
    let mut i = 0;
    let mut put = |x: f64| {
        out[i] = x;
        i += 1;
    };
    for c in w.to_array() {
        put(c * o.scale_ang_vel);
    }
    if o.base_lin_vel {
        for c in v.to_array() {
            put(c * o.scale_lin_vel);
        }
    }
    for c in g.to_array() {
        put(c);
    }
    let model = &robot.model;
    for (k, &d) in robot.leg_dofs.iter().enumerate() {
        put(data.qpos[model.dof_qposadr(d)] - robot.default_leg_pos[k]);
    }
    for &d in &robot.leg_dofs {
        put(data.qvel[d] * o.scale_joint_vel);
    }
    for &d in &robot.wheel_dofs {
        put(data.qvel[d] * o.scale_joint_vel);
    }
}

/// The contact force on each of the robot's collision-penalty bodies, `[bodies]`, without
/// its welded wheels' contacts (a welded wheel rides on the link it hangs from, and
/// touching the ground with it is not a collision): with no welded wheels the bodies'
/// `body_contact_force`, else that sum over the other geoms.
fn collision_forces(robot: &Robot, data: &Data, forces: &mut [DVec3]) {
    if robot.welded_wheels.is_empty() {
        for (f, &b) in forces.iter_mut().zip(&robot.collision_bodies) {
            *f = data.body_contact_force[b];
        }
        return;
    }
    forces.iter_mut().for_each(|f| *f = DVec3::ZERO);
    let dt = robot.model.opt.dt;
    for c in &data.contacts {
        if robot.is_welded_wheel_geom(c.geom) {
            continue;
        }
        if let Some(k) = robot.collision_bodies.iter().position(|&b| b == c.body) {
            let l = c.impulse;
            forces[k] += (c.normal * l[0] + c.t1 * l[1] + c.t2 * l[2]) / dt;
        }
    }
}

/// Base position and orientation from `qpos` (body poses in `Data` date from the start of
/// the last physics step).
fn base_pose(data: &Data) -> (DVec3, glam::DMat3) {
    let (p, q) = uprise_sim::model::free_pose(&data.qpos);
    (p, glam::DMat3::from_quat(q.normalize()))
}

/// Read-only context shared by the parallel per-environment work.
struct Ctx<'a> {
    cfg: &'a TaskConfig,
    robot: &'a Robot,
    world: &'a World,
    training: bool,
    reading_len: usize,
    num_obs: usize,
    num_critic_obs: usize,
}

impl Ctx<'_> {
    /// One control step of one environment; returns (reward, episode finished).
    fn advance(&self, e: &mut EnvState, action: &[f32]) -> (f64, bool) {
        let robot = self.robot;
        let model = &robot.model;
        let cfg = self.cfg;
        let nl = robot.leg_dofs.len();
        e.finished = None;
        e.prev_action.copy_from_slice(&e.action);
        for (a, &x) in e.action.iter_mut().zip(action) {
            let noise: f64 = if self.training {
                StandardNormal.sample(&mut e.rng)
            } else {
                0.0
            };
            *a = (x as f64 + cfg.randomization.action_noise * noise).clamp(-100.0, 100.0) as f32;
        }
        // Targets: s_p a_p + q_default for legs, s_v a_v (+ 0) for wheels.
        for (k, &d) in robot.leg_dofs.iter().enumerate() {
            e.data.ctrl[d] =
                robot.leg_action_scale[k] * e.action[k] as f64 + robot.default_leg_pos[k];
        }
        for (k, &d) in robot.wheel_dofs.iter().enumerate() {
            e.data.ctrl[d] = robot.settings.wheels.action_scale * e.action[nl + k] as f64;
        }
        let substeps = cfg.episode.substeps;
        let every = ((cfg.observation.history_spacing_s / model.opt.dt).round() as usize).max(1);
        let len = self.reading_len;
        for s in 0..substeps {
            step(model, &mut e.data, self.world);
            if (s + 1) % every == 0 {
                // Newest reading first.
                let total = e.readings.len();
                e.readings.copy_within(0..total - len, len);
                read_sensors(robot, cfg, &e.data, &mut e.scratch.reading);
                e.readings[..len].copy_from_slice(&e.scratch.reading);
            }
        }
        e.step += 1;
        let t = e.step as f64 * cfg.episode.control_dt;

        // --- rewards ------------------------------------------------------------------------
        let Scratch {
            dev,
            vel,
            acc,
            tau,
            wheel,
            forces,
            ..
        } = &mut e.scratch;
        for (k, &d) in robot.leg_dofs.iter().enumerate() {
            dev[k] = e.data.qpos[model.dof_qposadr(d)] - robot.default_leg_pos[k];
            vel[k] = e.data.qvel[d];
            acc[k] = (vel[k] - e.prev_leg_vel[k]) / cfg.episode.control_dt;
            tau[k] = e.data.qfrc_actuator[d];
        }
        e.prev_leg_vel.copy_from_slice(vel);
        for (k, &d) in robot.wheel_dofs.iter().enumerate() {
            wheel[k] = e.data.qvel[d];
        }
        collision_forces(robot, &e.data, forces);
        let wheels_on_ground = if robot.welded_wheels.is_empty() {
            !robot.wheel_dofs.is_empty()
                && robot
                    .wheel_dofs
                    .iter()
                    .all(|&d| e.data.body_contact_force[model.dof_body[d]].length() > 1e-6)
        } else {
            // A welded wheel touches where one of its geoms' contacts carries a force.
            robot.welded_wheels.iter().all(|geoms| {
                e.data
                    .contacts
                    .iter()
                    .any(|c| geoms.contains(&c.geom) && c.impulse.iter().any(|&l| l != 0.0))
            })
        };
        let (base_pos, base_rot) = base_pose(&e.data);
        let (ground_h, _) = self.world.height_normal(base_pos.x, base_pos.y);
        let inputs = RewardInputs {
            leg_dev: dev,
            base_height: base_pos.z - ground_h,
            target_height: robot.settings.standing_height,
            gravity_b: base_rot.transpose() * DVec3::new(0.0, 0.0, -1.0),
            collision_forces: forces,
            weight: model.total_mass() * model.gravity().length(),
            wheels_on_ground,
            leg_action: &e.action[..nl],
            prev_leg_action: &e.prev_action[..nl],
            leg_vel: vel,
            leg_acc: acc,
            leg_torque: tau,
            wheel_vel: wheel,
        };
        let mut terms: RewardTerms = reward_terms(&cfg.reward, &inputs);
        if cfg.reward.dt_scaled {
            terms = terms.scaled(cfg.episode.control_dt);
        }
        let ed = episode_factor(&cfg.reward, t, cfg.episode.episode_s);
        let cw = curriculum_weight(&cfg.reward, e.resets);
        let reward = terms.total(ed, cw);
        let raw = terms.as_array();
        for (i, x) in raw.iter().enumerate() {
            // As they enter Eq. 4.
            e.terms[i] = match i {
                0..=3 => ed * x,
                9 => *x,
                _ => cw * x,
            };
        }
        e.ret += reward;
        let done = e.step >= cfg.episode_steps();
        if done {
            let on_terrain = matches!(self.world, World::Terrain(_));
            let success = crate::success::recovered(
                &cfg.success,
                robot.settings.success_height,
                inputs.base_height,
                inputs.leg_dev,
                inputs.leg_vel,
                inputs.gravity_b,
                on_terrain,
            );
            e.finished = Some(EpisodeResult {
                success,
                ret: e.ret,
            });
        }
        (reward, done)
    }

    /// Writes the actor and critic observations of `e`; the previous-action term is
    /// `shown`, or the applied action where that is `None`.
    fn observe(
        &self,
        e: &mut EnvState,
        obs: &mut [f32],
        critic: &mut [f32],
        shown: Option<&[f32]>,
    ) {
        let cfg = &self.cfg.observation;
        let robot = self.robot;
        let nl = robot.leg_dofs.len();
        let nw = robot.wheel_dofs.len();
        let lin = if cfg.base_lin_vel { 3 } else { 0 };
        // Noise std of each reading entry (after scaling), zero on joint positions.
        let std = &mut e.scratch.noise_std;
        let mut i = 0;
        for _ in 0..3 {
            std[i] = cfg.noise_ang_vel * cfg.scale_ang_vel;
            i += 1;
        }
        for _ in 0..lin {
            std[i] = cfg.noise_lin_vel * cfg.scale_lin_vel;
            i += 1;
        }
        for _ in 0..3 {
            std[i] = cfg.noise_gravity;
            i += 1;
        }
        for _ in 0..nl {
            std[i] = 0.0;
            i += 1;
        }
        for _ in 0..nl {
            std[i] = cfg.noise_joint_vel * cfg.scale_joint_vel;
            i += 1;
        }
        for _ in 0..nw {
            std[i] = cfg.noise_wheel_vel * cfg.scale_joint_vel;
            i += 1;
        }
        let len = self.reading_len;
        let mut o = 0;
        for (j, x) in e.readings.iter().enumerate() {
            let noise: f64 = if self.training && std[j % len] > 0.0 {
                StandardNormal.sample(&mut e.rng)
            } else {
                0.0
            };
            obs[o] = (x + std[j % len] * noise) as f32;
            o += 1;
        }
        let last_action = shown.unwrap_or(&e.action);
        if cfg.previous_action {
            for a in last_action {
                obs[o] = *a;
                o += 1;
            }
        }
        debug_assert_eq!(o, self.num_obs);

        // Critic: clean readings (with linear velocity even when the actor has none).
        let data = &e.data;
        let model = &robot.model;
        let hist = self.cfg.observation.history + 1;
        let mut c = 0;
        let (base_pos, rot) = base_pose(data);
        for h in 0..hist {
            let r = &e.readings[h * len..(h + 1) * len];
            critic[c..c + 3]
                .iter_mut()
                .zip(&r[0..3])
                .for_each(|(d, s)| *d = *s as f32);
            c += 3;
            if cfg.base_lin_vel {
                critic[c..c + 3]
                    .iter_mut()
                    .zip(&r[3..6])
                    .for_each(|(d, s)| *d = *s as f32);
            } else {
                let v = rot.transpose() * DVec3::from_slice(&data.qvel[0..3]) * cfg.scale_lin_vel;
                critic[c..c + 3]
                    .iter_mut()
                    .zip(v.to_array())
                    .for_each(|(d, s)| *d = s as f32);
            }
            c += 3;
            for x in &r[3 + lin..] {
                critic[c] = *x as f32;
                c += 1;
            }
        }
        for a in last_action {
            critic[c] = *a;
            c += 1;
        }
        // The forces the body-collision penalty sees.
        let forces = &mut e.scratch.forces;
        collision_forces(robot, data, forces);
        for &f in forces.iter() {
            for x in f.to_array() {
                critic[c] = (x * cfg.scale_contact_force) as f32;
                c += 1;
            }
            critic[c] = if f.length() > 1e-6 { 1.0 } else { 0.0 };
            c += 1;
        }
        // Vector to go: commanded leg targets minus positions.
        for &d in robot.leg_dofs.iter() {
            critic[c] = (data.ctrl[d] - data.qpos[model.dof_qposadr(d)]) as f32;
            c += 1;
        }
        let (gh, _) = self.world.height_normal(base_pos.x, base_pos.y);
        critic[c] = (base_pos.z - gh) as f32;
        c += 1;
        for x in [
            e.dr.friction,
            e.dr.base_mass,
            e.dr.link_mass,
            e.dr.kp,
            e.dr.kd,
        ] {
            critic[c] = x as f32;
            c += 1;
        }
        // The reward depends on time through `ed` and on the curriculum through `cw`, so the
        // value does too: without them the critic cannot tell an episode's start from its end.
        critic[c] = e.step as f32 / self.cfg.episode_steps() as f32;
        critic[c + 1] = curriculum_weight(&self.cfg.reward, e.resets) as f32;
        c += 2;
        debug_assert_eq!(c, self.num_critic_obs);
    }
}

/// Appends a ChaCha generator's full state (key, stream, position in the stream).
pub fn write_rng(w: &mut StateWriter, rng: &ChaCha8Rng) {
    w.raw(&rng.get_seed());
    w.u64(rng.get_stream());
    let pos = rng.get_word_pos();
    w.u64(pos as u64);
    w.u64((pos >> 64) as u64);
}

/// Reads a generator written by [`write_rng`].
pub fn read_rng(r: &mut StateReader, what: &str) -> Result<ChaCha8Rng, StateError> {
    let seed: [u8; 32] = r.raw(32, what)?.try_into().expect("32 bytes");
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(r.u64(what)?);
    let lo = r.u64(what)? as u128;
    let hi = r.u64(what)? as u128;
    rng.set_word_pos(lo | hi << 64);
    Ok(rng)
}

/// First bytes of an environment snapshot; the last is its version (1 had no pool contact
/// forces: they read as zero).
const SNAPSHOT_MAGIC: &[u8] = b"uprise-env-2";

/// A snapshot's version and environment count, its first fields.
fn read_snapshot_header(r: &mut StateReader) -> Result<(u32, usize), StateError> {
    let version = match r.raw(SNAPSHOT_MAGIC.len(), "header").ok() {
        Some(b"uprise-env-1") => 1,
        Some(h) if h == SNAPSHOT_MAGIC => 2,
        _ => return Err(StateError("not an uprise environment snapshot".into())),
    };
    Ok((version, r.u64("environment count")? as usize))
}

impl RecoveryEnv {
    /// Everything that carries this batch from one step to the next (simulator states, RNGs,
    /// histories, curriculum counters, the fall pool, the current observations), so that
    /// [`RecoveryEnv::load_state`] continues bit for bit.
    pub fn save_state(&self) -> Vec<u8> {
        let mut w = StateWriter::default();
        w.raw(SNAPSHOT_MAGIC);
        w.u64(self.envs.len() as u64);
        for e in &self.envs {
            e.data.save_state(&mut w);
            write_rng(&mut w, &e.rng);
            w.u64(e.step as u64);
            w.u64(e.resets as u64);
            w.f32s(&e.action);
            w.f32s(&e.prev_action);
            w.f64s(&e.prev_leg_vel);
            w.f64s(&e.readings);
            let dr = e.dr;
            w.f64s(&[dr.base_mass, dr.link_mass, dr.friction, dr.kp, dr.kd]);
            w.f64s(&[e.origin.0, e.origin.1, e.ret]);
            w.f64s(&e.terms);
            let fin = e.finished.map(|r| [1.0, r.success as u8 as f64, r.ret]);
            w.f64s(&fin.unwrap_or([0.0; 3]));
        }
        for (k, fall) in self.pool.iter().enumerate() {
            w.f64s(&fall.qpos);
            w.f64s(&fall.qvel);
            fall.contact_force.iter().for_each(|f| w.vec3(*f));
            write_rng(&mut w, &self.pool_rng[k]);
            w.u64(self.uses[k] as u64);
        }
        w.f32s(&self.obs);
        w.f32s(&self.critic_obs);
        w.f32s(&self.rewards);
        let dones: Vec<f32> = self.dones.iter().map(|d| *d as u8 as f32).collect();
        w.f32s(&dones);
        w.f64s(&self.term_means);
        w.bytes
    }

    /// The number of environments a [`RecoveryEnv::save_state`] snapshot holds (none if it
    /// is not one), read without building a batch for it.
    pub fn snapshot_envs(bytes: &[u8]) -> Option<usize> {
        read_snapshot_header(&mut StateReader::new(bytes))
            .ok()
            .map(|(_, n)| n)
    }

    /// Restores a [`RecoveryEnv::save_state`] snapshot into a batch built with the same
    /// robot, configuration and size. Nothing changes unless the whole snapshot reads.
    pub fn load_state(&mut self, bytes: &[u8]) -> Result<(), StateError> {
        let mut r = StateReader::new(bytes);
        let (version, n) = read_snapshot_header(&mut r)?;
        if n != self.envs.len() {
            return Err(StateError(format!(
                "snapshot of {n} environments, this batch has {}",
                self.envs.len()
            )));
        }
        let mut envs = self.envs.clone();
        for e in envs.iter_mut() {
            e.data.load_state(&mut r)?;
            e.rng = read_rng(&mut r, "env rng")?;
            e.step = r.u64("episode step")? as usize;
            e.resets = r.u64("resets")? as u32;
            r.f32s(&mut e.action, "action")?;
            r.f32s(&mut e.prev_action, "previous action")?;
            r.f64s(&mut e.prev_leg_vel, "previous leg velocity")?;
            r.f64s(&mut e.readings, "readings")?;
            let mut dr = [0.0; 5];
            r.f64s(&mut dr, "randomisation")?;
            e.dr = Randomization {
                base_mass: dr[0],
                link_mass: dr[1],
                friction: dr[2],
                kp: dr[3],
                kd: dr[4],
            };
            let mut x = [0.0; 3];
            r.f64s(&mut x, "origin and return")?;
            e.origin = (x[0], x[1]);
            e.ret = x[2];
            r.f64s(&mut e.terms, "reward terms")?;
            r.f64s(&mut x, "finished episode")?;
            e.finished = (x[0] != 0.0).then_some(EpisodeResult {
                success: x[1] != 0.0,
                ret: x[2],
            });
        }
        let mut pool = self.pool.clone();
        let mut pool_rng = self.pool_rng.clone();
        let mut uses = self.uses.clone();
        for k in 0..n {
            r.f64s(&mut pool[k].qpos, "pool qpos")?;
            r.f64s(&mut pool[k].qvel, "pool qvel")?;
            if version >= 2 {
                for f in pool[k].contact_force.iter_mut() {
                    *f = r.vec3("pool contact force")?;
                }
            } else {
                pool[k]
                    .contact_force
                    .iter_mut()
                    .for_each(|f| *f = DVec3::ZERO);
            }
            pool_rng[k] = read_rng(&mut r, "pool rng")?;
            uses[k] = r.u64("pool slot uses")? as usize;
        }
        let mut obs = self.obs.clone();
        let mut critic_obs = self.critic_obs.clone();
        let mut rewards = self.rewards.clone();
        let mut dones = vec![0.0f32; n];
        let mut term_means = self.term_means;
        r.f32s(&mut obs, "observations")?;
        r.f32s(&mut critic_obs, "critic observations")?;
        r.f32s(&mut rewards, "rewards")?;
        r.f32s(&mut dones, "dones")?;
        r.f64s(&mut term_means, "term means")?;
        if !r.at_end() {
            return Err(StateError("trailing bytes after the snapshot".into()));
        }
        self.envs = envs;
        self.pool = pool;
        self.pool_rng = pool_rng;
        self.uses = uses;
        self.obs = obs;
        self.critic_obs = critic_obs;
        self.rewards = rewards;
        self.dones = dones.iter().map(|d| *d != 0.0).collect();
        self.term_means = term_means;
        Ok(())
    }
}
