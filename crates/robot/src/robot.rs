//! A robot ready to simulate: the URDF model with the settings file's actuators and joint
//! properties applied, and the indices the task needs.

use std::path::{Path, PathBuf};

use glam::{DQuat, DVec3};
use uprise_sim::kinematics::fwd_position;
use uprise_sim::model::{set_free_pose, Actuator, JointKind, Model, Options};
use uprise_sim::{step, Data, Plane};

use crate::settings::{glob_match, RobotSettings, SettingsError};
use crate::urdf::{parse_urdf, LoadOptions, UrdfError};

/// Robots shipped inside the binary: (name, settings text, URDF text).
const BUILTIN: &[(&str, &str, &str)] = &[
    (
        "go2w",
        include_str!("../../../assets/robots/go2w.toml"),
        include_str!("../../../assets/robots/go2w.urdf"),
    ),
    (
        "kyon",
        include_str!("../../../assets/robots/kyon.toml"),
        include_str!("../../../assets/robots/kyon.urdf"),
    ),
];

/// Names of the built-in robots.
pub fn builtin_names() -> Vec<&'static str> {
    BUILTIN.iter().map(|b| b.0).collect()
}

/// Whether the wheels are driven or locked (the paper's wheel ablation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WheelMode {
    /// Wheels are velocity-controlled joints.
    #[default]
    Active,
    /// Wheel joints are welded to the shanks at load time.
    Fixed,
}

/// Why a robot could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The URDF is malformed.
    #[error(transparent)]
    Urdf(#[from] UrdfError),
    /// The settings file is malformed or disagrees with the URDF.
    #[error(transparent)]
    Settings(#[from] SettingsError),
    /// No built-in robot of that name and no such file.
    #[error("unknown robot '{0}': use one of {1:?} or the path of a settings .toml")]
    Unknown(String, Vec<&'static str>),
    /// A path to a settings file that is not there.
    #[error("{0}: no such robot settings file (a robot is one of {1:?} or the path of a settings .toml)")]
    Missing(PathBuf, Vec<&'static str>),
    /// A URDF given where its settings file belongs.
    #[error("{0}: a URDF; pass the robot's settings .toml, which names its URDF (see assets/robots/go2w.toml)")]
    UrdfGiven(PathBuf),
}

/// A loaded robot.
#[derive(Clone, Debug)]
pub struct Robot {
    /// Robot name (file stem of the settings).
    pub name: String,
    /// The settings it was built from.
    pub settings: RobotSettings,
    /// Wheels driven or fixed.
    pub wheels: WheelMode,
    /// The simulation model with actuators applied.
    pub model: Model,
    /// Leg dofs (position controlled), model order.
    pub leg_dofs: Vec<usize>,
    /// Wheel dofs (velocity controlled), model order; empty when fixed.
    pub wheel_dofs: Vec<usize>,
    /// Joint name of each leg dof.
    pub leg_names: Vec<String>,
    /// Default angle of each leg dof (rad).
    pub default_leg_pos: Vec<f64>,
    /// Action scale of each leg dof.
    pub leg_action_scale: Vec<f64>,
    /// Base body index.
    pub base_body: usize,
    /// Bodies counted by the body-collision penalty.
    pub collision_bodies: Vec<usize>,
    /// The geoms of each welded wheel, in `wheel_joints` order (the wheel-fixed variant):
    /// their shapes join the link they hang from, yet they are still the robot's wheels, to
    /// the support-state reward and to the body-collision penalty. Empty with driven wheels.
    pub welded_wheels: Vec<Vec<usize>>,
    /// [`Robot::fingerprint`]: a hash of what the robot was built from.
    fingerprint: u64,
}

/// The name a robot loads under: a built-in's own, or its settings file's stem (what a
/// policy trained from `kyon_dc.toml` calls its robot: `kyon_dc`).
pub fn robot_name(name_or_path: &str) -> String {
    Path::new(name_or_path)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("robot")
        .to_string()
}

impl Robot {
    /// Checks that `name_or_path` names a built-in robot or a settings file that is there,
    /// without loading it: `Some` with the built-in's index, `None` for a file.
    pub fn find(name_or_path: &str) -> Result<Option<usize>, RobotError> {
        if let Some(k) = BUILTIN.iter().position(|b| b.0 == name_or_path) {
            return Ok(Some(k));
        }
        let path = Path::new(name_or_path);
        let looks_like_path = name_or_path.contains(['/', '\\'])
            || path.extension().is_some_and(|e| e == "toml" || e == "urdf");
        if !path.exists() {
            return Err(if looks_like_path {
                RobotError::Missing(path.to_path_buf(), builtin_names())
            } else {
                RobotError::Unknown(name_or_path.into(), builtin_names())
            });
        }
        if path.extension().is_some_and(|e| e == "urdf") {
            return Err(RobotError::UrdfGiven(path.to_path_buf()));
        }
        Ok(None)
    }

    /// A built-in robot by name, or a settings file by path.
    pub fn load(name_or_path: &str, wheels: WheelMode, opt: Options) -> Result<Robot, RobotError> {
        if let Some(k) = Robot::find(name_or_path)? {
            let (name, settings, urdf) = BUILTIN[k];
            let label = PathBuf::from(format!("assets/robots/{name}.toml"));
            let settings = RobotSettings::parse(settings, &label)?;
            let urdf_label = PathBuf::from(format!("assets/robots/{}", settings.urdf));
            return Robot::build(name, settings, &label, urdf, &urdf_label, wheels, opt);
        }
        let path = Path::new(name_or_path);
        let settings = RobotSettings::load(path)?;
        let urdf_path = path.parent().unwrap_or(Path::new(".")).join(&settings.urdf);
        let urdf = std::fs::read_to_string(&urdf_path).map_err(|e| SettingsError {
            file: path.to_path_buf(),
            key: "urdf".into(),
            message: format!("cannot read {}: {e}", urdf_path.display()),
        })?;
        let name = robot_name(name_or_path);
        Robot::build(&name, settings, path, &urdf, &urdf_path, wheels, opt)
    }

    fn build(
        name: &str,
        settings: RobotSettings,
        settings_file: &Path,
        urdf: &str,
        urdf_file: &Path,
        wheels: WheelMode,
        opt: Options,
    ) -> Result<Robot, RobotError> {
        let err = |key: &str, message: String| SettingsError {
            file: settings_file.to_path_buf(),
            key: key.into(),
            message,
        };
        let locked = if wheels == WheelMode::Fixed {
            settings.wheel_joints.clone()
        } else {
            vec![]
        };
        // Check the wheel names first, so a typo is reported against the settings file.
        let mut wheel_links = Vec::new();
        let free = parse_urdf(
            urdf,
            urdf_file,
            &LoadOptions {
                floating: true,
                locked: vec![],
                opt,
            },
        )?;
        for (k, w) in settings.wheel_joints.iter().enumerate() {
            if settings.wheel_joints[..k].contains(w) {
                return Err(err("wheel_joints", format!("joint '{w}' is listed twice")).into());
            }
            let Some(d) = free.joint_dof(w) else {
                return Err(err(
                    "wheel_joints",
                    format!("joint '{w}' is not in {}", urdf_file.display()),
                )
                .into());
            };
            if free.dof[d].range.is_some() {
                return Err(err(
                    "wheel_joints",
                    format!("joint '{w}' is limited: wheels must be continuous"),
                )
                .into());
            }
            let b = free.dof_body[d];
            wheel_links.push(free.body_name[b].clone());
            if !free.geoms.iter().any(|g| g.body == b) {
                return Err(err(
                    "wheel_joints",
                    format!(
                        "joint '{w}' turns link '{}', which has no collision shape in {}: a wheel must touch the ground (give it a <cylinder> collision)",
                        free.body_name[b],
                        urdf_file.display()
                    ),
                )
                .into());
            }
        }
        // Every moving joint is driven (legs by PD, wheels by velocity control), and both
        // controllers clamp to the URDF's limits: infinite ones would hide a missing <limit>.
        for (d, dof) in free.dof.iter().enumerate() {
            let b = free.dof_body[d];
            if free.body_joint[b] == JointKind::Free {
                continue;
            }
            if !(dof.effort.is_finite() && dof.velocity.is_finite()) {
                let name = &free.joint_name[b];
                // The joint's line, for the message (the model keeps no lines).
                let line = urdf
                    .lines()
                    .position(|l| {
                        l.contains("<joint")
                            && (l.contains(&format!("name=\"{name}\""))
                                || l.contains(&format!("name='{name}'")))
                    })
                    .map_or(0, |i| i as u32 + 1);
                return Err(UrdfError {
                    file: urdf_file.to_path_buf(),
                    line,
                    element: format!("joint '{name}' <limit>"),
                    message: "a driven joint needs finite effort and velocity limits (its controller clamps to them)".into(),
                }
                .into());
            }
        }
        let mut model = if locked.is_empty() {
            free
        } else {
            parse_urdf(
                urdf,
                urdf_file,
                &LoadOptions {
                    floating: true,
                    locked,
                    opt,
                },
            )?
        };
        if model.body_name[0] != settings.base {
            return Err(err(
                "base",
                format!(
                    "the URDF's root link is '{}', not '{}'",
                    model.body_name[0], settings.base
                ),
            )
            .into());
        }
        for k in settings.default_pose.keys() {
            if model.joint_dof(k).is_none() || settings.wheel_joints.contains(k) {
                return Err(err(
                    &format!("default_pose.{k}"),
                    format!("'{k}' is not a leg joint of {}", urdf_file.display()),
                )
                .into());
            }
        }
        for o in &settings.overrides {
            let hits = (0..model.nbody())
                .filter(|&b| glob_match(&o.joints, &model.joint_name[b]))
                .count();
            if hits == 0 {
                return Err(err(
                    "overrides.joints",
                    format!("pattern '{}' matches no joint", o.joints),
                )
                .into());
            }
            // Gains and scales apply to leg joints only: on wheels alone they would do nothing.
            let legs = (0..model.nbody()).any(|b| {
                let name = &model.joint_name[b];
                glob_match(&o.joints, name) && !settings.wheel_joints.contains(name)
            });
            let leg_keys = [("kp", o.kp), ("kd", o.kd), ("action_scale", o.action_scale)];
            if let (false, Some((k, _))) = (legs, leg_keys.iter().find(|(_, v)| v.is_some())) {
                return Err(err(
                    &format!("overrides ({}).{k}", o.joints),
                    "the pattern matches only wheel joints, where only saturation_effort applies (wheels.kd and wheels.action_scale set the wheels' gain and scale)".to_string(),
                )
                .into());
            }
        }
        let overrides = |jname: &str| {
            let jname = jname.to_string();
            settings
                .overrides
                .iter()
                .filter(move |o| glob_match(&o.joints, &jname))
        };
        let mut leg_dofs = Vec::new();
        let mut wheel_dofs = Vec::new();
        let mut leg_names = Vec::new();
        let mut default_leg_pos = Vec::new();
        let mut leg_action_scale = Vec::new();
        for d in 6..model.nv {
            let b = model.dof_body[d];
            let jname = model.joint_name[b].clone();
            if settings.wheel_joints.contains(&jname) {
                let w = &settings.wheels;
                model.dof_actuator[d] = Actuator::Velocity { kd: w.kd };
                model.dof[d].armature = w.armature;
                model.dof[d].damping = w.damping;
                model.dof[d].frictionloss = w.frictionloss;
                model.dof[d].saturation = w.saturation_effort.unwrap_or(f64::INFINITY);
                for o in overrides(&jname) {
                    if let Some(s) = o.saturation_effort {
                        model.dof[d].saturation = s;
                    }
                }
                wheel_dofs.push(d);
                continue;
            }
            let Some(&q0) = settings.default_pose.get(&jname) else {
                // A continuous joint is most likely a wheel left out of wheel_joints.
                let hint = if model.dof[d].range.is_none() {
                    " (it is continuous: if it turns a wheel, list it in wheel_joints)"
                } else {
                    ""
                };
                return Err(err(
                    "default_pose",
                    format!("leg joint '{jname}' has no default angle{hint}"),
                )
                .into());
            };
            if let Some((lo, hi)) = model.dof[d].range {
                if !(lo..=hi).contains(&q0) {
                    return Err(err(
                        &format!("default_pose.{jname}"),
                        format!(
                            "{q0} rad is outside the joint's limits [{lo}, {hi}] in {}",
                            urdf_file.display()
                        ),
                    )
                    .into());
                }
            }
            let l = &settings.legs;
            let (mut kp, mut kd, mut scale) = (l.kp, l.kd, l.action_scale);
            let mut saturation = l.saturation_effort.unwrap_or(f64::INFINITY);
            for o in overrides(&jname) {
                kp = o.kp.unwrap_or(kp);
                kd = o.kd.unwrap_or(kd);
                scale = o.action_scale.unwrap_or(scale);
                saturation = o.saturation_effort.unwrap_or(saturation);
            }
            model.dof_actuator[d] = Actuator::Position { kp, kd };
            model.dof[d].armature = l.armature;
            model.dof[d].damping = l.damping;
            model.dof[d].frictionloss = l.frictionloss;
            model.dof[d].saturation = saturation;
            leg_dofs.push(d);
            leg_names.push(jname);
            default_leg_pos.push(q0);
            leg_action_scale.push(scale);
        }
        let mut collision_bodies = Vec::new();
        for (k, b) in settings.collision_bodies.iter().enumerate() {
            if settings.collision_bodies[..k].contains(b) {
                return Err(err("collision_bodies", format!("'{b}' is listed twice")).into());
            }
            if wheel_links.contains(b) {
                return Err(err(
                    "collision_bodies",
                    format!("'{b}' is a wheel: its ground contact is its job, not a collision to penalise"),
                )
                .into());
            }
            let id = model.body_id(b).ok_or_else(|| {
                // A link fixed to another is merged into it.
                let fixed = urdf.contains(&format!("<link name=\"{b}\""));
                err(
                    "collision_bodies",
                    if fixed {
                        format!("'{b}' is fixed to the link it hangs from and merged into it (list that link)")
                    } else {
                        format!("'{b}' is not a moving link of {}", urdf_file.display())
                    },
                )
            })?;
            collision_bodies.push(id);
        }
        let welded_wheels = if wheels == WheelMode::Fixed {
            wheel_links
                .iter()
                .map(|l| {
                    (0..model.geoms.len())
                        .filter(|&g| model.geom_link[g] == *l)
                        .collect()
                })
                .collect()
        } else {
            Vec::new()
        };
        // The URDF's text, the settings as read and the wheel mode: what the robot is built
        // from, besides the engine's options.
        let mut hash = 0xCBF2_9CE4_8422_2325u64;
        let settings_text = toml::to_string(&settings).expect("settings read from TOML write back");
        let wheel_tag = [wheels as u8];
        for bytes in [urdf.as_bytes(), settings_text.as_bytes(), &wheel_tag] {
            for &b in bytes.iter().chain(&[0xFF]) {
                hash = (hash ^ b as u64).wrapping_mul(0x0100_0000_01B3);
            }
        }
        Ok(Robot {
            fingerprint: hash,
            welded_wheels,
            name: name.to_string(),
            base_body: 0,
            settings,
            wheels,
            model,
            leg_dofs,
            wheel_dofs,
            leg_names,
            default_leg_pos,
            leg_action_scale,
            collision_bodies,
        })
    }

    /// A hash (16 hex digits, FNV-1a) of the URDF text, the settings and the wheel mode the
    /// robot was built from: two loads of the same files give the same fingerprint, and an
    /// edited mass, limit or gain gives another. A run's checkpoint records it, so that a
    /// resume on edited robot files says so.
    pub fn fingerprint(&self) -> String {
        format!("{:016x}", self.fingerprint)
    }

    /// Configuration standing on flat ground: base upright at the standing height, legs at
    /// the default pose, wheels at zero.
    pub fn standing_qpos(&self) -> Vec<f64> {
        let mut q = self.model.qpos0();
        set_free_pose(
            &mut q,
            DVec3::new(0.0, 0.0, self.settings.standing_height),
            DQuat::IDENTITY,
        );
        for (k, &d) in self.leg_dofs.iter().enumerate() {
            q[self.model.dof_qposadr(d)] = self.default_leg_pos[k];
        }
        q
    }

    /// Base height at which the robot in its default pose just touches flat ground (forward
    /// kinematics: the lowest point of any collision geom).
    pub fn standing_height_from_kinematics(&self) -> f64 {
        let mut data = Data::new(&self.model);
        data.qpos.copy_from_slice(&self.standing_qpos());
        data.qpos[2] = 0.0;
        fwd_position(&self.model, &mut data);
        -lowest_point(&self.model, &data)
    }

    /// The robot set down upright at its default pose 5 mm above flat ground (by forward
    /// kinematics, whatever the settings' standing height says), its PD targets at the
    /// default pose and its wheels held still, simulated for `seconds`, with no policy.
    pub fn hold_default_pose(&self, seconds: f64) -> Data {
        let mut data = Data::new(&self.model);
        data.qpos.copy_from_slice(&self.standing_qpos());
        data.qpos[2] = self.standing_height_from_kinematics() + 0.005;
        data.ctrl.copy_from_slice(&self.default_ctrl());
        let ground = Plane::flat();
        while data.time < seconds {
            step(&self.model, &mut data, &ground);
        }
        data
    }

    /// Whether geom `g` is a welded wheel's.
    pub fn is_welded_wheel_geom(&self, g: usize) -> bool {
        self.welded_wheels.iter().any(|w| w.contains(&g))
    }

    /// Control targets that hold the default pose with wheels still.
    pub fn default_ctrl(&self) -> Vec<f64> {
        let mut c = vec![0.0; self.model.nv];
        for (k, &d) in self.leg_dofs.iter().enumerate() {
            c[d] = self.default_leg_pos[k];
        }
        c
    }
}

/// Lowest world z of any collision geom, after `fwd_position`.
pub fn lowest_point(model: &Model, data: &Data) -> f64 {
    model
        .geoms
        .iter()
        .map(|g| {
            let rot = data.xrot[g.body] * g.rot;
            let c = data.xpos[g.body] + data.xrot[g.body] * g.pos;
            g.shape.lowest_z(rot, c)
        })
        .fold(f64::INFINITY, f64::min)
}
