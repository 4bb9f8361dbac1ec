//! `uprise bench`: throughput figures, each against a baseline measured in the same run.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

use clap::Subcommand;
use glam::{DQuat, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uprise_robot::{Robot, WheelMode};
use uprise_sim::model::{set_free_pose, Actuator, Options};
use uprise_sim::{step, Batch, Data, Plane};

/// What to measure.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// Control steps/s of the recovery task (4 physics substeps, observations, rewards)
    /// with random actions, on 1 and 2 threads.
    Env {
        /// Robot.
        #[arg(long, default_value = "go2w")]
        robot: String,
        /// Environments.
        #[arg(long, default_value_t = 4096, value_parser = crate::count_in::<usize>(1, 1 << 20))]
        envs: usize,
        /// Timed control steps.
        #[arg(long, default_value_t = 50, value_parser = crate::count_in::<usize>(1, 1 << 24))]
        steps: usize,
    },
    /// Samples/s of the whole training loop (rollout + update), where the time goes, and the
    /// update's GFLOP/s against plain matrix products of the same shapes.
    Train {
        /// Robot.
        #[arg(long, default_value = "go2w")]
        robot: String,
        /// Environments.
        #[arg(long, default_value_t = 4096, value_parser = crate::count_in::<usize>(1, 1 << 20))]
        envs: usize,
        /// Timed iterations (after one warm-up).
        #[arg(long, default_value_t = 3, value_parser = crate::count_in::<usize>(1, 1000))]
        iterations: usize,
    },
    /// Physics steps/s per core (dt 5 ms) standing, lying and flailing, against MuJoCo.
    Sim {
        /// Robots (built-in names or settings files).
        #[arg(long, value_delimiter = ',', default_value = "go2w,kyon")]
        robots: Vec<String>,
        /// Timed steps per scene.
        #[arg(long, default_value_t = 20_000, value_parser = crate::count_in::<usize>(1, 1 << 30))]
        steps: usize,
        /// Environments for the thread-scaling measurement (0: skip it).
        #[arg(long, default_value_t = 256, value_parser = crate::count_in::<usize>(0, 1 << 20))]
        envs: usize,
        /// Skip the MuJoCo baseline.
        #[arg(long)]
        no_mujoco: bool,
        /// Scenes to time (standing, lying, flailing); the thread-scaling batch runs only
        /// with flailing among them.
        #[arg(long, value_delimiter = ',', default_value = "standing,lying,flailing")]
        scenes: Vec<String>,
    },
}

/// Runs a benchmark.
pub fn run(cmd: BenchCommand) -> Result<(), Box<dyn std::error::Error>> {
    match cmd {
        BenchCommand::Sim {
            robots,
            steps,
            envs,
            no_mujoco,
            scenes,
        } => bench_sim(&robots, &scenes, steps, envs, no_mujoco),
        BenchCommand::Env { robot, envs, steps } => bench_env(&robot, envs, steps),
        BenchCommand::Train {
            robot,
            envs,
            iterations,
        } => crate::bench_train::bench_train(&robot, envs, iterations),
    }
}

const SCENES: [&str; 3] = ["standing", "lying", "flailing"];
/// Steps between new flailing targets (0.2 s at 5 ms).
const CHUNK: usize = 40;

/// The scene's start state (the lying scenes settle for 1 s first, untimed).
fn scene_start(robot: &Robot, scene: &str) -> Data {
    let model = &robot.model;
    let mut data = Data::new(model);
    data.ctrl.copy_from_slice(&robot.default_ctrl());
    data.qpos.copy_from_slice(&robot.standing_qpos());
    if scene == "standing" {
        data.qpos[2] += 0.01;
    } else {
        // On its back, dropped from 0.5 m.
        set_free_pose(
            &mut data.qpos,
            DVec3::new(0.0, 0.0, 0.5),
            DQuat::from_rotation_x(std::f64::consts::PI),
        );
        for _ in 0..(1.0 / model.opt.dt) as usize {
            step(model, &mut data, &Plane::flat());
        }
    }
    data
}

/// New random targets: legs uniform within their limits, wheels uniform in +-10 rad/s.
fn flail_targets(robot: &Robot, data: &mut Data, rng: &mut ChaCha8Rng) {
    for &d in &robot.leg_dofs {
        let (lo, hi) = robot.model.dof[d].range.unwrap_or((-1.0, 1.0));
        data.ctrl[d] = rng.random_range(lo..hi);
    }
    for &d in &robot.wheel_dofs {
        data.ctrl[d] = rng.random_range(-10.0..10.0);
    }
}

/// Steps/s of one environment on one thread, and the mean contact count.
fn time_scene(robot: &Robot, scene: &str, steps: usize) -> (f64, f64) {
    let mut data = scene_start(robot, scene);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let ground = Plane::flat();
    let chunks = steps.div_ceil(CHUNK);
    let mut contacts = 0usize;
    let mut wall = 0.0;
    let mut sweeps = 0usize;
    let mut rows = 0usize;
    let debug = std::env::var("UPRISE_BENCH_DEBUG").is_ok();
    for _ in 0..chunks {
        if scene == "flailing" {
            flail_targets(robot, &mut data, &mut rng);
        }
        let t0 = Instant::now();
        for _ in 0..CHUNK {
            step(&robot.model, &mut data, &ground);
            if debug {
                sweeps += data.solver_iterations;
                rows += data.solver_rows;
            }
        }
        wall += t0.elapsed().as_secs_f64();
        contacts += data.contacts.len();
    }
    assert!(data.is_finite(), "{scene}: state went non-finite");
    if debug {
        for c in &data.contacts {
            eprintln!(
                "  {} feature {} gap {:.2} mm impulse {:.3}",
                robot.model.body_name[c.body],
                c.feature,
                c.gap * 1e3,
                c.impulse[0]
            );
        }
        eprintln!(
            "{scene}: mean sweeps {:.1}, rows {:.1}",
            sweeps as f64 / (chunks * CHUNK) as f64,
            rows as f64 / (chunks * CHUNK) as f64
        );
    }
    (
        (chunks * CHUNK) as f64 / wall,
        contacts as f64 / chunks as f64,
    )
}

/// Batch throughput (env steps/s) flailing on a pool of `threads`.
fn time_batch(robot: &Robot, envs: usize, threads: usize, chunks: usize) -> f64 {
    let start = scene_start(robot, "flailing");
    let mut batch = Batch::new(Arc::new(robot.model.clone()), envs);
    batch.envs.iter_mut().for_each(|d| *d = start.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let ground = Plane::flat();
    let mut wall = 0.0;
    for _ in 0..chunks {
        for d in batch.envs.iter_mut() {
            flail_targets(robot, d, &mut rng);
        }
        let t0 = Instant::now();
        pool.install(|| batch.step(&ground, CHUNK));
        wall += t0.elapsed().as_secs_f64();
    }
    (envs * chunks * CHUNK) as f64 / wall
}

/// Per-joint settings for the MuJoCo script, so both simulators run the same robot.
fn joint_settings_json(robot: &Robot) -> String {
    let m = &robot.model;
    let mut entries = Vec::new();
    for d in 6..m.nv {
        let name = &m.joint_name[m.dof_body[d]];
        let p = m.dof[d];
        let (kp, kd) = match m.dof_actuator[d] {
            Actuator::Position { kp, kd } => (kp, kd),
            Actuator::Velocity { kd } => (0.0, kd),
            _ => (0.0, 0.0),
        };
        let default = robot
            .leg_dofs
            .iter()
            .position(|&x| x == d)
            .map(|k| robot.default_leg_pos[k])
            .unwrap_or(0.0);
        entries.push(format!(
            "\"{name}\": {{\"kp\": {kp}, \"kd\": {kd}, \"armature\": {}, \"damping\": {}, \"frictionloss\": {}, \"default\": {default}}}",
            p.armature, p.damping, p.frictionloss
        ));
    }
    format!("{{{}}}", entries.join(", "))
}

fn repo_root() -> PathBuf {
    // The binary may run from anywhere; the tools live next to the workspace.
    let here = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    here.canonicalize().unwrap_or(here)
}

/// The URDF file MuJoCo loads for robot `name`: a built-in robot's in the workspace, a
/// settings file's beside that file (where `Robot::load` read it).
fn urdf_file(name: &str, urdf: &str) -> Result<PathBuf, String> {
    Ok(
        match Robot::find(name).map_err(|e| format!("--robots: {e}"))? {
            Some(_) => repo_root().join("assets/robots").join(urdf),
            None => Path::new(name)
                .parent()
                .unwrap_or(Path::new("."))
                .join(urdf),
        },
    )
}

/// MuJoCo's steps/s and mean contacts for the same scene, via `tools/bench_mujoco.py`, on
/// the robot's own URDF file.
fn mujoco_scene(
    robot: &Robot,
    urdf: &Path,
    scene: &str,
    steps: usize,
) -> Result<(f64, f64), String> {
    let root = repo_root();
    let settings = std::env::temp_dir().join(format!(
        "uprise-bench-{}-{}.json",
        robot.name,
        std::process::id()
    ));
    std::fs::File::create(&settings)
        .and_then(|mut f| f.write_all(joint_settings_json(robot).as_bytes()))
        .map_err(|e| e.to_string())?;
    let out = Command::new("python3")
        .arg(root.join("tools/bench_mujoco.py"))
        .arg("--urdf")
        .arg(urdf)
        .args(["--scene", scene, "--steps", &steps.to_string(), "--json"])
        .arg("--joint-settings")
        .arg(&settings)
        .output()
        .map_err(|e| format!("python3: {e}"))?;
    let _ = std::fs::remove_file(&settings);
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(err.lines().last().unwrap_or("failed").to_string());
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).map_err(|e| e.to_string())?;
    Ok((
        v["steps_per_s"].as_f64().unwrap_or(f64::NAN),
        v["mean_contacts"].as_f64().unwrap_or(f64::NAN),
    ))
}

/// `lo..hi` of a few ratios, or `-` when there are none.
fn range(xs: &[f64]) -> String {
    let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if xs.is_empty() {
        "-".into()
    } else {
        format!("{lo:.2}..{hi:.2}x")
    }
}

fn bench_sim(
    robots: &[String],
    scenes: &[String],
    steps: usize,
    envs: usize,
    no_mujoco: bool,
) -> Result<(), Box<dyn std::error::Error>> {
    if let Some(bad) = scenes.iter().find(|s| !SCENES.contains(&s.as_str())) {
        return Err(format!(
            "--scenes: unknown scene {bad:?} (known: {})",
            SCENES.join(", ")
        )
        .into());
    }
    println!("uprise bench sim: dt 5 ms, one environment per core, {steps} timed steps per scene, best of 3");
    println!(
        "{:<8} {:<9} {:>14} {:>9} {:>14} {:>9} {:>8}",
        "robot", "scene", "uprise step/s", "contacts", "MuJoCo step/s", "contacts", "ratio"
    );
    // Every robot is loaded before the first is timed: a bad name fails at once.
    let loaded = robots
        .iter()
        .map(|name| {
            let robot = Robot::load(name, WheelMode::Active, Options::default())
                .map_err(|e| format!("--robots: {e}"))?;
            let urdf = urdf_file(name, &robot.settings.urdf)?;
            Ok((robot, urdf))
        })
        .collect::<Result<Vec<_>, String>>()?;
    for (robot, urdf) in &loaded {
        for scene in SCENES.into_iter().filter(|s| scenes.iter().any(|x| x == s)) {
            // Best of three runs each, interleaved: the machine is shared and noisy. Each
            // round's own ratio (ours and MuJoCo's back to back) is printed too: other
            // tenants move both rates by 10-30% between rounds.
            let mut ours = (0.0f64, 0.0);
            let mut theirs: Result<(f64, f64), String> = Err("skipped".to_string());
            let mut rounds = Vec::new();
            for _ in 0..3 {
                let o = time_scene(robot, scene, steps);
                if o.0 > ours.0 {
                    ours = o;
                }
                if !no_mujoco {
                    let t = mujoco_scene(robot, urdf, scene, steps);
                    if let Ok(t) = &t {
                        rounds.push(o.0 / t.0);
                    }
                    match (t, &theirs) {
                        (Ok(t), Ok(best)) if t.0 <= best.0 => {}
                        (Ok(t), _) => theirs = Ok(t),
                        (Err(e), Err(_)) => theirs = Err(e),
                        (Err(_), Ok(_)) => {}
                    }
                }
            }
            let (ours, ncon) = ours;
            match theirs {
                Ok((mj, mj_con)) => println!(
                    "{:<8} {:<9} {:>14.0} {:>9.2} {:>14.0} {:>9.2} {:>7.2}x  (rounds {})",
                    robot.name,
                    scene,
                    ours,
                    ncon,
                    mj,
                    mj_con,
                    ours / mj,
                    range(&rounds)
                ),
                Err(e) => println!(
                    "{:<8} {:<9} {:>14.0} {:>9.2}   MuJoCo: {e}",
                    robot.name, scene, ours, ncon
                ),
            }
        }
        if envs == 0 || !scenes.iter().any(|s| s == "flailing") {
            continue;
        }
        let chunks = (steps / CHUNK / envs).max(5);
        // 1 and 2 threads alternately, best of three each, and each round's own scaling.
        let (mut one, mut two, mut rounds) = (0.0f64, 0.0f64, Vec::new());
        for _ in 0..3 {
            let a = time_batch(robot, envs, 1, chunks);
            let b = time_batch(robot, envs, 2, chunks);
            (one, two) = (one.max(a), two.max(b));
            rounds.push(b / a);
        }
        println!(
            "{:<8} batch of {envs} flailing: 1 thread {one:.0} step/s, 2 threads {two:.0} step/s, scaling {:.2}x  (rounds {})",
            robot.name,
            two / one,
            range(&rounds)
        );
    }
    Ok(())
}

/// Env steps/s of the recovery task on a pool of `threads`, resets included.
fn time_env(
    robot: &Arc<Robot>,
    task: &uprise_task::TaskConfig,
    envs: usize,
    steps: usize,
    threads: usize,
) -> (f64, f64) {
    use uprise_task::{RecoveryEnv, World};
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    pool.install(|| {
        let t0 = Instant::now();
        let mut env = RecoveryEnv::new(
            task.clone(),
            robot.clone(),
            Arc::new(World::Flat(Plane::flat())),
            envs,
            0,
        );
        env.reset();
        let setup = t0.elapsed().as_secs_f64();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut actions = vec![0.0f32; envs * env.num_actions];
        let t0 = Instant::now();
        for _ in 0..steps {
            actions
                .iter_mut()
                .for_each(|a| *a = rng.random_range(-1.0..1.0));
            env.step(&actions);
        }
        ((envs * steps) as f64 / t0.elapsed().as_secs_f64(), setup)
    })
}

fn bench_env(robot: &str, envs: usize, steps: usize) -> Result<(), Box<dyn std::error::Error>> {
    let robot = Arc::new(Robot::load(robot, WheelMode::Active, Options::default())?);
    println!("uprise bench env: {} recovery task, {envs} envs, {steps} control steps (4 physics steps each), random actions", robot.name);
    let task = uprise_task::TaskConfig::default();
    let (one, setup1) = time_env(&robot, &task, envs, steps, 1);
    let (two, setup2) = time_env(&robot, &task, envs, steps, 2);
    let reuse = task.episode.fall_reuse;
    println!("each fall starts {reuse} episodes (the default)");
    println!("1 thread : {one:>9.0} env steps/s ({:.0} physics steps/s); initial fall pool {setup1:.1} s", one * 4.0);
    println!("2 threads: {two:>9.0} env steps/s ({:.0} physics steps/s); initial fall pool {setup2:.1} s", two * 4.0);
    let mut fresh = task.clone();
    fresh.episode.fall_reuse = 1;
    let (base, _) = time_env(&robot, &fresh, envs, steps, 2);
    println!("2 threads, a fresh fall for every episode: {base:>9.0} env steps/s; reuse {reuse} gives {:.2}x", two / base);
    println!("scaling {:.2}x", two / one);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mujoco_loads_the_robots_own_urdf() {
        // A built-in robot's file is the workspace's; a settings file's sits beside it, not
        // a same-named file among the built-in ones.
        let go2w = urdf_file("go2w", "go2w.urdf").unwrap();
        assert!(go2w.ends_with("assets/robots/go2w.urdf") && go2w.exists());
        let biped = repo_root().join("assets/robots/examples/wheeled_biped.toml");
        let file = urdf_file(biped.to_str().unwrap(), "wheeled_biped.urdf").unwrap();
        assert_eq!(
            file,
            repo_root().join("assets/robots/examples/wheeled_biped.urdf")
        );
        assert!(urdf_file("go3x", "x.urdf")
            .unwrap_err()
            .starts_with("--robots: unknown robot 'go3x'"));
    }
}
