//! `uprise robot`: what a robot's URDF and settings file amount to once loaded, and the
//! checks a person bringing their own robot needs before training it (docs/robots.md).

use std::fmt::Write as _;
use std::sync::Arc;

use clap::Args;
use glam::{DQuat, DVec3};
use uprise_robot::{Robot, WheelMode};
use uprise_sim::model::free_pose;
use uprise_sim::{Plane, Shape};
use uprise_task::success::recovered;
use uprise_task::{RecoveryEnv, TaskConfig, World};

/// Arguments of `uprise robot`.
#[derive(Args)]
pub struct RobotArgs {
    /// A built-in robot (go2w, kyon) or the path of a settings .toml.
    robot: String,
    /// active (wheels driven) or fixed (wheel joints welded, the paper's wheel ablation).
    #[arg(long, default_value = "active")]
    wheels: String,
    /// Seconds to hold the default pose under the settings' PD gains on flat ground.
    #[arg(long, default_value_t = 2.0)]
    stand_s: f64,
}

/// Standing height error beyond which the settings and the URDF disagree (m).
const HEIGHT_TOLERANCE: f64 = 0.01;

/// Loads the robot, prints the summary and the checks; errors only where loading fails.
pub fn run(args: RobotArgs) -> Result<(), Box<dyn std::error::Error>> {
    let wheels = match args.wheels.as_str() {
        "active" => WheelMode::Active,
        "fixed" => WheelMode::Fixed,
        w => return Err(format!("--wheels: use active or fixed (got '{w}')").into()),
    };
    if !(args.stand_s > 0.0 && args.stand_s <= 60.0) {
        return Err(format!("--stand-s must be in (0, 60] s (got {})", args.stand_s).into());
    }
    let robot = Robot::load(&args.robot, wheels, Default::default())?;
    print!("{}", describe(&robot, args.stand_s));
    Ok(())
}

/// The summary `uprise robot` prints.
pub fn describe(robot: &Robot, stand_s: f64) -> String {
    let m = &robot.model;
    let s = &robot.settings;
    let mut out = String::new();
    let w = &mut out;
    let nwheel = robot.wheel_dofs.len();
    let _ = writeln!(
        w,
        "{}: {:.3} kg in {} bodies, {} dofs (6 base, {} leg joints, {} wheels{})",
        robot.name,
        m.total_mass(),
        m.nbody(),
        m.nv,
        robot.leg_dofs.len(),
        nwheel,
        if robot.wheels == WheelMode::Fixed {
            format!(", {} welded", s.wheel_joints.len())
        } else {
            String::new()
        }
    );
    let _ = writeln!(
        w,
        "\n{:<24} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7} {:>6} {:>6}",
        "leg joint", "lower", "upper", "default", "effort", "velocity", "kp", "kd", "scale"
    );
    for (k, &d) in robot.leg_dofs.iter().enumerate() {
        let dof = &m.dof[d];
        let (lo, hi) = dof.range.unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
        let (kp, kd) = match m.dof_actuator[d] {
            uprise_sim::Actuator::Position { kp, kd } => (kp, kd),
            _ => (f64::NAN, f64::NAN),
        };
        let _ = writeln!(
            w,
            "{:<24} {lo:>8.3} {hi:>8.3} {:>8.3} {:>8.2} {:>8.2} {kp:>7.1} {kd:>6.2} {:>6.2}",
            robot.leg_names[k],
            robot.default_leg_pos[k],
            dof.effort,
            dof.velocity,
            robot.leg_action_scale[k]
        );
    }
    if nwheel > 0 {
        let _ = writeln!(
            w,
            "\n{:<24} {:>8} {:>8} {:>6} {:>6}",
            "wheel joint", "effort", "velocity", "kd", "scale"
        );
        for &d in &robot.wheel_dofs {
            let kd = match m.dof_actuator[d] {
                uprise_sim::Actuator::Velocity { kd } => kd,
                _ => f64::NAN,
            };
            let _ = writeln!(
                w,
                "{:<24} {:>8.2} {:>8.2} {kd:>6.2} {:>6.2}",
                m.joint_name[m.dof_body[d]],
                m.dof[d].effort,
                m.dof[d].velocity,
                s.wheels.action_scale
            );
        }
    }
    let _ = writeln!(w, "\ncollision shapes:");
    for b in 0..m.nbody() {
        // A welded wheel's shapes join the link it hangs from; the penalty leaves them out.
        let shapes: Vec<String> = (0..m.geoms.len())
            .filter(|&g| m.geoms[g].body == b)
            .map(|g| {
                let welded = if robot.is_welded_wheel_geom(g) {
                    " (welded wheel)"
                } else {
                    ""
                };
                format!("{}{welded}", shape_name(&m.geoms[g].shape))
            })
            .collect();
        let penalised = if robot.collision_bodies.contains(&b) {
            " (body-collision penalty)"
        } else {
            ""
        };
        let _ = writeln!(
            w,
            "  {:<22} {}{penalised}",
            m.body_name[b],
            if shapes.is_empty() {
                "none".to_string()
            } else {
                shapes.join(", ")
            }
        );
    }

    // One fall at the task's defaults: a model whose falls go non-finite is flagged below.
    let (env, unstable) = match RecoveryEnv::try_new(
        TaskConfig::default(),
        Arc::new(robot.clone()),
        Arc::new(World::Flat(Plane::flat())),
        1,
        0,
    ) {
        Ok(env) => (env, None),
        Err(e) => {
            let mut sizes_only = TaskConfig::default();
            sizes_only.episode.drop_s = 0.0;
            sizes_only.episode.drop_max_s = 0.0;
            let world = Arc::new(World::Flat(Plane::flat()));
            let env = RecoveryEnv::new(sizes_only, Arc::new(robot.clone()), world, 1, 0);
            (env, Some(e))
        }
    };
    let _ = writeln!(
        w,
        "\npolicy sizes at the task's defaults: actor {} observations, critic {}, {} actions",
        env.num_obs, env.num_critic_obs, env.num_actions
    );

    let fk = robot.standing_height_from_kinematics();
    let _ = writeln!(
        w,
        "standing height: {:.4} m in the settings, {fk:.4} m by forward kinematics of the default pose",
        s.standing_height
    );
    let _ = writeln!(
        w,
        "success height: {:.3} m ({:.0}% of standing)",
        s.success_height,
        100.0 * s.success_height / s.standing_height
    );
    let stand = stand_check(robot, stand_s);
    let _ = writeln!(
        w,
        "held at the default pose by its PD gains for {stand_s} s on flat ground, no policy: base at {:.3} m, tilted {:.1} deg, moved {:.3} m; the success criterion {}",
        stand.height,
        stand.tilt.to_degrees(),
        stand.drift,
        if stand.recovered { "holds" } else { "fails" }
    );

    let mut warnings: Vec<String> = unstable.into_iter().collect();
    if (fk - s.standing_height).abs() > HEIGHT_TOLERANCE {
        warnings.push(format!(
            "standing_height {:.4} m is {:.1} cm from forward kinematics' {fk:.4} m: the base-height reward aims at the settings' figure",
            s.standing_height,
            100.0 * (s.standing_height - fk).abs()
        ));
    }
    for &b in &robot.collision_bodies {
        if !m.geoms.iter().any(|g| g.body == b) {
            warnings.push(format!(
                "collision_bodies: '{}' has no collision shape, so its penalty never fires",
                m.body_name[b]
            ));
        }
    }
    if !stand.recovered {
        warnings.push(
            "without a policy the default pose does not meet the criterion (gains too soft to carry the robot, or a stance that must balance): a policy has to hold it".into(),
        );
    }
    let _ = writeln!(w);
    if warnings.is_empty() {
        let _ = writeln!(w, "checks: all passed");
    } else {
        for x in &warnings {
            let _ = writeln!(w, "note: {x}");
        }
    }
    out
}

fn shape_name(s: &Shape) -> String {
    match *s {
        Shape::Sphere { radius } => format!("sphere r {radius:.3}"),
        Shape::Box { half } => format!(
            "box {:.3} x {:.3} x {:.3}",
            2.0 * half.x,
            2.0 * half.y,
            2.0 * half.z
        ),
        Shape::Cylinder {
            radius,
            half_length,
        } => format!("cylinder r {radius:.3} l {:.3}", 2.0 * half_length),
        Shape::Capsule {
            radius,
            half_length,
        } => format!("capsule r {radius:.3} l {:.3}", 2.0 * half_length),
    }
}

/// How the robot ended after holding its default pose.
struct Stand {
    height: f64,
    /// Angle between the base's z axis and the vertical (rad).
    tilt: f64,
    /// Horizontal distance the base moved (m).
    drift: f64,
    /// The paper's flat-ground criterion at the end.
    recovered: bool,
}

/// How the robot ends after [`Robot::hold_default_pose`] for `seconds`.
fn stand_check(robot: &Robot, seconds: f64) -> Stand {
    let m = &robot.model;
    let data = robot.hold_default_pose(seconds);
    let (pos, quat): (DVec3, DQuat) = free_pose(&data.qpos);
    let up = quat * DVec3::Z;
    let dev: Vec<f64> = robot
        .leg_dofs
        .iter()
        .zip(&robot.default_leg_pos)
        .map(|(&d, &q0)| data.qpos[m.dof_qposadr(d)] - q0)
        .collect();
    let vel: Vec<f64> = robot.leg_dofs.iter().map(|&d| data.qvel[d]).collect();
    let gravity_b = quat.inverse() * DVec3::NEG_Z;
    let ok = data.is_finite()
        && recovered(
            &TaskConfig::default().success,
            robot.settings.success_height,
            pos.z,
            &dev,
            &vel,
            gravity_b,
            false,
        );
    Stand {
        height: pos.z,
        tilt: up.z.clamp(-1.0, 1.0).acos(),
        // It starts above the origin.
        drift: pos.truncate().length(),
        recovered: ok,
    }
}
