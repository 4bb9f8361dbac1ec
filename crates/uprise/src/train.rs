//! `uprise train`: asymmetric PPO on the recovery task, with a run folder people can read:
//! the resolved config, the git commit, a CSV log per iteration and atomic checkpoints.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use clap::Args;
use serde::{Deserialize, Serialize};
use uprise_learn::checkpoint;
use uprise_learn::policy::{Policy, PolicyMeta};
use uprise_learn::ppo::{Ppo, PpoConfig};
use uprise_robot::settings::plain_types;
use uprise_robot::{Robot, RobotError, WheelMode};
use uprise_sim::model::Options;
use uprise_task::reward::TERM_NAMES;
use uprise_task::{RecoveryEnv, TaskConfig};

/// Everything a run needs, saved as `config.toml` in the run folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Robot: a built-in name or a settings file.
    pub robot: String,
    /// Wheels driven or fixed.
    pub wheels: WheelMode,
    /// Ground to train on: flat (the paper's training), one of the five terrain kinds, or
    /// mixed (the five side by side). Environment `k` falls onto tile `k % tiles`, and on
    /// terrain the success criterion is the paper's terrain variant.
    pub terrain: String,
    /// That terrain's difficulty, in [0, 1].
    pub terrain_difficulty: f64,
    /// Parallel environments.
    pub envs: usize,
    /// PPO iterations.
    pub iterations: usize,
    /// Seed of everything.
    pub seed: u64,
    /// Checkpoint every this many iterations (and at the end).
    pub checkpoint_every: usize,
    /// Every this many iterations, the deterministic policy's success rate on fresh falls
    /// (the paper's measure: with the training's sampled actions and observation noise the
    /// joints are never still enough for its criterion). 0: never.
    pub eval_every: usize,
    /// Falls per such evaluation (always the same ones).
    pub eval_episodes: usize,
    /// The policy file the actor started from (`--init`); none: from scratch.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub init: Option<String>,
    /// With `init`, the first this many iterations train only the fresh critic, so that
    /// its first guesses of the returns do not steer the trained actor.
    pub init_critic_iterations: usize,
    /// The recovery task.
    pub task: TaskConfig,
    /// The learner.
    pub ppo: PpoConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            robot: "go2w".into(),
            wheels: WheelMode::Active,
            terrain: "flat".into(),
            terrain_difficulty: 0.5,
            // About an hour on two cores (~6.8k samples/s end to end, 24.5k per iteration).
            envs: 1024,
            iterations: 1000,
            seed: 1,
            checkpoint_every: 50,
            eval_every: 50,
            eval_episodes: 256,
            init: None,
            init_critic_iterations: 20,
            task: TaskConfig::default(),
            // The task's returns run into the thousands, where rsl_rl's value-loss clipping
            // (0.2 per update) stalls the critic: measured on Go2-W with 1024 envs, the mean
            // reward per step rose from iteration 11 to 67 by 18% with it, 41% without.
            // Measured on Go2-W, 1024 envs (docs/training.md, runs A and C): with observation
            // and value normalisation the deterministic policy recovers from 92.6% of 256
            // falls at iteration 200 with entropy 0.001; with 0.005 the action std grows, the
            // mean action chatters and success peaks at 32% (iteration 400); without the
            // normalisations, 0% at 450.
            ppo: PpoConfig {
                clip_value_loss: false,
                obs_normalization: true,
                value_normalization: true,
                entropy_coef: 0.001,
                ..PpoConfig::default()
            },
        }
    }
}

/// Arguments of `uprise train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Robot (built-in name or settings file; a file is recorded by its absolute path).
    #[arg(long)]
    robot: Option<String>,
    /// A TOML file of `TrainConfig` (any subset of its keys; a relative `robot` path in it
    /// is looked for beside it first).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one key, e.g. `--set task.reward.episode_factor=false`. Later inputs win:
    /// the defaults, then --config, then each --set in order, then the flags (--robot,
    /// --envs, --iterations, --seed, --terrain, --difficulty).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Parallel environments.
    #[arg(long)]
    envs: Option<usize>,
    /// PPO iterations.
    #[arg(long)]
    iterations: Option<usize>,
    /// Seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Ground to train on: flat, boxes, rough, slopes, stairs, stairs-inv or mixed (the five
    /// non-flat kinds); the key `terrain`.
    #[arg(long)]
    terrain: Option<String>,
    /// Terrain difficulty in [0, 1]; the key `terrain_difficulty`.
    #[arg(long)]
    difficulty: Option<f64>,
    /// Run folder (default runs/ROBOT-SECONDS).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this folder from its last checkpoint.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Start a new run's actor from a trained policy (a file, or a folder holding
    /// policy.safetensors): a fine-tune on other settings, e.g. another motor model. Task
    /// settings, robot and wheels are the policy's, and the action std and curriculum weight
    /// start where its run had them (its metrics.csv), unless set.
    #[arg(long)]
    init: Option<PathBuf>,
}

/// Sets `key` (dotted) to `value` (parsed as TOML, else as a string) in `table`.
pub(crate) fn set_key(table: &mut toml::Table, key: &str, value: &str) -> Result<(), String> {
    let parsed: toml::Value = format!("v = {value}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|t| t.get("v").cloned())
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().ok_or("empty key")?;
    let mut t = table;
    for p in parts {
        t = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| format!("--set {key}: '{p}' is not a table"))?;
    }
    t.insert(last.to_string(), parsed);
    Ok(())
}

/// The resolved configuration: defaults (for `--init`, the task, robot and wheels the
/// policy was trained with), then the file, then `--set`, then the flags.
fn resolve(args: &TrainArgs, resumed: Option<TrainConfig>) -> Result<TrainConfig, String> {
    let init = match (&resumed, &args.init) {
        (None, Some(p)) => {
            let file = crate::eval::policy_file(p);
            let policy = Policy::load(&file).map_err(|e| e.to_string())?;
            Some((file, policy.meta))
        }
        _ => None,
    };
    let base = resumed.unwrap_or_default();
    let mut table: toml::Table = toml::Table::try_from(&base).map_err(|e| e.to_string())?;
    if let Some((file, meta)) = &init {
        // A fine-tune changes what its inputs say and keeps the rest of what the actor
        // learned on (a baseline policy stays a baseline, a KYON policy KYON).
        let value = |v: Result<toml::Value, toml::ser::Error>| {
            v.map_err(|e| format!("{}: {e}", file.display()))
        };
        table.insert("task".into(), value(toml::Value::try_from(&meta.task))?);
        table.insert("robot".into(), toml::Value::String(meta.robot.clone()));
        table.insert("wheels".into(), value(toml::Value::try_from(meta.wheels))?);
        println!(
            "task, robot ({}) and wheels ({}) as {} was trained with, unless set",
            meta.robot,
            crate::trajectory::wheel_name(meta.wheels),
            file.display()
        );
    }
    let mut file_keys = toml::Table::new();
    // The config file read on its own, whose errors carry their line.
    let mut file_alone = None;
    if let Some(path) = &args.config {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let file: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| toml_error(path, &text, &e))?;
        merge(&mut table, file.clone());
        file_keys = file;
        file_alone = Some((
            path,
            serde_path_to_error::deserialize::<_, TrainConfig>(toml::Deserializer::new(&text))
                .err()
                .map(|e| {
                    let key = e.path().to_string();
                    let e = e.into_inner();
                    let line = e
                        .span()
                        .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
                    (key, plain_types(e.message()), line)
                }),
        ));
    }
    let mut set_keys = Vec::new();
    for s in &args.set {
        let (k, v) = s
            .split_once('=')
            .ok_or_else(|| format!("--set {s}: expected KEY=VALUE"))?;
        set_key(&mut table, k.trim(), v.trim())?;
        set_keys.push(k.trim().to_string());
    }
    // Which input gave a key: a flag, the last `--set` at or under it, or the file; none
    // where the key keeps its default (or, with `--init`, the policy's value).
    // The flags that set a key: (key, flag, given).
    let flags = [
        ("robot", "--robot", args.robot.is_some()),
        ("envs", "--envs", args.envs.is_some()),
        ("iterations", "--iterations", args.iterations.is_some()),
        ("seed", "--seed", args.seed.is_some()),
        ("terrain", "--terrain", args.terrain.is_some()),
        (
            "terrain_difficulty",
            "--difficulty",
            args.difficulty.is_some(),
        ),
    ];
    let given = |key: &str| -> Option<String> {
        for (k, flag, given) in flags {
            if key == k && given {
                return Some(flag.into());
            }
        }
        let under = |k: &String| k == key || key.is_empty() || k.starts_with(&format!("{key}."));
        if let Some(k) = set_keys.iter().rev().find(|k| under(k)) {
            return Some(format!("--set {k}"));
        }
        match &args.config {
            Some(path) if key.is_empty() || lookup(&file_keys, key) => {
                Some(path.display().to_string())
            }
            _ => None,
        }
    };
    // Where a bad key came from, for its error. A key no input gave holds the resumed run's
    // value, the policy's, or its default; a check across keys can name such a key for a
    // value another input set, so the inputs are named with the defaults.
    let inputs: Vec<String> = args
        .config
        .iter()
        .map(|p| p.display().to_string())
        .chain(args.set.iter().map(|s| format!("--set {s}")))
        .chain(flags.iter().filter(|f| f.2).map(|f| f.1.to_string()))
        .collect();
    let blame = |key: &str| -> String {
        given(key).unwrap_or_else(|| match (&init, &args.resume) {
            (Some((file, _)), _)
                if ["task", "robot", "wheels"]
                    .iter()
                    .any(|k| key == *k || key.starts_with(&format!("{k}."))) =>
            {
                format!("{} (the policy's)", file.display())
            }
            (_, Some(dir)) if inputs.is_empty() => dir.join("config.toml").display().to_string(),
            (_, Some(dir)) => format!(
                "{} with {}",
                inputs.join(", "),
                dir.join("config.toml").display()
            ),
            _ if inputs.is_empty() => "defaults".to_string(),
            _ => format!("{} with the defaults", inputs.join(", ")),
        })
    };
    // "SOURCE: KEY: MESSAGE", the key left out where the source already names it.
    let say = |key: &str, msg: &str| -> String {
        let source = blame(key);
        if key.is_empty() || source == format!("--set {key}") || source == format!("--{key}") {
            format!("{source}: {msg}")
        } else {
            format!("{source}: {key}: {msg}")
        }
    };
    // A flag replaces its key's value from every other input, so that value is not read
    // (nor blamed on the flag when it is bad).
    for (key, _, given) in flags {
        if given {
            table.remove(key);
        }
    }
    // A bad value the file keeps (no later input replaced it) is named with its line.
    if let Some((path, Some((key, msg, line)))) = &file_alone {
        let key = if key == "." {
            String::new()
        } else {
            key.clone()
        };
        let source = path.display().to_string();
        // An unknown key is the file's whatever else is given; a bad value only if no
        // later input replaced it.
        let unknown = msg.starts_with("unknown field");
        // A --set of a table above the key replaces it too.
        let replaced_above = set_keys.iter().any(|k| key.starts_with(&format!("{k}.")));
        if key.is_empty() || unknown || (!replaced_above && given(&key).as_ref() == Some(&source)) {
            let at = line.map(|l| format!(" (line {l})")).unwrap_or_default();
            let hint = nested_hint(msg);
            return Err(if key.is_empty() {
                format!("{source}: {msg}{hint}{at}")
            } else {
                format!("{source}: {key}: {msg}{hint}{at}")
            });
        }
    }
    let mut cfg: TrainConfig = serde_path_to_error::deserialize(toml::Value::Table(table))
        .map_err(|e| {
            let key = e.path().to_string();
            let key = if key == "." { String::new() } else { key };
            say(
                &key,
                &format!(
                    "{}{}",
                    plain_types(e.inner().message()),
                    nested_hint(e.inner().message())
                ),
            )
        })?;
    if let Some(r) = &args.robot {
        cfg.robot = r.clone();
    }
    if let Some(n) = args.envs {
        cfg.envs = n;
    }
    if let Some(n) = args.iterations {
        cfg.iterations = n;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    if let Some(t) = &args.terrain {
        cfg.terrain = t.clone();
    }
    if let Some(d) = args.difficulty {
        cfg.terrain_difficulty = d;
        if cfg.terrain == "flat" {
            println!(
                "note: --difficulty has no effect on flat ground (pick a ground with --terrain)"
            );
        }
    }
    if let Some((file, meta)) = &init {
        // A fine-tune goes on from where the policy's own run left its exploration and its
        // curriculum, unless the inputs say otherwise.
        let open = ["ppo.init_std", "task.reward.cw0"].map(|k| given(k).is_none());
        if open.iter().any(|&o| o) {
            let iteration = meta.iteration;
            let log = file.with_file_name("metrics.csv");
            match policy_run_state(&log, iteration)? {
                Some((std, cw)) => {
                    if open[0] {
                        cfg.ppo.init_std = std as f32;
                        println!("ppo.init_std = {std} (action_std of {} at iteration {iteration})", log.display());
                    }
                    if open[1] {
                        cfg.task.reward.cw0 = cw;
                        println!("task.reward.cw0 = {cw} (cw of {} at iteration {iteration})", log.display());
                    }
                }
                None => println!(
                    "{}: no training log beside it with iteration {iteration}; ppo.init_std and task.reward.cw0 keep their values ({} and {})",
                    file.display(),
                    cfg.ppo.init_std,
                    cfg.task.reward.cw0
                ),
            }
        }
        cfg.init = Some(file.display().to_string());
    }
    cfg.validate().map_err(|e| {
        let (key, msg) = e.split_once(": ").unwrap_or(("", &e));
        say(key, msg)
    })?;
    // Inputs named by path or name, checked here where their source is known. A robot
    // settings file an input names is recorded by its absolute path, so that the run and its
    // policies work from any folder; one named in a config file is found from that file's
    // folder first. A resumed run's own value stays as it was saved.
    let robot_source = given("robot");
    if let Some(source) = &robot_source {
        cfg.robot = settings_path(
            &cfg.robot,
            args.config
                .as_deref()
                .filter(|c| source == &c.display().to_string()),
        );
    }
    if let Err(e @ (RobotError::Unknown(..) | RobotError::Missing(..))) = Robot::find(&cfg.robot) {
        return Err(match (&robot_source, &args.resume) {
            (None, Some(dir)) => format!(
                "{}: robot: {e}{}",
                dir.join("config.toml").display(),
                match e {
                    RobotError::Missing(..) => "; a path saved relative to the folder the run was started from needs that folder, or --robot with the file",
                    _ => "",
                }
            ),
            _ => say("robot", &e.to_string()),
        });
    }
    if let (None, None, Some(p)) = (&args.resume, &init, &cfg.init) {
        if !Path::new(p).is_file() {
            return Err(say("init", &format!("{p}: no such policy file")));
        }
    }
    if !(cfg.envs * cfg.ppo.num_steps).is_multiple_of(cfg.ppo.minibatches) {
        return Err(say(
            "ppo.minibatches",
            &format!(
                "envs x ppo.num_steps ({} x {}) must be a positive multiple of it ({})",
                cfg.envs, cfg.ppo.num_steps, cfg.ppo.minibatches
            ),
        ));
    }
    Ok(cfg)
}

/// `robot` as a run records it: a built-in name as it is, a settings file by its absolute
/// path. A relative path from the config file `config` is looked for beside that file first,
/// then in the current folder.
fn settings_path(robot: &str, config: Option<&Path>) -> String {
    if !matches!(Robot::find(robot), Ok(None) | Err(RobotError::Missing(..))) {
        return robot.to_string();
    }
    let path = Path::new(robot);
    let beside_config = config
        .filter(|_| path.is_relative())
        .map(|c| c.parent().unwrap_or(Path::new("")).join(path))
        .filter(|p| p.is_file());
    // Absolute, with links kept: the robot is named after, and its URDF found beside, the
    // file as the user named it.
    let path = beside_config.unwrap_or_else(|| path.to_path_buf());
    match std::path::absolute(&path) {
        Ok(p) if p.is_file() => p.display().to_string(),
        // Not there: kept as written, for the error that names it.
        _ => robot.to_string(),
    }
}

/// For an unknown top-level key that is a key of the task's or the learner's config, where
/// it belongs (`reward.episode_factor` is `task.reward.episode_factor`).
fn nested_hint(message: &str) -> String {
    let Some(name) = message
        .strip_prefix("unknown field `")
        .and_then(|m| m.split('`').next())
    else {
        return String::new();
    };
    let has = |t: Result<toml::Table, toml::ser::Error>| t.is_ok_and(|t| t.contains_key(name));
    if has(toml::Table::try_from(TaskConfig::default())) {
        format!(" (task settings go under task.: task.{name}...)")
    } else if has(toml::Table::try_from(PpoConfig::default())) {
        format!(" (learner settings go under ppo.: ppo.{name})")
    } else {
        String::new()
    }
}

/// Whether two robot entries name the same robot: equal, or paths to the same file.
pub(crate) fn same_robot(a: &str, b: &str) -> bool {
    a == b
        || matches!(
            (Path::new(a).canonicalize(), Path::new(b).canonicalize()),
            (Ok(x), Ok(y)) if x == y
        )
}

/// The action std and curriculum weight at `iteration` in a run's `metrics.csv`, `log`;
/// none without the file or without that iteration in it. A log that is there but cannot be
/// read is an error naming it.
fn policy_run_state(log: &Path, iteration: usize) -> Result<Option<(f64, f64)>, String> {
    if !log.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(log).map_err(|e| format!("{}: {e}", log.display()))?;
    let table = crate::eval::Table::parse(&text, log)?;
    let column = |name: &str| {
        table
            .col(name)
            .ok_or_else(|| format!("{}: no column '{name}' in its header", log.display()))
    };
    let (it_col, std_col, cw_col) = (column("iteration")?, column("action_std")?, column("cw")?);
    let at = |row: &[String]| row[it_col].parse::<usize>().ok() == Some(iteration);
    let Some(i) = table.rows.iter().position(|row| at(row)) else {
        return Ok(None);
    };
    let number = |col: usize, name: &str| {
        table.rows[i][col]
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v > 0.0)
            .ok_or_else(|| {
                format!(
                    "{}: line {}: '{name}' is not a positive number",
                    log.display(),
                    i + 2
                )
            })
    };
    Ok(Some((
        number(std_col, "action_std")?,
        number(cw_col, "cw")?,
    )))
}

/// Whether the dotted `key` names an entry of `table`.
fn lookup(table: &toml::Table, key: &str) -> bool {
    let mut t = table;
    let mut parts = key.split('.').peekable();
    while let Some(p) = parts.next() {
        match t.get(p) {
            Some(toml::Value::Table(sub)) if parts.peek().is_some() => t = sub,
            Some(_) => return parts.peek().is_none(),
            None => return false,
        }
    }
    false
}

impl TrainConfig {
    /// Checks every number for the range a run can use; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        use uprise_task::config::require;
        // Each environment holds its own simulator and history (tens of kB): past this a
        // typo would exhaust memory rather than train.
        const MAX_ENVS: usize = 1 << 20;
        require(
            (1..=MAX_ENVS).contains(&self.envs),
            "envs",
            "in 1..=1048576",
            self.envs,
        )?;
        require(
            crate::eval::TERRAINS.contains(&self.terrain.as_str()),
            "terrain",
            &format!("one of {}", crate::eval::TERRAINS.join(", ")),
            &self.terrain,
        )?;
        require(
            (0.0..=1.0).contains(&self.terrain_difficulty),
            "terrain_difficulty",
            "in [0, 1]",
            self.terrain_difficulty,
        )?;
        require(self.iterations >= 1, "iterations", ">= 1", self.iterations)?;
        require(
            self.checkpoint_every >= 1,
            "checkpoint_every",
            ">= 1",
            self.checkpoint_every,
        )?;
        require(
            self.eval_every == 0 || (1..=MAX_ENVS).contains(&self.eval_episodes),
            "eval_episodes",
            "in 1..=1048576 (or eval_every = 0)",
            self.eval_episodes,
        )?;
        self.task.validate()?;
        self.ppo.validate()
    }
}

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// The keys (dotted) whose values differ between two configs, with both values; the run
/// length is left out (a resume that only goes further changes nothing else).
pub(crate) fn changed_keys(
    before: &TrainConfig,
    after: &TrainConfig,
) -> Vec<(String, String, String)> {
    let flat = |c: &TrainConfig| {
        let mut values = BTreeMap::new();
        if let Ok(t) = toml::Table::try_from(c) {
            leaves("", &t, &mut values);
        }
        values.remove("iterations");
        values
            .into_iter()
            .map(|(k, v)| {
                let text = match v {
                    // An f32 setting reads as its f32 (0.001, not 0.0010000000474974513).
                    toml::Value::Float(x) if (x as f32) as f64 == x => (x as f32).to_string(),
                    v => v.to_string(),
                };
                (k, text)
            })
            .collect::<BTreeMap<String, String>>()
    };
    let (a, b) = (flat(before), flat(after));
    let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    let none = || "(none)".to_string();
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| {
            let old = a.get(k).cloned().unwrap_or_else(none);
            let new = b.get(k).cloned().unwrap_or_else(none);
            (k.clone(), old, new)
        })
        .collect()
}

/// The commit this binary was built from (by `build.rs`), or "unknown" outside a checkout.
pub fn git_commit() -> String {
    env!("UPRISE_GIT_COMMIT").to_string()
}

/// Success rate of the deterministic policy (mean actions, no noise or randomisation) on
/// `eval_episodes` fresh falls, the same falls every time; and the median over those falls
/// of the leg actions' RMS change per control step over the episode's last second (as
/// `uprise eval`'s `final_action_change`: about 0 for legs at rest, about 1 for a policy
/// chattering between targets, the way KYON's ED runs collapse).
fn deterministic_success(cfg: &TrainConfig, env: &RecoveryEnv, ppo: &mut Ppo) -> (f64, f64) {
    let n = cfg.eval_episodes;
    let (robot, world) = (env.robot.clone(), env.world.clone());
    let legs = robot.leg_dofs.len();
    let mut ev = RecoveryEnv::new(cfg.task.clone(), robot, world, n, cfg.seed ^ 0xE7A1);
    ev.training = false;
    ev.reset();
    let na = ev.num_actions;
    let mut actions = vec![0.0f32; n * na];
    let steps = cfg.task.episode_steps();
    // The last second's actions, `[env][step][action]`, one more step than changes.
    let last = ((1.0 / cfg.task.episode.control_dt).round() as usize).min(steps.saturating_sub(1));
    let kept = last + 1;
    let mut tail = vec![0.0f32; n * kept * na];
    let mut ok = 0;
    for t in 0..steps {
        ppo.act_mean(&ev.obs, n, &mut actions);
        if let Some(slot) = (t + kept).checked_sub(steps) {
            for e in 0..n {
                let to = (e * kept + slot) * na;
                tail[to..to + na].copy_from_slice(&actions[e * na..(e + 1) * na]);
            }
        }
        ev.step(&actions);
        ok += ev.finished().filter(|(_, r)| r.success).count();
    }
    let mut change: Vec<f64> = tail
        .chunks(kept * na)
        .map(|a| crate::eval::final_action_change(a, na, legs, last))
        .collect();
    change.sort_by(f64::total_cmp);
    let median = change.get(change.len() / 2).copied().unwrap_or(f64::NAN);
    (ok as f64 / n.max(1) as f64, median)
}

/// The iteration and environment snapshot in `path` (written by the checkpoint step).
fn read_env_state(path: &Path) -> Result<(usize, Vec<u8>), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    if bytes.len() < 8 {
        return Err(format!("{}: truncated", path.display()));
    }
    let it = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    Ok((it, bytes[8..].to_vec()))
}

/// Leaf values of a TOML table by dotted key.
fn leaves(prefix: &str, t: &toml::Table, out: &mut BTreeMap<String, toml::Value>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(sub) => leaves(&key, sub, out),
            v => {
                out.insert(key, v.clone());
            }
        }
    }
}

/// Sets dotted `key` to `value` in `t`, making the tables on the way.
fn put(t: &mut toml::Table, key: &str, value: toml::Value) {
    match key.split_once('.') {
        Some((head, rest)) => {
            let sub = t
                .entry(head)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            if let toml::Value::Table(sub) = sub {
                put(sub, rest, value);
            }
        }
        None => {
            t.insert(key.to_string(), value);
        }
    }
}

/// The configs of the run in `dir`: the one to go on from, its `config.toml` with the keys
/// it lacks (a truncated file) taken from the copy its checkpoint carries rather than from
/// the defaults; and the one the checkpoint was trained with. The file is written at the
/// start of every invocation, so where the two differ (settings changed by a resume that
/// stopped before its first checkpoint, or a hand edit) the file's values are used, and the
/// resume reports them as changes. A checkpoint from before checkpoints carried the config
/// leaves the file as the only record, its missing keys at their defaults.
fn resumed_config(dir: &Path) -> Result<(TrainConfig, TrainConfig), String> {
    let path = dir.join("config.toml");
    let ckpt = dir.join("checkpoint.safetensors");
    if !dir.is_dir() {
        return Err(format!("--resume {}: no such run folder", dir.display()));
    }
    if !ckpt.exists() {
        return Err(format!(
            "--resume {}: no checkpoint.safetensors there, so nothing to continue (a run writes its first at iteration checkpoint_every, 50 by default); to start over, remove the folder or choose another --out",
            dir.display()
        ));
    }
    let file = std::fs::read_to_string(&path)
        .map_err(|e| format!("{}: {e}", path.display()))
        .and_then(|text| {
            toml::from_str::<toml::Table>(&text).map_err(|e| toml_error(&path, &text, &e))
        });
    let saved = checkpoint::metadata(&ckpt)
        .map_err(|e| e.to_string())?
        .get("config")
        .map(|text| {
            toml::from_str::<toml::Table>(text).map_err(|e| {
                format!(
                    "{}: metadata 'config': {}",
                    ckpt.display(),
                    plain_types(e.message())
                )
            })
        })
        .transpose()?;
    let parse = |t: toml::Table, from: &Path| {
        TrainConfig::deserialize(t).map_err(|e| format!("{}: {}", from.display(), e.message()))
    };
    let Some(saved) = saved else {
        let cfg = parse(file?, &path)?;
        return Ok((cfg.clone(), cfg));
    };
    let trained = parse(saved.clone(), &ckpt)?;
    let file = match file {
        Ok(t) => t,
        Err(e) => {
            println!("{e}; the run goes on with the config its checkpoint carries");
            return Ok((trained.clone(), trained));
        }
    };
    let (mut in_file, mut in_ckpt) = (BTreeMap::new(), BTreeMap::new());
    leaves("", &file, &mut in_file);
    leaves("", &saved, &mut in_ckpt);
    let missing: Vec<&String> = in_ckpt
        .keys()
        .filter(|k| !in_file.contains_key(*k))
        .collect();
    if !missing.is_empty() {
        println!(
            "{}: {} keys missing ({}); taken from the config in {}",
            path.display(),
            missing.len(),
            missing
                .iter()
                .map(|k| k.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            ckpt.display()
        );
    }
    let mut merged = file;
    for k in missing {
        put(&mut merged, k, in_ckpt[k].clone());
    }
    Ok((parse(merged, &path)?, trained))
}

/// Locks the run folder `dir` for this process (`train.lock`, which the system unlocks
/// when the process ends, however it ends): two `train`s on one folder would both write its
/// checkpoint and log.
fn lock_run(dir: &Path) -> Result<std::fs::File, String> {
    let path = dir.join("train.lock");
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => Err(format!(
            "{}: another `uprise train` is writing this run; wait for it to end, or choose another --out",
            dir.display()
        )),
        Err(std::fs::TryLockError::Error(e)) => Err(format!("{}: {e}", path.display())),
    }
}

/// A TOML syntax error in `path` (its text `text`), with the line.
fn toml_error(path: &Path, text: &str, e: &toml::de::Error) -> String {
    match e.span() {
        Some(s) => format!(
            "{}: line {}: {}",
            path.display(),
            text[..s.start.min(text.len())].matches('\n').count() + 1,
            e.message()
        ),
        None => format!("{}: {}", path.display(), e.message()),
    }
}

/// The header of `metrics.csv`.
fn log_header() -> String {
    let mut header = String::from(
        "iteration,samples,wall_s,samples_per_s,mean_reward,episodes,success_rate,eval_success,mean_return,cw,lr,kl,entropy,value_loss,surrogate,action_std,clip_fraction",
    );
    for t in TERM_NAMES {
        header.push_str(&format!(",term_{t}"));
    }
    header
}

/// Refuses to resume the run of `ckpt` on another robot whose sizes its networks do not fit,
/// and warns where the robot's files changed since its checkpoint (the run goes on, but not
/// as it would have).
/// A robot or wheel mode the resume changes on purpose (a fine-tune, printed as a changed
/// key) gets no warning.
fn check_same_robot(
    ckpt: &Path,
    robot: &Robot,
    cfg: &TrainConfig,
    trained: &TrainConfig,
) -> Result<(), String> {
    let meta = checkpoint::metadata(ckpt).map_err(|e| e.to_string())?;
    // Another robot of the same sizes is a fine-tune (its key is printed as changed); one of
    // other sizes cannot take the checkpoint's networks.
    let sizes = uprise_task::Sizes::of(&cfg.task, robot);
    let fits = [
        ("num_obs", sizes.num_obs),
        ("num_critic_obs", sizes.num_critic_obs),
        ("num_actions", sizes.num_actions),
    ]
    .iter()
    .all(|(k, n)| meta.get(*k).is_none_or(|v| *v == n.to_string()));
    if let Some(name) = meta.get("robot").filter(|n| **n != robot.name && !fits) {
        return Err(format!(
            "{}: the run trains robot '{name}', but this resume names '{}' ({}, from --robot, \
             --set robot, --config or config.toml), whose observation and action sizes are not \
             the run's; resume it on its own robot, or start a new run from its policy with \
             --init",
            ckpt.display(),
            robot.name,
            cfg.robot
        ));
    }
    let unchanged = same_robot(&trained.robot, &cfg.robot) && trained.wheels == cfg.wheels;
    match meta.get("robot_fingerprint") {
        Some(f) if unchanged && *f != robot.fingerprint() => eprintln!(
            "warning: {}: the robot's URDF or settings changed since {} was written \
             (fingerprint {f}, now {}); the run goes on with the robot as it is now, so it \
             does not continue as it would have",
            cfg.robot,
            ckpt.display(),
            robot.fingerprint()
        ),
        _ => {}
    }
    Ok(())
}

/// A resumed run's log cut to the rows of iterations up to its checkpoint's, `start` (the
/// rest are about to be redone), and the wall clock of the last kept row. A last line cut
/// short (a kill while it was written) is dropped; any other row that is not a whole row
/// of this header is an error naming the line, before anything is written: appending to
/// it would leave a log no report or `--init` can read.
fn resumed_log(path: &Path, start: usize) -> Result<(String, f64), String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let header = log_header();
    let mut lines = text.lines();
    if lines.next() != Some(header.as_str()) {
        return Err(format!(
            "{}: line 1 is not this version's header ({} columns from 'iteration'); move the file aside to resume without it",
            path.display(),
            header.split(',').count()
        ));
    }
    let cells = header.split(',').count();
    let rows: Vec<&str> = lines.collect();
    let torn = |k: usize| k + 1 == rows.len() && !text.ends_with('\n');
    let mut kept = vec![header.as_str()];
    let mut last: Option<usize> = None;
    let mut wall = 0.0;
    for (k, row) in rows.iter().enumerate() {
        let parts: Vec<&str> = row.split(',').collect();
        let iteration = parts[0].parse::<usize>().ok();
        if iteration.is_some_and(|it| it > start) && !torn(k) {
            continue; // about to be redone
        }
        let whole = parts.len() == cells
            && iteration.is_some()
            && parts[1..].iter().all(|x| x.parse::<f64>().is_ok());
        if !whole {
            if torn(k) {
                println!("{}: line {} cut short; dropped", path.display(), k + 2);
                continue;
            }
            return Err(format!(
                "{}: line {} is not a row of {cells} numbers; mend or move the file aside to resume",
                path.display(),
                k + 2
            ));
        }
        if let Some(it) = iteration.filter(|&it| it <= start) {
            // One row per iteration from the log's first (1, or the iteration after a resume
            // that found no log): the trainer writes each before the checkpoint after it.
            if last.is_some_and(|l| it != l + 1) {
                return Err(format!(
                    "{}: line {} is iteration {it} where iteration {} belongs; mend or move the file aside to resume",
                    path.display(),
                    k + 2,
                    last.unwrap_or(0) + 1
                ));
            }
            last = Some(it);
            kept.push(row);
            wall = parts[2].parse().unwrap_or(0.0);
        }
    }
    if let Some(l) = last.filter(|&l| l != start) {
        return Err(format!(
            "{}: ends at iteration {l} but the checkpoint is at {start}; mend or move the file aside to resume",
            path.display()
        ));
    }
    Ok((kept.join("\n") + "\n", wall))
}

fn hms(s: f64) -> String {
    let s = s.max(0.0) as u64;
    format!("{}h{:02}m{:02}s", s / 3600, (s / 60) % 60, s % 60)
}

/// Runs `uprise train`.
pub fn run(args: TrainArgs) -> Result<(), Box<dyn std::error::Error>> {
    // --- configuration and run folder ------------------------------------------------------
    // A resumed run is locked before anything of it is read; a new one when its folder is made.
    let mut lock = match &args.resume {
        Some(dir) if dir.is_dir() => Some(lock_run(dir)?),
        _ => None,
    };
    let (resumed_cfg, trained_cfg) = match &args.resume {
        Some(dir) => {
            let (cfg, trained) = resumed_config(dir)?;
            (Some(cfg), Some(trained))
        }
        None => (None, None),
    };
    if let (Some(r), Some(_)) = (&args.resume, &args.init) {
        return Err(format!(
            "--resume {} --init: a resumed run goes on from its own checkpoint; --init starts a new run",
            r.display()
        )
        .into());
    }
    if let (Some(r), Some(o)) = (&args.resume, &args.out) {
        if r != o {
            return Err(format!(
                "--resume {} --out {}: a resumed run goes on in its own folder; leave out --out",
                r.display(),
                o.display()
            )
            .into());
        }
    }
    let cfg = resolve(&args, resumed_cfg.clone())?;
    // A resume may change settings (a fine-tune, by flags, `--set` or an edited
    // config.toml); the changes are printed and the config the checkpoint was trained with
    // is kept beside the new one.
    let changed: Vec<_> = trained_cfg
        .as_ref()
        .map(|before| {
            // The same settings file named another way (from another folder) is no change.
            changed_keys(before, &cfg)
                .into_iter()
                .filter(|(k, ..)| !(k == "robot" && same_robot(&before.robot, &cfg.robot)))
                .collect()
        })
        .unwrap_or_default();
    let robot = Arc::new(Robot::load(&cfg.robot, cfg.wheels, Options::default())?);
    let dir = match (&args.resume, &args.out) {
        (Some(d), _) => d.clone(),
        (None, Some(d)) => d.clone(),
        (None, None) => {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            PathBuf::from(format!("runs/{}-{secs}", robot.name))
        }
    };
    let ckpt = dir.join("checkpoint.safetensors");
    let env_path = dir.join("env_state.bin");
    if args.resume.is_none() {
        // A new run never writes over another one's files.
        let held = [
            "checkpoint.safetensors",
            "policy.safetensors",
            "policy_best.safetensors",
            "metrics.csv",
            "config.toml",
        ];
        if let Some(f) = held.iter().find(|f| dir.join(f).exists()) {
            let how = if dir.join("checkpoint.safetensors").exists() {
                format!("continue it with --resume {}", crate::shell_word(&dir))
            } else {
                "it has no checkpoint to continue from; remove the folder to start over".into()
            };
            return Err(format!(
                "{}: already holds a run ({f}); {how}, or choose another --out",
                dir.display()
            )
            .into());
        }
    }

    // --- environment and agent (a resume reads its checkpoint and snapshot first) -----------
    if let Some(trained) = &trained_cfg {
        // Before the fall pool is built: a resume on another robot fails at once.
        check_same_robot(&ckpt, &robot, &cfg, trained)?;
    }
    let world = Arc::new(crate::eval::build_world(
        &cfg.terrain,
        cfg.terrain_difficulty,
        cfg.seed,
    )?);
    let mut env = RecoveryEnv::try_new(cfg.task.clone(), robot.clone(), world, cfg.envs, cfg.seed)?;
    let mut ppo = Ppo::for_env(cfg.ppo.clone(), &env, cfg.seed);
    let mut start = 0;
    // The deterministic success and iteration of `policy_best.safetensors`, carried in the
    // checkpoint (exactly: the log rounds it).
    let mut best: Option<(f64, usize)> = None;
    if let (None, Some(path)) = (&args.resume, &cfg.init) {
        let policy = Policy::load(Path::new(path))?;
        // The policy's normaliser counts as the samples of its training at this run's size.
        let seen = (policy.meta.iteration * cfg.envs * cfg.ppo.num_steps) as f64;
        ppo.init_actor(&policy, seen.max(1.0))
            .map_err(|e| format!("{path}: {e}"))?;
        println!(
            "actor from {path} (iteration {}, robot {}); the first {} iterations train only the critic",
            policy.meta.iteration, policy.meta.robot, cfg.init_critic_iterations
        );
        let mut trained_with = cfg.clone();
        trained_with.task = policy.meta.task.clone();
        trained_with.robot = policy.meta.robot.clone();
        trained_with.wheels = policy.meta.wheels;
        for (k, old, new) in changed_keys(&trained_with, &cfg) {
            println!("  {k}: {old} (the policy's) -> {new}");
        }
    }
    if args.resume.is_some() {
        let (it, meta) = checkpoint::load(&mut ppo, &ckpt)?;
        start = it;
        let get = |k: &str| meta.get(k).and_then(|v| v.parse().ok());
        if let (Some(b), Some(i)) = (get("best_eval"), get("best_iteration")) {
            best = Some((b, i as usize));
        }
    }
    if start >= cfg.iterations {
        return Err(match args.resume {
            Some(_) => format!(
                "{}: the run is at iteration {start} already; pass --iterations N with N > {start} to go on",
                ckpt.display()
            ),
            None => format!("--iterations {}: nothing to train", cfg.iterations),
        }
        .into());
    }
    // The environments' snapshot, read once; one of another batch size is refused before
    // the fall pool is built (tens of seconds for thousands of envs).
    let snapshot = args.resume.as_ref().map(|_| read_env_state(&env_path));
    if let Some(Ok((snap_it, bytes))) = &snapshot {
        match RecoveryEnv::snapshot_envs(bytes) {
            Some(n) if *snap_it == start && n != cfg.envs => {
                return Err(format!(
                    "{}: snapshot of {n} environments, this batch has {}; the run trained with --envs {n}",
                    env_path.display(),
                    cfg.envs
                )
                .into())
            }
            _ => {}
        }
    }
    let ground = match cfg.terrain.as_str() {
        "flat" => String::new(),
        t => format!(", {t} terrain at difficulty {}", cfg.terrain_difficulty),
    };
    println!(
        "uprise train: {} ({} wheels{ground}), {}, {} -> {}",
        robot.name,
        crate::trajectory::wheel_name(cfg.wheels),
        crate::count_of(cfg.envs, "env"),
        crate::count_of(cfg.iterations, "iteration"),
        dir.display()
    );
    let t_setup = Instant::now();
    env.reset();
    println!(
        "fall pool of {} drops ready in {:.1} s",
        cfg.envs,
        t_setup.elapsed().as_secs_f64()
    );
    if let Some(snapshot) = snapshot {
        let it = start;
        // The environments' snapshot is written just before the checkpoint; a kill between
        // the two leaves one from a later iteration, which is refused.
        match snapshot {
            Ok((snap_it, bytes)) if snap_it == it => {
                env.load_state(&bytes)
                    .map_err(|e| format!("{}: {e}", env_path.display()))?;
                println!("resumed from {} at iteration {it}", ckpt.display());
            }
            // A kill between the two writes leaves the next checkpoint's snapshot; any other
            // iteration is not this run's (a corrupted or foreign file).
            Ok((snap_it, _)) if snap_it > it && snap_it <= it + cfg.checkpoint_every => println!(
                "resumed from {} at iteration {it} with fresh environments: {} is from iteration {snap_it}, so the run will not repeat an unstopped one bit for bit",
                ckpt.display(),
                env_path.display()
            ),
            Ok(_) => println!(
                "resumed from {} at iteration {it} with fresh environments: {} is not a snapshot of this run (corrupted?), so the run will not repeat an unstopped one bit for bit",
                ckpt.display(),
                env_path.display()
            ),
            Err(e) => println!(
                "resumed from {} at iteration {it} with fresh environments ({e}), so the run will not repeat an unstopped one bit for bit",
                ckpt.display()
            ),
        }
    }
    let log_path = dir.join("metrics.csv");
    let resumed_log = match args.resume {
        Some(_) if log_path.exists() => Some(resumed_log(&log_path, start)?),
        _ => None,
    };
    // Only now, with every input read, does the run folder change.
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    if lock.is_none() {
        lock = Some(lock_run(&dir)?);
    }
    let _lock = lock;
    if let (false, Some(trained)) = (changed.is_empty(), &trained_cfg) {
        let kept = dir.join(format!("config-to-{start}.toml"));
        crate::write_atomic(&kept, toml::to_string(trained)?.as_bytes())?;
        println!(
            "settings changed on resume (the config of iterations 1-{start} is kept as {}):",
            kept.display()
        );
        for (k, old, new) in &changed {
            println!("  {k}: {old} -> {new}");
        }
    }
    let config_text = toml::to_string(&cfg)?;
    crate::write_atomic(&dir.join("config.toml"), config_text.as_bytes())?;
    // One line per commit the run was trained with: a resume on another commit adds one.
    let commit_path = dir.join("git_commit.txt");
    let mut commits = if args.resume.is_some() {
        std::fs::read_to_string(&commit_path).unwrap_or_default()
    } else {
        String::new()
    };
    let commit = git_commit();
    let last = commits
        .lines()
        .last()
        .and_then(|l| l.split_whitespace().next());
    if commits.is_empty() {
        commits = format!("{commit}\n");
    } else if last != Some(commit.as_str()) {
        commits.push_str(&format!("{commit} from iteration {}\n", start + 1));
    }
    crate::write_atomic(&commit_path, commits.as_bytes())?;
    let (num_obs, num_critic_obs, num_actions) = (env.num_obs, env.num_critic_obs, env.num_actions);
    let meta = |it: usize, best: Option<(f64, usize)>| -> Vec<(&'static str, String)> {
        let mut m = vec![
            ("robot", robot.name.clone()),
            // What the robot was built from: a resume on edited robot files says so.
            ("robot_fingerprint", robot.fingerprint()),
            ("wheels", format!("{:?}", cfg.wheels)),
            ("num_obs", num_obs.to_string()),
            ("num_critic_obs", num_critic_obs.to_string()),
            ("num_actions", num_actions.to_string()),
            ("iteration_done", it.to_string()),
            // The resolved config, so a resume does not rest on config.toml alone.
            ("config", config_text.clone()),
        ];
        if let Some((b, i)) = best {
            m.push(("best_eval", b.to_string()));
            m.push(("best_iteration", i.to_string()));
        }
        m
    };

    let policy_meta = |it: usize| PolicyMeta {
        robot: cfg.robot.clone(),
        wheels: cfg.wheels,
        task: cfg.task.clone(),
        iteration: it,
        robot_fingerprint: Some(robot.fingerprint()),
    };

    // --- log ----------------------------------------------------------------------------------
    // A resumed run's wall clock goes on from the checkpoint's row.
    let mut wall_before = 0.0;
    if let Some((kept, wall)) = &resumed_log {
        crate::write_atomic(&log_path, kept.as_bytes())?;
        wall_before = *wall;
    }
    let new_log = !log_path.exists();
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)?;
    if new_log {
        writeln!(log, "{}", log_header())?;
    }

    let mut tb = crate::tfevents::EventWriter::create(&dir)
        .map_err(|e| format!("{}: {e}", dir.display()))?;

    // --- the loop ------------------------------------------------------------------------------
    let n = cfg.envs;
    let na = env.num_actions;
    let mut actions = vec![0.0f32; n * na];
    let t0 = Instant::now();
    let mut samples = start * n * cfg.ppo.num_steps;
    for it in start..cfg.iterations {
        let t_it = Instant::now();
        ppo.critic_only = cfg.init.is_some() && it < cfg.init_critic_iterations;
        ppo.schedule_std(it);
        let (mut episodes, mut successes, mut returns) = (0usize, 0usize, 0.0f64);
        let mut terms = [0.0f64; TERM_NAMES.len()];
        let steps = cfg.ppo.num_steps as f64;
        let (stats, mean_reward) = ppo.iteration(&mut env, &mut actions, |env| {
            for (t, m) in terms.iter_mut().zip(env.term_means) {
                *t += m / steps;
            }
            for (_, r) in env.finished() {
                episodes += 1;
                successes += r.success as usize;
                returns += r.ret;
            }
        });
        if !ppo.is_finite() {
            let last = start.max(it - it % cfg.checkpoint_every);
            let kept = if last > 0 {
                format!("{} from iteration {last} is kept", ckpt.display())
            } else {
                "no checkpoint was written".to_string()
            };
            return Err(format!(
                "training diverged at iteration {}: the networks' parameters are no longer finite (a smaller ppo.learning_rate or ppo.max_grad_norm may help); {kept}",
                it + 1
            )
            .into());
        }
        let mean_reward = mean_reward as f64;
        let step_samples = n * cfg.ppo.num_steps;
        samples += step_samples;
        let since_start = t0.elapsed().as_secs_f64();
        let wall = wall_before + since_start;
        let sps = step_samples as f64 / t_it.elapsed().as_secs_f64();
        let success = if episodes > 0 {
            successes as f64 / episodes as f64
        } else {
            f64::NAN
        };
        let mean_return = if episodes > 0 {
            returns / episodes as f64
        } else {
            f64::NAN
        };
        let cw = env.curriculum_weight(0);
        let due = |every: usize| every > 0 && ((it + 1) % every == 0 || it + 1 == cfg.iterations);
        let (eval_success, eval_action_change) = if due(cfg.eval_every) {
            deterministic_success(&cfg, &env, &mut ppo)
        } else {
            (f64::NAN, f64::NAN)
        };
        let mut row = format!(
            "{},{samples},{wall:.1},{sps:.0},{mean_reward:.4},{episodes},{success:.4},{eval_success:.4},{mean_return:.2},{cw:.4},{:.3e},{:.5},{:.4},{:.4},{:.5},{:.4},{:.4}",
            it + 1,
            stats.lr,
            stats.kl,
            stats.entropy,
            stats.value_loss,
            stats.surrogate,
            stats.action_std,
            stats.clip_fraction
        );
        for t in terms {
            row.push_str(&format!(",{t:.4}"));
        }
        writeln!(log, "{row}")?;
        log.flush()?;
        let mut scalars: Vec<(&str, f64)> = vec![
            ("train/mean_reward", mean_reward),
            ("train/success_rate", success),
            ("eval/success_rate", eval_success),
            ("eval/action_change", eval_action_change),
            ("train/mean_return", mean_return),
            ("train/samples_per_s", sps),
            ("curriculum/cw", cw),
            ("ppo/lr", stats.lr as f64),
            ("ppo/kl", stats.kl as f64),
            ("ppo/entropy", stats.entropy as f64),
            ("ppo/value_loss", stats.value_loss as f64),
            ("ppo/surrogate", stats.surrogate as f64),
            ("ppo/action_std", stats.action_std as f64),
            ("ppo/smoothness", stats.smoothness as f64),
        ];
        let term_tags: Vec<String> = TERM_NAMES.iter().map(|t| format!("reward/{t}")).collect();
        for (tag, t) in term_tags.iter().zip(terms) {
            scalars.push((tag.as_str(), t));
        }
        scalars.retain(|(_, v)| v.is_finite());
        tb.scalars((it + 1) as u64, &scalars)?;
        if eval_success.is_finite() {
            println!(
                "it {:>5}: deterministic policy recovers from {:.1}% of {} fresh falls; its leg actions change by {:.3} per step over the last second (median)",
                it + 1,
                eval_success * 100.0,
                cfg.eval_episodes,
                eval_action_change
            );
            // The deterministic success is not monotone in the iteration (a run can learn
            // to stand and later to chatter): the best policy seen is kept apart. Ties go
            // to the later, longer-trained one.
            if best.is_none_or(|(b, _)| eval_success >= b) {
                best = Some((eval_success, it + 1));
                Policy::from_ppo(&ppo, policy_meta(it + 1))
                    .save(&dir.join("policy_best.safetensors"))?;
            }
        }
        let done_its = it + 1 - start;
        let eta = since_start / done_its as f64 * (cfg.iterations - it - 1) as f64;
        println!(
            "it {:>5}/{} | {:>7.0} samples/s | reward/step {:>9.3} | success {:>5}% of {:>4} | std {:.3} | lr {:.1e} | {} elapsed, ETA {}",
            it + 1,
            cfg.iterations,
            sps,
            mean_reward,
            // No episode ended yet in the run's first iterations.
            if episodes > 0 {
                format!("{:.1}", success * 100.0)
            } else {
                "-".into()
            },
            episodes,
            stats.action_std,
            stats.lr,
            hms(wall),
            hms(eta)
        );
        if (it + 1) % cfg.checkpoint_every.max(1) == 0 || it + 1 == cfg.iterations {
            let mut bytes = ((it + 1) as u64).to_le_bytes().to_vec();
            bytes.extend(env.save_state());
            crate::write_atomic(&env_path, &bytes)?;
            checkpoint::save(&ppo, it + 1, &meta(it + 1, best), &ckpt)?;
            // The latest policy, and each checkpoint's kept (as rsl_rl keeps model_N.pt).
            let policy = Policy::from_ppo(&ppo, policy_meta(it + 1));
            policy.save(&dir.join("policy.safetensors"))?;
            policy.save(&dir.join(format!("policy_{}.safetensors", it + 1)))?;
        }
    }
    println!(
        "done: {} and policy.safetensors in {}",
        ckpt.display(),
        dir.display()
    );
    if let Some((b, i)) = best {
        println!(
            "best deterministic success: {:.1}% of {} falls at iteration {i} -> {}",
            b * 100.0,
            cfg.eval_episodes,
            dir.join("policy_best.safetensors").display()
        );
    }
    // What a person runs next, with this run's paths.
    let policy = dir.join(if best.is_some() {
        "policy_best.safetensors"
    } else {
        "policy.safetensors"
    });
    // On the ground it trained on: a terrain run's best was picked by the terrain criterion.
    let ground = if cfg.terrain == "flat" {
        String::new()
    } else {
        format!(
            " --terrain {} --difficulty {}",
            cfg.terrain, cfg.terrain_difficulty
        )
    };
    let word = crate::shell_word;
    let (p, d) = (word(&policy), word(&dir));
    let (play, eval, report) = (
        word(&dir.join("play")),
        word(&dir.join("eval")),
        word(&dir.join("report")),
    );
    println!("next: uprise play --policy {p}{ground} --episodes 4 --out {play}");
    println!("      uprise eval --policy {p}{ground} --episodes 2048 --out {eval}");
    println!("      uprise report {eval} {d} --out {report}");
    if cfg.terrain == "flat" {
        // The paper's evaluations (flat, the five terrains, pushes) and the report at once.
        println!("  or: uprise report --eval {p} --out {report}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use uprise_sim::Plane;
    use uprise_task::World;

    fn args(set: &[&str]) -> TrainArgs {
        TrainArgs {
            robot: None,
            config: None,
            set: set.iter().map(|s| s.to_string()).collect(),
            envs: None,
            iterations: None,
            seed: None,
            terrain: None,
            difficulty: None,
            out: None,
            resume: None,
            init: None,
        }
    }

    /// A tiny run's settings: 4 envs, short episodes (so resets and the curriculum happen),
    /// every stateful option on.
    fn tiny(out: &Path, iterations: usize, resume: bool) -> TrainArgs {
        let mut a = args(&[
            "envs=4",
            "checkpoint_every=2",
            "eval_every=2",
            "eval_episodes=3",
            "ppo.num_steps=8",
            "ppo.minibatches=2",
            "ppo.actor_hidden=[16]",
            "ppo.critic_hidden=[16]",
            "ppo.obs_normalization=true",
            "ppo.value_normalization=true",
            "task.episode.episode_s=0.3",
            "task.episode.drop_s=0.4",
        ]);
        a.iterations = Some(iterations);
        if resume {
            a.set.clear();
            a.resume = Some(out.to_path_buf());
        } else {
            a.out = Some(out.to_path_buf());
        }
        a
    }

    /// Everything a run leaves that must not depend on having been stopped: the agent's
    /// tensors, the environments' snapshot, and the log without its timing columns.
    fn outcome(dir: &Path) -> (Vec<u32>, Vec<u8>, Vec<String>) {
        let text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
        let cfg: TrainConfig = toml::from_str(&text).unwrap();
        let robot = Arc::new(Robot::load(&cfg.robot, cfg.wheels, Options::default()).unwrap());
        let world = Arc::new(World::Flat(Plane::flat()));
        let env = RecoveryEnv::new(cfg.task.clone(), robot, world, 1, 0);
        let mut ppo = Ppo::for_env(cfg.ppo.clone(), &env, 0);
        checkpoint::load(&mut ppo, &dir.join("checkpoint.safetensors")).unwrap();
        let mut bits: Vec<u32> = ppo
            .actor
            .params
            .iter()
            .chain(&ppo.critic.params)
            .chain(&ppo.log_std)
            .chain(&ppo.opt[1].v)
            .map(|x| x.to_bits())
            .collect();
        bits.push(ppo.lr.to_bits());
        let norm = ppo.value_norm.as_ref().unwrap();
        bits.push(norm.mean[0].to_bits() as u32);
        let rows = std::fs::read_to_string(dir.join("metrics.csv"))
            .unwrap()
            .lines()
            .map(|l| {
                let mut c: Vec<&str> = l.split(',').collect();
                c.drain(2..4); // wall_s, samples_per_s
                c.join(",")
            })
            .collect();
        (
            bits,
            std::fs::read(dir.join("env_state.bin")).unwrap(),
            rows,
        )
    }

    #[test]
    fn a_stopped_and_resumed_run_ends_bitwise_equal_to_an_unstopped_one() {
        let base = std::env::temp_dir().join(format!("uprise-resume-{}", std::process::id()));
        std::fs::remove_dir_all(&base).ok();
        let (whole, split) = (base.join("whole"), base.join("split"));
        run(tiny(&whole, 4, false)).unwrap();
        // Stopped after the checkpoint at iteration 2 (what a kill anywhere in iterations 3-4
        // leaves, as every file is replaced atomically), with a stray log row of iteration 3.
        run(tiny(&split, 2, false)).unwrap();
        let log = split.join("metrics.csv");
        let mut text = std::fs::read_to_string(&log).unwrap();
        let stray = text.lines().last().unwrap().replacen("2,", "3,", 1);
        text.push_str(&(stray + "\n"));
        std::fs::write(&log, text).unwrap();
        // The resumed rows' wall clock goes on from the checkpoint row's (set to 1000 s here).
        let rows: Vec<String> = std::fs::read_to_string(&log)
            .unwrap()
            .lines()
            .map(|line| {
                let mut c: Vec<&str> = line.split(',').collect();
                if c[0] == "2" {
                    c[2] = "1000.0";
                }
                c.join(",")
            })
            .collect();
        std::fs::write(&log, rows.join("\n") + "\n").unwrap();
        run(tiny(&split, 4, true)).unwrap();
        let resumed = std::fs::read_to_string(&log).unwrap();
        let wall_at_3: f64 = resumed
            .lines()
            .nth(3)
            .unwrap()
            .split(',')
            .nth(2)
            .unwrap()
            .parse()
            .unwrap();
        assert!(
            wall_at_3 >= 1000.0,
            "wall clock restarted on resume: {wall_at_3} s at iteration 3"
        );
        let (a, b) = (outcome(&whole), outcome(&split));
        assert_eq!(a.2.len(), 5, "header and 4 iterations: {:?}", a.2);
        assert_eq!(a.2, b.2, "logs differ");
        assert!(a.1 == b.1, "environment states differ");
        assert!(a.0 == b.0, "agent tensors differ");
        // Byte for byte, too: the files' headers are written in a fixed order.
        for f in [
            "checkpoint.safetensors",
            "policy.safetensors",
            "policy_4.safetensors",
            "policy_best.safetensors",
        ] {
            let (x, y) = (whole.join(f), split.join(f));
            assert!(
                std::fs::read(&x).unwrap() == std::fs::read(&y).unwrap(),
                "{f} differs between the stopped-and-resumed run and the unstopped one"
            );
        }
        // A resume on another robot is refused before anything is loaded into the agent.
        let ckpt_bytes = std::fs::read(split.join("checkpoint.safetensors")).unwrap();
        let mut other = tiny(&split, 6, true);
        other.robot = Some("kyon".into());
        let e = run(other).unwrap_err().to_string();
        assert!(
            e.contains(
                "checkpoint.safetensors: the run trains robot 'go2w', but this resume names 'kyon'"
            ),
            "{e}"
        );
        assert!(std::fs::read(split.join("checkpoint.safetensors")).unwrap() == ckpt_bytes);

        // policy_best is the policy of the iteration with the highest logged deterministic
        // success (ties to the later one).
        let log_text = std::fs::read_to_string(whole.join("metrics.csv")).unwrap();
        let mut want = (f64::NEG_INFINITY, 0);
        for row in log_text.lines().skip(1) {
            let cols: Vec<&str> = row.split(',').collect();
            let e: f64 = cols[7].parse().unwrap();
            if e.is_finite() && e >= want.0 {
                want = (e, cols[0].parse().unwrap());
            }
        }
        let best = Policy::load(&whole.join("policy_best.safetensors")).unwrap();
        assert_eq!(best.meta.iteration, want.1, "{log_text}");

        // Nothing saved is lost to a mistaken command: a new run aimed at a finished one's
        // folder, and a resume whose checkpoint is truncated, both stop before writing.
        let listing = |dir: &Path| -> Vec<(String, Vec<u8>)> {
            let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
                .unwrap()
                .map(|f| {
                    let f = f.unwrap();
                    let name = f.file_name().to_string_lossy().to_string();
                    (name, std::fs::read(f.path()).unwrap())
                })
                .collect();
            files.sort();
            files
        };
        // Runs `args`, which must fail, and checks that the folder is byte for byte as before.
        let refused = |args: TrainArgs, what: &str| -> String {
            let before = listing(&whole);
            let e = run(args).unwrap_err().to_string();
            assert!(listing(&whole) == before, "{what} changed the folder");
            e
        };
        let e = refused(tiny(&whole, 4, false), "a refused new run");
        assert!(
            e.contains("already holds a run") && e.contains("--resume"),
            "{e}"
        );
        let ckpt = whole.join("checkpoint.safetensors");
        let bytes = std::fs::read(&ckpt).unwrap();
        // A run stopped before its first checkpoint: neither continued nor written over,
        // and neither error sends the user to the other.
        std::fs::remove_file(&ckpt).unwrap();
        let e = refused(tiny(&whole, 6, true), "a resume without a checkpoint");
        assert!(e.contains("no checkpoint.safetensors there"), "{e}");
        let e = refused(tiny(&whole, 4, false), "a new run over a stopped one");
        assert!(e.contains("no checkpoint to continue from"), "{e}");
        std::fs::write(&ckpt, &bytes).unwrap();
        std::fs::write(&ckpt, &bytes[..bytes.len() / 3]).unwrap();
        let e = refused(tiny(&whole, 6, true), "a failed resume");
        assert!(e.contains("checkpoint.safetensors"), "{e}");
        // The checkpoint whole again, but the environments' snapshot is of 4 envs, not 8.
        std::fs::write(&ckpt, &bytes).unwrap();
        let mut wider = tiny(&whole, 6, true);
        wider.envs = Some(8);
        let e = refused(wider, "a resume with other envs");
        assert!(
            e.contains("env_state.bin") && e.contains("the run trained with --envs 4"),
            "{e}"
        );
        let e = run(tiny(&split, 4, true)).unwrap_err().to_string();
        assert!(e.contains("iteration 4 already"), "{e}");

        // A resume with the same settings keeps one config; a fine-tune that changes one
        // keeps the config of the iterations before it beside the new one.
        let kept = split.join("config-to-4.toml");
        assert!(!kept.exists(), "a plain resume kept a second config");
        let before = std::fs::read(split.join("config.toml")).unwrap();
        let mut tune = tiny(&split, 6, true);
        tune.set.push("ppo.entropy_coef=0.0".into());
        run(tune).unwrap();
        assert!(std::fs::read(&kept).unwrap() == before, "{kept:?}");
        let now: TrainConfig =
            toml::from_str(&std::fs::read_to_string(split.join("config.toml")).unwrap()).unwrap();
        assert_eq!(now.ppo.entropy_coef, 0.0);
        assert_eq!(now.iterations, 6);

        // A new run started from the finished run's policy keeps its actor through the
        // critic-only iterations, and its config says where it started.
        let tuned = base.join("init");
        let mut from = tiny(&tuned, 2, false);
        from.init = Some(whole.clone());
        from.set.push("init_critic_iterations=2".into());
        run(from).unwrap();
        let before = Policy::load(&whole.join("policy.safetensors")).unwrap();
        let after = Policy::load(&tuned.join("policy.safetensors")).unwrap();
        assert!(before.actor.params == after.actor.params, "the actor moved");
        let cfg: TrainConfig =
            toml::from_str(&std::fs::read_to_string(tuned.join("config.toml")).unwrap()).unwrap();
        let want = whole.join("policy.safetensors").display().to_string();
        assert_eq!(cfg.init, Some(want));
        // Its std and curriculum weight are where the policy's run left them: here a log
        // beside a copy of the policy, with numbers no default has.
        let logged = base.join("logged");
        std::fs::create_dir_all(&logged).unwrap();
        std::fs::copy(
            whole.join("policy.safetensors"),
            logged.join("policy.safetensors"),
        )
        .unwrap();
        let log = |rows: &str| {
            let header = "iteration,samples,cw,lr,action_std";
            std::fs::write(logged.join("metrics.csv"), format!("{header}\n{rows}")).unwrap();
        };
        let it = before.meta.iteration;
        log(&format!(
            "{},1,0.5,1e-3,0.9\n{it},2,0.77,1e-3,0.61\n",
            it - 1
        ));
        let mut from = tiny(&base.join("unused"), 2, false);
        from.init = Some(logged.clone());
        let cfg = resolve(&from, None).unwrap();
        assert_eq!((cfg.ppo.init_std, cfg.task.reward.cw0), (0.61, 0.77));
        // What the inputs set stays.
        from.set.push("ppo.init_std=0.5".into());
        let cfg = resolve(&from, None).unwrap();
        assert_eq!((cfg.ppo.init_std, cfg.task.reward.cw0), (0.5, 0.77));
        from.set.pop();
        // A log without the policy's iteration, or none, leaves them as they were (here the
        // defaults, which the policy's run had); a broken one is named.
        let defaults = TrainConfig::default();
        let plain = (defaults.ppo.init_std, defaults.task.reward.cw0);
        log(&format!("{},1,0.5,1e-3,0.9\n", it + 1));
        let cfg = resolve(&from, None).unwrap();
        assert_eq!((cfg.ppo.init_std, cfg.task.reward.cw0), plain);
        log(&format!("{it},2,abc,1e-3,0.61\n"));
        let e = resolve(&from, None).unwrap_err();
        assert!(e.contains("metrics.csv: line 2: 'cw'"), "{e}");
        std::fs::remove_file(logged.join("metrics.csv")).unwrap();
        let cfg = resolve(&from, None).unwrap();
        assert_eq!((cfg.ppo.init_std, cfg.task.reward.cw0), plain);
        // It trains on the task, robot and wheels the policy learned on, unless set: here a
        // fixed-wheel baseline (ED off) policy stays one.
        let mut baseline = before.clone();
        baseline.meta.task.reward.episode_factor = false;
        baseline.meta.wheels = WheelMode::Fixed;
        baseline.meta.robot = "kyon".into();
        baseline.meta.task.episode.episode_s = 0.4;
        let dir = base.join("baseline");
        std::fs::create_dir_all(&dir).unwrap();
        baseline.save(&dir.join("policy.safetensors")).unwrap();
        let mut from = tiny(&base.join("unused"), 2, false);
        from.init = Some(dir.clone());
        let cfg = resolve(&from, None).unwrap();
        assert!(!cfg.task.reward.episode_factor);
        assert_eq!(cfg.wheels, WheelMode::Fixed);
        assert_eq!(cfg.robot, "kyon");
        // A bad value among the policy's is blamed on it.
        from.set.push("task.episode.drop_s=100".into());
        let e = resolve(&from, None).unwrap_err();
        assert!(
            e.contains("baseline/policy.safetensors (the policy's): task.episode.drop_max_s"),
            "{e}"
        );
        from.set.pop();
        // What the inputs set wins: tiny's `--set task.episode.episode_s=0.3`, a config
        // file, `--set` and `--robot`.
        assert_eq!(cfg.task.episode.episode_s, 0.3);
        let file = dir.join("tune.toml");
        std::fs::write(&file, "[task.reward]\nepisode_factor = true\n").unwrap();
        from.config = Some(file);
        from.set.push("wheels=\"active\"".into());
        from.robot = Some("go2w".into());
        let cfg = resolve(&from, None).unwrap();
        assert!(cfg.task.reward.episode_factor);
        assert_eq!(cfg.wheels, WheelMode::Active);
        assert_eq!(cfg.robot, "go2w");
        // A policy of other layers is refused before anything is written, naming the file.
        let wide = base.join("init-wide");
        let mut other = tiny(&wide, 2, false);
        other.init = Some(whole.clone());
        other.set.push("ppo.actor_hidden=[8]".into());
        let e = run(other).unwrap_err().to_string();
        assert!(
            e.contains("policy.safetensors") && e.contains("actor layers"),
            "{e}"
        );
        assert!(!wide.exists(), "a refused run made its folder");
        let mut both = tiny(&split, 8, true);
        both.init = Some(whole.clone());
        let e = run(both).unwrap_err().to_string();
        assert!(e.contains("--init starts a new run"), "{e}");

        // A config.toml cut short is made whole from the config the checkpoint carries, not
        // from the defaults (tiny's 8 steps per rollout, 2 minibatches, 16-unit layers); one
        // that is not TOML at all is replaced by it.
        let path = whole.join("config.toml");
        let full = std::fs::read_to_string(&path).unwrap();
        let want: TrainConfig = toml::from_str(&full).unwrap();
        let at = |iterations: usize, seed: u64| TrainConfig {
            iterations,
            seed,
            ..want.clone()
        };
        let now =
            || -> TrainConfig { toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap() };
        std::fs::write(&path, &full[..full.find("[ppo]").unwrap()]).unwrap();
        run(tiny(&whole, 5, true)).unwrap();
        assert_eq!(now(), at(5, 1));
        std::fs::write(&path, "envs = ").unwrap();
        run(tiny(&whole, 6, true)).unwrap();
        assert_eq!(now(), at(6, 1));
        // A hand edit is a change of settings, as a `--set` is: it is used, and the config
        // the checkpoint was trained with is kept.
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, text.replace("seed = 1\n", "seed = 3\n")).unwrap();
        run(tiny(&whole, 7, true)).unwrap();
        assert_eq!(now(), at(7, 3));
        let kept = std::fs::read_to_string(whole.join("config-to-6.toml")).unwrap();
        assert_eq!(toml::from_str::<TrainConfig>(&kept).unwrap(), at(6, 1));
        // A checkpoint from before checkpoints carried the config resumes from the file
        // alone: whole, as it was; cut short, with the defaults' layer sizes, which the
        // checkpoint's tensors refuse.
        let ckpt = whole.join("checkpoint.safetensors");
        let cfg = now();
        let robot = Arc::new(Robot::load(&cfg.robot, cfg.wheels, Options::default()).unwrap());
        let world = Arc::new(World::Flat(Plane::flat()));
        let env = RecoveryEnv::new(cfg.task.clone(), robot, world, 1, 0);
        let mut ppo = Ppo::for_env(cfg.ppo.clone(), &env, 0);
        let (it, meta) = checkpoint::load(&mut ppo, &ckpt).unwrap();
        let extra: Vec<(&str, String)> = meta
            .iter()
            .filter(|(k, _)| k.as_str() != "config")
            .map(|(k, v)| (k.as_str(), v.clone()))
            .collect();
        checkpoint::save(&ppo, it, &extra, &ckpt).unwrap();
        assert!(!checkpoint::metadata(&ckpt).unwrap().contains_key("config"));
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, &text[..text.find("[ppo]").unwrap()]).unwrap();
        let e = run(tiny(&whole, 8, true)).unwrap_err().to_string();
        assert!(
            e.contains("checkpoint.safetensors") && e.contains("has shape"),
            "{e}"
        );
        std::fs::write(&path, &text).unwrap();
        run(tiny(&whole, 8, true)).unwrap();
        assert_eq!(now(), at(8, 3));
        std::fs::remove_dir_all(&base).ok();
    }

    #[test]
    fn a_run_on_terrain_trains_there_and_says_so() {
        let base = std::env::temp_dir().join(format!("uprise-terrain-{}", std::process::id()));
        std::fs::remove_dir_all(&base).ok();
        let (flat, stairs) = (base.join("flat"), base.join("stairs"));
        run(tiny(&flat, 2, false)).unwrap();
        let mut a = tiny(&stairs, 2, false);
        a.terrain = Some("stairs".into());
        a.difficulty = Some(0.8);
        run(a).unwrap();
        let cfg: TrainConfig =
            toml::from_str(&std::fs::read_to_string(stairs.join("config.toml")).unwrap()).unwrap();
        assert_eq!(
            (cfg.terrain.as_str(), cfg.terrain_difficulty),
            ("stairs", 0.8)
        );
        // Same seed, other ground: the environments end elsewhere.
        let state = |d: &Path| std::fs::read(d.join("env_state.bin")).unwrap();
        assert!(
            state(&flat) != state(&stairs),
            "the stairs run's envs are on flat ground"
        );
        // A resume keeps its ground (the config's), bit for bit as if not stopped.
        let whole = base.join("whole");
        let mut a = tiny(&whole, 4, false);
        a.terrain = Some("stairs".into());
        a.difficulty = Some(0.8);
        run(a).unwrap();
        run(tiny(&stairs, 4, true)).unwrap();
        assert!(
            outcome(&stairs) == outcome(&whole),
            "a resumed terrain run differs"
        );
        // Bad values name their flag or key.
        let mut a = tiny(&base.join("bad"), 2, false);
        a.terrain = Some("lava".into());
        let e = resolve(&a, None).unwrap_err();
        assert!(e.starts_with("--terrain: ") && e.contains("mixed"), "{e}");
        a.terrain = None;
        a.difficulty = Some(1.5);
        let e = resolve(&a, None).unwrap_err();
        assert!(e.starts_with("--difficulty: "), "{e}");
        a.difficulty = None;
        a.set.push("terrain=lava".into());
        let e = resolve(&a, None).unwrap_err();
        assert!(e.starts_with("--set terrain: "), "{e}");
        std::fs::remove_dir_all(&base).ok();
    }

    #[test]
    fn the_recorded_commit_is_a_commit_of_this_checkout() {
        // build.rs embeds HEAD as it was at build time: HEAD itself, or one of its ancestors
        // if commits came after the build (so the test does not race a commit).
        let git = |args: &[&str]| {
            std::process::Command::new("git")
                .args(args)
                .output()
                .ok()
                .filter(|o| o.status.success())
        };
        let built = git_commit();
        if git(&["rev-parse", "HEAD"]).is_none() {
            assert_eq!(built, "unknown");
            return;
        }
        assert!(
            built.len() == 40 && built.bytes().all(|b| b.is_ascii_hexdigit()),
            "{built:?}"
        );
        assert!(
            git(&["merge-base", "--is-ancestor", &built, "HEAD"]).is_some(),
            "{built} is not HEAD or an ancestor of it"
        );
    }

    #[test]
    fn a_diverging_run_stops_without_saving_its_parameters() {
        let dir = std::env::temp_dir().join(format!("uprise-diverge-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        let mut a = tiny(&dir, 4, false);
        a.set.extend(
            [
                "ppo.learning_rate=1e6",
                "ppo.adaptive_lr=false",
                "ppo.max_grad_norm=1e30",
            ]
            .map(String::from),
        );
        let e = run(a).unwrap_err().to_string();
        assert!(e.contains("training diverged at iteration"), "{e}");
        assert!(!dir.join("checkpoint.safetensors").exists());
        assert!(!dir.join("policy.safetensors").exists());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn bad_values_name_their_key_and_where_they_came_from() {
        let e = resolve(&args(&["task.reward.joint_pos=abc"]), None).unwrap_err();
        assert!(
            e.starts_with("--set task.reward.joint_pos: invalid type")
                && e.ends_with("expected a number"),
            "{e}"
        );
        let e = resolve(&args(&["task.reward.bogus=1"]), None).unwrap_err();
        assert!(
            e.contains("--set task.reward.bogus") && e.contains("bogus"),
            "{e}"
        );
        for (set, key) in [
            ("task.episode.control_dt=0", "task.episode.control_dt"),
            ("task.episode.episode_s=0", "task.episode.episode_s"),
            (
                "task.randomization.friction=[1.3, 0.7]",
                "task.randomization.friction",
            ),
            (
                "task.randomization.link_mass=1",
                "task.randomization.link_mass",
            ),
            ("ppo.actor_hidden=[0]", "ppo.actor_hidden"),
            ("ppo.num_steps=0", "ppo.num_steps"),
            ("ppo.learning_rate=nan", "ppo.learning_rate"),
            ("ppo.init_std=-1", "ppo.init_std"),
            ("ppo.gamma=2", "ppo.gamma"),
            ("checkpoint_every=0", "checkpoint_every"),
        ] {
            let e = resolve(&args(&[set]), None).unwrap_err();
            assert!(
                e.starts_with(&format!("--set {key}: must be")),
                "{set}: {e}"
            );
        }
        let dir = std::env::temp_dir().join(format!("uprise-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("c.toml");
        std::fs::write(&file, "[ppo]\nepochs = \"five\"\n").unwrap();
        let mut a = args(&["ppo.learning_rate=3e-4"]);
        a.config = Some(file.clone());
        let e = resolve(&a, None).unwrap_err();
        assert!(
            e.starts_with(&format!("{}: ppo.epochs: invalid type", file.display()))
                && e.ends_with("expected a whole number (0 or more) (line 2)"),
            "{e}"
        );
        let mut a = args(&[]);
        a.envs = Some(0);
        let e = resolve(&a, None).unwrap_err();
        assert!(e.starts_with("--envs: must be"), "{e}");
        // A check across keys names a key the file did not set: the file is named with the
        // defaults, not the defaults alone.
        let from_file = |text: &str| {
            std::fs::write(&file, text).unwrap();
            let mut a = args(&[]);
            a.config = Some(file.clone());
            resolve(&a, None).unwrap_err()
        };
        let e = from_file("[task.episode]\ncontrol_dt = 100.0\n");
        let want = format!(
            "{} with the defaults: task.episode.episode_s: must be",
            file.display()
        );
        assert!(e.starts_with(&want), "{e}");
        // A syntax error gives its line (here the start of line 2).
        let e = from_file("seed = 3\nenvs = \n");
        assert!(
            e.starts_with(&format!("{}: line 2: ", file.display())),
            "{e}"
        );
        // A task key without its table, in a file: where it belongs, and its line.
        std::fs::write(&file, "[reward]\nepisode_factor = false\n").unwrap();
        let mut a = args(&[]);
        a.config = Some(file.clone());
        let e = resolve(&a, None).unwrap_err();
        assert!(e.contains("task.reward") && e.ends_with("(line 1)"), "{e}");
        // A --set of the whole table replaces the file's bad value in it.
        std::fs::write(&file, "[ppo]\nepochs = \"x\"\n").unwrap();
        let mut a = args(&["ppo={epochs=3}"]);
        a.config = Some(file.clone());
        assert_eq!(resolve(&a, None).unwrap().ppo.epochs, 3);
        // An unknown key is the file's, with a --set beside it in the same table.
        std::fs::write(&file, "[ppo]\nlearning_rate = 1e-3\nbogus = 1\n").unwrap();
        let mut a = args(&["ppo.epochs=3"]);
        a.config = Some(file.clone());
        let e = resolve(&a, None).unwrap_err();
        assert!(
            e.starts_with(&format!(
                "{}: ppo.bogus: unknown field `bogus`",
                file.display()
            )) && e.ends_with("(line 3)"),
            "{e}"
        );
        let e = from_file("iterations = 0\n");
        assert!(
            e.starts_with(&format!("{}: iterations: must be >= 1", file.display())),
            "{e}"
        );
        let e = from_file("[ppo]\nminibatches = 100000\n");
        assert!(
            e.starts_with(&format!("{}: ppo.minibatches: ", file.display())),
            "{e}"
        );
        let e = from_file("init = \"/nonexistent/policy.safetensors\"\n");
        assert!(
            e.starts_with(&format!(
                "{}: init: /nonexistent/policy.safetensors: no such policy file",
                file.display()
            )),
            "{e}"
        );
        let e = resolve(&args(&["robot=\"spot\""]), None).unwrap_err();
        assert!(e.starts_with("--set robot: unknown robot 'spot'"), "{e}");
        // A flag replaces the file's value unread: a bad one there is not the flag's fault.
        std::fs::write(&file, "envs = 16.5\n").unwrap();
        let mut a = args(&[]);
        a.config = Some(file.clone());
        a.envs = Some(16);
        assert_eq!(resolve(&a, None).unwrap().envs, 16);
        a.envs = None;
        let e = resolve(&a, None).unwrap_err();
        assert!(
            e.starts_with(&format!("{}: envs: invalid type", file.display())),
            "{e}"
        );
        // A settings file is recorded by its absolute path; a config file's relative one is
        // found beside that file.
        let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots");
        for f in ["kyon.toml", "kyon.urdf"] {
            std::fs::copy(assets.join(f), dir.join(f)).unwrap();
        }
        std::fs::write(&file, "robot = \"kyon.toml\"\n").unwrap();
        let cfg = resolve(&a, None).unwrap();
        let want = std::path::absolute(dir.join("kyon.toml")).unwrap();
        assert_eq!(Path::new(&cfg.robot), want);
        let mut a = args(&[]);
        a.robot = Some(dir.join("kyon.toml").display().to_string());
        assert_eq!(Path::new(&resolve(&a, None).unwrap().robot), want);
        assert!(same_robot(
            &cfg.robot,
            &dir.join(".").join("kyon.toml").display().to_string()
        ));
        // Built-in names stay names.
        a.robot = Some("kyon".into());
        assert_eq!(resolve(&a, None).unwrap().robot, "kyon");
        // A resumed run's bad value is its config.toml's.
        let mut a = args(&[]);
        a.resume = Some(dir.clone());
        let mut resumed = TrainConfig::default();
        resumed.ppo.learning_rate = -1.0;
        let e = resolve(&a, Some(resumed)).unwrap_err();
        let want = format!(
            "{}: ppo.learning_rate: must be",
            dir.join("config.toml").display()
        );
        assert!(e.starts_with(&want), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// Two `train`s on one run folder: the second is refused before it writes anything.
    #[test]
    fn a_run_folder_is_written_by_one_train_at_a_time() {
        let dir = std::env::temp_dir().join(format!("uprise-lock-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(&dir).unwrap();
        let held = lock_run(&dir).unwrap();
        let e = run(tiny(&dir, 1, false)).unwrap_err().to_string();
        assert!(
            e.contains("another `uprise train` is writing this run"),
            "{e}"
        );
        assert!(!dir.join("config.toml").exists());
        drop(held);
        run(tiny(&dir, 1, false)).unwrap();
        assert!(dir.join("policy.safetensors").exists());
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A resumed run's log: a last line cut short is dropped, rows past the checkpoint go,
    /// and any other broken row is refused naming its line (appending to it would leave a
    /// log nothing can read).
    #[test]
    fn a_resumed_log_is_cut_to_the_checkpoint_and_a_broken_one_refused() {
        let dir = std::env::temp_dir().join(format!("uprise-log-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("metrics.csv");
        let header = log_header();
        let cells = header.split(',').count();
        let row = |it: usize, wall: f64| {
            let mut r = vec![it.to_string(), "24".into(), wall.to_string()];
            r.resize(cells, "NaN".into());
            r.join(",")
        };
        let whole = format!(
            "{header}\n{}\n{}\n{}\n",
            row(1, 1.5),
            row(2, 3.0),
            row(3, 4.5)
        );
        std::fs::write(&path, format!("{whole}4,24,6")).unwrap();
        let (kept, wall) = resumed_log(&path, 2).unwrap();
        assert_eq!(
            kept,
            format!("{header}\n{}\n{}\n", row(1, 1.5), row(2, 3.0))
        );
        assert_eq!(wall, 3.0);
        for broken in [
            format!("{header}\n{}\n1,zz\n{}\n", row(1, 1.5), row(2, 3.0)),
            format!("a,b\n{}\n", row(1, 1.5)),
            format!("{header}\n{}\n{}\n", row(1, 1.5), &row(2, 3.0)[..20]),
            format!("{header}\n{}\n{}\n", row(1, 1.5), row(1, 1.5)),
        ] {
            std::fs::write(&path, &broken).unwrap();
            let e = resumed_log(&path, 2).unwrap_err();
            assert!(e.starts_with(&format!("{}: line ", path.display())), "{e}");
        }
        std::fs::write(&path, format!("{header}\n{}\n", row(1, 1.5))).unwrap();
        let e = resumed_log(&path, 2).unwrap_err();
        assert!(
            e.contains("ends at iteration 1 but the checkpoint is at 2"),
            "{e}"
        );
        // A row missing in the middle is refused; a log begun by a resume that found none
        // (moved aside, as these errors advise) starts later and is whole.
        let gap = format!("{header}\n{}\n{}\n", row(1, 1.5), row(3, 4.5));
        std::fs::write(&path, gap).unwrap();
        let e = resumed_log(&path, 3).unwrap_err();
        assert!(
            e.contains("is iteration 3 where iteration 2 belongs"),
            "{e}"
        );
        let later = format!("{header}\n{}\n{}\n", row(3, 4.5), row(4, 6.0));
        std::fs::write(&path, &later).unwrap();
        assert_eq!(resumed_log(&path, 4).unwrap().0, later);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn set_overrides_keys_and_rejects_unknown_ones() {
        let cfg = resolve(
            &args(&[
                "task.reward.episode_factor=false",
                "ppo.learning_rate=3e-4",
                "envs=64",
            ]),
            None,
        )
        .unwrap();
        assert!(!cfg.task.reward.episode_factor);
        assert_eq!(cfg.ppo.learning_rate, 3e-4);
        assert_eq!(cfg.envs, 64);
        let e = resolve(&args(&["task.reward.episode_factr=false"]), None).unwrap_err();
        assert!(e.contains("episode_factr"), "{e}");
        // A task or learner key without its table says where it belongs.
        let e = resolve(&args(&["reward.episode_factor=false"]), None).unwrap_err();
        assert!(e.contains("task.reward"), "{e}");
        let e = resolve(&args(&["learning_rate=1e-3"]), None).unwrap_err();
        assert!(e.contains("ppo.learning_rate"), "{e}");
        let e = resolve(&args(&["envs=7", "ppo.minibatches=5"]), None).unwrap_err();
        assert!(e.contains("multiple"), "{e}");
    }
}
