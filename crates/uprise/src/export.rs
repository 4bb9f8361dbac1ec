//! `uprise export`: a trained policy out for a robot, as ONNX with everything a controller
//! on the robot needs to use it in its metadata (joint order, default pose, action scales,
//! PD gains, effort and velocity limits and the motor model, control period, observation
//! layout and scales).

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;
use uprise_learn::onnx::to_onnx;
use uprise_learn::policy::Policy;
use uprise_robot::{Robot, WheelMode};
use uprise_sim::model::Actuator;
use uprise_task::RecoveryEnv;

/// Arguments of `uprise export`.
#[derive(Args)]
pub struct ExportArgs {
    /// Policy file, or a folder holding `policy.safetensors` (a run, or one under policies/).
    #[arg(long)]
    policy: PathBuf,
    /// Output ONNX file.
    #[arg(long)]
    out: PathBuf,
    /// Robot (built-in name or settings file), when not the one the policy records (a run
    /// trained from a settings file this checkout lacks).
    #[arg(long)]
    robot: Option<String>,
    /// Also write eight observations and the policy's actions for them to this JSON file
    /// (for checking the ONNX model in another runtime: tools/check_onnx.py).
    #[arg(long, value_name = "FILE")]
    samples: Option<PathBuf>,
}

fn join(x: impl IntoIterator<Item = impl ToString>) -> String {
    x.into_iter()
        .map(|v| v.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

/// The observation layout of one reading, in order.
fn reading_layout(robot: &Robot, base_lin_vel: bool) -> String {
    let mut parts = vec!["base_ang_vel[3]".to_string()];
    if base_lin_vel {
        parts.push("base_lin_vel[3]".into());
    }
    parts.push("projected_gravity[3]".into());
    let nl = robot.leg_dofs.len();
    parts.push(format!("leg_pos_minus_default[{nl}]"));
    parts.push(format!("leg_vel[{nl}]"));
    parts.push(format!("wheel_vel[{}]", robot.wheel_dofs.len()));
    parts.join(" ")
}

/// Metadata of the exported model.
fn metadata(policy: &Policy, robot: &Robot) -> Vec<(String, String)> {
    let model = &robot.model;
    let task = &policy.meta.task;
    let obs = &task.observation;
    let gains = |d: usize| match model.dof_actuator[d] {
        Actuator::Position { kp, kd } => (kp, kd),
        Actuator::Velocity { kd } => (0.0, kd),
        _ => (0.0, 0.0),
    };
    let wheel_names: Vec<String> = robot
        .wheel_dofs
        .iter()
        .map(|&d| model.joint_name[model.dof_body[d]].clone())
        .collect();
    let mut layout = format!(
        "[{}] x {} readings (newest first, {} s apart)",
        reading_layout(robot, obs.base_lin_vel),
        obs.history + 1,
        obs.history_spacing_s,
    );
    if obs.previous_action {
        let na = robot.leg_dofs.len() + robot.wheel_dofs.len();
        let _ = write!(layout, ", then previous_action[{na}]");
    }
    let wheels = match robot.wheels {
        WheelMode::Active => "active",
        WheelMode::Fixed => "fixed",
    };
    vec![
        ("robot".into(), robot.name.clone()),
        (
            "trained_on".into(),
            uprise_robot::robot::robot_name(&policy.meta.robot),
        ),
        ("wheels".into(), wheels.into()),
        ("iteration".into(), policy.meta.iteration.to_string()),
        ("control_dt".into(), task.episode.control_dt.to_string()),
        ("observation_layout".into(), layout),
        (
            "observation_scales".into(),
            format!(
                "ang_vel {}, lin_vel {}, joint_vel {} (joint positions and gravity unscaled)",
                obs.scale_ang_vel, obs.scale_lin_vel, obs.scale_joint_vel
            ),
        ),
        (
            "action_layout".into(),
            "leg targets then wheel velocity targets: q* = default + scale * a; qd* = scale * a"
                .into(),
        ),
        ("leg_joints".into(), join(&robot.leg_names)),
        ("leg_default_pos".into(), join(&robot.default_leg_pos)),
        ("leg_action_scale".into(), join(&robot.leg_action_scale)),
        (
            "leg_kp".into(),
            join(robot.leg_dofs.iter().map(|&d| gains(d).0)),
        ),
        (
            "leg_kd".into(),
            join(robot.leg_dofs.iter().map(|&d| gains(d).1)),
        ),
        (
            "leg_effort_limit".into(),
            join(robot.leg_dofs.iter().map(|&d| model.dof[d].effort)),
        ),
        (
            "leg_velocity_limit".into(),
            join(robot.leg_dofs.iter().map(|&d| model.dof[d].velocity)),
        ),
        // `dc`: trained on motors whose torque falls to zero at the velocity limit
        // (`leg_saturation_effort` at rest); `ideal`: the effort limit at any speed.
        ("motors".into(), crate::eval::motor_name(model).into()),
        (
            "leg_saturation_effort".into(),
            join(robot.leg_dofs.iter().map(|&d| model.dof[d].saturation)),
        ),
        ("wheel_joints".into(), join(&wheel_names)),
        (
            "wheel_action_scale".into(),
            robot.settings.wheels.action_scale.to_string(),
        ),
        (
            "wheel_kd".into(),
            join(robot.wheel_dofs.iter().map(|&d| gains(d).1)),
        ),
        (
            "task_config".into(),
            toml::to_string(task).unwrap_or_default(),
        ),
    ]
}

/// Observations of real fallen states and the policy's actions for them, as JSON.
fn samples_json(policy: &mut Policy, robot: Robot) -> String {
    let n = 8;
    let world = std::sync::Arc::new(uprise_task::World::Flat(uprise_sim::Plane::flat()));
    let mut env = RecoveryEnv::new(
        policy.meta.task.clone(),
        std::sync::Arc::new(robot),
        world,
        n,
        7,
    );
    env.training = false;
    env.reset();
    let mut actions = vec![0.0f32; n * policy.num_actions()];
    policy.act(&env.obs, n, &mut actions);
    let rows = |x: &[f32], w: usize| -> Vec<Vec<f32>> { x.chunks(w).map(|r| r.to_vec()).collect() };
    serde_json::json!({
        "obs": rows(&env.obs, env.num_obs),
        "actions": rows(&actions, policy.num_actions()),
    })
    .to_string()
}

/// The first bytes of an ONNX model this tool exported: a protobuf `ModelProto` opens with
/// its IR version (field 1, a varint: tag 0x08), then ours name their producer. Another
/// program's model, or any file that happens to open with 0x08, is not replaced.
fn is_onnx(head: &[u8]) -> bool {
    // `ir_version` (field 1, a varint), then `producer_name` (field 2) "uprise".
    let Some(rest) = head.strip_prefix(&[0x08]) else {
        return false;
    };
    let skip = rest
        .iter()
        .position(|b| b & 0x80 == 0)
        .map_or(rest.len(), |i| i + 1);
    rest[skip..].starts_with(b"\x12\x06uprise")
}

/// The first bytes of `samples_json`'s output (keys in either order).
fn is_samples(head: &[u8]) -> bool {
    head.starts_with(b"{\"actions\":") || head.starts_with(b"{\"obs\":")
}

/// Runs `uprise export`.
pub fn run(args: ExportArgs) -> Result<(), Box<dyn std::error::Error>> {
    let file = crate::eval::policy_file(&args.policy);
    let mut policy = Policy::load(&file)?;
    let robot =
        crate::eval::policy_robot(&policy, &file, args.robot.as_deref(), policy.meta.wheels)?;
    crate::eval::check_sizes(&policy, &file, &robot, &policy.meta.task)?;
    if args
        .samples
        .as_ref()
        .is_some_and(|s| crate::same_file(s, &args.out))
    {
        return Err(format!(
            "--samples {}: the same file as --out; give the samples their own file",
            args.out.display()
        )
        .into());
    }
    crate::check_replaceable(&args.out, "--out", "an ONNX model uprise exported", is_onnx)?;
    if let Some(path) = &args.samples {
        crate::check_replaceable(path, "--samples", "an export's samples", is_samples)?;
    }
    let bytes = to_onnx(&policy, &metadata(&policy, &robot));
    // Folders are made as eval, play and train make theirs.
    for path in std::iter::once(&args.out).chain(&args.samples) {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        }
    }
    // The samples first: a samples path that cannot be written leaves no model behind.
    if let Some(path) = &args.samples {
        crate::write_atomic(path, samples_json(&mut policy, robot).as_bytes())
            .map_err(|e| format!("--samples {e}"))?;
    }
    crate::write_atomic(&args.out, &bytes).map_err(|e| format!("--out {e}"))?;
    println!(
        "{} -> {} ({} bytes, opset 17): obs [batch, {}] -> actions [batch, {}]",
        file.display(),
        args.out.display(),
        bytes.len(),
        policy.num_obs(),
        policy.num_actions()
    );
    if let Some(path) = &args.samples {
        println!("samples -> {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use uprise_learn::policy::PolicyMeta;

    /// A scratch folder `name-PID` holding a zero Go2-W policy, and that policy's path.
    fn scratch_policy(name: &str) -> (std::path::PathBuf, std::path::PathBuf) {
        let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let meta = PolicyMeta {
            robot: "go2w".into(),
            wheels: WheelMode::Active,
            task: uprise_task::TaskConfig::default(),
            iteration: 3,
            robot_fingerprint: None,
        };
        let policy_path = dir.join("policy.safetensors");
        Policy::zero(90, 16, meta).save(&policy_path).unwrap();
        (dir, policy_path)
    }

    #[test]
    fn exports_a_policy_and_refuses_a_broken_one_without_writing() {
        let (dir, policy_path) = scratch_policy("uprise-export");
        // Into a folder not there yet, as eval, play and train write theirs.
        let out = dir.join("new").join("p.onnx");
        run(ExportArgs {
            policy: policy_path.clone(),
            out: out.clone(),
            samples: Some(dir.join("s.json")),
            robot: None,
        })
        .unwrap();
        let bytes = std::fs::read(&out).unwrap();
        assert_eq!(&bytes[..2], &[0x08, 8], "starts with ir_version 8");
        let text = String::from_utf8_lossy(&bytes);
        assert!(text.contains("FL_hip_joint") && text.contains("leg_action_scale"));
        assert!(text.contains("leg_velocity_limit") && text.contains("motors"));
        assert!(text.contains("trained_on"));
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("s.json")).unwrap()).unwrap();
        assert_eq!(s["obs"][0].as_array().unwrap().len(), 90);
        assert_eq!(s["actions"][7].as_array().unwrap().len(), 16);

        let full = std::fs::read(&policy_path).unwrap();
        let cut = dir.join("cut.safetensors");
        std::fs::write(&cut, &full[..full.len() / 3]).unwrap();
        let out2 = dir.join("q.onnx");
        let e = run(ExportArgs {
            policy: cut,
            out: out2.clone(),
            samples: None,
            robot: None,
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("cut.safetensors"), "{e}");
        assert!(!out2.exists(), "nothing written for a broken policy");
        // Samples and model into one file would leave only the model: refused, the earlier
        // export untouched.
        let e = run(ExportArgs {
            policy: policy_path.clone(),
            out: out.clone(),
            samples: Some(out.clone()),
            robot: None,
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("the same file as --out"), "{e}");
        assert!(std::fs::read(&out).unwrap() == bytes);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn replaces_its_own_outputs_and_nothing_else() {
        let (dir, policy_path) = scratch_policy("uprise-export-over");
        let policy_bytes = std::fs::read(&policy_path).unwrap();
        let config = dir.join("config.toml");
        std::fs::write(&config, "seed = 1\n").unwrap();
        // A file that opens like a protobuf (0x08) but is no export of ours.
        let other = dir.join("other.onnx");
        std::fs::write(&other, b"\x08\x07\x12\x07pytorch...").unwrap();
        let args = |out: &std::path::Path, samples: Option<&std::path::Path>| ExportArgs {
            policy: policy_path.clone(),
            out: out.to_path_buf(),
            samples: samples.map(|s| s.to_path_buf()),
            robot: None,
        };
        let (out, samples) = (dir.join("p.onnx"), dir.join("s.json"));
        run(args(&out, Some(&samples))).unwrap();
        // An earlier export and its samples are replaced (twice: each key order counts).
        run(args(&out, Some(&samples))).unwrap();
        assert!(is_onnx(&std::fs::read(&out).unwrap()));
        for (o, s, flag) in [
            (policy_path.as_path(), None, "--out"),
            (config.as_path(), None, "--out"),
            (other.as_path(), None, "not an ONNX model uprise exported"),
            (dir.as_path(), None, "is a folder"),
            (out.as_path(), Some(policy_path.as_path()), "--samples"),
            (out.as_path(), Some(config.as_path()), "--samples"),
        ] {
            let e = run(args(o, s)).unwrap_err().to_string();
            assert!(e.contains(flag), "{e}");
        }
        assert_eq!(std::fs::read(&policy_path).unwrap(), policy_bytes);
        assert_eq!(std::fs::read_to_string(&config).unwrap(), "seed = 1\n");
        assert!(std::fs::read(&other)
            .unwrap()
            .starts_with(b"\x08\x07\x12\x07pytorch"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
