//! `uprise eval`: a policy's deterministic (mean-action) recovery on N random falls, run in
//! lock-step batches, written as a results folder that `uprise report` turns into the paper's
//! tables and figures:
//!
//! - `metrics.json`: the summary (success rate with its 95% interval, torque, per-joint peak
//!   speed and torque against the limits, success per terrain, pushes), and what was run;
//! - `episodes.csv`: one row per episode (success, final height, joint deviation, joint speed,
//!   torque, time to recover, the initial state: orientation, projected gravity, each leg's
//!   deviation and ground contact);
//! - `pushes.csv`: one row per push (with `--pushes N`);
//! - `traces.safetensors`: per-step base height `[episodes][steps + 1]`, the action sequence
//!   `[episodes][recovery steps][actions]`, per-joint peak speed, peak and mean |torque|
//!   `[episodes][leg joints]`;
//! - `run.txt`: the command, wall time and commit (kept out of `metrics.json`, which is
//!   identical across runs of the same inputs).
//!
//! Everything is written into a temporary folder beside the target and renamed at the end, so
//! a failure leaves nothing half-written. Episode `i` is environment `i % batch` of batch
//! `i / batch`; results depend on the seed and the batch size, not on the thread count.

use std::collections::HashMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use crate::trajectory::wheel_name;
use clap::Args;
use glam::{DMat3, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};
use uprise_learn::policy::Policy;
use uprise_robot::{Robot, WheelMode};
use uprise_sim::model::{free_pose, Options};
use uprise_sim::{Data, Ground, Plane, Terrain, TerrainConfig, TerrainKind};
use uprise_task::config::SuccessConfig;
use uprise_task::{RecoveryEnv, TaskConfig, World};

/// The `format` of `metrics.json`.
pub const RESULTS_FORMAT: &str = "uprise-eval-1";

/// The terrain names `--terrain` takes: the six kinds and `mixed` (the five non-flat ones).
pub const TERRAINS: [&str; 7] = [
    "flat",
    "boxes",
    "rough",
    "slopes",
    "stairs",
    "stairs-inv",
    "mixed",
];

/// Arguments of `uprise eval`.
#[derive(Args, Clone, Debug)]
pub struct EvalArgs {
    /// Policy file, or a folder holding `policy.safetensors` (a run, or one under policies/).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Run folder: shortcut for `--policy DIR/policy.safetensors`.
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Robot (built-in name or settings file); default: the policy's.
    #[arg(long)]
    pub robot: Option<String>,
    /// Random falls to evaluate.
    #[arg(long, default_value_t = 2048)]
    pub episodes: usize,
    /// flat, boxes, rough, slopes, stairs, stairs-inv, or mixed (the five non-flat ones).
    #[arg(long, default_value = "flat")]
    pub terrain: String,
    /// Terrain difficulty in [0, 1] (interpolates the paper's ranges).
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    pub difficulty: f64,
    /// active or fixed; default: the policy's.
    #[arg(long)]
    pub wheels: Option<String>,
    /// Seed of the falls, terrain and pushes.
    #[arg(long, default_value_t = 12345)]
    pub seed: u64,
    /// Results folder (must not exist); default runs/eval-ROBOT-TERRAIN-WHEELS-SECONDS.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Environments stepped together (episodes run in batches of this many, at most
    /// --episodes). The falls depend on it: the same seed and batch give the same falls.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Episode length in seconds; default: the policy's task (the paper's 5 s).
    #[arg(long)]
    pub episode_s: Option<f64>,
    /// Keep the training's action/observation noise and domain randomisation.
    #[arg(long)]
    pub stochastic: bool,
    /// Change one of the policy's task settings for this evaluation, e.g. `--set
    /// task.observation.noise_joint_vel=0` with --stochastic (recorded in metrics.json).
    #[arg(long = "set", value_name = "task.KEY=VALUE")]
    pub set: Vec<String>,
    /// Pushes per episode after the recovery phase (0: none), without reset.
    #[arg(long, default_value_t = 0)]
    pub pushes: usize,
    /// Push: horizontal base velocity change (m/s), random direction.
    #[arg(long, default_value_t = 1.0)]
    pub push_speed: f64,
    /// Push: base angular velocity change (rad/s), random axis.
    #[arg(long, default_value_t = 0.0)]
    pub push_spin: f64,
    /// Seconds from one push to the next (the time it has to recover; 2, as `report --eval`
    /// and every documented push evaluation use).
    #[arg(long, default_value_t = 2.0)]
    pub push_interval: f64,
}

impl EvalArgs {
    /// `uprise eval`'s defaults with `policy` set.
    pub fn for_policy(policy: &Path) -> EvalArgs {
        EvalArgs {
            policy: Some(policy.to_path_buf()),
            run: None,
            robot: None,
            episodes: 2048,
            terrain: "flat".into(),
            difficulty: 0.5,
            wheels: None,
            seed: 12345,
            out: None,
            batch: 256,
            episode_s: None,
            stochastic: false,
            set: Vec::new(),
            pushes: 0,
            push_speed: 1.0,
            push_spin: 0.0,
            push_interval: 2.0,
        }
    }
}

// ------------------------------------------------------------------------------------------
// Policy loading
// ------------------------------------------------------------------------------------------

/// Loads a policy file (errors name the file and what is wrong).
pub fn load_policy(path: &Path) -> Result<Policy, String> {
    Policy::load(path).map_err(|e| e.to_string())
}

/// The robot a policy runs on: `given` (`--robot`), else the one recorded in the policy. A
/// recorded settings file that is not here (a run trained from a copied `.toml`) says so
/// and how to choose another.
pub fn policy_robot(
    policy: &Policy,
    policy_path: &Path,
    given: Option<&str>,
    wheels: WheelMode,
) -> Result<Robot, String> {
    let name = given.unwrap_or(&policy.meta.robot);
    let robot = Robot::load(name, wheels, Options::default()).map_err(|e| match (given, &e) {
        (None, uprise_robot::RobotError::Missing(..)) => {
            // A kept policy carries its settings file beside it (policies/*/kyon.toml).
            let beside = Path::new(&policy.meta.robot)
                .file_name()
                .map(|f| policy_path.with_file_name(f))
                .filter(|p| p.exists());
            let hint = match beside {
                Some(p) => format!("pass --robot {} (the copy beside the policy)", p.display()),
                None => "pass --robot with that robot's settings file or built-in name".into(),
            };
            format!(
                "{}: trained with the robot settings file {}, which is not here; {hint}",
                policy_path.display(),
                policy.meta.robot
            )
        }
        (None, uprise_robot::RobotError::Unknown(..)) => format!(
            "{}: metadata 'robot': {e}; pass --robot to evaluate it on another",
            policy_path.display()
        ),
        (Some(_), uprise_robot::RobotError::Unknown(..)) => format!("--robot: {e}"),
        _ => e.to_string(),
    })?;
    // Another robot with the same sizes runs silently otherwise (another motor model of
    // the same robot is a fair use, so this is a note, not an error).
    let trained = uprise_robot::robot::robot_name(&policy.meta.robot);
    if given.is_some() && trained != robot.name {
        println!(
            "note: {} was trained on robot '{trained}' ({}); running it as '{}'",
            policy_path.display(),
            policy.meta.robot,
            robot.name
        );
    } else if let Some(f) = policy
        .meta
        .robot_fingerprint
        .as_ref()
        .filter(|f| **f != robot.fingerprint())
    {
        println!(
            "note: the URDF or settings of robot '{}' changed since {} was trained on it \
             (fingerprint {f}, now {})",
            robot.name,
            policy_path.display(),
            robot.fingerprint()
        );
    }
    Ok(robot)
}

/// Refuses a policy whose observation or action size is not what `robot` under `task` gives
/// (`uprise_task::Sizes`), before anything is simulated or printed.
pub fn check_sizes(
    policy: &Policy,
    file: &Path,
    robot: &Robot,
    task: &TaskConfig,
) -> Result<(), String> {
    match size_mismatch(policy, robot, task) {
        Some(m) => Err(format!("{}: {m}", file.display())),
        None => Ok(()),
    }
}

/// What is wrong with `policy`'s sizes for `robot` under `task`, if anything.
fn size_mismatch(policy: &Policy, robot: &Robot, task: &TaskConfig) -> Option<String> {
    let want = uprise_task::Sizes::of(task, robot);
    if (policy.num_obs(), policy.num_actions()) == (want.num_obs, want.num_actions) {
        return None;
    }
    Some(format!(
        "the policy takes {} observations and gives {} actions, but robot '{}' with {} \
         wheels and this task have {} and {} (the policy was trained for '{}' with {} wheels)",
        policy.num_obs(),
        policy.num_actions(),
        robot.name,
        wheel_name(robot.wheels),
        want.num_obs,
        want.num_actions,
        policy.meta.robot,
        wheel_name(policy.meta.wheels)
    ))
}

// ------------------------------------------------------------------------------------------
// What is evaluated
// ------------------------------------------------------------------------------------------

/// Pushes after the recovery phase: every `interval_s`, a velocity change of the base.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PushSpec {
    /// Pushes per episode (0: none).
    pub count: usize,
    /// Horizontal linear velocity change (m/s), uniform random direction.
    pub speed: f64,
    /// Angular velocity change (rad/s), uniform random axis.
    pub spin: f64,
    /// Time from one push to the next (s).
    pub interval_s: f64,
}

/// One evaluation's inputs.
pub struct EvalSpec {
    /// The robot.
    pub robot: Arc<Robot>,
    /// The ground.
    pub world: Arc<World>,
    /// The `--terrain` name.
    pub terrain: String,
    /// Terrain difficulty.
    pub difficulty: f64,
    /// The task (the policy's, with the episode length to evaluate).
    pub task: TaskConfig,
    /// Episodes.
    pub episodes: usize,
    /// Environments per batch.
    pub batch: usize,
    /// Seed.
    pub seed: u64,
    /// Training noise and randomisation on.
    pub stochastic: bool,
    /// Pushes after recovery.
    pub pushes: PushSpec,
}

/// The most memory an evaluation's per-step traces may take. They are held until written,
/// and writing copies them twice more (their bytes, then the file's), so the peak is about
/// three times this.
const MAX_TRACE_BYTES: f64 = 4e9;

impl EvalSpec {
    /// Control steps of the recovery phase, of the whole episode with its push windows, and
    /// of one push window (0 without pushes).
    pub fn steps(&self) -> (usize, usize, usize) {
        let recovery = self.task.episode_steps();
        let window = if self.pushes.count > 0 {
            ((self.pushes.interval_s / self.task.episode.control_dt).round() as usize).max(1)
        } else {
            0
        };
        (
            recovery,
            recovery.saturating_add(self.pushes.count.saturating_mul(window)),
            window,
        )
    }

    /// Refuses an evaluation whose traces would not fit in memory, naming what sizes them.
    pub fn check_size(&self) -> Result<(), String> {
        let (recovery, total, _) = self.steps();
        let na = (self.robot.leg_dofs.len() + self.robot.wheel_dofs.len()) as f64;
        let n = self.episodes as f64;
        // f32 base heights over every step, f32 actions over the recovery phase.
        let bytes = 4.0 * n * (total as f64 + 1.0) + 4.0 * n * recovery as f64 * na;
        if bytes <= MAX_TRACE_BYTES {
            return Ok(());
        }
        let pushes = if self.pushes.count > 0 {
            format!(
                " and {} push{} every {} s (--pushes, --push-interval)",
                self.pushes.count,
                if self.pushes.count == 1 { "" } else { "es" },
                self.pushes.interval_s
            )
        } else {
            String::new()
        };
        Err(format!(
            "{} (--episodes) of {} control steps each (the {} s episode (--episode-s){pushes}) need {:.1} GB \
             of traces, more than the {:.0} GB an evaluation may hold: evaluate fewer or shorter \
             episodes",
            crate::count_of(self.episodes, "episode"),
            total,
            self.task.episode.episode_s,
            bytes / 1e9,
            MAX_TRACE_BYTES / 1e9
        ))
    }
}

/// Builds the ground for a `--terrain` name: flat ground, or tiles of the named kind (four
/// tiles) or of the five non-flat kinds (`mixed`, two tiles each); environment `k` falls onto
/// tile `k % tiles`.
pub fn build_world(terrain: &str, difficulty: f64, seed: u64) -> Result<World, String> {
    if !(0.0..=1.0).contains(&difficulty) {
        return Err(format!("--difficulty must be in [0, 1], got {difficulty}"));
    }
    let (kinds, rows, cols) = match terrain {
        "flat" => return Ok(World::Flat(Plane::flat())),
        "mixed" => (TerrainKind::ALL[1..].to_vec(), 2, 5),
        name => match TerrainKind::parse(name) {
            Some(k) => (vec![k], 1, 4),
            None => {
                return Err(format!(
                    "unknown terrain '{terrain}': use one of {}",
                    TERRAINS.join(", ")
                ))
            }
        },
    };
    Ok(World::Terrain(Terrain::generate(
        &kinds,
        difficulty,
        rows,
        cols,
        seed,
        &TerrainConfig::default(),
    )))
}

/// Name of the terrain under environment `k`.
fn terrain_of(world: &World, k: usize) -> &'static str {
    match world {
        World::Flat(_) => "flat",
        World::Terrain(t) => t.kinds[k % t.tiles()].name(),
    }
}

// ------------------------------------------------------------------------------------------
// Per-step measurements
// ------------------------------------------------------------------------------------------

/// The quantities of the success criterion in one state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EndState {
    /// Base height above the ground under it (m).
    pub height: f64,
    /// Largest |leg joint - default| (rad).
    pub max_joint_dev: f64,
    /// Largest |leg joint speed| (rad/s), wheels excluded.
    pub max_joint_speed: f64,
    /// Projected-gravity error `sum_i |g_i - (0, 0, -1)_i|`.
    pub gravity_error: f64,
    /// The paper's criterion for this ground (flat: height, deviation, speed; terrain:
    /// deviation and orientation).
    pub success: bool,
}

/// Measures `data` against the criterion (the same inputs `RecoveryEnv` judges with).
pub fn end_state(robot: &Robot, world: &World, cfg: &SuccessConfig, data: &Data) -> EndState {
    let model = &robot.model;
    let (pos, quat) = free_pose(&data.qpos);
    let rot = DMat3::from_quat(quat.normalize());
    let (gh, _) = world.height_normal(pos.x, pos.y);
    let dev: Vec<f64> = robot
        .leg_dofs
        .iter()
        .enumerate()
        .map(|(i, &d)| data.qpos[model.dof_qposadr(d)] - robot.default_leg_pos[i])
        .collect();
    let vel: Vec<f64> = robot.leg_dofs.iter().map(|&d| data.qvel[d]).collect();
    let g = rot.transpose() * DVec3::new(0.0, 0.0, -1.0);
    let err = g - DVec3::new(0.0, 0.0, -1.0);
    let success = uprise_task::success::recovered(
        cfg,
        robot.settings.success_height,
        pos.z - gh,
        &dev,
        &vel,
        g,
        matches!(world, World::Terrain(_)),
    );
    EndState {
        height: pos.z - gh,
        max_joint_dev: dev.iter().fold(0.0, |a, d| a.max(d.abs())),
        max_joint_speed: vel.iter().fold(0.0, |a, v| a.max(v.abs())),
        gravity_error: err.x.abs() + err.y.abs() + err.z.abs(),
        success,
    }
}

/// Tracks the start of the current unbroken run of steps that pass the criterion: the time
/// to recover is when the final run began.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Streak {
    since: Option<usize>,
}

impl Streak {
    /// Records whether step `step` passed.
    pub fn update(&mut self, step: usize, ok: bool) {
        if !ok {
            self.since = None;
        } else if self.since.is_none() {
            self.since = Some(step);
        }
    }

    /// First step of the current run of passes, if the last step passed.
    pub fn since(&self) -> Option<usize> {
        self.since
    }
}

/// The legs of a robot: each leg joint's and each body's leg (the child of the base it hangs
/// from), and short leg names (the bodies' names without their common prefix and suffix:
/// `FL_hip` .. `RR_hip` give `FL` .. `RR`).
#[derive(Clone, Debug)]
pub struct Legs {
    /// Leg names.
    pub names: Vec<String>,
    /// Leg of each leg dof (index into `names`), in `robot.leg_dofs` order.
    pub of_dof: Vec<usize>,
    /// Leg of each body, `None` for the base.
    pub of_body: Vec<Option<usize>>,
}

impl Legs {
    /// The legs of `robot`.
    pub fn of(robot: &Robot) -> Legs {
        let model = &robot.model;
        let base = robot.base_body;
        let mut roots: Vec<usize> = Vec::new();
        let mut of_body = vec![None; model.nbody()];
        for (b, slot) in of_body.iter_mut().enumerate() {
            if b == base {
                continue;
            }
            let mut r = b;
            while model.body_parent[r] != base && r != 0 {
                r = model.body_parent[r];
            }
            let leg = match roots.iter().position(|&x| x == r) {
                Some(i) => i,
                None => {
                    roots.push(r);
                    roots.len() - 1
                }
            };
            *slot = Some(leg);
        }
        let full: Vec<String> = roots.iter().map(|&r| model.body_name[r].clone()).collect();
        let short = short_names(&full);
        // Legs in name order (FL, FR, RL, RR), whatever the URDF's order.
        let mut order: Vec<usize> = (0..short.len()).collect();
        order.sort_by(|&a, &b| short[a].cmp(&short[b]));
        let mut rank = vec![0; short.len()];
        for (i, &o) in order.iter().enumerate() {
            rank[o] = i;
        }
        for slot in of_body.iter_mut() {
            *slot = slot.map(|l| rank[l]);
        }
        let of_dof = robot
            .leg_dofs
            .iter()
            .map(|&d| of_body[model.dof_body[d]].unwrap_or(0))
            .collect();
        Legs {
            names: order.iter().map(|&o| short[o].clone()).collect(),
            of_dof,
            of_body,
        }
    }
}

fn short_names(full: &[String]) -> Vec<String> {
    if full.len() < 2 {
        return full.to_vec();
    }
    let first = full[0].as_bytes();
    let pre = (0..first.len())
        .take_while(|&i| full.iter().all(|s| s.as_bytes().get(i) == Some(&first[i])))
        .count();
    let suf = (0..first.len())
        .take_while(|&i| {
            full.iter().all(|s| {
                let b = s.as_bytes();
                b.len() > i && b[b.len() - 1 - i] == first[first.len() - 1 - i]
            })
        })
        .count();
    let short: Vec<String> = full
        .iter()
        .map(|s| {
            let end = s.len().saturating_sub(suf).max(pre);
            s.get(pre..end).unwrap_or("").trim_matches('_').to_string()
        })
        .collect();
    let unique = short
        .iter()
        .enumerate()
        .all(|(i, a)| !a.is_empty() && short[..i].iter().all(|b| b != a));
    if unique {
        short
    } else {
        full.to_vec()
    }
}

/// How an episode started.
#[derive(Clone, Debug, PartialEq)]
pub struct InitialState {
    /// Base orientation (w, x, y, z).
    pub quat: [f64; 4],
    /// Projected gravity in the base frame.
    pub gravity: [f64; 3],
    /// Base height above the ground (m).
    pub height: f64,
    /// `upright`, `upside-down`, `left-side`, `right-side`, `nose-down` or `tail-down`.
    pub orientation: &'static str,
    /// Per leg: norm of its joints' deviation from the default pose (rad).
    pub leg_dev: Vec<f64>,
    /// Per leg: whether any of its geoms is within 2 cm of the ground.
    pub leg_on_ground: Vec<bool>,
}

/// Orientation class of a projected gravity `g` (base frame: x forward, y left, z up).
pub fn orientation_class(g: DVec3) -> &'static str {
    if g.z < -0.7 {
        "upright"
    } else if g.z > 0.7 {
        "upside-down"
    } else if g.y.abs() >= g.x.abs() {
        // Gravity along +y: the left side is down.
        if g.y > 0.0 {
            "left-side"
        } else {
            "right-side"
        }
    } else if g.x > 0.0 {
        "nose-down"
    } else {
        "tail-down"
    }
}

/// The initial state of `data` (body poses current, as after a reset).
fn initial_state(robot: &Robot, world: &World, legs: &Legs, data: &Data) -> InitialState {
    let model = &robot.model;
    let (pos, quat) = free_pose(&data.qpos);
    let q = quat.normalize();
    let g = DMat3::from_quat(q).transpose() * DVec3::new(0.0, 0.0, -1.0);
    let (gh, _) = world.height_normal(pos.x, pos.y);
    let mut dev2 = vec![0.0; legs.names.len()];
    for (i, &d) in robot.leg_dofs.iter().enumerate() {
        let x = data.qpos[model.dof_qposadr(d)] - robot.default_leg_pos[i];
        dev2[legs.of_dof[i]] += x * x;
    }
    let mut ground = vec![false; legs.names.len()];
    for geom in &model.geoms {
        let Some(leg) = legs.of_body[geom.body] else {
            continue;
        };
        let rot = data.xrot[geom.body] * geom.rot;
        let c = data.xpos[geom.body] + data.xrot[geom.body] * geom.pos;
        let (h, _) = world.height_normal(c.x, c.y);
        if geom.shape.lowest_z(rot, c) - h < 0.02 {
            ground[leg] = true;
        }
    }
    InitialState {
        quat: [q.w, q.x, q.y, q.z],
        gravity: g.to_array(),
        height: pos.z - gh,
        orientation: orientation_class(g),
        leg_dev: dev2.into_iter().map(f64::sqrt).collect(),
        leg_on_ground: ground,
    }
}

// ------------------------------------------------------------------------------------------
// The evaluation
// ------------------------------------------------------------------------------------------

/// One episode's record.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeRecord {
    /// Episode index.
    pub episode: usize,
    /// Terrain kind under it.
    pub terrain: &'static str,
    /// The criterion at the last recovery step.
    pub end: EndState,
    /// Peak |leg joint speed| over the episode (rad/s).
    pub max_joint_speed: f64,
    /// Mean |leg joint torque| over the joints and steps (N m).
    pub mean_abs_torque: f64,
    /// Peak |leg joint torque| (N m).
    pub peak_abs_torque: f64,
    /// Start of the final unbroken run of passing steps (s), when it succeeded.
    pub time_to_recover: Option<f64>,
    /// RMS change of the leg actions from one control step to the next over the episode's
    /// last second: near 0 for a policy holding still, about 1 for one chattering between
    /// targets (the deterministic policy's legs then never come to rest).
    pub final_action_change: f64,
    /// How it started.
    pub init: InitialState,
}

/// [`EpisodeRecord::final_action_change`] of one episode's actions
/// (`[recovery_steps][num_actions]`, leg actions first), over its last `steps` changes.
pub fn final_action_change(actions: &[f32], num_actions: usize, legs: usize, steps: usize) -> f64 {
    let n = actions.len() / num_actions.max(1);
    let from = n.saturating_sub(steps + 1);
    let (mut sum, mut count) = (0.0, 0usize);
    for t in from + 1..n {
        let (prev, now) = (
            &actions[(t - 1) * num_actions..],
            &actions[t * num_actions..],
        );
        for j in 0..legs {
            let d = (now[j] - prev[j]) as f64;
            sum += d * d;
            count += 1;
        }
    }
    if count == 0 {
        0.0
    } else {
        (sum / count as f64).sqrt()
    }
}

/// One push's record.
#[derive(Clone, Debug, PartialEq)]
pub struct PushRecord {
    /// Episode index.
    pub episode: usize,
    /// Push index within the episode.
    pub push: usize,
    /// Time of the push from the episode start (s).
    pub time_s: f64,
    /// Linear velocity change (world frame, m/s).
    pub dv: [f64; 3],
    /// Angular velocity change (base frame, rad/s).
    pub dw: [f64; 3],
    /// Whether the criterion held just before the push.
    pub standing_before: bool,
    /// Whether the criterion holds at the end of its window.
    pub recovered: bool,
    /// From the push to the start of the final run of passing steps (s), when recovered.
    pub time_to_recover: Option<f64>,
    /// Lowest base height in its window (m).
    pub min_height: f64,
}

/// Everything one evaluation measured.
pub struct Evaluation {
    /// Leg joint names.
    pub joints: Vec<String>,
    /// Leg names.
    pub legs: Vec<String>,
    /// Control steps of the recovery phase.
    pub recovery_steps: usize,
    /// Control steps in all (recovery plus push windows).
    pub total_steps: usize,
    /// Action entries per step.
    pub num_actions: usize,
    /// Per episode.
    pub episodes: Vec<EpisodeRecord>,
    /// Per push.
    pub pushes: Vec<PushRecord>,
    /// Base height `[episodes][total_steps + 1]` (the initial state first).
    pub base_height: Vec<f32>,
    /// Mean actions `[episodes][recovery_steps][num_actions]`.
    pub actions: Vec<f32>,
    /// Per-joint peak |speed| `[episodes][joints]` over the recovery phase.
    pub joint_peak_speed: Vec<f32>,
    /// Per-joint peak |torque| `[episodes][joints]`.
    pub joint_peak_torque: Vec<f32>,
    /// Per-joint mean |torque| `[episodes][joints]`.
    pub joint_mean_abs_torque: Vec<f32>,
}

/// Runs `policy` on `spec`; `progress(done, total)` is called after every control step.
pub fn evaluate(
    spec: &EvalSpec,
    policy: &mut Policy,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Evaluation, String> {
    let robot = &*spec.robot;
    let dt = spec.task.episode.control_dt;
    let (recovery_steps, total_steps, window) = spec.steps();
    if spec.episodes == 0 || recovery_steps == 0 {
        return Err("nothing to evaluate: --episodes and the episode length must be > 0".into());
    }
    spec.check_size()?;
    if let Some(m) = size_mismatch(policy, robot, &spec.task) {
        return Err(m);
    }
    // The environment is used as a simulator whose episodes never end on their own: episode
    // boundaries are ours (the recovery phase, then the push windows), so the final state is
    // read before any reset.
    let mut task = spec.task.clone();
    task.episode.episode_s = 1e12;
    // Every evaluated episode starts from its own fall, stochastic or not.
    task.episode.fall_reuse = 1;
    let b = spec.batch.clamp(1, spec.episodes);
    let mut env = RecoveryEnv::try_new(task, spec.robot.clone(), spec.world.clone(), b, spec.seed)?;
    env.training = spec.stochastic;
    let legs = Legs::of(robot);
    let nj = robot.leg_dofs.len();
    let na = env.num_actions;
    let n = spec.episodes;
    let mut out = Evaluation {
        joints: robot.leg_names.clone(),
        legs: legs.names.clone(),
        recovery_steps,
        total_steps,
        num_actions: na,
        episodes: Vec::with_capacity(n),
        pushes: Vec::new(),
        base_height: vec![0.0; n * (total_steps + 1)],
        actions: vec![0.0; n * recovery_steps * na],
        joint_peak_speed: vec![0.0; n * nj],
        joint_peak_torque: vec![0.0; n * nj],
        joint_mean_abs_torque: vec![0.0; n * nj],
    };
    let batches = n.div_ceil(b);
    let mut actions = vec![0.0f32; b * na];
    // Each episode's stretch of `out.actions`, and the steps of its last second.
    let per_episode = recovery_steps * na;
    let last_second = (1.0 / dt).round() as usize;
    let success_cfg = spec.task.success.clone();
    let world = &*spec.world;
    for batch in 0..batches {
        env.reset();
        let take = b.min(n - batch * b);
        let inits: Vec<InitialState> = (0..take)
            .map(|k| initial_state(robot, world, &legs, env.data(k)))
            .collect();
        let mut streak = vec![Streak::default(); take];
        let mut peak_speed = vec![0.0f64; take * nj];
        let mut peak_torque = vec![0.0f64; take * nj];
        let mut sum_torque = vec![0.0f64; take * nj];
        let mut ends: Vec<Option<(EndState, Option<f64>)>> = vec![None; take];
        let mut open_push: Vec<Option<PushRecord>> = vec![None; take];
        for (k, init) in inits.iter().enumerate() {
            let e = batch * b + k;
            out.base_height[e * (total_steps + 1)] = init.height as f32;
        }
        for t in 0..total_steps {
            // --- pushes at the start of each window ------------------------------------------
            if t >= recovery_steps && (t - recovery_steps).is_multiple_of(window) {
                let i = (t - recovery_steps) / window;
                for k in 0..take {
                    let e = batch * b + k;
                    let standing = end_state(robot, world, &success_cfg, env.data(k)).success;
                    let mut rng = ChaCha8Rng::seed_from_u64(
                        spec.seed
                            ^ 0x9E37_79B9_7F4A_7C15u64.wrapping_mul(1 + e as u64)
                            ^ ((i as u64) << 48),
                    );
                    let a = rng.random_range(0.0..std::f64::consts::TAU);
                    let dv = [
                        spec.pushes.speed * a.cos(),
                        spec.pushes.speed * a.sin(),
                        0.0,
                    ];
                    let axis = DVec3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    )
                    .normalize_or(DVec3::X);
                    let dw = (axis * spec.pushes.spin).to_array();
                    let d = env.data_mut(k);
                    for j in 0..3 {
                        d.qvel[j] += dv[j];
                        d.qvel[3 + j] += dw[j];
                    }
                    streak[k] = Streak::default();
                    open_push[k] = Some(PushRecord {
                        episode: e,
                        push: i,
                        time_s: t as f64 * dt,
                        dv,
                        dw,
                        standing_before: standing,
                        recovered: false,
                        time_to_recover: None,
                        min_height: f64::INFINITY,
                    });
                }
            }
            // --- act and step ----------------------------------------------------------------
            policy.act(&env.obs, b, &mut actions);
            if t < recovery_steps {
                for k in 0..take {
                    let e = batch * b + k;
                    let dst = (e * recovery_steps + t) * na;
                    out.actions[dst..dst + na].copy_from_slice(&actions[k * na..(k + 1) * na]);
                }
            }
            env.step(&actions);
            if env.dones.iter().any(|&d| d) {
                return Err("an environment reset during the evaluation (internal error)".into());
            }
            // --- measure ---------------------------------------------------------------------
            for k in 0..take {
                let e = batch * b + k;
                let data = env.data(k);
                let s = end_state(robot, world, &success_cfg, data);
                streak[k].update(t + 1, s.success);
                out.base_height[e * (total_steps + 1) + t + 1] = s.height as f32;
                if t < recovery_steps {
                    for (j, &d) in robot.leg_dofs.iter().enumerate() {
                        let (v, tau) = (data.qvel[d].abs(), data.qfrc_actuator[d].abs());
                        let i = k * nj + j;
                        peak_speed[i] = peak_speed[i].max(v);
                        peak_torque[i] = peak_torque[i].max(tau);
                        sum_torque[i] += tau;
                    }
                }
                if t + 1 == recovery_steps {
                    let ttr = if s.success {
                        streak[k].since().map(|s| s as f64 * dt)
                    } else {
                        None
                    };
                    ends[k] = Some((s, ttr));
                }
                let mut closed = false;
                if let Some(p) = open_push[k].as_mut() {
                    p.min_height = p.min_height.min(s.height);
                    if (t + 1 - recovery_steps).is_multiple_of(window) {
                        // The window ends: judged as the episode's end is.
                        p.recovered = s.success;
                        p.time_to_recover = if s.success {
                            streak[k].since().map(|st| st as f64 * dt - p.time_s)
                        } else {
                            None
                        };
                        closed = true;
                    }
                }
                if closed {
                    out.pushes.extend(open_push[k].take());
                }
            }
            progress(batch * total_steps + t + 1, batches * total_steps);
        }
        for k in 0..take {
            let e = batch * b + k;
            let (end, ttr) = ends[k].ok_or("episode without an end state (internal error)")?;
            let mut sum = 0.0;
            for j in 0..nj {
                let i = k * nj + j;
                out.joint_peak_speed[e * nj + j] = peak_speed[i] as f32;
                out.joint_peak_torque[e * nj + j] = peak_torque[i] as f32;
                let mean = sum_torque[i] / recovery_steps as f64;
                out.joint_mean_abs_torque[e * nj + j] = mean as f32;
                sum += mean;
            }
            let row = &peak_speed[k * nj..(k + 1) * nj];
            out.episodes.push(EpisodeRecord {
                episode: e,
                terrain: terrain_of(world, k),
                end,
                max_joint_speed: row.iter().cloned().fold(0.0, f64::max),
                mean_abs_torque: sum / nj.max(1) as f64,
                peak_abs_torque: peak_torque[k * nj..(k + 1) * nj]
                    .iter()
                    .cloned()
                    .fold(0.0, f64::max),
                time_to_recover: ttr,
                final_action_change: final_action_change(
                    &out.actions[e * per_episode..(e + 1) * per_episode],
                    na,
                    nj,
                    last_second,
                ),
                init: inits[k].clone(),
            });
        }
    }
    out.pushes.sort_by_key(|p| (p.episode, p.push));
    Ok(out)
}

// ------------------------------------------------------------------------------------------
// Summary
// ------------------------------------------------------------------------------------------

/// Wilson score interval (95%) of `k` successes in `n` trials.
pub fn wilson95(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054_f64;
    let (nf, p) = (n as f64, k as f64 / n as f64);
    let denom = 1.0 + z * z / nf;
    let centre = (p + z * z / (2.0 * nf)) / denom;
    let half = z * (p * (1.0 - p) / nf + z * z / (4.0 * nf * nf)).sqrt() / denom;
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

fn mean_std(x: impl Iterator<Item = f64>) -> (f64, f64) {
    let v: Vec<f64> = x.collect();
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / v.len() as f64;
    (m, var.sqrt())
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    })
}

/// Per-joint statistics over the episodes (mean and std across episodes of each episode's
/// peak |speed|, peak |torque| and mean |torque|), against the URDF limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointStats {
    /// Joint name.
    pub name: String,
    /// Velocity limit (rad/s), none when the URDF gives none.
    pub velocity_limit: Option<f64>,
    /// Effort limit (N m; torques are clamped to it), none when the URDF gives none.
    pub effort_limit: Option<f64>,
    /// Mean of the per-episode peak |speed|.
    pub peak_speed_mean: f64,
    /// Std of the per-episode peak |speed|.
    pub peak_speed_std: f64,
    /// Mean of the per-episode peak |torque|.
    pub peak_torque_mean: f64,
    /// Std of the per-episode peak |torque|.
    pub peak_torque_std: f64,
    /// Mean of the per-episode mean |torque|.
    pub mean_abs_torque_mean: f64,
    /// Std of the per-episode mean |torque|.
    pub mean_abs_torque_std: f64,
    /// Episodes whose peak speed exceeded the velocity limit.
    pub speed_violations: usize,
    /// Episodes whose torque reached the effort limit (within 0.1%).
    pub torque_saturations: usize,
}

/// Success on one terrain kind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TerrainStats {
    /// Terrain kind.
    pub terrain: String,
    /// Episodes on it.
    pub episodes: usize,
    /// Successes.
    pub successes: usize,
    /// Success rate.
    pub success_rate: f64,
    /// Wilson 95% interval.
    pub success_ci95: [f64; 2],
}

/// Failures by initial orientation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrientationStats {
    /// Orientation class.
    pub orientation: String,
    /// Episodes that started so.
    pub episodes: usize,
    /// Of which failed.
    pub failures: usize,
}

/// The pushes' summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PushMetrics {
    /// What was pushed.
    pub spec: PushSpec,
    /// Pushes applied.
    pub applied: usize,
    /// Of which while standing (criterion held just before).
    pub standing_before: usize,
    /// Of those, recovered by the end of the window.
    pub recovered: usize,
    /// `recovered / standing_before` (none when it never stood before a push).
    pub recovered_fraction: Option<f64>,
    /// Wilson 95% interval.
    pub recovered_ci95: [f64; 2],
    /// Mean time to recover of the recovered ones (s).
    pub time_to_recover_mean: Option<f64>,
    /// Median time to recover (s).
    pub time_to_recover_median: Option<f64>,
    /// Pushes (any) after which it stood at the end of the window.
    pub recovered_any: usize,
}

/// `metrics.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// [`RESULTS_FORMAT`].
    pub format: String,
    /// Policy file.
    pub policy: String,
    /// Its training iteration.
    pub policy_iteration: usize,
    /// The seed it was trained with (`seed` in the `config.toml` beside the policy file;
    /// none without one): the report pairs policies of the same seed.
    #[serde(default)]
    pub training_seed: Option<u64>,
    /// `ED` (episode factor on) or `baseline`.
    pub label: String,
    /// Robot name.
    pub robot: String,
    /// `active` or `fixed`.
    pub wheels: String,
    /// `dc` when some motor has a torque-speed line (`saturation_effort` in the robot's
    /// settings), `ideal` when every one gives its effort limit at any speed.
    #[serde(default = "ideal_motors")]
    pub motors: String,
    /// The `--terrain` name.
    pub terrain: String,
    /// Terrain difficulty.
    pub difficulty: f64,
    /// `flat` (height, deviation, speed) or `terrain` (deviation, orientation).
    pub criterion: String,
    /// Criterion thresholds.
    pub success_config: SuccessConfig,
    /// Robot's success height (m).
    pub success_height: f64,
    /// Robot's standing height (m).
    pub standing_height: f64,
    /// Seed.
    pub seed: u64,
    /// Episodes.
    pub episodes: usize,
    /// Environments per batch.
    pub batch: usize,
    /// Training noise and randomisation on.
    pub stochastic: bool,
    /// Task settings changed from the policy's (`eval --set`), as given.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub task_set: Vec<String>,
    /// Control period (s).
    pub control_dt: f64,
    /// Control steps of the recovery phase.
    pub recovery_steps: usize,
    /// Control steps in all.
    pub total_steps: usize,
    /// Leg names.
    pub legs: Vec<String>,
    /// Successes.
    pub successes: usize,
    /// Success rate.
    pub success_rate: f64,
    /// Wilson 95% interval.
    pub success_ci95: [f64; 2],
    /// Mean over episodes of the mean |leg joint torque| (N m): the paper's Table II figure.
    pub mean_abs_torque: f64,
    /// Its std over episodes.
    pub mean_abs_torque_std: f64,
    /// Mean final base height (m).
    pub final_height_mean: f64,
    /// Mean time to recover of the successes (s).
    pub time_to_recover_mean: Option<f64>,
    /// Median time to recover (s).
    pub time_to_recover_median: Option<f64>,
    /// Per leg joint.
    pub joints: Vec<JointStats>,
    /// Sum of the joints' speed violations.
    pub speed_violations: usize,
    /// Sum of the joints' torque saturations.
    pub torque_saturations: usize,
    /// Per terrain kind.
    pub by_terrain: Vec<TerrainStats>,
    /// Per initial orientation.
    pub by_orientation: Vec<OrientationStats>,
    /// Pushes, when any.
    pub pushes: Option<PushMetrics>,
    /// The failed episodes by the test they failed (one can fail several).
    #[serde(default)]
    pub failures: Option<FailureCounts>,
    /// Median over episodes of [`EpisodeRecord::final_action_change`].
    #[serde(default)]
    pub final_action_change_median: Option<f64>,
}

/// How the failed episodes failed, test by test (a failure can count under several).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FailureCounts {
    /// Failed episodes.
    pub failed: usize,
    /// Base at or below the success height (flat criterion).
    pub low: usize,
    /// A leg joint more than `joint_deviation` from its default.
    pub joint_off: usize,
    /// A leg joint at `joint_speed` or faster (flat criterion).
    pub joint_moving: usize,
    /// Projected-gravity error at `gravity_error` or more (terrain criterion).
    pub tilted: usize,
    /// Median of the failed episodes' [`EpisodeRecord::final_action_change`].
    pub final_action_change_median: Option<f64>,
}

impl FailureCounts {
    /// Counts `episodes`' failures under the flat criterion, or the terrain one if `terrain`.
    pub fn of(
        episodes: &[EpisodeRecord],
        cfg: &SuccessConfig,
        success_height: f64,
        terrain: bool,
    ) -> FailureCounts {
        let mut c = FailureCounts::default();
        let mut change = Vec::new();
        for e in episodes.iter().filter(|e| !e.end.success) {
            change.push(e.final_action_change);
            let end = &e.end;
            c.failed += 1;
            c.joint_off += (end.max_joint_dev > cfg.joint_deviation) as usize;
            if terrain {
                c.tilted += (end.gravity_error >= cfg.gravity_error) as usize;
            } else {
                c.low += (end.height <= success_height) as usize;
                c.joint_moving += (end.max_joint_speed >= cfg.joint_speed) as usize;
            }
        }
        c.final_action_change_median = median(change);
        c
    }
}

/// One line on how the failures failed, and whether the legs chattered.
fn failure_line(f: &FailureCounts, m: &Metrics) -> String {
    let cfg = &m.success_config;
    let tests = if m.criterion == "terrain" {
        format!(
            "{} a joint > {} rad off, {} tilted (gravity error >= {})",
            f.joint_off, cfg.joint_deviation, f.tilted, cfg.gravity_error
        )
    } else {
        format!(
            "{} at or below {} m, {} a joint > {} rad off, {} a joint >= {} rad/s",
            f.low,
            m.success_height,
            f.joint_off,
            cfg.joint_deviation,
            f.joint_moving,
            cfg.joint_speed
        )
    };
    let change = f
        .final_action_change_median
        .map(|c| {
            format!(
                "; their leg actions change by {c:.3} per step over the last second (median of \
                 each one's RMS; the median episode: {:.3})",
                m.final_action_change_median.unwrap_or(f64::NAN)
            )
        })
        .unwrap_or_default();
    format!("failures: {} ({tests}){change}", f.failed)
}

/// The run's identity for `metrics.json`.
pub struct RunInfo {
    /// Policy file.
    pub policy: String,
    /// Its iteration.
    pub iteration: usize,
    /// Its training seed ([`training_seed`]).
    pub training_seed: Option<u64>,
    /// `ED` or `baseline`.
    pub label: String,
    /// Task settings changed for the evaluation (`--set`).
    pub task_set: Vec<String>,
}

/// The seed the policy in `policy` descends from: `seed` in the run's `config.toml` beside
/// it (`train` writes one into every run folder), or for a fine-tune (`init` there) the seed
/// of the run it started from, so that a fine-tune pairs with its own lineage's baseline.
/// None when there is no such file, it gives no seed, or a fine-tune's start is not here; a
/// policy file carries its task settings but not its seed.
pub fn training_seed(policy: &Path) -> Option<u64> {
    let mut policy = policy.to_path_buf();
    // Fine-tunes of fine-tunes, up to a depth no real lineage reaches (and no loop).
    for _ in 0..16 {
        let config = run_config(&policy)?;
        match config.get("init") {
            Some(init) => policy = PathBuf::from(init.as_str()?),
            None => return config.get("seed")?.as_integer()?.try_into().ok(),
        }
        if !policy.is_file() {
            return None;
        }
    }
    None
}

/// `task` with `task.KEY=VALUE` settings applied, in order (as `train --set` applies them).
pub fn with_task_set(task: TaskConfig, set: &[String]) -> Result<TaskConfig, String> {
    if set.is_empty() {
        return Ok(task);
    }
    let mut table = toml::Table::try_from(&task).map_err(|e| e.to_string())?;
    for s in set {
        let (key, value) = s
            .split_once('=')
            .ok_or_else(|| format!("--set {s}: expected task.KEY=VALUE"))?;
        let key = key.trim().strip_prefix("task.").ok_or_else(|| {
            format!("--set {s}: only the policy's task settings can change (task.KEY=VALUE)")
        })?;
        crate::train::set_key(&mut table, key, value.trim())?;
    }
    serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
        format!(
            "--set: task.{}: {}",
            e.path(),
            uprise_robot::settings::plain_types(e.inner().message())
        )
    })
}

/// Whether the policy in `policy` comes from a fine-tune (`init` in the run's config.toml).
pub fn is_fine_tune(policy: &Path) -> bool {
    run_config(policy).is_some_and(|c| c.contains_key("init"))
}

/// The `config.toml` of the run folder holding `policy`, if there is a readable one.
fn run_config(policy: &Path) -> Option<toml::Table> {
    let text = std::fs::read_to_string(policy.parent()?.join("config.toml")).ok()?;
    text.parse().ok()
}

/// Summarises `ev`.
pub fn summarize(spec: &EvalSpec, info: &RunInfo, ev: &Evaluation) -> Metrics {
    let robot = &*spec.robot;
    let n = ev.episodes.len();
    let nj = ev.joints.len();
    let successes = ev.episodes.iter().filter(|e| e.end.success).count();
    let (tq, tq_std) = mean_std(ev.episodes.iter().map(|e| e.mean_abs_torque));
    let ttr: Vec<f64> = ev
        .episodes
        .iter()
        .filter_map(|e| e.time_to_recover)
        .collect();
    let joints: Vec<JointStats> = (0..nj)
        .map(|j| {
            let d = robot.leg_dofs[j];
            let props = robot.model.dof[d];
            let col = |x: &[f32]| {
                (0..n)
                    .map(move |e| x[e * nj + j] as f64)
                    .collect::<Vec<_>>()
            };
            let (speed, torque, mean_t) = (
                col(&ev.joint_peak_speed),
                col(&ev.joint_peak_torque),
                col(&ev.joint_mean_abs_torque),
            );
            let (sm, ss) = mean_std(speed.iter().cloned());
            let (tm, ts) = mean_std(torque.iter().cloned());
            let (mm, ms) = mean_std(mean_t.iter().cloned());
            JointStats {
                name: ev.joints[j].clone(),
                velocity_limit: props.velocity.is_finite().then_some(props.velocity),
                effort_limit: props.effort.is_finite().then_some(props.effort),
                peak_speed_mean: sm,
                peak_speed_std: ss,
                peak_torque_mean: tm,
                peak_torque_std: ts,
                mean_abs_torque_mean: mm,
                mean_abs_torque_std: ms,
                speed_violations: speed
                    .iter()
                    .filter(|&&v| props.velocity.is_finite() && v > props.velocity)
                    .count(),
                torque_saturations: torque
                    .iter()
                    .filter(|&&t| props.effort.is_finite() && t >= 0.999 * props.effort)
                    .count(),
            }
        })
        .collect();
    let mut kinds: Vec<&str> = Vec::new();
    for e in &ev.episodes {
        if !kinds.contains(&e.terrain) {
            kinds.push(e.terrain);
        }
    }
    kinds.sort_by_key(|k| TERRAINS.iter().position(|t| t == k));
    let by_terrain = kinds
        .iter()
        .map(|k| {
            let eps: Vec<&EpisodeRecord> = ev.episodes.iter().filter(|e| e.terrain == *k).collect();
            let s = eps.iter().filter(|e| e.end.success).count();
            TerrainStats {
                terrain: k.to_string(),
                episodes: eps.len(),
                successes: s,
                success_rate: s as f64 / eps.len() as f64,
                success_ci95: wilson95(s, eps.len()),
            }
        })
        .collect();
    let by_orientation = [
        "upright",
        "upside-down",
        "left-side",
        "right-side",
        "nose-down",
        "tail-down",
    ]
    .iter()
    .map(|o| {
        let eps: Vec<&EpisodeRecord> = ev
            .episodes
            .iter()
            .filter(|e| e.init.orientation == *o)
            .collect();
        OrientationStats {
            orientation: o.to_string(),
            episodes: eps.len(),
            failures: eps.iter().filter(|e| !e.end.success).count(),
        }
    })
    .collect();
    let pushes = (spec.pushes.count > 0).then(|| {
        let standing: Vec<&PushRecord> = ev.pushes.iter().filter(|p| p.standing_before).collect();
        let rec = standing.iter().filter(|p| p.recovered).count();
        let times: Vec<f64> = standing.iter().filter_map(|p| p.time_to_recover).collect();
        PushMetrics {
            spec: spec.pushes,
            applied: ev.pushes.len(),
            standing_before: standing.len(),
            recovered: rec,
            recovered_fraction: (!standing.is_empty()).then(|| rec as f64 / standing.len() as f64),
            recovered_ci95: wilson95(rec, standing.len()),
            time_to_recover_mean: (!times.is_empty())
                .then(|| times.iter().sum::<f64>() / times.len() as f64),
            time_to_recover_median: median(times),
            recovered_any: ev.pushes.iter().filter(|p| p.recovered).count(),
        }
    });
    let terrain_criterion = matches!(&*spec.world, World::Terrain(_));
    let failures = FailureCounts::of(
        &ev.episodes,
        &spec.task.success,
        robot.settings.success_height,
        terrain_criterion,
    );
    Metrics {
        format: RESULTS_FORMAT.into(),
        policy: info.policy.clone(),
        policy_iteration: info.iteration,
        training_seed: info.training_seed,
        label: info.label.clone(),
        robot: robot.name.clone(),
        wheels: wheel_name(robot.wheels).into(),
        motors: motor_name(&robot.model).into(),
        terrain: spec.terrain.clone(),
        difficulty: spec.difficulty,
        criterion: if terrain_criterion {
            "terrain".into()
        } else {
            "flat".into()
        },
        success_config: spec.task.success.clone(),
        success_height: robot.settings.success_height,
        standing_height: robot.settings.standing_height,
        seed: spec.seed,
        episodes: n,
        batch: spec.batch.clamp(1, n.max(1)),
        stochastic: spec.stochastic,
        task_set: info.task_set.clone(),
        control_dt: spec.task.episode.control_dt,
        recovery_steps: ev.recovery_steps,
        total_steps: ev.total_steps,
        legs: ev.legs.clone(),
        successes,
        success_rate: successes as f64 / n.max(1) as f64,
        success_ci95: wilson95(successes, n),
        mean_abs_torque: tq,
        mean_abs_torque_std: tq_std,
        final_height_mean: mean_std(ev.episodes.iter().map(|e| e.end.height)).0,
        time_to_recover_mean: (!ttr.is_empty()).then(|| ttr.iter().sum::<f64>() / ttr.len() as f64),
        time_to_recover_median: median(ttr),
        speed_violations: joints.iter().map(|j| j.speed_violations).sum(),
        torque_saturations: joints.iter().map(|j| j.torque_saturations).sum(),
        joints,
        by_terrain,
        by_orientation,
        pushes,
        failures: Some(failures),
        final_action_change_median: median(
            ev.episodes.iter().map(|e| e.final_action_change).collect(),
        ),
    }
}

// ------------------------------------------------------------------------------------------
// Files
// ------------------------------------------------------------------------------------------

fn opt(x: Option<f64>) -> String {
    x.map(|v| format!("{v:.4}")).unwrap_or_default()
}

/// `episodes.csv`.
fn episodes_csv(ev: &Evaluation) -> String {
    let mut s = String::from(
        "episode,terrain,success,final_height,max_joint_dev,final_joint_speed,gravity_error,max_joint_speed,mean_abs_torque,peak_abs_torque,time_to_recover,init_qw,init_qx,init_qy,init_qz,init_gx,init_gy,init_gz,init_height,init_orientation",
    );
    for l in &ev.legs {
        s.push_str(&format!(",init_dev_{l}"));
    }
    for l in &ev.legs {
        s.push_str(&format!(",init_ground_{l}"));
    }
    s.push_str(",final_action_change\n");
    for e in &ev.episodes {
        let i = &e.init;
        s.push_str(&format!(
            "{},{},{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{}",
            e.episode,
            e.terrain,
            e.end.success as u8,
            e.end.height,
            e.end.max_joint_dev,
            e.end.max_joint_speed,
            e.end.gravity_error,
            e.max_joint_speed,
            e.mean_abs_torque,
            e.peak_abs_torque,
            opt(e.time_to_recover),
            i.quat[0],
            i.quat[1],
            i.quat[2],
            i.quat[3],
            i.gravity[0],
            i.gravity[1],
            i.gravity[2],
            i.height,
            i.orientation
        ));
        for d in &i.leg_dev {
            s.push_str(&format!(",{d:.5}"));
        }
        for g in &i.leg_on_ground {
            s.push_str(&format!(",{}", *g as u8));
        }
        s.push_str(&format!(",{:.5}\n", e.final_action_change));
    }
    s
}

/// `pushes.csv`.
fn pushes_csv(ev: &Evaluation) -> String {
    let mut s = String::from(
        "episode,push,time_s,dvx,dvy,dvz,dwx,dwy,dwz,standing_before,recovered,time_to_recover,min_height\n",
    );
    for p in &ev.pushes {
        s.push_str(&format!(
            "{},{},{:.3},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{},{},{},{:.5}\n",
            p.episode,
            p.push,
            p.time_s,
            p.dv[0],
            p.dv[1],
            p.dv[2],
            p.dw[0],
            p.dw[1],
            p.dw[2],
            p.standing_before as u8,
            p.recovered as u8,
            opt(p.time_to_recover),
            p.min_height
        ));
    }
    s
}

fn f32_bytes(x: &[f32]) -> Vec<u8> {
    x.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// `traces.safetensors`.
fn traces_bytes(ev: &Evaluation) -> Result<Vec<u8>, String> {
    let n = ev.episodes.len();
    let nj = ev.joints.len();
    let tensors: Vec<(&str, Vec<usize>, Vec<u8>)> = vec![
        (
            "base_height",
            vec![n, ev.total_steps + 1],
            f32_bytes(&ev.base_height),
        ),
        (
            "actions",
            vec![n, ev.recovery_steps, ev.num_actions],
            f32_bytes(&ev.actions),
        ),
        (
            "joint_peak_speed",
            vec![n, nj],
            f32_bytes(&ev.joint_peak_speed),
        ),
        (
            "joint_peak_torque",
            vec![n, nj],
            f32_bytes(&ev.joint_peak_torque),
        ),
        (
            "joint_mean_abs_torque",
            vec![n, nj],
            f32_bytes(&ev.joint_mean_abs_torque),
        ),
    ];
    let views: Vec<(String, TensorView)> = tensors
        .iter()
        .map(|(name, shape, b)| {
            TensorView::new(Dtype::F32, shape.clone(), b)
                .map(|v| (name.to_string(), v))
                .map_err(|e| e.to_string())
        })
        .collect::<Result<_, _>>()?;
    // One metadata entry: safetensors writes a map in hash order, and the file should be
    // byte-identical across runs (joint names and sizes are in metrics.json).
    let meta: HashMap<String, String> =
        [("format".to_string(), "uprise-traces-1".to_string())].into();
    safetensors::serialize(views, Some(meta)).map_err(|e| e.to_string())
}

/// A folder being written beside its target: removed on drop unless committed (renamed into
/// place).
pub(crate) struct Staging {
    tmp: PathBuf,
    done: bool,
}

impl Staging {
    /// Staging for `target`, which must not exist.
    pub(crate) fn new(target: &Path) -> Result<Staging, String> {
        if target.exists() {
            return Err(format!(
                "{} already exists: choose another --out",
                target.display()
            ));
        }
        Staging::new_replacing(target)
    }

    /// Staging for `target`, which may exist (it is replaced on commit).
    pub(crate) fn new_replacing(target: &Path) -> Result<Staging, String> {
        let name = target
            .file_name()
            .and_then(|s| s.to_str())
            .ok_or_else(|| format!("{}: not a folder name", target.display()))?;
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(|e| format!("{}: {e}", parent.display()))?;
        let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir(&tmp).map_err(|e| format!("{}: {e}", tmp.display()))?;
        Ok(Staging { tmp, done: false })
    }

    /// The folder being written.
    pub(crate) fn path(&self) -> &Path {
        &self.tmp
    }

    /// Writes one file into the folder.
    pub(crate) fn write(&self, name: &str, bytes: &[u8]) -> Result<(), String> {
        let p = self.tmp.join(name);
        std::fs::write(&p, bytes).map_err(|e| format!("{}: {e}", p.display()))
    }

    /// Renames the folder to `target` (which must not exist).
    pub(crate) fn commit(mut self, target: &Path) -> Result<(), String> {
        std::fs::rename(&self.tmp, target).map_err(|e| format!("{}: {e}", target.display()))?;
        self.done = true;
        Ok(())
    }

    /// Renames the folder to `target`, moving an existing `target` aside first and deleting
    /// it after.
    pub(crate) fn commit_replacing(self, target: &Path) -> Result<(), String> {
        if !target.exists() {
            return self.commit(target);
        }
        let old = self.tmp.with_extension("old");
        let _ = std::fs::remove_dir_all(&old);
        std::fs::rename(target, &old).map_err(|e| format!("{}: {e}", target.display()))?;
        if let Err(e) = std::fs::rename(&self.tmp, target) {
            let _ = std::fs::rename(&old, target);
            return Err(format!("{}: {e}", target.display()));
        }
        let mut this = self;
        this.done = true;
        std::fs::remove_dir_all(&old).map_err(|e| format!("{}: {e}", old.display()))
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

/// Writes the results folder `out` (atomically: a temporary folder renamed into place).
pub fn write_results(
    out: &Path,
    metrics: &Metrics,
    ev: &Evaluation,
    run_txt: &str,
) -> Result<(), String> {
    let staging = Staging::new(out)?;
    let json = serde_json::to_string_pretty(metrics).map_err(|e| e.to_string())?;
    staging.write("metrics.json", format!("{json}\n").as_bytes())?;
    staging.write("episodes.csv", episodes_csv(ev).as_bytes())?;
    if metrics.pushes.is_some() {
        staging.write("pushes.csv", pushes_csv(ev).as_bytes())?;
    }
    staging.write("traces.safetensors", &traces_bytes(ev)?)?;
    staging.write("run.txt", run_txt.as_bytes())?;
    staging.commit(out)
}

// ------------------------------------------------------------------------------------------
// Reading a results folder back (for `uprise report`)
// ------------------------------------------------------------------------------------------

/// A results folder as read back.
pub struct Results {
    /// The folder.
    pub dir: PathBuf,
    /// `metrics.json`.
    pub metrics: Metrics,
    /// `episodes.csv` by column name.
    pub episodes: Table,
    /// `pushes.csv`, when present.
    pub pushes: Option<Table>,
    /// Base height `[episodes][total_steps + 1]`.
    pub base_height: Vec<f32>,
    /// Actions `[episodes][recovery_steps * num_actions]`.
    pub actions: Vec<f32>,
    /// Actions per episode (`recovery_steps * num_actions`).
    pub action_len: usize,
}

/// A CSV file's columns by name (text cells).
pub struct Table {
    /// Column names.
    pub header: Vec<String>,
    /// Rows of cells.
    pub rows: Vec<Vec<String>>,
}

impl Table {
    /// Parses CSV text (no quoting: our files have none); `file` names errors.
    pub fn parse(text: &str, file: &Path) -> Result<Table, String> {
        let mut lines = text.lines();
        let header: Vec<String> = lines
            .next()
            .ok_or_else(|| format!("{}: empty", file.display()))?
            .split(',')
            .map(str::to_string)
            .collect();
        let rows: Vec<Vec<String>> = lines
            .filter(|l| !l.is_empty())
            .map(|l| l.split(',').map(str::to_string).collect::<Vec<_>>())
            .collect();
        if let Some(i) = rows.iter().position(|r| r.len() != header.len()) {
            return Err(format!(
                "{}: row {} has {} cells, the header {}",
                file.display(),
                i + 2,
                rows[i].len(),
                header.len()
            ));
        }
        Ok(Table { header, rows })
    }

    /// Checks that every cell outside the `text` columns is a number or empty; the error
    /// names `file`, the line and the column.
    pub fn check_numbers(&self, file: &Path, text: &[&str]) -> Result<(), String> {
        for (i, row) in self.rows.iter().enumerate() {
            for (cell, name) in row.iter().zip(&self.header) {
                if !cell.is_empty()
                    && !text.contains(&name.as_str())
                    && cell.parse::<f64>().is_err()
                {
                    return Err(format!(
                        "{}: line {}: '{name}' is '{cell}', not a number",
                        file.display(),
                        i + 2
                    ));
                }
            }
        }
        Ok(())
    }

    /// Index of a column.
    pub fn col(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    /// A numeric column (empty cells are NaN).
    pub fn num(&self, name: &str) -> Vec<f64> {
        match self.col(name) {
            Some(c) => self
                .rows
                .iter()
                .map(|r| r[c].parse().unwrap_or(f64::NAN))
                .collect(),
            None => Vec::new(),
        }
    }

    /// A text column.
    pub fn text(&self, name: &str) -> Vec<String> {
        match self.col(name) {
            Some(c) => self.rows.iter().map(|r| r[c].clone()).collect(),
            None => Vec::new(),
        }
    }
}

/// Results written before `motors` was recorded had ideal motors.
fn ideal_motors() -> String {
    "ideal".into()
}

/// `dc` when some joint has a torque-speed line, else `ideal`.
pub fn motor_name(model: &uprise_sim::Model) -> &'static str {
    if model.dof.iter().any(|d| d.saturation.is_finite()) {
        "dc"
    } else {
        "ideal"
    }
}

impl Results {
    /// Reads a results folder; errors name the file.
    pub fn load(dir: &Path) -> Result<Results, String> {
        let read = |name: &str| {
            let p = dir.join(name);
            std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))
        };
        let mpath = dir.join("metrics.json");
        let metrics: Metrics = serde_json::from_slice(&read("metrics.json")?)
            .map_err(|e| format!("{}: {e}", mpath.display()))?;
        if metrics.format != RESULTS_FORMAT {
            return Err(format!(
                "{}: format '{}', expected '{RESULTS_FORMAT}'",
                mpath.display(),
                metrics.format
            ));
        }
        let epath = dir.join("episodes.csv");
        let episodes = Table::parse(&String::from_utf8_lossy(&read("episodes.csv")?), &epath)?;
        episodes.check_numbers(&epath, &["terrain", "init_orientation"])?;
        if episodes.rows.len() != metrics.episodes {
            return Err(format!(
                "{}: {} rows, metrics.json says {} episodes",
                epath.display(),
                episodes.rows.len(),
                metrics.episodes
            ));
        }
        // The summary must be the episodes' own: an edited or mixed-up file is refused, not
        // reported (a success rate of 7.5 once read as 750%).
        if episodes.col("success").is_none() {
            return Err(format!("{}: no column 'success'", epath.display()));
        }
        let successes = episodes
            .num("success")
            .iter()
            .filter(|&&x| x == 1.0)
            .count();
        let rate_ok =
            (metrics.success_rate - successes as f64 / metrics.episodes.max(1) as f64).abs() < 1e-9;
        if successes != metrics.successes || !rate_ok {
            return Err(format!(
                "{}: successes {} and success_rate {}, but {successes} of the {} episodes in {} \
                 succeed",
                mpath.display(),
                metrics.successes,
                metrics.success_rate,
                metrics.episodes,
                epath.display()
            ));
        }
        let ppath = dir.join("pushes.csv");
        let pushes = if ppath.exists() {
            let t = Table::parse(&String::from_utf8_lossy(&read("pushes.csv")?), &ppath)?;
            t.check_numbers(&ppath, &[])?;
            Some(t)
        } else {
            None
        };
        let tpath = dir.join("traces.safetensors");
        let bytes = read("traces.safetensors")?;
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|e| format!("{}: not a valid safetensors file ({e})", tpath.display()))?;
        let n = metrics.episodes;
        let nj = metrics.joints.len();
        let get = |name: &str, shape: &[usize]| -> Result<Vec<f32>, String> {
            let t = st
                .tensor(name)
                .map_err(|_| format!("{}: tensor '{name}' is missing", tpath.display()))?;
            if t.dtype() != Dtype::F32 || t.shape() != shape {
                return Err(format!(
                    "{}: tensor '{name}' has shape {:?}, expected {shape:?}",
                    tpath.display(),
                    t.shape()
                ));
            }
            Ok(t.data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        };
        let base_height = get("base_height", &[n, metrics.total_steps + 1])?;
        let act = st
            .tensor("actions")
            .map_err(|_| format!("{}: tensor 'actions' is missing", tpath.display()))?;
        let ashape = act.shape().to_vec();
        if ashape.len() != 3 || ashape[0] != n || ashape[1] != metrics.recovery_steps {
            return Err(format!(
                "{}: tensor 'actions' has shape {ashape:?}",
                tpath.display()
            ));
        }
        let actions = get("actions", &ashape)?;
        // Per-joint tensors: checked (the summary in metrics.json is what the report uses).
        for name in [
            "joint_peak_speed",
            "joint_peak_torque",
            "joint_mean_abs_torque",
        ] {
            get(name, &[n, nj])?;
        }
        Ok(Results {
            dir: dir.to_path_buf(),
            action_len: ashape[1] * ashape[2],
            metrics,
            episodes,
            pushes,
            base_height,
            actions,
        })
    }
}

// ------------------------------------------------------------------------------------------
// The command
// ------------------------------------------------------------------------------------------

/// A progress bar on stderr: redrawn in place on a terminal, a line per 10% otherwise.
pub struct Progress {
    start: Instant,
    tty: bool,
    last_pct: usize,
    last_draw: Option<Instant>,
    envs: usize,
}

impl Progress {
    /// A bar for `envs` environments stepped together.
    pub fn new(envs: usize) -> Progress {
        Progress {
            start: Instant::now(),
            tty: std::io::stderr().is_terminal(),
            last_pct: 0,
            last_draw: None,
            envs,
        }
    }

    /// Shows `done` of `total` steps.
    pub fn tick(&mut self, done: usize, total: usize) {
        let pct = done * 100 / total.max(1);
        let now = Instant::now();
        let redraw = if self.tty {
            done == total
                || self
                    .last_draw
                    .is_none_or(|t| now.duration_since(t).as_secs_f64() > 0.2)
        } else {
            pct / 10 > self.last_pct / 10 || done == total
        };
        if !redraw {
            return;
        }
        self.last_pct = pct;
        self.last_draw = Some(now);
        let el = self.start.elapsed().as_secs_f64();
        let eta = if done > 0 {
            el / done as f64 * (total - done) as f64
        } else {
            0.0
        };
        let width = 30;
        let filled = width * done / total.max(1);
        let bar: String = (0..width)
            .map(|i| if i < filled { '#' } else { '.' })
            .collect();
        let rate = done as f64 * self.envs as f64 / el.max(1e-9);
        let line = format!(
            "eval [{bar}] {pct:>3}% {done}/{total} steps, {:.0} env steps/s, {:.0}s elapsed, ETA {:.0}s",
            rate, el, eta
        );
        let mut err = std::io::stderr();
        if self.tty {
            let _ = write!(err, "\r{line}");
            if done == total {
                let _ = writeln!(err);
            }
        } else {
            let _ = writeln!(err, "{line}");
        }
        let _ = err.flush();
    }
}

/// The policy a `--policy` argument names: the file itself, or a folder's (a run, or one
/// under policies/) `policy.safetensors`, the latest; a note says when the folder also holds
/// the trainer's `policy_best.safetensors`.
pub fn policy_file(p: &Path) -> PathBuf {
    if !p.is_dir() {
        return p.to_path_buf();
    }
    if p.join("policy_best.safetensors").exists() {
        println!(
            "{}: using policy.safetensors (the latest); the folder also holds policy_best.safetensors, the trainer's best deterministic policy",
            p.display()
        );
    }
    p.join("policy.safetensors")
}

/// The most episodes one evaluation runs.
pub const MAX_EPISODES: usize = 100_000;

/// Runs `uprise eval`; returns the results folder.
pub fn run(args: EvalArgs) -> Result<PathBuf, Box<dyn std::error::Error>> {
    // --- every input is checked before anything is computed or written ----------------------
    let policy_path = match (&args.policy, &args.run) {
        // A folder holding a policy (a run, or one under policies/) is as good as its file.
        (Some(p), None) => policy_file(p),
        (None, Some(r)) if r.is_dir() => policy_file(r),
        (None, Some(r)) => r.join("policy.safetensors"),
        (Some(_), Some(_)) => return Err("give --policy or --run, not both".into()),
        (None, None) => return Err("give --policy FILE (or --run DIR)".into()),
    };
    let world = build_world(&args.terrain, args.difficulty, args.seed)?;
    let wheels = match args.wheels.as_deref() {
        None => None,
        Some("active") => Some(WheelMode::Active),
        Some("fixed") => Some(WheelMode::Fixed),
        Some(w) => return Err(format!("unknown --wheels '{w}': use active or fixed").into()),
    };
    let finite_pos = |x: f64| x.is_finite() && x > 0.0;
    if args.pushes > 0
        && (!finite_pos(args.push_interval)
            || !args.push_speed.is_finite()
            || !args.push_spin.is_finite())
    {
        return Err("--push-interval must be > 0 and --push-speed, --push-spin finite".into());
    }
    if args.pushes > 10_000 {
        return Err(format!("--pushes {}: at most 10000 per episode", args.pushes).into());
    }
    if args.episodes == 0 || args.batch == 0 {
        return Err("--episodes and --batch must be > 0".into());
    }
    // Each episode keeps its summary and traces (about 16 kB for Go2-W, mostly its actions):
    // past this a typo would exhaust memory rather than evaluate.
    if args.episodes > MAX_EPISODES {
        return Err(format!("--episodes {}: at most {MAX_EPISODES}", args.episodes).into());
    }
    let mut policy = load_policy(&policy_path)?;
    let wheels = wheels.unwrap_or(policy.meta.wheels);
    let robot = Arc::new(policy_robot(
        &policy,
        &policy_path,
        args.robot.as_deref(),
        wheels,
    )?);
    let mut task = policy.meta.task.clone();
    if let Some(s) = args.episode_s {
        if s.is_nan() || s <= 0.0 {
            return Err(format!("--episode-s must be > 0, got {s}").into());
        }
        task.episode.episode_s = s;
    }
    let task = with_task_set(task, &args.set)?;
    task.validate().map_err(|e| {
        let what = match (args.episode_s.is_some(), args.set.is_empty()) {
            (false, true) => "the policy's task_config",
            (true, true) => "--episode-s, or the policy's task_config",
            _ => "--set, --episode-s or the policy's task_config",
        };
        format!("{}: {what}: {e}", policy_path.display())
    })?;
    let out = args.out.clone().unwrap_or_else(|| {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        PathBuf::from(format!(
            "runs/eval-{}-{}-{}-{secs}",
            robot.name,
            args.terrain,
            wheel_name(wheels)
        ))
    });
    if out.exists() {
        return Err(format!("{} already exists: choose another --out", out.display()).into());
    }
    // Fail now, not after every episode has run, if the results cannot be written there.
    drop(Staging::new(&out).map_err(|e| format!("--out {}: {e}", out.display()))?);
    let label = if task.reward.episode_factor {
        "ED"
    } else {
        "baseline"
    };
    let spec = EvalSpec {
        robot: robot.clone(),
        world: Arc::new(world),
        terrain: args.terrain.clone(),
        difficulty: args.difficulty,
        task,
        episodes: args.episodes,
        batch: args.batch,
        seed: args.seed,
        stochastic: args.stochastic,
        pushes: PushSpec {
            count: args.pushes,
            speed: args.push_speed,
            spin: args.push_spin,
            interval_s: args.push_interval,
        },
    };
    // Size checks before the (costly) fall pool.
    check_sizes(&policy, &policy_path, &robot, &spec.task).map_err(|e| {
        // Named only where the sizes fit without the --set values.
        match check_sizes(&policy, &policy_path, &robot, &policy.meta.task) {
            Ok(()) if !args.set.is_empty() => format!(
                "{e}; --set {} changes what the policy observes",
                args.set.join(" --set ")
            ),
            _ => e,
        }
    })?;
    spec.check_size()?;

    // --- the evaluation ---------------------------------------------------------------------
    eprintln!(
        "uprise eval: {} ({}) on {} ({} wheels, {} terrain), {} of {} s{}, batches of {}",
        policy_path.display(),
        label,
        robot.name,
        wheel_name(wheels),
        args.terrain,
        crate::count_of(args.episodes, "episode"),
        spec.task.episode.episode_s,
        if args.pushes > 0 {
            format!(" + {} pushes every {} s", args.pushes, args.push_interval)
        } else {
            String::new()
        },
        args.batch.min(args.episodes)
    );
    let t0 = Instant::now();
    let mut bar = Progress::new(args.batch.min(args.episodes));
    let ev = evaluate(&spec, &mut policy, &mut |d, t| bar.tick(d, t))?;
    let wall = t0.elapsed().as_secs_f64();
    let info = RunInfo {
        policy: policy_path.display().to_string(),
        iteration: policy.meta.iteration,
        training_seed: training_seed(&policy_path),
        label: label.into(),
        task_set: args.set.clone(),
    };
    let metrics = summarize(&spec, &info, &ev);
    let run_txt = format!(
        "command: {}\nwall_s: {wall:.1}\nthreads: {}\ncommit: {}\n",
        std::env::args().collect::<Vec<_>>().join(" "),
        rayon::current_num_threads(),
        crate::train::git_commit()
    );
    write_results(&out, &metrics, &ev, &run_txt)?;
    let ci = metrics.success_ci95;
    println!(
        "{} on {} ({} criterion, {} wheels): success {:.1}% ({} of {}, 95% CI {:.1}..{:.1}%), mean |torque| {:.3} N m, {:.1} s -> {}",
        label,
        args.terrain,
        metrics.criterion,
        metrics.wheels,
        100.0 * metrics.success_rate,
        metrics.successes,
        metrics.episodes,
        100.0 * ci[0],
        100.0 * ci[1],
        metrics.mean_abs_torque,
        wall,
        out.display()
    );
    if let Some(f) = metrics.failures.as_ref().filter(|f| f.failed > 0) {
        println!("{}", failure_line(f, &metrics));
    }
    if let Some(p) = &metrics.pushes {
        println!(
            "pushes: {} applied, {} while standing, recovered after {}{}",
            p.applied,
            p.standing_before,
            p.recovered,
            p.recovered_fraction
                .map(|f| format!(" ({:.1}%)", 100.0 * f))
                .unwrap_or_default()
        );
    }
    Ok(out)
}

// ------------------------------------------------------------------------------------------
// Tests
// ------------------------------------------------------------------------------------------

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use glam::DQuat;
    use uprise_learn::mlp::Activation;
    use uprise_learn::mlp::Mlp;
    use uprise_learn::policy::PolicyMeta;

    /// `eval --set` changes the policy's task settings, and only those.
    #[test]
    fn eval_set_changes_task_settings_only() {
        let set = |s: &[&str]| {
            let s: Vec<String> = s.iter().map(|x| x.to_string()).collect();
            with_task_set(TaskConfig::default(), &s)
        };
        let t = set(&["task.observation.noise_joint_vel=0", "task.reward.ed_k = 2"]).unwrap();
        assert_eq!(t.observation.noise_joint_vel, 0.0);
        assert_eq!(t.reward.ed_k, 2.0);
        assert_eq!(t.observation.noise_ang_vel, 0.2, "the rest unchanged");
        let e = set(&["ppo.gamma=0.5"]).unwrap_err();
        assert!(e.contains("only the policy's task settings"), "{e}");
        let e = set(&["task.reward.bogus=1"]).unwrap_err();
        assert!(
            e.contains("task.reward.bogus") && e.contains("unknown field"),
            "{e}"
        );
        let e = set(&["task.observation.noise_joint_vel"]).unwrap_err();
        assert!(e.contains("expected task.KEY=VALUE"), "{e}");
    }

    /// A fine-tune's training seed is the seed of the run it started from.
    #[test]
    fn a_fine_tune_descends_from_the_seed_of_its_start() {
        let dir = std::env::temp_dir().join(format!("uprise-lineage-{}", std::process::id()));
        let run = |name: &str, config: &str| {
            let d = dir.join(name);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join("config.toml"), config).unwrap();
            std::fs::write(d.join("policy.safetensors"), b"x").unwrap();
            d.join("policy.safetensors")
        };
        let base = run("base", "seed = 7\n");
        let init = |p: &Path| format!("seed = 1\ninit = \"{}\"\n", p.display());
        let tune = run("tune", &init(&base));
        let tune2 = run("tune2", &init(&tune));
        let lost = run("lost", &init(&dir.join("gone/policy.safetensors")));
        assert_eq!(training_seed(&base), Some(7));
        assert_eq!(training_seed(&tune), Some(7));
        assert_eq!(training_seed(&tune2), Some(7));
        assert_eq!(training_seed(&lost), None, "a start that is not here");
        assert!(is_fine_tune(&lost) && is_fine_tune(&tune) && !is_fine_tune(&base));
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A fixed tiny policy for `robot` (random weights from `seed`), saved to `path`, with a
    /// short fall so that tests stay fast.
    pub(crate) fn tiny_policy(
        path: &Path,
        robot: &str,
        wheels: WheelMode,
        episode_factor: bool,
        seed: u64,
    ) {
        let r = Robot::load(robot, wheels, Options::default()).unwrap();
        let mut task = TaskConfig::default();
        task.episode.drop_s = 0.3;
        task.episode.drop_max_s = 0.3;
        task.episode.episode_s = 0.4;
        task.reward.episode_factor = episode_factor;
        let env = RecoveryEnv::new(
            task.clone(),
            Arc::new(r),
            Arc::new(World::Flat(Plane::flat())),
            1,
            0,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let actor = Mlp::new(
            &[env.num_obs, 8, env.num_actions],
            Activation::Elu,
            0.5,
            &mut rng,
        );
        let meta = PolicyMeta {
            robot: robot.into(),
            wheels,
            task,
            iteration: 3,
            robot_fingerprint: None,
        };
        Policy::new(actor, Vec::new(), Vec::new(), meta)
            .save(path)
            .unwrap();
    }

    /// Whether a half-written `.NAME.tmp-PID` folder was left in `dir`.
    pub(crate) fn has_temp_folder(dir: &Path) -> bool {
        dir.read_dir()
            .unwrap()
            .any(|e| e.unwrap().file_name().to_string_lossy().contains(".tmp"))
    }

    pub(crate) fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("uprise-eval-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn metrics_are_identical_across_two_seeded_runs() {
        let dir = scratch("determinism");
        let policy = dir.join("policy.safetensors");
        tiny_policy(&policy, "go2w", WheelMode::Active, true, 7);
        let run_once = |out: &str, seed: u64| {
            let mut a = EvalArgs::for_policy(&policy);
            a.episodes = 16;
            a.batch = 8;
            a.seed = seed;
            a.pushes = 1;
            a.push_interval = 0.1;
            a.out = Some(dir.join(out));
            run(a).unwrap()
        };
        let a = run_once("a", 5);
        let b = run_once("b", 5);
        let c = run_once("c", 6);
        let read = |d: &Path, f: &str| std::fs::read(d.join(f)).unwrap();
        for f in [
            "metrics.json",
            "episodes.csv",
            "pushes.csv",
            "traces.safetensors",
        ] {
            assert!(read(&a, f) == read(&b, f), "{f} differs between two runs");
        }
        assert!(
            read(&a, "episodes.csv") != read(&c, "episodes.csv"),
            "another seed, other falls"
        );
        let r = Results::load(&a).unwrap();
        assert_eq!(r.metrics.episodes, 16);
        assert_eq!(r.episodes.rows.len(), 16);
        assert_eq!(r.metrics.recovery_steps, 20);
        assert_eq!(r.metrics.total_steps, 25);
        assert_eq!(r.base_height.len(), 16 * 26);
        assert_eq!(r.action_len, 20 * 16);
        assert_eq!(r.pushes.as_ref().unwrap().rows.len(), 16);
        assert_eq!(r.metrics.pushes.as_ref().unwrap().applied, 16);
        // A cell that is not a number is an error naming its file, line and column.
        let text = String::from_utf8(read(&a, "episodes.csv")).unwrap();
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        let success = lines[0].split(',').position(|c| c == "success").unwrap();
        let mut cells: Vec<&str> = lines[3].split(',').collect();
        cells[success] = "zz";
        lines[3] = cells.join(",");
        let broken = dir.join("broken");
        std::fs::create_dir_all(&broken).unwrap();
        for f in ["metrics.json", "pushes.csv", "traces.safetensors"] {
            std::fs::copy(a.join(f), broken.join(f)).unwrap();
        }
        std::fs::write(broken.join("episodes.csv"), lines.join("\n") + "\n").unwrap();
        let e = Results::load(&broken).err().unwrap();
        assert!(
            e.ends_with("episodes.csv: line 4: 'success' is 'zz', not a number"),
            "{e}"
        );
        // A summary that is not its episodes' (an edited success rate): refused.
        std::fs::copy(a.join("episodes.csv"), broken.join("episodes.csv")).unwrap();
        let json = String::from_utf8(read(&a, "metrics.json")).unwrap();
        let mut m: serde_json::Value = serde_json::from_str(&json).unwrap();
        m["success_rate"] = serde_json::json!(7.5);
        std::fs::write(broken.join("metrics.json"), m.to_string()).unwrap();
        let e = Results::load(&broken).err().unwrap();
        assert!(
            e.contains("metrics.json: successes") && e.contains("success_rate 7.5"),
            "{e}"
        );
        // The trace starts at the initial height of each episode, as episodes.csv says.
        let h0 = r.episodes.num("init_height");
        for (e, h) in h0.iter().enumerate() {
            assert!((r.base_height[e * 26] as f64 - h).abs() < 1e-4);
        }
        // A random policy moves the joints: torque and speed were measured.
        assert!(r.metrics.mean_abs_torque > 0.0);
        assert!(r.metrics.joints.iter().all(|j| j.peak_speed_mean > 0.0));
        assert!(!has_temp_folder(&dir));
        std::fs::remove_dir_all(&dir).ok();
    }

    fn standing_env(world: World) -> (RecoveryEnv, Arc<Robot>) {
        let robot = Arc::new(Robot::load("go2w", WheelMode::Active, Options::default()).unwrap());
        let mut task = TaskConfig::default();
        task.episode.drop_s = 0.0;
        task.episode.drop_max_s = 0.0;
        let env = RecoveryEnv::new(task, robot.clone(), Arc::new(world), 1, 0);
        (env, robot)
    }

    #[test]
    fn success_rule_on_constructed_end_states() {
        for terrain in [false, true] {
            let world = if terrain {
                build_world("rough", 0.0, 0).unwrap()
            } else {
                World::Flat(Plane::flat())
            };
            let (mut env, robot) = standing_env(world);
            let cfg = env.cfg.success.clone();
            let ground = env.world.height_normal(0.0, 0.0).0;
            let stand = robot.standing_qpos();
            // Each case: (what, qpos edit, qvel edit, expected on flat, expected on terrain).
            type Edit = Box<dyn Fn(&mut Vec<f64>, &mut Vec<f64>)>;
            let leg0 = robot.model.dof_qposadr(robot.leg_dofs[0]);
            let dof0 = robot.leg_dofs[0];
            let wheel0 = robot.wheel_dofs[0];
            let low = robot.settings.success_height - 0.05 + ground;
            let tilt = DQuat::from_rotation_x(0.2);
            let cases: Vec<(&str, Edit, bool, bool)> = vec![
                ("standing still", Box::new(|_, _| {}), true, true),
                ("too low", Box::new(move |q, _| q[2] = low), false, true),
                (
                    "a joint 0.6 rad off",
                    Box::new(move |q, _| q[leg0] += 0.6),
                    false,
                    false,
                ),
                (
                    "a joint still moving",
                    Box::new(move |_, v| v[dof0] = 0.2),
                    false,
                    true,
                ),
                (
                    "tilted 0.2 rad",
                    Box::new(move |q, _| {
                        q[3] = tilt.w;
                        q[4] = tilt.x;
                        q[5] = tilt.y;
                        q[6] = tilt.z;
                    }),
                    true,
                    false,
                ),
                (
                    "wheels spinning do not count",
                    Box::new(move |_, v| v[wheel0] = 5.0),
                    true,
                    true,
                ),
            ];
            for (what, edit, on_flat, on_terrain) in cases {
                let mut q = stand.clone();
                q[2] += ground;
                let mut v = vec![0.0; robot.model.nv];
                edit(&mut q, &mut v);
                let d = env.data_mut(0);
                d.qpos.copy_from_slice(&q);
                d.qvel.copy_from_slice(&v);
                let s = end_state(&robot, &env.world, &cfg, env.data(0));
                let want = if terrain { on_terrain } else { on_flat };
                assert_eq!(s.success, want, "{what} (terrain: {terrain}): {s:?}");
                assert_eq!(
                    s.success,
                    env.success_now(0),
                    "{what}: eval and the environment judge alike"
                );
            }
        }
    }

    #[test]
    fn failures_are_counted_by_test_and_chatter_is_measured() {
        // Three actions per step, two of them legs: the legs jump by 0.5 each way at each of
        // the last 3 steps and are still before; the wheel moves throughout.
        let steps: Vec<[f32; 3]> = vec![
            [0.2, 0.2, 0.0],
            [0.2, 0.2, 1.0],
            [0.2, 0.2, -1.0],
            [0.7, -0.3, 1.0],
            [0.2, 0.2, -1.0],
            [0.7, -0.3, 1.0],
        ];
        let a: Vec<f32> = steps.concat();
        assert!((final_action_change(&a, 3, 2, 3) - 0.5f64.hypot(0.5) / 2f64.sqrt()).abs() < 1e-6);
        assert_eq!(
            final_action_change(&a[..9], 3, 2, 3),
            0.0,
            "still legs, moving wheel"
        );
        // Over more steps than there are, every change counts: 3 of 5 are 0.5-ish per leg.
        let all = final_action_change(&a, 3, 2, 100);
        assert!((all - (3.0 * 0.25f64 / 5.0).sqrt()).abs() < 1e-6, "{all}");
        assert_eq!(
            final_action_change(&a[..3], 3, 2, 50),
            0.0,
            "one step, no change"
        );

        let cfg = SuccessConfig::default();
        let init = InitialState {
            quat: [1.0, 0.0, 0.0, 0.0],
            gravity: [0.0, 0.0, -1.0],
            height: 0.1,
            orientation: "upright",
            leg_dev: vec![],
            leg_on_ground: vec![],
        };
        let record = |height: f64, dev: f64, speed: f64, gravity: f64, change: f64| {
            let end = EndState {
                height,
                max_joint_dev: dev,
                max_joint_speed: speed,
                gravity_error: gravity,
                success: false,
            };
            let success = passes(&cfg, 0.3, &end);
            EpisodeRecord {
                episode: 0,
                terrain: "flat",
                end: EndState { success, ..end },
                max_joint_speed: speed,
                mean_abs_torque: 0.0,
                peak_abs_torque: 0.0,
                time_to_recover: None,
                final_action_change: change,
                init: init.clone(),
            }
        };
        let eps = vec![
            record(0.4, 0.1, 0.01, 0.0, 0.001), // a success
            record(0.2, 0.1, 0.01, 0.0, 0.002), // low
            record(0.4, 0.7, 0.50, 0.3, 1.200), // off and moving (and tilted)
            record(0.4, 0.1, 0.50, 0.0, 0.900), // moving
        ];
        let flat = FailureCounts::of(&eps, &cfg, 0.3, false);
        assert_eq!(
            (
                flat.failed,
                flat.low,
                flat.joint_off,
                flat.joint_moving,
                flat.tilted
            ),
            (3, 1, 1, 2, 0)
        );
        assert_eq!(flat.final_action_change_median, Some(0.9));
        let terrain = FailureCounts::of(&eps, &cfg, 0.3, true);
        assert_eq!(
            (terrain.low, terrain.joint_moving, terrain.tilted),
            (0, 0, 1)
        );
    }

    /// The flat criterion on an end state's numbers.
    fn passes(cfg: &SuccessConfig, success_height: f64, e: &EndState) -> bool {
        e.height > success_height
            && e.max_joint_dev <= cfg.joint_deviation
            && e.max_joint_speed < cfg.joint_speed
    }

    #[test]
    fn end_state_measures_what_the_criterion_reads() {
        let (mut env, robot) = standing_env(World::Flat(Plane::flat()));
        let mut q = robot.standing_qpos();
        let a = robot.model.dof_qposadr(robot.leg_dofs[2]);
        q[a] -= 0.3;
        q[2] = 0.35;
        let mut v = vec![0.0; robot.model.nv];
        v[robot.leg_dofs[5]] = -0.07;
        let d = env.data_mut(0);
        d.qpos.copy_from_slice(&q);
        d.qvel.copy_from_slice(&v);
        let s = end_state(&robot, &env.world, &env.cfg.success, env.data(0));
        assert!((s.height - 0.35).abs() < 1e-12);
        assert!((s.max_joint_dev - 0.3).abs() < 1e-12);
        assert!((s.max_joint_speed - 0.07).abs() < 1e-12);
        assert!(s.gravity_error < 1e-12);
        assert!(s.success);
    }

    #[test]
    fn streak_gives_the_start_of_the_final_run() {
        let mut s = Streak::default();
        for (t, ok) in [true, true, false, true, true, true].iter().enumerate() {
            s.update(t + 1, *ok);
        }
        assert_eq!(s.since(), Some(4));
        s.update(7, false);
        assert_eq!(s.since(), None);
    }

    #[test]
    fn legs_and_orientation_classes() {
        let go2w = Robot::load("go2w", WheelMode::Active, Options::default()).unwrap();
        let legs = Legs::of(&go2w);
        assert_eq!(legs.names, ["FL", "FR", "RL", "RR"]);
        assert_eq!(legs.of_dof.iter().filter(|&&l| l == 0).count(), 3);
        let kyon = Robot::load("kyon", WheelMode::Active, Options::default()).unwrap();
        let legs = Legs::of(&kyon);
        assert_eq!(legs.names.len(), 4, "{:?}", legs.names);
        assert_eq!(orientation_class(DVec3::new(0.0, 0.0, -1.0)), "upright");
        assert_eq!(orientation_class(DVec3::new(0.0, 0.1, 0.99)), "upside-down");
        assert_eq!(orientation_class(DVec3::new(0.2, 0.9, 0.1)), "left-side");
        assert_eq!(orientation_class(DVec3::new(0.9, -0.2, 0.1)), "nose-down");
    }

    #[test]
    fn wilson_interval() {
        let [lo, hi] = wilson95(2030, 2048);
        assert!(lo < 2030.0 / 2048.0 && hi > 2030.0 / 2048.0);
        // Published value for 0 of 10: [0, 0.2775].
        let [lo, hi] = wilson95(0, 10);
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 1e-3, "{hi}");
    }

    #[test]
    fn bad_inputs_fail_clearly_and_leave_nothing() {
        let dir = scratch("bad");
        let policy = dir.join("policy.safetensors");
        tiny_policy(&policy, "go2w", WheelMode::Active, true, 1);
        let bytes = std::fs::read(&policy).unwrap();
        let cut = dir.join("cut.safetensors");
        std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
        let out = dir.join("results");
        let attempt = |edit: &dyn Fn(&mut EvalArgs)| {
            let mut a = EvalArgs::for_policy(&policy);
            a.episodes = 4;
            a.out = Some(out.clone());
            edit(&mut a);
            let e = run(a).unwrap_err().to_string();
            assert!(!out.exists(), "nothing written for: {e}");
            e
        };
        let e = attempt(&|a| a.policy = Some(dir.join("missing.safetensors")));
        assert!(e.contains("missing.safetensors"), "{e}");
        let e = attempt(&|a| a.policy = Some(cut.clone()));
        assert!(e.contains("cut.safetensors"), "{e}");
        let e = attempt(&|a| a.robot = Some("go3x".into()));
        assert!(e.contains("unknown robot 'go3x'"), "{e}");
        let e = attempt(&|a| a.terrain = "lava".into());
        assert!(e.contains("unknown terrain 'lava'"), "{e}");
        let e = attempt(&|a| a.wheels = Some("fixed".into()));
        assert!(e.contains("observations"), "{e}");
        let e = attempt(&|a| a.robot = Some("kyon".into()));
        assert!(e.contains("observations") && e.contains("go2w"), "{e}");
        // A --set that changes the observation is named with the size mismatch it makes.
        let e = attempt(&|a| a.set = vec!["task.observation.history=3".into()]);
        assert!(
            e.contains("observations") && e.contains("--set task.observation.history=3"),
            "{e}"
        );
        // Traces too large to hold: refused before anything runs, naming the flags.
        let e = attempt(&|a| {
            a.episodes = 1;
            a.pushes = 3;
            a.push_interval = 1e9;
        });
        assert!(
            e.contains("--push-interval") && e.contains("600.0 GB"),
            "{e}"
        );
        let e = attempt(&|a| {
            a.episodes = 100_000;
            a.episode_s = Some(20_000.0);
        });
        assert!(e.contains("--episodes") && e.contains("--episode-s"), "{e}");
        assert_eq!(
            dir.read_dir().unwrap().count(),
            2,
            "only the two policy files"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
