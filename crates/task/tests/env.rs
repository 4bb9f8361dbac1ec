//! The recovery environment against the paper's specification.

use std::sync::Arc;

use glam::{DQuat, DVec3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use uprise_robot::robot::lowest_point;
use uprise_robot::{Robot, WheelMode};
use uprise_sim::kinematics::fwd_position;
use uprise_sim::model::{set_free_pose, Options};
use uprise_sim::{Data, Plane};
use uprise_task::env::sample_fall_pose;
use uprise_task::{RecoveryEnv, TaskConfig, World};

fn go2w() -> Arc<Robot> {
    Arc::new(Robot::load("go2w", WheelMode::Active, Options::default()).unwrap())
}

fn flat() -> Arc<World> {
    Arc::new(World::Flat(Plane::flat()))
}

#[test]
fn fall_poses_cover_every_orientation_and_respect_limits() {
    let robot = go2w();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut gz: Vec<f64> = Vec::with_capacity(10_000);
    for _ in 0..10_000 {
        let (q, joints) = sample_fall_pose(&robot, &mut rng);
        gz.push((q.inverse() * DVec3::new(0.0, 0.0, -1.0)).z);
        for (&d, a) in robot.leg_dofs.iter().zip(&joints) {
            let (lo, hi) = robot.model.dof[d].range.unwrap();
            assert!(*a >= lo && *a <= hi, "joint {d}: {a} outside {lo}..{hi}");
        }
    }
    gz.sort_by(|a, b| a.partial_cmp(b).unwrap());
    assert!(
        gz[0] < -0.99 && gz[gz.len() - 1] > 0.99,
        "range {} .. {}",
        gz[0],
        gz[gz.len() - 1]
    );
    let gap = gz.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    assert!(gap < 0.1, "gap {gap} in projected gravity z");
    // Uniform rotations give a uniform projected-gravity z: a quarter below -0.5.
    let below = gz.iter().filter(|&&z| z < -0.5).count() as f64 / gz.len() as f64;
    assert!((below - 0.25).abs() < 0.02, "fraction below -0.5: {below}");
}

#[test]
fn every_episode_starts_at_rest_on_the_ground() {
    let robot = go2w();
    let n = std::env::var("UPRISE_RESETS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10_000);
    let mut env = RecoveryEnv::new(TaskConfig::default(), robot.clone(), flat(), n, 1);
    env.training = false;
    env.reset();
    for k in 0..n {
        let d = env.data(k);
        assert!(d.is_finite());
        let speed = DVec3::from_slice(&d.qvel[..3]).length();
        assert!(speed < 0.05, "env {k}: base moving at {speed} m/s");
        let mut probe = Data::new(&robot.model);
        probe.qpos.copy_from_slice(&d.qpos);
        fwd_position(&robot.model, &mut probe);
        let low = lowest_point(&robot.model, &probe);
        assert!(low.abs() < 0.01, "env {k}: lowest point at {low} m");
        for &dof in &robot.leg_dofs {
            let (lo, hi) = robot.model.dof[dof].range.unwrap();
            let q = d.qpos[robot.model.dof_qposadr(dof)];
            assert!(
                q > lo - 0.05 && q < hi + 0.05,
                "env {k}: joint outside its limits"
            );
        }
    }
}

#[test]
fn observation_noise_has_the_configured_std_and_the_actor_sees_nothing_privileged() {
    let robot = go2w();
    let cfg = TaskConfig::default();
    let mut env = RecoveryEnv::new(cfg.clone(), robot.clone(), flat(), 1, 2);
    env.reset();
    let n_obs = env.num_obs;
    let samples = 10_000;
    let mut sum = vec![0.0f64; n_obs];
    let mut sq = vec![0.0f64; n_obs];
    let mut changed = vec![false; n_obs];
    env.observe();
    let first = env.obs.clone();
    for _ in 0..samples {
        env.observe();
        for i in 0..n_obs {
            // Shifted by the first sample, so the variance formula does not cancel.
            let x = (env.obs[i] - first[i]) as f64;
            sum[i] += x;
            sq[i] += x * x;
            changed[i] |= env.obs[i] != first[i];
        }
    }
    let std: Vec<f64> = (0..n_obs)
        .map(|i| {
            (sq[i] / samples as f64 - (sum[i] / samples as f64).powi(2))
                .max(0.0)
                .sqrt()
        })
        .collect();
    let o = &cfg.observation;
    let nl = robot.leg_dofs.len();
    // Reading layout: ang vel 3, lin vel 3, gravity 3, leg pos nl, leg vel nl, wheel vel nw.
    let want = |i: usize| -> f64 {
        match i {
            0..=2 => o.noise_ang_vel * o.scale_ang_vel,
            3..=5 => o.noise_lin_vel * o.scale_lin_vel,
            6..=8 => o.noise_gravity,
            i if i < 9 + nl => 0.0,
            i if i < 9 + 2 * nl => o.noise_joint_vel * o.scale_joint_vel,
            _ => o.noise_wheel_vel * o.scale_joint_vel,
        }
    };
    let reading = 9 + 2 * nl + robot.wheel_dofs.len();
    for (i, s) in std.iter().enumerate() {
        let w = if i < reading * (o.history + 1) {
            want(i % reading)
        } else {
            0.0
        };
        if w == 0.0 {
            assert!(!changed[i], "entry {i} is noisy ({s}) but should be clean");
        } else {
            assert!((s - w).abs() / w < 0.05, "entry {i}: std {s} vs {w}");
        }
    }
    // Privileged terms: changing friction or mass changes the critic's input, not the actor's.
    let mut a = RecoveryEnv::new(cfg.clone(), robot.clone(), flat(), 2, 3);
    a.training = false;
    a.reset();
    let qpos = a.data(0).qpos.clone();
    let qvel = a.data(0).qvel.clone();
    for k in 0..2 {
        a.data_mut(k).qpos.copy_from_slice(&qpos);
        a.data_mut(k).qvel.copy_from_slice(&qvel);
    }
    a.data_mut(1).friction = 1.3;
    a.data_mut(1).body_contact_force[0] = DVec3::new(0.0, 0.0, 50.0);
    a.sync_readings(0);
    a.sync_readings(1);
    a.observe();
    let (o0, o1) = (&a.obs[..a.num_obs], &a.obs[a.num_obs..]);
    assert_eq!(o0, o1, "the actor saw a privileged difference");
    let (c0, c1) = (
        &a.critic_obs[..a.num_critic_obs],
        &a.critic_obs[a.num_critic_obs..],
    );
    assert_ne!(c0, c1, "the critic missed a privileged difference");
}

#[test]
fn success_criterion_on_constructed_states() {
    let robot = go2w();
    let mut env = RecoveryEnv::new(TaskConfig::default(), robot.clone(), flat(), 3, 4);
    env.training = false;
    env.reset();
    let stand = robot.standing_qpos();
    for k in 0..3 {
        let d = env.data_mut(k);
        d.qpos.copy_from_slice(&stand);
        d.qvel.iter_mut().for_each(|v| *v = 0.0);
    }
    // 1: on its back; 2: upright with one knee 0.6 rad off.
    set_free_pose(
        &mut env.data_mut(1).qpos,
        DVec3::new(0.0, 0.0, 0.1),
        DQuat::from_rotation_x(std::f64::consts::PI),
    );
    let knee = robot.model.joint_qpos("FL_calf_joint").unwrap();
    env.data_mut(2).qpos[knee] += 0.6;
    assert!(
        env.success_now(0),
        "standing at the default pose should count"
    );
    assert!(!env.success_now(1), "lying on its back should not");
    assert!(!env.success_now(2), "a knee 0.6 rad off should not");
}

#[test]
fn randomisation_stays_in_range_and_changes_between_episodes() {
    let robot = go2w();
    let cfg = TaskConfig::default();
    let mut env = RecoveryEnv::new(cfg.clone(), robot.clone(), flat(), 8, 6);
    env.reset();
    let r = &cfg.randomization;
    let mut draws = Vec::new();
    let zeros = vec![0.0f32; 8 * env.num_actions];
    for _ in 0..(2 * cfg.episode_steps() + 1) {
        env.step(&zeros);
        for k in 0..8 {
            let d = env.randomization(k);
            assert!(d.base_mass.abs() <= r.base_mass);
            assert!((d.link_mass - 1.0).abs() <= r.link_mass);
            assert!(d.friction >= r.friction[0] && d.friction <= r.friction[1]);
            assert!(d.kp.abs() <= r.kp && d.kd.abs() <= r.kd);
            let data = env.data(k);
            assert_eq!(data.friction, d.friction);
            let base = data.body_inertia[0].mass - robot.model.body_inertia[0].mass;
            assert!((base - d.base_mass).abs() < 1e-9);
        }
        draws.push(env.randomization(0));
    }
    draws.dedup();
    assert!(
        draws.len() >= 2,
        "env 0 kept the same randomisation across episodes"
    );
}

/// The base pose each new episode of env 0 starts from, over `episodes` episodes.
fn episode_starts(cfg: &TaskConfig, training: bool, episodes: usize) -> Vec<Vec<f64>> {
    let mut env = RecoveryEnv::new(cfg.clone(), go2w(), flat(), 1, 12);
    env.training = training;
    env.reset();
    let zeros = vec![0.0f32; env.num_actions];
    let mut starts = Vec::new();
    while starts.len() < episodes {
        env.step(&zeros);
        if env.finished().count() > 0 {
            starts.push(env.data(0).qpos[..7].to_vec());
        }
    }
    starts
}

#[test]
fn each_fall_starts_fall_reuse_training_episodes_and_every_evaluation_episode_is_fresh() {
    let mut cfg = TaskConfig::default();
    cfg.episode.episode_s = 0.1;
    cfg.episode.fall_reuse = 2;
    // Training: after the first (part-used) fall, each fall serves exactly two episodes.
    let s = episode_starts(&cfg, true, 9);
    let mut runs = vec![1usize];
    for w in s.windows(2) {
        if w[0] == w[1] {
            *runs.last_mut().unwrap() += 1;
        } else {
            runs.push(1);
        }
    }
    assert!(runs.len() >= 4, "runs of equal starts: {runs:?}");
    for &r in &runs[1..runs.len() - 1] {
        assert_eq!(r, 2, "runs of equal starts: {runs:?}");
    }
    // Evaluation: a new fall every episode.
    let e = episode_starts(&cfg, false, 3);
    assert!(e[0] != e[1] && e[1] != e[2], "evaluation reused a fall");
}

#[test]
fn curriculum_weight_steps_at_each_reset() {
    let robot = go2w();
    let cfg = TaskConfig::default();
    let mut env = RecoveryEnv::new(cfg.clone(), robot, flat(), 2, 7);
    env.training = false; // no staggering: both episodes end together
    env.reset();
    let zeros = vec![0.0f32; 2 * env.num_actions];
    assert!((env.curriculum_weight(0) - 0.3).abs() < 1e-12);
    let mut finished = 0;
    for _ in 0..(2 * cfg.episode_steps()) {
        env.step(&zeros);
        finished += env.finished().count();
    }
    assert_eq!(finished, 4, "each env ends an episode every 250 steps");
    assert!((env.curriculum_weight(0) - 0.3f64.powf(0.968f64.powi(2))).abs() < 1e-12);
}

fn run(threads: usize) -> (Vec<f32>, Vec<f32>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut env = RecoveryEnv::new(TaskConfig::default(), go2w(), flat(), 16, 9);
        env.reset();
        let mut obs = Vec::new();
        let mut rew = Vec::new();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..60 {
            let actions: Vec<f32> = (0..16 * env.num_actions)
                .map(|_| rand::Rng::random_range(&mut rng, -1.0..1.0))
                .collect();
            env.step(&actions);
            obs.extend_from_slice(&env.obs);
            rew.extend_from_slice(&env.rewards);
        }
        (obs, rew)
    })
}

#[test]
fn same_seed_same_trajectory_with_one_or_two_threads() {
    let (o1, r1) = run(1);
    let (o2, r2) = run(2);
    assert!(
        o1.iter().zip(&o2).all(|(a, b)| a.to_bits() == b.to_bits()),
        "observations differ"
    );
    assert!(
        r1.iter().zip(&r2).all(|(a, b)| a.to_bits() == b.to_bits()),
        "rewards differ"
    );
    assert!(r1.iter().any(|r| *r != 0.0));
}

/// An episode starts as its fall ended: the critic's first contact forces hold the robot up
/// (the first episode's too), and no solver warm start carries over from the episode before
/// it in the same slot.
#[test]
fn an_episode_starts_with_its_falls_contact_forces_and_a_cold_solver() {
    let robot = go2w();
    let n = 16;
    let mut env = RecoveryEnv::new(TaskConfig::default(), robot.clone(), flat(), n, 4);
    env.reset();
    let weight: f64 = robot.model.body_inertia.iter().map(|i| i.mass).sum::<f64>() * 9.81;
    let support = |env: &RecoveryEnv, k: usize| -> f64 {
        env.data(k).body_contact_force.iter().map(|f| f.z).sum()
    };
    for k in 0..n {
        let up = support(&env, k);
        assert!(
            up > 0.5 * weight && up < 2.0 * weight,
            "env {k}: the contacts hold up {up:.1} N of the robot's {weight:.1} N"
        );
    }
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut restarted = 0;
    for _ in 0..300 {
        let actions: Vec<f32> = (0..n * env.num_actions)
            .map(|_| rand::Rng::random_range(&mut rng, -1.0..1.0))
            .collect();
        env.step(&actions);
        for k in 0..n {
            if env.dones[k] {
                restarted += 1;
                let d = env.data(k);
                assert!(
                    d.dof_impulse.iter().all(|i| *i == [0.0; 3]),
                    "env {k}: joint impulses carried over into a new episode"
                );
                assert!(d.contacts.is_empty() && d.contacts_prev.is_empty());
                let up = support(&env, k);
                assert!(up > 0.5 * weight, "env {k}: {up:.1} N after a reset");
            }
        }
    }
    assert!(restarted >= n, "only {restarted} episodes restarted");
}

#[test]
fn config_defaults_are_the_papers_and_unknown_keys_fail() {
    let cfg = TaskConfig::default();
    assert_eq!(cfg.episode_steps(), 250);
    assert_eq!(cfg.episode.substeps, 4);
    assert_eq!(cfg.episode.drop_height, 1.1);
    assert_eq!(
        (
            cfg.reward.joint_pos,
            cfg.reward.base_height,
            cfg.reward.base_orientation
        ),
        (42.0, 120.0, 50.0)
    );
    assert_eq!((cfg.reward.cw0, cfg.reward.cw_beta), (0.3, 0.968));
    assert_eq!(cfg.randomization.friction, [0.7, 1.3]);
    let parsed = TaskConfig::parse("[reward]\nepisode_factor = false\n", "t.toml").unwrap();
    assert!(!parsed.reward.episode_factor);
    assert_eq!(parsed.reward.joint_pos, 42.0);
    let err = TaskConfig::parse("[reward]\nepisode_factr = false\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("t.toml") && err.contains("episode_factr"),
        "{err}"
    );
    // Settings the physics cannot run as written are refused by name.
    for (text, key) in [
        ("[episode]\ncontrol_dt = 0.01\n", "task.episode.control_dt"),
        (
            "[observation]\nhistory_spacing_s = 0.03\n",
            "task.observation.history_spacing_s",
        ),
        (
            "[observation]\nhistory_spacing_s = 0.015\n",
            "task.observation.history_spacing_s",
        ),
        (
            "[observation]\nhistory_spacing_s = 0.007\n",
            "task.observation.history_spacing_s",
        ),
        ("[episode]\nepisode_s = 0.03\n", "task.episode.episode_s"),
        ("[episode]\nepisode_s = 0.01\n", "task.episode.episode_s"),
        ("[reward]\ned_k = -3.0\n", "task.reward.ed_k"),
    ] {
        let err = TaskConfig::parse(text, "t.toml").unwrap_err().to_string();
        assert!(err.contains("t.toml") && err.contains(key), "{text}: {err}");
    }
    for text in [
        "[episode]\ncontrol_dt = 0.01\nsubsteps = 2\n",
        "[observation]\nhistory_spacing_s = 0.02\n",
        "[observation]\nhistory_spacing_s = 0.005\n",
        "[episode]\nepisode_s = 0.3\n",
        "[reward]\ned_k = 0.0\n",
    ] {
        TaskConfig::parse(text, "t.toml").unwrap();
    }
}

#[test]
fn observation_sizes_for_go2w() {
    let env = RecoveryEnv::new(TaskConfig::default(), go2w(), flat(), 1, 0);
    // Reading 37 (3 + 3 + 3 + 12 + 12 + 4) x 2 + 16 actions; critic adds 9 bodies x 4,
    // the vector to go 12, the base height, 5 randomisation values, the episode phase and cw.
    assert_eq!(
        (env.num_obs, env.num_critic_obs, env.num_actions),
        (90, 146, 16)
    );
}

#[test]
fn sizes_without_an_env_are_the_envs() {
    // (history, base linear velocity, previous action) => actor size, critic size.
    for (history, lin, prev, want_obs, want_critic) in [
        (1, true, true, 90, 146),
        // Reading 34 without the linear velocity, x 4 + 16.
        (3, false, true, 152, 220),
        // 37 x 2, no actions shown to the actor (the critic keeps them).
        (1, true, false, 74, 146),
    ] {
        let mut cfg = TaskConfig::default();
        cfg.observation.history = history;
        cfg.observation.base_lin_vel = lin;
        cfg.observation.previous_action = prev;
        let sizes = uprise_task::Sizes::of(&cfg, &go2w());
        assert_eq!(
            (sizes.num_obs, sizes.num_critic_obs, sizes.num_actions),
            (want_obs, want_critic, 16),
            "history {history}, lin {lin}, previous action {prev}"
        );
        let mut env = RecoveryEnv::new(cfg, go2w(), flat(), 2, 0);
        env.reset();
        env.step(&[0.0; 32]);
        // The observation writers check their lengths against these (debug builds).
        assert_eq!(
            (env.obs.len(), env.critic_obs.len()),
            (2 * want_obs, 2 * want_critic)
        );
    }
}

#[test]
fn runs_on_terrain_and_with_fixed_wheels() {
    use uprise_sim::{Terrain, TerrainConfig, TerrainKind};
    let fixed = Arc::new(Robot::load("go2w", WheelMode::Fixed, Options::default()).unwrap());
    let terrain = Terrain::generate(
        &[TerrainKind::Boxes, TerrainKind::Stairs],
        0.5,
        1,
        2,
        3,
        &TerrainConfig::default(),
    );
    let world = Arc::new(World::Terrain(terrain));
    let mut env = RecoveryEnv::new(TaskConfig::default(), fixed, world, 4, 11);
    env.reset();
    assert_eq!(
        env.num_actions, 12,
        "wheel-fixed Go2-W has leg actions only"
    );
    let zeros = vec![0.0f32; 4 * env.num_actions];
    for _ in 0..30 {
        env.step(&zeros);
        assert!(env.rewards.iter().all(|r| r.is_finite()));
    }
    // Environments fall onto their own tiles: 0 and 2 on the first, 1 and 3 on the second.
    for k in 0..4 {
        let x = env.data(k).qpos[0];
        let tile_x = if k % 2 == 0 { 0.0 } else { 8.0 };
        assert!(
            (x - tile_x).abs() < 4.0,
            "env {k} at x {x}, tile centred at {tile_x}"
        );
    }
    // No wheel-velocity term without wheels.
    assert_eq!(env.term_means[9], 0.0);
}

/// Steps `env` with actions that depend on its observations (so any state difference shows),
/// returning every observation, reward and done bit-cast.
fn roll(env: &mut RecoveryEnv, steps: usize) -> Vec<u64> {
    let mut out = Vec::new();
    let na = env.num_actions;
    let n = env.len();
    for _ in 0..steps {
        let a: Vec<f32> = (0..n * na)
            .map(|i| (env.obs[(i * 7) % env.obs.len()] * 0.5).sin())
            .collect();
        env.step(&a);
        out.extend(env.obs.iter().map(|x| x.to_bits() as u64));
        out.extend(env.critic_obs.iter().map(|x| x.to_bits() as u64));
        out.extend(env.rewards.iter().map(|x| x.to_bits() as u64));
        out.extend(env.dones.iter().map(|d| *d as u64));
    }
    out
}

#[test]
fn a_restored_snapshot_continues_bit_for_bit() {
    // Short episodes so the continuation crosses resets (pool draws, curriculum updates).
    let mut cfg = TaskConfig::default();
    cfg.episode.episode_s = 0.3;
    cfg.episode.drop_s = 0.4;
    let mut a = RecoveryEnv::new(cfg.clone(), go2w(), flat(), 3, 11);
    a.reset();
    roll(&mut a, 20);
    let snap = a.save_state();
    let want = roll(&mut a, 40);
    // A batch in another state (other seed, not stepped) takes the snapshot.
    let mut b = RecoveryEnv::new(cfg.clone(), go2w(), flat(), 3, 99);
    b.reset();
    b.load_state(&snap).unwrap();
    let got = roll(&mut b, 40);
    assert_eq!(want.len(), got.len());
    let first = want.iter().zip(&got).position(|(x, y)| x != y);
    assert_eq!(first, None, "diverged at entry {first:?}");
    // Truncated, or for another batch size: an error, and the batch is left as it was.
    let before = b.save_state();
    let e = b.load_state(&snap[..snap.len() - 9]).unwrap_err();
    assert!(e.to_string().contains("truncated"), "{e}");
    let mut c = RecoveryEnv::new(cfg, go2w(), flat(), 2, 11);
    c.reset();
    let e = c.load_state(&snap).unwrap_err();
    assert!(e.to_string().contains("3 environments"), "{e}");
    assert_eq!(b.save_state(), before);
}

/// A URDF and settings file of a twelve-legged wheeled robot (each leg: hip roll, thigh and
/// knee pitch, a wheel), written into `dir`: more leg joints, wheels and collision-penalty
/// bodies than either built-in robot, in one file a user could have brought.
fn twelve_legged(dir: &std::path::Path) -> std::path::PathBuf {
    let inertial = |m: f64, z: f64| {
        format!(
            "<inertial><origin xyz=\"0 0 {z}\"/><mass value=\"{m}\"/><inertia ixx=\"0.002\" ixy=\"0\" ixz=\"0\" iyy=\"0.002\" iyz=\"0\" izz=\"0.001\"/></inertial>"
        )
    };
    let mut urdf = String::from(
        "<?xml version=\"1.0\"?>\n<robot name=\"centipede\">\n<link name=\"base\"><inertial><mass value=\"20\"/><inertia ixx=\"0.3\" ixy=\"0\" ixz=\"0\" iyy=\"2.4\" iyz=\"0\" izz=\"2.6\"/></inertial><collision><geometry><box size=\"1.2 0.3 0.1\"/></geometry></collision></link>\n",
    );
    let (mut legs, mut pose, mut wheels, mut bodies) = (vec![], String::new(), vec![], vec![]);
    for k in 0..12 {
        let (x, y) = (
            -0.5 + (k / 2) as f64 * 0.2,
            if k % 2 == 0 { 0.17 } else { -0.17 },
        );
        let l = format!("leg{k}");
        let joint = |name: &str, kind: &str, parent: &str, child: &str, xyz: &str, axis: &str| {
            let limit = if kind == "revolute" {
                "<limit lower=\"-2.5\" upper=\"2.5\" effort=\"30\" velocity=\"20\"/>"
            } else {
                "<limit effort=\"10\" velocity=\"30\"/>"
            };
            format!("<joint name=\"{name}\" type=\"{kind}\"><parent link=\"{parent}\"/><child link=\"{child}\"/><origin xyz=\"{xyz}\"/><axis xyz=\"{axis}\"/>{limit}</joint>\n")
        };
        urdf += &joint(
            &format!("{l}_hip"),
            "revolute",
            "base",
            &format!("{l}_hip_link"),
            &format!("{x} {y} 0"),
            "1 0 0",
        );
        urdf += &format!(
            "<link name=\"{l}_hip_link\">{}</link>\n",
            inertial(0.3, 0.0)
        );
        urdf += &joint(
            &format!("{l}_thigh"),
            "revolute",
            &format!("{l}_hip_link"),
            &format!("{l}_thigh_link"),
            "0 0 0",
            "0 1 0",
        );
        urdf += &format!("<link name=\"{l}_thigh_link\">{}<collision><origin xyz=\"0 0 -0.08\"/><geometry><box size=\"0.03 0.03 0.16\"/></geometry></collision></link>\n", inertial(0.4, -0.08));
        urdf += &joint(
            &format!("{l}_knee"),
            "revolute",
            &format!("{l}_thigh_link"),
            &format!("{l}_shank_link"),
            "0 0 -0.16",
            "0 1 0",
        );
        urdf += &format!("<link name=\"{l}_shank_link\">{}<collision><origin xyz=\"0 0 -0.08\"/><geometry><cylinder radius=\"0.012\" length=\"0.16\"/></geometry></collision></link>\n", inertial(0.2, -0.08));
        urdf += &joint(
            &format!("{l}_wheel"),
            "continuous",
            &format!("{l}_shank_link"),
            &format!("{l}_wheel_link"),
            "0 0 -0.16",
            "0 1 0",
        );
        urdf += &format!("<link name=\"{l}_wheel_link\">{}<collision><origin rpy=\"1.5707963 0 0\"/><geometry><cylinder radius=\"0.05\" length=\"0.03\"/></geometry></collision></link>\n", inertial(0.2, 0.0));
        pose += &format!("{l}_hip = 0.0\n{l}_thigh = 0.6\n{l}_knee = -1.2\n");
        legs.push(l.clone());
        wheels.push(format!("\"{l}_wheel\""));
        bodies.push(format!("\"{l}_thigh_link\", \"{l}_shank_link\""));
    }
    urdf += "</robot>\n";
    std::fs::write(dir.join("centipede.urdf"), urdf).unwrap();
    let settings = format!(
        "urdf = \"centipede.urdf\"\nbase = \"base\"\nstanding_height = 0.33\nsuccess_height = 0.2\nwheel_joints = [{}]\ncollision_bodies = [\"base\", {}]\n[default_pose]\n{pose}[legs]\nkp = 40.0\nkd = 1.0\naction_scale = 0.5\narmature = 0.01\ndamping = 0.1\nfrictionloss = 0.1\n[wheels]\nkd = 0.5\naction_scale = 0.5\narmature = 0.01\ndamping = 0.1\nfrictionloss = 0.1\n",
        wheels.join(", "),
        bodies.join(", ")
    );
    let path = dir.join("centipede.toml");
    std::fs::write(&path, settings).unwrap();
    path
}

/// The environment's per-step work space is sized to the robot: a robot with 36 leg joints,
/// 12 wheels and 25 penalised bodies (past the fixed 32, 8 and 16 entries it once had, and
/// a 93-entry reading past 64, where it panicked) steps with finite observations and
/// rewards.
#[test]
fn a_robot_larger_than_the_built_in_ones_steps() {
    let dir = std::env::temp_dir().join(format!("uprise-centipede-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = twelve_legged(&dir);
    let robot = Robot::load(
        path.to_str().unwrap(),
        WheelMode::Active,
        Options::default(),
    )
    .unwrap();
    assert_eq!(
        (
            robot.leg_dofs.len(),
            robot.wheel_dofs.len(),
            robot.collision_bodies.len()
        ),
        (36, 12, 25)
    );
    let mut cfg = TaskConfig::default();
    cfg.episode.drop_s = 0.5;
    cfg.episode.drop_max_s = 0.5;
    let mut env = RecoveryEnv::new(cfg, Arc::new(robot), flat(), 2, 3);
    assert_eq!(env.num_actions, 48);
    env.reset();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..10 {
        let actions: Vec<f32> = (0..2 * env.num_actions)
            .map(|_| rand::Rng::random_range(&mut rng, -1.0..1.0))
            .collect();
        env.step(&actions);
        assert!(env.obs.iter().chain(&env.critic_obs).all(|x| x.is_finite()));
        assert!(env.rewards.iter().all(|r| r.is_finite()));
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// With the wheels welded (the paper's pure-legged mode) a wheel's shape rides on the link it
/// hangs from, KYON's penalised ankle. Standing on the locked wheels is not a body
/// collision and is a support state, as standing on driven wheels is.
#[test]
fn standing_on_welded_wheels_is_a_support_state_not_a_body_collision() {
    let robot = Arc::new(Robot::load("kyon", WheelMode::Fixed, Options::default()).unwrap());
    assert_eq!(robot.welded_wheels.len(), 4);
    let mut env = RecoveryEnv::new(TaskConfig::default(), robot.clone(), flat(), 1, 2);
    env.training = false;
    env.reset();
    let d = env.data_mut(0);
    d.qpos.copy_from_slice(&robot.standing_qpos());
    d.qpos[2] += 0.002;
    d.qvel.iter_mut().for_each(|v| *v = 0.0);
    d.clear_warm_start();
    env.sync_readings(0);
    let zero = vec![0.0f32; env.num_actions];
    for _ in 0..25 {
        env.step(&zero);
    }
    let collision = uprise_task::reward::TERM_NAMES
        .iter()
        .position(|&t| t == "collision")
        .unwrap();
    // The ankles carry the robot (through their welded wheels) ...
    let ankles: f64 = robot
        .collision_bodies
        .iter()
        .filter(|&&b| robot.model.body_name[b].starts_with("ankle_yaw_link"))
        .map(|&b| env.data(0).body_contact_force[b].z)
        .sum();
    let weight = robot.model.total_mass() * 9.81;
    assert!(
        ankles > 0.9 * weight,
        "{ankles} N of {weight} N on the ankles"
    );
    // ... the penalty sees none of it, and the support-state reward (every wheel on the
    // ground) is paid as it is on driven wheels.
    assert_eq!(env.term_means[collision], 0.0);
    let support = uprise_task::reward::TERM_NAMES
        .iter()
        .position(|&t| t == "support_state")
        .unwrap();
    assert!(env.term_means[support] > 0.0, "{:?}", env.term_means);
}

/// A robot whose every fall goes non-finite (a base a million times heavier than its legs)
/// is refused by name rather than trained on NaN; before, each non-finite fall was redrawn
/// by recursion until the stack overflowed.
#[test]
fn a_robot_that_cannot_be_simulated_is_refused_by_name() {
    let dir = std::env::temp_dir().join(format!("uprise-heavy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let examples = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/robots/examples");
    let urdf = std::fs::read_to_string(format!("{examples}/wheeled_biped.urdf")).unwrap();
    assert!(urdf.contains("<mass value=\"6.0\"/>"));
    std::fs::write(
        dir.join("wheeled_biped.urdf"),
        urdf.replace("<mass value=\"6.0\"/>", "<mass value=\"1e7\"/>"),
    )
    .unwrap();
    std::fs::copy(
        format!("{examples}/wheeled_biped.toml"),
        dir.join("heavy.toml"),
    )
    .unwrap();
    let path = dir.join("heavy.toml");
    let robot = Robot::load(
        path.to_str().unwrap(),
        WheelMode::Active,
        Options::default(),
    )
    .unwrap();
    let e = RecoveryEnv::try_new(TaskConfig::default(), Arc::new(robot), flat(), 1, 0)
        .err()
        .unwrap();
    assert!(
        e.contains("robot 'heavy'") && e.contains("non-finite in each of 20 draws"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_previous_action_term_shows_the_mean_only_when_asked_and_nothing_else_changes() {
    let robot = go2w();
    let run = |show_mean: bool| {
        let mut cfg = TaskConfig::default();
        cfg.observation.mean_previous_action = show_mean;
        let mut env = RecoveryEnv::new(cfg, robot.clone(), flat(), 2, 7);
        env.reset();
        let na = env.num_actions;
        let means: Vec<f32> = (0..2 * na).map(|i| 0.05 * (i % 7) as f32 - 0.1).collect();
        // Sampled actions a fixed offset away from the means.
        let actions: Vec<f32> = means.iter().map(|m| m + 0.3).collect();
        env.step_observing(&actions, &means);
        (env, actions, means)
    };
    let (applied, actions, means) = run(false);
    let (shown, _, _) = run(true);
    let (na, no, nc) = (applied.num_actions, applied.num_obs, applied.num_critic_obs);
    for k in 0..2 {
        let tail = |o: &[f32]| o[(k + 1) * no - na..(k + 1) * no].to_vec();
        let a = &actions[k * na..(k + 1) * na];
        let m = &means[k * na..(k + 1) * na];
        // Applied: the sampled action plus the env's own action noise (std 0.02).
        for (x, y) in tail(&applied.obs).iter().zip(a) {
            assert!((x - y).abs() < 0.15, "applied term {x} vs action {y}");
        }
        assert_eq!(tail(&shown.obs), m, "the actor was not shown the mean");
        // The critic's copy of the actor's terms shows the same.
        let critic = &shown.critic_obs[k * nc..(k + 1) * nc];
        assert!(
            critic.windows(na).any(|w| w == m),
            "the critic was not shown the mean"
        );
    }
    // What the robot did is the same: only the observation differs.
    assert_eq!(applied.rewards, shown.rewards);
    assert_eq!(applied.data(0).qpos, shown.data(0).qpos);
}

#[test]
fn without_the_previous_action_the_actor_sees_only_the_readings() {
    let mut cfg = TaskConfig::default();
    let mut with = RecoveryEnv::new(cfg.clone(), go2w(), flat(), 2, 5);
    cfg.observation.previous_action = false;
    let mut without = RecoveryEnv::new(cfg, go2w(), flat(), 2, 5);
    // Go2-W: 90 floats less its 16 actions; the critic keeps the term.
    assert_eq!((without.num_obs, without.num_critic_obs), (74, 146));
    with.reset();
    without.reset();
    let actions = vec![0.3f32; 2 * with.num_actions];
    with.step(&actions);
    without.step(&actions);
    for k in 0..2 {
        let w = &with.obs[k * 90..k * 90 + 74];
        assert_eq!(w, &without.obs[k * 74..(k + 1) * 74]);
    }
    assert_eq!(with.critic_obs, without.critic_obs);
    assert_eq!(with.rewards, without.rewards);
}
