//! The Go2-W and KYON models: mass, geometry, standing under PD, random falls on every
//! terrain, and settings-file errors.

use std::path::Path;

use glam::{DQuat, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use uprise_robot::robot::lowest_point;
use uprise_robot::{Robot, RobotSettings, WheelMode};
use uprise_sim::kinematics::{fwd_position, kinetic_energy, potential_energy};
use uprise_sim::model::{set_free_pose, Actuator, Model, Options, Shape, SolverSpace};
use uprise_sim::{step, Data, Ground, Plane, Terrain, TerrainConfig, TerrainKind};

fn load(name: &str) -> Robot {
    let iters = std::env::var("ITERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(Options::default().solver_iterations);
    Robot::load(
        name,
        WheelMode::Active,
        Options {
            solver_iterations: iters,
            ..Options::default()
        },
    )
    .unwrap()
}

#[test]
fn masses_and_standing_heights_match_the_robot_facts() {
    // shared/reference/robots.md: Go2-W about 19.5 kg, 0.41 m; KYON 72.7 kg, 0.60 .. 0.63 m.
    for (name, mass, (h_lo, h_hi)) in [("go2w", 19.5, (0.41, 0.41)), ("kyon", 72.7, (0.60, 0.63))] {
        let r = load(name);
        let m = r.model.total_mass();
        assert!((m - mass).abs() / mass < 0.01, "{name}: mass {m}");
        let h = r.standing_height_from_kinematics();
        assert!(
            h > h_lo - 0.01 && h < h_hi + 0.01,
            "{name}: standing height {h}"
        );
        assert!(
            (h - r.settings.standing_height).abs() < 0.001,
            "{name}: settings say {}",
            r.settings.standing_height
        );
        assert!(r.settings.success_height < h);
    }
}

#[test]
fn wheel_fixed_variant_drops_the_wheel_dofs_only() {
    for name in ["go2w", "kyon"] {
        let active = load(name);
        let fixed = Robot::load(name, WheelMode::Fixed, Options::default()).unwrap();
        assert_eq!(active.wheel_dofs.len(), 4);
        assert!(fixed.wheel_dofs.is_empty());
        assert_eq!(fixed.model.nv, active.model.nv - 4);
        assert_eq!(fixed.leg_dofs.len(), active.leg_dofs.len());
        assert!((fixed.model.total_mass() - active.model.total_mass()).abs() < 1e-9);
    }
}

/// Base height at the end, and horizontal drift from 1 s (once the legs have taken the
/// weight, which shifts the base a little) to the end, holding the default pose under PD.
fn stand(robot: &Robot, seconds: f64) -> (f64, f64) {
    let model = &robot.model;
    let ground = Plane::flat();
    let mut data = robot.hold_default_pose(1.0);
    let start = DVec3::from_slice(&data.qpos[..3]);
    while data.time < seconds {
        step(model, &mut data, &ground);
    }
    let end = DVec3::from_slice(&data.qpos[..3]);
    (end.z, (end - start).truncate().length())
}

#[test]
fn robots_stand_under_stiff_pd() {
    // Stiff test gains for Go2-W (legs kp 100, kd 2; wheels held by kd 10); KYON with its
    // own gains (kp 600, wheel kd 60).
    let mut go2w = load("go2w");
    for d in go2w.leg_dofs.clone() {
        go2w.model.dof_actuator[d] = Actuator::Position { kp: 100.0, kd: 2.0 };
    }
    for d in go2w.wheel_dofs.clone() {
        go2w.model.dof_actuator[d] = Actuator::Velocity { kd: 10.0 };
    }
    for robot in [go2w, load("kyon")] {
        let (z, drift) = stand(&robot, 11.0);
        let target = robot.settings.standing_height;
        eprintln!("{}: base height {z:.4} m after 11 s (standing {target:.4}), drift over the last 10 s {:.2} mm", robot.name, drift * 1e3);
        assert!(
            (z - target).abs() < 0.015,
            "{}: base at {z}, standing height {target}",
            robot.name
        );
        assert!(drift < 0.01, "{}: drifted {drift} m", robot.name);
    }
}

/// A robot at rest is one of the solver's easy cases once its rows are warm-started
/// (contacts by geom and feature, joint rows by dof): PGS should stop at its tolerance after
/// a sweep or two, not run to its 12-sweep limit (which it did, at rest, before joint rows
/// were warm-started).
#[test]
fn resting_robots_converge_in_a_few_sweeps() {
    for robot in [load("go2w"), load("kyon")] {
        let model = &robot.model;
        let ground = Plane::flat();
        let mut data = robot.hold_default_pose(3.0);
        let (mut sweeps, mut rows, n) = (0, 0, 200);
        for _ in 0..n {
            step(model, &mut data, &ground);
            sweeps += data.solver_iterations;
            rows += data.solver_rows;
        }
        let mean = sweeps as f64 / n as f64;
        eprintln!(
            "{}: at rest, {mean:.2} sweeps per step over {:.1} rows",
            robot.name,
            rows as f64 / n as f64
        );
        assert!(rows > 0, "{}: no constraint rows at rest", robot.name);
        assert!(mean < 3.0, "{}: {mean} sweeps per step at rest", robot.name);
    }
}

#[test]
fn go2w_sags_at_the_rl_gain_without_a_policy() {
    // At kp 25 a 19.5 kg Go2-W cannot hold its pose (MuJoCo: sags to about 0.29 m).
    let (z, _) = stand(&load("go2w"), 5.0);
    eprintln!("go2w at kp 25: base height {z:.3} m after 5 s");
    assert!(z < 0.36, "base held at {z}: gains too stiff for kp 25?");
}

/// Drops `robot` from 1.1 m with random orientation and joints, zero torque, for 2 s, and
/// for a third second if it still moves then (a fall at rest at 2 s ends there, which keeps
/// the 12,000-fall test inside CI's time). Returns (finite, worst penetration, base speed at
/// 2 s, base speed at the end, penetration at the end, by the contacts and by sampling the
/// shapes' surfaces).
fn fall(
    robot: &Robot,
    ground: &(impl Ground + ?Sized),
    xy: (f64, f64),
    rng: &mut ChaCha8Rng,
) -> FallEnd {
    let model = &robot.model;
    let mut data = Data::new(model);
    for a in data.dof_actuator.iter_mut() {
        *a = Actuator::None;
    }
    let quat = DQuat::from_xyzw(
        rng.random::<f64>() - 0.5,
        rng.random::<f64>() - 0.5,
        rng.random::<f64>() - 0.5,
        rng.random::<f64>() - 0.5,
    );
    for &d in &robot.leg_dofs {
        let (lo, hi) = model.dof[d].range.unwrap();
        data.qpos[model.dof_qposadr(d)] = rng.random_range(lo..hi);
    }
    // 1.1 m above the ground under the robot's lowest point.
    set_free_pose(
        &mut data.qpos,
        DVec3::new(xy.0, xy.1, 0.0),
        quat.normalize(),
    );
    fwd_position(model, &mut data);
    let (h, _) = ground.height_normal(xy.0, xy.1);
    data.qpos[2] = h + 1.1 - lowest_point(model, &data);
    let mut worst_pen: f64 = 0.0;
    let mut speed_2s = 0.0;
    let mut energy_gain: f64 = 0.0;
    let mut energy_before = f64::INFINITY;
    let steps_2s = (2.0 / model.opt.dt) as usize;
    for k in 0..(3.0 / model.opt.dt) as usize {
        // Mechanical energy of the state the step starts from (its kinematics stay in `data`
        // after the step), rotor inertia included: a limp robot only loses energy, up to the
        // integrator's error at impacts.
        let rotors: f64 = (0..model.nv)
            .map(|d| 0.5 * model.dof[d].armature * data.qvel[d] * data.qvel[d])
            .sum();
        step(model, &mut data, ground);
        if !data.is_finite() {
            return FallEnd {
                finite: false,
                worst_pen: f64::INFINITY,
                speed_2s: f64::INFINITY,
                speed_end: f64::INFINITY,
                end_pen: f64::INFINITY,
                energy_gain: f64::INFINITY,
            };
        }
        let energy = kinetic_energy(model, &data) + potential_energy(model, &data) + rotors;
        energy_gain = energy_gain.max(energy - energy_before);
        energy_before = energy;
        for c in &data.contacts {
            worst_pen = worst_pen.max(-c.gap);
        }
        if k + 1 == steps_2s {
            speed_2s = DVec3::from_slice(&data.qvel[..3]).length();
            if speed_2s < 0.05 {
                break;
            }
        }
    }
    let end_pen = data
        .contacts
        .iter()
        .map(|c| -c.gap)
        .fold(sampled_depth(model, &data, ground), f64::max);
    FallEnd {
        finite: true,
        worst_pen,
        speed_2s,
        speed_end: DVec3::from_slice(&data.qvel[..3]).length(),
        end_pen,
        energy_gain,
    }
}

/// What one random fall measured.
struct FallEnd {
    finite: bool,
    /// Deepest contact gap at any step (m).
    worst_pen: f64,
    /// Base speed at 2 s, and at the end (2 s if it was at rest then, else 3 s).
    speed_2s: f64,
    speed_end: f64,
    /// Deepest of the final contacts' gaps and the sampled surface points (m).
    end_pen: f64,
    /// Largest mechanical energy gained over one step (J).
    energy_gain: f64,
}

/// The deepest of points sampled over every collision shape's surface below the ground:
/// a check of the contacts' own gaps that does not rely on them (a shape point that makes no
/// contact is still seen).
fn sampled_depth(model: &Model, data: &Data, ground: &(impl Ground + ?Sized)) -> f64 {
    let mut deepest: f64 = 0.0;
    for g in &model.geoms {
        let rot = data.xrot[g.body] * g.rot;
        let c = data.xpos[g.body] + data.xrot[g.body] * g.pos;
        let mut probe = |q: DVec3| {
            let p = c + rot * q;
            let (h, _) = ground.height_normal(p.x, p.y);
            if p.z < h {
                deepest = deepest.max(ground.depth(p).map_or(h - p.z, |(d, _)| -d));
            }
        };
        let ring = |k: usize| {
            let a = k as f64 * std::f64::consts::TAU / 24.0;
            (a.cos(), a.sin())
        };
        match g.shape {
            Shape::Box { half } => {
                // Corners, edge midpoints and face centres.
                for i in 0..27 {
                    let s = DVec3::new((i % 3) as f64, ((i / 3) % 3) as f64, (i / 9) as f64);
                    if s != DVec3::ONE {
                        probe((s - DVec3::ONE) * half);
                    }
                }
            }
            Shape::Cylinder {
                radius,
                half_length,
            } => {
                for k in 0..24 {
                    let (x, y) = ring(k);
                    for z in [-half_length, 0.0, half_length] {
                        probe(DVec3::new(radius * x, radius * y, z));
                    }
                }
            }
            Shape::Sphere { radius } | Shape::Capsule { radius, .. } => {
                let half_length = match g.shape {
                    Shape::Capsule { half_length, .. } => half_length,
                    _ => 0.0,
                };
                for k in 0..24 {
                    let (x, y) = ring(k);
                    // The end spheres' equators and their outer halves at 45 degrees.
                    for (r, z, end) in [
                        (1.0, 0.0, 1.0),
                        (1.0, 0.0, -1.0),
                        (0.7, 0.7, 1.0),
                        (0.7, -0.7, -1.0),
                    ] {
                        probe(DVec3::new(
                            radius * r * x,
                            radius * r * y,
                            radius * z + end * half_length,
                        ));
                    }
                }
                probe(DVec3::new(0.0, 0.0, -radius - half_length));
                probe(DVec3::new(0.0, 0.0, radius + half_length));
            }
        }
    }
    deepest
}

/// The paper drops for 2 s "so that the robot fully collapses". Measured over 1000 falls
/// per robot and terrain (docs/physics.md has the table): on flat ground 4-7% of limp
/// robots are still folding at 2 s and under 1% still at 3 s, and no contact goes 1 cm deep
/// on any terrain (worst 9.81 mm, Go2-W on stairs). The test asserts finite states
/// everywhere, issue 3's 1 cm at every step and at rest on every terrain (by the contacts,
/// and at rest also by sampling the shapes' surfaces), a bound on the energy a step gains,
/// and rest by 3 s on flat ground.
#[test]
fn random_falls_settle_on_every_terrain() {
    let falls: usize = std::env::var("UPRISE_FALLS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000);
    let cfg = TerrainConfig::default();
    let mut failures = Vec::new();
    for name in ["go2w", "kyon"] {
        let robot = load(name);
        for kind in TerrainKind::ALL {
            // UPRISE_FALL_TERRAINS=flat,stairs narrows a manual run to some terrains.
            if let Ok(only) = std::env::var("UPRISE_FALL_TERRAINS") {
                if !only.split(',').any(|k| k == kind.name()) {
                    continue;
                }
            }
            let terrain = Terrain::generate(&[kind], 0.5, 1, 1, 11, &cfg);
            let results: Vec<FallEnd> = (0..falls)
                .into_par_iter()
                .map(|k| {
                    let mut rng = ChaCha8Rng::seed_from_u64(k as u64);
                    // Anywhere on the tile but its outer metre, so stairs and slopes are hit.
                    let xy = (rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
                    fall(&robot, &terrain, xy, &mut rng)
                })
                .collect();
            let finite = results.iter().all(|r| r.finite);
            let pen = results.iter().map(|r| r.worst_pen).fold(0.0, f64::max);
            let moving_2s = results.iter().filter(|r| r.speed_2s >= 0.05).count();
            let moving_3s = results.iter().filter(|r| r.speed_end >= 0.05).count();
            let fastest = results.iter().map(|r| r.speed_end).fold(0.0, f64::max);
            let end_pen = results.iter().map(|r| r.end_pen).fold(0.0, f64::max);
            let gain = results.iter().map(|r| r.energy_gain).fold(0.0, f64::max);
            eprintln!(
                "{name} {:<10} {falls} falls: worst penetration {:.2} mm (at rest {:.2} mm), moving at 2 s {moving_2s}, still at 3 s {moving_3s} (fastest {fastest:.3} m/s), largest energy gain in a step {gain:.2} J",
                kind.name(),
                pen * 1e3,
                end_pen * 1e3
            );
            if !finite {
                failures.push(format!("{name} on {}: non-finite state", kind.name()));
            }
            // Semi-implicit Euler's error at an impact of limbs turning at tens of rad/s
            // reads up to 0.45 J per kg of robot (8.7 J, Go2-W on stairs); a contact pushing
            // the wrong way read 12 J per kg (236 J in one step of the 19.5 kg Go2-W on flat
            // ground, before the rim fix).
            let mass = robot.model.total_mass();
            if gain > mass {
                failures.push(format!(
                    "{name} on {}: {gain:.1} J gained in one step ({mass:.1} kg robot)",
                    kind.name()
                ));
            }
            // Issue 3 asks for penetration < 1 cm, at every step, on every terrain.
            if pen >= 0.01 {
                failures.push(format!("{name} on {}: penetration {pen}", kind.name()));
            }
            if end_pen >= 0.01 {
                failures.push(format!(
                    "{name} on {}: resting penetration {end_pen}",
                    kind.name()
                ));
            }
            // It also asks for rest at 2 s, which limp robots on free wheels do not all reach
            // on slopes and stairs (they roll down; docs/physics.md): on flat ground, a
            // regression bound at 3 s.
            if kind == TerrainKind::Flat && moving_3s * 50 > falls {
                failures.push(format!(
                    "{name} on flat: {moving_3s} of {falls} falls not at rest after 3 s"
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The solver's two spaces (row velocities through the Delassus matrix, or the generalized
/// velocity through `M^-1 J^T`) run the same Gauss-Seidel iterates: from the same state, a
/// step in each gives the same velocity up to rounding, with few rows (in the air, a wheel
/// down) and with many (lying on the ground, every joint's friction-loss row).
#[test]
fn both_solver_spaces_take_the_same_step() {
    for name in ["go2w", "kyon"] {
        let mut robot = load(name);
        // A 1 cm contact margin keeps the points near the ground in the solve (the default
        // 1 mm leaves most of them out until they would close), so that a robot lying on the
        // ground reaches the many-row regime.
        robot.model.opt.contact_margin = 0.01;
        let in_space = |space| {
            let mut m = robot.model.clone();
            m.opt.solver_space = space;
            m
        };
        let (constraint, velocity) = (
            in_space(SolverSpace::Constraint),
            in_space(SolverSpace::Velocity),
        );
        let ground = Plane::flat();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut few, mut many, mut worst) = (0, 0, 0.0f64);
        for _ in 0..4 {
            let mut data = Data::new(&robot.model);
            let quat = DQuat::from_xyzw(
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            );
            set_free_pose(&mut data.qpos, DVec3::new(0.0, 0.0, 0.6), quat.normalize());
            for k in 0..300 {
                let (mut a, mut b) = (data.clone(), data.clone());
                step(&constraint, &mut a, &ground);
                step(&velocity, &mut b, &ground);
                let scale = a.qvel.iter().fold(1.0f64, |m, v| m.max(v.abs()));
                for (x, y) in a.qvel.iter().zip(&b.qvel) {
                    worst = worst.max((x - y).abs() / scale);
                }
                if a.solver_rows > 0 && a.solver_rows <= robot.model.nv {
                    few += 1;
                } else if a.solver_rows > robot.model.nv {
                    many += 1;
                }
                if k % 40 == 0 {
                    // New leg targets keep the legs moving against the ground.
                    for &d in &robot.leg_dofs {
                        let (lo, hi) = robot.model.dof[d].range.unwrap();
                        data.ctrl[d] = rng.random_range(lo..hi);
                    }
                }
                step(&robot.model, &mut data, &ground);
            }
        }
        eprintln!("{name}: {few} steps with few rows, {many} with many; worst relative difference {worst:.2e}");
        assert!(
            few > 50 && many > 5,
            "{name}: {few} / {many} steps per regime"
        );
        assert!(worst < 1e-9, "{name}: the spaces differ by {worst}");
    }
}

fn settings_error(edit: impl Fn(String) -> String) -> String {
    let dir = std::env::temp_dir().join(format!("uprise-settings-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots");
    std::fs::copy(assets.join("go2w.urdf"), dir.join("go2w.urdf")).unwrap();
    let text = edit(std::fs::read_to_string(assets.join("go2w.toml")).unwrap());
    let path = dir.join("broken.toml");
    std::fs::write(&path, text).unwrap();
    let err = Robot::load(
        path.to_str().unwrap(),
        WheelMode::Active,
        Options::default(),
    )
    .unwrap_err()
    .to_string();
    std::fs::remove_dir_all(&dir).ok();
    assert!(
        err.contains("broken.toml"),
        "error does not name the file: {err}"
    );
    err
}

#[test]
fn settings_errors_name_the_file_and_key() {
    let e = settings_error(|t| t.replace("[legs]\n", "[legs]\nstifness = 3.0\n"));
    assert!(e.contains("stifness"), "{e}");
    let e = settings_error(|t| t.replace("FL_hip_joint = 0.0", "FL_hipp_joint = 0.0"));
    assert!(e.contains("FL_hipp_joint"), "{e}");
    let e = settings_error(|t| t.replace("success_height = 0.30\n", ""));
    assert!(e.contains("success_height"), "{e}");
    let e = settings_error(|t| t.replace("kp = 25.0", "kp = -25.0"));
    assert!(e.contains("legs.kp: must be >= 0"), "{e}");
    let e = settings_error(|t| t.replace("[legs]\n", "[legs]\nsaturation_effort = 0.0\n"));
    assert!(e.contains("legs.saturation_effort: must be > 0"), "{e}");
    let e = settings_error(|t| t.replace("[legs]\n", "[legs\n"));
    assert!(
        e.contains("broken.toml: line ") && !e.contains("line 0"),
        "{e}"
    );
    let e = settings_error(|t| t.replace("kp = 25.0", "kp = \"x\""));
    assert!(e.contains("legs.kp: invalid type"), "{e}");
    // Gains on wheel joints alone would do nothing.
    let e =
        settings_error(|t| format!("{t}\n[[overrides]]\njoints = \"FL_foot_joint\"\nkp = 5.0\n"));
    assert!(
        e.contains("overrides (FL_foot_joint).kp: the pattern matches only wheel joints"),
        "{e}"
    );
    let e = settings_error(|t| t.replace("\"FR_foot_joint\"", "\"FL_foot_joint\""));
    assert!(
        e.contains("wheel_joints: joint 'FL_foot_joint' is listed twice"),
        "{e}"
    );
    let e = settings_error(|t| t.replace("\"FL_foot_joint\"", "\"FL_wheel\""));
    assert!(e.contains("wheel_joints") && e.contains("FL_wheel"), "{e}");
    let e = settings_error(|t| t.replace("\"FR_thigh\",", "\"FL_thigh\","));
    assert!(
        e.contains("collision_bodies: 'FL_thigh' is listed twice"),
        "{e}"
    );
    // A link fixed to another is merged into it: said so.
    let e = settings_error(|t| t.replace("\"FL_calf\",", "\"FL_wheel_housing\","));
    assert!(
        e.contains("'FL_wheel_housing' is fixed to the link it hangs from and merged into it"),
        "{e}"
    );
    // A wheel's ground contact is not a collision, with wheels driven or fixed.
    let e = settings_error(|t| t.replace("\"FL_calf\",", "\"FL_foot\","));
    assert!(e.contains("collision_bodies: 'FL_foot' is a wheel"), "{e}");
    let e = settings_error(|t| t.replace("\"FL_calf\",", "\"FL_shin\","));
    assert!(
        e.contains("collision_bodies") && e.contains("FL_shin"),
        "{e}"
    );
    // A default pose outside the URDF's limits (Go2-W's calf: -2.72..-0.84 rad), and a
    // success height no standing robot reaches.
    let e = settings_error(|t| t.replace("FL_calf_joint = -1.5", "FL_calf_joint = -0.5"));
    assert!(
        e.contains("default_pose.FL_calf_joint: -0.5 rad is outside the joint's limits"),
        "{e}"
    );
    let e = settings_error(|t| t.replace("success_height = 0.30", "success_height = 0.41"));
    assert!(
        e.contains("success_height: must be below standing_height (0.4076)"),
        "{e}"
    );
    // The shipped files parse, the example robot with them.
    for name in ["go2w", "kyon", "examples/wheeled_biped"] {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../assets/robots/{name}.toml"));
        RobotSettings::load(&path).unwrap();
    }
    let unknown = Robot::load("no-such-robot", WheelMode::Active, Options::default())
        .unwrap_err()
        .to_string();
    assert!(
        unknown.contains("no-such-robot") && unknown.contains("go2w"),
        "{unknown}"
    );
    // A path is reported as a missing file, a URDF as the wrong kind of file.
    let load = |p: &str| {
        Robot::load(p, WheelMode::Active, Options::default())
            .unwrap_err()
            .to_string()
    };
    let e = load("runs/gone/kyon.toml");
    assert!(
        e.starts_with("runs/gone/kyon.toml: no such robot settings file"),
        "{e}"
    );
    let urdf = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots/go2w.urdf");
    let e = load(urdf.to_str().unwrap());
    assert!(
        e.contains("go2w.urdf: a URDF; pass the robot's settings .toml"),
        "{e}"
    );
    // A wheel link without a collision shape could never touch the ground.
    let dir = std::env::temp_dir().join(format!("uprise-wheel-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(&urdf).unwrap();
    let tyre = "<collision>\n      <origin xyz=\"0 0.048 0\" rpy=\"1.5707963267948966 0 0\"/>\n      <geometry><cylinder radius=\"0.086\" length=\"0.045\"/></geometry>\n    </collision>";
    assert!(
        text.contains(tyre),
        "the test's edit no longer matches go2w.urdf"
    );
    std::fs::write(dir.join("go2w.urdf"), text.replacen(tyre, "", 1)).unwrap();
    let settings = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots/go2w.toml");
    std::fs::copy(settings, dir.join("go2w.toml")).unwrap();
    let e = load(dir.join("go2w.toml").to_str().unwrap());
    assert!(
        e.contains("wheel_joints") && e.contains("'FL_foot', which has no collision shape"),
        "{e}"
    );
    // A driven joint without effort and velocity limits: its controller has nothing to
    // clamp to.
    let limit = "<limit effort=\"23.7\" velocity=\"30.1\"/>";
    let at = text.find("name=\"FL_foot_joint\"").unwrap();
    let cut = at + text[at..].find(limit).unwrap();
    let unlimited = format!("{}{}", &text[..cut], &text[cut + limit.len()..]);
    std::fs::write(dir.join("go2w.urdf"), unlimited).unwrap();
    let e = load(dir.join("go2w.toml").to_str().unwrap());
    assert!(
        e.contains("go2w.urdf:") && e.contains("joint 'FL_foot_joint' <limit>: a driven joint needs finite effort and velocity limits"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn saturation_effort_gives_the_joints_a_torque_speed_line() {
    let dir = std::env::temp_dir().join(format!("uprise-saturation-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots");
    std::fs::copy(assets.join("go2w.urdf"), dir.join("go2w.urdf")).unwrap();
    let text = std::fs::read_to_string(assets.join("go2w.toml")).unwrap();
    let text = text.replace("[legs]\n", "[legs]\nsaturation_effort = 20.0\n")
        + "\n[[overrides]]\njoints = \"*_calf_joint\"\nsaturation_effort = 30.0\n";
    std::fs::write(dir.join("go2w.toml"), text).unwrap();
    let robot = Robot::load(
        dir.join("go2w.toml").to_str().unwrap(),
        WheelMode::Active,
        Options::default(),
    )
    .unwrap();
    let m = &robot.model;
    let calf = m.joint_dof("FL_calf_joint").unwrap();
    let hip = m.joint_dof("FL_hip_joint").unwrap();
    assert_eq!(m.dof[calf].saturation, 30.0);
    assert_eq!(m.dof[hip].saturation, 20.0);
    // Wheels were given none: the effort limit at any speed.
    for &d in &robot.wheel_dofs {
        assert!(m.dof[d].saturation.is_infinite());
    }
    // The shipped settings give none.
    let plain = load("go2w");
    assert!((6..plain.model.nv).all(|d| plain.model.dof[d].saturation.is_infinite()));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_fingerprint_follows_the_robots_files() {
    let a = Robot::load("go2w", WheelMode::Active, Options::default()).unwrap();
    let b = Robot::load("go2w", WheelMode::Active, Options::default()).unwrap();
    assert_eq!(a.fingerprint(), b.fingerprint());
    assert_eq!(a.fingerprint().len(), 16);
    let fixed = Robot::load("go2w", WheelMode::Fixed, Options::default()).unwrap();
    assert_ne!(a.fingerprint(), fixed.fingerprint());
    // The same files copied elsewhere: the same robot. A base mass edited: another.
    let dir = std::env::temp_dir().join(format!("uprise-fingerprint-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots");
    let urdf = std::fs::read_to_string(assets.join("go2w.urdf")).unwrap();
    std::fs::copy(assets.join("go2w.toml"), dir.join("go2w.toml")).unwrap();
    std::fs::write(dir.join("go2w.urdf"), &urdf).unwrap();
    let settings = dir.join("go2w.toml");
    let copy = Robot::load(
        settings.to_str().unwrap(),
        WheelMode::Active,
        Options::default(),
    );
    assert_eq!(copy.unwrap().fingerprint(), a.fingerprint());
    let mass = urdf.find("<mass value=\"").unwrap() + "<mass value=\"".len();
    let edited = format!("{}9{}", &urdf[..mass], &urdf[mass..]);
    std::fs::write(dir.join("go2w.urdf"), edited).unwrap();
    let heavier = Robot::load(
        settings.to_str().unwrap(),
        WheelMode::Active,
        Options::default(),
    );
    assert_ne!(heavier.unwrap().fingerprint(), a.fingerprint());
    // The URDF as it was, a setting edited: another robot too.
    std::fs::write(dir.join("go2w.urdf"), &urdf).unwrap();
    let toml = std::fs::read_to_string(&settings).unwrap();
    let lower = toml.replace("\nsuccess_height = 0.30", "\nsuccess_height = 0.25");
    assert_ne!(lower, toml);
    std::fs::write(&settings, lower).unwrap();
    let edited = Robot::load(
        settings.to_str().unwrap(),
        WheelMode::Active,
        Options::default(),
    );
    assert_ne!(edited.unwrap().fingerprint(), a.fingerprint());
    std::fs::remove_dir_all(&dir).ok();
}
